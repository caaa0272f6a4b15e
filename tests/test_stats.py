"""Exact binomial bounds, zero-failure sample sizes and Pareto sets (jaxguide.analysis.stats).

References: scipy.stats.binomtest(...).proportion_ci(method="exact") (Clopper–Pearson)
and published values of the exact interval (e.g. Clopper & Pearson 1934 tables; any
exact-binomial calculator): x = 0, n = 10 → [0, 0.3085]; x = 5, n = 10 →
[0.1871, 0.8129]; x = 10, n = 10 → [0.6915, 1].
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats as sps

from jaxguide.analysis import stats


@pytest.mark.parametrize("k, n, lo, hi", [
    (0, 10, 0.0, 0.3085),
    (5, 10, 0.1871, 0.8129),
    (10, 10, 0.6915, 1.0),
    (1, 20, 0.0013, 0.2487),
    (0, 100, 0.0, 0.0362),
])
def test_clopper_pearson_published_values(k, n, lo, hi):
    got = stats.clopper_pearson(k, n)
    assert got == pytest.approx((lo, hi), abs=1e-4)


@pytest.mark.parametrize("confidence", [0.9, 0.95, 0.99])
def test_clopper_pearson_matches_scipy_binomtest(confidence):
    for n in (1, 2, 7, 30, 250):
        for k in sorted({0, 1, n // 3, n // 2, n - 1, n}):
            ci = sps.binomtest(k, n).proportion_ci(confidence_level=confidence, method="exact")
            lo, hi = stats.clopper_pearson(k, n, confidence)
            assert lo == pytest.approx(ci.low, abs=1e-10)
            assert hi == pytest.approx(ci.high, abs=1e-10)


def test_one_sided_upper_matches_scipy_and_closed_form():
    for n in (1, 3, 10, 59, 1000, 2995):
        for k in sorted({0, 1, n // 2, n}):
            ci = sps.binomtest(k, n, alternative="less").proportion_ci(0.95, method="exact")
            assert stats.upper_bound(k, n) == pytest.approx(ci.high, abs=1e-10)
        assert stats.upper_bound(0, n) == pytest.approx(1 - 0.05 ** (1 / n), rel=1e-12)
        assert stats.upper_bound_zero(n) == pytest.approx(1 - 0.05 ** (1 / n), rel=1e-12)
        assert stats.upper_bound_zero(n, 0.99) == pytest.approx(1 - 0.01 ** (1 / n), rel=1e-12)


def test_rule_of_three_is_the_conservative_approximation():
    n = np.array([10, 30, 100, 1000, 10_000])
    exact = stats.upper_bound_zero(n)
    r3 = stats.rule_of_three(n)
    np.testing.assert_allclose(r3, 3.0 / n)
    assert np.all(r3 > exact)  # −ln 0.05 = 2.996 < 3 and 1 − e^(−x) < x
    assert np.all(np.diff(exact * n) > 0)                       # n·bound ↑ −ln 0.05 = 2.9957
    assert exact[-1] * n[-1] == pytest.approx(-math.log(0.05), rel=1e-3)
    assert stats.rule_of_three(2) == 1.0  # capped
    # for k = 0 the two-sided 95 % limit is the one-sided 97.5 % one (~3.69/n)
    assert stats.clopper_pearson(0, 1000)[1] == pytest.approx(stats.upper_bound_zero(1000, 0.975))


def test_exact_interval_has_at_least_nominal_coverage():
    """Coverage computed exactly from the binomial pmf (no Monte Carlo)."""
    n = 40
    ks = np.arange(n + 1)
    lo, hi = stats.clopper_pearson(ks, n)
    for p in np.linspace(0.005, 0.995, 67):
        cover = sps.binom.pmf(ks, n, p)[(lo <= p) & (p <= hi)].sum()
        assert cover >= 0.95 - 1e-12, (p, cover)


def test_samples_to_certify():
    assert stats.samples_to_certify(1e-3) == 2995
    assert stats.samples_to_certify(1e-2) == 299
    assert stats.samples_to_certify(0.05) == 59          # the classic 59 for 5 % / 95 %
    assert stats.samples_to_certify(1e-3, 0.99) == 4603
    for eps in (0.2, 0.05, 1e-3, 1e-5):
        n = stats.samples_to_certify(eps)
        assert (1 - eps) ** n <= 0.05 < (1 - eps) ** (n - 1)
        assert stats.upper_bound_zero(n) <= eps < stats.upper_bound_zero(n - 1)
    np.testing.assert_array_equal(stats.samples_to_certify([1e-2, 1e-3]), [299, 2995])
    with pytest.raises(ValueError):
        stats.samples_to_certify(0.0)
    with pytest.raises(ValueError):
        stats.samples_to_certify(1.0)


def test_vectorized_and_degenerate_inputs():
    lo, hi = stats.clopper_pearson(np.array([0, 3, 10]), np.array([10, 10, 10]))
    assert lo.shape == hi.shape == (3,)
    assert lo[0] == 0.0 and hi[2] == 1.0
    assert stats.clopper_pearson(0, 0) == (0.0, 1.0)     # no data: uninformative
    assert stats.upper_bound(0, 0) == 1.0
    assert stats.upper_bound_zero(0) == 1.0
    with pytest.raises(ValueError):
        stats.clopper_pearson(3, 2)
    with pytest.raises(ValueError):
        stats.clopper_pearson(1, 10, confidence=1.0)


def test_proportion_summary():
    s = stats.proportion_summary(0, 300)
    assert s["k"] == 0 and s["n"] == 300 and s["p_hat"] == 0.0
    assert s["upper"] == pytest.approx(1 - 0.05 ** (1 / 300))
    assert s["rule_of_three"] == pytest.approx(0.01)
    s = stats.proportion_summary(4, 50)
    assert s["p_hat"] == 0.08 and math.isnan(s["rule_of_three"])
    assert s["ci_lo"] < s["p_hat"] < s["upper"] < s["ci_hi"]
    assert math.isnan(stats.proportion_summary(0, 0)["p_hat"])


def test_ecdf():
    x, F = stats.ecdf([3.0, np.nan, 1.0, 2.0, np.inf])
    np.testing.assert_array_equal(x, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(F, [1 / 3, 2 / 3, 1.0])
    x, F = stats.ecdf([])
    assert x.size == F.size == 0


def test_pareto_mask_basic_directions_and_nan():
    pts = np.array([[1.0, 5.0], [2.0, 3.0], [3.0, 3.0], [2.0, 3.0], [4.0, 1.0], [np.nan, 0.0]])
    # all minimized: [3,3] is dominated by [2,3]; duplicates of [2,3] both kept;
    # [nan, 0] is the best in objective 2 and so not dominated
    np.testing.assert_array_equal(stats.pareto_mask(pts), [1, 1, 0, 1, 1, 1])
    # maximize the second: [1,5] dominates everything with x >= 1 except none better in x
    np.testing.assert_array_equal(stats.pareto_mask(pts[:5], ["min", "max"]), [1, 0, 0, 0, 0])
    # NaN is the worst value: with one objective, the NaN row is dominated
    np.testing.assert_array_equal(stats.pareto_mask(np.array([[np.nan], [1.0], [2.0]])), [0, 1, 0])
    assert stats.pareto_mask(np.zeros((0, 2))).size == 0


def test_pareto_mask_brute_force():
    rng = np.random.default_rng(0)
    v = rng.integers(0, 5, size=(60, 3)).astype(float)
    dirs = ["min", "max", "min"]
    mask = stats.pareto_mask(v, dirs)
    c = v * np.array([1, -1, 1])
    for j in range(len(v)):
        dominated = any(np.all(c[i] <= c[j]) and np.any(c[i] < c[j]) for i in range(len(v)))
        assert mask[j] == (not dominated)


def test_pareto_front_dataframe():
    df = pd.DataFrame(dict(cell=[0, 1, 2, 3], upper=[0.01, 0.01, 0.2, 0.005],
                           margin=[2.0, 1.0, 3.0, -np.inf], effort=[10.0, 5.0, 1.0, 50.0]))
    front = stats.pareto_front(df, {"upper": "min", "margin": "max", "effort": "min"})
    assert front["cell"].tolist() == [0, 1, 2, 3]
    front = stats.pareto_front(df, {"upper": "min", "margin": "max"})
    assert front["cell"].tolist() == [0, 2, 3]
    with pytest.raises(TypeError):
        stats.pareto_mask(df, ["min"])
    with pytest.raises(ValueError):
        stats.pareto_mask(df, {"upper": "down"})
