"""Open-loop fit of a policy on its own TRAINING frames, against the constant baseline, per segment type.

For every (task, segment name) and each position in the segment (0, 25, 50, 75% of its frames), the chunk MSE of
the policy's prediction (the mean of ``--samples`` flow samples) on the segment's relevant dims and in-segment
steps, next to the MSE of the constant (the mean chunk of those frames). A policy that has learned to use its
observations beats the constant on the frames it was trained on; one that samples its actions' marginal scores
about twice the constant (the variance of a sample is the constant's error, twice).

Usage: python scripts/diagnosis/train_fit.py --ckpt runs/quick/train/vanilla/policy.pt --data runs/quick/demos/train
"""

from __future__ import annotations

import argparse
import collections

import torch

from egr_ms.demos.dataset import DemoDataset
from egr_ms.policy.runner import PolicyRunner

FRACTIONS = (0.0, 0.25, 0.5, 0.75)


def masked_err(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> float:
    """Mean squared error over the valid steps (mask (N, H, 1)) and every dim of (N, H, D) chunks."""
    return float((((pred - target) ** 2) * mask).sum() / (mask.sum() * target.shape[-1]))


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--ckpt", required=True)
    p.add_argument("--data", required=True)
    p.add_argument("--samples", type=int, default=1)
    p.add_argument("--names", default=None, help="comma-separated segment names (default: all)")
    args = p.parse_args()
    torch.set_num_threads(1)
    runner = PolicyRunner.load(args.ckpt)
    ds = DemoDataset(args.data, horizon=runner.cfg.chunk)
    where = {(int(i), int(t)): k for k, (i, t) in enumerate(ds.index)}
    groups = collections.defaultdict(list)
    for ei, ep in enumerate(ds.episodes):
        for s in ep.segments:
            if args.names and s["name"] not in args.names.split(","):
                continue
            for frac in FRACTIONS:
                t = s["start"] + int(frac * (s["end"] - s["start"]))
                groups[(ep.task, s["name"], frac)].append((where[(ei, t)], s["end"] - t, s["relevant_dims"]))
    gen = torch.Generator().manual_seed(0)
    table = collections.defaultdict(dict)
    for (task, name, frac), rows in sorted(groups.items()):
        items = [ds[k] for k, _, _ in rows]
        imgs = {s: torch.stack([torch.as_tensor(it["images"][s]) for it in items]) for s in runner.sensors}
        state = torch.stack([torch.as_tensor(it["state"]) for it in items])
        gt = torch.stack([torch.as_tensor(it["actions"]) for it in items])
        instr = [it["instruction"] for it in items]
        pred = torch.stack([runner.predict(imgs, state, instr, generator=gen) for _ in range(args.samples)]).mean(0)
        dims, h = rows[0][2], gt.shape[1]
        m = torch.stack([torch.arange(h) < min(left, h) for _, left, _ in rows]).float()[..., None]
        target = gt[..., dims]
        table[(task, name)][frac] = (masked_err(pred[..., dims], target, m), masked_err(target.mean(0, keepdim=True),
                                                                                        target, m))
    print("| task | segment | " + " | ".join(f"policy / const @{f:.0%}" for f in FRACTIONS) + " |")
    print("| --- | --- |" + " ---: |" * len(FRACTIONS))
    for (task, name), v in table.items():
        print(f"| {task} | {name} | " + " | ".join(f"{e:.3f} / {c:.3f}" for e, c in v.values()) + " |")


if __name__ == "__main__":
    main()
