"""Training loop: vanilla, ModDrop, EGR (and the two ablations) on collected demonstrations, resumable, DDP-ready.

One loop for every method: ``methods.training_loss`` picks the loss. The run is a pure function of the config
and the step: step s trains on the batch drawn by a generator seeded with (seed, s) and corrupts with another
seeded with (seed, s, rank), and the learning rate is a function of s, so a run resumed from its last checkpoint
follows exactly the schedule of an uninterrupted one. Under ``torchrun`` each rank takes its share of the global
batch and PyTorch's DDP averages gradients (gloo on the CPU, nccl on CUDA).
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from egr_ms import layout
from egr_ms.policy.config import PolicyConfig
from egr_ms.policy.methods import make_config, trainable, training_loss
from egr_ms.policy.model import FlowPolicy, WordTokenizer
from egr_ms.policy.normalize import QuantileNormalizer
from egr_ms.train.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from egr_ms.train.threads import ThreadClaim, claim_threads, one_thread_worker


@dataclass(frozen=True)
class TrainConfig:
    """Training-loop settings; defaults are the paper's (appendix, training-config table)."""

    method: str = "vanilla"  # a trainable method of egr_ms.policy.methods: vanilla | moddrop | egr | augment | ...
    steps: int = 50_000  # paper: 50k (LoRA on a pretrained pi0.5; we train from scratch, see the profiles)
    batch_size: int = 288  # global batch, split over DDP ranks (paper: 288)
    lr: float = 2.5e-5  # peak (paper, for LoRA adapters on a pretrained model; from scratch needs more)
    warmup_steps: int = 1_000  # linear warmup, then cosine decay to end_lr at `steps` (paper)
    end_lr: float = 0.0
    betas: tuple[float, float] = (0.9, 0.95)
    eps: float = 1e-8
    weight_decay: float = 1e-10
    grad_clip: float = 1.0  # global-norm clip
    # (noise, time) draws of the flow loss per sample (openpi: 1). The prefix, the costly part, is computed once and
    # the narrow action expert runs once per draw: a lower-variance estimate of the same loss for little compute
    flow_samples: int = 1
    # Action normalisation (pi0.5's q01 / q99) widens a narrower range to this span (env actions lie in [-1, 1]).
    # Why: pi0.5's rule magnified a sparse dim's rare large commands (an arm's sideways one) many-fold, and their
    # squared errors swamped the flow loss (results/diagnosis/README.md, section 4)
    action_min_span: float = 1.0
    # Frame sampling balanced over segment types, (task, segment name): a frame is drawn with weight n_g^-balance,
    # n_g the frames of its type. 0 draws frames uniformly (as openpi and LeRobot do); 1 gives every segment type
    # the same share. Why: NAV drives are most of the demos' frames and the MAN approaches (pick, press, push,
    # grasp) few, so a uniform draw spends few steps where the policy is weakest (results/diagnosis/README.md, 8)
    balance: float = 0.0
    seed: int = 0
    num_workers: int = 8  # DataLoader workers per rank (paper: 8)
    # Decode every training frame once into memory (quick profile: ~19 k frames x 4 sensors, ~0.8 GB per rank)
    # instead of gzip-decoding each sample's four frames every draw; the samples are the same bytes. Changes no
    # result, so a run may resume with it flipped (RESULT_NEUTRAL).
    cache_images: bool = True
    log_every: int = 10
    ckpt_every: int = 500
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    # the method's own settings (``methods.Method.config``: EGRConfig for egr, ModDropConfig for moddrop ...): None
    # means its defaults, a dict (a checkpoint's) is built into the dataclass; vanilla has none
    method_config: Any = None

    def __post_init__(self):
        trainable(self.method)
        object.__setattr__(self, "method_config", make_config(self.method, self.method_config))
        for name in ("steps", "batch_size", "log_every", "ckpt_every", "flow_samples"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 <= self.balance <= 1.0:
            raise ValueError(f"balance must be in [0, 1], got {self.balance}")
        if not 0 <= self.warmup_steps < self.steps:
            raise ValueError(f"warmup_steps must be in [0, steps={self.steps}), got {self.warmup_steps}")


# TrainConfig fields that change how fast a run goes, not what it computes: a resumed run may differ in them
RESULT_NEUTRAL = ("cache_images",)


class LossModule(torch.nn.Module):
    """The policy with the training objective as its forward, so DDP sees one forward per step."""

    def __init__(self, policy: FlowPolicy, cfg: TrainConfig):
        super().__init__()
        self.policy, self.cfg = policy, cfg

    def forward(self, batch: dict, generator: torch.Generator):
        return training_loss(self.policy, batch, self.cfg.method, self.cfg.method_config, generator,
                             flow_samples=self.cfg.flow_samples)


def learning_rate(cfg: TrainConfig, step: int) -> float:
    """Linear warmup to ``lr`` over ``warmup_steps``, then cosine decay to ``end_lr`` at ``steps``.

    >>> cfg = TrainConfig(steps=100, warmup_steps=10, lr=1.0)
    >>> [round(learning_rate(cfg, s), 3) for s in (0, 9, 10, 55, 100)]
    [0.1, 1.0, 1.0, 0.5, 0.0]
    """
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    frac = min(1.0, (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps))
    return cfg.end_lr + 0.5 * (cfg.lr - cfg.end_lr) * (1 + math.cos(math.pi * frac))


# ---------------------------------------------------------------------------------------------------- data
def balanced_weights(groups: np.ndarray, balance: float) -> torch.Tensor | None:
    """(N,) sampling weights n_g^-balance of samples with group ids ``groups`` (N,), summing to 1; None for
    balance 0 (a uniform draw).

    >>> balanced_weights(np.array([0, 0, 0, 1]), 1.0).tolist()
    [0.1666666716337204, 0.1666666716337204, 0.1666666716337204, 0.5]
    """
    if balance == 0:
        return None
    _, inverse, counts = np.unique(groups, return_inverse=True, return_counts=True)
    w = torch.from_numpy(counts[inverse].astype(np.float64) ** -balance)
    return (w / w.sum()).float()


class StepBatches(torch.utils.data.Sampler):
    """Index lists of steps ``start..steps-1``: step s draws ``batch`` indices with a generator seeded by (seed, s)
    and this rank takes every world-th of them, so a batch depends only on the step (exact resume). With
    ``weights`` (N,) the draw is weighted, with replacement; without, uniform."""

    def __init__(self, n: int, batch: int, seed: int, start: int, steps: int, rank: int = 0, world: int = 1,
                 weights: torch.Tensor | None = None):
        if weights is not None and weights.shape != (n,):
            raise ValueError(f"weights must have shape ({n},), got {tuple(weights.shape)}")
        self.n, self.batch, self.seed, self.start, self.steps, self.rank, self.world = \
            n, batch, seed, start, steps, rank, world
        self.weights = weights

    def __len__(self) -> int:
        return self.steps - self.start

    def __iter__(self):
        for s in range(self.start, self.steps):
            g = torch.Generator().manual_seed(self.seed * 1_000_003 + s)
            idx = (torch.randint(self.n, (self.batch,), generator=g) if self.weights is None
                   else torch.multinomial(self.weights, self.batch, replacement=True, generator=g))
            yield idx[self.rank:: self.world].tolist()


class Collate:
    """Dataset samples -> the objective's batch: tokenised instructions, normalised state and actions."""

    def __init__(self, tokenizer: WordTokenizer, state_norm: QuantileNormalizer, action_norm: QuantileNormalizer,
                 max_lang_len: int):
        self.tokenizer, self.state_norm, self.action_norm, self.max_lang_len = \
            tokenizer, state_norm, action_norm, max_lang_len

    def __call__(self, samples: list[dict]) -> dict:
        ids, mask = self.tokenizer.encode([s["instruction"] for s in samples], self.max_lang_len)
        stack = lambda k: torch.stack([s[k] for s in samples])  # noqa: E731
        return dict(images={m: torch.stack([s["images"][m] for s in samples]) for m in samples[0]["images"]},
                    state=self.state_norm(stack("state")), actions=self.action_norm(stack("actions")),
                    action_mask=stack("action_mask"), evidence=stack("evidence"), gate=stack("gate"),
                    pad_on_task=stack("pad_on_task"), lang_tokens=ids, lang_mask=mask)


def data_fingerprint(dataset) -> str:
    """Short hash of which episodes (task, seed, steps) a dataset holds: a resumed run must see the same data."""
    key = json.dumps(sorted((e.task, e.seed, e.steps) for e in dataset.episodes))
    return hashlib.sha1(key.encode()).hexdigest()[:12]


def check_disjoint_from_benchmark(dataset, benchmark_dir: str | os.PathLike | None = None) -> None:
    """Refuse training data that contains an episode the benchmark was curated from."""
    from egr_ms.demos.benchmark import benchmark_seeds

    try:
        seeds = benchmark_seeds(benchmark_dir)
    except FileNotFoundError:
        return
    clash = [(e.task, e.seed) for e in dataset.episodes if e.seed in set(seeds.get(e.task, []))]
    if clash:
        raise ValueError(f"training data holds {len(clash)} benchmark episodes (e.g. {clash[:3]}): evaluation "
                         "segments must come from seeds disjoint from the training demos")


# ---------------------------------------------------------------------------------------------------- loop
def _dist() -> tuple[int, int]:
    if int(os.environ.get("WORLD_SIZE", "1")) > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    if torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


def train(cfg: TrainConfig, data: str | os.PathLike, out: str | os.PathLike, resume: bool = False,
          progress: bool = True, benchmark_dir: str | os.PathLike | None = None, threads: int | None = None,
          keep_every: int | None = None, init: str | os.PathLike | None = None,
          provenance: dict | None = None) -> dict:
    """Train ``cfg.method`` on the demos under ``data``; checkpoints and ``metrics.csv`` go to ``out``.

    ``init``: fine-tune the base checkpoint there (``egr_ms.train.base``): its weights, tokenizer and normalisers
    are the start, a fresh optimizer the rest; the checkpoints record the base's identity, and a resume from
    another base is refused. None trains from random weights. ``provenance``: recorded in the checkpoints of a base
    being built (``base.provenance``).

    ``resume`` continues from ``out/checkpoint.pt`` (same config and data, else a ``CheckpointError``); without it
    an existing checkpoint is an error too, so finished work is never overwritten by accident. ``threads``: torch
    threads of this process; None takes its share of the cores other training runs on the machine leave free
    (``egr_ms.train.threads``), registered for the run and rebalanced as runs start and end. Returns a summary
    (final losses, step time, where ``policy.pt`` is).
    """
    with claim_threads(threads) as claim:
        return _train(cfg, data, out, resume, progress, benchmark_dir, claim, keep_every, init, provenance)


def _start_from_base(init: str | os.PathLike, cfg: TrainConfig, dataset) -> tuple[dict, dict]:
    """The base checkpoint to fine-tune and what the run records of it; clear errors when it cannot be."""
    from egr_ms.train.base import identity, load_base

    base = load_base(init)
    if base["policy_config"] != asdict(cfg.policy):
        diff = {k: (v, asdict(cfg.policy).get(k)) for k, v in base["policy_config"].items()
                if asdict(cfg.policy).get(k) != v}
        raise CheckpointError(f"the base {init} has another policy config; differing (base, run): {diff}")
    known = set(base["tokenizer"]["vocab"])
    unknown = sorted({w for t in dataset.instructions() for w in WordTokenizer.words(t)} - known)
    if unknown:
        raise CheckpointError(f"the fine-tuning instructions have words the base {init} never saw: {unknown[:8]}")
    return base, identity(base, init)


def _train(cfg: TrainConfig, data: str | os.PathLike, out: str | os.PathLike, resume: bool, progress: bool,
           benchmark_dir: str | os.PathLike | None, claim: ThreadClaim, keep_every: int | None = None,
           init: str | os.PathLike | None = None, provenance: dict | None = None) -> dict:
    """One run: the data and its checks, where it starts (a resumed checkpoint, the base, or random weights), the
    loop, the final policy."""
    from egr_ms.demos.dataset import DemoDataset

    rank, world = _dist()
    device = "cuda" if torch.cuda.is_available() else "cpu"
    out = Path(out)
    torch.manual_seed(cfg.seed)
    dataset = DemoDataset(data, horizon=cfg.policy.chunk, sensors=cfg.policy.sensors)
    check_disjoint_from_benchmark(dataset, benchmark_dir)
    fingerprint = data_fingerprint(dataset)
    state_dim = dataset.episodes[0].state.shape[1]
    if state_dim != cfg.policy.state_dim:
        raise ValueError(f"the data's state has {state_dim} dims, the policy expects "
                         f"{cfg.policy.state_dim}")
    base, base_id = _start_from_base(init, cfg, dataset) if init is not None else (None, None)
    ckpt = _resumable_checkpoint(out / "checkpoint.pt", resume, cfg, data, fingerprint, base_id, init)
    tokenizer, state_norm, action_norm = _text_and_normalisers(dataset, cfg, ckpt or base)
    model = FlowPolicy(cfg.policy).to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, betas=cfg.betas, eps=cfg.eps,
                            weight_decay=cfg.weight_decay)
    if ckpt is not None:
        model.load_state_dict(ckpt["model"])
        opt.load_state_dict(ckpt["optimizer"])
    elif base is not None:
        model.load_state_dict(base["model"])
    start = ckpt["step"] if ckpt is not None else 0
    t_data = time.perf_counter()
    if cfg.cache_images:  # after every check that can refuse the run: decoding takes seconds
        dataset.cache_images()
    if rank == 0:  # the start line: what this run uses of the machine
        cache = (f"{dataset.cache_bytes / 2**30:.2f} GiB of frames in memory "
                 f"(decoded in {time.perf_counter() - t_data:.1f} s)" if cfg.cache_images else "frames read per sample")
        start_from = f"fine-tuning base {base_id['weights']} ({init})" if base_id else "from random weights"
        print(f"train {cfg.method}: {len(dataset)} samples from {len(dataset.episodes)} episodes; {claim.threads} "
              f"torch thread{'s' if claim.threads != 1 else ''} per rank ({claim.why}), {world} rank"
              f"{'s' if world != 1 else ''}, {cfg.num_workers} loader workers of 1 thread; {cache}; "
              f"{start_from}", flush=True)
    loader = torch.utils.data.DataLoader(
        dataset, batch_sampler=StepBatches(len(dataset), cfg.batch_size, cfg.seed, start, cfg.steps, rank, world,
                                           balanced_weights(dataset.segment_types(), cfg.balance)),
        collate_fn=Collate(tokenizer, state_norm, action_norm, cfg.policy.max_lang_len),
        num_workers=cfg.num_workers, persistent_workers=False, worker_init_fn=one_thread_worker)
    meta = dict(policy_config=asdict(cfg.policy), train_config=asdict(cfg), tokenizer=tokenizer.to_dict(),
                state_norm=state_norm.state_dict(), action_norm=action_norm.state_dict(),
                data_fingerprint=fingerprint, data=str(data), env_options=dataset.env_options(),
                sensors=list(cfg.policy.sensors), action_layout=dict(dim=layout.ACTION_DIM), base=base_id,
                **({"provenance": provenance} if provenance is not None else {}))
    last, times = _loop(model, opt, loader, cfg, start, out, meta, device, claim, progress, keep_every)
    summary = dict(method=cfg.method, steps=cfg.steps, resumed_from=start,
                   base=(base_id or {}).get("weights"), **{k: v for k, v in last.items() if k != "step"})
    if rank == 0:
        if times:
            summary["median_step_s"] = float(np.median(times))
        save_checkpoint(out / "policy.pt", model=model.state_dict(), step=cfg.steps, **meta)
        summary["policy"] = str(out / "policy.pt")
    return summary


