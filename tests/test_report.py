"""``jaxguide report``, its summary and cell statistics, and the report's figure functions.

One small real run (a 3 × 2 K1 × K2 grid, 6 samples per cell, 3 s of flight; cheap,
with violations at K2 = 1 and none at K2 = 30) is swept once per session with the CLI;
the report is built from it (with re-simulations and a hold-out) and checked section by
section, its HTML parsed with html.parser (every image must be an embedded PNG).  The
figure functions are exercised on synthetic tables for the edge cases: no violations,
all violations, one / zero / three grid axes, NaN and non-finite rows, empty tables.
"""

from __future__ import annotations

import base64
import io
import json
import math
import re
from html.parser import HTMLParser
from pathlib import Path

import jax
import numpy as np
import pandas as pd
import pytest
from matplotlib.figure import Figure

from jaxguide import api, cli
from jaxguide.analysis import cells as C
from jaxguide.analysis import distribution_plots
from jaxguide.analysis import report
from jaxguide.analysis import report_plots
from jaxguide.analysis import report_summary
from jaxguide.analysis import resimulate
from jaxguide.analysis import stats
from jaxguide.analysis import tuning
from jaxguide.analysis.document import Doc, FigureFiles
from jaxguide.analysis.report_render import SS_REFS
from jaxguide.analysis.report_summary import compute_summary
from jaxguide.analysis.steady_state import reaching_time_estimate
from jaxguide.model import metrics
from jaxguide.sim import jsonio
from jaxguide.study.parse import load_study
from jaxguide.study.rundir import load_run
from jaxguide.study.table import expand

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

TINY_STUDY = """\
name = "tiny_report"
seed = 5
samples = 6
chunk = 16
[sim]
tf = 3.0
dt = 0.01
[base]
scenario = "MT"
plant = "uncertain"
[grid]
K1 = [0.002, 0.008, 0.011]
K2 = [1.0, 30.0]
[dispersion]
r0 = {dist = "uniform", low = 10.0, high = 16.0}
gamma_P0 = {dist = "uniform", low = -0.5, high = 0.5}
chi_P0 = {dist = "uniform", low = -0.5, high = 0.5}
V_P0 = {dist = "uniform", low = 6.0, high = 10.0}
"""

SECTIONS = ("Study and provenance", "Violation probability", "Per grid cell", "Grid maps",
            "Distributions over all engagements", "Steady-state bound verdict",
            "Worst engagements", "Gain recommendation", "Hold-out check", "Gain sensitivities")


