"""Tools that read a trained policy: the world-model diagnosis, rationales scored and drawn, the readout
refit, training-log plots."""
