"""How robust is a touch slide to a press bias? The scripted expert with a constant z bias on its right arm.

The policies that fail touch slides command the arm a little further down than the demos do (results/diagnosis,
sections 14-15). This replays the scripted expert of every touch task with a constant bias added to its normalised
right-arm z command (1 = 3 cm per step), on a pad model (``--robot``: the compliant pad of ``egr_ms.envs.robot``,
or the rigid pad it replaced), and records per episode: success, how far the gel slid along +y, how deep the gel
was pressed (from the pad's pose: the surface height minus the undeformed gel surface) and the normal force on the
pad during the slide, how far the base moved, and how many steps of the slide the gel stood still while the
expert's goal moved on (it caught on something) and the fastest step (a slip after a catch). One JSONL row per
episode, flushed as it finishes; a re-run skips the rows already there. Prints and writes a markdown table
(``--table``).

Usage: python scripts/diagnosis/touch_bias.py [--robot egr_bimanual|egr_bimanual_rigid_pad] [--seeds 20]
                                    [--out results/touch_pad/bias.jsonl] [--table results/touch_pad/bias.md]
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import numpy as np
import torch

BIASES = (0.0, -0.002, -0.005, -0.011, 0.002)
DEMO_SLIDE_Z = -0.0003  # the rigid-pad demos' mean right-arm z command on the slides (diagnosis section 14)


def run_episode(env, expert, seed: int, bias: float, horizon: int, open_loop: bool = False) -> dict:
    """One seeded expert episode with ``bias`` added to the right arm's z command; the slide's measurements.

    ``open_loop``: on the slide the z command is the bias alone (plus the demos' mean slide command), as a policy
    that has learnt a constant press command rather than the expert's servo to a depth."""
    from egr_ms import layout
    from egr_ms.envs import fresh_reset

    fresh_reset(env, seed)
    expert.reset()
    agent, z = env.agent, layout.ARM_SLICES["right"].start + 2
    gel0, base0 = agent.gel_centre()[0].clone(), agent.base_pose[0].clone()
    depth, force, speed, info, steps = [], [], [], {"success": torch.zeros(1, dtype=torch.bool)}, 0
    while steps < horizon and not bool(info["success"][0]):
        action = expert.act()
        if open_loop and int(env.segment[0]) == 1 and int(expert.phase[0]) >= 2:
            action[:, z] = DEMO_SLIDE_Z
        action[:, z] += bias
        sliding = int(expert.phase[0]) == 2  # the expert's slide goal is moving
        _, _, _, _, info = env.step(action)
        steps += 1
        if int(info["segment"][0]) == 1:  # the slide
            depth.append(float(env.press_depth()[0]))
            force.append(float(agent.pad_force()[0]))
            if sliding:
                speed.append(float(env.pad_speed()[0]))
    moving = np.array(speed[3:])  # past the start of the slide: a stop here is the gel catching on something
    moved = agent.base_pose[0] - base0
    return dict(success=bool(info["success"][0]), steps=steps, segment=int(info["segment"][0]),
                slid=float(agent.gel_centre()[0, 1] - gel0[1]), base_moved=float(torch.linalg.norm(moved[:2])),
                press_depth_mm=1000 * float(np.median(depth)) if depth else None,
                max_press_depth_mm=1000 * float(np.max(depth)) if depth else None,
                normal_force_n=float(np.median(force)) if force else None,
                max_normal_force_n=float(np.max(force)) if force else None,
                stopped_steps=int((moving < env.STILL_SPEED).sum()), fastest_slide_speed=float(moving.max(initial=0.0)))


def _median(rs: list[dict], key: str, scale: float = 1.0) -> str:
    v = [r[key] for r in rs if r.get(key) is not None]
    return f"{scale * float(np.median(v)):.2f}" if v else "-"


def _max(rs: list[dict], key: str) -> str:
    v = [r[key] for r in rs if r.get(key) is not None]
    return f"{float(np.max(v)):.2f}" if v else "-"


def table(rows: list[dict]) -> str:
    """Markdown: per pad, mode, task and bias, success and the medians of distance slid, press depth and force."""
    out = ["| pad | z command on the slide | task | z bias | success | slid (median) | press depth (median / max) "
           "| normal force (median / max) | base moved (median) | slides with a stop / fastest step |",
           "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]

    def key(r):
        return r["robot"], r["stiffness"] or 0.0, r.get("edge_radius") or 0.0, r["mode"], r["task"], r["bias"]

    for k in sorted({key(r) for r in rows}, key=lambda k: (k[0], k[1], -k[2], k[3], k[4], -k[5])):
        _, stiff, edge, mode, task, bias = k
        edges = f"{1000 * edge:g} mm round" if edge else "square"
        pad = f"compliant, {stiff:g} N/m, {edges} edges" if stiff else "rigid"
        rs = [r for r in rows if key(r) == k]
        out.append(f"| {pad} | {mode} | {task} | {bias:+.3f} | {sum(r['success'] for r in rs)}/{len(rs)} | "
                   f"{_median(rs, 'slid', 100)} cm | {_median(rs, 'press_depth_mm')} / "
                   f"{_max(rs, 'max_press_depth_mm')} mm | {_median(rs, 'normal_force_n')} / "
                   f"{_max(rs, 'max_normal_force_n')} N | {_median(rs, 'base_moved', 100)} cm | "
                   f"{sum(r.get('stopped_steps', 0) > 0 for r in rs)} / {_max(rs, 'fastest_slide_speed')} m/s |")
    return "\n".join(out)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robot", action="append", default=None, help="robot uid, repeatable (default: both pads)")
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--biases", default=",".join(str(b) for b in BIASES))
    p.add_argument("--stiffness", type=float, default=None, help="gel spring (N/m; default robot.GEL_STIFFNESS)")
    p.add_argument("--task", action="append", default=None, help="touch task id, repeatable (default: all)")
    p.add_argument("--open-loop", action="store_true", help="the slide's z command is constant (see run_episode)")
    p.add_argument("--out", default="results/touch_pad/bias.jsonl")
    p.add_argument("--table", default="results/touch_pad/bias.md")
    args = p.parse_args()
    torch.set_num_threads(1)
    logging.getLogger("mani_skill").setLevel(logging.ERROR)

    import gymnasium as gym
    from mani_skill.utils.registration import REGISTERED_ENVS
    from tqdm import tqdm

    from egr_ms.demos.experts import expert_class
    from egr_ms.envs import TOUCH_TASK_IDS
    from egr_ms.envs import robot as R
    from egr_ms.envs.robot_urdf import GEL_EDGE_RADIUS, ROBOT_UID, ROBOT_UIDS
    from egr_ms.fileio import write_jsonl

    if args.stiffness is not None:
        R.GEL_STIFFNESS = args.stiffness  # read when the agent is built
    stiffness = R.GEL_STIFFNESS
    robots = args.robot or list(ROBOT_UIDS)
    bad = [r for r in robots if r not in ROBOT_UIDS]
    if bad:
        p.error(f"unknown robot {bad}; choose from {list(ROBOT_UIDS)} (default {ROBOT_UID})")
    biases = [float(b) for b in args.biases.split(",")]
    out = Path(args.out)
    rows = [json.loads(line) for line in out.read_text().splitlines()] if out.exists() else []
    mode = "open-loop" if args.open_loop else "expert"
    done = {(r["robot"], r["stiffness"], r.get("edge_radius"), r["mode"], r["task"], r["bias"], r["seed"])
            for r in rows}
    for robot in robots:
        k = stiffness if robot == ROBOT_UID else None  # the rigid pad has no spring
        edge = GEL_EDGE_RADIUS if robot == ROBOT_UID else None
        for task in args.task or TOUCH_TASK_IDS:
            todo = [(b, s) for b in biases for s in range(args.seeds) if (robot, k, edge, mode, task, b, s) not in done]
            if not todo:
                continue
            env = gym.make(task, obs_mode="state_dict", robot_uids=robot)
            u = env.unwrapped
            expert = expert_class(task)(u)
            horizon = REGISTERED_ENVS[task].max_episode_steps
            for bias, seed in tqdm(todo, desc=f"{robot} {task}"):
                rows.append(dict(robot=robot, stiffness=k, edge_radius=edge, mode=mode, task=task, bias=bias, seed=seed,
                                 **run_episode(u, expert, seed, bias, horizon, args.open_loop)))
                write_jsonl(out, rows)  # atomic, per episode
            env.close()
    text = table(rows)
    print(text)
    Path(args.table).write_text(text + "\n")


if __name__ == "__main__":
    main()
