"""Interval estimates over seeds (ebtl_core.analysis.stats): hand-checkable cases."""
import math
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from ebtl_core.analysis import stats
from ebtl_core.analysis.metrics import aggregate
from ebtl_core.analysis.stats import (curve_band, difference_interval, interval, iqm, stratified_interval,
                                      summarize)


def test_iqm_of_known_arrays():
    assert iqm([1, 2, 3, 4]) == pytest.approx(2.5)  # one value cut at each end: mean(2, 3)
    assert iqm(np.arange(8.0)) == pytest.approx(3.5)  # mean(2, 3, 4, 5)
    assert iqm([0, 0, 1, 1, 1, 1, 100, -100]) == pytest.approx(0.75)  # outliers cut: mean(0, 1, 1, 1)
    assert iqm([1.0, 2.0, 6.0]) == pytest.approx(3.0)  # fewer than 4: floor(3/4) = 0 cut, the mean
    assert iqm([5.0]) == 5.0
    assert math.isnan(iqm([]))
    np.testing.assert_allclose(iqm([[1, 10], [2, 20], [3, 30], [4, 40]], axis=0), [2.5, 25.0])
    x = np.random.default_rng(0).normal(size=40)
    from scipy.stats import trim_mean
    assert iqm(x) == pytest.approx(trim_mean(x, 0.25))
    assert iqm(x) == pytest.approx(np.sort(x)[10:30].mean())


@pytest.mark.parametrize("statistic", ["mean", "iqm"])
def test_interval_contains_point_and_shrinks_with_more_seeds(statistic):
    rng = np.random.default_rng(1)
    few, many = rng.normal(size=5), rng.normal(size=200)
    for x in (few, many):
        point, low, high = interval(x, statistic)
        assert low <= point <= high and low < high
        assert point == pytest.approx(np.mean(x) if statistic == "mean" else iqm(x))
    width = lambda x: np.subtract(*interval(x, statistic)[:0:-1])
    assert width(many) < width(few) / 2
    # a wider confidence gives a wider interval
    p, lo90, hi90 = interval(many, statistic, confidence=0.9)
    _, lo99, hi99 = interval(many, statistic, confidence=0.99)
    assert lo99 < lo90 < p < hi90 < hi99


def test_interval_of_a_tiny_sample_by_hand():
    # three seeds, 3^3 = 27 equally likely resamples: the all-1 and all-3 ones (1/27 = 3.7% each) are
    # the 2.5% and 97.5% percentiles, so the 95% interval of the mean is exactly [1, 3]
    assert interval([1.0, 2.0, 3.0], reps=20000) == (2.0, 1.0, 3.0)
    # identical seeds: no spread
    assert interval([0.7, 0.7, 0.7]) == pytest.approx((0.7, 0.7, 0.7))


def test_interval_is_reproducible_for_a_fixed_seed():
    x = np.random.default_rng(2).random(7)
    assert interval(x, "iqm", seed=5) == interval(x, "iqm", seed=5)
    assert interval(x, seed=5) != interval(x, seed=6)
    # the documented draw: rng.integers(0, n, (reps, n)) picks the seeds of each resample
    idx = np.random.default_rng(5).integers(0, 7, size=(300, 7))
    low, high = np.percentile(x[idx].mean(axis=1), [2.5, 97.5])
    assert interval(x, reps=300, seed=5) == (pytest.approx(x.mean()), pytest.approx(low), pytest.approx(high))


def test_one_seed_has_nan_bounds_and_nans_are_dropped():
    point, low, high = interval([0.4])
    assert point == 0.4 and math.isnan(low) and math.isnan(high)
    assert all(math.isnan(v) for v in interval([]))
    assert all(math.isnan(v) for v in interval([np.nan, np.nan]))
    assert interval([0.4, np.nan])[0] == 0.4 and math.isnan(interval([0.4, np.nan])[1])
    assert interval([1.0, np.nan, 2.0, 3.0], reps=500) == interval([1.0, 2.0, 3.0], reps=500)


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="statistic"):
        interval([1, 2], "median")
    with pytest.raises(ValueError, match="confidence"):
        interval([1, 2], confidence=95)
    with pytest.raises(ValueError, match="reps"):
        interval([1, 2], reps=0)


@pytest.mark.parametrize("statistic", ["mean", "iqm"])
def test_stratified_with_one_task_is_the_plain_bootstrap(statistic):
    x = np.random.default_rng(3).normal(size=9)
    assert stratified_interval({"task": x}, statistic, reps=1000, seed=4) == interval(x, statistic, reps=1000, seed=4)


