"""Discovery shim: LeRobot imports this module by its distribution name; the code lives in `lerobot_awm`."""

from lerobot_awm import *  # noqa: F403
