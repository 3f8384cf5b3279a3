"""An EGR variant as the test arm: the report's own tests of EGR against vanilla and ModDrop, run on a variant
(``egr_x10``, an ablation) instead, at the variant's training seeds, so every method has the same fine-tuning
draws. The study's report tests EGR against every other method; this answers the other question, whether the
variant does better than the baselines.

Usage:
    python scripts/variant_vs_baselines.py egr_x10 [--results results/quick] [--baselines vanilla,moddrop]

Prints three Markdown tables: Suite 1's one-sided Wilcoxon over segments (the variant's Delta and Shift below the
baseline's), Suite 2 over seeds (the stratified bootstrap, the probability of improvement, the Wilcoxon on
seed-averaged segments and its MDE) and Suite 2's success per seed. Each is ``egr_ms.analysis.report``'s function
on the records with the variant in EGR's place; the records themselves are read, not changed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from egr_ms.analysis import report, tables

SUITE1_HEADER = ["Panel", "Comparison", "Metric", "n", "W", "p"]
OVER_SEEDS_HEADER = ["Condition", "Comparison", "seeds", "n_seg", "SR diff (points) [95% CI]",
                     "P(improvement) [95% CI]", "p (seed-averaged)", "MDE (points)"]


def as_test_arm(records: list[dict], variant: str, baselines: list[str]) -> list[dict]:
    """The variant's and the baselines' records at the variant's training seeds, the variant named EGR."""
    seeds = {r.get("train_seed") for r in records if r["method"] == variant}
    keep = [r for r in records if r["method"] in (variant, *baselines) and r.get("train_seed") in seeds]
    return [{**r, "method": report.EGR} if r["method"] == variant else r for r in keep]


def _renamed(rows: list[dict], variant: str) -> list[dict]:
    return [{k: (v.replace("EGR vs", f"{variant} vs") if isinstance(v, str) else v) for k, v in row.items()}
            for row in rows]


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("variant", help="the method to test against the baselines, e.g. egr_x10")
    ap.add_argument("--results", type=Path, default=Path("results/quick"), help="a run or results folder")
    ap.add_argument("--baselines", default="vanilla,moddrop")
    args = ap.parse_args(argv)
    baselines = args.baselines.split(",")
    if not (args.results / "eval").is_dir():
        sys.exit(f"no eval/ folder in {args.results}: give a run or results folder (runs/quick, results/quick)")
    # finished runs only, as the pipeline's report reads them: a run still evaluating has partial records
    folders = sorted(d for d in (args.results / "eval").iterdir() if (d / "done.json").exists())
    s1, s2 = report.load_records(folders)
    found = {r["method"] for r in s1 + s2}
    for m in (args.variant, *baselines):
        if m not in found:
            sys.exit(f"no records of method {m!r} in {args.results / 'eval'} (methods: {', '.join(sorted(found))})")
    seeds = sorted({r.get("train_seed") for r in s2 if r["method"] == args.variant})
    for m in baselines:
        missing = sorted(set(seeds) - {r.get("train_seed") for r in s2 if r["method"] == m})
        if missing:
            sys.exit(f"{m} has no records at {args.variant}'s training seeds {missing} in {args.results / 'eval'}")
    print(f"# {args.variant} against {', '.join(baselines)} at training seeds {seeds}\n")
    _, sig = report.suite1_rows(as_test_arm(s1, args.variant, baselines))
    print(f"## Suite 1: one-sided Wilcoxon, {args.variant} below the baseline\n")
    print(tables.markdown_table(SUITE1_HEADER, _renamed(sig, args.variant)), "\n")
    per_seed, over = report.seed_rows(as_test_arm(s2, args.variant, baselines))
    print(f"## Suite 2 over seeds: {args.variant} minus the baseline\n")
    print(tables.markdown_table(OVER_SEEDS_HEADER, _renamed(over, args.variant)), "\n")
    print("## Suite 2 success per seed\n")
    rows = [{**r, "Method": args.variant if r["Method"] == report.EGR else r["Method"]} for r in per_seed]
    print(tables.markdown_table(["Condition", "Method", "seed", "n_seg", "SR %"], rows))


if __name__ == "__main__":
    main()
