"""How do touch slides fail? Closed-loop Clean trials of the touch benchmark segments, with the pad's track.

For each touch benchmark segment the policy drives from the segment's snapshot as in Suite 2 (replan every
``--stride`` steps). At every step we read the pad's signed distance to the feature along the slide axis
(``pad_to_feature``, negative: the feature is still ahead), whether the gel is pressed into the surface, how deep,
the pad's speed and the commanded right-arm action. Printed per trial: success, the start and final
``pad_to_feature``, how far the pad slid along +y, the share of steps pressed on the surface, the mean commanded
+y and z of the right arm while the feature is still ahead, whether the pad passed the feature, how far the base
moved and turned (the demos hold it still), the mean commanded action, and the gel's mean press depth and median
normal force over the trial's second half (the scripted press holds 1.2 mm, about 0.3 N on the compliant gel; at
2 mm the gel sits on its rigid backing, and the force is the arm's push, whose friction stalls a slide). These
separate the ways a slide can fail: never sliding, lifting off (pressed share low), stalling (slid little, pressed
deep), the base drifting the pad off its line, sliding past the feature, or stopping short.

Usage:
    python scripts/diagnosis/touch_diagnose.py --ckpt NAME=runs/quick/train/egr/policy.pt [--ckpt ...] [--out F.jsonl]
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
    p.add_argument("--ckpt", action="append", required=True, help="NAME=PATH, repeatable")
    p.add_argument("--stride", type=int, default=None)
    p.add_argument("--segments", type=int, default=None, help="first K touch benchmark segments")
    p.add_argument("--out", default=None, help="JSONL of per-trial results")
    p.add_argument("--z-floor", type=float, default=None,
                   help="an intervention: clamp the right arm's normalised z command to at least this (the demos' "
                        "slides command -0.0003 on average)")
    args = p.parse_args()
    bad = [c for c in args.ckpt if "=" not in c]
    if bad:
        p.error(f"--ckpt takes NAME=PATH, got {bad}")
    torch.set_num_threads(1)
    logging.getLogger("mani_skill").setLevel(logging.ERROR)

    import gymnasium as gym

    import egr_ms.envs  # noqa: F401
    from egr_ms import layout
    from egr_ms.demos.benchmark import load_benchmark
    from egr_ms.demos.dataset import state_vector
    from egr_ms.envs import restore
    from egr_ms.envs.room import wrap_angle
    from egr_ms.eval.policies import float_views
    from egr_ms.policy.runner import PolicyRunner

    segs = list(load_benchmark(kinds=("touch",)))[: args.segments]
    envs: dict[str, object] = {}
    rows = []
    for spec in args.ckpt:
        name, path = spec.split("=", 1)
        runner = PolicyRunner.load(path)
        stride = args.stride or runner.cfg.chunk // 2
        for seg in segs:
            if seg.task not in envs:
                envs[seg.task] = gym.make(seg.task, obs_mode="rgb+segmentation",
                                          control_mode="pd_ee_delta_pos").unwrapped
            env = envs[seg.task]
            obs = restore(env, seg)
            gen = torch.Generator().manual_seed(0)
            y0, base0 = float(env.agent.gel_centre()[0, 1]), env.agent.base_pose[0].clone()
            track, steps, success = [], 0, False
            while steps < seg.budget and not success:
                imgs = {s: obs["sensor_data"][s]["rgb"][:1] for s in layout.SENSORS}
                state = state_vector(obs["agent"])[:1]
                chunk = runner.predict(float_views(imgs, runner.sensors), state, env.instructions[:1],
                                       generator=gen)[0].clamp(-1, 1)
                if args.z_floor is not None:
                    chunk[:, layout.RIGHT_ARM.start + 2].clamp_(min=args.z_floor)
                for a in chunk[:stride]:
                    ahead = float(env.pad_to_feature()[0]) < 0
                    obs, _, _, _, _ = env.step(a[None])
                    steps += 1
                    success = bool(env.segment[0] > seg.index)
                    track.append(dict(d=float(env.pad_to_feature()[0]), on=bool(env.pad_on_surface()[0]),
                                      speed=float(env.pad_speed()[0]), ahead=ahead,
                                      indent=float(env.press_depth()[0]), force=float(env.agent.pad_force()[0]),
                                      ay=float(a[layout.RIGHT_ARM][1]), az=float(a[layout.RIGHT_ARM][2]),
                                      action=a.tolist()))
                    if success or steps >= seg.budget:
                        break
            d = np.array([t["d"] for t in track])
            before = [t for t in track if t["ahead"]] or track
            row = dict(run=name, segment=seg.id, success=success, steps=steps, budget=seg.budget,
                       start=round(float(d[0]), 4), final=round(float(d[-1]), 4),
                       slid=round(float(env.agent.gel_centre()[0, 1]) - y0, 4),
                       pressed=round(float(np.mean([t["on"] for t in track])), 3),
                       passed=bool((d >= 0).any()),
                       ay_ahead=round(float(np.mean([t["ay"] for t in before])), 4),
                       az_ahead=round(float(np.mean([t["az"] for t in before])), 4),
                       final_speed=round(track[-1]["speed"], 4),
                       base_moved=round(float(torch.linalg.norm(env.agent.base_pose[0, :2] - base0[:2])), 4),
                       base_turned=round(float(wrap_angle(env.agent.base_pose[0, 2] - base0[2]).abs()), 4),
                       action_mean=np.round(np.mean([t["action"] for t in track], 0), 4).tolist(),
                       indent_mm=round(1000 * float(np.mean([t["indent"] for t in track[len(track) // 2:]])), 2),
                       force_n=round(float(np.median([t["force"] for t in track[len(track) // 2:]])), 3))
            rows.append(row)
            print(json.dumps(row), flush=True)
    for name in dict.fromkeys(r["run"] for r in rows):
        rs = [r for r in rows if r["run"] == name]
        ay, az = np.mean([r["ay_ahead"] for r in rs]), np.mean([r["az_ahead"] for r in rs])
        print(f"{name}: success {np.mean([r['success'] for r in rs]):.0%} of {len(rs)}; median slid "
              f"{np.median([r['slid'] for r in rs]) * 100:.1f} cm; pressed {np.mean([r['pressed'] for r in rs]):.0%}"
              f" of steps; passed the feature in {sum(r['passed'] for r in rs)}; mean commanded +y / z while the "
              f"feature is ahead {ay:+.3f} / {az:+.3f}; indentation in the second half "
              f"{np.median([r['indent_mm'] for r in rs]):.2f} mm and normal force "
              f"{np.median([r['force_n'] for r in rs]):.2f} N (medians); base moved "
              f"{np.median([r['base_moved'] for r in rs]) * 100:.1f} cm and turned "
              f"{np.median([r['base_turned'] for r in rs]):.3f} rad (median)")
    if args.out:
        write_jsonl(args.out, rows)


if __name__ == "__main__":
    main()