def _resumable_checkpoint(ckpt_path: Path, resume: bool, cfg: TrainConfig, data, fingerprint: str,
                          base_id: dict | None, init) -> dict | None:
    """The run's checkpoint to continue (None: a fresh run), refused unless ``--resume`` and unless it was trained
    with this config, on this data, from this base."""
    if not ckpt_path.exists():
        return None
    if not resume:
        raise CheckpointError(f"{ckpt_path} exists: pass --resume to continue it, or choose another --out")
    ckpt = load_checkpoint(ckpt_path)
    now, then = asdict(cfg), ckpt["train_config"]
    diff = {k: (then.get(k), now.get(k)) for k in then.keys() | now.keys()
            if then.get(k) != now.get(k) and k not in RESULT_NEUTRAL}
    if diff:
        raise CheckpointError(f"{ckpt_path} was trained with another config; differing (checkpoint, now): {diff}")
    if ckpt["data_fingerprint"] != fingerprint:
        raise CheckpointError(f"{ckpt_path} was trained on other data (fingerprint {ckpt['data_fingerprint']}, "
                              f"{data} has {fingerprint})")
    then_base = (ckpt.get("base") or {}).get("weights")
    if then_base != (base_id or {}).get("weights"):
        raise CheckpointError(f"{ckpt_path} was fine-tuned from base {then_base or '(none: random weights)'}, "
                              f"this run starts from {(base_id or {}).get('weights') or '(none: random weights)'}"
                              f"{f' ({init})' if init else ''}: resume it with its own base, or choose "
                              "another --out")
    return ckpt


