"""The evaluation report, recomputed from result records only (``suite1.jsonl``, ``suite2.jsonl``).

Usage:
    python -m egr_ms.eval report --results runs/eval_vanilla runs/eval_egr --out runs/report

Writes ``report.md`` and ``report.tex`` (the same tables), and ``suite2_sr_<kind>.png`` bar charts. Tables:
- Suite 1 (paper Table 1 / appendix "Suite 1 per-cell statistics"): one row per (kind / regime panel, method):
  segments n, Full and corrupt MSE mean ± SE, Ratio % ± SE [95% CI] (``stats.suite1_cell``: ratio of means, paired
  bootstrap over segments). Clean panels are left out: their Ratio is 0 by construction (same noise, same views).
- Suite 1 Clean against the constant baseline: per (kind, method), mean ``mse_full`` beside mean ``mse_const``
  (the mean training chunk of the segment's type, ``eval.baselines``) and the segments where the policy beats it
  (``mse_full < mse_const``). Records without ``mse_const`` (older runs, or no training demos) count as n/a.
- Suite 2 (Table 2 / appendix Suite 2 tables): one row per (kind / regime, method): SR % mean ± SE [bootstrap CI]
  over segments, the pooled n/N with its Wilson 95% interval, Dist (m) likewise, for MAN and touch EC %, and for
  NAV the final distance to the work place (``final_dist``, where the records have it).
- Significance (appendix C.3): one-sided paired Wilcoxon of EGR against each other method on per-segment Delta
  (Suite 1) and SR / EC / Dist (Suite 2), direction from ``stats.METRIC_DIRECTION``; two-sided Fisher exact on
  the pooled Suite 2 success counts with the odds ratio EGR / baseline.
Every comparison uses the segments all compared methods have records for (paired by segment); n says how many, and
a first table (and the console) names every run that lacks segments others have.
Bars show mean SR ± SE over segments (``tables.bar_chart`` draws symmetric errors; the CIs are in the tables).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from egr_ms.analysis import stats, tables
from egr_ms.eval import regimes as rg
from egr_ms.eval.results import SUITE1_FILE, SUITE1_KEY, SUITE2_FILE, SUITE2_KEY, read_jsonl
from egr_ms.plugins import add_import_argument, import_plugins
from egr_ms.policy.methods import PROPOSED, method_order

log = logging.getLogger(__name__)

# Panels: each kind, and MAN split by how its segments start (records' ``phase``, from the benchmark): approaches
# (pick, press, push, grasp) and segments that start holding or pressing the object (place, release, retrieve)
PHASES = {"MAN approach": ("MAN", "approach"), "MAN in contact": ("MAN", "in_contact")}
GROUPS = ("NAV", "MAN", *PHASES, "touch")
EGR = PROPOSED  # compared against each other method; last in every table (bar_chart's "ours")
_LABELS = ("Panel", "Method", "Condition", "Comparison", "Metric", "Suite", "Run", "segments")
GAP_HEADER = ["Suite", "Panel", "Run", "lacks", "segments"]


def load_records(paths: Sequence[str | os.PathLike]) -> tuple[list[dict], list[dict]]:
    """Suite 1 and Suite 2 records of every results folder (or .jsonl file), deduplicated by key: the same run
    read from two sources (a run folder and the published results) must hold the same records."""
    s1, s2 = [], []
    for p in map(Path, paths):
        files = [p] if p.suffix == ".jsonl" else [p / SUITE1_FILE, p / SUITE2_FILE]
        if not any(f.exists() for f in files):
            raise FileNotFoundError(f"no {SUITE1_FILE} or {SUITE2_FILE} in {p}")
        for f in files:
            for r in read_jsonl(f):
                (s1 if r.get("suite") == 1 else s2).append((r, f))
    return _dedupe(s1, SUITE1_KEY), _dedupe(s2, SUITE2_KEY)


# where a record was written from (the checkpoint's path), not what it measured
_LOCATION_FIELDS = ("ckpt",)


def _dedupe(records: list[tuple[dict, Path]], key: tuple[str, ...]) -> list[dict]:
    seen: dict[tuple, tuple[dict, Path]] = {}
    out = []
    for r, src in records:
        k = tuple(r[f] for f in key)
        if k not in seen:
            seen[k] = (r, src)
            out.append(r)
            continue
        first, first_src = seen[k]
        differ = sorted(f for f in set(r) | set(first) if f not in _LOCATION_FIELDS and r.get(f) != first.get(f))
        if differ:
            raise ValueError(f"{first_src} and {src} disagree on the record {dict(zip(key, k, strict=True))} "
                             f"(fields {differ}): two sources of one run must hold the same records")
    ids = defaultdict(set)  # one checkpoint per (method, training seed): the seeds of a method are its samples
    for r in out:
        ids[r["method"], r.get("train_seed")].add(r["ckpt_id"])
    clash = {f"{m} (seed {k})": sorted(v) for (m, k), v in ids.items() if len(v) > 1}
    if clash:
        raise ValueError(f"several checkpoints share a method name and training seed {clash}; evaluate them with "
                         "--ckpt NAME=PATH")
    check_one_protocol(out)
    return out


def check_one_protocol(records: Sequence[dict]) -> None:
    """Refuse records that a table would compare although they were made under different conditions: other env
    options (``egr_ms.env_options``), or another distractor set for one regime (a record without the field predates
    it: the defaults, and the built-in set ``ood``).

    >>> check_one_protocol([{"regime": "R", "distractors": "ood"}, {"regime": "R"}])
    >>> check_one_protocol([{"regime": "R", "distractors": "ood"}, {"regime": "R", "distractors": "cones"}])
    Traceback (most recent call last):
    ...
    ValueError: the records of regime R were made with distractor sets cones, ood: report each set on its own
    """
    from egr_ms.env_options import check_env_options

    options = {json.dumps(check_env_options(r.get("env_options") or {}), sort_keys=True) for r in records}
    if len(options) > 1:
        raise ValueError(f"the records were made with different env options ({'; '.join(sorted(options))}): "
                         "report each on its own")
    placing = {r.get("regime") for r in records if "distractors" in r}  # regimes whose records name their set
    sets = defaultdict(set)
    for r in records:
        if r.get("regime") in placing:
            sets[r["regime"]].add(r.get("distractors", "ood"))
    for regime, made in sets.items():
        if len(made) > 1:
            raise ValueError(f"the records of regime {regime} were made with distractor sets {', '.join(sorted(made))}:"
                             " report each set on its own")


def _best(values: dict[str, float], lower: bool) -> set[str]:
    """The methods at the best value (the paper bolds the best per column); none when all tie, only one method or
    none has a value.

    >>> sorted(_best({"a": 1.0, "b": 3.0, "c": 3.0}, lower=False)), _best({"a": 2.0, "b": 2.0}, lower=True)
    (['b', 'c'], set())
    """
    if not values:
        return set()
    target = (min if lower else max)(values.values())
    best = {m for m, v in values.items() if v == target}
    return best if len(best) < len(values) else set()


def in_group(record: dict, group: str) -> bool:
    """Whether a record belongs to panel group ``group``: a kind, or a phase of MAN (``PHASES``)."""
    kind, phase = PHASES.get(group, (group, None))
    return record["kind"] == kind and (phase is None or record.get("phase") == phase)


def _panels(records: list[dict], skip_clean: bool) -> list[tuple[str, str]]:
    """(group, regime) of every panel the records fill, in table order (``regimes.regime_order``); MAN's phases only
    where records say."""
    have = {(g, r["regime"]) for r in records for g in GROUPS if in_group(r, g)}
    return [(k, g) for k in GROUPS for g in rg.regime_order(g for _, g in have) if (k, g) in have
            and not (skip_clean and g == rg.CLEAN)]


def by_segment(records: list[dict], group: str, regime: str) -> tuple[list[str], dict[str, dict[str, list[dict]]]]:
    """Methods of a panel (a kind or a phase of MAN, ``GROUPS``) and {method: {segment: [records]}} restricted to
    the segments every method has."""
    cell: dict[str, dict[str, list[dict]]] = defaultdict(lambda: defaultdict(list))
    for r in records:
        if r["regime"] == regime and in_group(r, group):
            cell[r["method"]][r["segment"]].append(r)
    methods = method_order(cell)
    common = sorted(set.intersection(*(set(cell[m]) for m in methods))) if methods else []
    return methods, {m: {s: cell[m][s] for s in common} for m in methods}


def incomplete_runs(records: list[dict], suite: str) -> list[dict]:
    """Runs (method, training seed) that lack segments other runs of a (kind, regime) panel have: every comparison
    pairs by the segments all compared runs share, so one incomplete run shrinks every method's n. One row per
    such run and panel, naming the segments it lacks."""
    have: dict[tuple, dict[tuple, set]] = defaultdict(lambda: defaultdict(set))
    for r in records:
        have[r["kind"], r["regime"]][r["method"], r.get("train_seed")].add(r["segment"])
    rows = []
    for (kind, regime), runs in sorted(have.items()):
        union = set().union(*runs.values())
        for (m, k), segs in sorted(runs.items(), key=lambda x: (x[0][0], x[0][1] is None, x[0][1])):
            if missing := sorted(union - segs):
                rows.append({"Suite": suite, "Panel": f"{kind} / {regime}", "Run": m if k is None else f"{m} seed {k}",
                             "lacks": f"{len(missing)} of {len(union)}",
                             "segments": ", ".join(missing[:3]) + (" ..." if len(missing) > 3 else "")})
    return rows


def runs_by_segment(records: list[dict], group: str, regime: str) -> dict[str, dict]:
    """A panel's records as {method: {training seed: {segment: [records]}}}, every segment each run has."""
    by: dict[str, dict] = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))
    for r in records:
        if r["regime"] == regime and in_group(r, group):
            by[r["method"]][r.get("train_seed")][r["segment"]].append(r)
    return by


