"""Suite 2: closed-loop rollouts of every (segment, regime) pair, ``trials`` times per checkpoint (paper Sec. 4.2).

A trial restores the segment's snapshot in a rebuilt scene (``envs.restore``), runs the regime's scene hook if it has
one (RealDistractor's distractors, ``regimes.Regime.scene``), then alternates: the policy sees the current frame,
with the regime's sensors (``regimes.corrupted_sensors``) blacked out by the evaluation operator (a fresh draw per
frame and sensor; ``Suite2Config.operator`` picks another, and a stateful one starts afresh per trial and sensor,
``corruption.Operator``), predicts a chunk of H actions, and the env executes the first ``stride`` of them (default
H / 2: 8 of the quick profile's 16, 16 of the paper's 32, pi0.5's practice of executing a prefix of the chunk
open-loop before replanning), until segment success or the horizon budget.
Metrics (success, EC, Dist) are defined in ``rollout``.

Vectorised: ``num_envs`` trials run at once (``rollout.make_trial_vector``: in-process envs or one worker process
each) and one padded policy call serves all of them per replanning step. A finished trial is appended to
``suite2.jsonl`` at once, and re-running skips trials already there.

Seeds, per (segment, trial) and never per checkpoint, so every method meets the same draws. The recorded
``seed = stable_seed(segment id, trial)``, and from it: the policy's flow-matching noise generator
``stable_seed("noise", seed)`` (the same in every regime), the corruption generator ``stable_seed("corrupt", seed,
regime)``, and the scene hook's seed ``regimes.scene_seed(seed)``.
A trial's outcome then depends only on these seeds and the checkpoint, not on which trials share its policy calls
(``policies.MIN_ROWS``) or which worker runs it (the rebuilt scene), so a resumed run reproduces the records of an
uninterrupted one.

The envs are made with the distractor set ``Suite2Config.distractors`` (``envs.distractors``), sent to the worker
processes as the set itself, so one registered in the driver's process (``--import``) is built there too; the records
of a regime that places it (``regimes.places_distractors``) store its identity in ``distractors``, and a run refuses
to resume into such records made with another set.
"""

from __future__ import annotations

import json
import logging
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from egr_ms import layout
from egr_ms.env_options import check_env_options
from egr_ms.envs.distractors import DEFAULT, DistractorSet, distractor_set_id, get_distractor_set
from egr_ms.eval import regimes as rg
from egr_ms.eval.policies import ENV_IMAGE_SIZES, Policy, float_views, predict_rows
from egr_ms.eval.results import SUITE2_FILE, SUITE2_KEY, JsonlLog, check_distractor_set, check_settings
from egr_ms.eval.rollout import TrialSpec, make_trial_vector
from egr_ms.policy.corruption import Operator, get_operator, operator_id, start_sequence
from egr_ms.policy.model import float_to_uint8

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Suite2Config:
    trials: int = 20  # rollouts per (segment, regime) (paper: 20)
    stride: int | None = None  # actions executed per policy call; None: chunk // 2
    num_envs: int = 2  # trials in flight (one worker process each with vector="async")
    vector: str = "auto"  # auto (async for num_envs > 1) | sync | async
    record: bool = False  # write the views the policy saw, one video per trial
    max_task_envs: int = 3  # ManiSkill envs kept per process (one per task)
    # evaluation corruption (corruption.get_operator): erase (Table 3), blur or color (the probe), another registered
    # name, a "module:function" reference or a callable; records store its corruption.operator_id
    operator: str | Operator = "erase"
    # the distractor set the envs are made with (envs.distractors.get_distractor_set): a registered name, a
    # "module:function" reference or a DistractorSet; the records of regimes placing it store its distractor_set_id
    distractors: str | DistractorSet = DEFAULT
    # the envs' options (egr_ms.env_options: base_deadband, plain_tables), stored in every record; None: the defaults
    env_options: Mapping | None = None

    def __post_init__(self):
        get_operator(self.operator)  # an unknown name or a bad reference fails here, before any env starts
        get_distractor_set(self.distractors)
        object.__setattr__(self, "env_options", check_env_options(dict(self.env_options or {})))
        if self.trials < 1 or self.num_envs < 1:
            raise ValueError(f"trials and num_envs must be >= 1, got {self.trials}, {self.num_envs}")
        if self.stride is not None and self.stride < 1:
            raise ValueError(f"stride must be >= 1, got {self.stride}")