def _text_and_normalisers(dataset, cfg: TrainConfig, start_from: dict | None
                          ) -> tuple[WordTokenizer, QuantileNormalizer, QuantileNormalizer]:
    """The tokenizer and the state and action normalisers: fitted to the data for a fresh run, else those of the
    checkpoint it resumes or the base it fine-tunes (the paper fine-tunes with pi0.5's tokenizer and norm stats)."""
    if start_from is None:
        tokenizer = WordTokenizer.build(dataset.instructions() + dataset.language())
        state_norm = QuantileNormalizer.fit(torch.from_numpy(dataset.all_states()))
        action_norm = QuantileNormalizer.fit(torch.from_numpy(dataset.all_actions()), cfg.action_min_span)
    else:
        tokenizer = WordTokenizer.from_dict(start_from["tokenizer"])
        state_norm = QuantileNormalizer.from_state_dict(start_from["state_norm"])
        action_norm = QuantileNormalizer.from_state_dict(start_from["action_norm"])
    if len(tokenizer) > cfg.policy.vocab_size:
        raise ValueError(f"the instructions have {len(tokenizer)} words, more than vocab_size "
                         f"{cfg.policy.vocab_size}")
    return tokenizer, state_norm, action_norm


def _loop(model: FlowPolicy, opt, loader, cfg: TrainConfig, start: int, out: Path, meta: dict, device: str,
          claim: ThreadClaim, progress: bool, keep_every: int | None) -> tuple[dict, list[float]]:
    """The optimizer steps ``start..cfg.steps``: logs every ``log_every`` steps to metrics.csv, checkpoints every
    ``ckpt_every`` (atomic, with the log flushed first), snapshots every ``keep_every``. Returns the last step's
    metrics and the step times."""
    from egr_ms.progress import progress_bar

    rank, world = _dist()
    step_fn = LossModule(model, cfg)
    if world > 1:  # ModDrop's mask tokens (unused by the other methods) make some parameters gradient-free
        step_fn = torch.nn.parallel.DistributedDataParallel(step_fn, find_unused_parameters=True)
    log_path, ckpt_path = out / "metrics.csv", out / "checkpoint.pt"
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        _truncate_log(log_path, start)
    rows, times, last = [], [], {}
    bar = progress_bar(total=cfg.steps, initial=start, desc=f"train {cfg.method}", disable=not progress or rank != 0)
    model.train()
    for step, batch in enumerate(loader, start=start):
        if claim.rebalance() and rank == 0:  # another run started or ended on this machine
            bar.write(f"step {step}: {claim.threads} torch thread{'s' if claim.threads != 1 else ''} ({claim.why})")
        t0 = time.perf_counter()
        batch = _to(batch, device)
        lr = learning_rate(cfg, step)
        for group in opt.param_groups:
            group["lr"] = lr
        gen = torch.Generator(device).manual_seed((cfg.seed * 1_000_003 + step) * 64 + rank)
        with torch.autocast("cuda", dtype=torch.bfloat16, enabled=device == "cuda"):
            loss, metrics = step_fn(batch, gen)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        opt.step()
        times.append(time.perf_counter() - t0)
        last = dict(step=step + 1, **metrics, lr=lr, grad_norm=float(grad_norm), step_time=times[-1])
        if (step + 1) % cfg.log_every == 0 or step + 1 == cfg.steps:
            rows.append(last)
        bar.update(1)
        bar.set_postfix(L_flow=f"{metrics['L_flow']:.3f}", **({"L_inv": f"{metrics['L_inv']:.3f}"}
                                                               if "inv_active" in metrics else {}))  # EGR's terms
        if rank == 0 and ((step + 1) % cfg.ckpt_every == 0 or step + 1 == cfg.steps):
            _append_log(log_path, rows)
            rows = []
            save_checkpoint(ckpt_path, model=model.state_dict(), optimizer=opt.state_dict(), step=step + 1, **meta)
        if rank == 0 and keep_every and (step + 1) % keep_every == 0 and step + 1 < cfg.steps:
            # snapshots for a learning curve over steps (python -m egr_ms.eval takes them as any policy.pt)
            save_checkpoint(out / f"policy_step{step + 1}.pt", model=model.state_dict(), step=step + 1, **meta)
    bar.close()
    return last, times


