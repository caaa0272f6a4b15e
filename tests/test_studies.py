"""Study files: schema checks (every invalid case names its key), expansion, sampling."""

from __future__ import annotations

import copy
import math
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest

from jaxguide import cli
from jaxguide.study import parse, schema, table, toml_io
from jaxguide.sim.validation import InputError

ROOT = Path(__file__).resolve().parents[1]

BASE = {
    "seed": 4,
    "samples": 6,
    "sampler": "lhs",
    "sim": {"tf": 2.0, "dt": 0.01},
    "base": {"scenario": "MT", "plant": "kinematic"},
    "target": {"family": "random_accel", "body_amax": [0.0, 1.0, 1.0], "body_hold": 0.5,
               "V_T0": {"dist": "uniform", "low": 1.0, "high": 3.0}},
    "disturbance": {"rand_amp": 0.2, "amp": 0.3},
    "grid": {"K2": [5.0, 30.0], "phi": {"linspace": [0.0, 1.0, 3]}},
    "dispersion": {
        "r0": {"dist": "uniform", "low": 10.0, "high": 20.0},
        "theta0": {"dist": "normal", "mean": 0.0, "std": 0.2, "low": -0.5, "high": 0.5},
        "psi0": {"dist": "normal", "mean": 0.0, "std": 0.3},
    },
}


def study(**changes):
    """A copy of BASE with dotted-path changes; a value of None deletes the key."""
    raw = copy.deepcopy(BASE)
    for path, value in changes.items():
        keys = path.split("__")
        d = raw
        for k in keys[:-1]:
            d = d.setdefault(k, {})
        if value is None:
            d.pop(keys[-1], None)
        else:
            d[keys[-1]] = value
    return raw


