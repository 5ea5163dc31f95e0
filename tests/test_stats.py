"""The tables' estimators against hand-computed values (and scipy where it defines them)."""

import math

import numpy as np
import pytest
import scipy.stats

from ldsc_jax import stats


def test_iqm_cuts_a_quarter_from_each_end():
    assert stats.iqm([0, 1, 2, 3, 4, 5, 6, 7]) == pytest.approx((2 + 3 + 4 + 5) / 4)
    assert stats.iqm([10, 1, 3, 2, 5]) == pytest.approx((2 + 3 + 5) / 3)      # floor(5 / 4) = 1 cut per end
    assert stats.iqm([0, 100, 100, 100, 100, 100, 100, 0]) == 100.0
    assert stats.iqm([4.0]) == 4.0
    rng = np.random.default_rng(3)
    for n in (3, 7, 8, 9, 13):
        x = rng.normal(size=(n, 2))
        assert stats.iqm(x) == pytest.approx(scipy.stats.trim_mean(x, 0.25, axis=None))


def test_bootstrap_interval_of_two_runs_spans_them():
    # Resampling two runs gives a (1/4), (a + b) / 2 (1/2) or b (1/4): the 2.5% and 97.5% points are a and b.
    assert stats.bootstrap_interval([20.0, 80.0]) == (20.0, 80.0)
    low, high = stats.bootstrap_interval([0, 100, 100, 100, 100, 100, 100, 100])
    assert (low, high) == (62.5, 100.0)       # 4+ zeros in 8 draws at 1/8: 1.8%; 3+: 6.7%
    assert 0 <= low <= high <= 100


@pytest.mark.parametrize("value", [0.0, 100.0])
def test_all_equal_seeds_give_a_point_interval(value):
    assert stats.bootstrap_interval([value] * 8) == (value, value)
    assert stats.bootstrap_interval([value] * 8, "iqm") == (value, value)
    s = stats.summarize([value] * 8)
    assert (s["mean"], s["std"], s["ci_low"], s["ci_high"], s["iqm"], s["n"]) == (value, 0.0, value, value, value, 8)


def test_summarize_leaves_out_frozen_seeds_and_is_reproducible():
    s = stats.summarize([100, np.nan, 0, 100])
    assert s["n"] == 3 and s["mean"] == pytest.approx(200 / 3) and s["std"] == pytest.approx(np.std([100, 0, 100]))
    assert stats.summarize([100, np.nan, 0, 100]) == s
    empty = stats.summarize([np.nan])
    assert empty["n"] == 0 and math.isnan(empty["mean"]) and math.isnan(empty["ci_low"])


def test_the_bootstrap_is_stratified_by_task():
    # Two tasks whose runs are constant within each task: every resample has the same per-task means.
    scores = np.array([[0.0, 100.0], [0.0, 100.0], [0.0, 100.0]])
    assert stats.bootstrap_interval(scores) == (50.0, 50.0)


def test_probability_of_improvement_by_hand():
    assert stats.probability_of_improvement([100] * 8, [0] * 8) == 1.0
    assert stats.probability_of_improvement([0] * 8, [100] * 8) == 0.0
    assert stats.probability_of_improvement([50] * 8, [50] * 8) == 0.5
    # pairs (1, 2) no, (1, 0) yes, (2, 2) tie, (2, 0) yes: (2 + 0.5) / 4
    assert stats.probability_of_improvement([1, 2], [2, 0]) == pytest.approx(0.625)
    # averaged over tasks: task 0 always better (1), task 1 always worse (0)
    assert stats.probability_of_improvement([[1, 0], [1, 0]], [[0, 1], [0, 1]]) == 0.5
    rng = np.random.default_rng(0)
    x, y = rng.integers(0, 11, 8) * 10.0, rng.integers(0, 11, 6) * 10.0
    u = scipy.stats.mannwhitneyu(x, y, alternative="greater").statistic
    assert stats.probability_of_improvement(x, y) == pytest.approx(u / (8 * 6))


def test_improvement_interval():
    assert stats.improvement_interval([100] * 8, [0] * 8) == (1.0, 1.0)
    low, high = stats.improvement_interval([100, 100, 100, 0], [0, 0, 0, 100])
    assert 0.0 <= low < stats.probability_of_improvement([100, 100, 100, 0], [0, 0, 0, 100]) < high <= 1.0


def test_bootstrap_band_brackets_the_mean_curve():
    curves = np.array([[0.0, 1.0, 2.0], [2.0, 3.0, 4.0]])
    mean, low, high = stats.bootstrap_band(curves)
    np.testing.assert_allclose(mean, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(low, [0.0, 1.0, 2.0])      # two runs: the band spans them (see above)
    np.testing.assert_allclose(high, [2.0, 3.0, 4.0])
    one = stats.bootstrap_band(curves[:1])
    np.testing.assert_allclose(one[1], one[2])
