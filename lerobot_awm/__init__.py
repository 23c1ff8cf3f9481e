"""AWM-VLA for LeRobot: the `awm_vla` policy type and the `awm_*` simulator env types."""

from . import (
    envs,  # noqa: F401  (registers the env types)
    frame_cache,
)
from .configuration_awm_vla import AWMVLAConfig
from .modeling_awm_vla import AWMVLAPolicy
from .processor_awm_vla import make_awm_vla_pre_post_processors

__all__ = ["AWMVLAConfig", "AWMVLAPolicy", "make_awm_vla_pre_post_processors"]

if frame_cache.enabled_by_environment():
    frame_cache.install()
