"""Evidence strips: per task, the sensors at key frames of one seeded episode with E printed on each view.

Usage:
    python -m egr_ms.envs.evidence_strip [--task ID|all] [--seed 0] [--out runs/evidence]

Frames: the reset, then the state after a privileged move for every segment (the base is put at each NAV
work place; the active arm's tool centre is servoed to 6 cm above the focal or interaction object; in the
touch tasks the pad is pressed onto the surface 4 cm before the feature, then onto the feature), so a person
can check that evidence follows what the sensors sense. Scripted experts (the demonstrations) replace these
moves in the collection stage.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import gymnasium as gym
import numpy as np
import torch

import egr_ms.envs
from egr_ms import layout, viz
from egr_ms.envs.scripted import servo_pad, servo_tcp
from egr_ms.envs.task_base import ARMS, SegmentedTask
from egr_ms.envs.touch_task import PRESS, SlideToFeatureTask


def _annotate(img: np.ndarray, lines: list[str]) -> np.ndarray:
    """Text lines on a dark band at the bottom of the image."""
    img = img.copy()
    band = 15 * len(lines) + 4
    img[-band:] = (img[-band:] * 0.35).astype(np.uint8)
    for k, text in enumerate(lines):
        y = img.shape[0] - band + 14 + 15 * k
        cv2.putText(img, text, (4, y), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 120), 1, cv2.LINE_AA)
    return img


def frame_row(obs: dict, info: dict, title: str, size: int) -> list[np.ndarray]:
    """One tile per sensor with E (and, for cameras, the raw focal area); the first tile carries the title."""
    E = info["evidence"][0].tolist()
    row = []
    for m, name in enumerate(layout.SENSORS):
        img = viz.upscale(viz.to_numpy_image(obs["sensor_data"][name]["rgb"]), size)
        lines = [f"E {E[m]:.2f}" + (f"  G {int(info['gate'][0])}" if m == 0 else "")]
        if m < len(layout.CAMERAS):
            lines.append(f"focal {float(info['focal_area'][0, m]):.3f}")
        row.append(viz.label(_annotate(img, lines), title if m == 0 else name))
    return row


def task_strip(task_id: str, seed: int = 0, size: int = 160) -> np.ndarray:
    env = gym.make(task_id)
    try:
        u: SegmentedTask = env.unwrapped
        obs, info = env.reset(seed=seed)
        rows = [frame_row(obs, info, "reset | head", size)]
        for k, seg in enumerate(u.SEGMENTS):
            if seg.skill == "NAV":
                u.agent.set_base_pose(u.nav_goal(k))
                obs, _, _, _, info = env.step(np.zeros(layout.ACTION_DIM, np.float32))
            elif isinstance(u, SlideToFeatureTask):
                press = u.feature_xyz() - torch.tensor([0.0, 0.04 if k == 0 else 0.0, PRESS])
                servo_pad(u, press + torch.tensor([0.0, 0.0, 0.01]), 10)
                obs, info = servo_pad(u, press, 12)
            else:
                side = ARMS[int(u.segment_arm(k)[0])]
                goal = getattr(u, (seg.interaction or seg.focal)[0]).pose.p[0]
                obs, info = servo_tcp(u, side, goal + torch.tensor([0.0, 0.0, 0.06]), 25)
            touch = isinstance(u, SlideToFeatureTask)
            verb = "at work place" if seg.skill == "NAV" else "touching" if touch else "reaching"
            rows.append(frame_row(obs, info, f"{k}:{seg.name} {verb}", size))
        instruction = u.instructions[0]
    finally:
        env.close()
    picture = viz.grid(rows)
    bar = np.zeros((20, picture.shape[1], 3), np.uint8)
    caption = f'{task_id} seed {seed}: "{instruction}"'
    cv2.putText(bar, caption, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return np.concatenate([bar, picture], 0)


def main(argv: list[str] | None = None) -> list[Path]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="all", help="a task id or 'all'")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="runs/evidence")
    parser.add_argument("--size", type=int, default=160)
    args = parser.parse_args(argv)
    try:
        tasks = egr_ms.envs.TASK_IDS if args.task == "all" else (egr_ms.envs.check_task_id(args.task),)
    except ValueError as e:
        parser.error(str(e))
    paths = []
    for task_id in tasks:
        path = viz.write_png(Path(args.out) / f"{task_id}.png", task_strip(task_id, args.seed, args.size))
        print(f"wrote {path}")
        paths.append(path)
    return paths


if __name__ == "__main__":
    main()
