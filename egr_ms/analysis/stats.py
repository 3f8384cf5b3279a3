"""Statistics behind the evaluation tables (paper appendix C.1-C.3). Pure numpy / scipy: no simulator, no torch.

What the paper prescribes and where it lives here:
- Aggregated means: SE = SD / sqrt(n) over the sampling unit, segments in simulation and tasks on the robots
  (app. C.2) -> `mean_se`, with the sample SD (ddof=1).
- Pooled binomial rates: Wilson 95% interval over the pooled trial count (app. C.2) -> `wilson_interval`.
- Bootstrap: 10,000 resamples over segments with a fixed seed, paired for Suite 1 (app. C.2, Tables "Suite 1 /
  Suite 2 per-cell statistics") -> `bootstrap_ci`, `paired_bootstrap_ci` (percentile method).
- Suite 1: Delta = MSE_corrupt - MSE_full per segment (app. C.1), Ratio in % (Table 1) -> `suite1_delta_ratio`,
  and the cell the Suite 1 tables print (Full / corrupt MSE mean ± SE, Ratio ± SE [CI]) -> `suite1_cell`.
- Significance (app. C.3): one-sided paired Wilcoxon signed-rank on per-segment values, EGR the test arm, direction
  per metric, p exact with zeros and ties -> `wilcoxon_one_sided`, `signed_rank_null`, `METRIC_DIRECTION`;
  two-sided Fisher exact on pooled robot counts -> `fisher_exact`; markers * / ** / *** -> `significance_marker`.

>>> mean, se = mean_se([0.0, 100.0, 0.0, 0.0])
>>> round(mean, 2), round(se, 2)
(25.0, 25.0)
>>> significance_marker(wilcoxon_one_sided([5, 5, 5, 5, 5], [0, 1, 2, 3, 4], "sr").pvalue)
'*'
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy import stats as sps

ArrayLike = Sequence[float] | np.ndarray

# The paper's number of bootstrap resamples and its (unstated) fixed seed; ours is 0.
N_RESAMPLES = 10_000
SEED = 0

# H1 of the one-sided Wilcoxon, EGR being the test arm (app. C.3). Suite 1 tests the per-segment Delta even for
# the Ratio column ("for Suite 1 Ratio we test EGR Delta < baseline Delta"), hence no "ratio" key.
METRIC_DIRECTION: dict[str, str] = {
    "delta": "less",  # Suite 1: EGR Delta < baseline Delta
    "sr": "greater",  # Suite 2 success rate: EGR > baseline
    "ec": "greater",  # Suite 2 end-effector contact rate: EGR > baseline
    "dist": "less",  # Suite 2 minimum end-effector distance to the target: EGR < baseline
    "final_dist": "less",  # Suite 2 NAV: the base's distance to its work place on the last frame: EGR < baseline
}

RATIO_MODES = ("of_means", "per_segment")


def _as_1d(x: ArrayLike, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 1 or a.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D array, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} has {int((~np.isfinite(a)).sum())} non-finite values of {a.size}")
    return a


def _paired(a: ArrayLike, b: ArrayLike, names: tuple[str, str]) -> tuple[np.ndarray, np.ndarray]:
    a, b = _as_1d(a, names[0]), _as_1d(b, names[1])
    if a.shape != b.shape:
        raise ValueError(f"paired arrays differ in length: {names[0]} has {a.size}, {names[1]} has {b.size}")
    return a, b


def _check_confidence(confidence: float) -> None:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")


def mean_se(x: ArrayLike) -> tuple[float, float]:
    """(mean, SE) of per-unit values x (n,), SE = SD / sqrt(n) with the sample SD (ddof=1).

    ddof=1 is what the paper's numbers imply: its MAN UsefulOnly SR cell reads 2.78 ± 2.78 over 36 segments, which
    is one segment at 100% and 35 at 0% under ddof=1 (ddof=0 would give ± 2.74). One value gives SE = nan.

    >>> [round(v, 4) for v in mean_se([1.0, 2.0, 3.0, 4.0])]
    [2.5, 0.6455]
    """
    a = _as_1d(x, "x")
    if a.size == 1:
        return float(a[0]), math.nan
    return float(a.mean()), float(a.std(ddof=1) / math.sqrt(a.size))


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval (low, high) for a pooled binomial rate successes / trials, as fractions in [0, 1].

    Closed form: (p + z^2/2n ± z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n), z the two-sided normal quantile.
    The paper's real bi-manual Clean baseline, 28/40, prints [0.55, 0.82]:

    >>> [round(v, 4) for v in wilson_interval(28, 40)]
    [0.5457, 0.8193]
    """
    _check_confidence(confidence)
    if trials <= 0 or not 0 <= successes <= trials:
        raise ValueError(f"need 0 <= successes <= trials and trials > 0, got {successes}/{trials}")
    z = float(sps.norm.ppf(0.5 + confidence / 2))
    n, p = float(trials), successes / trials
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    # 0/n and n/n reach 0 and 1 exactly in exact arithmetic; pin them and clip the round-off elsewhere.
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == trials else min(1.0, centre + half)
    return low, high


