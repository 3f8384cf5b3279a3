"""The study's headline: our numbers beside the paper's, and a plain verdict on each of its claims.

Computed from the result records only (``report.load_records``), like the report. ``regimes.PAPER_SUITE1`` and
``regimes.PAPER_SUITE2`` are the paper's Tables 1 and 2 (BEHAVIOR-1K, pi0.5 fine-tuned with LoRA; NAV n = 11,
MAN n = 36). The panels are the registered regimes' (``regimes.panels``), and a regime's declaration says which
claims read it. The claims checked, each with the numbers that decide it:

1. entanglement: when only useless sensors are corrupted (the regimes with ``Regime.useless_only``), vanilla's
   action deviation rises (Suite 1 Ratio > 0) or its success falls (Suite 2 SR below Clean), significantly in a
   cell;
2. EGR improves success under corrupted input (the regimes with ``Regime.corrupted_input``) over vanilla and over
   ModDrop (one-sided paired Wilcoxon on per-segment SR, p < 0.05);
3. Clean success is not hurt (EGR's Clean SR at least vanilla's minus one trial's worth);
4. zero inference overhead (``bench train``'s inference ratio EGR / vanilla at most 1.1, when given);
5. EGR lowers the action deviation under corruption (the paper's Table 1) below vanilla's and ModDrop's in its
   three Suite 1 cells: in every training seed's Ratio, and over segments (one-sided Wilcoxon on seed-averaged
   per-segment Delta, p < 0.05).

Two more tables: before the claims each run's Clean competence against issue 26's targets; after them, per Suite 2
panel, the spread between one method's training seeds beside the differences between methods, so a reader sees which
is larger.
"""

from __future__ import annotations

import os
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from egr_ms.analysis import stats, tables
from egr_ms.analysis.report import (
    by_segment,
    in_group,
    load_records,
    method_order,
    runs_by_segment,
    seed_mean,
    seed_rows,
    segment_values,
)
from egr_ms.eval import regimes as rg
from egr_ms.policy.methods import BASELINE, PAPER_METHODS, PROPOSED, get_method

SUITE1_CONST = "Suite 1 < const"
COMPETENCE_GROUPS = ("NAV", "MAN approach", "MAN in contact", "touch")
# Issue 26's targets for vanilla fine-tuned from the base (quick profile, Clean, % of trials or of segments)
COMPETENCE_TARGETS = {"NAV": 50.0, "MAN approach": 50.0, "touch": 60.0, SUITE1_CONST: 80.0}


def _seed_order(seed: int | None) -> tuple[bool, int | None]:
    return seed is None, seed


def _suite1_ratio(records: list[dict], kind: str, regime: str) -> dict[str, tuple[float, int, float]]:
    """Per method: Ratio % (of the means), segments n, and the one-sided Wilcoxon p that corrupting raises the
    per-segment MSE (Delta > 0); a segment's MSEs are means over the training seeds its records come from."""
    methods, cell = by_segment(records, kind, regime)
    out = {}
    for m in methods:
        if cell[m]:
            full = np.array([seed_mean(rs, "mse_full") for rs in cell[m].values()])  # mean over training seeds
            corrupt = np.array([seed_mean(rs, "mse_corrupt") for rs in cell[m].values()])
            p = stats.wilcoxon_one_sided(corrupt, full, "greater").pvalue
            out[m] = (float(100 * (corrupt.mean() / full.mean() - 1)), len(full), p)
    return out


def _suite1_seed_ratios(records: list[dict], kind: str, regime: str) -> dict[str, dict]:
    """Per method, per training seed: Suite 1 Ratio % (of the means over that seed's segments)."""
    methods, cell = by_segment(records, kind, regime)
    out: dict[str, dict] = {}
    for m in methods:
        per_seed: dict = defaultdict(lambda: ([], []))
        for rs in cell[m].values():
            for r in rs:
                per_seed[r.get("train_seed")][0].append(r["mse_full"])
                per_seed[r.get("train_seed")][1].append(r["mse_corrupt"])
        out[m] = {k: float(100 * (np.mean(c) / np.mean(f) - 1)) for k, (f, c) in sorted(
            per_seed.items(), key=lambda kv: (kv[0] is None, kv[0]))}
    return out