def seed_mean(recs: list[dict], key: str) -> float:
    """A segment's Suite 1 value over its records, one per training seed (one record: its value). A record
    without the field (or with null) makes it nan, which the tables show as n/a."""
    values = [r.get(key) for r in recs]
    return float(np.mean(values)) if values and all(v is not None for v in values) else float("nan")


# ---------------------------------------------------------------------------------------------------- Suite 1
S1_HEADER = ["Panel", "Method", "n", "Full MSE", "Corrupt MSE", "Ratio %", "Shift"]


def suite1_rows(records: list[dict]) -> tuple[list[dict], list[dict]]:
    """Rows of the Suite 1 table and of its Wilcoxon table (EGR vs each other method on per-segment Delta)."""
    rows, sig = [], []
    for kind, regime in _panels(records, skip_clean=True):
        methods, cell = by_segment(records, kind, regime)
        segs = {m: list(cell[m]) for m in methods}
        if not segs[methods[0]]:
            continue
        # per segment, the mean over training seeds (the records of several shards)
        full = {m: np.array([seed_mean(cell[m][s], "mse_full") for s in segs[m]]) for m in methods}
        corrupt = {m: np.array([seed_mean(cell[m][s], "mse_corrupt") for s in segs[m]]) for m in methods}
        # prediction shift (records before it was recorded: nan, shown n/a): corrupted against clean prediction
        # under the same noise, a sensitivity that does not need an accurate policy
        shift = {m: np.array([seed_mean(cell[m][s], "pred_shift") for s in segs[m]], dtype=float) for m in methods}
        cells = {m: stats.suite1_cell(full[m], corrupt[m]) for m in methods}
        best = _best({m: cells[m].ratio for m in methods}, lower=True)
        least_shift = _best({m: float(shift[m].mean()) for m in methods if np.isfinite(shift[m]).all()}, lower=True)
        for m in methods:
            c = cells[m]
            ratio = tables.format_cell(c.ratio, c.ratio_se, (c.ratio_low, c.ratio_high), signed=True)
            sh = tables.format_mse(*stats.mean_se(shift[m])) if np.isfinite(shift[m]).all() else "n/a"
            rows.append({"Panel": f"{kind} / {regime}", "Method": m, "n": c.n,
                         "Full MSE": tables.format_mse(c.full_mean, c.full_se),
                         "Corrupt MSE": tables.format_mse(c.corrupt_mean, c.corrupt_se),
                         "Ratio %": tables.bold(ratio) if m in best else ratio,
                         "Shift": tables.bold(sh) if m in least_shift else sh})
        if EGR in methods:
            for b in methods:
                if b == EGR:
                    continue
                w = stats.wilcoxon_one_sided(corrupt[EGR] - full[EGR], corrupt[b] - full[b], "delta")
                sig.append({"Panel": f"{kind} / {regime}", "Comparison": f"EGR vs {b}", "Metric": "Delta", "n": w.n,
                            "W": f"{w.statistic:.1f}", "p": tables.format_p(w.pvalue)})
                if np.isfinite(shift[EGR]).all() and np.isfinite(shift[b]).all():
                    w = stats.wilcoxon_one_sided(shift[EGR], shift[b], "less")
                    sig.append({"Panel": f"{kind} / {regime}", "Comparison": f"EGR vs {b}", "Metric": "Shift",
                                "n": w.n, "W": f"{w.statistic:.1f}", "p": tables.format_p(w.pvalue)})
    return rows, sig