def test_stratified_aggregates_and_strata():
    a, b = np.array([0.0, 0.1, 0.2, 0.3]), np.array([1.0, 1.1, 1.2, 1.3, 1.4, 1.5])
    # mean: the mean of the per-task means (tasks weigh the same, whatever their seed counts)
    point, low, high = stratified_interval({"a": a, "b": b})
    assert point == pytest.approx((a.mean() + b.mean()) / 2)
    assert low <= point <= high
    # resampling stays within each task: the aggregate never leaves the range a mix of strata can give
    assert low >= (a.min() + b.min()) / 2 and high <= (a.max() + b.max()) / 2
    # the stratified interval is narrower than resampling the pooled values ignoring the tasks
    pooled = interval(np.concatenate([a, b]))
    assert high - low < pooled[2] - pooled[1]
    # iqm: the IQM of every value pooled
    assert stratified_interval({"a": a, "b": b}, "iqm")[0] == pytest.approx(iqm(np.concatenate([a, b])))
    # reproducible; one single-seed task leaves the spread unknown; an empty task makes it undefined
    assert stratified_interval({"a": a, "b": b}, seed=1) == stratified_interval({"a": a, "b": b}, seed=1)
    p, lo, hi = stratified_interval({"a": a, "b": [2.0]})
    assert p == pytest.approx((a.mean() + 2.0) / 2) and math.isnan(lo) and math.isnan(hi)
    assert all(math.isnan(v) for v in stratified_interval({"a": a, "b": []}))
    assert all(math.isnan(v) for v in stratified_interval({}))


def _per_run():
    return pd.DataFrame({
        "method": ["ebtl", "ebtl", "ebtl", "ebtl", "none", "none", "aa"],
        "q": [0.5, 0.5, 0.5, 0.5, np.nan, np.nan, np.nan],
        "auc": [0.2, 0.4, 0.3, 0.9, 0.1, 0.15, 0.5],
        "correct_rate": [0.8, 0.9, np.nan, 0.7, np.nan, np.nan, 1.0],
    })


def test_summarize_is_a_richer_aggregate():
    df = _per_run()
    out = summarize(df, ["method", "q"], ["auc", "correct_rate"], reps=500)
    old = aggregate(df, ["method", "q"], ["auc", "correct_rate"])
    # the same groups in the same order (NaN q is a group), the same mean, std and seed count
    pd.testing.assert_frame_equal(out[old.columns], old)
    for v in ("auc", "correct_rate"):
        assert [f"{v}_{s}" for s in ("mean", "mean_low", "mean_high", "std", "iqm", "iqm_low", "iqm_high")] == \
            [c for c in out.columns if c.startswith(v)]
    assert out.columns[-1] == "seeds"
    row = out.set_index("method").loc["ebtl"]
    assert row["seeds"] == 4
    assert row["auc_iqm"] == pytest.approx(0.35)  # mean of the middle two of 0.2, 0.3, 0.4, 0.9
    # every cell is interval() of the group's values with the same seed
    x = df.loc[df["method"] == "ebtl", "auc"].to_numpy()
    assert (row["auc_mean"], row["auc_mean_low"], row["auc_mean_high"]) == interval(x, "mean", reps=500)
    assert (row["auc_iqm"], row["auc_iqm_low"], row["auc_iqm_high"]) == interval(x, "iqm", reps=500)
    # NaNs are left out of a value's statistics; seeds still counts the runs
    assert row["correct_rate_mean"] == pytest.approx(0.8)
    aa = out.set_index("method").loc["aa"]
    assert aa["seeds"] == 1 and aa["auc_mean"] == 0.5 and math.isnan(aa["auc_mean_low"])
    none = out.set_index("method").loc["none"]
    assert math.isnan(none["correct_rate_mean"]) and none["seeds"] == 2
    # a group's numbers do not depend on the other groups
    alone = summarize(df[df["method"] == "ebtl"], ["method", "q"], ["auc", "correct_rate"], reps=500)
    pd.testing.assert_series_equal(alone.iloc[0], out.iloc[[i for i, m in enumerate(out["method"]) if m == "ebtl"][0]],
                                   check_names=False)
    # deterministic
    pd.testing.assert_frame_equal(out, summarize(df, ["method", "q"], ["auc", "correct_rate"], reps=500))


def test_summarize_of_nothing():
    out = summarize(_per_run().iloc[:0], ["method"], ["auc"])
    assert out.empty and "auc_iqm_high" in out.columns and "seeds" in out.columns