def _suite1_delta_test(records: list[dict], kind: str, regime: str, test: str, ref: str) -> tuple[float, int] | None:
    """One-sided exact Wilcoxon that ``test``'s per-segment Delta (corrupt - full MSE, averaged over its seeds) is
    below ``ref``'s, on the segments both have: (p, segments); None without common segments."""
    _, cell = by_segment(records, kind, regime)
    common = sorted(set(cell.get(test, {})) & set(cell.get(ref, {})))
    if not common:
        return None
    delta = {m: np.array([seed_mean(cell[m][sg], "mse_corrupt") - seed_mean(cell[m][sg], "mse_full")
                          for sg in common]) for m in (test, ref)}
    return stats.wilcoxon_one_sided(delta[test], delta[ref], "less").pvalue, len(common)


def _suite2_sr(records: list[dict], kind: str, regime: str) -> tuple[dict[str, np.ndarray], int]:
    methods, cell = by_segment(records, kind, regime)
    vals = {m: segment_values(cell[m], "success") for m in methods if cell[m]}
    trials = sum(len(rs) for rs in next(iter(cell.values())).values()) if cell else 0
    return vals, trials


def study_markdown(results: Sequence[str | os.PathLike], inference_ratio: float | None = None) -> str:
    s1, s2 = load_records(results)
    lines = ["## Headline: ours beside the paper", "",
             "Suite 2 success rate % (mean over segments; paper: BEHAVIOR-1K, NAV n = 11, MAN n = 36).", ""]
    methods = method_order({r["method"] for r in s2})
    header = ["Condition", "n_seg", *[f"{m}" for m in methods],
              "paper " + " / ".join(get_method(m).display for m in PAPER_METHODS)]
    rows = []
    sr = {}
    panels = rg.panels()
    for kind, regime in panels:
        vals, _ = _suite2_sr(s2, kind, regime)
        if not vals:
            continue
        sr[kind, regime] = vals
        paper = rg.PAPER_SUITE2.get((kind, regime))
        rows.append([f"{kind} / {regime}", len(next(iter(vals.values()))),
                     *[tables.format_number(float(vals[m].mean()), 1) if m in vals else "—" for m in methods],
                     " / ".join(f"{paper[m]:.1f}" for m in PAPER_METHODS) if paper else "—"])
    lines += [tables.markdown_table(header, rows), "",
              "Suite 1 Ratio % (action deviation increase under the regime's corruption; lower is better; * p < 0.05, "
              "** p < 0.01, one-sided Wilcoxon that the corruption raises the per-segment MSE).", ""]
    rows = []
    s1_ratio = {}
    for kind, regime in panels:
        if regime == rg.CLEAN:
            continue
        r = _suite1_ratio(s1, kind, regime)
        if not r:
            continue
        s1_ratio[kind, regime] = r
        paper = rg.PAPER_SUITE1.get((kind, regime))
        rows.append([f"{kind} / {regime}", next(iter(r.values()))[1],
                     *[tables.format_number(r[m][0], 1, signed=True) + stats.significance_marker(r[m][2])
                       if m in r else "—" for m in methods],
                     " / ".join(f"{paper[m]:+.1f}" for m in PAPER_METHODS) if paper else "—"])
    lines += [tables.markdown_table(header, rows)]
    competence = competence_rows(s1, s2)
    if competence:
        columns = ["Method", "seed", *COMPETENCE_GROUPS, SUITE1_CONST]
        lines += ["", f"## Competence per training seed ({rg.CLEAN})", "",
                  f"Suite 2 success pooled over each group's {rg.CLEAN} trials, and the Suite 1 segments whose "
                  "action error is below the constant chunk's (`mse_const`); spread: best minus worst seed. A run that "
                  "was not fine-tuned (the base) shows the seed it was trained with.", "",
                  tables.markdown_table(columns, competence, "ll" + "r" * (len(columns) - 2))]
    lines += ["", "## The paper's claims, checked here", ""]
    lines += _claims(sr, s1_ratio, inference_ratio, s2)
    lines.append(_suite1_claim(s1))
    spread = seed_spread_rows(s2)
    if spread:
        columns = list(spread[0])
        lines += ["", "## Seeds against methods (Suite 2 SR %)", "",
                  "Per method, the mean over its training seeds of the mean over segments, with its worst and best "
                  "seed; the widest spread between one method's seeds beside EGR's difference to each baseline (on "
                  "the segments every run has). *decides*: whichever is larger.", "",
                  tables.markdown_table(columns, spread, "l" + "r" * (len(columns) - 1))]
    return "\n".join(lines) + "\n"


