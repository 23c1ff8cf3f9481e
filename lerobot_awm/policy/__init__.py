"""The `awm_vla` policy: its config, the LeRobot policy class, the model, its objectives and processors."""