def _to(batch: dict, device: str) -> dict:
    return {k: _to(v, device) if isinstance(v, dict) else v.to(device) for k, v in batch.items()}


FIRST_FIELDS = ("step", "loss", "L_flow")  # metrics.csv's first columns; then the method's metrics, in its order


def log_fields(rows: list[dict], have: Sequence[str] = ()) -> list[str]:
    """metrics.csv's columns: ``have`` (the file's header), then every key of ``rows`` not in it: a method's metrics
    are whatever its loss returns. A new file puts the first columns first, then the losses (``L_*``).

    >>> log_fields([{"step": 1, "L_flow": 0.1, "passes": 1, "L_l1": 0.2, "lr": 1e-3, "loss": 0.3}])
    ['step', 'loss', 'L_flow', 'L_l1', 'passes', 'lr']
    """
    keys = list(dict.fromkeys(k for r in rows for k in r))
    fields = list(have) or [k for k in FIRST_FIELDS if k in keys] + [k for k in keys if k.startswith("L_")
                                                                         and k not in FIRST_FIELDS]
    return fields + [k for k in keys if k not in fields]


def _append_log(path: Path, rows: list[dict]) -> None:
    if not rows:
        return
    have = []
    if path.exists():
        with open(path, newline="") as f:
            have = next(csv.reader(f), [])
    fields = log_fields(rows, have)
    if have and fields != have:  # a metric the file lacks (a rare metric's first row): rewrite with the new column
        with open(path, newline="") as f:
            old = list(csv.DictReader(f))
        _write_log(path, fields, old + rows)
        return
    with open(path, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        if not have:
            w.writeheader()
        w.writerows(rows)
        f.flush()


def _write_log(path: Path, fields: list[str], rows: list[dict]) -> None:
    from egr_ms.fileio import atomic_path

    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)


def _truncate_log(path: Path, step: int) -> None:
    """Drop log rows past the checkpoint a run resumes from (they will be logged again)."""
    if not path.exists():
        return
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        rows = [r for r in reader if int(r["step"]) <= step]
        fields = list(reader.fieldnames or [])
    _write_log(path, fields, rows)