class BootstrapCI(NamedTuple):
    """A statistic on the observed data, the SD of its bootstrap replicates, and the percentile interval."""

    estimate: float
    se: float
    low: float
    high: float


def _percentile_ci(estimate: float, reps: np.ndarray, confidence: float) -> BootstrapCI:
    lo, hi = np.quantile(reps, [(1 - confidence) / 2, (1 + confidence) / 2])  # numpy's default linear rule
    return BootstrapCI(float(estimate), float(reps.std(ddof=1)), float(lo), float(hi))


def _resample_indices(n: int, n_resamples: int, seed: int) -> np.ndarray:
    if n_resamples < 2:
        raise ValueError(f"n_resamples must be >= 2, got {n_resamples}")
    # One (R, n) draw; the same stream as R successive draws of n, so a plain loop reproduces it (see the tests).
    # Memory is R * n * 8 bytes: fine for segments or tasks, the paper's sampling units.
    return np.random.default_rng(seed).integers(0, n, size=(n_resamples, n))


def _mean_last(a: np.ndarray) -> np.ndarray:
    return a.mean(axis=-1)


def _mean_diff_last(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a - b).mean(axis=-1)


def bootstrap_ci(
    x: ArrayLike,
    stat: Callable[[np.ndarray], np.ndarray] = _mean_last,
    n_resamples: int = N_RESAMPLES,
    seed: int = SEED,
    confidence: float = 0.95,
) -> BootstrapCI:
    """Percentile bootstrap of stat over the units of x (n,); stat reduces the last axis ((R, n) -> (R,)).

    Used for the Suite 2 cells (SR, EC, Dist: mean ± SE and a 95% CI from 10,000 resamples over segments).
    The paper's MAN UsefulOnly vanilla SR (one segment at 100% of 36) prints [0.0, 8.3]:

    >>> ci = bootstrap_ci([100.0] + [0.0] * 35)
    >>> round(ci.estimate, 2), round(ci.low, 1), round(ci.high, 1)
    (2.78, 0.0, 8.3)
    """
    _check_confidence(confidence)
    a = _as_1d(x, "x")
    idx = _resample_indices(a.size, n_resamples, seed)
    reps = np.asarray(stat(a[idx]), dtype=np.float64)
    assert reps.shape == (n_resamples,), f"stat must reduce the last axis: got {reps.shape} from {idx.shape}"
    return _percentile_ci(float(stat(a)), reps, confidence)


def paired_bootstrap_ci(
    a: ArrayLike,
    b: ArrayLike,
    stat: Callable[[np.ndarray, np.ndarray], np.ndarray] = _mean_diff_last,
    n_resamples: int = N_RESAMPLES,
    seed: int = SEED,
    confidence: float = 0.95,
) -> BootstrapCI:
    """Percentile bootstrap of stat(a, b) resampling units jointly: one index draw serves a (n,) and b (n,).

    stat reduces the last axis of two (R, n) arrays to (R,); the default is the mean of a - b (e.g. EGR minus a
    baseline on the same segments). `suite1_cell` uses it with a = MSE_full, b = MSE_corrupt for the Ratio.

    >>> ci = paired_bootstrap_ci([3.0, 4.0, 5.0, 6.0], [1.0, 2.0, 3.0, 4.0])
    >>> ci.estimate, ci.low, ci.high, ci.se
    (2.0, 2.0, 2.0, 0.0)
    """
    _check_confidence(confidence)
    a, b = _paired(a, b, ("a", "b"))
    idx = _resample_indices(a.size, n_resamples, seed)
    reps = np.asarray(stat(a[idx], b[idx]), dtype=np.float64)
    assert reps.shape == (n_resamples,), f"stat must reduce the last axis: got {reps.shape} from {idx.shape}"
    return _percentile_ci(float(stat(a, b)), reps, confidence)