@pytest.fixture(scope="session")
def run_dir(tmp_path_factory) -> Path:
    base = tmp_path_factory.mktemp("report_run")
    study = base / "tiny.toml"
    study.write_text(TINY_STUDY)
    out = base / "run"
    assert cli.main(["sweep", str(study), "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="session")
def built(run_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("report_out")
    summary = report.build_report(run_dir, out, worst=2, holdout=5, conv_samples=2,
                                  holdout_cells=1, progress=None)
    return out, summary


class _Collect(HTMLParser):
    def __init__(self):
        super().__init__()
        self.tags, self.imgs, self.headings, self._h, self.text = [], [], [], None, []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        if tag == "img":
            self.imgs.append(dict(attrs))
        if tag in ("h1", "h2", "h3", "h4"):
            self._h = []

    def handle_endtag(self, tag):
        if tag in ("h1", "h2", "h3", "h4") and self._h is not None:
            self.headings.append("".join(self._h))
            self._h = None

    def handle_data(self, data):
        self.text.append(data)
        if self._h is not None:
            self._h.append(data)


# ---------------------------------------------------------------- the real run

def test_report_files_and_sections(built, run_dir):
    out, summary = built
    for name in ("report.html", "report.md", "summary.json"):
        assert (out / name).is_file()
    md = (out / "report.md").read_text()
    for sec in SECTIONS:
        assert sec in md, sec
    # every figure referenced by the Markdown lies beside it
    refs = [line.split("](", 1)[1].rstrip(")") for line in md.splitlines() if line.startswith("![")]
    assert len(refs) >= 10
    for ref in refs:
        data = (out / ref).read_bytes()
        assert data.startswith(PNG_MAGIC), ref
    # rerun commands for the worst engagements, with the run directory
    assert f"jaxguide rerun {run_dir} --id " in md
    # the per-cell table: the reader's columns first, every column collapsed and in cells.csv
    cells_csv = pd.read_csv(out / "cells.csv")
    assert len(cells_csv) == 6 and {"method", "eps_ss_p95", "upper"} <= set(cells_csv.columns)
    assert f"Full per-cell table ({len(cells_csv.columns)} columns" in md
    assert "<details><summary>Full per-cell table" in (out / "report.html").read_text()
    # the summary box counts the recommended cell's failures and the hold-out's in words that agree
    box = md.split("## Summary", 1)[1].split("\n## ", 1)[0]
    counts = re.findall(r"\b(\d+) (failures?)\b", box)
    assert len(counts) >= 2, box
    assert all((word == "failure") == (k == "1") for k, word in counts), counts


def test_report_html_is_valid_and_self_contained(built):
    out, _ = built
    text = (out / "report.html").read_text()
    p = _Collect()
    p.feed(text)
    p.close()
    assert text.startswith("<!DOCTYPE html>") and p.tags[0] == "html"
    for sec in SECTIONS:
        assert any(sec in h for h in p.headings), sec
    assert len(p.imgs) >= 10
    for img in p.imgs:
        src = img["src"]
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1]).startswith(PNG_MAGIC)
        assert img.get("alt")
    # nothing fetched from outside: no external src/href, no scripts
    assert "<script" not in text and "http://" not in text and "https://" not in text
    assert "table" in p.tags


def test_summary_json_numbers(built, run_dir):
    out, summary = built
    js = json.loads((out / "summary.json").read_text())
    df = pd.read_parquet(run_dir / "results.parquet")
    n, k = len(df), int((df["status"] != "ok").sum())
    o = js["overall"]
    assert (o["n"], o["k"]) == (n, k) == (36, k)
    # i.i.d. study: every interval names its method, exact Clopper-Pearson, certifiable
    assert o["method"] == "clopper-pearson" and o["certifiable"] is True
    assert js["certification"]["certifiable"] is True
    assert set(pd.DataFrame(js["cells"])["method"]) == {"clopper-pearson"}
    assert o["ci_lo"] == pytest.approx(stats.clopper_pearson(k, n)[0])
    assert o["upper"] == pytest.approx(stats.upper_bound(k, n))
    assert js["certification"]["zero_failure_samples"] == 2995
    assert js["grid_axes"] == ["grid.K1", "grid.K2"]
    cells = pd.DataFrame(js["cells"])
    assert len(cells) == 6 and cells["n"].tolist() == [6] * 6
    assert cells["k"].sum() == k
    for _, c in cells.iterrows():
        lo, hi = stats.clopper_pearson(c["k"], c["n"])
        assert c["ci_lo"] == pytest.approx(lo) and c["ci_hi"] == pytest.approx(hi)
        if c["k"] == 0:
            assert c["rule_of_three"] == pytest.approx(0.5)
    # the recommendation is a non-empty Pareto subset, the hold-out ran fresh samples
    rec = js["recommendation"]
    assert set(rec["recommended_cells"]) <= set(rec["pareto_cells"]) <= set(cells["cell"])
    assert rec["recommended_cells"]
    hold = js["holdout"]
    assert hold["seed"] == resimulate.holdout_seed(5) and hold["samples"] == 5 and len(hold["table"]) == 1
    assert hold["table"][0]["n"] == 5
    # the steady-state verdict counts finite engagements
    ss = js["ss_bound"]
    assert {r["bound"] for r in ss["table"]} == {"printed", "corrected"}
    printed = next(r for r in ss["table"] if r["bound"] == "printed")
    assert printed["finite engagements"] == int((~df["nonfinite"]).sum())
    assert ss["window_start_s"] == pytest.approx(0.8 * 3.0)
    assert printed["reached before window"] + ss["not_reached"] == printed["finite engagements"]
    assert summary["convergence_time_definition"].startswith(
        "for every engagement (the streamed metric t_settle)")


def test_streamed_convergence_time_agrees_with_resimulated(run_dir):
    """At the streamed band the report's t_conv is every engagement's t_settle; at another band
    it re-simulates trajectories (sampled every 0.02 s), whose settling time can only be
    earlier than the step-resolution one, or at most one step (0.01 s) later; never settled
    (∞) is seen by both."""
    run = load_run(run_dir)
    s = compute_summary(run, worst=0, conv_samples=2, sensitivities=False)
    assert s.conv_note.startswith("for every engagement (the streamed metric t_settle)")
    np.testing.assert_array_equal(s.df["t_conv"], run.df["t_settle"])
    assert s.cells["t_conv_n"].sum() == len(run.df)   # every engagement rates its cell
    band = metrics.SETTLE_BAND * (1 + 1e-6)      # the same band, but not the streamed one
    r = compute_summary(run, worst=0, conv_samples=2, conv_tol=band, sensitivities=False)
    assert r.conv_note.startswith("for 2 re-simulated")
    got = r.df["t_conv"].dropna()
    assert len(got) == 2 * run.df["cell"].nunique()
    want = run.df.loc[got.index, "t_settle"]
    np.testing.assert_array_equal(np.isinf(got), np.isinf(want))
    fin = np.isfinite(want)
    assert fin.any() and (got[fin] <= want[fin] + 0.011).all()
    assert (np.abs(got[fin] - want[fin]) <= 0.011).mean() >= 0.8


def test_reruns_reproduce_the_stored_metrics(built, run_dir):
    """The report's batched re-simulation gives the sweep's metrics (same key, same params)."""
    _, summary = built
    groups = summary["worst"]["groups"]
    assert groups and groups[0]["engagements"]
    df = pd.read_parquet(run_dir / "results.parquet")
    worst_ids = C.worst_engagements(df, 2)["id"].tolist()
    assert [e["id"] for e in groups[0]["engagements"]] == worst_ids
    for e in groups[0]["engagements"]:
        assert e["rerun_matches"] is True
        assert e["rerun_margin_min"] == pytest.approx(e["margin_min"], rel=1e-5, abs=1e-5)


def test_cli_report(run_dir, tmp_path, capsys):
    out = tmp_path / "cli_report"
    rc = cli.main(["report", str(run_dir), "--out", str(out), "--worst", "1",
                   "--conv-samples", "0", "--no-rerun", "--no-sensitivities"])
    assert rc == 0
    assert json.loads((out / "summary.json").read_text())["sensitivities"] is None
    assert "Gain sensitivities" not in (out / "report.md").read_text()
    assert "report: tiny_report:" in capsys.readouterr().out
    assert (out / "report.html").is_file() and (out / "summary.json").is_file()
    assert cli.main(["report", str(tmp_path / "missing")]) == 2
    assert cli.main(["report", str(run_dir), "--worst", "-1", "--out", str(out)]) == 2
    assert cli.main(["report", str(run_dir), "--confidence", "1.5", "--out", str(out)]) == 2
    empty = tmp_path / "empty"
    empty.mkdir()
    assert cli.main(["report", str(empty)]) == 2


def test_gain_sensitivities_section(built, run_dir):
    """phi = 0 (the tiny run): the derivatives do not exist, one sentence and no cost; with a
    boundary layer the recommended cell's first engagement: derivatives on its own key, FD."""
    out, summary = built
    assert "exact sign (phi = 0)" in summary["sensitivities"]["not_defined"]
    md = (out / "report.md").read_text()
    sec = md.split("# Gain sensitivities", 1)[1].split("\n# ", 1)[0]
    assert "Not computed: the gains' derivatives do not exist" in sec and "| parameter" not in sec
    run = load_run(run_dir)
    rec = summary["recommendation"]["recommended_cells"]
    sens = report_summary.compute_sensitivities(run, run.df.assign(phi=0.5), rec, lambda *_: None)
    assert sens.cell == rec[0] and sens.recommended_cell and sens.phi == 0.5
    assert sens.tf == pytest.approx(3.0) and not sens.chattering_note
    table = sens.table
    assert list(table["parameter"]) == ["K1", "K2", "K_v", "a", "b", "w1", "w2"]
    for c in ("d margin_min/dθ", "d eps_ss/dθ", "FD check"):
        assert c in table
    assert np.all(np.isfinite(table["d margin_min/dθ"].to_numpy(float)))
    # margin_min = min(b − ε, ε + a) ...: at the argmin ∂/∂a is 0 or 1
    assert table.set_index("parameter").loc["a", "d margin_min/dθ"] in (pytest.approx(0.0),
                                                                       pytest.approx(1.0))


def test_gain_sensitivities_failure_keeps_report(run_dir, tmp_path, monkeypatch):
    def boom(*a, **k):
        raise RuntimeError("no derivatives today")     # what XLA raises (XlaRuntimeError)

    monkeypatch.setattr(tuning, "gain_sensitivities", boom)
    monkeypatch.setattr(report_summary, "sensitivity_undefined", lambda *_: "")   # as if phi > 0
    out = tmp_path / "rep"
    summary = report.build_report(run_dir, out, worst=0, conv_samples=0, rerun=False,
                                  progress=None)
    assert "no derivatives today" in summary["sensitivities"]["error"]
    md = (out / "report.md").read_text()
    assert "Gain sensitivities failed" in md and "Gain recommendation" in md
    assert json.loads((out / "summary.json").read_text())["sensitivities"]["error"]


def test_summary_numbers_without_rendering(run_dir, built):
    """The summary of the tiny run, computed without rendering (no re-simulation): the
    numbers checked against the results table, and equal to the built report's."""
    run = load_run(run_dir)
    s = compute_summary(run, worst=2, conv_samples=0, rerun=False, sensitivities=False)
    df = run.df
    fail = (df["status"] != "ok").to_numpy()
    assert (s.overall["n"], s.overall["k"]) == (36, int(fail.sum()))
    assert s.overall["n_violated"] == int((df["status"] == "violated").sum())
    assert s.overall["n_nonfinite"] == int(df["nonfinite"].sum())
    assert s.overall["upper"] == pytest.approx(stats.upper_bound(int(fail.sum()), 36))
    assert s.certification["samples_per_cell"] == 6 and s.certification["cells_meeting"] == 0
    assert s.certify_table["zero-failure n"].tolist() == [299, 2995, 29956]
    by_cell = df.assign(fail=fail).groupby("cell")["fail"].sum()
    assert s.cells["k"].tolist() == by_cell.tolist()
    assert s.cells[["grid.K1", "grid.K2"]].drop_duplicates().shape[0] == 6
    assert s.figure_axes == ["grid.K1", "grid.K2"] and s.pool_note == ""
    assert s.conv_note == "not computed" and "t_conv" not in s.df   # conv_samples=0
    ss = s.ss["table"][0]
    assert ss["bound"] == "printed" and ss["finite engagements"] == int((~df["nonfinite"]).sum())
    # evaluated: finite, and the ε_ss window held samples (a run stopped at a crossing before
    # the window has none)
    held = df.loc[metrics.ss_evaluated(df) & df["ss_bound_printed"].notna(), "ss_bound_holds"]
    assert ss["fraction holds"] == pytest.approx(held.mean())
    assert [r["id"] for r in s.worst.groups[0].records] == C.worst_engagements(df, 2)["id"].tolist()
    assert not s.worst.resimulated and s.worst.rerun_error is None
    assert set(s.recommendation.recommended_cells) <= set(s.recommendation.ranked["cell"])
    js = s.as_dict()
    assert js["sensitivities"] is None and js["holdout"] is None
    out, _ = built
    written = json.loads((out / "summary.json").read_text())
    assert list(js) == [k for k in written if k != "report_wall_s"]
    for key in ("overall", "certification", "grid_axes", "ss_bound"):
        assert jsonio.to_jsonable(js[key]) == written[key], key


def test_figures_are_drawn_before_the_long_runs_and_once_each(run_dir, tmp_path, monkeypatch):
    """With a helper process, the report hands every figure to it before the gain
    sensitivities and the hold-out run (so it draws them meanwhile), and each file once."""
    from jaxguide.analysis import plots, report_summary

    written, at_long_runs = [], []
    real_submit, real_holdout = plots.FigureWriter.submit, report_summary.compute_holdout
    monkeypatch.setattr(plots.FigureWriter, "submit", lambda self, make, paths, *a, **k: (
        written.extend(paths), real_submit(self, make, paths, *a, **k)))
    monkeypatch.setattr(report_summary, "compute_holdout",
                        lambda *a, **k: (at_long_runs.append(list(written)), real_holdout(*a, **k))[1])
    summary = report.build_report(run_dir, tmp_path, worst=1, holdout=3, holdout_cells=1,
                                  conv_samples=0, sensitivities=False, progress=None,
                                  figure_helpers=1)
    assert summary["holdout"]["samples"] == 3 and len(at_long_runs) == 1
    assert len(written) == len(set(written)) > 5
    assert at_long_runs[0] == written
    assert sorted(p.name for p in (tmp_path / "figures").iterdir()) == sorted(p.name for p in written)


def test_rerun_match_of_non_finite_margins(run_dir):
    """A re-simulated margin_min matches the stored one within 0.1 %, or as the same infinity,
    or both NaN; a NaN against a number does not match."""
    from jaxguide.analysis.report_summary import _worst_group

    run = load_run(run_dir)
    wdf = run.df.head(5).assign(margin_min=[1.0, -np.inf, 2.0, np.nan, 3.0])
    mdf = wdf.assign(margin_min=[1.0005, -np.inf, np.nan, np.nan, 3.1])
    group = _worst_group(run, "t", wdf, mdf)
    assert [r["rerun_matches"] for r in group.records] == [True, True, False, True, False]
    assert group.n_differ == 2


def test_summary_records_a_failed_resimulation(run_dir, monkeypatch):
    """A run the current code cannot re-simulate (here: a missing input column) leaves a
    note in the convergence-time definition and the worst section; the rest is computed."""
    def missing(*a, **k):
        raise KeyError("target.V_T0")

    monkeypatch.setattr(resimulate, "simulate_rows", missing)
    s = compute_summary(load_run(run_dir), worst=1, conv_samples=1, conv_tol=0.2,
                        sensitivities=False)
    assert s.conv_note.startswith("not computed: re-simulation failed (KeyError")
    assert s.worst.rerun_error.startswith("KeyError") and not s.worst.resimulated
    assert "rerun_margin_min" not in s.worst.groups[0].records[0]
    assert s.overall["n"] == 36


def test_grid_view_is_the_cell_aggregation():
    """api.grid_view counts failures as the report does: a cell whose engagements are all
    non-finite has no violation (none left the safe set) but n failures."""
    df = _fake({"K1": [1.0, 2.0], "K2": [1.0, 30.0]}, samples=5, fail=0.3, nonfinite=5)
    assert (df.loc[df["cell"] == 0, "status"] == "nonfinite").all()
    g = api.grid_view(df)
    cells = C.cell_table(df)
    assert g["cell"].tolist() == cells["cell"].tolist() == [0, 1, 2, 3]
    assert g["failures"].tolist() == cells["k"].tolist()
    assert g.loc[0, "failures"] == 5 and g.loc[0, "failure_rate"] == 1.0
    assert g.loc[0, "violations"] == 0 and g.loc[0, "nonfinite"] == 5
    assert g["violations"].tolist() == df.groupby("cell")["status"].apply(
        lambda st: int((st == "violated").sum())).tolist()
    assert (g["failures"] == g["violations"] + g["nonfinite"]).all()
    assert np.isneginf(g.loc[0, "worst_margin_min"])
    np.testing.assert_allclose(g["violation_rate_ucb95"], stats.upper_bound(g["violations"], 5))
    assert list(g.columns[:3]) == ["cell", "K1", "K2"]


# ---------------------------------------------------------------- units on synthetic tables

def _fake(axes: dict, samples=20, fail=0.1, nonfinite=0, nan_rows=0, seed=0) -> pd.DataFrame:
    """A results-like table: one row per engagement, grid columns 'grid.<name>'."""
    rng = np.random.default_rng(seed)
    names = list(axes)
    grids = np.meshgrid(*[np.asarray(v, float) for v in axes.values()], indexing="ij") if axes else []
    n_cells = int(np.prod([len(v) for v in axes.values()])) if axes else 1
    rows = []
    for c in range(n_cells):
        for s in range(samples):
            r = dict(id=c * samples + s, cell=c, sample=s, a=5.0, b=15.0)
            for name, g in zip(names, grids):
                r[f"grid.{name}"] = r[name] = float(g.ravel()[c])
            bad = rng.random() < fail
            r.update(eps_min=rng.uniform(-7 if bad else -4.5, 0), eps_max=rng.uniform(0, 10),
                     eps_ss=rng.lognormal(-2, 1), effort=rng.lognormal(7, 0.5),
                     violated=bad, nonfinite=False, status="violated" if bad else "ok",
                     ss_bound_printed=0.3, ss_bound_corrected=rng.choice([0.5, np.nan]))
            r["margin_min"] = min(r["b"] - r["eps_max"], r["eps_min"] + r["a"])
            r["ss_bound_holds"] = r["eps_ss"] <= r["ss_bound_printed"]
            r["ss_bound_corrected_holds"] = bool(r["eps_ss"] <= (r["ss_bound_corrected"] or -1))
            r["k2_condition_met"] = True
            rows.append(r)
    df = pd.DataFrame(rows)
    if nonfinite:
        idx = df.index[:nonfinite]
        df.loc[idx, ["nonfinite", "violated"]] = True
        df.loc[idx, "status"] = "nonfinite"
        df.loc[idx, ["margin_min", "eps_max", "effort"]] = [-1e12, 1e12, 1e15]
    if nan_rows:
        df.loc[df.index[-nan_rows:], ["eps_min", "eps_max", "eps_ss", "margin_min", "effort"]] = np.nan
    return df


def _png(fig) -> bytes:
    assert isinstance(fig, Figure)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=40)
    data = buf.getvalue()
    assert data.startswith(PNG_MAGIC)
    return data