@pytest.mark.parametrize("statistic", ["mean", "iqm"])
def test_curve_band_is_the_per_point_interval(statistic):
    curves = np.random.default_rng(6).random((6, 25)).cumsum(axis=1)
    point, low, high = curve_band(curves, statistic, reps=400, seed=2)
    assert point.shape == low.shape == high.shape == (25,)
    assert np.all(low <= point) and np.all(point <= high)
    for j in (0, 7, 24):
        np.testing.assert_allclose((point[j], low[j], high[j]), interval(curves[:, j], statistic, reps=400, seed=2),
                                   rtol=1e-12)
    # reproducible; more seeds, a narrower band
    for a, b in zip((point, low, high), curve_band(curves, statistic, reps=400, seed=2)):
        np.testing.assert_array_equal(a, b)
    many = np.random.default_rng(7).random((60, 25)).cumsum(axis=1)
    w_many = np.subtract(*curve_band(many, statistic, reps=400)[:0:-1])
    assert np.mean(w_many) < 0.75 * np.mean(high - low)


def test_curve_band_chunks_holes_and_single_seeds(monkeypatch):
    import ebtl_core.analysis.stats as stats
    curves = np.random.default_rng(8).random((4, 10))
    whole = curve_band(curves, reps=300)
    monkeypatch.setattr(stats, "_CHUNK_VALUES", 1)  # one point per chunk: the same numbers
    for a, b in zip(whole, curve_band(curves, reps=300)):
        np.testing.assert_allclose(a, b, rtol=1e-12)
    holed = curves.copy()
    holed[1, 3] = np.nan  # a seed without this evaluation: that point over the other seeds
    p, lo, hi = curve_band(holed, reps=300)
    assert (p[3], lo[3], hi[3]) == interval(curves[[0, 2, 3], 3], reps=300)
    np.testing.assert_allclose(p[:3], whole[0][:3])
    p, lo, hi = curve_band(curves[:1])  # one seed: the curve itself, no band
    np.testing.assert_array_equal(p, curves[0])
    assert np.isnan(lo).all() and np.isnan(hi).all()
    with pytest.raises(ValueError, match="seeds, points"):
        curve_band(np.zeros((2, 2, 2)))


def test_stats_needs_no_torch():
    code = "import sys, ebtl_core.analysis.stats; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.parametrize("statistic", ["mean", "iqm"])
def test_agrees_with_scipy_bootstrap(statistic):
    """A peer that imports everywhere (rliable does not import beside pandas 3): scipy.stats.bootstrap
    with the percentile method resamples each of several unpaired samples on its own, which is the
    stratified bootstrap. Same definitions: the bounds must agree to Monte-Carlo error (scipy 1.17 even
    draws the same indices from the same generator seed, so there they are equal)."""
    from scipy.stats import bootstrap, trim_mean
    per_task = {"mean": np.mean, "iqm": lambda a, axis: trim_mean(a, 0.25, axis=axis)}[statistic]
    x = np.random.default_rng(3).normal(size=(10, 3))  # runs x tasks
    tasks = [x[:, i] for i in range(3)]

    def aggregate(*samples, axis=-1):  # rliable's: mean of per-task means; IQM of all runs pooled
        if statistic == "mean":
            return np.mean([s.mean(axis=axis) for s in samples], axis=0)
        return per_task(np.concatenate(samples, axis=axis), axis=axis)

    peer = bootstrap(tasks, aggregate, n_resamples=50000, method="percentile", paired=False,
                     vectorized=True, random_state=np.random.default_rng(0))
    mine = stratified_interval({i: t for i, t in enumerate(tasks)}, statistic, reps=50000)
    assert mine[0] == pytest.approx(float(aggregate(*tasks)))
    np.testing.assert_allclose(mine[1:], (peer.confidence_interval.low, peer.confidence_interval.high),
                               atol=0.02)
    one = bootstrap((tasks[0],), lambda s, axis=-1: per_task(s, axis=axis), n_resamples=50000,
                    method="percentile", vectorized=True, random_state=np.random.default_rng(0))
    np.testing.assert_allclose(interval(tasks[0], statistic, reps=50000)[1:],
                               (one.confidence_interval.low, one.confidence_interval.high), atol=0.03)


