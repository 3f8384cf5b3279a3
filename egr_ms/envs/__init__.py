"""ManiSkill envs of egr-ms: the mobile bimanual robot and its scenes. Importing registers them."""

from egr_ms.choices import check_choice
from egr_ms.envs import robot as _robot  # noqa: F401  (registers the agent)
from egr_ms.envs import sensor_check as _sensor_check  # noqa: F401
from egr_ms.envs.tasks import TASK_IDS

SCENE_IDS: tuple[str, ...] = ("EGR-SensorCheck-v0",)


def check_task_id(task_id: str) -> str:
    """Return ``task_id`` if it is a benchmark task, else raise a ValueError naming the choices."""
    return check_choice("task", task_id, TASK_IDS)


__all__ = ["TASK_IDS", "SCENE_IDS", "check_task_id"]