CASES = {
    "two_axes_some": dict(axes={"K1": [0.002, 0.008], "K2": [1.0, 10.0, 30.0]}, fail=0.2),
    "no_violations": dict(axes={"K1": [0.002, 0.008], "K2": [1.0, 30.0]}, fail=0.0),
    "all_violations": dict(axes={"K1": [0.002, 0.008], "K2": [1.0, 30.0]}, fail=1.0),
    "one_axis": dict(axes={"K2": [1.0, 3.0, 10.0, 30.0]}, fail=0.2),
    "no_axis": dict(axes={}, fail=0.1),
    "three_axes": dict(axes={"K1": [0.002, 0.008], "K2": [1.0, 30.0], "phi": [0.0, 0.5]}, fail=0.2),
    "nan_and_nonfinite": dict(axes={"K1": [0.002, 0.008], "K2": [1.0, 30.0]}, fail=0.1,
                              nonfinite=3, nan_rows=4),
}


@pytest.mark.parametrize("n_axes", [0, 1])
def test_violation_plot_legend_states_the_runs_confidence(n_axes):
    """The interval's level in the legend is the run's (--confidence), not a fixed 95 %."""
    df = _fake({"K1": [1.0, 2.0, 4.0]} if n_axes else {})
    axes = ["grid.K1"][:n_axes]
    cells = C.attach_axes(C.cell_table(df, confidence=0.9), df, axes)
    fig = report_plots.plot_violation_grid(cells, axes, confidence=0.9)
    legend = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert legend and all("95" not in t for t in legend), legend
    assert any("two-sided 90% CI" in t for t in legend) and any("one-sided 90%" in t for t in legend)