def stride_for(policy: Policy, cfg: Suite2Config) -> int:
    stride = cfg.stride or max(1, policy.chunk // 2)
    if stride > policy.chunk:
        raise ValueError(f"stride {stride} exceeds the action chunk {policy.chunk} of {policy.name}")
    return stride


@dataclass
class _Live:
    """A trial in flight in one env slot."""

    seg: object
    regime: str
    trial: int
    seed: int  # the trial's seed; the generators below derive from it
    mask: torch.Tensor  # (M,) sensors to corrupt, over layout.SENSORS
    noise: torch.Generator
    corrupt: torch.Generator
    operators: dict[str, Operator]  # {sensor: operator} of this trial (a stateful operator's state starts here)
    instruction: str = ""
    frames: list[np.ndarray] = field(default_factory=list)  # --record: the views the policy saw


def _start(seg, regime: str, trial: int, operator: Operator) -> tuple[_Live, TrialSpec]:
    seed = rg.stable_seed(seg.id, trial)
    live = _Live(seg, regime, trial, seed, rg.regime_mask(seg, regime),
                 torch.Generator().manual_seed(rg.stable_seed("noise", seed)),
                 torch.Generator().manual_seed(rg.stable_seed("corrupt", seed, regime)),
                 start_sequence(operator, layout.SENSORS))
    scene = rg.get_regime(regime).scene  # read at each trial: a caller may register another (replace=True)
    spec = TrialSpec(seg, regime, trial, scene, None if scene is None else rg.scene_seed(seed))
    return live, spec


def tile_views(views: dict[str, torch.Tensor], height: int = 64) -> np.ndarray:
    """One frame's float views {sensor: (3, H, W) in [-1, 1]} side by side as uint8 BGR (height, sum W, 3), each
    scaled to ``height`` rows (the 32x32 pad is upsampled with nearest neighbours), 2-pixel white gaps."""
    import cv2

    tiles = []
    for s in layout.SENSORS:
        img = float_to_uint8(views[s]).numpy()
        scale = height / img.shape[0]
        img = cv2.resize(img, (round(img.shape[1] * scale), height), interpolation=cv2.INTER_NEAREST)
        tiles += [img[..., ::-1], np.full((height, 2, 3), 255, np.uint8)]
    return np.concatenate(tiles[:-1], 1)


def write_video(path: Path, frames: Sequence[np.ndarray], fps: float) -> Path:
    """An mp4 of BGR frames (opencv's mp4v); a PNG strip (frames stacked vertically) where no mp4 encoder works."""
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    if writer.isOpened():
        for f in frames:
            writer.write(np.ascontiguousarray(f))
        writer.release()
        return path
    png = path.with_suffix(".png")
    cv2.imwrite(str(png), np.concatenate(list(frames), 0))
    return png


def run_suite2(policies: Sequence[Policy], pairs: Sequence[tuple[object, str]], cfg: Suite2Config,
               out: str | Path, progress: bool = True) -> list[dict]:
    """Run every missing trial of ``pairs`` ((segment, regime)) for each policy; returns the records written now."""
    from egr_ms.progress import progress_bar

    out = Path(out)
    results = JsonlLog(out / SUITE2_FILE, SUITE2_KEY)
    written: list[dict] = []
    venv, venv_stride = None, None
    placing = {r for _, r in pairs if rg.places_distractors(r)}
    if placing:
        check_distractor_set(results.records, distractor_set_id(cfg.distractors), results.path, placing)
    try:
        for pol in policies:
            stride = stride_for(pol, cfg)
            check_settings(results.records, pol.ckpt_id, {"stride": stride, "operator": operator_id(cfg.operator),
                                                          "env_options": cfg.env_options}, results.path)
            todo = [(s, r, k) for s, r in pairs for k in range(cfg.trials)
                    if not results.done((pol.ckpt_id, s.id, r, k))]
            todo.sort(key=lambda x: (x[0].task, x[0].id, x[1], x[2]))  # trials of a task together: envs are reused
            if not todo:
                continue
            if venv is None or venv_stride != stride:
                if venv is not None:
                    venv.close()
                venv, venv_stride = make_trial_vector(cfg.num_envs, stride, ENV_IMAGE_SIZES, cfg.vector,
                                                      cfg.max_task_envs, get_distractor_set(cfg.distractors),
                                                      cfg.env_options), stride
            bar = progress_bar(total=len(todo), desc=f"suite 2 {pol.name}", unit="trial", disable=not progress)
            for rec in run_policy(pol, todo, venv, stride, cfg, out):
                results.append(rec)
                written.append(rec)
                bar.update(1)
            bar.close()
    finally:
        if venv is not None:
            venv.close()
    return written


def run_policy(pol: Policy, todo: list, venv, stride: int, cfg: Suite2Config, out: Path):
    """Yield one record per finished trial of ``todo`` ((segment, regime, trial) triples) for one policy."""
    n = venv.num_envs
    queue, slots = deque(todo), [None] * n
    obs = None
    sensors, chunk, adim = pol.runner.sensors, pol.runner.cfg.chunk, pol.runner.cfg.action_dim
    operator = get_operator(cfg.operator)
    while queue or any(s is not None for s in slots):
        specs, mask = [None] * n, np.zeros(n, dtype=bool)
        for i in range(n):
            if slots[i] is None and queue:
                slots[i], specs[i] = _start(*queue.popleft(), operator)
                mask[i] = True
        if mask.any():
            obs, info = venv.reset(options={"trials": specs, "reset_mask": mask})
            for i in np.flatnonzero(mask):
                slots[i].instruction = str(info["instruction"][i])
        active = [i for i in range(n) if slots[i] is not None]
        views = float_views({s: obs[s][active] for s in layout.SENSORS}, layout.SENSORS)
        rows, noise = [], []
        for j, i in enumerate(active):
            live = slots[i]
            row = rg.corrupt_views({s: v[j: j + 1] for s, v in views.items()}, live.mask, layout.SENSORS,
                                   live.corrupt, operator=live.operators)
            rows.append(row)
            noise.append(torch.randn((1, chunk, adim), generator=live.noise))
            if cfg.record:
                live.frames.append(tile_views({s: row[s][0] for s in layout.SENSORS}))
        batch = {s: torch.cat([r[s] for r in rows]) for s in sensors}
        state = torch.as_tensor(obs["state"][active])
        acts = predict_rows(pol.runner, batch, state, [slots[i].instruction for i in active], torch.cat(noise))
        actions = np.zeros((n, stride, layout.ACTION_DIM), dtype=np.float32)
        actions[active] = acts[:, :stride].clamp(-1.0, 1.0).numpy()
        obs, _, _, _, info = venv.step(actions)
        done = info.get("_result", np.zeros(n, dtype=bool))
        for i in active:
            if not done[i]:
                continue
            live, slots[i] = slots[i], None
            yield _record(pol, live, json.loads(info["result"][i]), stride, cfg, out)


def _record(pol: Policy, live: _Live, result: dict, stride: int, cfg: Suite2Config, out: Path) -> dict:
    seg = live.seg
    rec = dict(suite=2, ckpt_id=pol.ckpt_id, ckpt=pol.path, method=pol.name, train_seed=pol.train_seed,
               segment=seg.id, task=seg.task,
               kind=seg.kind, phase=seg.phase, skill=seg.skill, regime=live.regime, trial=live.trial, seed=live.seed,
               stride=stride,
               corrupted=[s for s, m in zip(layout.SENSORS, live.mask.tolist(), strict=True) if m],
               operator=operator_id(cfg.operator), env_options=cfg.env_options, **result)
    if rg.places_distractors(live.regime):
        rec["distractors"] = distractor_set_id(cfg.distractors)
    if cfg.record and live.frames:
        name = f"{seg.id}__{live.regime}__t{live.trial:03d}.mp4"
        rec["video"] = str(write_video(out / "videos" / pol.name / name, live.frames, fps=20.0 / stride)
                           .relative_to(out))
    return rec
