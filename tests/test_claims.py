"""Claims that decide (issue 24): every sentence the tool prints is true, stated once, and
decides something.

Synthetic run tables (no simulation) pin the decisions: a cell that fails its hold-out or
does not settle is not recommended; the summary names gains, not cell numbers, and the
next command when the bound misses the target; the worst engagement is the worst
*violation* by margin with non-finite rows apart; the sweep's closing lines and the report
state the same worst engagement and the same steady-state fractions on one denominator.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from jaxguide.analysis import cells as C
from jaxguide.analysis import report_summary as RS
from jaxguide.analysis.report_summary import compute_summary
from jaxguide.study.rundir import Run


def _run(fail_cells=(), samples=50, cells=4, t_inf_cells=(), seed=0, nonfinite=()):
    """A synthetic K1 × K2 run: cells 0..cells-1; ``fail_cells`` have one violation each,
    ``t_inf_cells`` leave every engagement unsettled, ``nonfinite``: ids that blew up."""
    rng = np.random.default_rng(seed)
    n = samples * cells
    cell = np.repeat(np.arange(cells), samples)
    fail = np.zeros(n, bool)
    for c in fail_cells:
        fail[c * samples] = True
    nonf = np.isin(np.arange(n), list(nonfinite))
    t_settle = np.where(np.isin(cell, list(t_inf_cells)), np.inf, 5.0 + rng.random(n))
    df = pd.DataFrame({"id": np.arange(n), "cell": cell, "sample": np.tile(np.arange(samples), cells),
                       "grid.K1": 0.002 * (1 + cell % 2), "grid.K2": 10.0 * (1 + cell // 2),
                       "violated": fail | nonf, "nonfinite": nonf,
                       "status": np.where(nonf, "nonfinite", np.where(fail, "violated", "ok")),
                       "margin_min": np.where(fail, -1.0 - rng.random(n), 1.0 + rng.random(n)),
                       "eps_ss": rng.random(n), "effort": 100.0 + cell + rng.random(n),
                       "t_settle": t_settle,
                       "ss_bound_holds": np.ones(n, bool),
                       "ss_bound_corrected_holds": np.ones(n, bool)})
    df.loc[nonf, "margin_min"] = -5.4e4      # a frozen metric of a blow-up
    study = {"name": "syn", "sampler": "random", "samples": samples, "seed": 3}
    return Run(Path("/tmp/syn"), study, {"sampler": "random"}, df, ["grid.K1", "grid.K2"])


def _summary(run, **kw):
    return compute_summary(run, worst=kw.pop("worst", 0), rerun=False, sensitivities=False, **kw)


# ------------------------------------------------------------------ the recommendation decides

def test_a_cell_that_does_not_settle_is_not_recommended():
    s = _summary(_run(t_inf_cells=(0,)))
    cells = s.cells.set_index("cell")
    assert math.isinf(cells.loc[0, "t_conv_p90"]) and cells.loc[0, "k"] == 0
    assert 0 not in s.recommendation.recommended_cells
    assert s.recommendation.recommended_cells          # the others still qualify
    none = _summary(_run(t_inf_cells=(0, 1, 2, 3)))
    assert none.recommendation.recommended_cells == []
    assert "unsettled" in none.recommendation.rule


def _holdout(table):
    return RS.Holdout(seed=7, samples=int(table["n"].iloc[0]), table=table)


def test_a_cell_that_fails_its_holdout_is_not_recommended():
    run = _run()
    s = _summary(run)
    before = s.recommendation.recommended_cells
    assert len(before) >= 2
    bad, good = before[0], before[1]
    hold = _holdout(pd.DataFrame(dict(cell=[bad, good], n=[400, 400], k=[2, 0],
                                      upper=[0.018, 0.0075])))
    rec = RS.holdout_decides(s.recommendation, hold, None)
    assert bad not in rec.recommended_cells and good in rec.recommended_cells
    assert "failed their hold-out" in rec.holdout_note and "K1 = " in rec.holdout_note
    row = rec.table.set_index("cell").loc[bad]
    assert row["holdout k"] == 2 and not row["recommended"]


def test_recommended_cells_without_a_holdout_are_counted():
    s = _summary(_run())
    cells = s.recommendation.recommended_cells
    hold = _holdout(pd.DataFrame(dict(cell=cells[:1], n=[400], k=[0], upper=[0.0075])))
    rec = RS.holdout_decides(s.recommendation, hold, 1)
    assert f"{len(cells) - 1} of the {len(cells)} recommended cells had no hold-out" in rec.holdout_note


def test_every_recommended_cell_gets_its_holdout_by_default(monkeypatch):
    asked = []

    def fake_runs(run, values, n, seed, progress=None):
        asked.append((len(values), seed))
        return [run.df.iloc[:n].assign(violated=False, nonfinite=False) for _ in values]

    monkeypatch.setattr(RS.rs, "holdout_runs", fake_runs)
    s = _summary(_run(), holdout=20)
    assert asked[0][0] == len(s.recommendation.recommended_cells) >= 2
    assert s.holdout.table["cell"].tolist() == s.recommendation.recommended_cells
    # the hold-out seed is hashed, never a seed a sweep would take (seed + 1)
    assert asked[0][1] == RS.rs.holdout_seed(3) and asked[0][1] not in (3, 4)


def test_summary_gives_gains_and_the_next_command():
    from jaxguide.analysis.document import Doc
    from jaxguide.analysis.report_render import _verdict
    s = _summary(_run(), target_p=1e-3)     # 50 samples: the bound cannot reach 1e-3
    rec = s.recommendation
    top = rec.recommended_cells[0]
    assert rec.bound > 1e-3
    assert rec.next_command.startswith("jaxguide certify /tmp/syn/study.toml --cell "
                                       f"{top} --target-p 0.001 --out ")
    doc = Doc("t", None)
    _verdict(doc, s)
    assert "4 grid cell(s) over `grid.K1`, `grid.K2`, 50 per cell." in doc.verdict[0]
    item = next(i for i in doc.verdict if i.startswith("**Recommended gains**"))
    g = rec.gains(top)
    assert f"K1 = {g['K1']:g}, K2 = {g['K2']:g} (cell {top})" in item
    assert "certify it with the command below" in item
    assert doc.verdict_code[0] == rec.next_command
    reached = _summary(_run(), target_p=0.5)
    assert reached.recommendation.next_command is None


def test_cli_closing_line_names_gains():
    from jaxguide.cli.report import closing_lines
    s = _summary(_run()).as_dict()
    s["files"] = {"html": "r.html"}
    text = closing_lines(s, "95%")
    assert "recommended gains: K1 = " in text and "recommended cells" not in text
    assert "next: jaxguide certify" in text
    assert text.splitlines()[-1] == "r.html"          # the last line is the report's path


# ------------------------------------------------------------------ one computation per claim

def test_worst_engagement_is_the_worst_violation_and_blowups_are_apart():
    from jaxguide.analysis.document import Doc
    from jaxguide.analysis.report_render import _verdict
    from jaxguide.study.runner import summarize

    run = _run(fail_cells=(1, 2), nonfinite=(7,))
    run.df["K1"], run.df["a"], run.df["b"] = 0.02, 5.0, 15.0      # 0.45 K1 b^4 dt > 2.785
    run.meta["dt"] = 0.01
    s = _summary(run, worst=3)
    first, nonf = s.worst.groups
    viol = run.df[(run.df["status"] == "violated")]
    worst = viol.loc[viol["margin_min"].idxmin()]
    assert first.records[0]["id"] == int(worst["id"]) == summarize(run.df)["worst_margin_id"]
    assert all(r["status"] != "nonfinite" for r in first.records)
    assert [r["id"] for r in nonf.records] == [7]
    assert "stability edge" in nonf.records[0]["cause"] and "cause" in nonf.table
    left = run.df.loc[7].copy()
    left["t_violation"] = 0.46          # it violated first: the barrier law is singular outside
    assert "left the safe set at t = 0.46 s" in RS.nonfinite_cause(run, left)
    doc = Doc("t", None)
    _verdict(doc, s)
    box = " ".join(doc.verdict)
    assert f"id {int(worst['id'])} (cell" in box and "worst violation" in box
    assert "**Numerical failures**: 1 of 200" in box and "id 7" in box


def test_steady_state_pair_shares_its_denominator():
    from jaxguide.analysis.report_render import _ss_item
    from jaxguide.study.runner import summarize

    run = _run()
    df = run.df
    df["ss_bound_printed"] = 0.5
    df["ss_bound_corrected"] = np.where(df["cell"] < 2, 0.6, np.nan)   # defined in half
    df["ss_bound_holds"] = df["eps_ss"] <= 0.5
    df["ss_bound_corrected_holds"] = df["eps_ss"] <= 0.6
    s = _summary(run)
    text = _ss_item(s)
    both = df[df["cell"] < 2]
    assert (f"of the {len(both)} finite engagements where both bounds are defined, the printed "
            f"bound holds in {both['ss_bound_holds'].mean():.1%} and the corrected bound in "
            f"{both['ss_bound_corrected_holds'].mean():.1%}") in text
    assert f"alone holds in {df['ss_bound_holds'].mean():.1%} of the {len(df)}" in text
    sweep = summarize(df)
    assert sweep["ss_printed_holds_both"] == s.ss["fractions"]["printed_holds_both"]


def test_one_name_for_the_k2_condition():
    import warnings

    from jaxguide.model import theory
    from jaxguide.sim.validation import GuaranteeWarning, _warn_guarantees
    from jaxguide.study.parse import load_study
    from jaxguide.study.table import expand, params_from_table

    plan = expand(load_study({"name": "k2", "seed": 1, "samples": 1, "sim": {"tf": 1.0},
                              "base": {"scenario": "MT", "plant": "uncertain", "K2": 1.0}}))
    params = params_from_table(plan.table, host=True)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        _warn_guarantees(params)
    msg = str(next(x.message for x in w if issubclass(x.category, GuaranteeWarning)))
    assert theory.K2_CONDITION in msg
    assert f"{float(np.max(theory.k2_threshold(params))):.3g} m/s^2" in msg


# ------------------------------------------------------------------ a re-runnable main job

def test_sweep_refuses_a_finished_out_before_jax_and_names_the_commands(tmp_path):
    """The README one-liner run a second time: the sweep's refusal of an --out holding a sweep
    comes before JAX is imported (no K2 warning, no compile) and prints the commands to use;
    a foreign non-empty directory is refused there too."""
    import subprocess
    import sys

    from test_cli_errors import PROBE   # tests/ is on sys.path (pytest prepends it)

    study = Path(__file__).resolve().parents[1] / "studies" / "default.toml"
    out = tmp_path / "run"
    out.mkdir()
    (out / "meta.json").write_text("{}")
    r = subprocess.run([sys.executable, "-c", PROBE, "sweep", str(study), "--out", str(out)],
                       capture_output=True, text=True, timeout=60)
    assert r.stdout.split() == ["nojax", "2"], (r.stdout, r.stderr)
    line, = r.stderr.strip().splitlines()
    assert "already holds a sweep" in line and "K2" not in line
    assert f"jaxguide sweep {study} --out {out} --resume" in line
    assert f"jaxguide report {out}" in line
    (out / "meta.json").unlink()
    (out / "other.txt").write_text("x")
    r = subprocess.run([sys.executable, "-c", PROBE, "sweep", str(study), "--out", str(out)],
                       capture_output=True, text=True, timeout=60)
    assert r.stdout.split() == ["nojax", "2"] and "not a sweep directory" in r.stderr


# ------------------------------------------------------------------ sections that mean something

def test_gain_sensitivities_use_the_engagements_own_key():
    """The derivatives' rollout draws the engagement's random inputs (its own key): its metrics
    equal the simulator's on that key, and differ from key 0's."""
    import jax

    from jaxguide.analysis.worst_case import rollout
    from jaxguide.sim import simulate as integrate
    from jaxguide.sim.draws import engagement_keys, key_words
    from jaxguide.study.parse import load_study
    from jaxguide.study.table import expand, params_from_table

    plan = expand(load_study({
        "name": "key", "seed": 4, "samples": 3, "sim": {"tf": 4.0, "dt": 0.01},
        "base": {"scenario": "MT", "plant": "uncertain", "phi": 0.5},
        "target": {"family": "random_accel", "body_amax": [0.0, 3.0, 3.0], "body_hold": 0.5}}))
    row = plan.table.iloc[[2]]
    params = jax.tree_util.tree_map(lambda x: x[0], params_from_table(row))
    key = engagement_keys(4, row["id"].to_numpy())[0]
    want, _ = integrate.simulate(key, params, plan.config)
    _, own = rollout(params, plan.config, checkpoint=False, words=key_words(key))
    _, key0 = rollout(params, plan.config, checkpoint=False)
    assert float(own["effort"]) == pytest.approx(float(want["effort"]), rel=1e-6)
    assert float(own["eps_final"]) == pytest.approx(float(want["eps_final"]), rel=1e-5, abs=1e-6)
    assert float(key0["effort"]) != pytest.approx(float(want["effort"]), rel=1e-6)


# ------------------------------------------------------------------ progress that estimates

def test_report_phases_show_percentage_and_eta():
    import io

    from jaxguide.analysis.report import PhaseBars

    buf = io.StringIO()
    bars = PhaseBars(buf)
    bars("report: hold-out, 400 fresh samples (seed 1) for 8 recommended cell(s)")
    bars.update(800, 3200)
    bars.update(1600, 3200)
    bars.done("report: done")
    text = buf.getvalue()
    assert "50%" in text and "1600/3200" in text and "<" in text   # elapsed<remaining (ETA)


# ------------------------------------------------------------------ figures

def test_pareto_labels_do_not_overlap_at_25_cells():
    """The main job's 25 cells, most of them on the Pareto front near each other: no two
    labels overlap (the greedy placement never accepts an overlapping box)."""
    from matplotlib.text import Annotation

    from jaxguide.analysis import report_plots

    rng = np.random.default_rng(2)
    i = np.arange(14)      # 14 Pareto cells in a small cluster, a few pixels apart (not merged)
    cells = pd.DataFrame(dict(cell=np.arange(25),
                              upper=np.r_[0.01 + 0.0015 * (i % 4), 0.1 + rng.random(11) * 0.1],
                              margin_worst=np.r_[4.0 + 0.06 * (i // 4), rng.random(11) * 4]))
    fig = report_plots.plot_pareto(cells, "upper", "margin_worst", mask=np.arange(25) < 14,
                                   x_label="upper", y_label="margin")
    ax = fig.axes[0]
    renderer = fig.canvas.get_renderer()
    boxes = [a.get_window_extent(renderer) for a in ax.texts if isinstance(a, Annotation)]
    assert len(boxes) >= 2
    assert not any(b.overlaps(o) for i, b in enumerate(boxes) for o in boxes[i + 1:])


# ------------------------------------------------------------------ documentation that cannot drift

def test_readme_main_job_numbers_are_the_rendering_of_their_json():
    """The README's main-job numbers live in benchmarks/results/main_job_numbers.json, written
    by `python -m benchmarks.main_job_numbers` with the command, machine and load of every
    timing; the README block is its rendering (edit the JSON's source, not the README)."""
    import json

    from benchmarks import main_job_numbers as mj

    d = json.loads(mj.RESULTS.read_text())
    readme = mj.README.read_text()
    block = mj.BEGIN + readme.split(mj.BEGIN, 1)[1].split(mj.END, 1)[0] + mj.END
    assert block == mj.readme_block(d)
    assert d["command"].startswith("jaxguide sweep studies/default.toml") and d["machine"]
    assert {"sweep_cold", "report_cold", "sweep_warm", "report_warm", "sweep_again"} == set(d["timings_s"])
    assert all(len(v) == 2 for v in d["timings_s"].values())       # (seconds, load)
    # the recommendation's rule holds in the numbers: no recommended cell failed its hold-out
    assert all(g["holdout"] is None or g["holdout"][0] == 0 for g in d["numbers"]["recommended"])