def test_recommendation_names_the_upper_bound_at_the_runs_confidence():
    from jaxguide.analysis.report_render import objective_labels

    assert set(objective_labels(0.9)) == set(C.OBJECTIVES) | {c for c, _ in C.POINT_OBJECTIVES.values()}
    for c, text in ((0.9, "one-sided 90%"), (0.95, "one-sided 95%"), (0.975, "one-sided 97.5%"),
                    (0.999, "one-sided 99.9%")):
        assert text in objective_labels(c)["upper"]
        assert report_plots.fmt_level(c) == text.split()[-1]     # ':.0%' gives 98% and 100%


@pytest.mark.parametrize("case", list(CASES))
def test_figure_functions_edge_cases(case):
    spec = CASES[case]
    df = _fake(**spec)
    axes = [f"grid.{a}" for a in spec["axes"]]
    cells = C.attach_axes(C.cell_table(df), df, axes)
    assert cells["n"].sum() == len(df)
    if case == "no_violations":
        assert (cells["k"] == 0).all() and np.allclose(cells["rule_of_three"], 3 / 20)
    if case == "all_violations":
        assert (cells["ci_hi"] == 1.0).all() and (cells["p_hat"] == 1.0).all()
    if case == "nan_and_nonfinite":
        assert np.isneginf(cells["margin_worst"]).any()
    _png(report_plots.plot_violation_grid(cells, axes))
    for col in ("margin_worst", "eps_ss_p95", "effort_median"):
        _png(report_plots.plot_grid_metric(cells, axes, col, label=f"{col} (unit)",
                                           center=0.0 if col == "margin_worst" else None,
                                           refs=SS_REFS if col == "eps_ss_p95" else ()))
    _png(distribution_plots.plot_eps_ecdf(df))
    _png(distribution_plots.plot_margin_hist(df))
    _png(distribution_plots.plot_ss_scatter(df))
    mask = C.recommend(cells)
    assert mask.shape == (len(cells),)
    _png(report_plots.plot_pareto(cells, "upper", "margin_worst", mask=mask, x_label="x", y_label="y"))


