"""Benchmark tasks, one file each. Importing this package registers them."""

from egr_ms.envs.tasks import push_block, tidy_block  # noqa: F401

TASK_IDS: tuple[str, ...] = ("EGR-TidyBlock-v0", "EGR-PushBlock-v0")
