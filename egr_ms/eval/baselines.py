"""Suite 1's constant baseline: the mean training chunk of a segment type, the bar a policy's MSE must clear.

A policy that ignored its observations could at best output, for every frame of a segment, the mean
ground-truth chunk of that kind of segment. ``constant_chunks`` computes it from the training demonstrations, per
(task, segment name): over every frame t of every such segment, the chunk actions[t : t + H] masked at the
segment's end (the same mask as Suite 1's targets), averaged per chunk step h over the valid entries. A step no
segment of that type reaches (every one shorter than h + 1 frames) falls back to the mean over all its valid
entries. The first H rows of the constant for a longer chunk are the constant for chunk H (a step's mean does not
depend on the chunk, and the fallback only averages steps that do have entries), so one table serves every policy.

Pure numpy / torch on the episode index (``demos.dataset.Episode`` or ``load_segment_actions``' lighter records):
no simulator import, so a reader of the demos can use it without ManiSkill.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
import torch

from egr_ms.demos import trajectory as tj

ConstKey = tuple[str, str]  # (task, segment name)


class SegmentedEpisode(Protocol):
    """What ``constant_chunks`` reads of an episode (``demos.dataset.Episode`` has it)."""

    task: str
    actions: np.ndarray  # (T, A)
    segments: list[dict]  # each with name, start, end (actions start..end-1)


@dataclass
class SegmentActions:
    """An episode's actions and segment list only: all the constant baseline needs (no images, no proprio)."""

    task: str
    seed: int
    actions: np.ndarray
    segments: list[dict]


def constant_chunks(episodes: Iterable[SegmentedEpisode], chunk: int) -> dict[ConstKey, torch.Tensor]:
    """{(task, segment name): (chunk, A) float32} the per-step mean chunk over the episodes' segment frames.

    >>> ep = SegmentActions("T", 0, np.array([[1.0], [3.0], [5.0], [7.0]]),
    ...                     [dict(name="a", start=0, end=2), dict(name="b", start=2, end=4)])
    >>> c = constant_chunks([ep], chunk=3)
    >>> c["T", "a"][:, 0].tolist()  # step 0: mean(1, 3); step 1: 3 (frame 1's would be 5, past the end); fallback
    [2.0, 3.0, 2.3333332538604736]
    """
    if chunk < 1:
        raise ValueError(f"chunk must be at least 1, got {chunk}")
    sums: dict[ConstKey, np.ndarray] = {}
    counts: dict[ConstKey, np.ndarray] = {}
    for ep in episodes:
        actions = np.asarray(ep.actions, dtype=np.float64)
        for s in ep.segments:
            start, end = int(s["start"]), int(s["end"])
            if not 0 <= start <= end <= len(actions):
                raise ValueError(f"{ep.task} segment {s['name']!r} spans frames {start}..{end}, outside the "
                                 f"episode's {len(actions)} actions")
            n = end - start
            if n == 0:
                continue
            key = (ep.task, s["name"])
            if key not in sums:
                sums[key] = np.zeros((chunk, actions.shape[1]))
                counts[key] = np.zeros(chunk)
            # step h is valid for frames start .. end-1-h: its entries are actions[start + h : end]
            prefix = np.concatenate([np.zeros((1, actions.shape[1])), np.cumsum(actions[start:end], 0)])
            h = np.minimum(np.arange(chunk), n)
            sums[key] += prefix[n] - prefix[h]
            counts[key] += n - h
    out = {}
    for key, total in sums.items():
        cnt = counts[key]
        fallback = total.sum(0) / cnt.sum()
        mean = np.where(cnt[:, None] > 0, total / np.maximum(cnt, 1)[:, None], fallback)
        out[key] = torch.from_numpy(mean).float()
    return out


def load_segment_actions(root: str | os.PathLike, tasks: Sequence[str] | None = None) -> list[SegmentActions]:
    """Actions and segments of every finished episode under ``root`` (a collection folder: one sub-folder per
    task), optionally only ``tasks``. Reads the action labels (``trajectory.label_key``) and the JSON only, so it
    is fast and imports no simulator. A folder without episodes is an error (``TrajectoryError``) that names it."""
    root = Path(root)
    if not root.is_dir():
        raise tj.TrajectoryError(f"no demonstration folder {root} (the training demos for the constant baseline)")
    out = []
    for task_dir in sorted(p for p in root.iterdir() if p.is_dir()):
        if tasks is not None and task_dir.name not in tasks:
            continue
        for seed in tj.list_episodes(task_dir):
            h5_path, json_path = tj.episode_paths(task_dir, seed)
            meta = tj.read_meta(json_path)
            if meta["env_info"]["env_id"] != task_dir.name:
                raise tj.TrajectoryError(f"{json_path} is an episode of {meta['env_info']['env_id']}, found under "
                                         f"{task_dir.name}/")
            g = tj.open_h5(h5_path, seed)
            try:
                actions = g[tj.label_key(g)][:]
            except KeyError as e:
                raise tj.TrajectoryError(f"{h5_path} lacks {e} (schema {tj.SCHEMA_VERSION})") from e
            finally:
                g.file.close()
            out.append(SegmentActions(task_dir.name, seed, actions, meta["episodes"][0]["segments"]))
    if not out:
        raise tj.TrajectoryError(f"no episodes under {root} for tasks {list(tasks) if tasks is not None else 'all'}"
                                 " (the training demos for the constant baseline)")
    return out


def train_constants(root: str | os.PathLike, chunk: int, tasks: Sequence[str] | None = None
                    ) -> dict[ConstKey, torch.Tensor]:
    """``constant_chunks`` of the training demos under ``root`` (what Suite 1 takes as ``const``)."""
    return constant_chunks(load_segment_actions(root, tasks), chunk)


def const_chunk(const: Mapping[ConstKey, torch.Tensor], task: str, name: str, chunk: int) -> torch.Tensor | None:
    """The (chunk, A) constant of a segment type, None when the training demos have no such frames."""
    c = const.get((task, name))
    if c is None:
        return None
    if c.shape[0] < chunk:
        raise ValueError(f"the constant baseline of {task} / {name} has {c.shape[0]} chunk steps, the policy "
                         f"needs {chunk}: compute it with a chunk of at least {chunk}")
    return c[:chunk]
