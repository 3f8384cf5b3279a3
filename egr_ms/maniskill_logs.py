"""ManiSkill's console warnings cut to what a user must act on. ``egr_ms.envs`` installs this on import.

ManiSkill 3.0 logs through ``logging.getLogger("mani_skill ")`` (with a trailing space), which does not propagate,
so ``logging.getLogger("mani_skill").setLevel(...)``, the usual way to quiet a library and what our CLIs and tests
call, never reached it. It also repeats the render-device fallback ("CUDA device was not found. Falling back to
cpu") for every env it makes, and our scripts make one per task, worker and stage. The filter here

- applies the level set on ``logging.getLogger("mani_skill")`` (if one is set) to ManiSkill's own logger;
- lets the render-device fallback through once per job: the first process to print it sets ``SHOWN_ENV``, which
  the processes it starts afterwards inherit.

The builders' "No initial pose set" warnings are fixed where they arose: every builder in our scenes has one.
"""

from __future__ import annotations

import logging
import os

MANISKILL_LOGGER = "mani_skill "  # the name of mani_skill.utils.logging_utils.logger
LEVEL_LOGGER = "mani_skill"  # where users and our CLIs set the level
RENDER_FALLBACK = "but CUDA device was not found"  # in ManiSkill's render-device fallback warning
SHOWN_ENV = "EGR_RENDER_FALLBACK_SHOWN"


class ManiSkillFilter(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        level = logging.getLogger(LEVEL_LOGGER).level
        if level != logging.NOTSET and record.levelno < level:
            return False
        if RENDER_FALLBACK in record.getMessage():
            if os.environ.get(SHOWN_ENV) == "1":
                return False
            os.environ[SHOWN_ENV] = "1"
        return True


def install() -> None:
    """Add the filter to ManiSkill's logger (once per process)."""
    logger = logging.getLogger(MANISKILL_LOGGER)
    if not any(isinstance(f, ManiSkillFilter) for f in logger.filters):
        logger.addFilter(ManiSkillFilter())
