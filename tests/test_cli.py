"""End-to-end tests of jaxguide simulate / reproduce, the CLI's shape, and the figure functions.

In-process runs go through jaxguide.cli.main; the console script is run in
subprocesses for --x64 (process-global), for the no-traceback check of a bad
input and for the import-free --help.  Short simulated times keep the file
under about 60 s.
"""

from __future__ import annotations

import ast
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from jaxguide import cli
from jaxguide.sim import simulate as integrate
from jaxguide.analysis import plots
from jaxguide.analysis import rerun
from jaxguide.model import scenarios
from jaxguide.sim import trajectory
from jaxguide.analysis.rerun import ENGAGEMENT_FILES as FILES
from jaxguide.model.metrics import METRIC_NAMES
from jaxguide.model.params import SimConfig

REQUIRED_COLUMNS = ("t", "eps", "r", "V_P", "a_r", "a_gamma", "a_chi", "v_err", "x_P", "y_P",
                    "z_P", "x_T", "y_T", "z_T", "theta", "psi", "gamma_P", "chi_P", "r_dot", "U",
                    "z", "J")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _console_script() -> str:
    exe = Path(sys.executable).with_name("jaxguide")
    if exe.exists():
        return str(exe)
    found = shutil.which("jaxguide")
    if found is None:
        pytest.skip("jaxguide console script not installed")
    return found


def _assert_png(path: Path) -> None:
    assert path.is_file(), path
    data = path.read_bytes()
    assert len(data) > 1000 and data.startswith(PNG_MAGIC), path


# ---------------------------------------------------------------- simulate (in process)

@pytest.fixture(scope="module")
def mt_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("mt") / "run"
    rc = cli.main(["simulate", "--scenario", "MT", "--plant", "uncertain", "--tf", "10",
                   "--out", str(out)])
    assert rc == 0
    return out


def test_simulate_writes_all_files(mt_run):
    for name in FILES:
        assert (mt_run / name).is_file(), name
    for name in ("trajectory_3d.png", "errors.png", "controls.png"):
        _assert_png(mt_run / name)


def test_simulate_metrics_json(mt_run):
    m = json.loads((mt_run / "metrics.json").read_text())
    assert list(m)[:len(METRIC_NAMES)] == list(METRIC_NAMES)
    assert isinstance(m["violated"], bool) and isinstance(m["nonfinite"], bool)
    assert m["violated"] is False and m["nonfinite"] is False
    assert m["t_violation"] is None  # NaN → JSON null
    for name in METRIC_NAMES:
        if name not in ("violated", "nonfinite", "t_violation"):
            assert isinstance(m[name], float) and math.isfinite(m[name]), name
    assert (m["scenario"], m["plant"], m["law"]) == ("MT", "uncertain", "corrected")
    assert m["dt"] == 0.01 and m["tf"] == pytest.approx(10.0) and m["n_steps"] == 1000
    assert m["amax"] is None and m["phi"] == 0.0 and m["guidance_period_steps"] == 1
    assert m["dtype"] in ("float32", "float64") and m["wall_s"] > 0
    assert m["rows"] == 1001 and m["save_stride"] == 1


def test_simulate_parquet(mt_run):
    df = pd.read_parquet(mt_run / "trajectory.parquet")
    assert set(REQUIRED_COLUMNS) <= set(df.columns)
    assert len(df) == 1001
    assert df["t"].iloc[0] == 0.0 and df["t"].iloc[-1] == pytest.approx(10.0)
    np.testing.assert_allclose(df["eps"], df["r"] - 12.0, atol=1e-5)  # MT: r_d = 12 m
    np.testing.assert_allclose(df["v_err"], df["V_P"] - 8.0, atol=1e-5)  # MT: V_d = 8 m/s
    r = np.hypot.reduce([df.x_T - df.x_P, df.y_T - df.y_P, df.z_T - df.z_P])
    np.testing.assert_allclose(df["r"], r, rtol=1e-5)
    # Stride 1 records every step, so the streaming extremes are the table's.
    m = json.loads((mt_run / "metrics.json").read_text())
    assert m["eps_max"] == pytest.approx(df["eps"].max(), abs=1e-4)
    assert m["eps_min"] == pytest.approx(df["eps"].min(), abs=1e-4)
    assert m["a_chi_peak"] == pytest.approx(df["a_chi"].abs().max(), rel=1e-5)


