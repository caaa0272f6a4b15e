"""The sweep engine: determinism across chunking, one compile, resume after kill -9,
rerun equality, streaming metrics vs the stored trajectory, non-finite engagements,
the steady-state bound columns and the CLI."""

from __future__ import annotations

import copy
import json
import math
import os
import signal
import subprocess
import sys
import time
import warnings

import numpy as np
import pandas as pd
import pytest

from jaxguide import api
from jaxguide import cli
from jaxguide.analysis import rerun
from jaxguide.study import chunks, parse, rundir, runner, schema, table, toml_io
from jaxguide.model import theory
from jaxguide.model.metrics import METRIC_NAMES
from jaxguide.sim.validation import InputError

TWO_PI = 2 * math.pi

# Small but complete: grid, LHS dispersions, a random body-frame maneuver, the MT
# sinusoid, random and sinusoidal disturbances, a guidance period.  15 engagements.
STUDY = {
    "seed": 12,
    "samples": 5,
    "sampler": "lhs",
    "sim": {"tf": 2.0, "dt": 0.01},
    "base": {"scenario": "MT", "plant": "kinematic", "guidance_dt": 0.02},
    "target": {"family": "scenario", "body_amax": [0.2, 1.0, 1.0], "body_hold": 0.3,
               "V_T0": {"dist": "uniform", "low": 0.5, "high": 2.0}},
    "disturbance": {"amp": 0.5, "rand_amp": 0.3, "rand_hold": 0.25},
    "grid": {"K2": [4.0, 15.0, 30.0]},
    "dispersion": {
        "r0": {"dist": "uniform", "low": 10.0, "high": 20.0},
        "theta0": {"dist": "uniform", "low": -0.4, "high": 0.4},
        "psi0": {"dist": "uniform", "low": -3.0, "high": 3.0},
        "gamma_P0": {"dist": "normal", "mean": 0.17, "std": 0.2, "low": -0.8, "high": 0.8},
        "chi_P0": {"dist": "uniform", "low": -0.8, "high": 0.8},
        "V_P0": {"dist": "uniform", "low": 6.0, "high": 10.0},
    },
}


def make_plan(raw=None, **changes):
    raw = copy.deepcopy(raw or STUDY)
    raw.update(changes)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return table.expand(parse.load_study(raw))


def frames_identical(a: pd.DataFrame, b: pd.DataFrame) -> None:
    pd.testing.assert_frame_equal(a.reset_index(drop=True), b.reset_index(drop=True),
                                  check_exact=True)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """One sweep on disk through the CLI (chunk 4: 4 chunks, the last padded)."""
    d = tmp_path_factory.mktemp("sweep") / "run"
    f = d.parent / "study.toml"
    f.write_text(toml_io.dumps_toml(STUDY))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert cli.main(["sweep", str(f), "--out", str(d), "--chunk", "4"]) == 0
    return d


# ---------------------------------------------------------------- determinism


def test_identical_for_chunk_sizes_and_padding():
    plan = make_plan()
    ref = runner.run_plan(plan, chunk=1)                  # every engagement alone, no padding
    assert len(ref) == 15 and ref["status"].eq("ok").any()
    # the table is the plan's, row for row (inputs, labels, grid values)
    for c in ["id", "cell", "sample", "grid.K2", *schema.INPUT_COLUMNS]:
        np.testing.assert_array_equal(ref[c].to_numpy(), plan.table[c].to_numpy())
    for chunk in (7, 64):                                # 7+7+1 (padded to 7); 64 -> one chunk of 15
        frames_identical(runner.run_plan(plan, chunk=chunk), ref)
    chunk_runner = chunks.ChunkRunner(plan.config, plan.study.seed)
    frames_identical(chunks.compute_chunk(plan, chunk_runner, 64, 0), ref)   # 15 rows padded to 64


def test_one_compile_per_study():
    import jax

    plan = make_plan(sim={"tf": 1.37, "dt": 0.01})       # a config no other test compiles
    chunk_runner = chunks.ChunkRunner(plan.config, plan.study.seed)
    with jax.log_compiles(True):
        for j in range(4):                               # 4 chunks of 4, the last padded
            chunks.compute_chunk(plan, chunk_runner, 4, j)
    assert chunk_runner.compiles == 1


# ---------------------------------------------------------------- storage and resume


