"""Scripted experts, one per task, and the command that measures their success.

Usage:
    python -m egr_ms.demos.experts [--task ID|all] [--seeds 50] [--first-seed 0]

Each expert is a batched phase machine over privileged state (``base.Expert``) driving the real action
space, so its demonstrations replay with the same controller. A task class names its expert (``EXPERT``,
beside the task in ``egr_ms.envs.tasks``); ``expert_class`` finds it. ``rollout`` runs one seeded episode.
"""

from __future__ import annotations

import importlib

import torch

from egr_ms.demos.experts.base import Expert


def expert_class(task_id: str) -> type[Expert]:
    """The expert class of ``task_id``, named by its task class (``SegmentedTask.EXPERT``, "module:Class") and
    imported on first use, so a task's expert module loads only when needed; a clear error for unknown tasks or
    ones without an expert yet."""
    from egr_ms.envs import TASKS, check_task_id

    spec = TASKS[check_task_id(task_id)].EXPERT
    try:
        module, name = spec.split(":")
        return getattr(importlib.import_module(module), name)
    except (ValueError, ModuleNotFoundError, AttributeError) as e:
        raise ValueError(f"no scripted expert for {task_id} (its EXPERT is {spec!r}): {e}") from e


def rollout(env, expert: Expert, seed: int, max_steps: int, on_step=None) -> dict:
    """Run one seeded episode of ``expert`` on the unwrapped ``env`` until success or ``max_steps``.

    ``on_step(obs, action, info)`` is called after every step (the collector records there). Returns
    ``success`` (bool), ``steps`` and the last ``segment``.
    """
    from egr_ms.envs import fresh_reset

    obs, info = fresh_reset(env, seed)
    expert.reset()
    steps = 0
    while steps < max_steps and not bool(info["success"].all()):
        action = expert.act()
        obs, _, _, _, info = env.step(action)
        steps += 1
        if on_step is not None:
            on_step(obs, action, info)
    return dict(success=bool(info["success"][0]), steps=steps, segment=int(info["segment"][0]))


def success_table(task_ids, seeds: range) -> dict[str, dict]:
    """Per task: successes over ``seeds`` (state observations: experts need no pictures) and mean steps."""
    import gymnasium as gym
    from mani_skill.utils.registration import REGISTERED_ENVS
    from tqdm import tqdm

    from egr_ms.progress import quiet

    out = {}
    for task_id in task_ids:
        env = gym.make(task_id, obs_mode="state_dict")
        u = env.unwrapped
        expert = expert_class(task_id)(u)
        horizon = REGISTERED_ENVS[task_id].max_episode_steps
        runs = [rollout(u, expert, s, horizon) for s in tqdm(seeds, desc=task_id, leave=False, disable=quiet())]
        env.close()
        ok = [r for r in runs if r["success"]]
        out[task_id] = dict(success=len(ok), episodes=len(runs),
                            mean_steps=float(torch.tensor([r["steps"] for r in ok]).float().mean()) if ok else 0.0,
                            failed_seeds=[s for s, r in zip(seeds, runs, strict=True) if not r["success"]])
    return out


def main(argv: list[str] | None = None) -> dict:
    import argparse

    import egr_ms.envs

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="all")
    parser.add_argument("--seeds", type=int, default=50)
    parser.add_argument("--first-seed", type=int, default=0)
    args = parser.parse_args(argv)
    try:
        tasks = egr_ms.envs.TASK_IDS if args.task == "all" else (egr_ms.envs.check_task_id(args.task),)
        for t in tasks:
            expert_class(t)
    except ValueError as e:
        parser.error(str(e))
    table = success_table(tasks, range(args.first_seed, args.first_seed + args.seeds))
    print(f"{'task':<22} {'success':>9} {'rate':>6} {'steps':>6}  failed seeds")
    for task_id, r in table.items():
        print(f"{task_id:<22} {r['success']:>4}/{r['episodes']:<4} {r['success'] / r['episodes']:6.0%} "
              f"{r['mean_steps']:6.0f}  {r['failed_seeds'][:10]}")
    return table