def clean_counts(s1: list[dict], s2: list[dict]) -> dict[tuple, dict[str, list[int]]]:
    """{(method, training seed): {column: [k, n]}}: Clean Suite 2 successes of each group's trials
    (``COMPETENCE_GROUPS``), and the Suite 1 segments below ``mse_const`` (``SUITE1_CONST``; records without one
    are not counted)."""
    counts: dict[tuple, dict[str, list[int]]] = defaultdict(lambda: defaultdict(lambda: [0, 0]))
    for r in s2:
        for g in COMPETENCE_GROUPS:
            if r["regime"] == rg.CLEAN and in_group(r, g):
                c = counts[r["method"], r.get("train_seed")][g]
                c[0], c[1] = c[0] + bool(r["success"]), c[1] + 1
    for r in s1:
        if r["regime"] == rg.CLEAN and r.get("mse_const") is not None:
            c = counts[r["method"], r.get("train_seed")][SUITE1_CONST]
            c[0], c[1] = c[0] + (r["mse_full"] < r["mse_const"]), c[1] + 1
    return counts


def competence_rows(s1: list[dict], s2: list[dict]) -> list[dict]:
    """Clean competence per (method, training seed) (``clean_counts``); a spread row (best minus worst seed,
    points) for each method of two or more seeds; last the targets (``COMPETENCE_TARGETS``)."""
    counts = clean_counts(s1, s2)
    if not counts:
        return []
    columns = [*COMPETENCE_GROUPS, SUITE1_CONST]
    rows = []
    for m in method_order({m for m, _ in counts}):
        seeds = sorted((k for mk, k in counts if mk == m), key=_seed_order)
        rows += [{"Method": m, "seed": "—" if k is None else str(k),
                  **{c: tables.format_fraction(*counts[m, k][c]) for c in columns}} for k in seeds]
        if len(seeds) > 1:
            pct = {c: [100 * k / n for k, n in (counts[m, s][c] for s in seeds) if n] for c in columns}
            rows.append({"Method": m, "seed": "spread",
                         **{c: f"{max(v) - min(v):.0f} points" if v else "n/a" for c, v in pct.items()}})
    rows.append({"Method": f"target ({BASELINE})", "seed": "",
                 **{c: f">= {COMPETENCE_TARGETS[c]:.0f}%" if c in COMPETENCE_TARGETS else "" for c in columns}})
    return rows


def seed_spread_rows(s2: list[dict]) -> list[dict]:
    """Per Suite 2 panel (``regimes.panels``): each method's SR, mean over its training seeds with the worst and
    best seed; the widest spread between the seeds of one method; EGR's difference to each paper baseline; and
    which of the two is larger. On the segments every run of the panel has; empty when no method has two seeds."""
    rows = []
    for kind, regime in rg.panels():
        by = runs_by_segment(s2, kind, regime)
        runs = [segs for seeds in by.values() for segs in seeds.values()]
        common = sorted(set.intersection(*(set(segs) for segs in runs))) if runs else []
        if not common or max(len(seeds) for seeds in by.values()) < 2:
            continue
        sr = {m: [float(segment_values({sg: by[m][k][sg] for sg in common}, "success").mean())
                  for k in sorted(by[m], key=_seed_order)] for m in method_order(by)}
        spread = max(max(v) - min(v) for v in sr.values() if len(v) > 1)
        row = {"Condition": f"{kind} / {regime}", "n_seg": len(common),
               **{m: f"{np.mean(v):.1f} [{min(v):.0f}, {max(v):.0f}]" for m, v in sr.items()},
               "widest seed spread": f"{spread:.1f}"}
        diffs = {b: float(np.mean(sr[PROPOSED]) - np.mean(sr[b])) for b in PAPER_METHODS
                 if b != PROPOSED and b in sr and PROPOSED in sr}
        row.update({f"EGR - {b}": f"{d:+.1f}" for b, d in diffs.items()})
        if diffs:
            row["decides"] = "methods" if max(abs(d) for d in diffs.values()) > spread else "seeds"
        rows.append(row)
    methods = method_order({c for r in rows for c in r} & {r["method"] for r in s2})
    columns = ["Condition", "n_seg", *methods, "widest seed spread",
               *[f"EGR - {b}" for b in PAPER_METHODS if b != PROPOSED], "decides"]
    return [{c: r.get(c, "—") for c in columns} for r in rows]  # a method or baseline missing in a panel: "—"


def _verdict(ok: bool | str | None) -> str:
    return {True: "**holds**", False: "**does not hold**", "partly": "**holds in part**",
            None: "**not measurable**"}[ok]


def _mde(differences: np.ndarray) -> float:
    """``stats.minimal_detectable_effect`` of per-segment differences, nan below two segments or without spread."""
    return stats.minimal_detectable_effect(differences) if len(differences) > 1 else float("nan")


