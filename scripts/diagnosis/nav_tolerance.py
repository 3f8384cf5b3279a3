"""Does the MAN expert still succeed when NAV stops anywhere inside a looser tolerance? (issue 13, item 1)

A NAV segment succeeds when the base is within ``pos_tol`` m and ``yaw_tol`` rad of its work place
(``SegmentedTask.base_near``). A looser tolerance is honest only if the next MAN segment can still be done from
anywhere inside it. For each task whose MAN segment follows a NAV one, the expert drives at the current tolerance;
when that NAV segment succeeds the base is moved to the work place plus an offset (a uniform point of the disk of
radius pos_tol and a uniform yaw in +-yaw_tol, or, ``boundary``, on the circle at +-yaw_tol: the worst case), and
the expert does the MAN segment from there within its budget.

Usage:
    python scripts/diagnosis/nav_tolerance.py --seeds 10 --tol 0.04,0.1 --tol 0.08,0.15 --tol 0.1,0.2 [--out FILE]

FetchDeliver's place follows carry_to_table with the cup in hand; moving the base moves the hand without the cup,
so only its pick (after drive_to_counter) is measured.
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import torch

from egr_ms.fileio import atomic_path

# task -> (NAV segment index, MAN segment index after it)
CASES = {
    "EGR-TidyBlock-v0": (0, 1),
    "EGR-PushBlock-v0": (0, 1),
    "EGR-ShelfReach-v0": (0, 1),
    "EGR-PressButton-v0": (0, 1),
    "EGR-FetchDeliver-v0": (0, 1),
    "EGR-CrossRoom-v0": (1, 2),
}


def trial(u, expert, seed: int, nav_k: int, man_k: int, pos_tol: float, yaw_tol: float, boundary: bool) -> bool:
    from egr_ms.envs import fresh_reset

    _, info = fresh_reset(u, seed)
    expert.reset()
    steps = 0
    while int(info["segment"][0]) <= nav_k and steps < 600:  # drive at the task's own tolerance
        _, _, _, _, info = u.step(expert.act())
        steps += 1
    if int(info["segment"][0]) != man_k:
        raise RuntimeError(f"{u.spec.id} seed {seed}: the expert did not finish NAV segment {nav_k}")
    rng = np.random.default_rng(seed)
    angle = rng.uniform(-math.pi, math.pi)
    r = pos_tol if boundary else pos_tol * math.sqrt(rng.uniform())
    dyaw = yaw_tol * rng.choice([-1.0, 1.0]) if boundary else rng.uniform(-yaw_tol, yaw_tol)
    goal = u.nav_goal(nav_k)[0]
    pose = torch.tensor([[goal[0] + r * math.cos(angle), goal[1] + r * math.sin(angle), goal[2] + dyaw]])
    u.agent.set_base_pose(pose)
    budget = u.SEGMENTS[man_k].budget
    for _ in range(budget):
        _, _, _, _, info = u.step(expert.act())
        if int(info["segment"][0]) > man_k:
            return True
    return False


def main(argv: list[str] | None = None) -> None:
    import gymnasium as gym
    from tqdm import tqdm

    import egr_ms.envs  # noqa: F401  (registers the tasks)
    from egr_ms.demos.experts import expert_class

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--first-seed", type=int, default=500)
    p.add_argument("--tol", action="append", required=True, help="POS,YAW (m, rad)")
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    tols = [tuple(float(v) for v in t.split(",")) for t in args.tol]
    lines = ["| task | MAN segment | " + " | ".join(f"{a:.2f} m, {b:.2f} rad: inside / boundary" for a, b in tols)
             + " |", "|" + " --- |" * (2 + len(tols))]
    totals = {t: [0, 0, 0] for t in tols}
    for task, (nav_k, man_k) in CASES.items():
        env = gym.make(task, obs_mode="state_dict")
        u = env.unwrapped
        expert = expert_class(task)(u)
        cells = []
        for tol in tols:
            seeds = range(args.first_seed, args.first_seed + args.seeds)
            inside = sum(trial(u, expert, s, nav_k, man_k, *tol, False) for s in tqdm(seeds, desc=f"{task} {tol}"))
            edge = sum(trial(u, expert, s, nav_k, man_k, *tol, True) for s in seeds)
            totals[tol][0] += inside
            totals[tol][1] += edge
            totals[tol][2] += args.seeds
            cells.append(f"{inside}/{args.seeds} / {edge}/{args.seeds}")
        lines.append(f"| {task} | {u.SEGMENTS[man_k].name} | " + " | ".join(cells) + " |")
        env.close()
    lines.append("| all | | " + " | ".join(f"{100 * a / n:.0f}% / {100 * b / n:.0f}%" for a, b, n in totals.values())
                 + " |")
    text = "\n".join(lines)
    print(text)
    if args.out:
        with atomic_path(args.out) as tmp, open(tmp, "w") as f:
            f.write(f"# python scripts/diagnosis/nav_tolerance.py --seeds {args.seeds} --first-seed {args.first_seed} "
                    + " ".join(f"--tol {a},{b}" for a, b in tols) + "\n\n" + text + "\n")


if __name__ == "__main__":
    main()