S1_CONST_HEADER = ["Panel", "Method", "n", "Full MSE", "n_const", "Const MSE", "Full < const"]


def _mse_cell(values: np.ndarray) -> str:
    if values.size == 0:
        return "n/a"
    mean, se = stats.mean_se(values)
    return tables.format_mse(mean, None if math.isnan(se) else se)


def suite1_const_rows(records: list[dict]) -> list[dict]:
    """Rows of the Clean table against the constant baseline: does a policy beat the mean training chunk?

    Full MSE is over the panel's n segments; Const MSE and the fraction over the n_const of them whose record has
    an ``mse_const`` (a missing field or null: n/a)."""
    rows = []
    for kind, regime in _panels(records, skip_clean=False):
        if regime != rg.CLEAN:
            continue
        methods, cell = by_segment(records, kind, regime)
        for m in methods:
            # per segment, the mean over training seeds (mse_const is the same for every seed)
            recs = [{k: seed_mean(rs, k) for k in ("mse_full", "mse_const")} for rs in cell[m].values()]
            if not recs:
                continue
            paired = np.array([(r["mse_full"], r["mse_const"]) for r in recs if not math.isnan(r["mse_const"])],
                              dtype=np.float64).reshape(-1, 2)
            rows.append({"Panel": f"{kind} / {regime}", "Method": m, "n": len(recs),
                         "Full MSE": _mse_cell(np.array([r["mse_full"] for r in recs], dtype=np.float64)),
                         "n_const": len(paired), "Const MSE": _mse_cell(paired[:, 1]),
                         "Full < const": tables.format_fraction(int((paired[:, 0] < paired[:, 1]).sum()),
                                                                len(paired))})
    return rows


