"""Simulator suites registered as LeRobot env types on import: `awm_metaworld` (Meta-World language suite)
and `awm_aloha` (ALOHA bimanual). See `suites.py` for the layout; simulators load only when an env is built.
"""

from lerobot_awm.envs.aloha import config as _aloha_config  # noqa: F401  (registers --env.type=awm_aloha)
from lerobot_awm.envs.metaworld import config as _metaworld_config  # noqa: F401  (registers awm_metaworld)
