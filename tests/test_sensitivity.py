"""Sobol and Morris indices: against SALib on the same samples, against Ishigami's analytic
indices, the designs as a study's sampler, and `jaxguide sensitivity` end to end (tiny)."""

from __future__ import annotations

import math
import re

import numpy as np
import pandas as pd
import pytest

from jaxguide.analysis import sensitivity as sens
from jaxguide.sim.validation import InputError
from jaxguide.study import designs
from jaxguide.study.parse import load_study
from jaxguide.study.table import expand

A_ISH, B_ISH = 7.0, 0.1


def ishigami(x):
    return np.sin(x[:, 0]) + A_ISH * np.sin(x[:, 1]) ** 2 + B_ISH * x[:, 2] ** 4 * np.sin(x[:, 0])


def ishigami_indices():
    """Analytic S1, ST of the Ishigami function on [-pi, pi]^3 (Sobol & Levitan 1999)."""
    v1 = 0.5 * (1 + B_ISH * math.pi ** 4 / 5) ** 2
    v2 = A_ISH ** 2 / 8
    v13 = B_ISH ** 2 * math.pi ** 8 * (1 / 18 - 1 / 50)
    v = v1 + v2 + v13
    return np.array([v1, v2, 0.0]) / v, np.array([v1 + v13, v2, v13]) / v


def _ishigami_design(n, seed=0):
    u = designs.saltelli(n, 3, np.random.default_rng(seed))
    return u, -math.pi + 2 * math.pi * u


def test_saltelli_layout():
    u = designs.saltelli(8, 3, np.random.default_rng(1)).reshape(8, 5, 3)
    a, b = u[:, 0], u[:, 4]
    for i in range(3):
        expect = a.copy()
        expect[:, i] = b[:, i]
        np.testing.assert_array_equal(u[:, 1 + i], expect)


def test_sobol_ishigami_analytic():
    _, x = _ishigami_design(2 ** 14)
    res = sens.sobol_indices(ishigami(x), 3, n_boot=100, rng=0)
    s1, st = ishigami_indices()
    np.testing.assert_allclose(res["S1"], s1, atol=0.02)
    np.testing.assert_allclose(res["ST"], st, atol=0.02)
    assert np.all(res["S1_conf"] < 0.05) and np.all(res["S1_conf"] > 0)


