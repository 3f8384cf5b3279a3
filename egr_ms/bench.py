"""Benchmarks: readable tables, and with ``--json`` a last line holding one JSON object of the figures.

Usage:
    python -m egr_ms.bench env [--steps 200] [--json]
    python -m egr_ms.bench tasks [--steps 100] [--json]
    python -m egr_ms.bench collect [--json]
    python -m egr_ms.bench train [--json]
    python -m egr_ms.bench eval [--json]

``env``: median (of 3 runs) control steps per second of our robot with all four sensors (head, two wrists, tactile;
rgb+segmentation) on this machine, and in the same run ManiSkill's stock ``TwoRobotPickCube-v1`` with two
``panda_wristcam`` robots (3 cameras at the same 64x64 resolution). Keys: ``ours_steps_per_s``,
``stock_steps_per_s``, ``ratio``, plus ``ours_vec2_env_steps_per_s`` (two AsyncVectorEnv workers).

``tasks``: control steps per second of every benchmark task with all sensors and its evidence hook, under
seeded random actions. ``--json``: an object mapping task id to steps/s.

``collect``: demonstration collection (expert, every sensor rendered, evidence, HDF5 writes) in recorded frames per
second of wall time, with one and with two worker processes, on the same episodes (PushBlock and TidyBlock seeds
into temporary folders; the two-worker figure includes starting the workers). Keys: ``frames_per_s_1``,
``frames_per_s_2``, ``speedup``.

``train``: median optimizer-step time of vanilla, EGR (importance-sampled, the paper's estimator) and EGR with the
full sum over sensors at the same batch, and the inference latency of a policy of each method
(``egr_ms.train.speed``). Keys include ``egr_over_vanilla``, ``fullsum_over_vanilla``,
``inference_egr_over_vanilla``.

``eval``: Suite 2 rollouts (an untrained policy of the quick profile's size, so every trial runs its whole horizon
budget; Clean; stride 8 of a 16-step chunk) on the two TidyBlock MAN segments, 4 trials each, in env-steps
(control steps) per second and trials per minute, with 1 env in this process, 2 envs in this process and 2 worker
processes. Each configuration first runs one warm-up trial per env (building the task env, not timed). Keys:
``env_steps_per_s_<config>``, ``trials_per_min_<config>`` for configs ``sync1``, ``sync2``, ``async2``, and
``env_steps`` (per configuration).
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np
import torch


def steps_per_second(env: gym.Env, steps: int, warmup: int = 5, seed: int = 0) -> float:
    """Control steps per second under seeded random actions (a reset is not counted)."""
    env.reset(seed=seed)
    env.action_space.seed(seed)
    for _ in range(warmup):
        env.step(env.action_space.sample())
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step(env.action_space.sample())
    return steps / (time.perf_counter() - t0)


def median_rate(env: gym.Env, steps: int, repeats: int = 3, warmup: int = 5) -> float:
    """Median of ``repeats`` measurements: software rendering on a shared 2-core machine is noisy."""
    return float(np.median([steps_per_second(env, steps, warmup, seed=k) for k in range(repeats)]))


def bench_env(steps: int = 200, vec: bool = True) -> dict:
    import egr_ms.envs  # noqa: F401
    from egr_ms.envs.vector import make_vec_env

    torch.manual_seed(0)
    ours = gym.make("EGR-SensorCheck-v0", obs_mode="rgb+segmentation")
    n_sensors = len(ours.unwrapped.scene.sensors)
    ours_sps = median_rate(ours, steps)
    ours.close()
    stock = gym.make("TwoRobotPickCube-v1", robot_uids=("panda_wristcam", "panda_wristcam"),
                     obs_mode="rgb+segmentation", sensor_configs=dict(width=64, height=64))
    n_stock = len(stock.unwrapped.scene.sensors)
    stock_sps = median_rate(stock, max(10, steps // 20), warmup=2)
    stock.close()
    out = dict(ours_steps_per_s=ours_sps, stock_steps_per_s=stock_sps, ratio=ours_sps / stock_sps,
               ours_sensors=n_sensors, stock_sensors=n_stock)
    if vec:
        venv = make_vec_env("EGR-SensorCheck-v0", 2)
        out["ours_vec2_env_steps_per_s"] = 2 * median_rate(venv, steps // 2)
        venv.close()
    return out


def bench_tasks(steps: int = 100) -> dict:
    import egr_ms.envs

    out = {}
    for task_id in egr_ms.envs.TASK_IDS:
        env = gym.make(task_id)
        out[task_id] = median_rate(env, steps)
        env.close()
    return out


def bench_collect(episodes: int = 4) -> dict:
    import tempfile

    from egr_ms.demos.collect import collect

    tasks = ["EGR-PushBlock-v0", "EGR-TidyBlock-v0"]
    out = {}
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as tmp:
            summary = collect(tasks, episodes, seed=0, out=tmp, num_workers=workers, progress=False)
        frames = sum(summary[t]["new_frames"] for t in tasks)
        out[f"frames_per_s_{workers}"] = frames / summary["_wall_seconds"]
        out["frames"] = frames
    out["speedup"] = out["frames_per_s_2"] / out["frames_per_s_1"]
    return out


def bench_eval(trials: int = 4) -> dict:
    import tempfile
    from pathlib import Path

    from egr_ms.demos.benchmark import load_benchmark
    from egr_ms.eval.policies import ENV_IMAGE_SIZES, load_policies, untrained_checkpoint
    from egr_ms.eval.regimes import CLEAN
    from egr_ms.eval.rollout import make_trial_vector
    from egr_ms.eval.suite2 import Suite2Config, run_policy

    torch.set_num_threads(1)
    segs = [s for s in load_benchmark(kinds=("MAN",)) if s.task == "EGR-TidyBlock-v0"][:2]
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        ckpt = untrained_checkpoint(Path(tmp) / "policy.pt", [s.instruction for s in segs])
        pol = load_policies([str(ckpt)])[0]
        for label, n, vector in (("sync1", 1, "sync"), ("sync2", 2, "sync"), ("async2", 2, "async")):
            cfg = Suite2Config(trials=trials, num_envs=n, vector=vector)
            venv = make_trial_vector(n, 8, ENV_IMAGE_SIZES, vector)
            try:
                list(run_policy(pol, [(segs[0], CLEAN, 1000 + i) for i in range(n)], venv, 8, cfg, Path(tmp)))
                todo = [(s, CLEAN, k) for s in segs for k in range(trials)]
                t0 = time.perf_counter()
                recs = list(run_policy(pol, todo, venv, 8, cfg, Path(tmp)))
                wall = time.perf_counter() - t0
            finally:
                venv.close()
            steps = sum(r["steps"] for r in recs)
            out[f"env_steps_per_s_{label}"] = steps / wall
            out[f"trials_per_min_{label}"] = 60.0 * len(recs) / wall
            out["env_steps"] = steps
    return out


def _print_table(title: str, rows: list[tuple[str, str]]) -> None:
    width = max(len(k) for k, _ in rows)
    print(title)
    for k, v in rows:
        print(f"  {k.ljust(width)}  {v}")


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("name", choices=["env", "tasks", "collect", "train", "eval"], help="which benchmark")
    parser.add_argument("--steps", type=int, default=None, help="steps per measurement (env 200, tasks 100)")
    parser.add_argument("--no-vec", action="store_true", help="skip the two-worker AsyncVectorEnv figure")
    parser.add_argument("--json", action="store_true", help="end with one JSON line of the figures")
    args = parser.parse_args(argv)
    if args.name == "tasks":
        res = bench_tasks(args.steps or 100)
        _print_table("Task step rate on this machine (all sensors + evidence, random actions), steps/s",
                     [(k, f"{v:.1f}") for k, v in res.items()])
    if args.name == "train":
        from egr_ms.train.speed import bench_train

        res = bench_train()
        _print_table(f"Training step on this CPU (quick-profile policy, batch {res['batch']}, {res['threads']} thread)",
                     [("vanilla step, s", f"{res['vanilla_step_s']:.3f}"),
                      ("EGR step (importance-sampled), s", f"{res['egr_step_s']:.3f}"),
                      ("EGR step (full sum, 2|M|+1 passes), s", f"{res['fullsum_step_s']:.3f}"),
                      ("EGR / vanilla", f"{res['egr_over_vanilla']:.2f}x  (target <= 2.8x)"),
                      ("full sum / vanilla", f"{res['fullsum_over_vanilla']:.2f}x"),
                      ("inference vanilla / moddrop / egr, ms", " / ".join(f"{1e3 * v:.1f}"
                                                                          for v in res["inference_s"].values())),
                      ("inference EGR / vanilla", f"{res['inference_egr_over_vanilla']:.3f}x")])
    if args.name == "collect":
        res = bench_collect()
        _print_table(f"Demonstration collection on this machine ({res['frames']} frames, all sensors, HDF5)",
                     [("1 worker, frames/s", f"{res['frames_per_s_1']:.1f}"),
                      ("2 workers, frames/s", f"{res['frames_per_s_2']:.1f}"),
                      ("speedup", f"{res['speedup']:.2f}x")])
    if args.name == "eval":
        res = bench_eval()
        _print_table(f"Suite 2 rollouts on this machine ({res['env_steps']} env-steps per configuration, all sensors)",
                     [(f"{label}, env-steps/s | trials/min", f"{res[f'env_steps_per_s_{key}']:.1f} | "
                       f"{res[f'trials_per_min_{key}']:.1f}")
                      for key, label in (("sync1", "1 env, in process"), ("sync2", "2 envs, in process"),
                                         ("async2", "2 worker processes"))])
    if args.name == "env":
        res = bench_env(args.steps or 200, vec=not args.no_vec)
        rows = [
            (f"ours ({res['ours_sensors']} sensors), steps/s", f"{res['ours_steps_per_s']:.1f}"),
            (f"stock TwoRobotPickCube-v1 ({res['stock_sensors']} cameras), steps/s",
             f"{res['stock_steps_per_s']:.2f}"),
            ("ratio ours / stock", f"{res['ratio']:.1f}x  (target >= 20x, ours >= 30 steps/s)"),
        ]
        if "ours_vec2_env_steps_per_s" in res:
            rows.append(("ours, 2 AsyncVectorEnv workers, env-steps/s", f"{res['ours_vec2_env_steps_per_s']:.1f}"))
        _print_table("Env step rate on this machine (rgb+segmentation, 64x64 cameras, tactile 32x32)", rows)
    if args.json:
        print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in res.items()}))
    return res


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