def test_figure_functions_on_empty_and_degenerate_tables():
    empty = _fake({"K1": [1.0]}).iloc[:0]
    # an empty cell table with three grid axes: one panel saying so, not a division by zero
    three = _fake({"K1": [1.0], "K2": [2.0], "phi": [0.0]})
    axes = ["grid.K1", "grid.K2", "grid.phi"]
    for used in (axes, axes[:2]):    # empty tables: one "no engagements" panel
        fig = report_plots.plot_violation_grid(C.attach_axes(C.cell_table(three), three, used).iloc[:0],
                                               used)
        assert len(fig.axes) == 1 and "no engagements" in [t.get_text() for t in fig.axes[0].texts]
        _png(fig)
    _png(report_plots.plot_cell_heatmap(pd.DataFrame(columns=["x", "y", "z", "v"]), "x", "y", "v",
                                        label="v", slice_by="z"))
    _png(distribution_plots.plot_eps_ecdf(empty))
    _png(distribution_plots.plot_margin_hist(empty))
    _png(distribution_plots.plot_ss_scatter(empty))
    _png(report_plots.plot_cell_heatmap(pd.DataFrame(columns=["x", "y", "v"]), "x", "y", "v", label="v"))
    _png(report_plots.plot_cell_lines(pd.DataFrame(columns=["x", "v"]), "x", "v", label="v"))
    _png(distribution_plots.plot_error_overlay([], 5.0, 15.0))
    _png(report_plots.plot_pareto(pd.DataFrame(columns=["cell", "u", "m"]), "u", "m", mask=[],
                                  x_label="u", y_label="m"))
    # all-NaN metric columns, a single engagement, swept bounds (normalized ECDF)
    df = _fake({"K1": [1.0, 2.0]}, samples=1)
    df["eps_ss"] = np.nan
    _png(distribution_plots.plot_ss_scatter(df))
    df2 = _fake({"a": [3.0, 5.0]}, samples=5)
    df2["a"] = df2["grid.a"]
    _png(distribution_plots.plot_eps_ecdf(df2))
    # the overlay clips diverging runs
    t = np.linspace(0, 1, 11)
    tr = pd.DataFrame(dict(t=t, eps=np.where(t > 0.5, 1e9, 0.0)))
    _png(distribution_plots.plot_error_overlay([("x", tr)], 5.0, 15.0))


