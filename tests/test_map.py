"""The adaptive safe-region map (`jaxguide map`): verdicts and their error, refinement,
the run directory (one compile, resume, chunk independence), the dense baseline, the report."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from jaxguide.analysis import safemap as sm
from jaxguide.analysis import safemap_run as smr
from jaxguide.model.metrics import failed
from jaxguide.sim.validation import InputError
from jaxguide.study.parse import load_study

TINY = """
name = "tiny_map"
seed = 3
samples = 4
sampler = "random"
chunk = 64
[sim]
tf = 1.0
dt = 0.01
[base]
scenario = "MT"
plant = "uncertain"
[target]
family = "random_accel"
body_amax = [0.0, 1.0, 1.0]
body_hold = 0.5
[grid]
K1 = [0.002, 0.011]
K2 = [1.0, 2.5, 6.0, 15.0, 40.0]
[dispersion]
r0 = {dist = "uniform", low = 10.0, high = 24.0}
psi0 = {dist = "uniform", low = -3.141592653589793, high = 3.141592653589793}
"""


def _axes(log2=True):
    return (sm.MapAxis("K1", 0.002, 0.011, False), sm.MapAxis("K2", 1.0, 40.0, log2))


# --------------------------------------------------------------------------- pure parts


def test_axis_scale_follows_the_study():
    st = load_study(Path(__file__).resolve().parents[1] / "studies" / "default.toml")
    by = {ax.source.name: ax.values for ax in st.axes}
    assert sm.axis_scale(by["K1"]) is False           # 0.002, 0.004, ... : even steps
    assert sm.axis_scale(by["K2"]) is True            # 1, 2.5, 6, 15, 40 : even ratios
    assert sm.axis_scale([1, 2, 3], {"logspace": [1, 3, 3]}) is True
    assert sm.axis_scale([1, 100], {"linspace": [1, 100, 2]}) is False
    assert sm.axis_scale([-1.0, 0.0, 1.0]) is False


def test_geometry_ids_and_centres():
    spec = sm.MapSpec(_axes(), 0.1, coarse=3, depth=2, per_look=5, looks=4)
    uids = [sm.cell_uid(spec, d, i, j) for d in range(3) for i in range(sm.side(spec, d))
            for j in range(sm.side(spec, d))]
    assert uids == list(range(len(uids)))             # unique and dense
    keys = [sm.block_key(spec, u, k) for u in uids for k in range(4)]
    assert len(set(keys)) == len(keys) and min(keys) >= sm.BLOCK_KEY0
    lo1, hi1, lo2, hi2 = sm.cell_bounds(spec, 0, 0, 0)
    x1, x2 = sm.cell_centre(spec, 0, 0, 0)
    assert x1 == pytest.approx((lo1 + hi1) / 2)       # linear axis: arithmetic centre
    assert x2 == pytest.approx(np.sqrt(lo2 * hi2))    # log axis: geometric centre
    assert sm.cell_bounds(spec, 2, 11, 11)[1] == pytest.approx(0.011)


def test_verdict_uses_the_clopper_pearson_limits():
    v = sm.verdict(0, 100, 0.05, 0.9)                 # one-sided 0.95: upper = 1 - 0.05^(1/100)
    assert v["method"] == "clopper-pearson"
    assert v["ci_hi"] == pytest.approx(1 - 0.05 ** (1 / 100))
    assert v["verdict"] == "safe"
    assert sm.verdict(30, 100, 0.05, 0.9)["verdict"] == "unsafe"
    assert sm.verdict(5, 100, 0.05, 0.9)["verdict"] == "undecided"
    assert sm.verdict(0, 0, 0.05, 0.9)["verdict"] == "undecided"
    assert np.isnan(sm.verdict(0, 0, 0.05, 0.9)["ci_hi"])  # no data: NaN, not 0


def _sequential_error(p, P, m, L, conf_two_sided, trials, rng):
    """How often the map's per-cell procedure (look every m, stop at the first decided
    verdict, at most L looks) ends with the wrong decided verdict, for true p."""
    table = {(k, n): sm.verdict(k, n, P, conf_two_sided)["verdict"]
             for n in range(m, L * m + 1, m) for k in range(n + 1)}
    k = np.cumsum(rng.binomial(m, p, size=(trials, L)), axis=1)
    wrong = "safe" if p >= P else "unsafe"
    errors = 0
    for row in k:
        for j in range(L):
            v = table[(int(row[j]), (j + 1) * m)]
            if v != "undecided":
                errors += v == wrong
                break
    return errors / trials


@pytest.mark.parametrize("p", [0.1, 0.08])
def test_bonferroni_over_looks_bounds_the_verdict_error(p):
    """At p = P (unsafe is right) and just below (safe is right) the map's verdict is wrong
    in at most α of the cells; the same looks at the uncorrected level are wrong more often
    than α (so this test can fail)."""
    P, m, L, alpha, trials = 0.1, 20, 8, 0.05, 4000
    spec = sm.MapSpec(_axes(), P, confidence=1 - alpha, per_look=m, looks=L)
    rng = np.random.default_rng(0)
    err = _sequential_error(p, P, m, L, sm.look_confidence(spec), trials, rng)
    naive = _sequential_error(p, P, m, L, sm.look_confidence(spec, looks=1), trials, rng)
    se = np.sqrt(alpha * (1 - alpha) / trials)
    assert err <= alpha + 3 * se
    if p == P:
        assert naive > alpha + 3 * se


def _fake_look(spec, pfun, rng):
    """Bernoulli failures with probability pfun(K1, K2) at the cell centre."""
    def look(wanted):
        out = {}
        for c in wanted:
            n = spec.per_look * (spec.looks if spec.dense else 1)
            out[c.uid] = (rng.binomial(n, pfun(*sm.cell_centre(spec, c.depth, c.i, c.j))), n)
        return out
    return look


def _step(k1, k2):                                    # failure region: low K2
    return 0.6 if k2 < 4.0 else 0.0


def test_refinement_follows_the_boundary_and_beats_the_dense_grid():
    spec = sm.MapSpec(_axes(), 0.1, coarse=4, depth=2, per_look=50, looks=4)
    cells, info = sm.refine(spec, _fake_look(spec, _step, np.random.default_rng(1)))
    dense_spec = dataclasses.replace(spec, dense=True)
    dcells, dinfo = sm.refine(dense_spec, _fake_look(dense_spec, _step, np.random.default_rng(2)))
    assert info["stop"] == "resolution"
    frame, dframe = sm.cell_frame(spec, cells), sm.cell_frame(dense_spec, dcells)
    assert set(frame["depth"]) == {0, 1, 2}           # refined near K2 = 4 only
    fine = frame[frame["depth"] == 2]
    assert (fine["lo_2"] >= 2.5).all() and (fine["hi_2"] <= 6.4).all()
    c = sm.compare(spec, frame, dframe, info["engagements"], dinfo["engagements"])
    assert c["contradictions"] == 0 and c["differ"] == 0
    assert c["engagements_fraction"] < 0.5
    assert c["counts_map"]["unsafe"] > 0 and c["counts_map"]["safe"] > 0


def test_disagreeing_neighbours_are_split():
    spec = sm.MapSpec(_axes(), 0.1, coarse=2, depth=1, per_look=50, looks=2)
    cells = sm.initial_cells(spec)
    for c, k in zip(cells, (0, 0, 40, 0)):            # cell (1, 0) unsafe, the others safe
        c.add_look(k, 50, spec)
    assert {c.verdict for c in cells} == {"safe", "unsafe"}
    assert sm.disagreeing(spec, cells) == {0, 2, 3}  # (0,1) touches (1,0) only at a corner
    out, wanted = sm.plan_round(spec, cells)
    assert len(out) == 3 * 4 + 1 and len(wanted) == 12


def test_budget_is_respected():
    spec = sm.MapSpec(_axes(), 0.1, coarse=4, depth=2, per_look=50, looks=4, budget=2000)
    cells, info = sm.refine(spec, _fake_look(spec, _step, np.random.default_rng(1)))
    assert info["stop"] == "budget" and 1500 < info["engagements"] <= 2000


@pytest.mark.parametrize("dense", [False, True])
def test_the_size_limit_is_the_most_a_map_can_run(dense):
    """sizes.map_engagements (what the command line refuses by) is reached, not exceeded, by
    a map whose every cell stays undecided (p = P: half the engagements fail)."""
    from jaxguide.analysis.sizes import map_engagements

    spec = sm.MapSpec(_axes(), 0.5, coarse=3, depth=2, per_look=4, looks=3, dense=dense)

    def undecided(wanted):
        n = spec.per_look * (spec.looks if dense else 1)
        return {c.uid: (n // 2, n) for c in wanted}

    rounds = []
    cells, info = sm.refine(spec, undecided, lambda r, n: rounds.append(n))
    first, most = map_engagements(3, 2, 4, 3, dense)
    assert rounds[0] == first and info["engagements"] == most
    assert {c.verdict for c in cells} == {"undecided"}


# --------------------------------------------------------------------------- on the simulator


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    base = tmp_path_factory.mktemp("map")
    path = base / "tiny.toml"
    path.write_text(TINY)
    study = load_study(path)
    spec = smr.map_spec(study, ("K1", "K2"), 0.2, coarse=2, depth=1, per_look=8, looks=2)
    info = smr.run_map(study, spec, base / "map", chunk=16, devices=1)
    return base, study, spec, info


def test_map_run_directory(tiny):
    base, study, spec, info = tiny
    d = base / "map"
    res = pd.read_parquet(d / "results.parquet")
    cells = pd.read_parquet(d / "cells.parquet")
    meta = json.loads((d / "meta.json").read_text())
    assert info["compiles"] == 1                       # one compile for every level
    assert len(res) == info["engagements"] == meta["n_engagements"]
    assert np.array_equal(res["id"], np.arange(len(res)))   # a run directory's ids
    assert meta["kind"] == "map" and meta["grid_columns"] == ["grid.K1", "grid.K2"]
    assert (d / "map.png").stat().st_size > 0
    assert list(cells.columns[:2]) == ["K1", "K2"] and set(sm.CELL_COLUMNS) <= set(cells.columns)
    # every engagement runs at its cell's centre; counts and verdicts follow from the rows
    k = pd.Series(failed(res), index=res.index).groupby(res["cell"]).sum()
    for r in cells[cells["n"] > 0].itertuples():
        rows = res[res["cell"] == r.cell]
        assert len(rows) == r.n and int(k[r.cell]) == r.k
        assert np.allclose(rows["grid.K1"], r.K1) and np.allclose(rows["K1"], r.K1)
        assert r.verdict == sm.verdict(r.k, r.n, 0.2, sm.look_confidence(spec))["verdict"]


def test_map_is_chunk_independent_and_resumes(tiny):
    base, study, spec, info = tiny
    other = smr.run_map(study, spec, base / "map_c40", chunk=40, devices=1)
    a = pd.read_parquet(base / "map" / "cells.parquet")
    b = pd.read_parquet(base / "map_c40" / "cells.parquet")
    pd.testing.assert_frame_equal(a, b)
    assert other["engagements"] == info["engagements"]
    # a killed run: the last chunks and the outputs gone; resume computes only those
    shutil.copytree(base / "map", base / "map_killed")
    d = base / "map_killed"
    chunk_files = sorted((d / "chunks").glob("chunk_*.parquet"))
    for f in chunk_files[-3:] + [d / "results.parquet", d / "cells.parquet", d / "map.json"]:
        f.unlink()
    (d / "chunks" / ".chunk_000000.parquet.tmp-999999").write_bytes(b"half")
    with pytest.raises(InputError, match="--resume"):
        smr.run_map(study, spec, d, chunk=16, devices=1)
    again = smr.run_map(study, spec, d, chunk=16, devices=1, resume=True)
    assert 0 < again["computed"] < again["engagements"]
    assert (d / "results.parquet").read_bytes() == (base / "map" / "results.parquet").read_bytes()
    pd.testing.assert_frame_equal(pd.read_parquet(d / "cells.parquet"), a)
    with pytest.raises(InputError, match="different study or map"):
        smr.run_map(study, dataclasses.replace(spec, target_p=0.3), d, chunk=16, resume=True)


def test_dense_baseline_shares_draws_and_compares(tiny):
    base, study, spec, info = tiny
    dense = dataclasses.replace(spec, dense=True)
    dinfo = smr.run_map(study, dense, base / "dense", chunk=16, devices=1)
    assert dinfo["engagements"] == spec.resolution ** 2 * spec.looks * spec.per_look
    key = ["cell", "sample"]
    m = pd.read_parquet(base / "map" / "results.parquet").set_index(key).sort_index()
    dd = pd.read_parquet(base / "dense" / "results.parquet").set_index(key).sort_index()
    common = m.index.intersection(dd.index)
    assert len(common) > 0                            # final-depth cells: the same inputs
    cols = ["grid.K1", "grid.K2", "r0", "psi0"]
    pd.testing.assert_frame_equal(m.loc[common, cols], dd.loc[common, cols])
    c = smr.compare_dirs(base / "map", base / "dense")
    assert c["cells"] == spec.resolution ** 2 and 0 <= c["differ"] <= c["cells"]
    assert c["engagements_fraction"] == info["engagements"] / dinfo["engagements"]
    with pytest.raises(InputError, match="--compare"):
        smr.compare_dirs(base / "map", base / "map")


def test_map_bad_inputs(tiny):
    base, study, spec, info = tiny
    with pytest.raises(InputError, match="--axes: 'K3'"):
        smr.map_spec(study, ("K1", "K3"), 0.1)
    with pytest.raises(InputError, match="--target-p"):
        smr.map_spec(study, ("K1", "K2"), 1.5)
    with pytest.raises(InputError, match="--confidence"):
        smr.map_spec(study, ("K1", "K2"), 0.1, confidence=0.4)
    with pytest.raises(InputError, match="--budget"):
        smr.map_spec(study, ("K1", "K2"), 0.1, per_look=8, budget=7)
    with pytest.raises(InputError, match="--axes: need two different"):
        smr.map_spec(study, ("K1", "K1"), 0.1)


def test_cli_map_bad_axes_exit_2(tmp_path, capsys):
    from jaxguide.cli import main

    p = tmp_path / "s.toml"
    p.write_text(TINY)
    rc = main(["map", str(p), "--axes", "K1", "--target-p", "0.1", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "--axes" in err and len(err.splitlines()) == 1


def test_report_has_a_map_section(tiny):
    from jaxguide.analysis.report import build_report

    base, study, spec, info = tiny
    out = base / "report"
    res = build_report(base / "map", out=out, worst=0, rerun=False, sensitivities=False,
                       progress=None)
    md = (out / "report.md").read_text()
    assert "Safe-region map" in md and "Bonferroni" in md
    assert res["map"]["verdicts"] == info["verdicts"]
    assert "expected number of wrongly decided cells" in md and "Family-wise" in md
    cells = pd.read_parquet(base / "map" / "cells.parquet")
    assert res["map"]["map_error"]["holm_safe"] == int(cells["safe_family_wise"].sum())


def test_rerun_by_id_reproduces_a_map_row(tiny, tmp_path):
    from jaxguide.analysis.rerun import rerun_sweep_engagement

    base, study, spec, info = tiny
    doc = rerun_sweep_engagement(base / "map", info["engagements"] - 1, tmp_path / "e",
                                 figures=False)
    assert doc["comparison"]["equal"] == "bitwise"



def test_holm_over_cells_controls_the_map_wide_error_and_per_cell_verdicts_do_not():
    """Every one of 256 cells has p = P, so any cell called safe is wrong: the per-cell
    verdicts (error ≤ α each) call some cell safe in most maps, Holm over the possible
    cells in at most α of them; map_error states the expected number of wrong cells."""
    P, alpha, trials, n = 0.05, 0.05, 400, 400
    spec = sm.MapSpec(_axes(), P, confidence=1 - alpha, coarse=16, depth=0, per_look=n, looks=4)
    assert sm.possible_cells(spec) == 256
    rng = np.random.default_rng(5)
    any_cell, any_holm = 0, 0
    for _ in range(trials):
        k = rng.binomial(n, P, size=256)
        frame = pd.DataFrame(dict(k=k, n=n, verdict=[
            sm.verdict(int(x), n, P, sm.look_confidence(spec))["verdict"] for x in k]))
        any_cell += (frame["verdict"] == "safe").any()
        any_holm += sm.holm_safe(spec, frame).any()
    se = np.sqrt(alpha * (1 - alpha) / trials)
    assert any_holm / trials <= alpha + 3 * se
    assert any_cell / trials > 0.5
    e = sm.map_error(spec, frame)
    assert e["expected_wrong_max"] == pytest.approx(alpha * e["decided"])
    assert e["holm_hypotheses"] == 256


def test_holm_calls_clearly_safe_cells_safe():
    spec = sm.MapSpec(_axes(), 0.1, coarse=2, depth=1, per_look=100, looks=2)
    frame = pd.DataFrame(dict(k=[0, 0, 30, 0], n=[200, 200, 200, 0]))
    assert sm.possible_cells(spec) == 4 + 16
    assert sm.holm_safe(spec, frame).tolist() == [True, True, False, False]


def test_map_log_axis_has_readable_ticks():
    """A log axis over 1–40 gets ticks 1, 2, 5, 10, 20 as plain numbers (not 10⁰, 10¹ alone)."""
    from jaxguide.analysis import safemap_plot

    spec = sm.MapSpec((sm.MapAxis("K1", 0.002, 0.011, False), sm.MapAxis("K2", 1.0, 40.0, True)),
                      0.1, coarse=2, depth=0, per_look=10, looks=1)
    cells = sm.initial_cells(spec)
    for c in cells:
        c.add_look(0, 10, spec)
    fig = safemap_plot.map_figure(spec, sm.cell_frame(spec, cells), 40)
    from matplotlib.backends.backend_agg import FigureCanvasAgg   # test only: a renderer

    ax = fig.axes[0]
    FigureCanvasAgg(fig).draw()
    labels = [t.get_text() for t in ax.get_yticklabels() if t.get_text()]
    assert {"1", "2", "5", "10", "20"} <= set(labels), labels
