"""Evaluation statistics and table rendering (egr_ms.analysis.stats, egr_ms.analysis.tables) against known answers:
closed forms computed here, scipy called directly, plain-loop bootstraps, and numbers printed in the paper's
appendix C tables."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as sps

from egr_ms.analysis import stats, tables

# Appendix C.2 "Real bi-manual / tactile platform" tables: pooled n/N -> the printed Wilson 95% interval.
PAPER_WILSON = [
    (28, 40, 0.55, 0.82), (21, 40, 0.37, 0.67), (10, 40, 0.14, 0.40), (12, 40, 0.18, 0.45),
    (32, 40, 0.65, 0.90), (36, 40, 0.77, 0.96), (29, 40, 0.57, 0.84), (34, 40, 0.71, 0.93),
    (18, 20, 0.70, 0.97), (17, 20, 0.64, 0.95), (8, 20, 0.22, 0.61), (11, 20, 0.34, 0.74), (14, 20, 0.48, 0.85),
]
# Appendix C.3 Fisher tables: (EGR n/N, baseline n/N) -> printed odds ratio and two-sided p.
PAPER_FISHER = [
    (32, 40, 28, 40, 1.71, 0.4391), (36, 40, 21, 40, 8.14, 0.0004), (29, 40, 10, 40, 7.91, 0.0000),
    (34, 40, 12, 40, 13.22, 0.0000), (17, 20, 18, 20, 0.63, 1.0000), (18, 20, 8, 20, 13.50, 0.0022),
    (14, 20, 11, 20, 1.91, 0.5145),
]


# ---- mean, SE, Wilson ----------------------------------------------------------------------------------------------

def test_mean_se_uses_sample_sd():
    x = np.array([0.2, 0.5, 0.9, 1.4])
    mean, se = stats.mean_se(x)
    sd = math.sqrt(sum((v - x.mean()) ** 2 for v in x) / (len(x) - 1))
    assert mean == pytest.approx(0.75)
    assert se == pytest.approx(sd / 2)
    # The paper's MAN UsefulOnly SR cell: one of 36 segments at 100% prints 2.78 +- 2.78 (ddof=1 only).
    assert [round(v, 2) for v in stats.mean_se([100.0] + [0.0] * 35)] == [2.78, 2.78]
    assert math.isnan(stats.mean_se([3.0])[1])
    with pytest.raises(ValueError, match="non-finite"):
        stats.mean_se([1.0, float("nan")])


def test_wilson_matches_closed_form_and_paper():
    z = 1.959963984540054  # Phi^-1(0.975)
    n, p = 20, 7 / 20
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    lo, hi = stats.wilson_interval(7, 20)
    assert (round(lo, 4), round(hi, 4)) == (round(centre - half, 4), round(centre + half, 4)) == (0.1812, 0.5671)
    for s, t, plo, phi in PAPER_WILSON:
        lo, hi = stats.wilson_interval(s, t)
        assert (round(lo, 2), round(hi, 2)) == (plo, phi), (s, t, lo, hi)
    assert stats.wilson_interval(0, 10)[0] == 0.0 and stats.wilson_interval(10, 10)[1] == 1.0
    # A wider confidence gives a wider interval.
    assert stats.wilson_interval(7, 20, 0.99)[0] < stats.wilson_interval(7, 20)[0]
    with pytest.raises(ValueError, match="21/20"):
        stats.wilson_interval(21, 20)


# ---- bootstrap -----------------------------------------------------------------------------------------------------

def _loop_bootstrap(arrays, stat, n_resamples, seed, confidence):
    rng = np.random.default_rng(seed)
    n = len(arrays[0])
    reps = []
    for _ in range(n_resamples):
        idx = rng.integers(0, n, size=n)
        reps.append(stat(*(np.asarray(a)[idx] for a in arrays)))
    lo, hi = np.quantile(reps, [(1 - confidence) / 2, (1 + confidence) / 2])
    return np.std(reps, ddof=1), lo, hi


def test_bootstrap_matches_a_plain_loop():
    x = [0.3, 1.2, 0.7, 2.5, 0.1, 0.9, 1.6]
    ci = stats.bootstrap_ci(x, n_resamples=500, seed=3, confidence=0.9)
    se, lo, hi = _loop_bootstrap([x], np.mean, 500, 3, 0.9)
    assert ci.estimate == pytest.approx(np.mean(x))
    assert (ci.se, ci.low, ci.high) == pytest.approx((se, lo, hi), abs=1e-12)
    # Same seed, same answer; another seed, another answer.
    assert stats.bootstrap_ci(x, n_resamples=500, seed=3, confidence=0.9) == ci
    assert stats.bootstrap_ci(x, n_resamples=500, seed=4, confidence=0.9) != ci


def test_paired_bootstrap_resamples_pairs_together():
    a = np.array([0.05, 0.08, 0.02, 0.11, 0.06])
    b = np.array([0.04, 0.09, 0.01, 0.07, 0.06])
    ci = stats.paired_bootstrap_ci(a, b, n_resamples=400, seed=1)
    se, lo, hi = _loop_bootstrap([a, b], lambda u, v: np.mean(u - v), 400, 1, 0.95)
    assert (ci.se, ci.low, ci.high) == pytest.approx((se, lo, hi), abs=1e-12)
    # A constant paired difference has no spread only if pairs stay together (unpaired draws would vary).
    const = stats.paired_bootstrap_ci(a + 1.0, a, n_resamples=200)
    assert (const.low, const.high, const.se) == pytest.approx((1.0, 1.0, 0.0))


def test_bootstrap_ci_contains_mean_and_narrows_with_n():
    rng = np.random.default_rng(0)
    small, large = rng.normal(1.0, 1.0, 20), rng.normal(1.0, 1.0, 400)
    ci_s, ci_l = stats.bootstrap_ci(small), stats.bootstrap_ci(large)
    assert ci_s.low < small.mean() < ci_s.high and ci_l.low < large.mean() < ci_l.high
    assert (ci_l.high - ci_l.low) < 0.5 * (ci_s.high - ci_s.low)
    # The paper's MAN UsefulOnly vanilla SR (one segment at 100% of 36) prints [0.0, 8.3].
    paper = stats.bootstrap_ci([100.0] + [0.0] * 35)
    assert (round(paper.low, 1), round(paper.high, 1)) == (0.0, 8.3)


# ---- Suite 1 -------------------------------------------------------------------------------------------------------

def test_suite1_delta_ratio_known_numbers():
    delta, ratio = stats.suite1_delta_ratio([0.0616, 0.0020, 0.01], [0.0809, 0.0052, 0.008])
    assert delta == pytest.approx([0.0193, 0.0032, -0.002])
    assert ratio == pytest.approx([100 * 0.0193 / 0.0616, 160.0, -20.0])
    with pytest.raises(ValueError, match="mse_full must be > 0"):
        stats.suite1_delta_ratio([0.0, 0.1], [0.1, 0.1])
    with pytest.raises(ValueError, match="differ in length"):
        stats.suite1_delta_ratio([0.1, 0.1], [0.1])


def test_suite1_cell_ratio_of_means_and_per_segment():
    full = np.array([0.01, 0.04, 0.02, 0.03])
    corrupt = np.array([0.02, 0.04, 0.03, 0.03])
    cell = stats.suite1_cell(full, corrupt, n_resamples=2000)
    assert cell.n == 4
    assert (cell.full_mean, cell.full_se) == pytest.approx(stats.mean_se(full))
    assert (cell.corrupt_mean, cell.corrupt_se) == pytest.approx(stats.mean_se(corrupt))
    assert cell.delta_mean == pytest.approx(0.005)
    assert cell.ratio == pytest.approx(100 * (corrupt.mean() / full.mean() - 1))  # 20%
    assert cell.ratio_low <= cell.ratio <= cell.ratio_high and cell.ratio_se > 0
    per = stats.suite1_cell(full, corrupt, ratio="per_segment", n_resamples=2000)
    assert per.ratio == pytest.approx(np.mean([100.0, 0.0, 50.0, 0.0]))  # 37.5%, not 20%
    assert per.ratio_se == pytest.approx(stats.mean_se([100.0, 0.0, 50.0, 0.0])[1])
    with pytest.raises(ValueError, match="choose from of_means, per_segment"):
        stats.suite1_cell(full, corrupt, ratio="median")


# ---- significance --------------------------------------------------------------------------------------------------

def test_wilcoxon_matches_scipy_and_direction():
    rng = np.random.default_rng(7)
    reference = rng.uniform(0, 50, 20)
    better = reference + rng.uniform(1, 10, 20)  # clearly better test arm on a "higher is better" metric
    for alt in ("greater", "less"):
        ours = stats.wilcoxon_one_sided(better, reference, alt)
        direct = sps.wilcoxon(better, reference, alternative=alt)
        assert (ours.statistic, ours.pvalue) == pytest.approx((direct.statistic, direct.pvalue))
    assert stats.wilcoxon_one_sided(better, reference, "sr").pvalue < 0.05
    assert stats.wilcoxon_one_sided(better, reference, "less").pvalue > 0.5
    # Lower-is-better metrics: a smaller Delta / distance for EGR is significant under their own key.
    assert stats.wilcoxon_one_sided(reference, better, "delta").pvalue < 0.05
    assert stats.wilcoxon_one_sided(reference, better, "dist").alternative == "less"
    assert stats.METRIC_DIRECTION == {"delta": "less", "sr": "greater", "ec": "greater", "dist": "less",
                                      "final_dist": "less"}


def _brute_force_p(d: np.ndarray, alternative: str) -> float:
    """P(W+ as extreme) over all 2^n sign flips of the non-zero differences, mid-ranked: the exact test by hand."""
    import itertools

    nz = d[d != 0]
    ranks = sps.rankdata(np.abs(nz))
    w_obs = ranks[nz > 0].sum()
    ws = np.array([ranks[list(signs)].sum() for signs in itertools.product([False, True], repeat=nz.size)])
    return float(np.mean(ws >= w_obs - 1e-9) if alternative == "greater" else np.mean(ws <= w_obs + 1e-9))


def test_wilcoxon_is_exact_with_zeros_and_ties():
    # success rates in steps of 50%: many zero differences and heavy ties, where scipy's "auto" goes normal
    reference = np.array([0, 50, 0, 100, 50, 0, 0, 50, 100, 0, 50, 0, 0, 50, 100, 0, 0, 50, 0, 0], float)
    test = np.array([50, 100, 0, 100, 100, 0, 50, 50, 50, 50, 100, 0, 100, 50, 100, 50, 0, 100, 0, 50], float)
    d = test - reference
    assert np.count_nonzero(d == 0) > 0 and len(set(np.abs(d[d != 0]))) < np.count_nonzero(d)
    for alt in ("greater", "less"):
        r = stats.wilcoxon_one_sided(test, reference, alt)
        assert r.pvalue == pytest.approx(_brute_force_p(d, alt), abs=1e-12)
        assert r.test == stats.EXACT_WILCOXON and r.n_nonzero == np.count_nonzero(d)
    approx = sps.wilcoxon(test, reference, zero_method="wilcox", alternative="greater", method="approx").pvalue
    assert abs(approx - stats.wilcoxon_one_sided(test, reference, "greater").pvalue) > 1e-4  # a real difference


def test_signed_rank_null_is_a_distribution_symmetric_about_its_mean():
    pmf = stats.signed_rank_null([1.5, 1.5, 3, 4.5, 4.5, 6])
    assert pmf.sum() == pytest.approx(1.0) and np.allclose(pmf, pmf[::-1])


def test_wilcoxon_reproduces_paper_suite2_nav_rows():
    # Appendix C.3 Suite 2 NAV: 11 segments, zero differences dropped, exact p. Rows: (diffs, W, p).
    rows = [([5, -10, -15], 1.0, 0.8750), ([5, -10, 15], 4.0, 0.3750), ([5, 10, 15, 20], 10.0, 0.0625)]
    for diffs, w, p in rows:
        reference = np.full(11, 20.0)
        test = reference.copy()
        test[: len(diffs)] += diffs
        r = stats.wilcoxon_one_sided(test, reference, "sr")
        assert (r.n, r.n_nonzero, r.statistic, round(r.pvalue, 4)) == (11, len(diffs), w, p)


def test_wilcoxon_all_zero_differences_and_bad_alternative():
    r = stats.wilcoxon_one_sided([0.3, 0.5, 0.5], [0.3, 0.5, 0.5], "ec")
    assert (r.pvalue, r.n_nonzero) == (1.0, 0) and "zero" in r.note
    with pytest.raises(ValueError, match="choose from less, greater, delta, sr, ec, dist"):
        stats.wilcoxon_one_sided([1.0], [0.0], "two-sided")


def test_fisher_matches_scipy_and_paper():
    for sa, na, sb, nb, odds, p in PAPER_FISHER:
        r = stats.fisher_exact(sa, na, sb, nb)
        direct = sps.fisher_exact([[sa, na - sa], [sb, nb - sb]])
        assert (r.odds_ratio, r.pvalue) == pytest.approx((direct.statistic, direct.pvalue))
        assert (round(r.odds_ratio, 2), round(r.pvalue, 4)) == (odds, p)
    with pytest.raises(ValueError, match="arm b"):
        stats.fisher_exact(3, 10, 11, 10)


def test_significance_marker_boundaries():
    cases = {0.0: "***", 0.000999: "***", 0.001: "**", 0.00999: "**", 0.01: "*", 0.0499: "*", 0.05: "", 0.5: ""}
    assert {p: stats.significance_marker(p) for p in cases} == cases
    assert stats.significance_marker(float("nan")) == ""


def test_relative_gain_matches_paper_text():
    # Sec. 4.4 / abstract: MAN SR 12.50 -> 16.39 is +31%, 9.44 -> 16.53 +75%, 2.78 -> 6.11 +120%.
    assert [round(100 * stats.relative_gain(n, o)) for n, o in [(16.39, 12.50), (16.53, 9.44), (6.11, 2.78)]] == [
        31, 75, 120]
    assert math.isnan(stats.relative_gain(0.3, 0.0))


# ---- tables --------------------------------------------------------------------------------------------------------

def test_format_cell_like_the_paper():
    assert tables.format_cell(31.35, 9.33, (16.8, 53.4), signed=True) == "+31.35 ± 9.33 [+16.8, +53.4]"
    assert tables.format_cell(0.249, 0.049, (0.16, 0.35), digits=3) == "0.249 ± 0.049 [0.16, 0.35]"
    assert tables.format_cell(16.53, 4.21, marker="**") == "16.53 ± 4.21**"
    assert tables.format_cell(float("nan"), 1.0) == "n/a ± 1.00"
    assert tables.format_p(0.0606) == "0.0606" and tables.format_p(0.0105) == "0.0105*"


FIXTURE_HEADER = ["Method", "SR"]
FIXTURE_ROWS = [{"Method": "vanilla", "SR": "12.50 ± 3.77"}, {"Method": "EGR_1", "SR": "16.39 ± 4.10**"}]


def test_markdown_table_exact():
    expected = (
        "| Method  |             SR |\n"
        "|:--------|---------------:|\n"
        "| vanilla |   12.50 ± 3.77 |\n"
        "| EGR_1   | 16.39 ± 4.10** |"
    )
    assert tables.markdown_table(FIXTURE_HEADER, FIXTURE_ROWS) == expected
    # Rows as sequences give the same table; a missing column is named.
    assert tables.markdown_table(FIXTURE_HEADER, [list(r.values()) for r in FIXTURE_ROWS]) == expected
    with pytest.raises(ValueError, match=r"lacks columns \['SR'\]"):
        tables.markdown_table(FIXTURE_HEADER, [{"Method": "x"}])


def test_latex_table_exact():
    expected = "\n".join([
        r"\begin{table}[t]",
        r"\centering",
        r"\caption{Suite 2 MAN SR.}",
        r"\label{tab:sr}",
        r"\begin{tabular}{lr}",
        r"\toprule",
        r"Method & SR \\",
        r"\midrule",
        r"vanilla & 12.50 $\pm$ 3.77 \\",
        r"EGR\_1 & 16.39 $\pm$ 4.10$^{**}$ \\",
        r"\bottomrule",
        r"\end{tabular}",
        r"\end{table}",
    ])
    assert tables.latex_table(FIXTURE_HEADER, FIXTURE_ROWS, "Suite 2 MAN SR.", "tab:sr") == expected


def test_groups_and_bold():
    header, rows = ["Method", "Full", "Ratio"], [["EGR", "0.0780", tables.bold("+15.8%*")]]
    groups = [("", 1), ("NAV", 2)]
    md = tables.markdown_table(header, rows, groups=groups)
    assert md.splitlines()[0] == "| Method | NAV: Full |   NAV: Ratio |"
    assert md.splitlines()[2].endswith(r"| **+15.8%\*** |")
    tex = tables.latex_table(header, rows, "c", "l", groups=groups).splitlines()
    assert tex[6:8] == [r" & \multicolumn{2}{c}{NAV} \\", r"\cmidrule(lr){2-3}"]
    assert tex[10] == r"EGR & 0.0780 & \textbf{+15.8\%$^{*}$} \\"
    with pytest.raises(ValueError, match="add up to the 3 columns"):
        tables.markdown_table(header, rows, groups=[("NAV", 2)])


def test_bar_chart_writes_png(tmp_path):
    out = tables.bar_chart(
        tmp_path / "figs" / "real.png", ["Clean", "NoUseless", "UsefulOnly", "RealDistractor"], ["vanilla", "EGR"],
        [[0.70, 0.80], [0.525, 0.90], [0.25, 0.725], [0.30, 0.85]],
        [[0.07, 0.07], [0.05, 0.07], [0.10, 0.10], [0.15, 0.09]], "Real bi-manual", "SR",
    )
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    assert [p.name for p in out.parent.iterdir()] == ["real.png"]  # no temporary file left behind
    with pytest.raises(ValueError, match="choose from vanilla, EGR"):
        tables.bar_chart(tmp_path / "x.png", ["a"], ["vanilla", "EGR"], [[1, 2]], ours="egr")


# ---- over training seeds ------------------------------------------------------------------------------------------

def test_probability_of_improvement_by_hand_and_its_symmetry():
    rng = np.random.default_rng(3)
    a, b = rng.integers(0, 3, (3, 7)).astype(float), rng.integers(0, 3, (2, 7)).astype(float)
    by_hand = np.mean([np.mean([(x > y) + 0.5 * (x == y) for x in a[:, s] for y in b[:, s]]) for s in range(7)])
    assert stats.probability_of_improvement(a, b) == pytest.approx(by_hand)
    assert stats.probability_of_improvement(a, b) + stats.probability_of_improvement(b, a) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="same segments"):
        stats.probability_of_improvement(a, b[:, :3])


def test_seed_comparison_interval_covers_the_effect_and_widens_with_seed_noise():
    rng = np.random.default_rng(0)
    base = rng.uniform(0, 1, 40)  # per-segment difficulty
    quiet_t, quiet_r = base + 0.2 + rng.normal(0, 0.01, (3, 40)), base + rng.normal(0, 0.01, (3, 40))
    noisy_t, noisy_r = base + 0.2 + rng.normal(0, 0.5, (3, 40)), base + rng.normal(0, 0.5, (3, 40))
    quiet = stats.compare_over_seeds(quiet_t, quiet_r, n_resamples=2000)
    noisy = stats.compare_over_seeds(noisy_t, noisy_r, n_resamples=2000)
    assert quiet.diff_low < 0.2 < quiet.diff_high and quiet.poi > 0.95
    assert (noisy.diff_high - noisy.diff_low) > 3 * (quiet.diff_high - quiet.diff_low)  # seeds' spread counts
    assert (quiet.n_segments, quiet.seeds_test, quiet.seeds_ref) == (40, 3, 3)
    same = stats.compare_over_seeds(quiet_t, quiet_r, n_resamples=2000)
    assert same == quiet  # a fixed seed: reproducible


def test_minimal_detectable_effect_shrinks_with_more_segments():
    d = np.tile([0.3, -0.1, 0.2, 0.0], 10)
    assert stats.minimal_detectable_effect(np.tile(d, 4)) == pytest.approx(stats.minimal_detectable_effect(d) / 2,
                                                                         rel=0.02)
    with pytest.raises(ValueError, match="at least 2"):
        stats.minimal_detectable_effect([1.0])


def test_minimal_detectable_effect_is_nan_without_spread():
    # both methods at 0% on every segment (a floor): not an MDE of 0, which would read as infinite power
    assert np.isnan(stats.minimal_detectable_effect(np.zeros(10)))
    assert np.isnan(stats.minimal_detectable_effect(np.full(10, 25.0)))
    assert stats.minimal_detectable_effect(np.r_[np.zeros(9), 50.0]) > 0