def test_sobol_matches_salib_on_same_samples():
    salib = pytest.importorskip("SALib.analyze.sobol")
    _, x = _ishigami_design(512, seed=3)
    y = ishigami(x)
    problem = {"num_vars": 3, "names": ["x1", "x2", "x3"], "bounds": [[-math.pi, math.pi]] * 3}
    ref = salib.analyze(problem, y, calc_second_order=False, num_resamples=300, seed=0)
    ours = sens.sobol_indices(y, 3, n_boot=300, rng=0)
    np.testing.assert_allclose(ours["S1"], ref["S1"], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(ours["ST"], ref["ST"], rtol=1e-10, atol=1e-12)
    # different bootstrap draws: the half-widths agree in size, not digits
    np.testing.assert_allclose(ours["S1_conf"], ref["S1_conf"], rtol=0.35)
    np.testing.assert_allclose(ours["ST_conf"], ref["ST_conf"], rtol=0.35)


def test_morris_matches_salib_on_same_samples():
    salib = pytest.importorskip("SALib.analyze.morris")
    u = designs.morris(40, 3, np.random.default_rng(5))
    x = -math.pi + 2 * math.pi * u
    y = ishigami(x)
    problem = {"num_vars": 3, "names": ["x1", "x2", "x3"], "bounds": [[-math.pi, math.pi]] * 3}
    ref = salib.analyze(problem, x, y, num_levels=designs.MORRIS_LEVELS, num_resamples=200, seed=0)
    ours = sens.morris_indices(u, y, n_boot=200, rng=0)
    np.testing.assert_allclose(ours["mu_star"], ref["mu_star"], rtol=1e-10)
    np.testing.assert_allclose(ours["sigma"], ref["sigma"], rtol=1e-10)
    np.testing.assert_allclose(ours["mu"], ref["mu"], rtol=1e-10, atol=1e-12)
    # x3 has no first-order effect but interacts with x1: Morris ranks x2 > x1 > x3 by mu_star
    assert np.argmax(ours["mu_star"]) in (0, 1) and np.argmin(ours["mu_star"]) == 2


def test_morris_design_moves_one_input_by_delta():
    u = designs.morris(6, 4, np.random.default_rng(2)).reshape(6, 5, 4)
    steps = np.diff(u, axis=1)
    assert np.all((np.abs(steps) > 0).sum(axis=2) == 1)
    np.testing.assert_allclose(np.abs(steps).sum(axis=2), designs.morris_delta())
    assert u.min() >= 0 and u.max() <= 1
    # every input moves exactly once per trajectory
    assert np.all((np.abs(steps) > 0).sum(axis=1) == 1)


def test_undefined_indices_are_nan_with_reason():
    y = np.zeros(5 * 16)
    res = sens.sobol_indices(y, 3, name="failed")
    assert np.all(np.isnan(res["S1"])) and "constant" in res["note"]
    y = np.random.default_rng(0).random(5 * 16)
    y[7] = np.nan      # the second base sample's block goes whole
    res = sens.sobol_indices(y, 3, n_boot=0, name="margin_min")
    assert "1 of 16 base samples dropped" in res["note"] and np.isfinite(res["S1"]).all()
    keep = np.r_[0:5, 10:80]
    np.testing.assert_allclose(res["S1"], sens.sobol_indices(y[keep], 3, n_boot=0)["S1"])


_TINY = {"name": "tiny_sens", "seed": 3, "samples": 4, "sim": {"tf": 1.0, "dt": 0.01},
         "base": {"scenario": "MT", "K2": 3.0},
         "dispersion": {"r0": {"dist": "uniform", "low": 14.0, "high": 20.0},
                        "V_P0": {"dist": "uniform", "low": 2.0, "high": 4.0}}}


def test_design_sampler_in_study_table():
    study = load_study(sens.sensitivity_raw(load_study(_TINY), "sobol", samples=4))
    assert study.sampler == "saltelli" and study.samples == 4 * 4
    t = expand(study).table
    blocks = t[["r0", "V_P0"]].to_numpy().reshape(4, 4, 2)
    np.testing.assert_array_equal(blocks[:, 1, 1], blocks[:, 0, 1])   # AB_1 keeps A's V_P0
    np.testing.assert_array_equal(blocks[:, 1, 0], blocks[:, 3, 0])   # ... and B's r0
    with pytest.raises(InputError, match="samples: 7 .*multiple of 4"):
        load_study({**_TINY, "sampler": "saltelli", "samples": 7})
    bad = {**_TINY, "sampler": "morris", "samples": 6,
           "dispersion": {"r0": {"dist": "normal", "mean": 17.0, "std": 0.5}}}
    with pytest.raises(InputError, match="dispersion.r0: morris .*bounded"):
        load_study(bad)


def test_grid_inputs_become_uniform_dispersions():
    raw = {**_TINY, "grid": {"K1": [0.001, 0.004]}}
    out = sens.sensitivity_raw(load_study(raw), "morris", samples=3, grid_inputs=True)
    assert "grid" not in out and out["dispersion"]["K1"] == {"dist": "uniform", "low": 0.001,
                                                                "high": 0.004}
    assert out["samples"] == 3 * 4 and out["sampler"] == "morris"
    with pytest.raises(InputError, match="--method"):
        sens.sensitivity_raw(load_study(_TINY), "fast")


def test_cli_sensitivity_end_to_end(tmp_path, capsys):
    from jaxguide.cli import main

    study = tmp_path / "s.toml"
    from jaxguide.study.toml_io import dumps_toml

    study.write_text(dumps_toml(_TINY))
    out = tmp_path / "run"
    assert main(["sensitivity", str(study), "--out", str(out), "--samples", "8",
                 "--bootstrap", "50"]) == 0
    printed = capsys.readouterr().out     # failure counts, and every index with its half-width
    assert "failures:" in printed and "(failures = violations + non-finite)" in printed
    assert re.search(r"ST -?\d\.\d{3} ± \d\.\d{2}", printed), printed
    table = pd.read_csv(out / "indices.csv")
    assert list(table.columns[:6]) == list(sens.SOBOL_COLUMNS)
    assert set(table["output"]) == set(sens.OUTPUTS) and set(table["input"]) == {"r0", "V_P0"}
    assert (out / "indices_margin_min.png").is_file() and (out / "results.parquet").is_file()
    assert sens.is_sensitivity_run(out)
    # the run directory resumes like any sweep and the indices are the same numbers
    assert main(["sensitivity", str(study), "--out", str(out), "--samples", "8",
                 "--bootstrap", "50", "--resume"]) == 0
    pd.testing.assert_frame_equal(pd.read_csv(out / "indices.csv"), table)
    # the report of the run directory gets the "What drives failures" section
    from jaxguide.analysis.report import build_report

    res = build_report(out, worst=0, rerun=False, sensitivities=False, progress=None)
    assert res["sensitivity"]["method"] == "sobol"
    assert res["sensitivity"]["indices_file"] == str(out / "indices.csv")
    assert set(res["sensitivity"]["ranking"]) == set(sens.OUTPUTS)
    assert "What drives failures" in (out / "report" / "report.html").read_text()
    # every index the section names carries its half-width
    md = (out / "report" / "report.md").read_text().split("What drives failures", 1)[1]
    assert re.search(r"\(-?\d\.\d\d ± \d\.\d\d\)", md), md[:400]


def test_report_computes_missing_indices_once(tmp_path, monkeypatch):
    """Without indices.csv (a sensitivity design swept by 'jaxguide sweep') the report computes the
    indices from the results once, for both the section and summary.json, as the command would."""
    from jaxguide.analysis.report import build_report
    from jaxguide.cli import main
    from jaxguide.study.toml_io import dumps_toml

    study = tmp_path / "s.toml"
    study.write_text(dumps_toml(_TINY))
    out = tmp_path / "run"
    assert main(["sensitivity", str(study), "--out", str(out), "--samples", "8",
                 "--bootstrap", "50"]) == 0
    written = pd.read_csv(out / "indices.csv", keep_default_na=False, na_values=["NaN"])
    (out / "indices.csv").unlink()
    calls = []
    compute = sens.indices_table
    monkeypatch.setattr(sens, "indices_table", lambda *a, **k: calls.append(1) or compute(*a, **k))
    res = build_report(out, worst=0, rerun=False, sensitivities=False, progress=None,
                       figure_helpers=0)
    assert len(calls) == 1
    assert res["sensitivity"]["indices_file"] is None      # not written: computed here
    ranking = res["sensitivity"]["ranking"]
    for output, sub in written.groupby("output"):
        top = sub.dropna(subset=["ST"]).sort_values("ST", ascending=False)["input"].tolist()
        assert ranking[output]["inputs"] == top
    assert "What drives failures" in (out / "report" / "report.html").read_text()


def test_cli_sensitivity_morris(tmp_path):
    from jaxguide.cli import main
    from jaxguide.study.toml_io import dumps_toml

    study = tmp_path / "s.toml"
    study.write_text(dumps_toml(_TINY))
    assert main(["sensitivity", str(study), "--out", str(tmp_path / "m"), "--method", "morris",
                 "--samples", "3", "--bootstrap", "20"]) == 0
    m = pd.read_csv(tmp_path / "m" / "indices.csv")
    assert list(m.columns[:4]) == ["output", "input", "mu_star", "sigma"]
    assert len(pd.read_parquet(tmp_path / "m" / "results.parquet")) == 3 * 3
    assert main(["sensitivity", str(study), "--out", str(tmp_path / "x"), "--samples", "1"]) == 2


def test_indices_per_grid_cell_and_random_input_note():
    """indices_table on a table with synthetic outputs (no simulation): one block per grid cell,
    and a note when in-simulation random inputs make the rows of a block differ."""
    raw = {**_TINY, "grid": {"K2": [3.0, 6.0]}, "target": {"family": "random_accel",
                                                            "body_amax": [0.0, 1.0, 1.0]}}
    raw["base"] = {"scenario": "MT"}
    study = load_study(sens.sensitivity_raw(load_study(raw), "sobol", samples=64))
    df = expand(study).table
    # margin depends on r0 only, effort on V_P0 only; nothing fails
    df = df.assign(margin_min=df["r0"], effort=df["V_P0"] ** 2, eps_ss=df["r0"] + df["V_P0"],
                   t_violation=np.nan, violated=False, nonfinite=False)
    table = sens.indices_table(study, df, n_boot=20)
    assert list(table.columns[:2]) == ["cell", "grid.K2"] and set(table["cell"]) == {0, 1}
    m = table[(table.output == "margin_min")].set_index(["cell", "input"])
    np.testing.assert_allclose(m.loc[(0, "r0"), "ST"], 1.0, atol=0.05)
    assert abs(m.loc[(1, "V_P0"), "ST"]) < 1e-12
    f = table[table.output == "failed"]
    assert f["S1"].isna().all() and f["note"].str.contains("constant").all()
    assert table["note"].str.contains("in-simulation random inputs").all()


def test_a_bootstrap_past_the_memory_is_refused_before_anything_is_written(tmp_path):
    """A library call gets the command line's limit (sizes.check_bootstrap): no directory."""
    with pytest.raises(InputError, match=r"--bootstrap: 1000000000000 replicates .* GiB"):
        sens.run_sensitivity(_TINY, tmp_path / "o", samples=4, n_boot=10**12)
    assert not (tmp_path / "o").exists()