def test_axis_labels_have_units():
    assert report_plots.axis_label("grid.K1") == r"$K_1$ (m$^{-2}$ s$^{-1}$)"
    assert "m/s$^2$" in report_plots.axis_label("K2")
    assert "(×)" in report_plots.axis_label("grid.disturbance.amp_scale")
    assert "gamma" in report_plots.axis_label("disturbance.amp_gamma")
    assert report_plots.axis_label("grid.unknown_thing") == "unknown_thing"


def test_cell_table_marginal_and_failure_definition():
    df = _fake({"K1": [1.0, 2.0], "K2": [1.0, 2.0], "phi": [0.0, 0.5]}, fail=0.3, nonfinite=2)
    full = C.cell_table(df)
    assert len(full) == 8
    marg = C.cell_table(df, by=["grid.K1", "grid.K2"])
    assert len(marg) == 4 and marg["n"].tolist() == [40] * 4
    assert marg["k"].sum() == full["k"].sum() == int((df["status"] != "ok").sum())
    assert full["n_nonfinite"].sum() == 2
    assert full["n_violated"].sum() == int((df["status"] == "violated").sum())


def test_worst_engagements_order():
    df = _fake({"K1": [1.0]}, samples=10, nonfinite=1)
    df.loc[df.index[1], "margin_min"] = -3.0
    w = C.worst_engagements(df, 3)
    assert (w["status"] != "nonfinite").all()        # numerical failures are listed apart
    assert w["margin_min"].iloc[0] == -3.0
    assert list(w["margin_min"]) == sorted(w["margin_min"])
    assert len(C.worst_engagements(df, 0)) == 0
    assert C.nonfinite_engagements(df, 3)["status"].tolist() == ["nonfinite"]