def _mde_text(mde: float) -> str:
    return f"MDE {tables.format_mde(mde)}"


def _vanilla_sr_change(records: list[dict], kind: str, regime: str) -> tuple[float, int, float, float] | None:
    """Vanilla's Suite 2 SR change from Clean to ``regime`` (points, mean over the segments run in both), the
    segment count, the one-sided paired Wilcoxon p that the regime lowers the per-segment SR and that test's
    minimal detectable effect; None if unrun."""
    per = {reg: by_segment(records, kind, reg)[1].get(BASELINE, {}) for reg in (rg.CLEAN, regime)}
    common = sorted(set(per[rg.CLEAN]) & set(per[regime]))
    if not common:
        return None
    clean, corrupt = (segment_values({s: per[reg][s] for s in common}, "success") for reg in (rg.CLEAN, regime))
    p = stats.wilcoxon_one_sided(corrupt, clean, "less").pvalue
    return float(corrupt.mean() - clean.mean()), len(common), p, _mde(corrupt - clean)


def _claims(sr: dict, s1: dict, inference_ratio: float | None, s2_records: list[dict]) -> list[str]:
    out = []
    # 1. entanglement in vanilla: either suite, per cell
    useless = [n for n in rg.regime_names() if rg.get_regime(n).useless_only]
    s1_cells = {k: v[BASELINE] for k, v in s1.items() if BASELINE in v and k[1] in useless}
    s2_cells = {k: v for k in sr if k[1] in useless and (v := _vanilla_sr_change(s2_records, *k))}
    cells = sorted(set(s1_cells) | set(s2_cells), key=rg.panels().index)
    shown = [k for k in cells if (k in s1_cells and s1_cells[k][0] > 0 and s1_cells[k][2] < 0.05)
             or (k in s2_cells and s2_cells[k][0] < 0 and s2_cells[k][2] < 0.05)]
    ok = None if not cells else (True if len(shown) == len(cells) else (False if not shown else "partly"))

    def cell_text(k: tuple[str, str]) -> str:
        a = f"Suite 1 {s1_cells[k][0]:+.1f}% (p = {s1_cells[k][2]:.3f})" if k in s1_cells else "Suite 1 not run"
        b = (f"Suite 2 SR {s2_cells[k][0]:+.1f} points (p = {s2_cells[k][2]:.3f}, {_mde_text(s2_cells[k][3])}, "
             f"{s2_cells[k][1]} segments)" if k in s2_cells else "Suite 2 not run")
        return f"{k[0]}/{k[1]}: {a}, {b}"

    out.append(f"1. *Vanilla is entangled*: corrupting only sensors the segment does not need raises its action "
               f"deviation (Suite 1 Ratio > 0, one-sided Wilcoxon on per-segment Delta, p < 0.05) or lowers its "
               f"success (Suite 2 SR below {rg.CLEAN}, one-sided paired Wilcoxon over segments, p < 0.05) in "
               f"{tables.join_and(useless)}: {_verdict(ok)} ({len(shown)} of {len(cells)} cells). "
               + "; ".join(cell_text(k) for k in cells) + ".")
    # 2. EGR beats the baselines under corruption: the exact Wilcoxon on per-segment SR (each segment's trials of
    # every seed pooled, i.e. seed-averaged), its minimal detectable effect, and over two or more seeds the
    # stratified bootstrap's 95% CI and the probability of improvement (report.seed_rows)
    over_seeds = {(r["Condition"], r["Comparison"]): r for r in seed_rows(s2_records)[1]}
    tests = []
    for (kind, regime), vals in sr.items():
        if not rg.get_regime(regime).corrupted_input or PROPOSED not in vals:
            continue
        for b in (m for m in PAPER_METHODS if m != PROPOSED):
            if b in vals and len(vals[b]) == len(vals[PROPOSED]):
                w = stats.wilcoxon_one_sided(vals[PROPOSED], vals[b], "sr")
                d = vals[PROPOSED] - vals[b]
                mde = _mde(d)
                seeds = over_seeds.get((f"{kind} / {regime}", f"EGR vs {b}"))
                floor = not (vals[PROPOSED].any() or vals[b].any())
                tests.append((kind, regime, b, float(d.mean()), w.pvalue, mde, seeds, floor))

    def test_text(kind, regime, b, d, p, mde, seeds, floor) -> str:
        text = f"{kind}/{regime} vs {b}: {d:+.1f} points, p = {p:.3f}, {_mde_text(mde)}"
        if floor:
            text += " (both 0% on every segment: a floor, which no test can tell apart)"
        if seeds:
            text += (f"; over seeds {seeds['seeds']}: {seeds['SR diff (points) [95% CI]']}, P(improvement) "
                     f"{seeds['P(improvement) [95% CI]']}")
        return text

    ok = all(t[4] < 0.05 for t in tests) if tests else None
    out.append(f"2. *EGR raises corrupted-input success over vanilla and ModDrop* (one-sided paired Wilcoxon on "
               f"per-segment SR, {stats.EXACT_WILCOXON}, p < 0.05 in every cell; MDE: the smallest mean difference "
               f"that test detects with 80% power at these segments' spread, in points): {_verdict(ok)}. "
               + ("; ".join(test_text(*t) for t in tests) or "no EGR records") + ".")
    # 3. Clean not hurt
    clean = [(k, float(v[PROPOSED].mean() - v[BASELINE].mean()), _mde(v[PROPOSED] - v[BASELINE]))
             for (k, r), v in sr.items() if r == rg.CLEAN and PROPOSED in v and BASELINE in v
             and len(v[PROPOSED]) == len(v[BASELINE])]
    ok = all(d >= -5.0 for _, d, _ in clean) if clean else None
    out.append(f"3. *{rg.CLEAN} success is not hurt* (EGR within 5 points of vanilla; MDE: the smallest difference a "
               f"paired test would detect here): {_verdict(ok)}. "
               + ("; ".join(f"{k}: {d:+.1f} points ({_mde_text(m)})" for k, d, m in clean) or "no EGR records") + ".")
    # 4. zero inference overhead
    ok = None if inference_ratio is None else inference_ratio <= 1.1  # within timing noise of the same network
    out.append(f"4. *Zero inference overhead*: {_verdict(ok)}"
               + ("" if inference_ratio is None else f" (inference time EGR / vanilla = {inference_ratio:.3f}; "
                  "the methods share one architecture and differ in weights only)") + ".")
    return out


