"""Benchmark tasks, one file each. Importing this package registers them.

The task registry is derived from the task classes: every ``SegmentedTask`` subclass registered with ManiSkill's
``register_env`` is a task (``TASKS``: env id -> class), in registration order, which is the import order below
(collection, tables and figures list tasks in it). A class declares what the rest of the package needs to know
about it: ``TOUCH`` (its segments are of the touch kind, ``segment_kind``) and ``EXPERT`` (its scripted expert,
``demos.experts.expert_class``). Adding a task is one new file here and its import line.
"""

# isort: off
from egr_ms.envs.tasks import tidy_block, push_block, shelf_reach, press_button  # noqa: F401
from egr_ms.envs.tasks import cross_room, fetch_deliver, board_crack, rod_code  # noqa: F401
# isort: on
from mani_skill.utils.registration import REGISTERED_ENVS

from egr_ms.choices import check_choice
from egr_ms.envs.task_base import SegmentedTask


def registered_tasks() -> dict[str, type[SegmentedTask]]:
    """Every task registered so far, env id -> class, in registration order."""
    return {uid: spec.cls for uid, spec in REGISTERED_ENVS.items()
            if isinstance(spec.cls, type) and issubclass(spec.cls, SegmentedTask)}


TASKS: dict[str, type[SegmentedTask]] = registered_tasks()
TASK_IDS: tuple[str, ...] = tuple(TASKS)
TOUCH_TASK_IDS: tuple[str, ...] = tuple(t for t, cls in TASKS.items() if cls.TOUCH)


def is_touch_task(task_id: str) -> bool:
    """Whether ``task_id``'s class declares it a touch task (``TOUCH``); a did-you-mean error for unknown ids."""
    return TASKS[check_choice("task", task_id, TASKS)].TOUCH


def segment_kind(task_id: str, skill: str) -> str:
    """The kind of a ``skill`` (NAV / MAN) segment of ``task_id``: "touch" on a touch task, else the skill."""
    return "touch" if is_touch_task(task_id) else skill