def test_run_directory_contents(run_dir):
    assert sorted(p.name for p in (run_dir / "chunks").iterdir()) == sorted(
        f"chunk_{j:06d}.{ext}" for j in range(4) for ext in ("json", "parquet"))
    meta = json.loads((run_dir / "meta.json").read_text())
    for k in ("jaxguide_version", "jax_version", "device", "seed", "chunk", "wall_time_s",
              "engagement_steps_per_s", "n_engagements", "n_chunks"):
        assert k in meta, k
    assert meta["n_engagements"] == 15 and meta["n_chunks"] == 4 and meta["chunk"] == 4
    # at most one compile (0 when an earlier test in this process compiled the same setup)
    assert meta["status"] == "complete" and meta["compiles"] <= 1
    df = pd.read_parquet(run_dir / "results.parquet")
    assert len(df) == 15 and list(df["id"]) == list(range(15))
    for c in ("status", *METRIC_NAMES, *chunks.SS_COLUMNS, "grid.K2", *schema.INPUT_COLUMNS):
        assert c in df.columns, c
    # results.parquet holds no wall-clock values: equal to an in-memory run
    frames_identical(df, runner.run_plan(make_plan(), chunk=15))
    assert parse.load_study(run_dir / "study.toml").fingerprint() == make_plan().study.fingerprint()


def test_load_run(run_dir, tmp_path):
    """rundir.load_run: the study as parsed TOML, meta.json, the table, the grid columns the
    sweep recorded; a missing or unreadable file is an InputError naming it."""
    import shutil
    import tomllib

    run = rundir.load_run(run_dir)
    assert run.dir == run_dir and run.axes == ["grid.K2"] and run.name == "study"
    assert run.study == tomllib.loads((run_dir / "study.toml").read_text())
    # meta.json is strict JSON (non-finite values spelled null)
    assert run.meta == json.loads((run_dir / "meta.json").read_text(),
                                  parse_constant=lambda c: pytest.fail(f"meta.json holds {c}"))
    assert run.df.equals(pd.read_parquet(run_dir / "results.parquet"))
    for name in ("meta.json", "results.parquet", "study.toml"):
        broken = tmp_path / name
        shutil.copytree(run_dir, broken)
        (broken / name).unlink()
        with pytest.raises(InputError, match=name.replace(".", r"\.")):
            rundir.load_run(broken)
    (broken / "study.toml").write_text("[grid\n")
    with pytest.raises(InputError, match=r"study\.toml"):
        rundir.load_run(broken)


def test_write_json_is_strict(tmp_path):
    f = tmp_path / "x.json"
    rundir.write_json(f, {"nan": float("nan"), "inf": math.inf, "f32": np.float32(1.5),
                          "a": np.arange(2), "i": np.int64(3)})
    assert json.loads(f.read_text(), parse_constant=pytest.fail) == {
        "nan": None, "inf": None, "f32": 1.5, "a": [0, 1], "i": 3}


def test_chunk_keys_are_fold_in_of_the_id():
    """chunks uses draws.engagement_keys inside jit: the keys fold_in(key(seed), id), bit for bit."""
    import jax
    import jax.numpy as jnp

    from jaxguide.sim.draws import engagement_keys

    root = jax.random.key(12)
    ids = jnp.asarray([0, 1, 7, 2**31 - 1], jnp.int32)
    inline = jax.vmap(lambda i: jax.random.fold_in(root, i))(ids)
    in_jit = jax.jit(engagement_keys)(root, ids)
    np.testing.assert_array_equal(jax.random.key_data(in_jit), jax.random.key_data(inline))
    np.testing.assert_array_equal(jax.random.key_data(engagement_keys(12, np.asarray(ids))),
                                  jax.random.key_data(inline))


def _sweep_cmd(study_file, out, *extra):
    return [sys.executable, "-m", "jaxguide.cli", "sweep", str(study_file), "--out", str(out), *extra]


