"""Suite 1: inference-only action deviation under a regime (paper Sec. 4.2, appendix C.1).

For a segment with frames F = 0..L-1 (its ``length`` L control steps from the snapshot) and relevant action dims D
(``seg.relevant_dims``: base for NAV, torso + both arms for MAN and touch), per checkpoint and regime:

    V_t = {h < H : t + h < L}    (the chunk steps still inside the segment)
    MSE_full    = 1/|F| sum_t  1/(|V_t| |D|) sum_{h in V_t, d in D} (pi(o_t^full)[h, d]    - a*_t[h, d])^2
    MSE_corrupt = 1/|F| sum_t  1/(|V_t| |D|) sum_{h in V_t, d in D} (pi(o_t^corrupt)[h, d] - a*_t[h, d])^2
    MSE_const   = the same with pi(o_t) replaced by c[task, segment name], the constant baseline
    Shift       = 1/|F| sum_t  1/(|V_t| |D|) sum_{h in V_t, d in D} (pi(o_t^corrupt)[h, d] - pi(o_t^full)[h, d])^2
    Delta = MSE_corrupt - MSE_full,    Ratio = 100 * Delta / MSE_full (%)

in the env's normalised action units, where a*_t[h] = seg.actions[t + h] is the demonstration's chunk from frame t
(H the policy's chunk). Both predictions of a frame share one flow-matching noise draw, so Shift (``pred_shift``) is
what corrupting moves the prediction: zero under Clean, and a measure of sensitivity even for a policy whose error
against the demo is mostly its own inaccuracy. A chunk step past the segment's end is not scored: ``seg.actions``
runs on into the next segment's actions (up to ``CHUNK_MAX`` - 1 past the end), which belong to another skill and
would make a short segment's score mostly about what follows it. Every frame keeps its step h = 0, so |V_t| >= 1;
each record's ``scored_steps`` is sum_t |V_t|. The paper writes a squared norm over D; we average over the |D| dims
and the valid steps (a per-element MSE, "per-frame action MSE"), which only rescales every number of a kind by the
same factor.

The constant baseline c (``eval.baselines.constant_chunks``) is the per-step mean of the same masked chunks over
the training demos' segments of that task and name: what a policy that ignored its observations would best
output. ``mse_const`` is null when no training demos were given or they hold no such segment.

Observations o_t: the demo's frames, reproduced by replaying ``seg.actions`` from the snapshot in a rebuilt scene
(``envs.restore``), so nothing but the snapshot is stored. o_t^corrupt: the same frames with the regime's
sensors (``regimes.corrupted_sensors``) blacked out (one draw per frame and sensor, generator seeded by (segment,
regime); another operator with ``operator=``, a name, ``module:function`` or callable, fresh per (segment, regime)
if it keeps state); for a regime with a scene hook (RealDistractor's distractors) the frames of a second replay,
the hook run after the restore (seed ``regimes.scene_seed(segment)``). The envs are made with the distractor set
``distractors`` (``envs.distractors``: a name, ``module:function`` or set; default ``ood``); the records of a regime
that places it (``regimes.places_distractors``) store its identity in ``distractors``, and a run refuses to resume
into such records made with another set.

Noise: the flow-matching noise of frame t is drawn from a generator seeded by (segment, t), the same tensor for
the full and the corrupted pass, every regime and every checkpoint (methods are compared on the same draws; with
Clean the two passes are then identical and MSE_corrupt == MSE_full exactly). All of a segment's frames go to the
policy in padded batches (``policies.predict_rows``). One record per (checkpoint, segment, regime) is appended to
``suite1.jsonl``; re-running skips those present. Records without ``scored_steps`` were scored on chunks running
past the segment's end: a run refuses to resume into them (the table would mix two targets).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from itertools import groupby
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from egr_ms import layout
from egr_ms.env_options import check_env_options
from egr_ms.eval import regimes as rg
from egr_ms.eval.baselines import ConstKey, const_chunk
from egr_ms.eval.policies import Policy, float_views, predict_rows
from egr_ms.eval.results import SUITE1_FILE, SUITE1_KEY, JsonlLog, check_distractor_set, check_settings
from egr_ms.policy.corruption import Operator, get_operator, operator_id

if TYPE_CHECKING:  # annotations only: importing it imports the simulator
    from egr_ms.envs.distractors import DistractorSet

log = logging.getLogger(__name__)


def replay_frames(env, seg, scene: rg.SceneHook | None = None) -> dict:
    """The segment's frames 0..length-1 from the snapshot, replaying its demo actions; ``scene``, a regime's scene
    hook, changes the scene after the restore (with the segment's ``regimes.scene_seed``).

    Returns ``images`` {sensor: uint8 (L, H, W, 3)}, ``state`` (L, 33) raw proprio and ``instruction``.
    """
    from egr_ms.demos.dataset import state_vector
    from egr_ms.envs import restore

    restore(env, seg)
    if scene is not None:
        scene(env, rg.scene_seed(seg.id))
    obs = env.get_obs()
    actions = torch.from_numpy(seg.actions)
    frames = []
    for t in range(seg.length):
        frames.append(({s: obs["sensor_data"][s]["rgb"][0].clone() for s in layout.SENSORS},
                       state_vector(obs["agent"])[0]))
        if t + 1 < seg.length:
            obs, *_ = env.step(actions[t][None])
    return dict(images={s: torch.stack([f[0][s] for f in frames]) for s in layout.SENSORS},
                state=torch.stack([f[1] for f in frames]), instruction=env.instructions[0])


def target_chunks(actions: np.ndarray, frames: int, chunk: int, end: int | None = None
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """Ground-truth chunks (L, H, A) a*_t = actions[t : t + H] and their validity mask (L, H): steps at or past
    ``end`` (Suite 1: the segment's length, so the next segment's actions are not scored; default: the stored
    actions' end) are False and zero-filled.

    >>> gt, m = target_chunks(np.arange(5.0)[:, None], frames=3, chunk=3, end=3)
    >>> gt[..., 0].tolist()
    [[0.0, 1.0, 2.0], [1.0, 2.0, 0.0], [2.0, 0.0, 0.0]]
    >>> m.tolist()
    [[True, True, True], [True, True, False], [True, False, False]]
    """
    a = torch.as_tensor(actions, dtype=torch.float32)
    stop = a.shape[0] if end is None else min(end, a.shape[0])
    idx = torch.arange(frames)[:, None] + torch.arange(chunk)[None]  # (L, H)
    mask = idx < stop
    gt = a[idx.clamp(max=a.shape[0] - 1)] * mask[..., None]
    return gt, mask


def frame_mse(pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor, dims: Sequence[int]) -> torch.Tensor:
    """(L,) per-frame MSE over the valid chunk steps (mask (L, H)) and the action dims ``dims`` of (L, H, A) chunks.

    >>> pred, gt = torch.zeros(1, 2, 3), torch.tensor([[[1.0, 2.0, 9.0], [3.0, 0.0, 9.0]]])
    >>> frame_mse(pred, gt, torch.tensor([[True, True]]), [0, 1]).tolist()  # (1 + 4 + 9 + 0) / 4
    [3.5]
    """
    d = list(dims)
    err = (pred[..., d] - gt[..., d]) ** 2  # (L, H, |D|)
    m = mask[..., None].to(err.dtype)
    return (err * m).sum((1, 2)) / (m.sum((1, 2)) * len(d)).clamp_min(1.0)


def frame_noise(seg_id: str, frames: int, chunk: int, action_dim: int) -> torch.Tensor:
    """(L, H, A) noise, frame t's rows from a generator seeded by (segment, t) (the same for every method)."""
    return torch.stack([torch.randn((chunk, action_dim), generator=torch.Generator().manual_seed(
        rg.stable_seed("suite1", seg_id, t))) for t in range(frames)])


def corrupted_frames(seg, regime: str, clean: dict, env, operator: str | Operator = "erase"
                     ) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
    """({sensor: float (L, 3, H, W)}, state (L, 33)): the segment's frames under ``regime`` (module docstring).
    The state is the clean one except under a scene hook, whose replay may differ physically (a bumped object)."""
    scene = rg.get_regime(regime).scene
    frames = clean if scene is None else replay_frames(env, seg, scene)
    views = float_views(frames["images"], layout.SENSORS)
    gen = torch.Generator().manual_seed(rg.stable_seed("suite1", "corrupt", seg.id, regime))
    return rg.corrupt_views(views, rg.regime_mask(seg, regime), layout.SENSORS, gen, operator=operator), frames["state"]


def check_segment_targets(records: Sequence[dict], ckpt_id: str, path: Path) -> None:
    """Refuse to resume into records of this checkpoint scored before chunks stopped at the segment's end (they
    lack ``scored_steps``): their MSEs include the next segment's actions, and a table would mix both targets."""
    old = sum(1 for r in records if r.get("ckpt_id") == ckpt_id and "scored_steps" not in r)
    if old:
        raise ValueError(f"{path} holds {old} Suite 1 records of this checkpoint scored on target chunks that run "
                         "past the segment's end (no scored_steps field); move that file away to redo Suite 1, "
                         "or choose another --out")


def const_mse(const: torch.Tensor | None, gt: torch.Tensor, mask: torch.Tensor, dims: Sequence[int]
              ) -> float | None:
    """MSE of the constant chunk (H, A), the same for every frame, against the targets: the baseline's score.

    >>> gt, m = target_chunks(np.array([[1.0], [3.0], [9.0]]), frames=2, chunk=2, end=2)
    >>> const_mse(torch.tensor([[2.0], [0.0]]), gt, m, [0])  # frame 0: (1 + 9) / 2, frame 1: (1) / 1
    3.0
    """
    if const is None:
        return None
    pred = const.to(gt.dtype).expand(gt.shape[0], *const.shape)
    return float(frame_mse(pred, gt, mask, dims).mean())


def run_suite1(policies: Sequence[Policy], pairs: Sequence[tuple[object, str]], out: str | Path,
               progress: bool = True, operator: str | Operator = "erase",
               const: Mapping[ConstKey, torch.Tensor] | None = None, distractors: str | DistractorSet = "ood",
               env_options: Mapping | None = None) -> list[dict]:
    """Evaluate every missing (policy, segment, regime) record; returns the records written now.

    ``operator``: a name, ``module:function`` or callable (``corruption.get_operator``); records store its
    ``corruption.operator_id``, and a run refuses to resume into records of another.

    ``distractors``: the distractor set the envs are made with (``envs.distractors.get_distractor_set``); the
    records of regimes that place it store its ``distractor_set_id``, and a run refuses to resume into such
    records of another set.

    ``env_options``: the envs' options (``egr_ms.env_options``; default none changed): every record stores them,
    and a run refuses to resume into records of this checkpoint made with others.

    ``const``: the constant baseline {(task, segment name): (H', A) chunk, H' >= every policy's chunk}
    (``baselines.train_constants`` of the training demos); None leaves ``mse_const`` null (with a warning).
    """
    import gymnasium as gym

    import egr_ms.envs  # noqa: F401
    from egr_ms.envs.distractors import distractor_set_id, get_distractor_set
    from egr_ms.progress import progress_bar

    op, op_id = get_operator(operator), operator_id(operator)
    dset, dset_id = get_distractor_set(distractors), distractor_set_id(distractors)
    opts = check_env_options(dict(env_options or {}))
    results = JsonlLog(Path(out) / SUITE1_FILE, SUITE1_KEY)
    for pol in policies:
        check_settings(results.records, pol.ckpt_id, {"operator": op_id, "env_options": opts}, results.path)
        check_segment_targets(results.records, pol.ckpt_id, results.path)
    placing = {r for _, r in pairs if rg.places_distractors(r)}
    if placing:
        check_distractor_set(results.records, dset_id, results.path, placing)
    written: list[dict] = []
    warned = False
    pairs = sorted(pairs, key=lambda p: (p[0].task, p[0].id))
    env, env_task = None, None
    bar = progress_bar(total=len(pairs) * len(policies), desc="suite 1", unit="rec", disable=not progress)
    try:
        for _, group in groupby(pairs, key=lambda p: p[0].id):
            group = list(group)
            seg = group[0][0]
            todo = [(p, r) for p in policies for _, r in group if not results.done((p.ckpt_id, seg.id, r))]
            bar.update(len(group) * len(policies) - len(todo))
            if not todo:
                continue
            if not warned:
                _warn_const(const, pairs)
                warned = True
            if env_task != seg.task:
                if env is not None:
                    env.close()
                env = gym.make(seg.task, obs_mode="rgb+segmentation", control_mode="pd_ee_delta_pos",
                               distractors=dset, **opts)
                env_task = seg.task
            clean = replay_frames(env.unwrapped, seg)
            full_views = float_views(clean["images"], layout.SENSORS)
            corrupt = {r: corrupted_frames(seg, r, clean, env.unwrapped, op)
                       for r in dict.fromkeys(r for _, r in todo)}
            for pol in dict.fromkeys(p for p, _ in todo):
                for rec in _evaluate(pol, seg, clean, full_views, corrupt, [r for p, r in todo if p is pol], op_id,
                                     const, dset_id, opts):
                    results.append(rec)
                    written.append(rec)
                    bar.update(1)
    finally:
        bar.close()
        if env is not None:
            env.close()
    return written


def _warn_const(const: Mapping[ConstKey, torch.Tensor] | None, pairs: Sequence[tuple[object, str]]) -> None:
    """Say once per run why some records will carry ``mse_const: null``."""
    if const is None:
        log.warning("no constant baseline (no training demos found; see --train-data): mse_const is null in the "
                    "Suite 1 records written now")
        return
    missing = sorted({(s.task, s.name) for s, _ in pairs} - set(const))
    if missing:
        log.warning("the training demos have no frames of %d segment types (mse_const null for them): %s",
                    len(missing), ", ".join(f"{t} / {n}" for t, n in missing))


def _evaluate(pol: Policy, seg, clean: dict, full_views: dict, corrupt: dict, regimes: list[str],
              operator: str = "erase", const: Mapping[ConstKey, torch.Tensor] | None = None,
              distractors: str = "ood", env_options: dict | None = None) -> list[dict]:
    """Records of one policy on one segment's regimes; ``operator``: the operator's identity (``operator_id``),
    ``distractors``: the distractor set's (``distractor_set_id``), in the records of regimes that place it;
    ``env_options``: the envs' options, checked by ``run_suite1``."""
    cfg = pol.runner.cfg
    n = seg.length
    gt, mask = target_chunks(seg.actions, n, cfg.chunk, end=n)
    mse_const = None if const is None else const_mse(const_chunk(const, seg.task, seg.name, cfg.chunk), gt, mask,
                                                     seg.relevant_dims)
    noise = frame_noise(seg.id, n, cfg.chunk, cfg.action_dim)
    instr = [clean["instruction"]] * n
    pick = lambda views: {s: views[s] for s in pol.runner.sensors}  # noqa: E731
    pred_full = predict_rows(pol.runner, pick(full_views), clean["state"], instr, noise)
    full = frame_mse(pred_full, gt, mask, seg.relevant_dims)
    out = []
    for regime in regimes:
        views, state = corrupt[regime]
        pred = predict_rows(pol.runner, pick(views), state, instr, noise)
        cor = frame_mse(pred, gt, mask, seg.relevant_dims)
        # the prediction shift: how far corrupting moves the prediction, on the same frames, steps, dims and noise;
        # it sees a policy's sensitivity where its error against the demo is dominated by its inaccuracy
        shift = frame_mse(pred, pred_full, mask, seg.relevant_dims)
        mse_full, mse_corrupt = float(full.mean()), float(cor.mean())
        out.append(dict(suite=1, ckpt_id=pol.ckpt_id, ckpt=pol.path, method=pol.name, train_seed=pol.train_seed,
                        segment=seg.id, task=seg.task, kind=seg.kind, phase=seg.phase, skill=seg.skill, regime=regime,
                        frames=n, chunk=cfg.chunk, dims=list(seg.relevant_dims), scored_steps=int(mask.sum()),
                        mse_full=mse_full, mse_corrupt=mse_corrupt, mse_const=mse_const, delta=mse_corrupt - mse_full,
                        ratio=100.0 * (mse_corrupt - mse_full) / mse_full if mse_full > 0 else None,
                        pred_shift=float(shift.mean()), corrupted=rg.corrupted_sensors(seg, regime), operator=operator,
                        env_options=dict(env_options or {}))
                   | ({"distractors": distractors} if rg.places_distractors(regime) else {}))
    return out
