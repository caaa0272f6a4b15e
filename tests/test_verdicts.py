"""Verdicts that agree: one failure definition, undefined is NaN, intervals per design.

Each test pins one bullet of issue 11 and fails on the code before it:

* ``api.grid_view`` counts a non-finite engagement as a failure (as the report does);
* worst-case searches and rare-event estimators see a non-finite run as margin −inf;
* an empty ε_ss window gives NaN and the bound test is "not evaluated", counted apart;
* ``summary.json`` names the interval method in ``overall`` and every cell, valid for
  the sampler (Clopper–Pearson for i.i.d., replicates or nothing for LHS / Sobol), and
  makes no certification claim from a non-i.i.d. design;
* a study where every cell fails recommends no cell, and says why.

The real runs are tiny (4 engagements per cell, 5 s or one step of flight).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.stats import qmc

from jaxguide import api
from jaxguide.analysis import cells as C
from jaxguide.analysis import rare_events as RE
from jaxguide.analysis import worst_case as W
from jaxguide.analysis.report_summary import compute_summary
from jaxguide.analysis.steady_state import ss_verdict
from jaxguide.model import metrics
from jaxguide.sim.jsonio import to_jsonable
from jaxguide.sim.validation import InputError
from jaxguide.study import table as T
from jaxguide.study.parse import load_study
from jaxguide.study.rundir import Run, load_run

# the first cell starts a hair inside b (r0 = r_d + b − 1e-4): every engagement crosses b
# (it used to integrate on past the crossing into a non-finite state)
EDGE = {"name": "edge", "seed": 1, "samples": 4, "sim": {"tf": 5.0, "dt": 0.01},
        "base": {"scenario": "MT"}, "grid": {"r0": [26.9999, 16.97]}}


@pytest.fixture(scope="module")
def edge_df():
    return api.run_study(EDGE)


# ------------------------------------------------------------------ one failure definition

def test_grid_view_counts_nonfinite_engagements_as_failures(edge_df):
    """grid_view's failures are the report's k (metrics.failed), per cell: violations and
    non-finite runs alike (one row of the crossing cell marked non-finite here, as a
    numerical failure inside the set would be)."""
    df = edge_df.copy()
    assert (df.loc[df["cell"] == 0, "status"] == "violated").all() and not df["nonfinite"].any()
    i = df.index[df["cell"] == 0][0]
    df.loc[i, ["status", "violated", "nonfinite"]] = ["nonfinite", False, True]
    view = api.grid_view(df)
    cells = C.cell_table(df)
    assert view["failures"].tolist() == cells["k"].tolist() == [4, 0]
    assert view["failure_rate"].tolist() == [1.0, 0.0]
    assert view["failures"].sum() == int(metrics.failed(df).sum())
    assert view.loc[0, "worst_margin_min"] == -math.inf
    assert view["method"].tolist() == ["clopper-pearson"] * 2
    s = api.summarize(df)
    assert s["failures"] == 4 and s["nonfinite"] == 1 and s["violations"] == 3


def test_compared_margin_is_minus_inf_exactly_where_nonfinite():
    m = dict(margin_min=np.array([2.0, 2.0, -1.0, np.nan]),
             nonfinite=np.array([False, True, False, False]),
             violated=np.array([False, False, True, False]))
    cm = metrics.compared_margin(m)
    assert cm.tolist() == [2.0, -math.inf, -1.0, -math.inf]
    assert ((cm <= 0) == (metrics.failed(m) | np.isnan(m["margin_min"]))).all()


def _fake_evaluate(diverged_every: int):
    """W.evaluate stand-in: margin +1 everywhere (the frozen last finite value), with
    every ``diverged_every``-th profile non-finite — the NaN-before-violation case."""
    def evaluate(units, params, config, temperature=0.05):
        B = units.shape[0]
        nonf = (np.arange(B) % diverged_every) == 0
        return np.ones(B), dict(margin_min=np.ones(B), nonfinite=nonf,
                                violated=np.zeros(B, bool))
    return evaluate


class _Cfg:
    target_profile_points = 2


def test_searches_and_estimators_treat_a_diverged_run_as_a_failure(monkeypatch):
    monkeypatch.setattr(W, "evaluate", _fake_evaluate(2))
    _, ex = W.evaluate_chunked(np.zeros((8, 2, 3)), None, _Cfg(), chunk=8)
    assert ex.tolist() == [-math.inf, 1.0] * 4
    mc = RE.plain_mc_probability(None, _Cfg(), n=64, seed=0)
    assert mc["n_hits"] > 0 and mc["p_hat"] > 0        # old code: p̂ = 0
    assert mc["n_hits"] == int(np.sum(W.evaluate_chunked(
        np.random.default_rng(0).uniform(-1, 1, (64, 2, 3)), None, _Cfg())[1] <= 0))
    imp = RE.importance_sampling(None, _Cfg(), np.zeros((2, 3)), n=64, seed=0)
    assert imp["n_hits"] > 0 and imp["p_hat"] > 0
    ce = RE.cross_entropy_is(None, _Cfg(), n_level=32, n_final=32, seed=0)
    assert ce["n_hits"] > 0 and math.isfinite(ce["p_hat"]) and ce["p_hat"] > 0
    r = W.mc_search(None, _Cfg(), budget=16, seed=0)
    assert r.best_margin == -math.inf and r.n_violations == 8


# ------------------------------------------------------------------ undefined is not zero

@pytest.fixture(scope="module")
def one_step_dir(tmp_path_factory):
    """tf = dt: ss_fraction · n_steps = 0.2 < 1, the ε_ss window is empty.  Written to a
    run directory, drawn as 2 replicated Latin hypercubes of 2 points."""
    out = tmp_path_factory.mktemp("one_step") / "run"
    api.run_study(dict(EDGE, sim={"tf": 0.01, "dt": 0.01}, grid={"K2": [20.0]},
                       sampler="lhs", replicates=2,
                       dispersion={"V_P0": {"dist": "uniform", "low": 6.0, "high": 10.0}}),
                  out=out)
    return out


@pytest.fixture(scope="module")
def one_step_df(one_step_dir):
    return api.load_results(one_step_dir)


def test_run_directory_remembers_the_design(one_step_dir, one_step_df):
    assert one_step_df.attrs["design"] == C.Design("lhs", 2)
    assert C.Design.of(load_run(one_step_dir).study) == C.Design("lhs", 2)
    s = compute_summary(load_run(one_step_dir), worst=0, rerun=False, sensitivities=False)
    assert s.overall["method"] == "clopper-pearson-pooled" and s.overall["replicates"] == 2
    assert s.certification["certifiable"] is False


def test_empty_steady_state_window_is_nan_and_not_evaluated(one_step_df):
    df = one_step_df
    assert df["eps_ss"].isna().all()                      # old code: 0.0
    assert np.isfinite(df["eps_final"]).all() and (df["eps_final"] > 1).all()
    assert not df["nonfinite"].any()
    ss = ss_verdict(df, window=0.008)
    assert ss["not_evaluated"] == len(df)
    assert ss["printed_holds_fraction"] is None and ss["printed_fail_cells"] == []
    assert all(row["not evaluated"] == len(df) and row["fails"] == 0 for row in ss["table"])
    cell = C.cell_table(df).iloc[0]
    assert cell["ss_not_evaluated"] == len(df) and math.isnan(cell["ss_printed_holds"])
    view = api.grid_view(df)
    assert math.isnan(view.loc[0, "ss_bound_holds_rate"])    # old code: 0.0 or 1.0
    assert math.isnan(view.loc[0, "eps_ss_median"])
    summ = api.summarize(df)                                  # the sweep's printed summary
    assert summ["ss_not_evaluated"] == len(df) and math.isnan(summ["ss_printed_holds"])


def test_nonfinite_engagements_still_count_against_the_bound():
    """Not evaluated is only the *finite* empty-window case: a diverged run does not hold."""
    df = pd.DataFrame(dict(cell=[0, 0, 0], nonfinite=[True, False, False],
                           violated=[True, False, False], eps_ss=[np.nan, np.nan, 0.1],
                           ss_bound_holds=[False, False, True]))
    assert C.ss_evaluated(df).tolist() == [False, False, True]
    assert api._holds_rate("ss_bound_holds")(df) == 0.5


# ------------------------------------------------------------------ intervals per design

def _run(sampler, replicates=1, samples=40, cells=3, fail_p=0.2, seed=0, all_fail=False):
    """A synthetic run (no simulation): ``cells`` cells of ``samples`` engagements."""
    rng = np.random.default_rng(seed)
    n = samples * cells
    fail = np.ones(n, bool) if all_fail else rng.random(n) < fail_p
    df = pd.DataFrame({"id": np.arange(n), "cell": np.repeat(np.arange(cells), samples),
                       "sample": np.tile(np.arange(samples), cells),
                       "grid.K2": np.repeat(np.arange(cells, dtype=float) + 1.0, samples),
                       "violated": fail, "nonfinite": np.zeros(n, bool),
                       "margin_min": np.where(fail, -1.0, 1.0) + rng.random(n),
                       "eps_ss": rng.random(n), "effort": rng.random(n),
                       "ss_bound_holds": np.ones(n, bool),
                       "ss_bound_corrected_holds": np.ones(n, bool)})
    study = {"name": "syn", "sampler": sampler, "samples": samples}
    if replicates != 1:
        study["replicates"] = replicates
    return Run(Path("."), study, {"sampler": sampler}, df, ["grid.K2"])


def _summary(run):
    return compute_summary(run, worst=0, rerun=False, sensitivities=False).as_dict()


def test_summary_names_the_method_in_overall_and_every_cell():
    for sampler, R, want in (("random", 1, {"clopper-pearson"}), ("lhs", 1, {"none"}),
                             ("sobol", 4, {"replicate-t", "clopper-pearson-pooled"}),
                             ("lhs", 4, {"replicate-t", "clopper-pearson-pooled"})):
        s = _summary(_run(sampler, R))
        assert s["overall"]["method"] in want, (sampler, R)
        assert set(s["cells"]["method"]) <= want and s["cells"]["method"].notna().all()
        # the summary.json serialization keeps the key
        assert to_jsonable(s["overall"])["method"] == s["overall"]["method"]


def test_no_certification_claim_from_a_non_iid_design():
    iid = _summary(_run("random", fail_p=0.0))
    assert iid["certification"]["certifiable"] and iid["certification"]["cells_meeting"] == 0
    assert iid["cells"]["rule_of_three"].notna().all()
    for R in (1, 4):
        s = compute_summary(_run("lhs", R, fail_p=0.0), worst=0, rerun=False, sensitivities=False)
        cert = s.certification
        assert cert["certifiable"] is False and cert["cells_meeting"] is None
        assert "not independent" in cert["note"] and "certification" in cert["note"]
        assert s.zero_failure_upper is None
        assert s.as_dict()["cells"]["rule_of_three"].isna().all()
        assert not s.as_dict()["cells"]["certifiable"].any()
    none = _summary(_run("lhs", 1))
    assert math.isnan(none["overall"]["upper"]) and "replicates" in none["overall"]["interval_note"]


def test_replicate_interval_uses_the_sample_blocks():
    """Cell interval = failure_interval with replicate = sample // (samples / R)."""
    from jaxguide.analysis.intervals import failure_interval, replicate_ids  # noqa: local: test only
    run = _run("sobol", 4, samples=80, cells=1, fail_p=0.5, seed=3)   # ~10 failures per replicate
    cell = _summary(run)["cells"].iloc[0]
    ref = failure_interval(metrics.failed(run.df), "sobol", replicate_ids(80, 4))
    assert cell["method"] == ref["method"] == "replicate-t"
    assert (cell["ci_lo"], cell["ci_hi"], cell["upper"]) == (ref["ci_lo"], ref["ci_hi"], ref["upper"])


