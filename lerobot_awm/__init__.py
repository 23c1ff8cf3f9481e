"""AWM-VLA for LeRobot: the `awm_vla` policy type and the `awm_*` simulator env types."""

from lerobot_awm import envs  # noqa: F401  (registers the env types)
from lerobot_awm.policy.configuration_awm_vla import AWMVLAConfig
from lerobot_awm.policy.modeling_awm_vla import AWMVLAPolicy
from lerobot_awm.policy.processor_awm_vla import make_awm_vla_pre_post_processors
from lerobot_awm.utils import frame_cache

__all__ = ["AWMVLAConfig", "AWMVLAPolicy", "make_awm_vla_pre_post_processors"]

if frame_cache.enabled_by_environment():
    frame_cache.install()
