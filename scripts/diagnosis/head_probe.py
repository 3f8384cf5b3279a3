"""Is the work place's direction in the head camera, and can the policy's image encoder read it? A regression probe.

The policy's own ``ConvStem`` (fresh weights) plus a small MLP regresses the expert's base command (3 dims) from
the head image alone, on the NAV frames of the vision tasks' training demos; episodes with seed >= 16 are held
out. Printed every 500 steps: held-out MSE against the constant (the training mean), on all NAV frames and on
each segment's first 3 frames, where the expert turns toward the work place.

Usage: python scripts/diagnosis/head_probe.py [--data runs/quick/demos/train] [--steps 2000] [--keypoints 0]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from egr_ms.demos.dataset import DemoDataset
from egr_ms.policy.config import PolicyConfig
from egr_ms.policy.model import ConvStem, sincos_2d

TASKS = ["EGR-TidyBlock-v0", "EGR-PushBlock-v0", "EGR-PressButton-v0", "EGR-FetchDeliver-v0", "EGR-ShelfReach-v0"]


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--data", default="runs/quick/demos/train")
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--keypoints", type=int, default=0)
    args = p.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    ds = DemoDataset(args.data, horizon=1, tasks=TASKS)
    ds.cache_images()
    x, y, seeds, offsets = [], [], [], []
    for k, (i, t) in enumerate(ds.index):
        ep = ds.episodes[i]
        s = next(s for s in ep.segments if s["skill"] == "NAV")
        if s["start"] <= t < s["end"]:
            item = ds[k]
            x.append(torch.as_tensor(item["images"]["head"]))
            y.append(torch.as_tensor(item["actions"][0, :3]))
            seeds.append(ep.seed)
            offsets.append(t - s["start"])
    x = torch.stack(x).permute(0, 3, 1, 2).float() / 127.5 - 1
    y, seeds, offsets = torch.stack(y), np.array(seeds), np.array(offsets)
    train = torch.as_tensor(seeds < 16)
    test = ~train
    first = torch.as_tensor(offsets[test.numpy()] < 3)
    cfg = PolicyConfig(keypoints=args.keypoints)
    stem, pos = ConvStem(cfg), sincos_2d(4, 4, cfg.width)
    n_tok = 16 + (1 if cfg.keypoints else 0)
    head = torch.nn.Sequential(torch.nn.Flatten(), torch.nn.Linear(cfg.width * n_tok, 128), torch.nn.GELU(),
                               torch.nn.Linear(128, 3))
    opt = torch.optim.AdamW([*stem.parameters(), *head.parameters()], 1e-3)
    g = torch.Generator().manual_seed(0)

    def predict(imgs: torch.Tensor) -> torch.Tensor:
        tok = stem(imgs)
        tok = torch.cat([tok[:, :16] + pos, tok[:, 16:]], 1)
        return head(tok)

    print(f"{len(x)} NAV frames, {int(train.sum())} for training")
    t0, const = time.time(), y[train].mean(0)
    for step in range(args.steps):
        idx = torch.nonzero(train)[:, 0][torch.randint(int(train.sum()), (64,), generator=g)]
        loss = ((predict(x[idx]) - y[idx]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if (step + 1) % 500 == 0:
            with torch.no_grad():
                pred, yt = predict(x[test]), y[test]
            mse = lambda a, b: float(((a - b) ** 2).mean())  # noqa: E731
            print(f"step {step + 1}: held-out MSE {mse(pred, yt):.3f} (constant {mse(const, yt):.3f}); first 3 "
                  f"frames {mse(pred[first], yt[first]):.3f} (constant {mse(const, yt[first]):.3f}); "
                  f"{time.time() - t0:.0f} s", flush=True)


if __name__ == "__main__":
    main()
