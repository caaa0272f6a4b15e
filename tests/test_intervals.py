"""Design-aware failure intervals (jaxguide.analysis.intervals), checked by simulation.

Coverage: a synthetic failure set of known probability p in d = 3, drawn
REPS times with each design, n = 200 engagements per draw (R = 10 replicates
of 20 points for lhs/sobol).  Two failure sets:

* ``corner``: u0 + u1 + u2 < x_p, a half-space with a smooth boundary (the
  shape of a threshold on a smooth performance function); p from the
  Irwin-Hall CDF.  Not aligned with the axes, so LHS and Sobol replicate
  estimates still vary and the t interval is really exercised.
* ``axis``: u0 < p.  LHS stratifies u0, so with 20 p an integer every
  replicate has exactly 20 p failures (the degenerate case), and a single
  200-point LHS design has exactly 200 p: Clopper-Pearson on it is not the
  exact interval it is for i.i.d. draws.

Floors: exact Clopper-Pearson never covers less than 95 % (here 0.967 at
p = 0.05, 0.955 at p = 0.3, computed from the binomial pmf), so 0.93 leaves
~3 Monte Carlo standard errors (SE ~ 0.007 at REPS = 1000).  Replicate-t is
approximate: the replicate estimates are right-skewed (~1 expected failure
per replicate at p = 0.05), so it covers a little less than nominal,
mostly on the upper side.  Measured with 5000 repetitions, corner set,
two-sided / one-sided upper: LHS 0.944 / 0.938 (p = 0.05), 0.956 / 0.947
(p = 0.3); Sobol 0.953 / 0.941, 0.958 / 0.954.  Its floors, 0.92 two-sided
and 0.90 one-sided, sit ~3 SE below the lowest of those.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from scipy import stats as sps
from scipy.optimize import brentq

from jaxguide.analysis import stats
from jaxguide.analysis.intervals import (FEW_PER_REPLICATE, RESULT_KEYS, failure_interval, replicate_ids,
                                         scrambled_design)

REPS, N, R, D = 1000, 200, 10, 3
CP_FLOOR, T_FLOOR, T_FLOOR_ONE = 0.93, 0.92, 0.90


def _irwin_hall3(x):
    return x**3 / 6 if x <= 1 else (x**3 - 3 * (x - 1) ** 3) / 6


@functools.lru_cache(maxsize=None)
def _corner_x(p):
    return brentq(lambda x: _irwin_hall3(x) - p, 0.0, 2.0)


def _fail(name, u, p):
    """Failure flags of unit samples u (..., D) for a set of probability p."""
    if name == "axis":
        return u[..., 0] < p
    return u.sum(axis=-1) < _corner_x(p)


@functools.lru_cache(maxsize=None)
def _designs(kind, replicates):
    """REPS independent designs of N points: (REPS, N, D) samples and replicate ids."""
    out = [scrambled_design(kind, N, D, replicates, [2024, replicates, i]) for i in range(REPS)]
    return np.stack([u for u, _ in out]), out[0][1]


def _coverage(kind, replicates, name, p, sampler=None):
    """Two-sided and one-sided coverage, mean width, methods used, over REPS draws."""
    u, ids = _designs(kind, replicates)
    fails = _fail(name, u, p)
    res = [failure_interval(f, sampler or kind, ids) for f in fails]
    two = np.mean([r["ci_lo"] <= p <= r["ci_hi"] for r in res])
    one = np.mean([p <= r["upper"] for r in res])
    width = np.mean([r["ci_hi"] - r["ci_lo"] for r in res])
    return two, one, width, {r["method"] for r in res}


def _iid_cp_coverage(n, p):
    """Exact coverage of the two-sided Clopper-Pearson interval for i.i.d. draws."""
    k = np.arange(n + 1)
    lo, hi = stats.clopper_pearson(k, n)
    return float(sps.binom.pmf(k, n, p)[(lo <= p) & (p <= hi)].sum())


# --------------------------------------------------------------------------- coverage


@pytest.mark.parametrize("p", [0.05, 0.3])
def test_clopper_pearson_covers_iid_draws(p):
    two, one, _, methods = _coverage("random", 1, "corner", p)
    assert methods == {"clopper-pearson"}
    assert two >= CP_FLOOR and one >= CP_FLOOR, (two, one)


@pytest.mark.parametrize("p", [0.05, 0.3])
@pytest.mark.parametrize("kind", ["lhs", "sobol"])
def test_replicate_t_covers_randomized_designs(kind, p):
    two, one, width, methods = _coverage(kind, R, "corner", p)
    # p = 0.05: one failure per replicate of 20, below FEW_PER_REPLICATE: the pooled exact bound
    assert methods <= {"replicate-t", "clopper-pearson-pooled"}
    assert ("replicate-t" in methods) == (p * N / R >= FEW_PER_REPLICATE)
    assert two >= T_FLOOR and one >= T_FLOOR_ONE, (kind, p, two, one)


@pytest.mark.parametrize("kind", ["lhs", "sobol"])
def test_few_failures_per_replicate_fall_back_to_the_pooled_bound_which_covers(kind):
    # p = 0.02: 0.4 failures per replicate; the t bound undercovered here (issue 24: 0.926)
    two, one, _, methods = _coverage(kind, R, "corner", 0.02)
    assert methods == {"clopper-pearson-pooled"}
    assert one >= 0.95 and two >= 0.95, (kind, two, one)


@pytest.mark.parametrize("kind", ["lhs", "sobol"])
def test_replicate_t_is_narrower_than_clopper_pearson_where_the_design_helps(kind):
    # the point of a space-filling design: at p = 0.3 the replicate interval is
    # much tighter (measured ~0.09 vs 0.131 for the corner set)
    _, _, w_t, _ = _coverage(kind, R, "corner", 0.3)
    _, _, w_cp, _ = _coverage("random", 1, "corner", 0.3)
    assert w_t < 0.8 * w_cp, (w_t, w_cp)


@pytest.mark.parametrize("p", [0.05, 0.3])
def test_naive_clopper_pearson_on_one_lhs_design_is_not_exact(p):
    # one unreplicated 200-point LHS: u0 < p has exactly 200 p failures in every
    # draw, so the "95 %" interval always covers; for i.i.d. draws the same
    # interval covers 0.967 / 0.955: its level is not a property of this design
    two, _, _, _ = _coverage("lhs", 1, "axis", p, sampler="random")
    iid = _iid_cp_coverage(N, p)
    assert two == 1.0
    assert iid < 0.97
    u, _ = _designs("lhs", 1)
    assert np.all(_fail("axis", u, p).sum(axis=1) == round(N * p))


def test_degenerate_replicates_fall_back_to_pooled_clopper_pearson_and_cover():
    # LHS, u0 < 0.05, 20 points per replicate: every replicate has exactly one
    # failure, s = 0; the t interval would be the point 0.05
    two, one, _, methods = _coverage("lhs", R, "axis", 0.05)
    assert methods == {"clopper-pearson-pooled"}
    assert two == 1.0 and one == 1.0


# --------------------------------------------------------------------------- unit


def test_result_has_every_key():
    f = np.zeros(20, bool)
    f[:3] = True
    for sampler, rep in (("random", None), ("lhs", None), ("sobol", replicate_ids(20, 4))):
        out = failure_interval(f, sampler, rep)
        assert set(RESULT_KEYS) <= set(out)
        assert {"method", "n", "k", "p_hat", "ci_lo", "ci_hi", "upper", "certifiable",
                "reason"} <= set(out)


def test_random_is_exact_clopper_pearson_and_certifiable():
    f = np.r_[np.ones(3, bool), np.zeros(97, bool)]
    out = failure_interval(f, "random", replicate_ids(100, 5))   # replicates ignored
    lo, hi = stats.clopper_pearson(3, 100)
    assert out["method"] == "clopper-pearson" and out["certifiable"] and out["reason"] == ""
    assert (out["n"], out["k"], out["p_hat"]) == (100, 3, 0.03)
    assert (out["ci_lo"], out["ci_hi"]) == (lo, hi)
    assert out["upper"] == stats.upper_bound(3, 100)


@pytest.mark.parametrize("sampler", ["random", "lhs", "sobol"])
def test_n_zero_is_nan_with_a_reason(sampler):
    rep = np.zeros(0, int) if sampler != "random" else None
    out = failure_interval(np.zeros(0, bool), sampler, rep)
    assert out["n"] == 0 and out["k"] == 0
    for key in ("p_hat", "ci_lo", "ci_hi", "upper"):
        assert math.isnan(out[key]), key
    assert "n = 0" in out["reason"]


@pytest.mark.parametrize("sampler", ["lhs", "sobol"])
def test_space_filling_without_replicates_gives_no_interval(sampler):
    f = np.zeros(64, bool)
    f[:5] = True
    for rep in (None, np.zeros(64, int)):   # no column, and R = 1
        out = failure_interval(f, sampler, rep)
        assert out["method"] == "none" and not out["certifiable"]
        assert all(math.isnan(out[k]) for k in ("ci_lo", "ci_hi", "upper"))
        assert out["p_hat"] == 5 / 64
        assert "replicates" in out["reason"] and "i.i.d." in out["reason"]


def test_replicate_t_by_hand():
    # 4 replicates of 40: 4, 6, 8, 6 failures -> p_r = .1, .15, .2, .15 (6 per replicate)
    k_r = [4, 6, 8, 6]
    f = np.concatenate([np.arange(40) < k for k in k_r])
    out = failure_interval(f, "sobol", replicate_ids(160, 4))
    p_r = np.array(k_r) / 40
    se = p_r.std(ddof=1) / 2
    assert out["method"] == "replicate-t" and not out["certifiable"] and out["replicates"] == 4
    assert out["p_hat"] == pytest.approx(0.15)
    assert out["ci_lo"] == pytest.approx(0.15 - sps.t.ppf(0.975, 3) * se)
    assert out["ci_hi"] == pytest.approx(0.15 + sps.t.ppf(0.975, 3) * se)
    assert out["upper"] == pytest.approx(0.15 + sps.t.ppf(0.95, 3) * se)
    assert "certification" in out["reason"]
    # 0, 1, 2, 1 failures in replicates of 10: 1 per replicate, the pooled exact bound, said
    few = failure_interval(np.concatenate([np.arange(10) < k for k in [0, 1, 2, 1]]), "sobol",
                           replicate_ids(40, 4))
    assert few["method"] == "clopper-pearson-pooled" and few["upper"] == stats.upper_bound(4, 40)
    assert "per replicate" in few["reason"] and "pooled count" in few["reason"]


def test_all_zero_replicates_give_the_pooled_exact_bound_and_say_so():
    out = failure_interval(np.zeros(200, bool), "lhs", replicate_ids(200, 10))
    assert out["method"] == "clopper-pearson-pooled" and not out["certifiable"]
    assert out["ci_lo"] == 0.0 and out["p_hat"] == 0.0
    assert out["ci_hi"] == stats.clopper_pearson(0, 200)[1]
    assert out["upper"] == pytest.approx(1 - 0.05 ** (1 / 200))
    assert "i.i.d. approximation" in out["reason"]
    all_one = failure_interval(np.ones(200, bool), "sobol", replicate_ids(200, 10))
    assert all_one["method"] == "clopper-pearson-pooled" and all_one["ci_hi"] == 1.0


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="sampler"):
        failure_interval(np.zeros(4, bool), "halton")
    with pytest.raises(ValueError, match="replicate"):
        failure_interval(np.zeros(4, bool), "lhs", np.zeros(3, int))
    with pytest.raises(ValueError, match="failed"):
        failure_interval(np.array([0.0, 0.5]), "random")


# --------------------------------------------------------------------------- designs


def test_replicate_ids_blocks_and_errors():
    assert replicate_ids(6, 3).tolist() == [0, 0, 1, 1, 2, 2]
    for bad in (0, 4, -1, 2.5):
        with pytest.raises(ValueError, match="replicates"):
            replicate_ids(6, bad)


@pytest.mark.parametrize("kind", ["lhs", "sobol"])
def test_each_replicate_is_a_stratified_design_and_replicates_differ(kind):
    # 4 replicates of 16 points: LHS and the first 2^4 Sobol points both put
    # exactly one point in each 1/16 interval of every coordinate
    u, ids = scrambled_design(kind, 64, D, 4, seed=7)
    assert u.shape == (64, D) and ids.tolist() == replicate_ids(64, 4).tolist()
    assert np.all((u > 0) & (u < 1))
    for r in range(4):
        block = u[ids == r]
        for j in range(D):
            assert sorted(np.floor(block[:, j] * 16).astype(int)) == list(range(16))
    assert not np.allclose(u[ids == 0], u[ids == 1])
    again, _ = scrambled_design(kind, 64, D, 4, seed=7)
    assert np.array_equal(u, again)
    with pytest.raises(ValueError, match="replicates"):
        scrambled_design(kind, 64, D, 5, seed=7)