# ---------------------------------------------------------------------------------------------------- Suite 2
S2_HEADER = ["Condition", "Method", "n_seg", "SR %", "pooled", "Wilson 95% CI", "EC %", "Dist (m)",
             "Final dist (m)"]
DISTANCES = ("dist", "final_dist")  # lower is better; metres, 3 digits


def segment_values(recs: dict[str, list[dict]], metric: str) -> np.ndarray:
    """Per-segment values: SR and EC in % of the segment's trials, Dist the mean of per-trial minimum distances."""
    if metric in DISTANCES:
        return np.array([np.mean([r[metric] for r in rs]) for rs in recs.values()])
    return np.array([100.0 * np.mean([bool(r[metric]) for r in rs]) for rs in recs.values()])


def _mean_cell(values: np.ndarray, digits: int) -> tuple[float, str]:
    mean, se = stats.mean_se(values)
    ci = stats.bootstrap_ci(values)
    return mean, tables.format_cell(mean, None if math.isnan(se) else se, (ci.low, ci.high), digits=digits)


def suite2_rows(records: list[dict]) -> tuple[list[dict], list[dict], list[dict], dict]:
    """Rows of the Suite 2 table, its Wilcoxon table and its Fisher table, and the bar chart data
    {kind: (regimes, methods, SR means (R, K), SEs (R, K))}."""
    rows, wil, fish = [], [], []
    bars: dict[str, dict] = defaultdict(lambda: {"regimes": [], "cells": {}})
    for kind, regime in _panels(records, skip_clean=False):
        methods, cell = by_segment(records, kind, regime)
        if not cell[methods[0]]:
            continue
        metrics = ("sr", "dist") if kind == "NAV" else ("sr", "ec", "dist")
        if kind == "NAV" and all(r.get("final_dist") is not None for m in methods for rs in cell[m].values()
                                 for r in rs):
            metrics += ("final_dist",)  # records since the final pose was recorded
        in_bars = kind in rg.KINDS  # the charts show the kinds; the MAN phases are table rows
        key = {"sr": "success", "ec": "ec", "dist": "dist", "final_dist": "final_dist"}
        vals = {(m, k): segment_values(cell[m], key[k]) for m in methods for k in metrics}
        texts, means = {}, {}
        for m in methods:
            for k in metrics:
                means[m, k], texts[m, k] = _mean_cell(vals[m, k], 3 if k in DISTANCES else 2)
        best = {k: _best({m: means[m, k] for m in methods}, lower=k in DISTANCES) for k in metrics}
        pooled = {m: (sum(bool(r["success"]) for rs in cell[m].values() for r in rs),
                      sum(len(rs) for rs in cell[m].values())) for m in methods}
        for m in methods:
            s, n = pooled[m]
            lo, hi = stats.wilson_interval(s, n)
            cells = {k: tables.bold(texts[m, k]) if m in best[k] else texts[m, k] for k in metrics}
            rows.append({"Condition": f"{kind} / {regime}", "Method": m, "n_seg": len(cell[m]), "SR %": cells["sr"],
                         "pooled": f"{s}/{n}", "Wilson 95% CI": tables.format_ci((100 * lo, 100 * hi), 1),
                         "EC %": cells.get("ec", "—"), "Dist (m)": cells.get("dist", "—"),
                         "Final dist (m)": cells.get("final_dist", "—")})
        if in_bars:
            bars[kind]["regimes"].append(regime)
            bars[kind]["cells"][regime] = {m: (means[m, "sr"], stats.mean_se(vals[m, "sr"])[1]) for m in methods}
        if EGR not in methods:
            continue
        for b in (m for m in methods if m != EGR):
            for k in metrics:
                w = stats.wilcoxon_one_sided(vals[EGR, k], vals[b, k], k)
                wil.append({"Metric": {"sr": "SR", "ec": "EC", "dist": "Dist", "final_dist": "Final dist"}[k],
                            "Condition": f"{kind} / {regime}",
                            "Comparison": f"EGR vs {b}", "n_seg": w.n, "nonzero": w.n_nonzero,
                            "W": f"{w.statistic:.1f}", "p": tables.format_p(w.pvalue)})
            f = stats.fisher_exact(*pooled[EGR], *pooled[b])
            fish.append({"Condition": f"{kind} / {regime}", "Comparison": f"EGR vs {b}",
                         "EGR n/N": "{}/{}".format(*pooled[EGR]), "baseline n/N": "{}/{}".format(*pooled[b]),
                         "Odds ratio": tables.format_number(f.odds_ratio, 2), "p": tables.format_p(f.pvalue)})
    return rows, wil, fish, dict(bars)