def test_convergence_time():
    t = np.linspace(0.0, 10.0, 101)
    eps = 5.0 * np.exp(-t)
    tr = pd.DataFrame(dict(t=t, eps=eps))
    tc = resimulate.convergence_time(tr, 5.0, 15.0, tol_frac=0.1)   # band 0.5 m
    assert tc == pytest.approx(t[np.argmax(eps <= 0.5)])
    assert resimulate.convergence_time(tr.assign(eps=2.0), 5.0, 15.0) == math.inf
    bounce = eps.copy()
    bounce[80] = 1.0                                           # leaves the band at t = 8
    assert resimulate.convergence_time(tr.assign(eps=bounce), 5.0, 15.0) == pytest.approx(8.1)
    assert resimulate.convergence_time(tr.assign(eps=0.0), 5.0, 15.0) == 0.0
    assert resimulate.convergence_time(tr.assign(eps=np.nan), 5.0, 15.0) == math.inf


def test_pin_study():
    raw = {"name": "x", "seed": 3, "samples": 100, "grid": {"K1": [1, 2], "K2": {"linspace": [1, 2, 3]}}}
    pinned = resimulate.pin_study(raw, {"grid.K1": 2.0, "grid.K2": 1.5}, samples=7, seed=9)
    assert pinned["grid"] == {"K1": [2.0], "K2": [1.5]}
    assert pinned["samples"] == 7 and pinned["seed"] == 9
    assert raw["samples"] == 100 and raw["grid"]["K1"] == [1, 2]      # not modified
    assert "grid" not in resimulate.pin_study({"seed": 1}, {}, samples=3, seed=2)


def test_doc_renders_markdown_and_html(tmp_path):
    doc = Doc("T <x>", FigureFiles(tmp_path / "figures"))
    doc.h(1, "Head")
    doc.p("some `code` and **bold** & <tag>")
    doc.ul(["a", "b"])
    doc.code("jaxguide rerun R --id 1 --out O")
    doc.table(pd.DataFrame(dict(a=[1, 2], b=[0.5, np.nan], c=[-np.inf, 1e-9])))
    fig = Figure(figsize=(2, 2))
    fig.subplots().plot([0, 1])
    doc.figure("f", "cap", fig)
    md, htm = doc.write(tmp_path)
    m, h = md.read_text(), htm.read_text()
    assert "![cap](figures/f.png)" in m and re.search(r"\| a +\| b +\| c +\|", m) and "−∞" in m
    assert "<code>code</code>" in h and "<b>bold</b>" in h and "&lt;tag&gt;" in h
    assert "T &lt;x&gt;" in h
    p = _Collect()
    p.feed(h)
    assert len(p.imgs) == 1 and p.imgs[0]["src"].startswith("data:image/png;base64,")


