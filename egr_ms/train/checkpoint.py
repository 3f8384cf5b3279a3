"""Checkpoints and the inference wrapper every evaluator uses.

A checkpoint is one ``torch.save`` dict, written atomically: the policy's weights and config, the training config,
the fitted state / action normalisers, the tokenizer vocabulary, the training data's fingerprint, and (for resume)
the optimizer state and step. ``PolicyRunner`` turns raw observations (uint8 images, the 33-dim proprio
``state_vector``, instructions) into action chunks in the env's units, the same way for every method: the
three methods' checkpoints differ in weights only, so inference costs the same (zero overhead, by construction).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import torch

from egr_ms.fileio import atomic_path
from egr_ms.normalize import QuantileNormalizer
from egr_ms.policy import FlowPolicy, PolicyConfig, WordTokenizer, images_to_float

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


class PolicyRunner:
    """Inference from a checkpoint: raw observations in, action chunks (env units) out."""

    def __init__(self, ckpt: Mapping, device: str = "cpu"):
        self.cfg = PolicyConfig(**ckpt["policy_config"])
        self.policy = FlowPolicy(self.cfg).to(device).eval()
        self.policy.load_state_dict(ckpt["model"])
        self.tokenizer = WordTokenizer.from_dict(ckpt["tokenizer"])
        self.state_norm = QuantileNormalizer.from_state_dict(ckpt["state_norm"])
        self.action_norm = QuantileNormalizer.from_state_dict(ckpt["action_norm"])
        self.method, self.device = ckpt["train_config"]["method"], device
        self.train_config = ckpt["train_config"]
        self.data = ckpt.get("data")  # the demo folder it was trained on (None in checkpoints that do not say)

    @classmethod
    def load(cls, path: str | os.PathLike, device: str = "cpu") -> PolicyRunner:
        return cls(load_checkpoint(path), device)

    @property
    def sensors(self) -> tuple[str, ...]:
        return self.cfg.sensors

    def check_sensors(self, sensors: Sequence[str]) -> None:
        """A clear error when observations do not carry the sensors this policy was trained on."""
        missing = [s for s in self.cfg.sensors if s not in sensors]
        if missing:
            raise CheckpointError(f"the policy was trained on sensors {list(self.cfg.sensors)}; the observations "
                                  f"lack {missing} (they have {list(sensors)})")

    def batch(self, images: Mapping[str, torch.Tensor], state: torch.Tensor, instructions: Sequence[str]) -> dict:
        """The policy's input batch: float images in [-1, 1] are accepted too (already corrupted views)."""
        self.check_sensors(list(images))
        imgs = {s: images[s].to(self.device) for s in self.cfg.sensors}
        if not all(x.is_floating_point() for x in imgs.values()):
            imgs = images_to_float(imgs)
        ids, mask = self.tokenizer.encode(list(instructions), self.cfg.max_lang_len)
        return dict(float_images=imgs, state=self.state_norm(state.to(self.device).float()),
                    lang_tokens=ids.to(self.device), lang_mask=mask.to(self.device))

    @torch.no_grad()
    def predict(self, images: Mapping[str, torch.Tensor], state: torch.Tensor, instructions: Sequence[str],
                noise: torch.Tensor | None = None, generator: torch.Generator | None = None) -> torch.Tensor:
        """(B, chunk, 12) actions in env units. ``images``: {sensor: uint8 (B, H, W, 3) or float (B, 3, H, W)
        in [-1, 1]}; ``state``: raw (B, 33); ``noise``: (B, chunk, 12) to compare methods on the same draws."""
        b = self.batch(images, state, instructions)
        tokens = self.policy.embed_sensors(b["float_images"])
        prefix = self.policy.embed_prefix(tokens, None, b["lang_tokens"], b["lang_mask"], b["state"])
        return self.action_norm.inverse(self.policy.sample_actions(prefix, noise=noise, generator=generator)).cpu()
