"""Learning curves from Clean evaluations: success against training steps, demos per task or data variant.

Usage:
    python scripts/learning_curves.py --out results/diagnosis/curves \\
        --curve "training steps" 1250=runs/diag/eval_s1250 2500=runs/diag/eval_s2500 \\
        --curve "demos per task" 10=runs/diag/eval_d10 20=runs/diag/eval_d20 \\
        --curve "recovery data" plain=runs/diag/eval_a dart=runs/diag/eval_b

Each point is one evaluation folder (``python -m egr_ms.eval --regime Clean``): its Suite 2 Clean records, pooled
over segments and trials (``--trials N``: each segment's first N only), and where the folder has Suite 1 Clean
records with a constant baseline, the segments whose ``mse_full`` is below ``mse_const``. Numeric x values draw
lines, others bars. Writes ``OUT/<curve>.png`` (NAV, MAN approach, MAN in contact and touch success with Wilson 95%
intervals; NAV median closest distance; Suite 1 segments below the constant) and ``OUT/curves.md``.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import numpy as np

from egr_ms.analysis import stats, tables
from egr_ms.analysis.study import COMPETENCE_GROUPS, SUITE1_CONST, clean_counts
from egr_ms.eval.regimes import CLEAN
from egr_ms.eval.results import SUITE1_FILE, SUITE2_FILE, read_jsonl

GROUPS = COMPETENCE_GROUPS


def point(folder: Path, trials: int | None = None) -> dict:
    """Pooled Clean success per group (successes, trials) and the NAV median closest distance of one folder
    (``trials``: only each segment's first ``trials`` trials, so folders topped up with more compare alike)."""
    recs = [r for r in read_jsonl(folder / SUITE2_FILE)
            if r["regime"] == CLEAN and (trials is None or r["trial"] < trials)]
    if not recs:
        raise SystemExit(f"error: {folder / SUITE2_FILE} has no {CLEAN} records")
    # one run per folder: its counts under whatever (method, seed) its records name
    counts = defaultdict(lambda: [0, 0])
    for run in clean_counts(read_jsonl(folder / SUITE1_FILE), recs).values():
        for column, (k, n) in run.items():
            counts[column] = [counts[column][0] + k, counts[column][1] + n]
    out = {g: tuple(counts[g]) for g in GROUPS}
    out["nav_dist"] = float(np.median([r["dist"] for r in recs if r["kind"] == "NAV"]))
    out["below_const"] = tuple(counts[SUITE1_CONST])
    return out


def plot(name: str, xs: list[str], points: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    numeric = all(x.replace(".", "", 1).isdigit() for x in xs)
    pos = [float(x) for x in xs] if numeric else list(range(len(xs)))
    suite1 = any(p["below_const"][1] for p in points)
    fig, axes = plt.subplots(1, 3 if suite1 else 2, figsize=(14 if suite1 else 10, 3.6))
    for k, g in enumerate(GROUPS):
        rates, lo, hi = [], [], []
        for p in points:
            s, n = p[g]
            w = stats.wilson_interval(s, n) if n else (np.nan, np.nan)
            rates.append(100 * s / n if n else np.nan)
            lo.append(100 * w[0])
            hi.append(100 * w[1])
        err = [np.subtract(rates, lo), np.subtract(hi, rates)]
        if numeric:
            axes[0].errorbar(pos, rates, yerr=err, marker="o", capsize=3, label=g)
        else:
            width = 0.8 / len(GROUPS)
            axes[0].bar(np.array(pos) + (k - 1.5) * width, rates, width, yerr=err, capsize=2, label=g)
    axes[0].set_ylabel(f"{CLEAN} success (%)")
    axes[0].set_ylim(0, 100)
    axes[0].legend(fontsize=8)
    dist = [p["nav_dist"] for p in points]
    if numeric:
        axes[1].plot(pos, dist, marker="o")
    else:
        axes[1].bar(pos, dist)
    axes[1].set_ylabel("NAV median closest distance (m)")
    if suite1:
        below = [100 * b / n if n else np.nan for b, n in (p["below_const"] for p in points)]
        if numeric:
            axes[2].plot(pos, below, marker="o")
        else:
            axes[2].bar(pos, below)
        axes[2].axhline(80, color="grey", lw=0.8, ls="--")  # issue 26's target
        axes[2].set_ylim(0, 100)
        axes[2].set_ylabel("Suite 1 segments below mse_const (%)")
    for ax in axes:
        ax.set_xlabel(name)
        ax.set_xticks(pos, xs)
    fig.suptitle(f"quick profile, {CLEAN}: {name}")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--curve", nargs="+", action="append", required=True, metavar=("NAME", "X=DIR"))
    p.add_argument("--out", required=True)
    p.add_argument("--trials", type=int, default=None, help="pool only the first N trials of each segment")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    header = ["curve", "x", *[f"{g} SR" for g in GROUPS], "NAV closest (m)", "Suite 1 < const", "records"]
    rows = []
    for name, *specs in args.curve:
        if not specs or any("=" not in s for s in specs):
            p.error(f"--curve {name!r}: give points as X=DIR")
        xs, folders = zip(*(s.split("=", 1) for s in specs), strict=True)
        points = [point(Path(f), args.trials) for f in folders]
        plot(name, list(xs), points, out / f"{name.replace(' ', '_')}.png")
        for x, f, pt in zip(xs, folders, points, strict=True):
            rows.append({"curve": name, "x": x, **{f"{g} SR": tables.format_fraction(*pt[g]) for g in GROUPS},
                         "NAV closest (m)": f"{pt['nav_dist']:.2f}",
                         "Suite 1 < const": tables.format_fraction(*pt["below_const"]), "records": f})
    tables.write_atomic(out / "curves.md", tables.markdown_table(header, rows) + "\n")
    print(tables.markdown_table(header, rows))


if __name__ == "__main__":
    main()
