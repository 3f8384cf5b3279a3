"""What a rebuild changed in a benchmark: the funnels side by side and, per kind, which segments stayed the same.

A segment keeps its labels when both benchmarks keep it (same id) with the same start frame, length, budget,
useful / useless sensors and regimes and its mean evidence within 0.005 per sensor; its ground-truth actions
(from ``snapshots.h5``) are compared apart: the largest difference of a normalised action component over the
segment's own frames. Prints a markdown table and the segments whose labels differ.

Usage: python scripts/diagnosis/compare_benchmarks.py OLD_FOLDER NEW_FOLDER
"""

from __future__ import annotations

import argparse

import numpy as np

FIELDS = ("start", "length", "budget", "useful", "useless", "regimes")


def differences(old, new) -> list[str]:
    """The labels in which segment ``old`` and ``new`` (two ``BenchmarkSegment`` of one id) differ."""
    why = [f for f in FIELDS if getattr(old, f) != getattr(new, f)]
    if old.mean_evidence.keys() != new.mean_evidence.keys() or max(
            abs(old.mean_evidence[m] - new.mean_evidence[m]) for m in old.mean_evidence) > 0.005:
        why.append("mean_evidence")
    return why


def action_change(old, new) -> float | None:
    """Largest |difference| of a normalised action component between the two segments' actions over the segment's
    own frames (the snapshot also holds the episode's later actions, for the chunks); None: lengths differ."""
    if old.length != new.length:
        return None
    return float(np.abs(old.actions[: old.length] - new.actions[: new.length]).max())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("old")
    p.add_argument("new")
    args = p.parse_args()

    import json
    from pathlib import Path

    from egr_ms.demos.benchmark import load_benchmark

    funnels = [json.loads((Path(f) / "benchmark.json").read_text())["funnel"] for f in (args.old, args.new)]
    print("| funnel | before | after |\n| --- | --- | --- |")
    for kind in funnels[0]:
        print(f"| {kind} | {' -> '.join(map(str, funnels[0][kind]))} | "
              f"{' -> '.join(map(str, funnels[1].get(kind, [])))} |")
    old = {s.id: s for s in load_benchmark(args.old)}
    new = {s.id: s for s in load_benchmark(args.new)}
    print("\n| kind | kept before | kept after | kept in both | same labels | labels differ | actions: largest change "
          "(median over segments / max) |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    changed = []
    for kind in sorted({s.kind for s in (*old.values(), *new.values())}):
        o = {i for i, s in old.items() if s.kind == kind}
        n = {i for i, s in new.items() if s.kind == kind}
        diff = {i: differences(old[i], new[i]) for i in sorted(o & n)}
        changed += [(i, w) for i, w in diff.items() if w]
        moved = [action_change(old[i], new[i]) for i in sorted(o & n)]
        moved = [m for m in moved if m is not None]
        change = f"{np.median(moved):.4f} / {max(moved):.4f}" if moved else "-"
        print(f"| {kind} | {len(o)} | {len(n)} | {len(o & n)} | {sum(not w for w in diff.values())} | "
              f"{sum(bool(w) for w in diff.values())} | {change} |")
        changed += [(i, ["only before"]) for i in sorted(o - n)] + [(i, ["only after"]) for i in sorted(n - o)]
    for i, why in changed:
        print(f"- {i}: {', '.join(why)}")


if __name__ == "__main__":
    main()