@pytest.mark.parametrize("statistic", ["mean", "iqm"])
def test_difference_interval_is_the_two_sample_bootstrap(statistic):
    """after - before, each group resampled on its own: scipy.stats.bootstrap with two unpaired samples
    and the percentile method is the same definition (bounds within Monte-Carlo error)."""
    from scipy.stats import bootstrap, trim_mean
    per = {"mean": np.mean, "iqm": lambda a, axis: trim_mean(a, 0.25, axis=axis)}[statistic]
    rng = np.random.default_rng(4)
    before, after = rng.normal(0.0, 1.0, 10), rng.normal(1.5, 1.0, 8)
    point, low, high = difference_interval(before, after, statistic, reps=50000)
    assert point == pytest.approx(float(per(after, axis=None) - per(before, axis=None)))
    peer = bootstrap((before, after), lambda a, b, axis=-1: per(b, axis=axis) - per(a, axis=axis),
                     n_resamples=50000, method="percentile", paired=False, vectorized=True,
                     random_state=np.random.default_rng(0))
    np.testing.assert_allclose((low, high), (peer.confidence_interval.low, peer.confidence_interval.high), atol=0.03)
    assert low > 0   # 1.5 apart with 8-10 seeds: the interval excludes 0
    same = difference_interval(before, before + 0.0, statistic, reps=2000)
    assert same[0] == 0 and same[1] < 0 < same[2]   # a group against itself: 0 inside
    # the arguments' order is the sign; fixed seed, fixed numbers; NaN dropped; tiny groups
    flipped = difference_interval(after, before, statistic, reps=50000)
    assert flipped[0] == -point and flipped[1] < 0 and flipped[2] < 0
    assert difference_interval(before, after, statistic, reps=500) == difference_interval(before, after, statistic, reps=500)
    assert difference_interval([*before, np.nan], after, statistic, reps=500) == difference_interval(before, after, statistic, reps=500)
    assert np.isnan(difference_interval([1.0], after)[1]) and np.isnan(difference_interval([], after)[0])


def test_auroc_is_the_mann_whitney_probability():
    from ebtl_core.analysis.stats import auroc
    assert auroc([3, 4, 5], [0, 1, 2]) == 1.0
    assert auroc([0, 1], [2, 3]) == 0.0
    assert auroc([1, 1], [1, 1]) == 0.5                       # ties count a half
    # by hand: pairs (2>1), (2=2 half), (2<3), (4>1), (4>2), (4>3) -> 4.5 / 6
    assert auroc([2, 4], [1, 2, 3]) == pytest.approx(4.5 / 6)
    assert np.isnan(auroc([], [1.0]))
    rng = np.random.default_rng(0)
    a, b = rng.normal(1, 1, 400), rng.normal(0, 1, 300)
    brute = np.mean(a[:, None] > b[None, :]) + 0.5 * np.mean(a[:, None] == b[None, :])
    assert auroc(a, b) == pytest.approx(brute)
    a, b = np.round(a), np.round(b)                           # many ties, as float32 scores have
    brute = np.mean(a[:, None] > b[None, :]) + 0.5 * np.mean(a[:, None] == b[None, :])
    assert auroc(a, b) == pytest.approx(brute) and auroc(a, [*b, np.nan]) == pytest.approx(brute)


def _coverage(n: int, statistic: str, method: str, trials: int = 300) -> float:
    """Share of ``trials`` normal samples of ``n`` seeds whose 95% interval covers the true value (0)."""
    rng = np.random.default_rng(12345)
    hits = 0
    for i in range(trials):
        _, low, high = stats.interval(rng.normal(size=n), statistic, method=method, seed=i, reps=1000)
        hits += low <= 0.0 <= high
    return hits / trials


def test_percentile_bootstrap_of_three_seeds_is_min_max_and_undercovers():
    """The reason `report paper` uses t intervals: with 3 seeds the 95% percentile interval of the
    mean is (to interpolation) [min, max], which covers the true mean 75% of the time at most."""
    x = np.array([0.1, 0.5, 0.9])
    _, low, high = stats.interval(x, "mean")
    assert low == pytest.approx(x.min(), abs=0.02) and high == pytest.approx(x.max(), abs=0.02)
    assert _coverage(3, "mean", "percentile") < 0.8
    assert _coverage(5, "mean", "percentile") < 0.88


@pytest.mark.parametrize("n", [3, 5, 10])
@pytest.mark.parametrize("statistic", ["mean", "iqm"])
def test_t_intervals_hold_their_coverage_with_few_seeds(n, statistic):
    """Simulated coverage of nominal 95% with 3, 5 and 10 seeds (normal data): >= 0.9 for the mean
    (Student's t, exact for normal data) and the IQM (t over its bootstrap standard error)."""
    cover = _coverage(n, statistic, "t")
    assert 0.9 <= cover <= 0.99, cover


