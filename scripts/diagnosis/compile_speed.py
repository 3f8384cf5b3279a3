"""Does ``torch.compile`` buy training steps on this CPU? Eager against compiled step times, in one process.

The quick profile's policy and a synthetic batch, one thread, AdamW (``egr_ms.train.speed.step_time``). Each
method is timed eagerly and with two compile targets:
- ``modules``: the image encoder and every transformer block's ``project`` / ``update`` (the GEMM-heavy parts;
  their shapes vary with the rows EGR's corruptions select, so ``dynamic=True``);
- ``loss``: the whole training-loss function (one graph per input shape).
Printed: compile time (the warm-up steps) and the median step after it, and the ratio to eager. Why it exists:
issue 13's budget is EGR's training time, and results/diagnosis/README.md (section 16) records what this found.

Usage: python scripts/diagnosis/compile_speed.py [--methods vanilla,egr] [--steps 12] [--warmup 4]
"""

from __future__ import annotations

import argparse

import torch

from egr_ms.profiles import get_profile
from egr_ms.train.speed import COMPILE_TARGETS, step_time, synthetic_batch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--methods", default="vanilla,egr")
    ap.add_argument("--steps", type=int, default=12, help="timed steps after the warm-up")
    ap.add_argument("--warmup", type=int, default=4, help="untimed steps first (where compilation happens)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(f"{'method':<10} {'target':<8} {'warm-up s':>9} {'step s':>7} {'eager / this':>12}")
    # every eager timing first: inductor's compile workers keep running in the background after a compile and
    # would slow an eager step timed after it
    cfg = get_profile("quick").train.policy
    batch = synthetic_batch(cfg, 32)
    eager: dict[str, float] = {}
    for target in COMPILE_TARGETS:
        for method in args.methods.split(","):
            warm, t = step_time(cfg, batch, method, steps=args.steps, warmup=args.warmup, compile_target=target)
            eager.setdefault(method, t)
            print(f"{method:<10} {target:<8} {warm:>9.1f} {t:>7.3f} {eager[method] / t:>11.2f}x", flush=True)


if __name__ == "__main__":
    main()
