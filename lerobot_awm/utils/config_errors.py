"""Config errors that reach the terminal of lerobot-train and lerobot-eval in this plugin's words.

draccus (LeRobot's CLI parser) turns a ValueError or TypeError raised while it builds a config into "Couldn't
instantiate class ... using the given arguments" and drops the original message. A `__post_init__` wrapped in
`logs_config_errors` therefore logs the message (which names the field and what was expected) before raising.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable

logger = logging.getLogger(__name__)


def logs_config_errors(post_init: Callable) -> Callable:
    @functools.wraps(post_init)
    def checked(self, *args, **kwargs):
        try:
            return post_init(self, *args, **kwargs)
        except (TypeError, ValueError) as error:
            logger.error("%s: %s", type(self).__name__, error)
            raise

    return checked