def test_reaching_time_estimate():
    df = pd.DataFrame(dict(r0=[23.5, 12.0, 10.0, 23.5], r_d=12.0, a=5.0, b=15.0, K1=0.011,
                           K2=[6.0, 6.0, 6.0, 3.0], delta_bound=3.15))
    t = reaching_time_estimate(df)
    alpha0 = (15.0**2 - 11.5**2) * 0.011 * 11.5**3           # ε(0) = 11.5 m > 0: c = b
    assert t[0] == pytest.approx(alpha0 / (6.0 - 3.15))
    assert t[1] == 0.0                                       # ε(0) = 0: on the surface
    assert t[2] == pytest.approx((25.0 - 4.0) * 0.011 * 8.0 / 2.85)   # ε(0) = −2: c = a
    assert t[3] == math.inf                                  # K2 < sup|Δ|: never
    assert np.isnan(reaching_time_estimate(pd.DataFrame(dict(K1=[1.0])))).all()


@pytest.mark.parametrize("n,cap", [(1200, 1024), (5, 1024), (1024, 1024), (3000, 8192), (100_000, 8192)])
def test_hold_out_chunks_are_balanced(n, cap):
    """As few chunks as the cap allows, of equal size (a multiple of LANES per device), so
    the padding is under one LANES block per device and chunk."""
    from jaxguide.sim.simulate import LANES   # the lane width the chunks are rounded to
    chunk = resimulate.balanced_chunk(n, cap)
    n_dev = len(jax.local_devices())
    n_chunks = -(-n // chunk)
    assert n_chunks == -(-n // cap) and chunk % (LANES * n_dev) == 0
    assert n_chunks * chunk - n < n_chunks * LANES * n_dev


MIXED_RANDOM_STUDY = """\
name = "mixed_random"
seed = 3
samples = 4
chunk = 16
[sim]
tf = 0.5
dt = 0.01
[base]
scenario = "MT"
[disturbance]
rand_amp = [0.0, 0.3, 0.3]
[grid]
"disturbance.rand_amp_scale" = [0.0, 1.0]
"""


def test_hold_out_runs_cells_of_different_simulator_settings_apart(tmp_path):
    """A grid axis that switches random inputs off in one cell gives its pinned study another
    SimConfig: the hold-out runs such cells as separate plans (each as if held out alone)
    instead of failing."""
    study = tmp_path / "mixed.toml"
    study.write_text(MIXED_RANDOM_STUDY)
    assert cli.main(["sweep", str(study), "--out", str(tmp_path / "run"), "--quiet"]) == 0
    run = load_run(tmp_path / "run")
    cells = [{c: float(run.df.loc[run.df["cell"] == k, c].iloc[0]) for c in run.axes} for k in (0, 1)]
    configs = [expand(load_study(resimulate.pin_study(run.study, c, 4, 9))).config for c in cells]
    assert [c.random_inputs for c in configs] == [False, True]
    together = resimulate.holdout_runs(run, cells, 4, seed=9)
    alone = [resimulate.holdout_runs(run, [c], 4, seed=9)[0] for c in cells]
    for a, b in zip(together, alone):
        assert len(a) == 4
        pd.testing.assert_frame_equal(a.reset_index(drop=True), b.reset_index(drop=True))


def test_failure_regions_and_tolerance_bounds_in_the_report(built):
    """Both sections are there; on this small run (36 engagements) each says why it has no
    numbers: too few failures to locate, and the bounds need n ≥ 59 (NaN, never a number)."""
    out, _ = built
    md = (out / "report.md").read_text()
    assert "Where failures happen" in md and "Tolerance bounds" in md
    js = json.loads((out / "summary.json").read_text())
    regions, tol = js["failure_regions"], pd.DataFrame(js["tolerance"])
    assert regions["rules"] == [] and ("too few failures" in regions["note"]
                                       or "no region" in regions["note"])
    assert set(tol["metric"]) >= {"eps_ss", "margin_min", "effort"}
    assert tol["bound"].isna().all() and (tol["note"] == "needs n ≥ 59").all()
    assert {"eps_ss_tol", "margin_tol", "effort_tol", "tol_note"} <= set(js["cells"][0])
