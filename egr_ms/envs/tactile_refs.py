"""Reference tactile signatures of the touch tasks' target features (phi_task of paper Sec. 3.2).

Usage:
    python -m egr_ms.envs.tactile_refs [--tasks board_crack rod_code] [--seeds 0 1] [--check-seeds 100 101]

The paper compares the tactile image with reference signatures "from demonstrations". Scripted demonstrations
of the touch tasks come later, so the references here come from privileged scripted presses: for a few
seeds the pad is servoed (``servo_pad``, knowing where the feature is) onto the feature at a grid of small
offsets (``REF_DX`` x ``REF_DY``), as a demonstration stops there, and each image's
``evidence.tactile_signature`` is kept.

Background: the signatures are taken relative to the pad pressed on the plain surface (the task's surface
without the feature), not relative to the unpressed gel. In the rich-contact regime the pad stays pressed
for the whole segment, and a deviation from the unpressed gel is dominated by that shared contact: with the
unpressed background a plain stretch of board scores phi 0.64 and of rod 0.95 (``main`` prints both).
Relative to the plain contact the plain surface deviates by less than ``rich_tactile_evidence``'s
``min_norm`` and scores 0, and the feature alone makes the signature.

Files: ``assets/<task>.npz`` with the reference presses ``images`` (R, H, W, 3) uint8, their ``offsets``
(R, 2) metres (x, y) and ``seeds``, the plain-contact ``background`` and the ``unpressed`` gel (H, W, 3)
uint8; ``load`` turns them into ``(references (R, D), background)``, which the task classes read when built.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from egr_ms import evidence as ev
from egr_ms import layout
from egr_ms.envs.scripted import servo_pad
from egr_ms.envs.tasks import TASKS, TOUCH_TASK_IDS
from egr_ms.envs.touch_task import ASSETS, PRESS, load, signatures  # noqa: F401  (load, PRESS: this API too)

# reference-signature name -> env id of every touch task (the task registry: ``TOUCH`` task classes)
TASK_IDS = {TASKS[t].TACTILE_TASK: t for t in TOUCH_TASK_IDS}
# Reference press offsets, pad centre minus feature centre (m): along the slide axis y, within which a
# demonstration stops on the feature, and across it (x) where the feature is short across (the code's bumps
# move off their reference pixels with 2 mm of offset; the crack runs across the whole pad).
REF_DY = tuple(np.round(np.arange(-4.0, 4.01, 0.5) * 1e-3, 5))
REF_DX = {"board_crack": (0.0,), "rod_code": (-0.003, -0.0015, 0.0, 0.0015, 0.003)}
PLAIN_OFFSET = -0.04  # the background press, on the plain surface before the feature
SETTLE = 4  # control steps at each press before the image is kept


def _tactile(obs: dict) -> torch.Tensor:
    return obs["sensor_data"][layout.TACTILE]["rgb"]


def press_feature(env, seed: int, dx=(0.0,), dy=REF_DY) -> dict[str, torch.Tensor]:
    """Reset ``env`` (unwrapped, one env) to ``seed`` and press the pad next to and onto its feature.

    Returns ``unpressed`` (H, W, 3) uint8 (the gel at rest), ``plain`` (H, W, 3) (pressed on the plain
    surface ``PLAIN_OFFSET`` before the feature), ``images`` (N, H, W, 3) pressed at the N = len(dx) *
    len(dy) ``offsets`` (N, 2) (x, y) from the feature's centre, swept along y row by row.
    """
    obs, _ = env.reset(seed=seed)
    unpressed = _tactile(obs)[0]
    press = env.feature_xyz() - torch.tensor([0.0, 0.0, PRESS])  # (1, 3)
    plain = press + torch.tensor([0.0, PLAIN_OFFSET, 0.0])
    servo_pad(env, plain + torch.tensor([0.0, 0.0, 0.01]), 6)  # above the start, then down
    plain_img = _tactile(servo_pad(env, plain, 8)[0])[0]
    servo_pad(env, press + torch.tensor([dx[0], dy[0] - 0.002, 0.0]), 16)  # slide up to the first press
    images, offsets = [], []
    for i, x in enumerate(dx):
        for y in dy if i % 2 == 0 else dy[::-1]:  # serpentine: each press is a short move from the last
            images.append(_tactile(servo_pad(env, press + torch.tensor([x, y, 0.0]), SETTLE)[0])[0])
            offsets.append((x, y))
    return dict(unpressed=unpressed, plain=plain_img, images=torch.stack(images), offsets=torch.tensor(offsets))


def build_references(task: str, seeds=(0, 1)) -> dict[str, np.ndarray]:
    """Privileged presses of ``task`` ("board_crack" or "rod_code") on ``seeds``, as saved in its file.

    Returns ``images`` (R, H, W, 3) uint8 on the feature, ``background`` (H, W, 3) uint8 (mean plain-surface
    press), ``unpressed`` (H, W, 3) uint8 (mean gel at rest), ``offsets`` (R, 2) m and ``seeds`` (R,).
    """
    env = make_env(task)
    try:
        presses = [press_feature(env.unwrapped, s, REF_DX[task]) for s in seeds]
    finally:
        env.close()

    def mean(key):
        return torch.stack([p[key] for p in presses]).float().mean(0).round().to(torch.uint8).numpy()

    return dict(images=torch.cat([p["images"] for p in presses]).numpy(), background=mean("plain"),
                unpressed=mean("unpressed"), offsets=torch.cat([p["offsets"] for p in presses]).numpy(),
                seeds=np.concatenate([np.full(len(p["images"]), s) for p, s in zip(presses, seeds, strict=True)]))


def make_env(task: str, **kwargs):
    import gymnasium as gym

    if task not in TASK_IDS:
        raise ValueError(f"unknown touch task {task!r}; choose from {', '.join(TASK_IDS)}")
    return gym.make(TASK_IDS[task], **kwargs)


def save(task: str, data: dict[str, np.ndarray], folder: Path = ASSETS) -> Path:
    path = Path(folder) / f"{task}.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **data)
    return path


SLIDE_STEP = 0.004  # m per control step of the checking slide (0.08 m/s)
CLEAR = 0.016  # |pad - feature| beyond which the pad is off the feature (pad half width + the feature's)
NEAR = 0.003  # |pad - feature| within which a sliding frame counts as on the feature


def slide_phi(env, seed: int, ref_sets: dict[str, tuple[torch.Tensor, torch.Tensor]]) -> dict:
    """phi of each reference set along a privileged slide of ``env`` (unwrapped, one env) on ``seed``.

    The pad is pressed on the plain surface ``PLAIN_OFFSET`` before the feature and slid at ``SLIDE_STEP``
    per step to as far past it, then settled on it, then lifted 1 cm. Returns ``d`` (T,) pad centre minus
    feature along y per sliding frame and, per set name, ``phi`` (T,), ``on`` and ``air`` scalars.
    """
    def phis(obs):
        img = _tactile(obs)
        return {k: float(ev.rich_tactile_evidence(img, r, bg)[0]) for k, (r, bg) in ref_sets.items()}

    env.reset(seed=seed)
    press = env.feature_xyz() - torch.tensor([0.0, 0.0, PRESS])
    start = press + torch.tensor([0.0, PLAIN_OFFSET, 0.0])
    servo_pad(env, start + torch.tensor([0.0, 0.0, 0.01]), 6)
    servo_pad(env, start, 8)
    d, frames = [], []
    for k in range(int(round(2 * abs(PLAIN_OFFSET) / SLIDE_STEP)) + 1):
        obs, _ = servo_pad(env, start + torch.tensor([0.0, k * SLIDE_STEP, 0.0]), 1)
        d.append(float(env.agent.gel_centre()[0, 1] - env.feature_xyz()[0, 1]))
        frames.append(phis(obs))
    on = phis(servo_pad(env, press, 12)[0])
    air = phis(servo_pad(env, press + torch.tensor([0.0, 0.0, 0.01]), 6)[0])
    return dict(d=np.array(d), **{k: dict(phi=np.array([f[k] for f in frames]), on=on[k], air=air[k])
                                  for k in ref_sets})


def check_references(task: str, ref_sets: dict[str, tuple[torch.Tensor, torch.Tensor]], seeds=(100, 101)):
    """phi statistics per reference set on held-out ``seeds``: settled on the feature (``on_min``), sliding
    over it (``near_mean``) and off it (``off_max``, ``off_mean``), lifted off it (``air_max``)."""
    env = make_env(task)
    try:
        runs = [slide_phi(env.unwrapped, s, ref_sets) for s in seeds]
    finally:
        env.close()
    d = np.concatenate([r["d"] for r in runs])
    out = {}
    for k in ref_sets:
        phi = np.concatenate([r[k]["phi"] for r in runs])
        out[k] = dict(on_min=min(r[k]["on"] for r in runs), near_mean=float(phi[np.abs(d) < NEAR].mean()),
                      off_max=float(phi[np.abs(d) > CLEAR].max()), off_mean=float(phi[np.abs(d) > CLEAR].mean()),
                      air_max=max(r[k]["air"] for r in runs))
    return out


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=list(TASK_IDS), choices=list(TASK_IDS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1], help="seeds of the reference presses")
    parser.add_argument("--check-seeds", nargs="+", type=int, default=[100, 101], help="held-out seeds")
    parser.add_argument("--out", type=Path, default=ASSETS, help="folder of the .npz files")
    args = parser.parse_args(argv)
    report = {}
    for task in args.tasks:
        data = build_references(task, tuple(args.seeds))
        path = save(task, data, args.out)
        # the shipped form, and the signatures relative to the unpressed gel for comparison
        ref_sets = {"plain-contact background": load(task, args.out),
                    "unpressed background": signatures(data, "unpressed")}
        report[task] = check_references(task, ref_sets, tuple(args.check_seeds))
        print(f"{task}: wrote {path} ({len(data['images'])} reference presses, seeds {args.seeds}); "
              f"phi on held-out seeds {args.check_seeds}:")
        for name, stats in report[task].items():
            print(f"  {name:26s} " + ", ".join(f"{k} {v:.3f}" for k, v in stats.items()))
    return report


if __name__ == "__main__":
    main()
