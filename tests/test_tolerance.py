"""Order-statistic tolerance bounds (jaxguide.analysis.tolerance): the order statistic
equals a scipy computation of the coverage, undefined (NaN, 'needs n ≥ N') below the sample
size, per cell and overall, and the recommendation ranks on them."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats as sps

from jaxguide.analysis import cells, tolerance


def _coverage(k: int, n: int, p: float) -> float:
    """P(F(x₍ₖ₎) ≥ p) = P(U₍ₖ₎ ≥ p), U₍ₖ₎ ~ Beta(k, n + 1 − k): an independent formula."""
    return float(sps.beta.sf(p, k, n + 1 - k))


@pytest.mark.parametrize("n", [59, 60, 93, 100, 124, 400, 2500])
@pytest.mark.parametrize("p, gamma", [(0.95, 0.95), (0.9, 0.95), (0.99, 0.9), (0.5, 0.99)])
def test_order_index_is_the_smallest_with_coverage(n, p, gamma):
    k = tolerance.order_index(n, p, gamma)
    if k is None:
        assert _coverage(n, n, p) < gamma + 1e-12
        return
    assert _coverage(k, n, p) >= gamma - 1e-12
    assert k == 1 or _coverage(k - 1, n, p) < gamma + 1e-12


def test_order_index_is_the_first_k_a_scan_of_the_cdf_finds():
    """The quantile-started search equals a scan of P(Bin(n, p) ≤ k − 1) over every k."""
    for n in (1, 5, 28, 29, 59, 137, 1000, 4097):
        for p, g in ((0.95, 0.95), (0.9, 0.99), (0.5, 0.5), (0.999, 0.95)):
            ok = np.flatnonzero(sps.binom.cdf(np.arange(n), n, p) >= g)
            assert tolerance.order_index(n, p, g) == (int(ok[0]) + 1 if ok.size else None)


def test_wilks_sample_sizes():
    """p = γ = 0.95: the maximum of 59, the second largest of 93, the third of 124 (Wilks)."""
    assert tolerance.samples_needed(0.95, 0.95) == 59
    assert [tolerance.order_index(n, 0.95, 0.95) for n in (58, 59, 93, 124)] == [None, 59, 92, 122]
    assert tolerance.samples_needed(0.9, 0.95) == 29 and tolerance.samples_needed(0.5, 0.95) == 5
    for p, g in ((0.95, 0.95), (0.99, 0.99), (0.9, 0.5)):
        n = tolerance.samples_needed(p, g)
        assert 1 - p ** n >= g > 1 - p ** (n - 1)


def test_bound_is_the_order_statistic_and_nan_below_the_needed_n():
    x = np.random.default_rng(0).exponential(size=400)
    b = tolerance.bound(x, "upper", 0.95, 0.95)
    k = tolerance.order_index(400, 0.95, 0.95)
    assert b["bound"] == np.sort(x)[k - 1] and b["k"] == k and b["n"] == 400 and not b["note"]
    lo = tolerance.bound(x, "lower", 0.95, 0.95)
    assert lo["bound"] == -tolerance.bound(-x, "upper", 0.95, 0.95)["bound"] == np.sort(x)[400 - k]
    small = tolerance.bound(x[:58], "upper", 0.95, 0.95)
    assert math.isnan(small["bound"]) and small["note"] == "needs n ≥ 59" and small["k"] is None
    assert tolerance.bound(np.r_[x[:59], np.nan], "upper", 0.95, 0.95)["n"] == 59   # NaN dropped


def test_bound_covers_the_quantile_at_its_confidence():
    """Monte Carlo: the (0.9, 0.9) bound of 50 normals is above the 0.9-quantile in ≥ 90 %."""
    rng, q = np.random.default_rng(1), sps.norm.ppf(0.9)
    hits = [tolerance.bound(rng.normal(size=50), "upper", 0.9, 0.9)["bound"] >= q
            for _ in range(2000)]
    assert np.mean(hits) >= 0.9 - 3 * math.sqrt(0.09 / 2000)


def _results(n_cells=3, n=200, seed=0):
    rng = np.random.default_rng(seed)
    rows = []
    for c in range(n_cells):
        rows.append(pd.DataFrame({
            "cell": c, "sample": np.arange(n), "violated": False, "nonfinite": False,
            "margin_min": rng.uniform(1.0, 3.0, n) + c, "eps_ss": rng.exponential(0.1, n),
            "effort": rng.uniform(10, 20, n) * (3 - c), "t_conv": rng.uniform(5, 10, n) / (c + 1)}))
    return pd.concat(rows, ignore_index=True)


def test_cell_table_bounds_and_the_recommendation_ranks_on_them():
    df = _results()
    df.loc[5, "nonfinite"] = True          # margin −∞ counts; its ε_ss and effort do not
    t = cells.cell_table(df, confidence=0.95)
    c0 = df[df["cell"] == 0]
    k = tolerance.order_index(200, 0.95, 0.95)
    margin = np.sort(np.where(c0["nonfinite"], -np.inf, c0["margin_min"]))
    assert t.loc[0, "margin_tol"] == margin[200 - k]
    finite = c0.loc[~c0["nonfinite"], "eps_ss"]
    assert t.loc[0, "eps_ss_tol"] == np.sort(finite)[tolerance.order_index(199, 0.95, 0.95) - 1]
    assert t.loc[1, "t_conv_tol"] == np.sort(df.loc[df["cell"] == 1, "t_conv"])[k - 1]
    assert (t["tol_note"] == "").all()
    assert cells.used_objectives(t) == {"upper": "min", "margin_tol": "max", "effort_tol": "min",
                                        "t_conv_tol": "min"}
    ranked, _ = cells.ranked_recommendation(t)
    assert ranked["cell"].tolist()[0] == 2      # the best bound on every objective


def test_too_few_or_non_iid_fall_back_to_the_point_estimates():
    t = cells.cell_table(_results(n=30), confidence=0.95)
    assert t["margin_tol"].isna().all() and "margin_min: needs n ≥ 59" in t.loc[0, "tol_note"]
    assert cells.used_objectives(t) == {"upper": "min", "margin_worst": "max",
                                        "effort_median": "min", "t_conv_p90": "min"}
    lhs = cells.cell_table(_results(), design=cells.Design("lhs", 1))
    assert lhs["eps_ss_tol"].isna().all() and "need i.i.d. draws" in lhs.loc[0, "tol_note"]
    over = tolerance.overall_table(_results(), np.zeros(600, bool), 0.95, "random")
    assert set(over["metric"]) == {"eps_ss", "t_conv", "margin_min", "effort"}
    row = over.set_index("metric").loc["effort"]
    assert row["bound"] == np.sort(_results()["effort"])[tolerance.order_index(600, 0.95, 0.95) - 1]
    assert row["bound"] >= row["quantile"] and row["n_needed"] == 59