def test_simulate_prints_summary(tmp_path, capsys):
    rc = cli.main(["simulate", "--scenario", "st", "--tf", "10", "--guidance-dt", "0.05",
                   "--phi", "0.5", "--amax", "100", "--out", str(tmp_path)])
    assert rc == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert line.startswith("ST P-Kinematic corrected:") and str(tmp_path) in line
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["guidance_period_steps"] == 5 and m["phi"] == 0.5 and m["amax"] == 100.0
    # Lateral norm limit: each channel peak is at most a_lat_max.
    assert max(m["a_gamma_peak"], m["a_chi_peak"]) <= 100.0 * (1 + 1e-5)


# ---------------------------------------------------------------- reproduce (in process)

def test_reproduce_both_laws(tmp_path, capsys):
    size = getattr(integrate.simulate_jit, "_cache_size", None)
    before = size() if size else None
    rc = cli.main(["reproduce", "--tf", "5", "--out", str(tmp_path)])
    assert rc == 0
    if before is not None:
        assert size() - before <= 4  # per law: the metrics-only program and the trajectory recorder
    csv = pd.read_csv(tmp_path / "summary.csv")
    assert len(csv) == 12
    assert list(csv.columns[:3]) == ["law", "scenario", "plant"]
    assert set(METRIC_NAMES) <= set(csv.columns)
    assert set(zip(csv.law, csv.scenario, csv.plant)) == {
        (law, s, p) for law in ("corrected", "as_printed") for s in scenarios.SCENARIOS
        for p in ("kinematic", "uncertain")}
    md = (tmp_path / "summary.md").read_text()
    table = [ln for ln in md.splitlines() if ln.startswith("| ")]
    assert len(table) == 1 + 12  # header + rows
    for law in ("corrected", "as_printed"):
        for s in scenarios.SCENARIOS:
            for p in ("kinematic", "uncertain"):
                d = tmp_path / law / f"{s}_{p}"
                for name in FILES:
                    assert (d / name).is_file(), d / name
                m = json.loads((d / "metrics.json").read_text())
                assert (m["law"], m["scenario"], m["plant"]) == (law, s, p)
    assert capsys.readouterr().out.count("\n") >= 13


# ---------------------------------------------------------------- bad input

BAD = [
    (["simulate", "--scenario", "XX"], "--scenario"),
    (["simulate", "--scenario", "ST", "--plant", "rigid"], "--plant"),
    (["simulate", "--scenario", "ST", "--law", "printed"], "--law"),
    (["simulate", "--scenario", "ST", "--integrator", "rk45"], "--integrator"),
    (["simulate", "--scenario", "ST", "--dt", "0"], "--dt"),
    (["simulate", "--scenario", "ST", "--dt", "-0.01"], "--dt"),
    (["simulate", "--scenario", "ST", "--dt", "nan"], "--dt"),
    (["simulate", "--scenario", "ST", "--tf", "0"], "--tf"),
    (["simulate", "--scenario", "ST", "--tf", "-5"], "--tf"),
    (["simulate", "--scenario", "ST", "--tf", "0.001"], "--tf"),
    (["simulate", "--scenario", "ST", "--amax", "0"], "--amax"),
    (["simulate", "--scenario", "ST", "--amax", "-3"], "--amax"),
    (["simulate", "--scenario", "ST", "--phi", "-0.1"], "--phi"),
    (["simulate", "--scenario", "ST", "--phi", "inf"], "--phi"),
    (["simulate", "--scenario", "ST", "--guidance-dt", "0.015"], "--guidance-dt"),
    (["simulate", "--scenario", "ST", "--guidance-dt", "-0.05"], "--guidance-dt"),
    (["reproduce", "--law", "neither"], "--law"),
    (["reproduce", "--dt", "0"], "--dt"),
    (["reproduce", "--tf", "-1"], "--tf"),
]


@pytest.mark.parametrize("argv,field", BAD, ids=[" ".join(a[1:]) for a, _ in BAD])
def test_bad_input_exits_2_with_one_line(argv, field, tmp_path, capsys):
    out = tmp_path / "out"
    rc = cli.main([*argv, "--out", str(out)])
    assert rc == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("jaxguide: error: ") and field in lines[0] and "allowed" in lines[0]
    assert "Traceback" not in err
    assert not out.exists()  # nothing is written for a rejected run


