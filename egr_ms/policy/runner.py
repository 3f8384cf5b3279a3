"""The policy as evaluators and robots use it: a checkpoint's weights, normalisers and tokenizer behind one object.

``PolicyRunner`` turns raw observations (uint8 images, the 33-dim proprio ``state_vector``, instructions) into
actions in the env's units, the same way for every method: the methods' checkpoints differ in weights only, so
inference costs the same (zero overhead, by construction). Two ways to ask (LeRobot's policy API):

- ``predict(images, state, instructions)``: a whole chunk (B, chunk, 12) per call, for the chunked callers
  (Suite 1 compares chunks; Suite 2 executes ``stride`` steps of each);
- ``select_action(batch)``: the next action (B, 12) per control step, popped from an internal queue that holds the
  first ``n_action_steps`` actions of the last predicted chunk and is refilled (a new prediction) when empty;
  ``reset()`` empties it at an episode's start. ``batch`` has a demo sample's keys (``demos.dataset``): ``images``
  {sensor: uint8 (B, H, W, 3)}, ``state`` (B, 33) raw, ``instruction`` (one string or B of them).

No simulator and no training code: checkpoints are read with ``train.checkpoint.load_checkpoint``.
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Mapping, Sequence

import torch

from egr_ms.policy.config import PolicyConfig
from egr_ms.policy.model import FlowPolicy, WordTokenizer, images_to_float
from egr_ms.policy.normalize import QuantileNormalizer
from egr_ms.train.checkpoint import CheckpointError, load_checkpoint


class PolicyRunner:
    """Inference from a checkpoint: raw observations in, actions (env units) out.

    n_action_steps: actions of each predicted chunk that ``select_action`` executes before it predicts again
    (None: the whole chunk).
    """

    def __init__(self, ckpt: Mapping, device: str = "cpu", n_action_steps: int | None = None):
        self.cfg = PolicyConfig(**ckpt["policy_config"])
        self.policy = FlowPolicy(self.cfg).to(device).eval()
        self.policy.load_state_dict(ckpt["model"])
        self.tokenizer = WordTokenizer.from_dict(ckpt["tokenizer"])
        self.state_norm = QuantileNormalizer.from_state_dict(ckpt["state_norm"])
        self.action_norm = QuantileNormalizer.from_state_dict(ckpt["action_norm"])
        self.method, self.device = ckpt["train_config"]["method"], device
        self.train_config = ckpt["train_config"]
        self.data = ckpt.get("data")  # the demo folder it was trained on (None in checkpoints that do not say)
        self.n_action_steps = self.cfg.chunk if n_action_steps is None else n_action_steps
        if not 1 <= self.n_action_steps <= self.cfg.chunk:
            raise ValueError(f"n_action_steps must be in 1..{self.cfg.chunk} (the policy's chunk), "
                             f"got {n_action_steps}")
        self._queue: deque[torch.Tensor] = deque()  # (B, A) actions still to execute

    @classmethod
    def load(cls, path: str | os.PathLike, device: str = "cpu", n_action_steps: int | None = None) -> PolicyRunner:
        return cls(load_checkpoint(path), device, n_action_steps)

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

    def reset(self) -> None:
        """Forget the queued actions (call at every episode's start)."""
        self._queue.clear()

    @torch.no_grad()
    def select_action(self, batch: Mapping, generator: torch.Generator | None = None) -> torch.Tensor:
        """(B, 12) the next action in env units for an observation ``batch`` (``images``, ``state``,
        ``instruction``; module docstring). Predicts a chunk when the queue is empty, else pops the next action."""
        missing = [k for k in ("images", "state", "instruction") if k not in batch]
        if missing:
            raise KeyError(f"select_action needs a batch with images, state and instruction; it lacks {missing}")
        state = torch.as_tensor(batch["state"])
        if state.ndim != 2:
            raise ValueError(f"state must be batched (B, {self.cfg.state_dim}), got shape {tuple(state.shape)}")
        if self._queue and self._queue[0].shape[0] != state.shape[0]:
            raise ValueError(f"the batch has {state.shape[0]} rows, the queued actions {self._queue[0].shape[0]}; "
                             "call reset() when the batch changes")
        if not self._queue:
            text = batch["instruction"]
            instructions = [text] * state.shape[0] if isinstance(text, str) else list(text)
            images = {s: torch.as_tensor(x) for s, x in batch["images"].items()}
            chunk = self.predict(images, state, instructions, generator=generator)  # (B, chunk, A)
            self._queue.extend(chunk[:, : self.n_action_steps].unbind(1))
        return self._queue.popleft()
