"""Is a null result EGR's or its lambdas'? (issue 26 item 6): EGR fine-tuned from the base with lambda_inv and
lambda_suff both scaled 1x, 10x and 100x the paper's (0.2 and 0.1), at two fine-tuning seeds, then Suite 1 under
every regime and Suite 2 Clean on every benchmark segment (``--suite2-regime all``: Suite 2 under every regime);
vanilla (lambda 0) beside it.

Usage:
    python scripts/lambda_sweep.py run [--run runs/quick] [--points 10:0,100:0,10:1,100:1,1:1] [--jobs 2]
                                       [--suite2-regime Clean|all]
    python scripts/lambda_sweep.py report [--run runs/quick] [--out results/base/lambda_sweep]

A point SCALE:SEED is its own fine-tune (``RUN/lambda_sweep/egr_x<SCALE>_seed<SEED>``); the paper's lambdas at
seed 0 are the study shard's EGR run (``RUN/train/egr``, records in ``RUN/eval/egr``), vanilla's seed 0 the
shard's vanilla and seed K > 0 ``RUN/finetune/vanilla_s1200_seed<K>`` (whose Suite 1 the run completes with every
regime). Resumable: training resumes its checkpoint, evaluation its records, finished work is skipped. ``report``
writes ``OUT/lambda_sweep.md`` (Suite 1 Ratio per panel and Clean success per group, per scale and seed) and
``OUT/lambda_sweep.png``, and copies each point's records to ``OUT/records/``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from egr_ms.analysis import tables
from egr_ms.analysis.report import in_group
from egr_ms.eval.regimes import CLEAN
from egr_ms.eval.results import SUITE1_FILE, SUITE2_FILE, read_jsonl
from egr_ms.policy.objective import EGRConfig

PY = sys.executable
GROUPS = ("NAV", "MAN approach", "MAN in contact", "touch")
PANELS = (("NAV", "SingleUseful"), ("MAN", "NoUseless"), ("MAN", "UsefulOnly"), ("touch", "SingleUseful"))
PANEL_NAMES = tuple(f"{k} {r}" for k, r in PANELS)
STEPS = 1200  # the quick profile's fine-tuning steps, where the shard's runs stand in for the 1x / seed-0 point


def folders(run: Path, scale: str, seed: int) -> tuple[Path, Path]:
    """(training folder, evaluation folder) of a point; scale "0" is vanilla."""
    if scale == "0":
        if seed == 0:
            return run / "train/vanilla", run / "eval/vanilla"
        f = run / f"finetune/vanilla_s{STEPS}_seed{seed}"
        return f, f / "eval"
    if scale == "1" and seed == 0:
        return run / "train/egr", run / "eval/egr"
    f = run / f"lambda_sweep/egr_x{scale}_seed{seed}"
    return f, f / "eval"


def point(run: Path, scale: str, seed: int, suite2_regime: str = CLEAN) -> None:
    ckpt_dir, ev = folders(run, scale, seed)
    if not (ckpt_dir / "policy.pt").exists():
        if scale == "0":
            raise SystemExit(f"error: vanilla's seed-{seed} fine-tune {ckpt_dir} is missing "
                             "(scripts/finetune_curve.sh)")
        ckpt_dir.mkdir(parents=True, exist_ok=True)
        paper = EGRConfig()
        cmd = [PY, "-m", "egr_ms.train", "--egr", "--egr.lambda_inv", f"{paper.lambda_inv * int(scale):g}",
               "--egr.lambda_suff", f"{paper.lambda_suff * int(scale):g}", "--profile", "quick", "--seed", str(seed),
               "--data", str(run / "demos/train"), "--out", str(ckpt_dir), "--threads", "1"]
        cmd += ["--resume"] if (ckpt_dir / "checkpoint.pt").exists() else []
        with open(ckpt_dir / "train.log", "a") as log:
            subprocess.run(cmd, check=True, stdout=log, stderr=subprocess.STDOUT)
    name = "vanilla" if scale == "0" else f"egr_x{scale}"
    ev.mkdir(parents=True, exist_ok=True)
    common = ["--ckpt", f"{name}={ckpt_dir / 'policy.pt'}", "--benchmark", str(run / "benchmark"), "--train-data",
              str(run / "demos/train"), "--out", str(ev), "--threads", "1", "--no-report", "--quiet"]
    with open(ev / "sweep.log", "a") as log:
        for suite, regime, extra in (("1", "all", []), ("2", suite2_regime, ["--trials", "2", "--num-envs", "1",
                                                                              "--vector", "sync"])):
            subprocess.run([PY, "-m", "egr_ms.eval", "--suite", suite, "--regime", regime, *extra, *common],
                           check=True, stdout=log, stderr=subprocess.STDOUT, env={**os.environ, "OMP_NUM_THREADS": "1"})


def parse_points(spec: str) -> list[tuple[str, int]]:
    out = []
    for p in spec.split(","):
        scale, _, seed = p.partition(":")
        if not scale.isdigit() or not seed.isdigit():
            raise SystemExit(f"error: point {p!r} is not SCALE:SEED (e.g. 10:0)")
        out.append((scale, int(seed)))
    return out


def summary(ev: Path, name: str) -> dict:
    """Suite 1 Ratio % per panel (ratio of the means over segments) and pooled Clean success per group."""
    s1 = [r for r in read_jsonl(ev / SUITE1_FILE) if r["method"] == name]
    s2_all = [r for r in read_jsonl(ev / SUITE2_FILE) if r["method"] == name]
    s2 = [r for r in s2_all if r["regime"] == CLEAN]
    out = {}
    for kind, regime in PANELS:  # Suite 2 under the corruption, where the point ran it (--suite2-regime all)
        rs = [r for r in s2_all if r["kind"] == kind and r["regime"] == regime]
        if rs:
            out[f"S2 {kind} {regime}"] = (sum(bool(r["success"]) for r in rs), len(rs))
    for kind, regime in PANELS:
        rs = [r for r in s1 if r["kind"] == kind and r["regime"] == regime]
        out[f"{kind} {regime}"] = (100 * (np.mean([r["mse_corrupt"] for r in rs]) /
                                          np.mean([r["mse_full"] for r in rs]) - 1)) if rs else np.nan
    for g in GROUPS:
        rs = [r for r in s2 if in_group(r, g)]
        out[g] = (sum(bool(r["success"]) for r in rs), len(rs))
    return out


def report(run: Path, out: Path, points: list[tuple[str, int]]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    rows, found = [], {}
    for scale, seed in points:
        _, ev = folders(run, scale, seed)
        name = "vanilla" if scale == "0" else ("egr" if (scale, seed) == ("1", 0) else f"egr_x{scale}")
        if not (ev / SUITE2_FILE).exists():
            print(f"skip {scale}x seed {seed}: no records in {ev}")
            continue
        s = found[(scale, seed)] = summary(ev, name)
        dest = out / "records" / f"{'vanilla' if scale == '0' else 'egr_x' + scale}_seed{seed}"
        dest.mkdir(parents=True, exist_ok=True)
        for f in (SUITE1_FILE, SUITE2_FILE):
            shutil.copyfile(ev / f, dest / f)
        paper = EGRConfig()
        rows.append({"lambdas": "vanilla (0)" if scale == "0" else f"{scale}x ({paper.lambda_inv * int(scale):g}, "
                     f"{paper.lambda_suff * int(scale):g})", "seed": seed,
                     **{f"S1 {k} %": f"{s[k]:+.1f}" if np.isfinite(s[k]) else "n/a" for k in PANEL_NAMES},
                     **{f"{g} Clean": tables.format_fraction(*s[g]) for g in GROUPS}})
    s2_panels = [k for k in PANEL_NAMES if any(f"S2 {k}" in s for s in found.values())]
    for row, s in zip(rows, found.values(), strict=True):
        row.update({f"S2 {k}": tables.format_fraction(*s[f"S2 {k}"]) if f"S2 {k}" in s else "" for k in s2_panels})
    header = ["lambdas", "seed", *[f"S1 {k} %" for k in PANEL_NAMES], *[f"{g} Clean" for g in GROUPS],
              *[f"S2 {k}" for k in s2_panels]]
    table = tables.markdown_table(header, rows)
    tables.write_atomic(out / "lambda_sweep.md", table + "\n")
    print(table)
    plot(found, out / "lambda_sweep.png")


def plot(found: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scales = sorted({s for s, _ in found}, key=int)
    xs = {s: (0.3 if s == "0" else float(s)) for s in scales}  # vanilla drawn left of 1x on the log axis
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    for k, (kind, regime) in enumerate(PANELS):
        key = f"{kind} {regime}"
        mean = [np.nanmean([v[key] for (s, _), v in found.items() if s == sc]) for sc in scales]
        axes[0].plot([xs[s] for s in scales], mean, marker="o", color=f"C{k}", label=key)
        for (s, _), v in found.items():
            axes[0].scatter(xs[s], v[key], color=f"C{k}", alpha=0.35, s=14)
    axes[0].set_ylabel("Suite 1 Ratio % (lower: more invariant)")
    for k, g in enumerate(GROUPS):
        mean = [100 * np.mean([v[g][0] / v[g][1] for (s, _), v in found.items() if s == sc and v[g][1]])
                for sc in scales]
        axes[1].plot([xs[s] for s in scales], mean, marker="o", color=f"C{k}", label=g)
        for (s, _), v in found.items():
            if v[g][1]:
                axes[1].scatter(xs[s], 100 * v[g][0] / v[g][1], color=f"C{k}", alpha=0.35, s=14)
    axes[1].set_ylabel(f"{CLEAN} success % (mean over seeds)")
    axes[1].set_ylim(0, 100)
    for ax in axes:
        ax.set_xscale("log")
        ax.set_xticks([xs[s] for s in scales], ["vanilla" if s == "0" else f"{s}x" for s in scales])
        ax.set_xlabel("lambda_inv, lambda_suff (x the paper's 0.2, 0.1)")
        ax.legend(fontsize=8)
    fig.suptitle("EGR's lambdas, fine-tuned from the quick base (dots: seeds)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("action", choices=["run", "report"])
    p.add_argument("--run", default="runs/quick")
    p.add_argument("--points", default="10:0,100:0,10:1,100:1,1:1")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--suite2-regime", default=CLEAN,
                   help="Suite 2's regime per point: Clean (the sweep's), or all (its corrupted success too)")
    p.add_argument("--out", default="results/base/lambda_sweep")
    args = p.parse_args(argv)
    run, points = Path(args.run), parse_points(args.points)
    if args.action == "run":
        with ThreadPoolExecutor(args.jobs) as pool:
            for f in [pool.submit(point, run, s, k, args.suite2_regime) for s, k in points]:
                f.result()
    report(run, Path(args.out), sorted({("0", 0), ("1", 0), *points}, key=lambda p: (int(p[0]), p[1])))


if __name__ == "__main__":
    main()