def test_out_is_a_file(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert cli.main(["simulate", "--scenario", "ST", "--tf", "1", "--out", str(f)]) == 2
    assert "--out" in capsys.readouterr().err


def test_argparse_errors_exit_2(tmp_path):
    with pytest.raises(SystemExit) as exc:
        cli.main(["simulate", "--scenario", "ST", "--dt", "abc", "--out", str(tmp_path)])
    assert exc.value.code == 2
    with pytest.raises(SystemExit) as exc:
        cli.main(["simulate", "--scenario", "ST"])  # --out is required
    assert exc.value.code == 2


# ---------------------------------------------------------------- console script (subprocess)

def _env():
    env = dict(os.environ)
    env.setdefault("JAX_PLATFORMS", "cpu")
    return env


def test_console_script_x64(tmp_path):
    out = tmp_path / "st64"
    proc = subprocess.run([_console_script(), "simulate", "--scenario", "ST", "--tf", "2",
                           "--x64", "--out", str(out)], capture_output=True, text=True,
                          env=_env(), timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "ST P-Kinematic corrected" in proc.stdout
    m = json.loads((out / "metrics.json").read_text())
    assert m["dtype"] == "float64"
    df = pd.read_parquet(out / "trajectory.parquet")
    assert (df.dtypes == np.float64).all()
    assert len(df) == 201


def test_console_script_bad_input_no_traceback(tmp_path):
    proc = subprocess.run([_console_script(), "simulate", "--scenario", "MT", "--guidance-dt",
                           "0.013", "--out", str(tmp_path / "x")], capture_output=True, text=True,
                          env=_env(), timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [proc.stderr.strip()]
    assert proc.stderr.startswith("jaxguide: error: --guidance-dt")
    assert "Traceback" not in proc.stderr and proc.stdout == ""


# ---------------------------------------------------------------- library pieces

@pytest.fixture(scope="module")
def short_run():
    params = scenarios.paper_scenario("CVT", "uncertain")
    metrics, df = trajectory.run_single(params, SimConfig.from_duration(2.0, 0.01))
    return params, metrics, df


def test_run_single_types(short_run):
    _, metrics, df = short_run
    assert list(metrics) == list(METRIC_NAMES)
    assert all(type(metrics[k]) is bool for k in ("violated", "nonfinite"))
    assert all(type(v) is float for k, v in metrics.items() if k not in ("violated", "nonfinite"))
    assert math.isnan(metrics["t_violation"])
    assert len(df) == 201 and tuple(df.columns) == trajectory.COLUMNS


def test_to_frame_rejects_batch(short_run):
    params, _, _ = short_run
    traj = {"t": np.zeros((2, 3)), "p_P": np.zeros((2, 3, 3))}
    with pytest.raises(ValueError, match="one engagement"):
        trajectory.to_frame(traj, params)


def test_jsonable_and_stride():
    d = trajectory.jsonable({"a": float("nan"), "b": float("inf"), "c": np.float32(1.5), "d": True})
    assert d == {"a": None, "b": None, "c": 1.5, "d": True}
    assert json.loads(json.dumps(d)) == d
    assert trajectory.default_stride(SimConfig.from_duration(100, 0.01)) == 1
    assert trajectory.default_stride(SimConfig.from_duration(100, 0.001)) == 10
    assert trajectory.default_stride(SimConfig.from_duration(10_000, 0.01)) == 50


def _edge_frames(df):
    nan = df.copy()
    nan.iloc[len(df) // 2:] = np.nan
    nan.iloc[5:15, nan.columns.get_loc("a_chi")] = np.inf
    return {"nan_rows": nan, "one_row": df.iloc[:1], "empty": df.iloc[:0],
            "all_nan": df.iloc[:10] * np.nan}


@pytest.mark.parametrize("case", ["nan_rows", "one_row", "empty", "all_nan"])
def test_figures_edge_cases(short_run, case, tmp_path):
    params, _, df = short_run
    d = _edge_frames(df)[case]
    figs = {
        "traj": plots.plot_trajectory_3d(d, title=case, path=tmp_path / "t.png"),
        "err": plots.plot_errors(d, params.bounds, title=case, path=tmp_path / "e.png"),
        "ctl": plots.plot_controls(d, title=case, path=tmp_path / "c.png"),
        "clip": plots.plot_controls(d, title=case, path=tmp_path / "k.png", yscale="clip"),
    }
    for fig in figs.values():
        assert fig.axes
    for name in ("t", "e", "c", "k"):
        _assert_png(tmp_path / f"{name}.png")


def test_figure_options(short_run):
    _, _, df = short_run
    for bounds in ((5.0, 15.0), {"a": 5.0, "b": 15.0}):
        fig = plots.plot_errors(df, bounds)
        ys = {round(float(ln.get_ydata()[0]), 6) for ln in fig.axes[0].lines[1:3]}
        assert ys == {15.0, -5.0}  # the -a and b dashed lines
    fig = plots.plot_controls(df, title="CVT")
    assert fig.axes[1].get_yscale() == "symlog"  # the ~10^3 m/s^2 initial spike
    assert "symlog" in fig.axes[0].get_title() and "CVT" in fig.axes[0].get_title()
    assert plots.plot_controls(df, yscale="linear").axes[1].get_yscale() == "linear"
    with pytest.raises(ValueError, match="yscale"):
        plots.plot_controls(df, yscale="log")
    with pytest.raises(TypeError, match="bounds"):
        plots.plot_errors(df, 5.0)
    fig = plots.plot_trajectory_3d(df, title="CVT")
    assert fig.axes[0].get_xlabel() == "x (m)" and fig.axes[0].get_zlabel() == "z (m)"


# ---------------------------------------------------------------- the engagement directory

def test_write_engagement_dir(short_run, tmp_path):
    params, metrics, df = short_run
    record = dict(metrics, amax=math.inf, note="x")
    files = rerun.write_engagement_dir(tmp_path / "a", df, params.bounds, "CVT", record)
    assert files == list(FILES) and sorted(p.name for p in (tmp_path / "a").iterdir()) == sorted(FILES)
    text = (tmp_path / "a" / "metrics.json").read_text()
    assert "Infinity" not in text and "NaN" not in text and text.endswith("\n")
    m = json.loads(text)
    assert m["amax"] is None and m["t_violation"] is None and list(m)[-2:] == ["amax", "note"]
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "a" / "trajectory.parquet"), df)
    files = rerun.write_engagement_dir(tmp_path / "b", df, (5.0, 15.0), "CVT", record, figures=False)
    assert files == ["trajectory.parquet", "metrics.json"]
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == sorted(files)


def _code_strings(tree):
    docs = {id(n.body[0].value) for n in ast.walk(tree)
            if isinstance(n, (ast.Module, ast.FunctionDef, ast.ClassDef)) and n.body
            and isinstance(n.body[0], ast.Expr) and isinstance(n.body[0].value, ast.Constant)}
    return [n.value for n in ast.walk(tree)
            if isinstance(n, ast.Constant) and isinstance(n.value, str) and id(n) not in docs]


PACKAGE = Path(cli.__file__).resolve().parents[1]


def test_one_writer_of_an_engagement_directory():
    """The engagement files are named in code in one module only (analysis/rerun.py)."""
    names = {"trajectory.parquet", "metrics.json", "trajectory_3d.png", "errors.png", "controls.png"}
    where = {str(p.relative_to(PACKAGE)) for p in PACKAGE.rglob("*.py")
             if names & set(_code_strings(ast.parse(p.read_text())))}
    assert where == {"analysis/rerun.py"}


def test_cli_modules_write_no_files():
    """The command modules parse, check, call the library and print: no file is written there."""
    writers = {"to_csv", "to_parquet", "write_text", "write_bytes", "mkdir", "savez", "open", "dump"}
    bad = []
    for p in sorted((PACKAGE / "cli").glob("*.py")):
        for n in ast.walk(ast.parse(p.read_text())):
            if isinstance(n, ast.Call):
                f = n.func
                name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", None)
                if name in writers:
                    bad.append(f"{p.name}:{n.lineno} {name}")
    assert not bad, bad


def test_help_does_not_import_jax():
    code = ("import sys; from jaxguide import cli; cli.build_parser(); "
            "print(sorted(m for m in ('jax', 'numpy', 'pandas', 'matplotlib') if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=_env(), timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"


def test_every_command_has_its_module():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert list(sub.choices)[:7] == ["simulate", "reproduce", "sweep", "rerun", "report",
                                     "bench", "falsify"]   # later commands follow these
    assert [m.rsplit(".", 1)[1] for m in cli.COMMAND_MODULES] == list(sub.choices)