def test_grid_view_uses_the_design_of_the_run():
    run = _run("lhs", 1)
    df = run.df.copy()
    df.attrs["design"] = C.Design.of(run.study)
    view = api.grid_view(df)
    assert (view["method"] == "none").all() and view["failure_rate_ucb95"].isna().all()
    assert view["violation_rate_ucb95"].isna().all()


def test_replicated_design_is_r_independent_designs_and_r1_is_unchanged():
    st = load_study({"name": "d", "seed": 7, "samples": 12, "sampler": "lhs", "replicates": 3,
                     "base": {"scenario": "MT"}})
    u = T.unit_samples(st, 2, 2)
    assert u.shape == (12, 2)
    for r in range(3):                         # each block of 4 is a Latin hypercube
        block = u[4 * r:4 * (r + 1)]
        for j in range(2):
            assert sorted(np.floor(block[:, j] * 4).astype(int)) == [0, 1, 2, 3]
    assert not np.allclose(u[:4], u[4:8])
    # R = 1: the draws of before (one LHS of `samples` points from SeedSequence([seed, cell]))
    st1 = load_study({"name": "d", "seed": 7, "samples": 12, "sampler": "lhs",
                      "base": {"scenario": "MT"}})
    rng = np.random.default_rng(np.random.SeedSequence([7, 2]))
    ref = np.clip(qmc.LatinHypercube(2, rng=rng).random(12), np.finfo(float).eps,
                  1 - np.finfo(float).eps)
    assert np.array_equal(T.unit_samples(st1, 2, 2), ref)
    assert "replicates" not in st1.canonical() and st.canonical()["replicates"] == 3


@pytest.mark.parametrize("raw, key", [
    ({"samples": 10, "sampler": "lhs", "replicates": 4}, "replicates"),
    ({"samples": 10, "sampler": "lhs", "replicates": 0}, "replicates"),
    ({"samples": 10, "sampler": "lhs", "replicates": 2.0}, "replicates"),
])
def test_bad_replicates_are_refused_naming_the_key(raw, key):
    with pytest.raises(InputError, match=f"^{key}:"):
        load_study({"name": "d", "base": {"scenario": "MT"}, **raw})


# ------------------------------------------------------------------ recommendation

def test_every_cell_failing_recommends_nothing_and_says_why():
    s = compute_summary(_run("random", all_fail=True), worst=0, rerun=False, sensitivities=False)
    rec = s.recommendation
    assert rec.recommended_cells == []                    # old code: the smallest upper bound
    assert rec.rule.startswith("no recommendation") and "every cell" in rec.rule
    assert s.as_dict()["recommendation"]["recommended_cells"] == []
    mixed = C.ranked_recommendation(pd.DataFrame(dict(cell=[0, 1], k=[0, 2], upper=[0.1, 0.3],
                                                      margin_worst=[1.0, 2.0])))
    assert mixed[0]["recommended"].tolist() == [True, False]