def test_t_interval_by_hand_and_deterministic():
    from scipy.stats import t as student
    x = [1.0, 2.0, 4.0]
    point, low, high = stats.interval(x, "mean", method="t")
    half = student.ppf(0.975, 2) * np.std(x, ddof=1) / np.sqrt(3)
    assert (point, low, high) == pytest.approx((7 / 3, 7 / 3 - half, 7 / 3 + half))
    y = np.arange(8.0) ** 1.5
    assert stats.interval(y, "iqm", method="t") == stats.interval(y, "iqm", method="t")
    assert stats.curve_band(np.c_[y, y], "iqm", method="t")[1][0] == pytest.approx(stats.interval(y, "iqm", method="t")[1])
    with pytest.raises(ValueError, match="method"):
        stats.interval(x, method="bca")
    # a share's interval is cut to [0, 1], where its mean lies; inside the range nothing changes
    shares = [0.21, 0.54, 0.68]
    p_, lo_, hi_ = stats.interval(shares, "mean", method="t")
    assert lo_ < 0 < 1 < hi_ and stats.interval(shares, "mean", method="t", bounds=(0, 1)) == (p_, 0.0, 1.0)
    assert stats.interval([0.4, 0.5, 0.6], method="t", bounds=(0, 1)) == stats.interval([0.4, 0.5, 0.6], method="t")
    assert stats.interval([0.4], method="t", bounds=(0, 1))[1] != stats.interval([0.4], method="t", bounds=(0, 1))[1]   # NaN stays
    # a curve band likewise (a family's eval_bounds): each point cut as its interval is, NaN kept
    rates = np.array([[0.21, 0.5, 0.4], [0.54, 0.5, np.nan], [0.68, 0.6, np.nan]])
    cut = stats.curve_band(rates, method="t", bounds=(0, 1))
    for j in range(3):
        assert (cut[0][j], cut[1][j], cut[2][j]) == pytest.approx(
            stats.interval(rates[:, j], method="t", bounds=(0, 1)), nan_ok=True)
    assert cut[1][0] == 0.0 and cut[2][0] == 1.0 and np.isnan(cut[1][2])
    # and a summary's cells, per value (an unbounded value, a difference, is left as it is)
    frame = pd.DataFrame({"g": ["a"] * 3, "rate": shares, "diff": shares})
    out = stats.summarize(frame, ["g"], ["rate", "diff"], method="t", bounds={"rate": stats.SHARE}).iloc[0]
    assert (out["rate_mean_low"], out["rate_mean_high"]) == (0.0, 1.0)
    assert (out["diff_mean_low"], out["diff_mean_high"]) == (lo_, hi_)
    assert 0.0 <= out["rate_iqm_low"] <= out["rate_iqm_high"] <= 1.0
    # Welch's interval of a difference of means
    d, lo, hi = stats.difference_interval([1.0, 2.0, 3.0], [2.0, 4.0, 6.0, 8.0], method="t")
    assert d == pytest.approx(3.0) and lo < 3.0 < hi


def test_paired_permutation_p():
    a = np.array([0.1, 0.2, 0.3, 0.4, 0.5])
    assert stats.permutation_p(a, a + 1.0) == pytest.approx(2 / 2 ** 5)     # every seed better: the exact minimum
    assert stats.permutation_p(a, a) == 1.0
    assert stats.permutation_p(a, a + 1.0) == stats.permutation_p(a, a + 1.0)   # deterministic
    assert np.isnan(stats.permutation_p([0.1], [0.2]))
    assert stats.permutation_p([0.1, 0.2, 0.3], [0.5, 0.6, 0.7], paired=False) == pytest.approx(0.1)  # 2 of 20 splits


def test_permutation_p_says_the_smallest_p_its_null_distribution_allows():
    p, floor = stats.permutation_p([0.1, 0.2, 0.3], [0.5, 0.6, 0.7], paired=True, floor=True)
    assert p == floor == 0.25                                  # 3 pairs: 2 / 2^3
    _, floor = stats.permutation_p([0.1, 0.2, 0.3, 0.4], [0.1, 0.6, 0.7, 0.8], paired=True, floor=True)
    assert floor == 0.25                                       # a tied pair swaps to itself: 2 / 2^3, not 2 / 2^4
    _, floor = stats.permutation_p([0.1, 0.2, 0.3], [0.5, 0.6, 0.7, 0.8], paired=False, floor=True)
    assert abs(floor - 2 / 35) < 1e-12                         # 3 vs 4: 2 / C(7, 3)
    assert stats.permutation_p([1.0, 1.0], [1.0, 1.0], floor=True) == (1.0, 1.0)
