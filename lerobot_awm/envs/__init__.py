"""Simulator suites registered as LeRobot env types on import (Meta-World language suite, ALOHA bimanual).

Only configuration modules are imported here: simulators load when an env is built.
"""

import os
import sys

# MuJoCo picks its GL backend when first imported; with no display its default (GLFW) fails inside
# lerobot-eval ("gladLoadGL error"). Headless Linux gets EGL unless the user chose a backend.
if sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")

from . import (  # noqa: E402
    aloha_suite,  # noqa: F401  (registers --env.type=awm_aloha)
    metaworld_config,  # noqa: F401  (registers --env.type=awm_metaworld)
)
