"""Training and inference cost of the methods, as ratios measured in one run (``python -m egr_ms.bench train``).

One optimizer step (forward, backward, AdamW) of the quick profile's policy at the same batch for vanilla, EGR
with the paper's importance-sampled estimator and EGR with the full sum over sensors (2|M| + 1 passes); and the
inference latency (one action chunk for one observation, 10 Euler steps) of a policy of each method. The batch
has random images and, per sample, the mean evidence of a benchmark segment (the shipped benchmark's mix of
NAV, MAN and touch segments) with the gate open: the regularisers are active as on real data.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import torch

from egr_ms import layout
from egr_ms.policy.config import PolicyConfig
from egr_ms.policy.methods import BASELINE, PAPER_METHODS, PROPOSED, training_loss
from egr_ms.policy.model import FlowPolicy


def synthetic_batch(cfg: PolicyConfig, batch: int, seed: int = 0) -> dict:
    """A training batch of random inputs with benchmark-like evidence."""
    from egr_ms.demos.benchmark import load_benchmark

    g = torch.Generator().manual_seed(seed)
    segs = load_benchmark()
    ev = torch.tensor([[s.mean_evidence[m] for m in cfg.sensors] for s in segs], dtype=torch.float32)
    pick = torch.randint(len(segs), (batch,), generator=g)
    return dict(
        images={m: torch.randint(0, 256, (batch, *hw, 3), generator=g, dtype=torch.uint8)
                for m, hw in zip(cfg.sensors, cfg.image_sizes, strict=True)},
        state=torch.randn(batch, cfg.state_dim, generator=g),
        lang_tokens=torch.randint(2, 20, (batch, 10), generator=g), lang_mask=torch.ones(batch, 10, dtype=torch.bool),
        actions=torch.randn(batch, cfg.chunk, cfg.action_dim, generator=g),
        action_mask=torch.ones(batch, cfg.chunk, dtype=torch.bool), evidence=ev[pick],
        gate=torch.ones(batch, dtype=torch.bool))


COMPILE_TARGETS = ("eager", "modules", "loss")


def step_time(cfg: PolicyConfig, batch: dict, method: str, estimator: str = "is", steps: int = 10,
              warmup: int = 2, compile_target: str = "eager") -> tuple[float, float]:
    """(seconds of the ``warmup`` untimed steps, median seconds of the next ``steps``) of one optimizer step.

    ``compile_target`` (``scripts/diagnosis/compile_speed.py``): "eager"; "modules", ``torch.compile`` of the image
    encoder and every block's ``project`` / ``update`` (``dynamic=True``: EGR's corruptions select a varying number of
    rows); "loss", of the whole training-loss function. Compilation happens in the warm-up steps.
    """
    from egr_ms.policy.objective import EGRConfig

    torch.manual_seed(0)
    model = FlowPolicy(cfg)
    loss_fn = training_loss
    if compile_target == "modules":
        model.encoder = torch.compile(model.encoder, dynamic=True)
        for blk in [*model.backbone, *model.expert]:
            blk.project = torch.compile(blk.project, dynamic=True)
            blk.update = torch.compile(blk.update, dynamic=True)
    elif compile_target == "loss":
        loss_fn = torch.compile(training_loss)
    elif compile_target != "eager":
        raise ValueError(f"unknown compile target {compile_target!r}; choose from {', '.join(COMPILE_TARGETS)}")
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, betas=(0.9, 0.95))
    egr = EGRConfig(estimator=estimator) if method == "egr" else None  # None: the method's defaults
    times = []
    for k in range(warmup + steps):
        t0 = time.perf_counter()
        loss, _ = loss_fn(model, batch, method, egr, torch.Generator().manual_seed(k))
        opt.zero_grad()
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - t0)
    return float(sum(times[:warmup])), float(np.median(times[warmup:]))


def _inference_times(cfg: PolicyConfig, methods: tuple[str, ...], repeats: int) -> dict[str, float]:
    """Median latency of one chunk per method's policy (same architecture, other weights), timed round-robin so
    that the machine's load drifts affect every method alike."""
    models = {}
    for seed, m in enumerate(methods):
        torch.manual_seed(seed)
        models[m] = FlowPolicy(cfg).eval()
    b = synthetic_batch(cfg, 1, 0)
    times: dict[str, list[float]] = {m: [] for m in methods}
    for k in range(repeats + 2):
        for m, model in models.items():
            t0 = time.perf_counter()
            model.predict_action_chunk(b, torch.Generator().manual_seed(k))
            times[m].append(time.perf_counter() - t0)
    return {m: float(np.median(t[2:])) for m, t in times.items()}


def bench_train(batch: int = 32, steps: int = 10, threads: int = 1) -> dict:
    """Median step and inference times and their ratios (same process, same batch)."""
    from egr_ms.profiles import get_profile

    torch.set_num_threads(threads)
    cfg = replace(get_profile("quick").train.policy)
    b = synthetic_batch(cfg, batch)
    vanilla = step_time(cfg, b, BASELINE, "is", steps)[1]
    egr = step_time(cfg, b, PROPOSED, "is", steps)[1]
    full = step_time(cfg, b, PROPOSED, "full", steps)[1]
    inf = _inference_times(cfg, PAPER_METHODS, 5 * steps)  # keys: the paper's method names
    return dict(batch=batch, threads=threads, sensors=len(layout.SENSORS), vanilla_step_s=vanilla, egr_step_s=egr,
                fullsum_step_s=full, egr_over_vanilla=egr / vanilla, fullsum_over_vanilla=full / vanilla,
                inference_s={m: v for m, v in inf.items()},
                inference_egr_over_vanilla=inf[PROPOSED] / inf[BASELINE],
                inference_moddrop_over_vanilla=inf["moddrop"] / inf[BASELINE])
