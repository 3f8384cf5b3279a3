"""Benchmark tasks, one file each. Importing this package registers them."""

from egr_ms.envs.tasks import (  # noqa: F401
    board_crack,
    cross_room,
    fetch_deliver,
    press_button,
    push_block,
    rod_code,
    shelf_reach,
    tidy_block,
)

TASK_IDS: tuple[str, ...] = (
    "EGR-TidyBlock-v0",
    "EGR-PushBlock-v0",
    "EGR-ShelfReach-v0",
    "EGR-PressButton-v0",
    "EGR-CrossRoom-v0",
    "EGR-FetchDeliver-v0",
    "EGR-BoardCrack-v0",
    "EGR-RodCode-v0",
)