def test_resume_after_kill_equals_uninterrupted(tmp_path):
    raw = copy.deepcopy(STUDY)
    raw.update(samples=12, sim={"tf": 5.0, "dt": 0.01})   # 36 engagements, 18 chunks of 2
    f = tmp_path / "study.toml"
    f.write_text(toml_io.dumps_toml(raw))
    out = tmp_path / "killed"
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    proc = subprocess.Popen(_sweep_cmd(f, out, "--chunk", "2"), env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if len(list((out / "chunks").glob("chunk_*.parquet"))) >= 2:
                break
            time.sleep(0.005)
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    chunk_files = sorted((out / "chunks").glob("chunk_*.parquet"))
    assert len(chunk_files) >= 2
    # If the run got further than we wanted, interrupt it by hand: drop the merge and
    # half the chunks (a kill between chunk writes leaves exactly this).
    (out / "results.parquet").unlink(missing_ok=True)
    if len(chunk_files) > 9:
        for p in chunk_files[1::2]:
            p.unlink()
    (out / "chunks" / ".chunk_000003.parquet.tmp-99999").write_bytes(b"partial")
    kept = {p.name: p.stat().st_mtime_ns for p in (out / "chunks").glob("chunk_*.parquet")}
    missing = 18 - len(kept)
    assert missing > 0

    r = subprocess.run(_sweep_cmd(f, out, "--resume"), env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    meta = json.loads((out / "meta.json").read_text())
    assert meta["invocations"][-1]["chunks_computed"] == missing
    for name, mtime in kept.items():                     # finished chunks were not recomputed
        assert (out / "chunks" / name).stat().st_mtime_ns == mtime
    assert not list((out / "chunks").glob(".*tmp*"))

    # uninterrupted reference, in this process (other chunk size, other device count)
    ref_dir = tmp_path / "ref"
    plan = make_plan(raw)
    runner.run_plan(plan, out=ref_dir, chunk=2)
    a = pd.read_parquet(out / "results.parquet")
    b = pd.read_parquet(ref_dir / "results.parquet")
    frames_identical(a, b)
    assert (out / "results.parquet").read_bytes() == (ref_dir / "results.parquet").read_bytes()
    # resuming a complete run recomputes nothing and leaves the file unchanged
    before = (out / "results.parquet").read_bytes()
    r = subprocess.run(_sweep_cmd(f, out, "--resume"), env=env, capture_output=True, text=True)
    assert r.returncode == 0 and (out / "results.parquet").read_bytes() == before


def test_resume_refuses_other_study_and_existing_dir(run_dir, tmp_path):
    other = copy.deepcopy(STUDY)
    other["grid"] = {"K2": [4.0, 15.0, 31.0]}
    with pytest.raises(InputError, match=r"--resume: the study differs .*differing: axes"):
        runner.run_plan(make_plan(other), out=run_dir, resume=True)
    with pytest.raises(InputError, match="already holds a sweep; pass --resume"):
        runner.run_plan(make_plan(), out=run_dir)
    with pytest.raises(InputError, match="--chunk: 5 differs"):
        runner.run_plan(make_plan(), out=run_dir, chunk=5, resume=True)
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "notes.txt").write_text("x")
    with pytest.raises(InputError, match="not a sweep directory"):
        runner.run_plan(make_plan(), out=junk)


def test_resume_recomputes_corrupt_chunk(tmp_path):
    plan = make_plan()
    out = tmp_path / "r"
    ref = runner.run_plan(plan, out=out, chunk=4)
    (out / "chunks" / "chunk_000002.parquet").write_bytes(b"not parquet")
    (out / "results.parquet").unlink()
    df = runner.run_plan(plan, out=out, resume=True)
    assert df.attrs["run"]["chunks_computed"] == 1
    frames_identical(df, ref)


# ---------------------------------------------------------------- rerun


@pytest.fixture(scope="module")
def rerun_out(run_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("rerun")
    assert cli.main(["rerun", str(run_dir), "--id", "11", "--out", str(out)]) == 0
    return out


def test_rerun_files_and_bitwise_metrics(rerun_out):
    for name in ("trajectory.parquet", "metrics.json", "trajectory_3d.png", "errors.png", "controls.png"):
        assert (rerun_out / name).stat().st_size > 0, name
    doc = json.loads((rerun_out / "metrics.json").read_text())
    assert doc["id"] == 11
    assert doc["comparison"]["equal"] == "bitwise", doc["comparison"]


def test_sampled_values_reach_the_simulation(run_dir, rerun_out):
    row = pd.read_parquet(run_dir / "results.parquet").set_index("id").loc[11]
    t0 = pd.read_parquet(rerun_out / "trajectory.parquet").iloc[0]
    assert t0["t"] == 0.0
    rel = lambda x, y: abs(x - y) <= 2e-6 * max(1.0, abs(y))  # noqa: E731  (float32)
    assert rel(t0["r"], row["r0"]) and rel(t0["V_P"], row["V_P0"])
    # MT target (family "scenario"): v_T(0) = V_T0 X_L(theta0, psi0) + v_offset (gamma_T0 = chi_T0 = 0)
    th, ps = row["theta0"], row["psi0"]
    X_L = np.array([math.cos(th) * math.cos(ps), math.cos(th) * math.sin(ps), math.sin(th)])
    v_T = row["target.V_T0"] * X_L + np.array([row[f"target.v_offset_{c}"] for c in "xyz"])
    assert rel(t0["V_T"], float(np.linalg.norm(v_T)))
    assert rel(t0["theta"], row["theta0"])
    assert rel(t0["gamma_P"], row["gamma_P0"]) and rel(t0["chi_P"], row["chi_P0"])
    d_psi = (t0["psi"] - row["psi0"] + math.pi) % TWO_PI - math.pi
    assert abs(d_psi) < 2e-6
    assert rel(t0["eps"], row["r0"] - row["r_d"])


def test_streaming_metrics_equal_trajectory_metrics(run_dir, rerun_out):
    row = pd.read_parquet(run_dir / "results.parquet").set_index("id").loc[11]
    tr = pd.read_parquet(rerun_out / "trajectory.parquet")
    n_steps = len(tr) - 1                                  # save_stride = 1: every step
    assert n_steps == 200
    eps, a, b = tr["eps"].to_numpy(np.float64), row["a"], row["b"]
    close = lambda x, y, rtol=2e-6: np.isclose(x, y, rtol=rtol, atol=2e-6)  # noqa: E731
    assert close(row["eps_min"], eps.min()) and close(row["eps_max"], eps.max())
    assert close(row["eps_final"], eps[-1])
    assert close(row["margin_min"], np.minimum(b - eps, eps + a).min())
    assert close(row["r_min"], tr["r"].min())
    assert close(row["v_err_final"], tr["v_err"].iloc[-1], rtol=1e-5)
    assert bool(row["violated"]) == bool(((eps <= -a) | (eps >= b)).any())
    flown = tr.iloc[1:]                                    # row i holds the command of step i-1
    for ch in ("a_r", "a_gamma", "a_chi"):
        assert close(row[f"{ch}_peak"], flown[ch].abs().max())
    assert close(row["effort"], flown["J"].sum() * 0.01, rtol=1e-4)
    ss_start = int(round(0.8 * n_steps))
    assert close(row["eps_ss"], np.abs(eps[ss_start + 1:]).mean(), rtol=1e-4)


def test_rerun_errors(run_dir, tmp_path):
    with pytest.raises(InputError, match=r"--id: 15 is out of range"):
        rerun.rerun_sweep_engagement(run_dir, 15, tmp_path / "x")
    with pytest.raises(InputError, match="not a sweep directory"):
        rerun.rerun_sweep_engagement(tmp_path, 0, tmp_path / "x")


# ---------------------------------------------------------------- non-finite, views, CLI


def test_diverging_engagement_is_recorded_and_sweep_finishes():
    """K1 = 1000: the fast mode explodes at dt = 0.01 s.  The run leaves the set within a
    few steps and stops there (a violation, never a non-finite state); the sweep finishes.
    Without refinement that verdict is the integrator's ("unrefined"); with it (the
    default) the rows are re-simulated at finer steps and the step that decided is
    recorded."""
    raw = copy.deepcopy(STUDY)
    raw.update(samples=2, grid={"K1": [0.008, 1000.0]})
    raw["sim"] = {**raw.get("sim", {}), "refine": False}
    df = runner.run_plan(make_plan(raw), chunk=4)
    fast = df[df["grid.K1"] == 1000.0]
    assert (fast["status"] == "violated").all() and not df["nonfinite"].any()
    assert (fast["verdict_source"] == "unrefined").all() and (fast["margin_min"] <= 0).all()
    s = runner.summarize(df)
    assert s["nonfinite"] == 0 and s["engagements"] == 4 and s["violations"] >= 2
    raw["sim"]["refine"] = True
    conv = runner.run_plan(make_plan(raw), chunk=4)
    fast = conv[conv["grid.K1"] == 1000.0]
    assert not fast["nonfinite"].any() and (fast["resolved_dt"] < 0.01).all()
    assert set(fast["verdict_source"]) <= {"resolved", "agreement", "unconverged"}


def test_summary_counts_failures_once():
    """A non-finite engagement is a failure (metrics.failed) counted under nonfinite, not
    also as a violation; ids and margins of non-finite rows are ignored."""
    df = pd.DataFrame({
        "id": [0, 1, 2, 3], "status": ["ok", "violated", "nonfinite", "nonfinite"],
        "violated": [False, True, True, False], "nonfinite": [False, False, True, True],
        "margin_min": [1.0, -0.5, -9.0, np.nan], "ss_bound_corrected": [0.1, np.nan, 0.1, 0.1],
        "ss_bound_printed": [0.2, 0.2, 0.2, 0.2], "eps_ss": [0.1, 0.3, np.nan, np.nan],
        "ss_bound_holds": [True, False, False, False], "ss_bound_corrected_holds": [True] * 4,
        "k2_condition_met": [True, False, False, False]})
    s = runner.summarize(df)
    assert (s["violations"], s["nonfinite"], s["violation_rate"]) == (1, 2, 0.25)
    assert (s["worst_margin_min"], s["worst_margin_id"]) == (-0.5, 1)
    # one denominator per pair: both bounds on the 1 finite engagement where both are defined
    assert (s["ss_both_defined"], s["ss_printed_holds_both"], s["ss_corrected_holds_both"]) == (1, 1.0, 1.0)
    assert (s["ss_printed_defined"], s["ss_printed_holds"]) == (2, 0.5)
    assert (s["ss_k2_met"], s["ss_printed_holds_k2_met"]) == (1, 1.0)
    text = runner.format_summary(s)
    assert "printed holds 100.0% of 1, corrected holds 100.0% of 1" in text
    assert "holds 50.0% of 2 (where defined)" in text and "K2 > Δ̄ (the paper's K2 condition" in text


def test_grid_view_one_row_per_cell(run_dir):
    df = api.load_results(run_dir)
    g = api.grid_view(df)
    assert len(g) == 3 and g["K2"].tolist() == [4.0, 15.0, 30.0]
    assert (g["n"] == 5).all() and g["cell"].tolist() == [0, 1, 2]
    for c in ("violations", "violation_rate", "violation_rate_ucb95", "worst_margin_min",
              "eps_ss_median", "eps_ss_p95", "effort_mean", "nonfinite"):
        assert c in g.columns
    viol = df.groupby("cell")["status"].apply(lambda s: (s == "violated").sum()).to_numpy()
    np.testing.assert_array_equal(g["violations"].to_numpy(), viol)
    np.testing.assert_allclose(g["worst_margin_min"], df.groupby("cell")["margin_min"].min())


def test_run_study_api(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(toml_io.dumps_toml(STUDY))
    df = api.run_study(f, samples=2, chunk=4)
    assert len(df) == 6 and df.groupby("cell").size().tolist() == [2, 2, 2]
    frames_identical(df, api.run_study(copy.deepcopy({**STUDY, "samples": 2}), chunk=7))


def test_cli_progress_and_summary(run_dir, tmp_path, capsys):
    f = tmp_path / "s.toml"
    f.write_text(toml_io.dumps_toml(STUDY))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert cli.main(["sweep", str(f), "--out", str(tmp_path / "o"), "--chunk", "4",
                         "--samples", "2"]) == 0
    cap = capsys.readouterr()
    assert "sweep: 6/6 engagements (100.0%)" in cap.err and "eng/s, ETA" in cap.err
    for words in ("engagements:        6", "violations:", "nonfinite:", "worst margin_min:",
                  "ss bounds, where both are defined", "ss bound (printed) alone"):
        assert words in cap.out
    # the stored study records the --samples override
    assert parse.load_study(tmp_path / "o" / "study.toml").samples == 2


# ---------------------------------------------------------------- steady-state bounds


def test_ss_columns_follow_theory(run_dir):
    df = pd.read_parquet(run_dir / "results.parquet")
    hp = table.params_from_table(df, host=True)
    delta = theory.delta_bound(hp)
    np.testing.assert_allclose(df["delta_bound"], delta)
    # |a_T| <= ||(0.2, 1, 1)|| + ||A w|| of the MT sinusoid, and ||d|| <= ||(0.5 + 0.3) * 1||
    aw = (1.5 * 4 * math.pi / 100, 8 * math.pi / 100)
    np.testing.assert_allclose(delta, math.sqrt(2.04) + math.hypot(*aw) + 0.8 * math.sqrt(3))
    np.testing.assert_allclose(df["guidance_h"], 0.02)
    np.testing.assert_allclose(df["ss_bound_printed"], (delta / (15.0**2 * 0.008 * df["K2"])) ** (1 / 3))
    assert (df["ss_bound_holds"] == (df["eps_ss"] <= df["ss_bound_printed"])).all()
    assert df["k2_condition_met"].tolist() == (df["K2"] > 2.2 + sum(aw) + 0.8 * math.sqrt(3)).tolist()
    assert df["k2_condition_met_tight"].tolist() == (df["K2"] > delta).tolist()


def test_ss_bound_corrected_regimes():
    a, b, K1 = 5.0, 15.0, 0.008
    # exact sign: z = (K2 + D) h; boundary layer resolved (phi >= K2 h): z = phi D / K2
    z_sign = (30 + 0.3) * 0.01
    z_layer = 0.5 * 0.3 / 30
    for phi, z in ((0.0, z_sign), (0.5, z_layer)):
        eps = theory.ss_bound_corrected(0.3, a, b, K1, 30.0, phi, 0.01)
        assert K1 * (a * a - eps * eps) * eps**3 == pytest.approx(z, rel=1e-9)   # uses min(a, b)
        assert eps >= (z / (K1 * a * a)) ** (1 / 3)                           # the approximation
    # a layer thinner than one sampled step acts like the exact sign
    thin = theory.ss_bound_corrected(0.3, a, b, K1, 30.0, 0.1, 0.01)
    assert thin == pytest.approx(theory.ss_bound_corrected(0.3, a, b, K1, 30.0, 0.0, 0.01))
    # no sliding mode (|D| >= K2) or no equilibrium inside the safe set: NaN
    assert np.isnan(theory.ss_bound_corrected(31.0, a, b, K1, 30.0, 0.0, 0.01))
    assert np.isnan(theory.ss_bound_corrected(1.0, a, b, 1e-6, 30.0, 0.0, 1.0))
    assert theory.ss_bound_corrected(0.0, a, b, K1, 30.0, 0.5, 0.01) == 0.0
    # the printed formula uses max(a, b): optimistic by (max/min)^(2/3) at equal z
    assert theory.ss_bound_printed(1.0, a, b, K1, 1.0) == pytest.approx((1.0 / (b * b * K1)) ** (1 / 3))
    out = theory.ss_bound_corrected(np.array([0.1, 0.2, 50.0]), a, b, K1, 30.0, 0.5, 0.01)
    assert out.shape == (3,) and np.isfinite(out[:2]).all() and np.isnan(out[2])


# ---------------------------------------------------------------- devices

_TWO_DEVICE_SCRIPT = r"""
import sys, warnings
import jaxguide
import jax
from jaxguide import api
assert jax.local_device_count() == 2, jax.devices()
warnings.simplefilter("ignore")
study, out2, out1 = sys.argv[1:4]
two = api.run_study(study, out=out2, chunk=7)              # default: every local device
one = api.run_study(study, out=out1, chunk=7, devices=1)
assert two.attrs["run"]["n_devices"] == 2 and one.attrs["run"]["n_devices"] == 1
assert two.equals(one)
print("OK")
"""


def test_two_devices_bitwise_equal_one_device(tmp_path):
    """Chunks sharded over 2 host devices (7 rows padded to 8) give the 1-device bits."""
    f = tmp_path / "s.toml"
    f.write_text(toml_io.dumps_toml(STUDY))
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
    assert "xla_cpu_max_isa" not in env["XLA_FLAGS"]        # native ISA: importing jaxguide sets nothing
    r = subprocess.run([sys.executable, "-c", _TWO_DEVICE_SCRIPT, str(f), str(tmp_path / "d2"),
                        str(tmp_path / "d1")], env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "OK" in r.stdout, r.stderr[-3000:]
    d2, d1 = tmp_path / "d2", tmp_path / "d1"
    assert json.loads((d2 / "meta.json").read_text())["device"]["n_devices"] == 2
    assert (d2 / "results.parquet").read_bytes() == (d1 / "results.parquet").read_bytes()
    for j in range(3):
        name = rundir.CHUNK_NAME.format(j)
        assert (d2 / "chunks" / name).read_bytes() == (d1 / "chunks" / name).read_bytes()
    # and the bits of this process (its own device count)
    frames_identical(pd.read_parquet(d2 / "results.parquet"), runner.run_plan(make_plan(), chunk=15))


def test_devices_option_resolves():
    import jax

    assert chunks.resolve_devices(None) == tuple(jax.local_devices())
    assert chunks.resolve_devices(1) == tuple(jax.local_devices()[:1])
    with pytest.raises(InputError, match="--devices"):
        chunks.resolve_devices(jax.local_device_count() + 1)