def suite1_delta_ratio(mse_full: ArrayLike, mse_corrupt: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Per-segment Delta = MSE_corrupt - MSE_full (app. C.1) and Ratio = 100 * Delta / MSE_full in %, each (n,).

    >>> d, r = suite1_delta_ratio([0.02, 0.05], [0.03, 0.04])
    >>> d.round(4).tolist(), r.round(1).tolist()
    ([0.01, -0.01], [50.0, -20.0])
    """
    full, corrupt = _paired(mse_full, mse_corrupt, ("mse_full", "mse_corrupt"))
    if (full <= 0).any():
        raise ValueError(f"mse_full must be > 0 for a Ratio; segments {np.flatnonzero(full <= 0).tolist()} are not")
    delta = corrupt - full
    return delta, 100.0 * delta / full


def _ratio_of_means(full: np.ndarray, corrupt: np.ndarray) -> np.ndarray:
    return 100.0 * (corrupt.mean(axis=-1) / full.mean(axis=-1) - 1.0)


@dataclass(frozen=True)
class Suite1Cell:
    """One (panel, method) row of the Suite 1 tables: Full / corrupt MSE, Delta and Ratio over n segments."""

    n: int  # segments
    full_mean: float  # mean MSE_full
    full_se: float  # SD / sqrt(n)
    corrupt_mean: float  # mean MSE_corrupt
    corrupt_se: float
    delta_mean: float  # mean per-segment Delta
    delta_se: float
    ratio: float  # Ratio in %, see suite1_cell for which one
    ratio_se: float
    ratio_low: float  # percentile bootstrap interval of the Ratio, %
    ratio_high: float


def suite1_cell(
    mse_full: ArrayLike,
    mse_corrupt: ArrayLike,
    ratio: str = "of_means",
    n_resamples: int = N_RESAMPLES,
    seed: int = SEED,
    confidence: float = 0.95,
) -> Suite1Cell:
    """Aggregate per-segment MSEs (n,) into the Suite 1 row the paper prints (Table 1, app. table "Suite 1 per-cell").

    ratio="of_means" (default): Ratio = 100 * (mean MSE_corrupt / mean MSE_full - 1), its SE the SD of the paired
    bootstrap replicates and its CI their percentiles. This is what the paper's numbers show: Table 1's Ratio
    equals (Corrupt - Full) / Full of its own mean columns in all nine cells (NAV vanilla 0.0809 / 0.0616 - 1 =
    31.3% vs +31.35%), which a mean of per-segment ratios would not, and "paired resamples" then means resampling
    (full, corrupt) pairs of a segment together. Its printed SEs equal CI width / 3.92 (NAV: 1.00 of the SE, where
    a mean's bootstrap CI is about 0.95 of SD/sqrt(n) at n = 11), i.e. a bootstrap SE, not SD/sqrt(n).
    ratio="per_segment": the mean of per-segment ratios, SE = SD / sqrt(n), CI by bootstrap of that mean.

    >>> full, corrupt = [0.01, 0.04], [0.02, 0.04]          # per-segment ratios +100% and 0%
    >>> round(suite1_cell(full, corrupt).ratio, 2), round(suite1_cell(full, corrupt, ratio="per_segment").ratio, 2)
    (20.0, 50.0)
    """
    if ratio not in RATIO_MODES:
        raise ValueError(f"unknown ratio mode {ratio!r}; choose from {', '.join(RATIO_MODES)}")
    full, corrupt = _paired(mse_full, mse_corrupt, ("mse_full", "mse_corrupt"))
    delta, per_segment = suite1_delta_ratio(full, corrupt)
    if ratio == "of_means":
        ci = paired_bootstrap_ci(full, corrupt, _ratio_of_means, n_resamples, seed, confidence)
        r, r_se = ci.estimate, ci.se
    else:
        ci = bootstrap_ci(per_segment, _mean_last, n_resamples, seed, confidence)
        r, r_se = mean_se(per_segment)
    return Suite1Cell(
        full.size, *mean_se(full), *mean_se(corrupt), *mean_se(delta), r, r_se, ci.low, ci.high
    )


EXACT_WILCOXON = "exact signed-rank (zero differences dropped, ties mid-ranked)"


class WilcoxonResult(NamedTuple):
    """The statistic (one-sided: sum of ranks of positive test - reference differences, the paper's W), p-value,
    the pair count, the non-zero difference count, the alternative used, a note when degenerate, and the test."""

    statistic: float
    pvalue: float
    n: int
    n_nonzero: int
    alternative: str
    note: str = ""
    test: str = EXACT_WILCOXON


def signed_rank_null(ranks: ArrayLike) -> np.ndarray:
    """Exact null distribution of the signed-rank sum W+ over the given (mid-)ranks of the non-zero differences.

    Under H0 each difference is positive or negative with probability 1/2, independently, so W+ is the sum of a
    random subset of the ranks. Mid-ranks are multiples of 1/2: the returned pmf is over 2 W+ = 0, 1, ..., 2 sum.

    >>> signed_rank_null([1, 2]).tolist()  # W+ in {0, 1, 2, 3}: 2 W+ in {0, 2, 4, 6}
    [0.25, 0.0, 0.25, 0.0, 0.25, 0.0, 0.25]
    """
    doubled = np.rint(2 * np.asarray(ranks, dtype=np.float64)).astype(np.int64)
    pmf = np.zeros(int(doubled.sum()) + 1)
    pmf[0], top = 1.0, 0
    for r in doubled:  # convolve with (1/2, 1/2) at shift r; probabilities stay in [0, 1]
        shifted = np.zeros_like(pmf)
        shifted[r:top + r + 1] = pmf[:top + 1]
        pmf = 0.5 * (pmf + shifted)
        top += r
    return pmf


def wilcoxon_one_sided(test_arm: ArrayLike, reference: ArrayLike, alternative: str) -> WilcoxonResult:
    """One-sided paired Wilcoxon signed-rank of test_arm (n,) against reference (n,), paired by segment (app. C.3).

    alternative is "less" / "greater" (H1 on test_arm - reference) or a metric key of METRIC_DIRECTION ("delta",
    "sr", "ec", "dist"). Zero differences are dropped (zero_method "wilcox"), as the paper's Suite 2 NAV table
    counts "nonzero diffs" and quotes the floor p = 2^-nonzero. The p-value is always exact (``signed_rank_null``),
    ties included: scipy's "auto" switches to the normal approximation when there are zeros or ties, which on
    our success rates (many ties at 0, 50 and 100%) moved p by about 0.01. All differences zero gives p = 1.0
    with a note. The paper's NAV SingleUseful row, 4 non-zero differences all favouring EGR, reads W = 10,
    p = 0.0625:

    >>> r = wilcoxon_one_sided([100, 80, 60, 40, 0, 0, 0, 0, 0, 0, 0], [95, 70, 45, 20, 0, 0, 0, 0, 0, 0, 0], "sr")
    >>> r.statistic, r.pvalue, r.n_nonzero
    (10.0, 0.0625, 4)
    """
    alt = METRIC_DIRECTION.get(alternative, alternative)
    if alt not in ("less", "greater"):
        choices = ", ".join(["less", "greater", *METRIC_DIRECTION])
        raise ValueError(f"unknown alternative {alternative!r}; choose from {choices}")
    t, ref = _paired(test_arm, reference, ("test_arm", "reference"))
    d = t - ref
    nonzero = d[d != 0]
    if nonzero.size == 0:
        return WilcoxonResult(0.0, 1.0, d.size, 0, alt, "all paired differences are zero; no evidence either way")
    ranks = sps.rankdata(np.abs(nonzero))  # ties share their mean rank
    w_plus = float(ranks[nonzero > 0].sum())
    pmf = signed_rank_null(ranks)
    k = int(round(2 * w_plus))
    p = pmf[k:].sum() if alt == "greater" else pmf[: k + 1].sum()
    return WilcoxonResult(w_plus, float(min(1.0, p)), d.size, int(nonzero.size), alt)


class FisherResult(NamedTuple):
    """Sample odds ratio odds_a / odds_b (inf or nan where a count is zero) and the two-sided p-value."""

    odds_ratio: float
    pvalue: float


def fisher_exact(success_a: int, trials_a: int, success_b: int, trials_b: int) -> FisherResult:
    """Two-sided Fisher exact test on the 2x2 table [[s_a, f_a], [s_b, f_b]] of pooled trials (app. C.3).

    Pass EGR as arm a: the paper's odds ratios are EGR odds / baseline odds (bi-manual Clean: 32/40 vs 28/40 ->
    1.71, p = 0.4391).

    >>> r = fisher_exact(32, 40, 28, 40)
    >>> round(r.odds_ratio, 2), round(r.pvalue, 4)
    (1.71, 0.4391)
    """
    for s, n, arm in ((success_a, trials_a, "a"), (success_b, trials_b, "b")):
        if n <= 0 or not 0 <= s <= n:
            raise ValueError(f"arm {arm}: need 0 <= successes <= trials and trials > 0, got {s}/{n}")
    table = [[success_a, trials_a - success_a], [success_b, trials_b - success_b]]
    res = sps.fisher_exact(table, alternative="two-sided")
    return FisherResult(float(res.statistic), float(res.pvalue))


def significance_marker(p: float) -> str:
    """The paper's markers: "***" p < 0.001, "**" p < 0.01, "*" p < 0.05, else "" (also for nan).

    >>> [significance_marker(p) for p in (0.0009, 0.001, 0.0099, 0.01, 0.049, 0.05, float("nan"))]
    ['***', '**', '**', '*', '*', '', '']
    """
    for threshold, marker in ((0.001, "***"), (0.01, "**"), (0.05, "*")):
        if p < threshold:  # False for nan, so nan falls through to ""
            return marker
    return ""


def relative_gain(new: float, old: float) -> float:
    """(new - old) / old, the paper's "relative" gains (MAN NoUseless SR 9.44 -> 16.53 is +75%); nan if old is 0.

    >>> round(100 * relative_gain(16.53, 9.44))
    75
    """
    return (new - old) / old if old != 0 else math.nan


# ---- over training seeds (issue 16: rliable's practice, Agarwal et al. 2021) ---------------------------------------


def _seeds_by_segments(x: ArrayLike, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2 or min(a.shape) < 1:
        raise ValueError(f"{name} must be (seeds, segments) with at least one of each, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} has non-finite values")
    return a


def _stratified_draws(test: np.ndarray, ref: np.ndarray, n_resamples: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(R, S_test, n) and (R, S_ref, n) replicates: the segments drawn with replacement, then within each drawn
    segment (a stratum) each method's seeds drawn with replacement, independently per method."""
    if n_resamples < 2:
        raise ValueError(f"n_resamples must be >= 2, got {n_resamples}")
    rng = np.random.default_rng(seed)
    n = test.shape[1]
    segs = rng.integers(0, n, size=(n_resamples, 1, n))
    t = test[rng.integers(0, test.shape[0], size=(n_resamples, test.shape[0], n)), segs]
    r = ref[rng.integers(0, ref.shape[0], size=(n_resamples, ref.shape[0], n)), segs]
    return t, r


def probability_of_improvement(test: ArrayLike, ref: ArrayLike) -> float:
    """rliable's P(test > ref) for (seeds, segments) scores: on each segment, the fraction of (test seed, reference
    seed) pairs where the test arm scores higher, ties counting 1/2, averaged over the segments.

    >>> probability_of_improvement([[1.0, 0.0], [1.0, 1.0]], [[0.0, 0.0]])  # segment 1: 1; segment 2: (1/2 + 1)/2
    0.875
    """
    t, r = _seeds_by_segments(test, "test"), _seeds_by_segments(ref, "ref")
    if t.shape[1] != r.shape[1]:
        raise ValueError(f"test and ref must score the same segments, got {t.shape[1]} and {r.shape[1]}")
    return float(_poi(t[None], r[None])[0])


def _poi(t: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(R,) probability of improvement of (R, S_t, n) over (R, S_r, n)."""
    d = t[:, :, None, :] - r[:, None, :, :]  # (R, S_t, S_r, n)
    return ((d > 0) + 0.5 * (d == 0)).mean(axis=(1, 2, 3))


class SeedComparison(NamedTuple):
    """EGR (test) against a baseline over seeds and segments: the mean difference with its stratified-bootstrap
    interval, the probability of improvement with its interval, and the counts behind them."""

    diff: float
    diff_low: float
    diff_high: float
    poi: float
    poi_low: float
    poi_high: float
    n_segments: int
    seeds_test: int
    seeds_ref: int


def compare_over_seeds(test: ArrayLike, ref: ArrayLike, n_resamples: int = N_RESAMPLES, seed: int = SEED,
                       confidence: float = 0.95) -> SeedComparison:
    """Stratified bootstrap (rliable) of two methods' (seeds, segments) scores, e.g. per-segment success rates.

    The difference is mean(test) - mean(ref) over all (seed, segment) cells; its percentile interval and the
    probability of improvement's come from ``n_resamples`` replicates of ``_stratified_draws``. Seeds of the two
    methods are not paired (seed K of one method shares nothing with seed K of another but the demos).

    >>> c = compare_over_seeds([[1.0, 1.0], [1.0, 1.0]], [[0.0, 0.0], [0.0, 0.0]], n_resamples=100)
    >>> c.diff, c.diff_low, c.diff_high, c.poi
    (1.0, 1.0, 1.0, 1.0)
    """
    _check_confidence(confidence)
    t, r = _seeds_by_segments(test, "test"), _seeds_by_segments(ref, "ref")
    if t.shape[1] != r.shape[1]:
        raise ValueError(f"test and ref must score the same segments, got {t.shape[1]} and {r.shape[1]}")
    tr, rr = _stratified_draws(t, r, n_resamples, seed)
    q = [(1 - confidence) / 2, (1 + confidence) / 2]
    d_lo, d_hi = np.quantile(tr.mean(axis=(1, 2)) - rr.mean(axis=(1, 2)), q)
    p_lo, p_hi = np.quantile(_poi(tr, rr), q)
    return SeedComparison(float(t.mean() - r.mean()), float(d_lo), float(d_hi), probability_of_improvement(t, r),
                          float(p_lo), float(p_hi), t.shape[1], t.shape[0], r.shape[0])


def minimal_detectable_effect(differences: ArrayLike, alpha: float = 0.05, power: float = 0.8) -> float:
    """The smallest mean paired difference a one-sided test at level ``alpha`` detects with probability
    ``power`` over these n per-segment differences' spread: (z_(1-alpha) + z_power) * SD / sqrt(n), divided by
    the square root of 3 / pi, the Wilcoxon signed-rank test's efficiency against the t test under normal
    differences. A normal approximation, meant as a scale next to the measured effect, not as an exact power. nan
    when the differences have no spread (say, both methods at 0% on every segment): there is nothing to scale a
    test by, and an MDE of 0 would read as infinite power.

    >>> round(minimal_detectable_effect([1.0, -1.0] * 8), 3)  # 2.487 * 1.033 / 4 / 0.977
    0.657
    """
    d = _as_1d(differences, "differences")
    if d.size < 2:
        raise ValueError(f"need at least 2 differences, got {d.size}")
    if not (0 < alpha < 1 and 0 < power < 1):
        raise ValueError(f"alpha and power must be in (0, 1), got {alpha}, {power}")
    if np.ptp(d) == 0:
        return float("nan")
    z = sps.norm.ppf(1 - alpha) + sps.norm.ppf(power)
    return float(z * d.std(ddof=1) / math.sqrt(d.size) / math.sqrt(3 / math.pi))
