"""AWM-VLA for LeRobot: the `awm_vla` policy type and the `awm_*` simulator env types."""

from . import envs  # noqa: F401  (registers the env types)
