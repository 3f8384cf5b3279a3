"""The checkpoints an evaluation compares: loading, naming, checks against the envs, and batched prediction.

A method's name is the one its training config goes by (``methods.run_name``: vanilla, moddrop, egr, augment, or
``egr_uniform`` for EGR trained with ``gating="uniform"``, the ablation), or the NAME of ``--ckpt NAME=PATH``. A PATH
of the form ``ws://HOST:PORT`` is a policy server (openpi's websocket protocol, ``eval.remote``). Records carry both
the name and the checkpoint's content hash (``ckpt_id``), so a retrained checkpoint never resumes into another one's
results.

Batch invariance. On the CPU, torch's matrix kernels give a row of a batch of 1 or 2 slightly different round-off
(1e-7) than the same row in a batch of 3 or more, where the result is the same whatever the batch size, the row's
position and the other rows (measured on the policy here). A rollout is chaotic enough for 1e-7 to change its
outcome, so ``predict_rows`` pads every call to at least ``MIN_ROWS`` rows: a trial's actions then do not depend on
which other trials share its policy calls, and a resumed run reproduces the records of an uninterrupted one.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import torch

from egr_ms import layout, sensors
from egr_ms.eval.results import file_id
from egr_ms.policy.config import PolicyConfig
from egr_ms.policy.methods import run_name
from egr_ms.policy.model import images_to_float
from egr_ms.policy.runner import PolicyRunner
from egr_ms.train.checkpoint import CheckpointError

MIN_ROWS = 4  # pad policy calls to this many rows (batch invariance, see the module docstring)
MAX_ROWS = 64  # rows per policy call (Suite 1 batches a segment's frames)
# What the benchmark envs render (the sensor registry; robot._sensor_configs): 64x64 cameras and the 32x32 pad.
ENV_IMAGE_SIZES: dict[str, tuple[int, int]] = {s.name: s.size for s in sensors.SENSORS}
_NAME_RE = re.compile(r"^([A-Za-z0-9_.+-]+)=(.+)$")


@dataclass(eq=False)  # compared and hashed by identity
class Policy:
    """A checkpoint under evaluation."""

    name: str  # method name in the tables
    path: str
    ckpt_id: str  # content hash (results.file_id)
    runner: PolicyRunner  # or eval.remote.RemoteRunner (the same inference interface)

    @property
    def chunk(self) -> int:
        return self.runner.cfg.chunk

    @property
    def train_seed(self) -> int | None:
        """The training seed (``TrainConfig.seed``: initialisation, batch and noise draws) of the checkpoint; None
        for a policy that does not say (a remote one). Records carry it, so a report can aggregate over seeds."""
        seed = self.runner.train_config.get("seed")
        return None if seed is None else int(seed)


def method_name(runner: PolicyRunner) -> str:
    """The registry's name for the checkpoint's training config (``methods.run_name``): its method, or the variant
    its config's fields make it (egr with uniform gating is ``egr_uniform``). Checkpoints from before methods
    owned their configs kept EGR's fields under ``egr``."""
    tc = runner.train_config
    return run_name(runner.method, tc.get("method_config") or tc.get("egr"))


def parse_ckpt(text: str) -> tuple[str | None, str]:
    """``NAME=PATH`` or ``PATH`` -> (name or None, path). A path that exists as given wins over a NAME= split.

    >>> parse_ckpt("egr=/runs/egr/policy.pt"), parse_ckpt("/runs/egr/policy.pt")
    (('egr', '/runs/egr/policy.pt'), (None, '/runs/egr/policy.pt'))
    """
    m = _NAME_RE.match(text)
    if m and not Path(text).exists():
        return m.group(1), m.group(2)
    return None, text


def check_env_compatible(runner: PolicyRunner, path: str | os.PathLike) -> None:
    """A clear error when a checkpoint needs sensors or image sizes the benchmark envs do not provide."""
    try:
        runner.check_sensors(list(layout.SENSORS))
    except CheckpointError as e:
        raise CheckpointError(f"{path}: {e}; the benchmark envs have sensors {list(layout.SENSORS)}") from None
    for sensor, hw in zip(runner.cfg.sensors, runner.cfg.image_sizes, strict=True):
        if tuple(hw) != ENV_IMAGE_SIZES[sensor]:
            raise CheckpointError(f"{path}: the policy expects {sensor} images of {hw[0]}x{hw[1]}; the benchmark "
                                  f"envs render {ENV_IMAGE_SIZES[sensor][0]}x{ENV_IMAGE_SIZES[sensor][1]}")
    if runner.cfg.action_dim != layout.ACTION_DIM:
        raise CheckpointError(f"{path}: the policy has {runner.cfg.action_dim} action dims; the envs take "
                              f"{layout.ACTION_DIM} (pd_ee_delta_pos)")


