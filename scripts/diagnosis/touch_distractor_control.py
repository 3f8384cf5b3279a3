"""Do RealDistractor's actors block a touch slide physically? The scripted expert as the control (issue 16, item 4).

The experts act on privileged state, never on pictures, so distractors cannot distract them: a slide the expert
fails with the actors in place and does without them is blocked. For each touch task and seed, the expert runs the
episode; when the slide segment starts, the distractors are placed (one of the placements, or none), and the expert
gets the slide's budget to finish it. A learned policy's outcome changes under a placement the expert passes are
then the policy's, not the scene's.

Usage:
    python scripts/diagnosis/touch_distractor_control.py --seeds 10 [--first-seed 100000] [--out FILE]
"""

from __future__ import annotations

import argparse

from egr_ms.fileio import atomic_path

# (placement, camera) pairs measured; None: no distractors (the control's Clean)
PLACEMENTS = {"none": None, "head camera": ("camera", "head"), "right wrist camera": ("camera", "right_wrist"),
              "beside, right wrist": ("beside", "right_wrist")}


def trial(u, expert, seed: int, placement: tuple[str, str] | None) -> bool:
    """One expert slide from ``seed``'s episode, with the distractors placed as the slide starts."""
    from egr_ms.envs import fresh_reset

    _, info = fresh_reset(u, seed)
    expert.reset()
    slide = max(k for k, s in enumerate(u.SEGMENTS) if s.touch == "rich")
    steps = 0
    while int(info["segment"][0]) < slide and steps < 400:
        _, _, _, _, info = u.step(expert.act())
        steps += 1
    if int(info["segment"][0]) != slide:
        raise RuntimeError(f"{u.spec.id} seed {seed}: the expert did not reach the slide")
    if placement is not None:
        u.place_distractors(placement[0], camera=placement[1], count=2, seed=seed)
    for _ in range(u.SEGMENTS[slide].budget):
        _, _, _, _, info = u.step(expert.act())
        if bool(info["success"][0]):
            return True
    return False


def main(argv: list[str] | None = None) -> None:
    import gymnasium as gym
    from tqdm import tqdm

    from egr_ms.demos.experts import expert_class
    from egr_ms.envs import TOUCH_TASK_IDS

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--first-seed", type=int, default=100_000)
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    lines = ["| task | " + " | ".join(PLACEMENTS) + " |", "|" + " --- |" * (1 + len(PLACEMENTS))]
    for task in TOUCH_TASK_IDS:
        env = gym.make(task, obs_mode="rgb+segmentation", control_mode="pd_ee_delta_pos")
        u = env.unwrapped
        expert = expert_class(task)(u)
        cells = []
        for name, placement in PLACEMENTS.items():
            ok = sum(trial(u, expert, s, placement) for s in tqdm(seeds, desc=f"{task} {name}"))
            cells.append(f"{ok}/{len(seeds)}")
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
        env.close()
    text = "\n".join(lines)
    print(text)
    if args.out:
        with atomic_path(args.out) as tmp, open(tmp, "w") as f:
            f.write(f"# python scripts/diagnosis/touch_distractor_control.py --seeds {args.seeds} --first-seed "
                    f"{args.first_seed}\n\nScripted expert's slide success with the distractors placed as the slide "
                    f"starts.\n\n{text}\n")


if __name__ == "__main__":
    main()
