"""Checkpoints: one ``torch.save`` dict, written atomically.

It holds the policy's weights and config, the training config, the fitted state / action normalisers, the tokenizer
vocabulary, the training data's fingerprint, and (for resume) the optimizer state and step. The inference wrapper
that evaluators use is ``egr_ms.policy.runner.PolicyRunner``; this module is the one place that reads and writes
the file format.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from egr_ms.fileio import atomic_path

FORMAT = "egr-ms-checkpoint-v2"  # v2: 33-dim state (no base velocity), keypoint tokens


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupt, or does not match the data / config it is used with."""


def save_checkpoint(path: str | os.PathLike, **content) -> Path:
    """Write ``content`` (tensors, plain dicts, dataclasses as dicts) atomically."""
    with atomic_path(path) as tmp:
        torch.save({"format": FORMAT, **content}, tmp)
    return Path(path)


def load_checkpoint(path: str | os.PathLike) -> dict:
    """Read a checkpoint with clear errors for a missing, corrupt or foreign file."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # torch raises several types for truncated / foreign pickles
        raise CheckpointError(f"corrupt or unreadable checkpoint {path} ({type(e).__name__}: {e})") from e
    if isinstance(ckpt, dict) and str(ckpt.get("format", "")).startswith("egr-ms-checkpoint-") \
            and ckpt["format"] != FORMAT:
        raise CheckpointError(f"{path} was written by another egr-ms version ({ckpt['format']}, this one reads "
                              f"{FORMAT}: the policy's inputs or layers changed); retrain it")
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not an egr-ms checkpoint (format {FORMAT!r})")
    return ckpt
