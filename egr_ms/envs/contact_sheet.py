"""Contact sheet of every sensor: RGB and segmentation of the three cameras and the tactile pad.

Usage:
    python -m egr_ms.envs.contact_sheet [--out runs/sensors.png] [--size 160]

Rows: the robot at rest, then the right gripper's pad pressed on the flat, edge and bump probes of
``EGR-SensorCheck-v0``. Columns: each sensor's RGB picture and its segmentation (ids coloured by a fixed hash).
"""

from __future__ import annotations

import argparse
import logging

import gymnasium as gym
import numpy as np
import torch

from egr_ms import layout, viz
from egr_ms.envs.scripted import servo_pad
from egr_ms.envs.touch_task import PRESS

log = logging.getLogger(__name__)


def sensor_row(obs: dict, title: str, size: int) -> list[np.ndarray]:
    row = []
    for name in layout.SENSORS:
        data = obs["sensor_data"][name]
        rgb = viz.to_numpy_image(data["rgb"])
        seg = viz.colorize_segmentation(viz.to_numpy_image(data["segmentation"]))
        row.append(viz.label(viz.upscale(rgb, size), f"{title}: {name}"))
        row.append(viz.label(viz.upscale(seg, size), f"{name} seg"))
    return row


def make_contact_sheet(out: str, size: int = 160, seed: int = 0) -> str:
    env = gym.make("EGR-SensorCheck-v0")
    try:
        u = env.unwrapped
        obs, _ = env.reset(seed=seed)
        rows = [sensor_row(obs, "rest", size)]
        for probe in ("flat", "edge", "bump"):
            obs, _ = env.reset(seed=seed)
            p = torch.tensor(u.probe_pose(probe).p, dtype=torch.float32)
            servo_pad(u, p + torch.tensor([0, 0, 0.03]), steps=25)
            obs, _ = servo_pad(u, p - torch.tensor([0, 0, PRESS]), steps=25)
            contact = bool(obs["extra"]["tactile_contact"][0])
            rows.append(sensor_row(obs, f"{probe} {'contact' if contact else 'no contact'}", size))
    finally:
        env.close()
    viz.write_png(out, viz.grid(rows))
    return out


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="runs/sensors.png")
    parser.add_argument("--size", type=int, default=160, help="pixels per tile")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    path = make_contact_sheet(args.out, args.size, args.seed)
    print(f"wrote {path}")
    return path


if __name__ == "__main__":
    main()