def _suite1_claim(s1_records: list[dict]) -> str:
    """Claim 5: EGR's Suite 1 Ratio below each baseline's in every training seed and over segments, in the paper's
    Suite 1 cells (``regimes.PAPER_SUITE1``)."""
    parts, wins, total, most_seeds = [], 0, 0, 0
    for kind, regime in rg.PAPER_SUITE1:
        ratios = _suite1_seed_ratios(s1_records, kind, regime)
        if PROPOSED not in ratios:
            continue
        for b in (m for m in PAPER_METHODS if m != PROPOSED and m in ratios):
            seeds = sorted(set(ratios[PROPOSED]) & set(ratios[b]), key=lambda k: (k is None, k))
            test = _suite1_delta_test(s1_records, kind, regime, PROPOSED, b)
            if not seeds or test is None:
                continue
            lower = sum(ratios[PROPOSED][k] < ratios[b][k] for k in seeds)
            total, most_seeds = total + 1, max(most_seeds, len(seeds))
            wins += lower == len(seeds) and test[0] < 0.05
            per = ", ".join(f"{ratios[PROPOSED][k]:+.0f} vs {ratios[b][k]:+.0f}" for k in seeds)
            parts.append(f"{kind}/{regime} vs {b}: lower in {lower} of {len(seeds)} seeds (Ratio % per seed, EGR vs "
                         f"{b}: {per}), p = {test[0]:.3f} over {test[1]} segments")
    ok = None if not total else (True if wins == total else (False if not wins else "partly"))
    chance = (f"; with {most_seeds} seeds, lower in all {most_seeds} has probability 1/{2 ** most_seeds} by chance "
              "alone" if most_seeds > 1 else "")
    return (f"5. *EGR lowers the action deviation under corruption* (Suite 1, the paper's Table 1: EGR's Ratio "
            f"below the baseline's in every training seed, and a one-sided Wilcoxon on seed-averaged per-segment "
            f"Delta, {stats.EXACT_WILCOXON}, p < 0.05{chance}): {_verdict(ok)}"
            + (f" ({wins} of {total} comparisons). " if total else ". ")
            + ("; ".join(parts) or "no EGR Suite 1 records") + ".")


def write_study(results: Sequence[str | os.PathLike], out: str | os.PathLike,
                inference_ratio: float | None = None) -> Path:
    path = Path(out) / "study.md"
    tables.write_atomic(path, "# Study summary\n\n" + study_markdown(results, inference_ratio))
    return path