def expand(raw, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return table.expand(parse.load_study(raw), **kw)


# ---------------------------------------------------------------- expansion


def test_table_shape_and_labels():
    plan = expand(study())
    t = plan.table
    assert plan.study.n_cells == 6 and len(t) == 6 * 6
    assert list(t["id"]) == list(range(36))
    assert list(t["cell"]) == [c for c in range(6) for _ in range(6)]
    assert list(t["sample"]) == list(range(6)) * 6
    # C order: first axis (K2) slowest
    cells = t.groupby("cell")[["grid.K2", "grid.phi"]].first()
    assert cells["grid.K2"].tolist() == [5.0] * 3 + [30.0] * 3
    assert cells["grid.phi"].tolist() == [0.0, 0.5, 1.0] * 2
    # the grid values are the inputs; every input is a column
    assert (t["K2"] == t["grid.K2"]).all() and (t["phi"] == t["grid.phi"]).all()
    for c in schema.INPUT_COLUMNS:
        assert c in t.columns
    assert plan.config.random_inputs and plan.config.n_steps == 200


def test_fixed_values_scenario_family_and_scales():
    raw = study(**{"disturbance__amp_scale": 2.0, "base__K1": 0.01})
    t = expand(raw).table
    assert (t["K1"] == 0.01).all()
    assert (t["r_d"] == 12.0).all() and (t["V_d"] == 8.0).all()      # MT
    assert (t["target.body_amax_gamma"] == 1.0).all() and (t["target.body_amax_r"] == 0.0).all()
    assert (t["target.sin_amp_y"] == 0.0).all()                        # family resets the MT sinusoid
    assert (t["disturbance.amp_chi"] == 0.3).all()
    eff = table.effective(t, "disturbance.amp")
    np.testing.assert_array_equal(eff, np.full((len(t), 3), 0.6))
    p = table.params_from_table(t)
    assert p.disturbance.amp.shape == (len(t), 3) and float(p.disturbance.amp[0, 1]) == pytest.approx(0.6)
    assert p.guidance_period_steps.dtype == np.int32


def test_base_values_are_exact_decimals():
    t = expand(study()).table
    assert t["K1"].iloc[0] == 0.008                                   # not float32(0.008)
    assert t["K_v"].iloc[0] == 1.0


def test_axis_specs():
    vals = parse.axis_values("grid.x", {"logspace": [0.001, 0.1, 3]})
    np.testing.assert_allclose(vals, [0.001, 0.01, 0.1])
    np.testing.assert_allclose(parse.axis_values("grid.x", {"linspace": [0, 1, 5]}),
                               [0, 0.25, 0.5, 0.75, 1])
    assert parse.axis_values("grid.x", [3, 1.5]).tolist() == [3.0, 1.5]


def test_dispersions_in_support_and_deterministic():
    a, b = expand(study()).table, expand(study()).table
    assert a.equals(b)
    assert a["r0"].between(10, 20).all() and a["theta0"].between(-0.5, 0.5).all()
    assert a["target.V_T0"].between(1, 3).all()
    assert a["r0"].nunique() == len(a)                                # every draw distinct
    # independent of chunking by construction; different seeds differ
    c = expand(study(seed=5)).table
    assert not np.array_equal(a["r0"], c["r0"])


def test_latin_hypercube_stratifies_each_cell():
    t = expand(study()).table
    n = 6
    for _, g in t.groupby("cell"):
        u = (g["r0"].to_numpy() - 10.0) / 10.0
        assert sorted(np.floor(u * n).astype(int)) == list(range(n))


@pytest.mark.parametrize("sampler", ["random", "sobol"])
def test_other_samplers(sampler):
    t = expand(study(sampler=sampler, samples=8)).table
    assert t["r0"].between(10, 20).all() and len(t) == 48


def test_samples_override_and_first_samples_stable():
    st = parse.load_study(study(sampler="random"), samples=9)
    assert st.samples == 9 and st.text is None
    small = expand(study(sampler="random", samples=3)).table
    big = table.expand(st, warn=False).table
    # random sampler: cell c's first draws do not depend on the sample count
    np.testing.assert_array_equal(small[small["cell"] == 2]["r0"].to_numpy(),
                                  big[big["cell"] == 2]["r0"].to_numpy()[:3])


def test_guidance_dt_becomes_steps():
    t = expand(study(grid={"guidance_dt": [0.01, 0.05, 0.2]})).table
    assert t.groupby("cell")["guidance_period_steps"].first().tolist() == [1, 5, 20]


def test_fingerprint_ignores_name_and_description():
    a = parse.load_study(study())
    b = parse.load_study(study(name="other", description="x", chunk=3))
    c = parse.load_study(study(seed=99))
    assert a.fingerprint() == b.fingerprint() != c.fingerprint()


def test_toml_dump_round_trip():
    raw = study(**{"grid": {"a_lat_max": [5.0, math.inf], "disturbance.amp_scale": [0.0, 1.0]},
                   "base__target": {"body_hold": 2.0}, "description": 'quote " and é'})
    raw["target"].pop("body_hold")
    text = toml_io.dumps_toml(raw, header="hdr")
    back = tomllib.loads(text)
    assert back == raw
    assert parse.load_study(back).fingerprint() == parse.load_study(raw).fingerprint()


# Study fingerprints computed before the study package was split into modules: a run
# directory is resumed only by a study with its fingerprint, so these never change.
EDGE = {"seed": 3, "samples": 4, "sampler": "sobol", "sim": {"tf": 1.0},
        "base": {"scenario": "MT", "plant": "uncertain", "a_lat_max": math.inf, "K2": 25.0,
                 "p_P0": [1.0, 2.0, 3.0]},
        "target": {"family": "random_accel", "body_amax": 1.0,
                   "body_amax_scale": {"dist": "uniform", "low": 0.5, "high": 1.5}},
        "disturbance": {"rand_amp": [0.1, 0.2, 0.3]},
        "grid": {"a_r_max": [5.0, math.inf], "guidance_dt": [0.01, 0.02]},
        "dispersion": {"psi0": {"dist": "normal", "mean": 0.0, "std": 0.3},
                       "theta0": {"dist": "truncnormal", "mean": 0.0, "std": 0.2, "low": -0.5,
                                  "high": 0.5}}}
# Issue 24 gave the LHS studies `replicates` (a valid interval): their fingerprints changed.
FINGERPRINTS = {"actuator_limits": "04ef2b558919148f", "autopilot_lag": "218f1accc3e9ec44",
                "default": "ee94d7a702ba19fc", "disturbance_amplitude": "b3eba799f3d0b59f",
                "gain_grid_k1_k2": "9ef7716f98b2d3eb", "paper_mt_dispersion": "c4f6b8f645ade380",
                "quadrotor_wind": "97e8f7d7ea2d20b7",
                "guidance_rate_conventions": "099ca079055aea38",
                "guidance_rate_exact_sign": "e89ca0aee4c7a475",
                "correlated_maneuver": "f6e8bc7e2b09a874"}


def test_fingerprints_are_stable():
    """Fixed inf (spelled Infinity), grid inf and untruncated normals ("inf"), as before."""
    assert parse.load_study(copy.deepcopy(EDGE)).fingerprint() == "ae6c84b7f9978693"
    assert parse.load_study(study()).fingerprint() == "84f2af94f72f51d4"
    for name, fp in FINGERPRINTS.items():
        path = ROOT / "studies" / f"{name}.toml"
        if path.exists():
            assert parse.load_study(path).fingerprint() == fp, name


def test_schema_is_the_dataclass_fields():
    """Every field of every parameter group is a parameter (in field order) or kept at its
    default; columns and pytrees convert both ways."""
    import dataclasses

    from jaxguide.model import scenarios

    seen = []
    for group, cls in schema.GROUPS:
        for f in dataclasses.fields(cls):
            name = schema.public_name(group, f.name)
            if name in schema.NOT_IN_TABLE:
                continue
            p = schema.PARAM_BY_NAME[name]
            assert (p.group, p.field) == (group, f.name)
            seen.append(name)
    fields_in_table = [p.name for p in schema.PARAMS if p.group is not None]
    assert fields_in_table == seen
    extra = {p.name for p in schema.PARAMS if p.group is None}
    assert extra == {"guidance_dt", *schema.SCALES.values()}
    assert len(schema.INPUT_COLUMNS) == len(set(schema.INPUT_COLUMNS))
    # one engagement -> columns -> the same engagement
    import jax

    with jax.enable_x64(True):
        params = scenarios.paper_scenario("MT", plant="uncertain")
        cols = table.param_columns(params, 0.01)
        frame = {c: np.array([v]) for c, v in cols.items()}
        frame["guidance_period_steps"] = np.array([1])
        back = table.params_from_table(frame, host=True)
    for p in schema.PARAMS:
        if p.group is not None:
            np.testing.assert_array_equal(
                np.asarray(getattr(getattr(back, p.group), p.field))[0],
                np.broadcast_to(np.asarray(getattr(getattr(params, p.group), p.field)), (3,))
                if p.comps else np.asarray(getattr(getattr(params, p.group), p.field)), err_msg=p.name)
    assert back.target.profile is None and back.plant_spec.delay.dtype == np.int64


def test_needs_random_inputs():
    t = expand(study()).table
    assert table.needs_random_inputs(t)
    quiet = study(**{"target__body_amax": [0.0, 0.0, 0.0], "disturbance__rand_amp": 0.0})
    plan = expand(quiet)
    assert not table.needs_random_inputs(plan.table) and not plan.config.random_inputs
    # a zero multiplier switches a random maneuver off
    scaled = study(**{"disturbance__rand_amp": 0.0, "target__body_amax_scale": 0.0})
    assert not table.needs_random_inputs(expand(scaled).table)


@pytest.mark.parametrize("path", sorted((ROOT / "studies").glob("*.toml")), ids=lambda p: p.stem)
def test_shipped_studies_validate(path):
    plan = expand(str(path))
    assert len(plan.table) == plan.study.n_cells * plan.study.samples > 0


# ---------------------------------------------------------------- invalid files


@pytest.mark.parametrize("changes, key, words", [
    # unknown keys
    ({"colour": 1}, "colour", "unknown key"),
    ({"sim__tff": 3.0}, "sim.tff", "unknown key"),
    ({"grid__K3": [1.0]}, "grid.K3", "did you mean 'K2'"),
    ({"dispersion__radius": {"dist": "uniform", "low": 1, "high": 2}}, "dispersion.radius", "unknown parameter"),
    ({"target__speed": 2.0}, "target.speed", "unknown key"),
    ({"base__scenario": "XT"}, "base.scenario", "allowed: ST, CVT, MT"),
    ({"base__scenario": None}, "base.scenario", "required"),
    # wrong types
    ({"grid__K2": "abc"}, "grid.K2", "expected a list"),
    ({"grid__K2": [1.0, "x"]}, "grid.K2[1]", "expected a number"),
    ({"grid__K2": [True]}, "grid.K2[0]", "expected a number"),
    ({"base__K1": "0.01"}, "base.K1", "expected a number"),
    ({"base__K1": [0.1, 0.2, 0.3]}, "base.K1", "got a list"),
    ({"base__p_P0": [0.0, 1.0]}, "base.p_P0", "list of 3"),
    ({"seed": 1.5}, "seed", "expected an integer"),
    ({"samples": 0}, "samples", "out of range"),
    ({"sim__tf": "long"}, "sim.tf", "expected a number"),
    ({"sampler": "halton"}, "sampler", "allowed: random, lhs, sobol"),
    ({"base__r0": {"dist": "uniform", "low": 10, "high": 12}}, "base.r0", "belongs in [dispersion]"),
    # empty grid
    ({"grid__K2": []}, "grid.K2", "empty grid axis"),
    ({"grid__K2": {"linspace": [1.0, 2.0, 0]}}, "grid.K2.linspace[2]", "out of range; allowed: 1 <= n"),
    ({"grid": {}}, "grid", "empty [grid]"),
    ({"grid__K2": {"linspace": [1.0, 2.0]}}, "grid.K2.linspace", "[lo, hi, n]"),
    ({"grid__K2": {"logspace": [0.0, 2.0, 3]}}, "grid.K2.logspace", "> 0"),
    ({"grid__K2": {"steps": [1, 2]}}, "grid.K2.steps", "unknown key"),
    ({"grid__K2": [5.0, 5.0]}, "grid.K2", "duplicate"),
    # values out of range
    ({"grid__K2": [-1.0, 5.0]}, "grid.K2", "-1 is out of range"),
    ({"grid__guidance_dt": [0.015]}, "grid.guidance_dt", "multiple of dt"),
    ({"dispersion__guidance_dt": {"dist": "uniform", "low": 0.01, "high": 0.1}}, "dispersion.guidance_dt",
     "cannot be dispersed"),
    ({"base__a_lat_max": 0.0}, "base.a_lat_max", "out of range"),
    # eps(0) = r0 - r_d outside (-a, b)
    ({"dispersion__r0": {"dist": "uniform", "low": 5.0, "high": 20.0}}, "dispersion.r0", "outside (-a, b)"),
    ({"dispersion__r0": {"dist": "normal", "mean": 15.0, "std": 1.0}}, "dispersion.r0", "outside (-a, b)"),
    ({"dispersion__r0": None, "grid__r_d": [12.0, 30.0]}, "base.scenario (MT)", "grid cell 1"),
    ({"dispersion__r0": None, "base__r0": 28.0}, "base.r0", "outside (-a, b)"),
    # bad distributions
    ({"dispersion__theta0": {"dist": "gamma", "k": 2}}, "dispersion.theta0.dist", "unknown distribution"),
    ({"dispersion__theta0": {"dist": "uniform", "low": 1.0, "high": 1.0}}, "dispersion.theta0", "low < high"),
    ({"dispersion__theta0": {"dist": "uniform", "low": 0.0}}, "dispersion.theta0", "needs 'high'"),
    ({"dispersion__theta0": {"dist": "uniform", "low": 0.0, "high": 1.0, "mean": 0.5}},
     "dispersion.theta0.mean", "unknown key"),
    ({"dispersion__theta0": {"dist": "normal", "mean": 0.0, "std": 0.0}}, "dispersion.theta0", "std > 0"),
    ({"dispersion__theta0": {"dist": "normal", "mean": 0.0, "std": 0.1, "low": 50.0, "high": 60.0}},
     "dispersion.theta0", "no probability mass"),
    ({"dispersion__theta0": {"dist": "truncnormal", "mean": 0.0, "std": 0.1}}, "dispersion.theta0",
     "truncnormal needs"),
    ({"dispersion__theta0": {"dist": "uniform", "low": "a", "high": 1.0}}, "dispersion.theta0.low",
     "expected a number"),
    ({"dispersion__theta0": 0.3}, "dispersion.theta0", "expected a distribution table"),
    ({"dispersion__V_P0": {"dist": "normal", "mean": 8.0, "std": 1.0}}, "dispersion.V_P0",
     "truncate the normal"),
    ({"dispersion__K1": {"dist": "uniform", "low": -0.01, "high": 0.01}}, "dispersion.K1", "outside its range"),
    # a value given twice, or outside the target family
    ({"base__K2": 20.0}, "grid.K2", "already set by base.K2"),
    ({"dispersion__target.V_T0": {"dist": "uniform", "low": 0.0, "high": 1.0}}, "dispersion.target.V_T0",
     "already set by target.V_T0"),
    ({"target__family": "stationary"}, "target.body_amax", "not a parameter of target family 'stationary'"),
    ({"target__family": "paper_mt", "target__body_amax": None, "target__body_hold": None,
      "target__V_T0": None, "grid__target.V_T0": [1.0, 2.0]}, "grid.target.V_T0", "family 'paper_mt'"),
])
def test_invalid_study(changes, key, words):
    with pytest.raises(InputError) as exc:
        expand(study(**changes))
    msg = str(exc.value)
    assert msg.startswith(key + ":"), msg
    assert words in msg, msg


def test_expanded_batch_is_validated():
    # a > r_d is a cross-field rule checked by validation.validate on the whole batch
    with pytest.raises(InputError, match=r"^expanded study .*a: exceeds r_d"):
        expand(study(**{"grid": {"a": [5.0, 11.0]}, "base__r_d": 10.0,
                        "dispersion__r0": {"dist": "uniform", "low": 10.5, "high": 12.0}}))


def test_bad_file_and_cli_exit_code(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("seed = 1\n[grid\nK2 = [1]\n")
    with pytest.raises(InputError, match="not valid TOML"):
        parse.load_study(bad)
    with pytest.raises(InputError, match="cannot read"):
        parse.load_study(tmp_path / "missing.toml")
    f = tmp_path / "s.toml"
    f.write_text(toml_io.dumps_toml(study(**{"grid__K2": []})))
    assert cli.main(["sweep", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("jaxguide: error: grid.K2: empty grid axis")
    assert not (tmp_path / "o").exists()


def test_every_shipped_sampling_study_reports_a_valid_interval():
    """Issue 24: a shipped study drawn by LHS has replicates (R >= 2 dividing its samples), so
    its report prints an interval, never "no interval (needs replicates)"; only the
    sensitivity design (Sobol indices, not a failure-rate study) has none."""
    from jaxguide.analysis.cells import Design
    from jaxguide.analysis.intervals import failure_interval
    import pandas as pd

    for path in sorted((ROOT / "studies").glob("*.toml")):
        raw = tomllib.loads(path.read_text())
        design = Design.of(raw)
        if design.sampler in ("saltelli", "morris"):
            continue
        samples = int(raw["samples"])
        rows = pd.DataFrame({"sample": np.arange(samples), "violated": np.arange(samples) % 3 == 0,
                             "nonfinite": False})
        iv = failure_interval(rows["violated"], design.sampler, design.replicate_ids(rows))
        assert iv["method"] != "none" and math.isfinite(iv["upper"]), path.name
