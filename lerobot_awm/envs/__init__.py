"""Simulator suites registered as LeRobot env types on import (Meta-World language suite, ALOHA bimanual)."""
