"""Suite 1's constant baseline: the mean training chunk of a segment type, the bar a policy's MSE must clear.

A policy that ignored its observations could at best output, for every frame of a segment, the mean
ground-truth chunk of that kind of segment. ``constant_chunks`` computes it from the training demonstrations, per
(task, segment name): over every frame t of every such segment, the chunk actions[t : t + H] masked at the
segment's end (the same mask as Suite 1's targets), averaged per chunk step h over the valid entries. A step no
segment of that type reaches (every one shorter than h + 1 frames) falls back to the mean over all its valid
entries. The first H rows of the constant for a longer chunk are the constant for chunk H (a step's mean does not
depend on the chunk, and the fallback only averages steps that do have entries), so one table serves every policy.

Pure numpy / torch on the episode index (``demos.dataset.Episode`` or ``demos.dataset.load_actions``' lighter
``EpisodeActions``): no simulator import, so a reader of the demos can use it without ManiSkill.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from typing import Protocol

import numpy as np
import torch

from egr_ms.demos import trajectory as tj
from egr_ms.demos.dataset import find_episodes, load_actions

ConstKey = tuple[str, str]  # (task, segment name)


class SegmentedEpisode(Protocol):
    """What ``constant_chunks`` reads of an episode (``demos.dataset.Episode`` has it)."""

    task: str
    actions: np.ndarray  # (T, A)
    segments: list[dict]  # each with name, start, end (actions start..end-1)


def constant_chunks(episodes: Iterable[SegmentedEpisode], chunk: int) -> dict[ConstKey, torch.Tensor]:
    """{(task, segment name): (chunk, A) float32} the per-step mean chunk over the episodes' segment frames.

    >>> from egr_ms.demos.dataset import EpisodeActions
    >>> ep = EpisodeActions("T", 0, np.array([[1.0], [3.0], [5.0], [7.0]]),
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


def train_constants(root: str | os.PathLike, chunk: int, tasks: Sequence[str] | None = None
                    ) -> dict[ConstKey, torch.Tensor]:
    """``constant_chunks`` of the training demos under ``root`` (what Suite 1 takes as ``const``), read with
    ``demos.dataset.load_actions`` (the labels and segments only); a clear ``TrajectoryError`` without episodes."""
    try:
        episodes = [load_actions(*e) for e in find_episodes(root, tasks)]
    except tj.TrajectoryError as e:
        raise tj.TrajectoryError(f"{e} (the training demos for the constant baseline)") from e
    return constant_chunks(episodes, chunk)


def const_chunk(const: Mapping[ConstKey, torch.Tensor], task: str, name: str, chunk: int) -> torch.Tensor | None:
    """The (chunk, A) constant of a segment type, None when the training demos have no such frames."""
    c = const.get((task, name))
    if c is None:
        return None
    if c.shape[0] < chunk:
        raise ValueError(f"the constant baseline of {task} / {name} has {c.shape[0]} chunk steps, the policy "
                         f"needs {chunk}: compute it with a chunk of at least {chunk}")
    return c[:chunk]