SEED_HEADER = ["Condition", "Comparison", "seeds", "n_seg", "SR diff (points) [95% CI]", "P(improvement) [95% CI]",
               "p (seed-averaged)", "MDE (points)"]


def seed_rows(records: list[dict]) -> tuple[list[dict], list[dict]]:
    """Suite 2 SR over training seeds: per (panel, method, seed) the mean over segments, and EGR against each
    baseline on the segments every seed of both has. The second table compares the methods with rliable's stratified
    bootstrap over seeds and segments and its probability of improvement, the exact Wilcoxon on seed-averaged
    per-segment SR, and the minimal detectable effect of that test (``stats.minimal_detectable_effect``). Empty when
    no method has records of two seeds."""
    if max((len({r.get("train_seed") for r in records if r["method"] == m}) for m in {r["method"] for r in records}),
           default=0) < 2:
        return [], []
    per_seed, comparisons = [], []
    for kind, regime in _panels(records, skip_clean=False):
        by = runs_by_segment(records, kind, regime)
        methods = method_order(by)
        for m in methods:
            for k in sorted(by[m], key=lambda x: (x is None, x)):
                sr = segment_values(by[m][k], "success")
                per_seed.append({"Condition": f"{kind} / {regime}", "Method": m, "seed": k, "n_seg": len(sr),
                                 "SR %": f"{sr.mean():.1f}"})
        if EGR not in methods:
            continue
        for b in (m for m in methods if m != EGR):
            runs = [by[EGR][k] for k in by[EGR]] + [by[b][k] for k in by[b]]
            common = sorted(set.intersection(*(set(run) for run in runs)))
            if not common:
                continue
            mat = {m: np.stack([segment_values({sg: by[m][k][sg] for sg in common}, "success") for k in by[m]])
                   for m in (EGR, b)}  # (seeds, segments) SR %
            c = stats.compare_over_seeds(mat[EGR], mat[b])
            avg = {m: mat[m].mean(axis=0) for m in (EGR, b)}
            w = stats.wilcoxon_one_sided(avg[EGR], avg[b], "sr")
            mde = stats.minimal_detectable_effect(avg[EGR] - avg[b]) if len(common) > 1 else float("nan")
            comparisons.append({"Condition": f"{kind} / {regime}", "Comparison": f"EGR vs {b}",
                                "seeds": f"{c.seeds_test} / {c.seeds_ref}", "n_seg": c.n_segments,
                                "SR diff (points) [95% CI]": f"{c.diff:+.1f} [{c.diff_low:+.1f}, {c.diff_high:+.1f}]",
                                "P(improvement) [95% CI]": f"{c.poi:.2f} [{c.poi_low:.2f}, {c.poi_high:.2f}]",
                                "p (seed-averaged)": tables.format_p(w.pvalue), "MDE (points)": tables.format_mde(mde)})
    return per_seed, comparisons


