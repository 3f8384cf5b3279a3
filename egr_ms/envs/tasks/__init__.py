"""Benchmark tasks, one file each. Importing this package registers them."""

from egr_ms.envs.tasks import cross_room, fetch_deliver, press_button, push_block, shelf_reach, tidy_block  # noqa: F401

TASK_IDS: tuple[str, ...] = (
    "EGR-TidyBlock-v0",
    "EGR-PushBlock-v0",
    "EGR-ShelfReach-v0",
    "EGR-PressButton-v0",
    "EGR-CrossRoom-v0",
    "EGR-FetchDeliver-v0",
)
