"""ManiSkill envs of egr-ms: the mobile bimanual robot and its scenes. Importing registers them.

Also the env side of the benchmark: ``restore(env, segment)`` puts an env into a curated segment's first frame.
"""

import numpy as np
import torch

from egr_ms import maniskill_logs
from egr_ms.choices import check_choice
from egr_ms.envs import robot as _robot  # noqa: F401  (registers the agent)
from egr_ms.envs import sensor_check as _sensor_check  # noqa: F401
from egr_ms.envs.distractors import drop_other_distractors
from egr_ms.envs.tasks import TASK_IDS, TASKS, TOUCH_TASK_IDS, segment_kind

SCENE_IDS: tuple[str, ...] = ("EGR-SensorCheck-v0",)
maniskill_logs.install()


def check_task_id(task_id: str) -> str:
    """Return ``task_id`` if it is a benchmark task, else raise a ValueError naming the choices."""
    return check_choice("task", task_id, TASK_IDS)


def fresh_reset(env, seed: int) -> tuple[dict, dict]:
    """Reset ``env`` (unwrapped) with ``seed`` in a rebuilt scene (``reconfigure``); returns ``(obs, info)``.

    A plain reset keeps PhysX's contact caches of the episodes the scene ran before, and the same actions then
    drift by millimetres within 20 steps: an episode would depend on which process ran it after what (measured:
    demos collected by 1 and 2 workers differed). The rebuild costs ~0.2 s.
    """
    return env.reset(seed=seed, options={"reconfigure": True})


def state_tensors(state: dict, batch: int = 1) -> dict:
    """A snapshot (nested dict of numpy arrays without a batch axis) as the batched torch tensors
    ``set_state_dict`` takes (repeated ``batch`` times)."""
    return {k: state_tensors(v, batch) if isinstance(v, dict) else
            torch.as_tensor(np.asarray(v))[None].repeat(batch, *([1] * np.ndim(v))) for k, v in state.items()}


def restore(env, seg) -> dict:
    """Reset ``env`` (unwrapped, one scene) with the episode's seed and restore the first frame of ``seg`` (a
    ``demos.benchmark.BenchmarkSegment``: its ``seed`` and ``state()`` snapshot); returns its observation. The
    reset rebuilds the scene (``fresh_reset``). An env made with another distractor set than the snapshot's scene
    restores it without the snapshot's distractors (parked there: curation never places any)."""
    fresh_reset(env, seg.seed)
    current = env.get_state_dict()
    state = drop_other_distractors(state_tensors(seg.state(), env.num_envs), current.get("actors", {}))
    check_state_shapes(state, current, f"the snapshot of segment {seg.id}")
    env.set_state_dict(state)
    return env.get_obs()


def check_state_shapes(saved: dict, current: dict, what: str, path: str = "") -> None:
    """Raise a ValueError naming the entry where ``saved`` (a state dict) does not fit this env's ``current`` one:
    a snapshot of another robot or scene (say, a benchmark built before the robot changed)."""
    for key, value in saved.items():
        name = f"{path}/{key}"
        if key not in current:
            raise ValueError(f"{what} has {name!r}, which this env's state lacks: it was saved from another scene; "
                             "rebuild the benchmark (python -m egr_ms.collect curate)")
        if isinstance(value, dict):
            check_state_shapes(value, current[key], what, name)
        elif tuple(value.shape[1:]) != tuple(current[key].shape[1:]):
            raise ValueError(f"{what} has {name} of shape {tuple(value.shape[1:])}, this env's is "
                             f"{tuple(current[key].shape[1:])}: it was saved from another robot or scene; rebuild "
                             "the benchmark (python -m egr_ms.collect curate)")


__all__ = ["TASK_IDS", "TASKS", "TOUCH_TASK_IDS", "SCENE_IDS", "check_state_shapes", "check_task_id", "fresh_reset",
           "restore", "segment_kind", "state_tensors"]
