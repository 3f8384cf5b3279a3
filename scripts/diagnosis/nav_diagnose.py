"""Why do NAV rollouts fail? Closed-loop NAV trials with the expert's label at every visited state.

For each NAV benchmark segment (or each training episode's first NAV segment with ``--train-seeds``), the policy
drives from the segment's snapshot as in Suite 2 (replan every ``--stride`` steps); at every visited state the
scripted expert's base command (``drive_action`` toward the work place) is computed too. Printed per trial: success,
closest and final distance, final yaw error, and the base-action error against the expert's label in the first
and the later part of the trial (if the error grows once the policy has left the demonstrations' states, the
failure is covariate shift; if it is large from the start, it is not).

Usage: python scripts/diagnosis/nav_diagnose.py --ckpt runs/quick/train/vanilla/policy.pt [--stride 8] [--train-seeds 5]
"""

from __future__ import annotations

import argparse
import json
import logging

import numpy as np
import torch

from egr_ms.fileio import write_jsonl


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--ckpt", required=True)
    p.add_argument("--stride", type=int, default=None)
    p.add_argument("--segments", type=int, default=None, help="first K NAV benchmark segments")
    p.add_argument("--train-seeds", type=int, default=0, help="use the first NAV segment of training seeds 0..K-1")
    p.add_argument("--tasks", default=None)
    p.add_argument("--out", default=None, help="JSONL of per-trial results")
    p.add_argument("--expert", action="store_true", help="drive with the expert instead (sanity check)")
    args = p.parse_args()
    torch.set_num_threads(1)
    logging.getLogger("mani_skill").setLevel(logging.ERROR)

    import gymnasium as gym

    import egr_ms.envs  # noqa: F401
    from egr_ms import layout
    from egr_ms.demos.benchmark import load_benchmark
    from egr_ms.demos.dataset import state_vector
    from egr_ms.demos.experts.base import drive_action
    from egr_ms.envs import fresh_reset, restore
    from egr_ms.envs.room import wrap_angle
    from egr_ms.eval.policies import float_views
    from egr_ms.policy.runner import PolicyRunner

    runner = PolicyRunner.load(args.ckpt)
    stride = args.stride or runner.cfg.chunk // 2
    tasks = args.tasks.split(",") if args.tasks else None
    if args.train_seeds:
        segs = []
        for task in tasks or egr_ms.envs.TASK_IDS:
            env = gym.make(task, obs_mode="rgb+segmentation", control_mode="pd_ee_delta_pos").unwrapped
            if not any(s.skill == "NAV" for s in env.SEGMENTS):
                env.close()
                continue
            env.close()
            segs += [(task, seed, 0) for seed in range(args.train_seeds)]
    else:
        segs = [(s.task, s, s.index) for s in load_benchmark(kinds=("NAV",), tasks=tasks)][: args.segments]
    envs: dict[str, object] = {}
    rows = []
    for task, src, k in segs:
        if task not in envs:
            envs[task] = gym.make(task, obs_mode="rgb+segmentation", control_mode="pd_ee_delta_pos").unwrapped
        env = envs[task]
        if isinstance(src, int):
            obs, _ = fresh_reset(env, src)
            budget, name = env.SEGMENTS[0].budget, f"{task}_train{src}"
        else:
            obs = restore(env, src)
            budget, name = src.budget, src.id
        goal = env.nav_goal(k)
        gen = torch.Generator().manual_seed(0)
        d0 = float(torch.linalg.norm(env.agent.base_pose[0, :2] - goal[0, :2]))
        errs, dists, steps, success = [], [], 0, False
        while steps < budget and not success:
            imgs = {s: obs["sensor_data"][s]["rgb"][:1] for s in layout.SENSORS}
            state = state_vector(obs["agent"])[:1]
            chunk = runner.predict(float_views(imgs, runner.sensors), state, env.instructions[:1],
                                   generator=gen)[0].clamp(-1, 1)
            for a in chunk[:stride]:
                label = drive_action(env, goal)[0]
                errs.append(float(((a[layout.BASE] - label) ** 2).mean()))
                act = a.clone()
                if args.expert:
                    act[layout.BASE] = label
                obs, _, _, _, info = env.step(act[None])
                steps += 1
                dists.append(float(torch.linalg.norm(env.agent.base_pose[0, :2] - goal[0, :2])))
                success = bool(env.segment[0] > k)
                if success or steps >= budget:
                    break
        yaw = float(wrap_angle(env.agent.base_pose[0, 2] - goal[0, 2]).abs())
        n = len(errs)
        row = dict(segment=name, success=success, steps=steps, budget=budget, start_dist=round(d0, 3),
                   closest=round(min(dists), 3), final_dist=round(dists[-1], 3), final_yaw=round(yaw, 3),
                   err_first=round(float(np.mean(errs[: max(1, n // 4)])), 4),
                   err_late=round(float(np.mean(errs[n // 4:] or errs)), 4))
        rows.append(row)
        print(json.dumps(row), flush=True)
    sr = np.mean([r["success"] for r in rows])
    closest = np.median([r["closest"] for r in rows])
    print(f"NAV success {sr:.1%} over {len(rows)} trials; median closest {closest:.2f} m;"
          f" median final {np.median([r['final_dist'] for r in rows]):.2f} m; mean err first/late "
          f"{np.mean([r['err_first'] for r in rows]):.4f} / {np.mean([r['err_late'] for r in rows]):.4f}")
    if args.out:
        write_jsonl(args.out, rows)


if __name__ == "__main__":
    main()