def _charts(bars: dict, out: Path) -> list[Path]:
    paths = []
    for kind, data in bars.items():
        regimes = data["regimes"]
        methods = method_order({m for r in regimes for m in data["cells"][r]})
        if any(set(data["cells"][r]) != set(methods) for r in regimes):
            continue  # a method missing in some regime: no common bars
        v = [[data["cells"][r][m][0] for m in methods] for r in regimes]
        e = [[np.nan_to_num(data["cells"][r][m][1]) for m in methods] for r in regimes]
        paths.append(tables.bar_chart(out / f"suite2_sr_{kind}.png", regimes, methods, v, e,
                                      title=f"Suite 2 {kind}: success rate", ylabel="SR % (mean ± SE over segments)",
                                      ours=EGR if EGR in methods else None))
    return paths


def render(results: Sequence[str | os.PathLike], out: str | os.PathLike) -> dict[str, Path]:
    """Write report.md, report.tex and the charts for the records under ``results``; returns the paths."""
    s1, s2 = load_records(results)
    out = Path(out)
    md = ["# Evaluation report", "", f"Sources: {', '.join(map(str, results))}", ""]
    ckpts = {(r["method"], r.get("train_seed")): (r["ckpt_id"], r.get("ckpt", "")) for r in s1 + s2}
    md += ["| Method | train seed | ckpt_id | checkpoint |", "|:--|--:|:--|:--|"]
    order = {m: i for i, m in enumerate(method_order({m for m, _ in ckpts}))}
    for m, k in sorted(ckpts, key=lambda mk: (order[mk[0]], mk[1] is None, mk[1])):
        md.append(f"| {m} | {'—' if k is None else k} | {ckpts[m, k][0]} | {ckpts[m, k][1]} |")
    tex: list[str] = []
    sections = []
    if s1:
        r1, sig1 = suite1_rows(s1)
        sections += [("Suite 1: action deviation under corruption (MSE on the relevant dims; Ratio lower is better; "
                      "Shift: mean squared distance between the corrupted and the clean prediction under the same "
                      "noise, lower is less sensitive)", S1_HEADER, r1, "tab:suite1"),
                     ("Suite 1: one-sided paired Wilcoxon over segments, EGR below the baseline (Delta = corrupt - "
                      f"full MSE, or Shift); p {stats.EXACT_WILCOXON}",
                      ["Panel", "Comparison", "Metric", "n", "W", "p"], sig1, "tab:sig-suite1")]
        const_rows = suite1_const_rows(s1)
        if const_rows:
            sections.append(("Suite 1 Clean against the constant baseline (the mean training chunk per task and "
                             "segment name; MSE on the relevant dims, lower is better)", S1_CONST_HEADER, const_rows,
                             "tab:suite1-const"))
    if s2:
        r2, wil, fish, bars = suite2_rows(s2)
        sections += [("Suite 2: rollouts (SR, EC: mean ± SE [bootstrap CI] over segments, %; Dist in m)",
                      S2_HEADER, r2, "tab:suite2"),
                     ("Suite 2: one-sided paired Wilcoxon on per-segment values (SR, EC: EGR > baseline; "
                      f"Dist: EGR < baseline); p {stats.EXACT_WILCOXON}",
                      ["Metric", "Condition", "Comparison", "n_seg", "nonzero", "W", "p"], wil, "tab:sig-suite2"),
                     ("Suite 2: two-sided Fisher exact on pooled success counts (odds ratio EGR / baseline)",
                      ["Condition", "Comparison", "EGR n/N", "baseline n/N", "Odds ratio", "p"], fish,
                      "tab:fisher-suite2")]
        per_seed, over_seeds = seed_rows(s2)
        if per_seed:
            sections += [("Suite 2 success per training seed (mean over segments, %)",
                          ["Condition", "Method", "seed", "n_seg", "SR %"], per_seed, "tab:suite2-seeds"),
                         ("Suite 2 over training seeds: EGR minus baseline SR with a stratified bootstrap over seeds "
                          "and segments (rliable), the probability of improvement, the one-sided exact Wilcoxon on "
                          "seed-averaged per-segment SR, and that test's minimal detectable effect (alpha 0.05, "
                          "power 0.8, normal approximation)", SEED_HEADER, over_seeds, "tab:suite2-over-seeds")]
    gaps = incomplete_runs(s1, "1") + incomplete_runs(s2, "2")
    for g in gaps:
        log.warning("%s lacks %s segments of Suite %s, %s (%s): its panel compares the segments every run has",
                    g["Run"], g["lacks"], g["Suite"], g["Panel"], g["segments"])
    if gaps:
        sections.insert(0, ("Incomplete runs: every comparison in a panel uses only the segments all its runs have, "
                            "so these runs' gaps shrink every method's n there", GAP_HEADER, gaps, "tab:gaps"))
    for title, header, rows, label in sections:
        md += ["", f"## {title}", ""]
        align = "".join("l" if h in _LABELS else "r" for h in header)  # labels left, numbers right
        md.append(tables.markdown_table(header, rows, align) if rows else
                  "(nothing to compare: EGR or a baseline missing)")
        if rows:
            tex += [tables.latex_table(header, rows, tables.latex_escape(title), label, align), ""]
    paths = {"md": tables.write_atomic(out / "report.md", "\n".join(md) + "\n"),
             "tex": tables.write_atomic(out / "report.tex", "\n".join(tex) + "\n")}
    if s2:
        charts = _charts(bars, out)
        for p in charts:
            paths[p.stem] = p
        if charts:
            md += ["", "## Figures", ""] + [f"![{p.stem}]({p.name})" for p in charts]
            tables.write_atomic(out / "report.md", "\n".join(md) + "\n")
    return paths


def main(argv: list[str] | None = None) -> dict[str, Path]:
    argv = list(sys.argv[1:] if argv is None else argv)
    import_plugins(argv)
    parser = argparse.ArgumentParser(prog="python -m egr_ms.eval report", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--results", nargs="+", required=True, help="results folders (or .jsonl files)")
    parser.add_argument("--out", required=True, help="folder for report.md, report.tex and the charts")
    add_import_argument(parser, "a regime (its panels' place in the tables)")
    args = parser.parse_args(argv)
    try:
        paths = render(args.results, args.out)
    except (FileNotFoundError, ValueError) as e:
        parser.exit(2, f"error: {e}\n")
    for name, p in paths.items():
        print(f"{name}: {p}")
    return paths