def load_policies(specs: Sequence[str], device: str = "cpu") -> list[Policy]:
    """Load every ``--ckpt`` argument, checked against the envs; two checkpoints may not share a name."""
    from egr_ms.eval.remote import RemoteRunner, is_url

    out: list[Policy] = []
    for spec in specs:
        name, path = parse_ckpt(spec)
        runner = RemoteRunner(path) if is_url(path) else PolicyRunner.load(path, device)
        check_env_compatible(runner, path)
        ckpt_id = runner.ckpt_id if is_url(path) else file_id(path)
        out.append(Policy(name or method_name(runner), str(path), ckpt_id, runner))
    names = [p.name for p in out]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise CheckpointError(f"several checkpoints are called {dupes}; name them with --ckpt NAME=PATH")
    return out


def float_views(images: Mapping[str, torch.Tensor], sensors: Sequence[str]) -> dict[str, torch.Tensor]:
    """{sensor: uint8 (B, H, W, 3)} (numpy or torch) -> float (B, 3, H, W) in [-1, 1] for ``sensors``."""
    return images_to_float({s: torch.as_tensor(images[s]) for s in sensors})


def predict_rows(runner: PolicyRunner, images: Mapping[str, torch.Tensor], state: torch.Tensor,
                 instructions: Sequence[str], noise: torch.Tensor, max_rows: int = MAX_ROWS) -> torch.Tensor:
    """(B, chunk, A) actions for B rows of float views (B, 3, H, W), raw states (B, 33) and noise (B, chunk, A), in
    calls of at most ``max_rows`` rows, each padded to ``MIN_ROWS`` (batch invariance; a runner's ``min_rows``, where
    it has one, overrides it: a policy server pads its own calls)."""
    b, min_rows = state.shape[0], getattr(runner, "min_rows", MIN_ROWS)
    outs = []
    for lo in range(0, b, max_rows):
        rows = slice(lo, min(b, lo + max_rows))
        n = rows.stop - rows.start
        pad = max(0, min_rows - n)

        def padded(x: torch.Tensor, rows=rows, pad=pad) -> torch.Tensor:
            # one memory layout whatever the row count: a slice of channels-last views and a padded copy round
            # differently in the convolutions (2e-7), which would make a row depend on its call's other rows
            x = x[rows].contiguous()
            return torch.cat([x, x[:1].expand(pad, *x.shape[1:])]) if pad else x

        acts = runner.predict({s: padded(v) for s, v in images.items()}, padded(state),
                              list(instructions[rows]) + [instructions[rows.start]] * pad, noise=padded(noise))
        outs.append(acts[:n])
    return torch.cat(outs)


def untrained_checkpoint(path: str | os.PathLike, instructions: Sequence[str], method: str = "vanilla",
                         gating: str = "evidence", policy_config: PolicyConfig | None = None, seed: int = 0,
                         perturb: float = 0.0) -> Path:
    """Write a runnable checkpoint of a freshly initialised policy (benchmarks and tests; no training data).

    Normalisers are the identity on [-1, 1] (the actions' own range), so its actions are in env units. ``perturb``
    adds N(0, perturb^2) to every weight: at initialisation the zero-started modulation layers make every block the
    identity and the actions ignore the observations, which a test of corruption effects cannot use.
    """
    from dataclasses import asdict

    from egr_ms.demos.dataset import STATE_DIM
    from egr_ms.policy.model import FlowPolicy, WordTokenizer
    from egr_ms.policy.normalize import QuantileNormalizer
    from egr_ms.train.checkpoint import save_checkpoint

    cfg = policy_config or PolicyConfig(chunk=16)
    torch.manual_seed(seed)
    model = FlowPolicy(cfg)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(perturb * torch.randn_like(p))

    def identity(dim: int) -> dict:
        return QuantileNormalizer(-torch.ones(dim), torch.ones(dim)).state_dict()

    return save_checkpoint(path, model=model.state_dict(), policy_config=asdict(cfg),
                           train_config=dict(method=method, seed=seed, untrained=True,
                                             method_config=dict(gating=gating) if method == "egr" else None),
                           tokenizer=WordTokenizer.build(list(instructions)).to_dict(),
                           state_norm=identity(STATE_DIM), action_norm=identity(cfg.action_dim), step=0)
