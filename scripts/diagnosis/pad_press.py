"""Force against depth: the tactile pad pressed on a flat face, step by step, rigid pad against compliant pad.

The pad is servoed (``servo_pad``, privileged) 1 cm over the flat probe of EGR-SensorCheck-v0, then to a commanded
press depth (the undeformed gel surface's target below the face) in steps; after each step has settled it records
the depth the gel surface reached (from the pad's pose), the gel's compression (the sprung slab's travel), the
normal force PhysX reports on the pad, and the indentation the tactile image shows (the pad camera's depth, as
``egr_ms.envs.tactile`` reads it: the mean over the pressed pixels). Writes a markdown table and a PNG.

``--slides OUT.png``: also a contact sheet of what the pad feels on a slide: the scripted expert of every touch task
(seed 0, the compliant pad), the tactile image at evenly spaced frames of its slide segment and on its last frames,
each with the tactile evidence E, the press depth and the normal force.

Usage:
    python scripts/diagnosis/pad_press.py [--out results/touch_pad/press_curve] [--slides results/touch_pad/slides.png]
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np
import torch

DEPTHS_MM = np.round(np.arange(0.0, 3.51, 0.25), 2)


def press_curve(robot: str) -> list[dict]:
    import gymnasium as gym

    from egr_ms.envs.scripted import press_flat_face

    env = gym.make("EGR-SensorCheck-v0", obs_mode="rgb+segmentation", robot_uids=robot)
    env.reset(seed=0)
    rows = [dict(robot=robot, **r) for r in press_flat_face(env.unwrapped, DEPTHS_MM)]
    env.close()
    return rows


def slide_row(task: str, seed: int = 0, frames: int = 10, size: int = 96) -> list[np.ndarray]:
    """Tiles of the tactile image over the expert's slide on ``task``, labelled with E, depth and force."""
    import gymnasium as gym
    from mani_skill.utils.registration import REGISTERED_ENVS

    from egr_ms import layout, viz
    from egr_ms.demos.experts import expert_class, rollout

    env = gym.make(task)
    u = env.unwrapped
    seen = []

    def on_step(obs, action, info):
        if int(info["segment"][0]) == 1 or bool(info["success"][0]):
            seen.append((viz.to_numpy_image(obs["sensor_data"][layout.TACTILE]["rgb"]),
                         float(info["evidence"][0, layout.SENSORS.index(layout.TACTILE)]),
                         1000 * float(u.press_depth()[0]), float(u.agent.pad_force()[0])))

    rollout(u, expert_class(task)(u), seed, REGISTERED_ENVS[task].max_episode_steps, on_step)
    env.close()
    picks = sorted(set(np.linspace(0, len(seen) - 1, frames).round().astype(int).tolist()))
    def caption(text: str) -> np.ndarray:  # a caption bar alone
        return viz.label(np.zeros((0, size, 3), np.uint8), text)

    tiles = [np.concatenate([viz.label(np.zeros((size, size, 3), np.uint8), task.removeprefix("EGR-")),
                             caption("depth, force")])]
    for i in picks:
        img, e, depth, force = seen[i]
        tiles.append(np.concatenate([viz.label(viz.upscale(img, size), f"t{i} E {e:.2f}"),
                                     caption(f"{depth:.2f}mm {force:.2f}N")]))
    return tiles


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="results/touch_pad/press_curve", help="writes OUT.md and OUT.png")
    p.add_argument("--slides", default=None, help="also the contact sheet of the touch tasks' slides (a PNG path)")
    args = p.parse_args()
    torch.set_num_threads(1)
    logging.getLogger("mani_skill").setLevel(logging.ERROR)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from egr_ms.envs import robot as R
    from egr_ms.envs.robot_urdf import GEL_TRAVEL, RIGID_PAD_UID, ROBOT_UID

    curves = {ROBOT_UID: press_curve(ROBOT_UID), RIGID_PAD_UID: press_curve(RIGID_PAD_UID)}
    names = {ROBOT_UID: f"compliant ({R.GEL_STIFFNESS:g} N/m, {R.GEL_DAMPING:g} N s/m)", RIGID_PAD_UID: "rigid"}
    lines = [f"Flat-face press, EGR-SensorCheck-v0 seed 0; gel travel {1000 * GEL_TRAVEL:g} mm. Depths are of the "
             "undeformed gel surface below the face.", "",
             "| pad | commanded depth | reached depth | gel compression | normal force | image indentation "
             "(mean over pressed pixels) | pressed share of the image |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for robot, rows in curves.items():
        for r in rows:
            lines.append(f"| {names[robot]} | {r['commanded_mm']:.2f} mm | {r['surface_depth_mm']:.2f} mm | "
                         f"{r['compression_mm']:.2f} mm | {r['force_n']:.2f} N | {r['image_indent_mm']:.2f} mm | "
                         f"{r['pressed_fraction']:.0%} |")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for robot, rows in curves.items():
        force = [r["force_n"] for r in rows]
        axes[0].plot([r["commanded_mm"] for r in rows], force, "o-", label=names[robot])
        axes[1].plot(force, [r["image_indent_mm"] for r in rows], "o-", label=names[robot])
    axes[0].axvline(1000 * GEL_TRAVEL, color="grey", ls=":", lw=1)
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_yscale("symlog", linthresh=0.1)
    axes[0].set_ylim(bottom=0)
    axes[1].set_xscale("symlog", linthresh=0.1)
    axes[0].set(xlabel="commanded press depth (mm)", ylabel="normal force (N)",
                title="force against depth (dotted: the backing)")
    axes[1].set(xlabel="normal force (N)", ylabel="indentation in the tactile image (mm)",
                title="what the pad shows against the force")
    fig.tight_layout()
    fig.savefig(out.with_suffix(".png"), dpi=110)
    if args.slides:
        from egr_ms import viz
        from egr_ms.envs import TOUCH_TASK_IDS

        print(f"wrote {viz.write_png(args.slides, viz.grid([slide_row(t) for t in TOUCH_TASK_IDS]))}")


if __name__ == "__main__":
    main()
