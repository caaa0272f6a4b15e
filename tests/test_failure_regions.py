"""Failure regions (jaxguide.analysis.failure_regions): a synthetic study whose failure region
is known is found as one rule, rated on held-out engagements with the exact interval."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy import stats as sps

from jaxguide.analysis import failure_regions as fr
from jaxguide.analysis import report_regions
from jaxguide.study.designs import block_size

FEATURES = [fr.Feature("disturbance.amp_scale", "disturbance.amp_scale", ""),
            fr.Feature("r0", "r0", " m"), fr.Feature("psi0", "psi0", " rad"),
            fr.Feature("grid.K2", "K2", " m/s^2")]


def synthetic(n=6000, seed=0, noise=0.004):
    """Failures where amp_scale > 19.2 and r0 ≤ 13 (90 % of them), else at rate ``noise``;
    psi0 and the grid axis K2 play no part."""
    rng = np.random.default_rng(seed)
    df = pd.DataFrame({"id": np.arange(n), "cell": np.repeat([0, 1], n // 2),
                       "sample": np.tile(np.arange(n // 2), 2),
                       "disturbance.amp_scale": rng.uniform(0.0, 25.0, n),
                       "r0": rng.uniform(10.0, 24.0, n), "psi0": rng.uniform(-3.0, 3.0, n),
                       "grid.K2": np.repeat([6.0, 15.0], n // 2)})
    region = (df["disturbance.amp_scale"] > 19.2) & (df["r0"] <= 13.0)
    df["violated"] = np.where(region, rng.uniform(size=n) < 0.9, rng.uniform(size=n) < noise)
    df["nonfinite"] = False
    return df, region.to_numpy()


def test_the_known_region_is_found_and_rated_on_the_held_out_half():
    df, region = synthetic()
    res = fr.failure_regions(df, FEATURES, confidence=0.95)
    assert len(res.rules) == 1 and res.note == ""
    rule = res.rules[0]
    conds = {c[0]: c for c in rule.conditions}
    assert set(conds) == {"disturbance.amp_scale", "r0"}
    assert conds["disturbance.amp_scale"][1] == ">" and abs(conds["disturbance.amp_scale"][2] - 19.2) < 0.5
    assert conds["r0"][1] == "≤" and abs(conds["r0"][2] - 13.0) < 0.3
    # the held-out half: disjoint from the fit half, the rule's count and exact interval
    fit = fr.split_halves(df, "random", 3)
    assert abs(fit.sum() - len(df) / 2) <= 1 and (res.n_fit, res.n_holdout) == (fit.sum(), (~fit).sum())
    hold = df[~fit]
    inside = ((hold["disturbance.amp_scale"] > conds["disturbance.amp_scale"][2])
              & (hold["r0"] <= conds["r0"][2]))
    k, n = int(hold.loc[inside, "violated"].sum()), int(inside.sum())
    assert (rule.k, rule.n) == (k, n) and rule.p_hat > 0.8
    assert rule.ci_lo == pytest.approx(sps.beta.ppf(0.025, k, n - k + 1), rel=1e-12)
    assert rule.ci_hi == pytest.approx(sps.beta.ppf(0.975, k + 1, n - k), rel=1e-12)
    rest = res.elsewhere
    assert rest.n + n == len(hold) and rest.k == int(hold.loc[~inside, "violated"].sum())
    assert rest.p_hat < 0.02 and rule.ci_lo > rest.ci_hi
    assert rule.text == (f"disturbance.amp_scale > {conds['disturbance.amp_scale'][2]:.3g} and "
                         f"r0 ≤ {conds['r0'][2]:.3g} m")


def test_summary_line_reads_like_the_issue():
    class S:   # the summary's one field the line reads
        failure_regions = fr.failure_regions(synthetic()[0], FEATURES, confidence=0.95)
    line = report_regions.summary_item(S)
    r, e = S.failure_regions.rules[0], S.failure_regions.elsewhere
    assert (f"failures: {report_regions.pct(r.p_hat)} where disturbance.amp_scale > " in line
            and f"; elsewhere {report_regions.pct(e.p_hat)}, [" in line), line
    js = S.failure_regions.as_dict()
    assert js["rules"][0]["rule"] == r.text and js["elsewhere"]["k"] == e.k


def test_a_bounded_interval_region_and_no_region():
    rng = np.random.default_rng(3)
    df = pd.DataFrame({"r0": rng.uniform(10.0, 24.0, 8000), "psi0": rng.uniform(-3, 3, 8000),
                       "nonfinite": False})
    df["violated"] = (df["r0"] > 15.0) & (df["r0"] <= 17.0)
    res = fr.failure_regions(df, FEATURES[1:3])
    (name, op, (lo, hi), unit), = res.rules[0].conditions
    assert (name, op, unit) == ("r0", "in", " m") and abs(lo - 15) < 0.1 and abs(hi - 17) < 0.1
    assert res.rules[0].text.startswith(f"{lo:.3g} < r0 ≤ {hi:.3g} m")
    df["violated"] = rng.uniform(size=len(df)) < 0.05        # failures everywhere alike
    res = fr.failure_regions(df, FEATURES[1:3])
    assert res.rules == () and "no region concentrates failures" in res.note


def test_too_few_failures_or_no_feature_give_a_note():
    df, _ = synthetic(n=2000, noise=0.0)
    df["violated"] = False
    df.loc[:5, "violated"] = True
    res = fr.failure_regions(df, FEATURES)
    assert res.rules == () and res.elsewhere is None and "too few failures" in res.note
    assert "no dispersed input" in fr.failure_regions(df, []).note


def test_sensitivity_design_blocks_stay_on_one_side():
    df, _ = synthetic()
    fit = fr.split_halves(df, "saltelli", 4)
    blocks = df["cell"] * 10**9 + df["sample"] // block_size("saltelli", 4)
    assert (pd.Series(fit).groupby(blocks.to_numpy()).nunique() == 1).all()
    res = fr.failure_regions(df, FEATURES, "saltelli", 4)
    assert "approximate" in res.interval_note


def test_an_infinite_grid_value_reads_as_such():
    """A grid axis a_lat_max = [2, 5, inf]: failures where the limit is 2 m/s^2 read
    'a_lat_max ≤ 3.5'; where it is unlimited, 'a_lat_max = ∞' (the tree sees a stand-in)."""
    rng = np.random.default_rng(5)
    n = 6000
    df = pd.DataFrame({"grid.a_lat_max": rng.choice([2.0, 5.0, np.inf], n),
                       "r0": rng.uniform(10.0, 24.0, n), "nonfinite": False})
    feats = [fr.Feature("grid.a_lat_max", "a_lat_max", " m/s^2"), fr.Feature("r0", "r0", " m")]
    df["violated"] = df["grid.a_lat_max"] == 2.0
    assert fr.failure_regions(df, feats).rules[0].text == "a_lat_max ≤ 3.5 m/s^2"
    df["violated"] = np.isinf(df["grid.a_lat_max"])
    assert fr.failure_regions(df, feats).rules[0].text == "a_lat_max = ∞"
    df["violated"] = ~np.isinf(df["grid.a_lat_max"]) & (df["r0"] > 20.0)
    assert fr.failure_regions(df, feats).rules[0].text == "a_lat_max finite and r0 > 20 m"


def test_a_large_fit_half_is_subsampled_the_held_out_half_kept_whole(monkeypatch):
    monkeypatch.setattr(fr, "MAX_FIT_ROWS", 1500)
    res = fr.failure_regions(synthetic()[0], FEATURES)
    assert (res.n_fit, res.n_holdout) == (1500, 3000)
    assert res.rules[0].fit_n + res.elsewhere.fit_n == 1500
    assert res.rules[0].n + res.elsewhere.n == 3000 and res.rules[0].p_hat > 0.8
