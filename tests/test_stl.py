"""STL requirements: the grammar, the checks, the study file, and the streamed columns."""

from __future__ import annotations

import copy
import dataclasses
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from jaxguide.sim.errors import InputError
from jaxguide.stl import formula as F

ROOT = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------- grammar

@pytest.mark.parametrize("text, canonical", [
    ("always (eps > -a and eps < b)", "(always[0.0, tf] ((eps > (-a)) and (eps < b)))"),
    ("always[30, tf] abs(eps) < 0.5", "(always[30.0, tf] (abs(eps) < 0.5))"),
    ("p_or: eps > 0 or r < 1 and t > 2", None),
    ("eps > 0 or r < 1 and t > 2", "((eps > 0.0) or ((r < 1.0) and (t > 2.0)))"),
    ("eps > 0 implies r < 1 implies t > 2",
     "((eps > 0.0) implies ((r < 1.0) implies (t > 2.0)))"),
    ("eps > 0 -> r < 1", "((eps > 0.0) implies (r < 1.0))"),
    ("(eps + 1) * 2 >= r_d / 3 - 1", "(((eps + 1.0) * 2.0) >= ((r_d / 3.0) - 1.0))"),
    ("not eps > 0 and r < 1", "((not (eps > 0.0)) and (r < 1.0))"),
    ("(r > 8) until[0:5] (abs(eps) <= 1)", "((r > 8.0) until[0.0, 5.0] (abs(eps) <= 1.0))"),
    ("eventually[1.5, 2] ((margin > 1) or rdot < -0.1)",
     "(eventually[1.5, 2.0] ((margin > 1.0) or (rdot < (-0.1))))"),
])
def test_canonical_spelling(text, canonical):
    if canonical is None:
        with pytest.raises(InputError):
            F.parse_formula(text)
        return
    node = F.parse_formula(text)
    assert F.to_text(node) == canonical
    assert F.parse_formula(F.to_text(node)) == node      # the spelling parses back


@pytest.mark.parametrize("formula, words", [
    ("always foo > 1", "unknown signal 'foo'"),
    ("always[0, 200] eps > 0", "longer than the run; allowed: t1 <= tf = 100"),
    ("always[3, 2] eps > 0", "out of range; allowed: 0 <= t0 <= t1 <= tf"),
    ("always eventually[0, 1] eps > 0", "inside another temporal operator"),
    ("eps", "expected a comparison (<, <=, >, >=), found 'end of formula'"),
    ("eps >", "expected a signal"),
    ("always[0 5] eps > 0", "expected ','"),
    ("eps > 0 r < 1", "after a complete formula"),
    ("eps # 1", "unexpected character '#'"),
    ("", "non-empty"),
])
def test_bad_formula_is_one_line_naming_the_requirement(formula, words):
    with pytest.raises(InputError) as exc:
        F.requirement("enclose", formula, 100.0)
    msg = str(exc.value)
    assert msg.startswith("requirement 'enclose' formula: ") and words in msg, msg
    assert "\n" not in msg


def test_requirement_tables_checked():
    ok = {"name": "x", "formula": "always r > 8"}
    for tables, words in [([{"name": "x"}], "requirement[0].formula: required"),
                          ([ok, ok], "repeated"), ([{**ok, "fx": 1}], "unknown key"),
                          ([{**ok, "name": "9x"}], "requirement[0].name"),
                          ([{**ok, "name": "barrier"}], "default requirement"), ({}, "tables")]:
        with pytest.raises(InputError, match=words.replace("[", r"\[").replace("]", r"\]")):
            F.parse_requirements(tables, 10.0)


def test_parsing_needs_no_jax():
    code = ("import sys; from jaxguide.stl import formula as F; F.requirement('x', 'always r > 8', "
            "1.0); assert 'jax' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT,
                   env={"PYTHONPATH": str(ROOT)})


# --------------------------------------------------------------------------- the study

def _raw(**extra):
    from jaxguide.sim.errors import read_toml
    raw, _ = read_toml(ROOT / "studies" / "requirements_mt.toml")
    raw.update(extra)
    return raw


def test_study_requirements_fingerprint_and_config():
    from jaxguide.study.parse import load_study
    raw = _raw()
    st = load_study(copy.deepcopy(raw))
    assert [r.name for r in st.requirements] == ["enclose", "lateral", "speed", "standoff"]
    assert st.config(False).requirements == F.signature(st.requirements)
    bare = {k: v for k, v in raw.items() if k != "requirement"}
    plain = load_study(copy.deepcopy(bare))
    assert plain.config(False).requirements == () and "requirements" not in plain.canonical()
    assert plain.fingerprint() != st.fingerprint()
    # a threshold is part of the fingerprint; spacing is not (the canonical spelling)
    more = copy.deepcopy(raw)
    more["requirement"][3]["formula"] = "always   r>8"
    assert load_study(more).fingerprint() == st.fingerprint()
    more["requirement"][3]["formula"] = "always r > 9"
    assert load_study(more).fingerprint() != st.fingerprint()


def test_bad_requirement_in_study_exits_2(tmp_path):
    text = (ROOT / "studies" / "requirements_mt.toml").read_text().replace(
        "always r > 8", "always[0, 50] rr > 8")
    path = tmp_path / "bad.toml"
    path.write_text(text)
    proc = subprocess.run([sys.executable, "-m", "jaxguide.cli", "sweep", str(path), "--out",
                           str(tmp_path / "out")], capture_output=True, text=True, cwd=ROOT,
                          env={"PYTHONPATH": str(ROOT), "JAXGUIDE_COMPILE_CACHE": "0"}, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    line = proc.stderr.strip()
    assert "\n" not in line and "requirement 'standoff' formula: unknown signal 'rr'" in line


# --------------------------------------------------------------------------- streamed columns

@pytest.mark.parametrize("f64", [False, True], ids=["float32", "float64"])
def test_default_barrier_requirement_is_todays_verdict(f64):
    """The barrier formula, streamed, gives ``violated`` exactly and ``margin_min`` bit for
    bit, which are the columns the sweep derives for it without streaming."""
    from jaxguide.sim import simulate as integrate
    from jaxguide.study.chunks import requirement_columns
    from jaxguide.study.parse import load_study
    from jaxguide.study.table import expand, params_from_table
    with jax.enable_x64(f64):
        plan = expand(load_study(ROOT / "studies" / "near_barrier_mt.toml"), warn=False)
        req = F.signature(F.default_requirements(plan.config.tf))
        cfg = dataclasses.replace(plan.config, requirements=(("streamed", req[0][1]),))
        rows = plan.table.iloc[:32]
        keys = jax.random.split(jax.random.PRNGKey(0), len(rows))
        m = jax.device_get(integrate.simulate_batch(keys, params_from_table(rows), cfg)[0])
    assert m["violated"].any() and not m["violated"].all()
    assert np.array_equal(~m["satisfied.streamed"], m["violated"] | m["nonfinite"])
    derived = requirement_columns(m, plan.config)
    assert np.array_equal(derived["satisfied.barrier"], m["satisfied.streamed"])
    assert np.array_equal(derived["robustness.barrier"], m["robustness.streamed"])
    assert derived["robustness.barrier"].dtype == m["margin_min"].dtype


def test_sweep_columns_bitwise_across_chunks_and_closing_lines():
    from jaxguide.study import runner
    from jaxguide.study.parse import load_study
    from jaxguide.study.table import expand
    raw = _raw(samples=32)
    raw["sim"] = {**raw["sim"], "tf": 31.0}
    plan = expand(load_study(raw), warn=False)
    a = runner.run_plan(plan, chunk=16)
    b = runner.run_plan(plan, chunk=32)
    cols = [c for c in a.columns if c.startswith(("robustness.", "satisfied."))]
    assert cols == [f"{k}.{n}" for n in ("barrier", "enclose", "lateral", "speed", "standoff")
                    for k in ("robustness", "satisfied")]
    for c in cols:
        assert np.array_equal(a[c].to_numpy(), b[c].to_numpy()), c
    s = runner.summarize(a)
    lines = runner.format_summary(s).splitlines()
    rows = {r["name"]: r for r in s["requirements"]}
    assert rows["barrier"]["failures"] == s["failures"]
    for name in ("enclose", "lateral", "speed", "standoff"):
        r = rows[name]
        assert r["failures"] == int((~a[f"satisfied.{name}"]).sum())
        worst = a.loc[a[f"robustness.{name}"].idxmin()]
        assert r["worst_id"] == int(worst["id"])
        assert any(line.startswith(f"requirement {name}: {r['failures']} of 32 fail")
                   for line in lines)
    # the report's requirement table: the same counts, Clopper-Pearson (i.i.d. draws), rerun
    from types import SimpleNamespace

    from jaxguide.analysis import report_requirements
    from jaxguide.analysis.cells import Design
    run = SimpleNamespace(dir=Path("runs/x"), study=raw, meta={})
    tbl = report_requirements.table(run, a, 0.95, Design.of(raw, {})).set_index("requirement")
    for name, r in rows.items():
        assert tbl.loc[name, "k"] == r["failures"] and tbl.loc[name, "worst_id"] == r["worst_id"]
        assert tbl.loc[name, "method"] == "clopper-pearson"
        assert tbl.loc[name, "ci_lo"] <= tbl.loc[name, "p_hat"] <= tbl.loc[name, "ci_hi"]
        assert tbl.loc[name, "rerun"] == f"jaxguide rerun runs/x --id {r['worst_id']} --out runs/x/rerun/{r['worst_id']}"
    assert tbl.loc["standoff", "formula"] == "always r > 8"


def test_certify_counts_the_requirement(tmp_path):
    import pandas as pd

    from jaxguide.analysis import certify
    study = ROOT / "studies" / "requirements_mt.toml"
    with pytest.raises(InputError, match="--requirement: 'nope' is not a requirement of the "
                                         "study; allowed: barrier, enclose, lateral"):
        certify.run_certification(study, tmp_path / "bad", 0.5, 0.9, 32, cell=0,
                                  requirement="nope")
    assert not (tmp_path / "bad").exists()
    cert = certify.run_certification(study, tmp_path / "c", 0.5, 0.9, 32, cell=0, batch=16,
                                     requirement="lateral")
    assert cert["requirement"] == "lateral"
    batches = sorted((tmp_path / "c" / "batches").glob("batch_*/results.parquet"))
    df = pd.concat([pd.read_parquet(p) for p in batches])
    fails = ~df["satisfied.lateral"].to_numpy(bool)
    assert fails.any() and cert["k"] == int(fails[:cert["n"]].sum())


def test_map_counts_the_requirement(tmp_path):
    import pandas as pd

    from jaxguide.analysis import safemap_run
    from jaxguide.study.parse import load_study
    raw = {"seed": 1, "samples": 1, "sim": {"tf": 2.0, "dt": 0.01},
           "base": {"scenario": "MT"}, "grid": {"K1": [0.004, 0.016], "K2": [10.0, 40.0]},
           "requirement": [{"name": "lateral", "formula": "always[1, tf] a_lat <= 3"}]}
    study = load_study(raw)
    with pytest.raises(InputError, match="--requirement: 'nope' is not a requirement"):
        safemap_run.map_spec(study, ("K1", "K2"), 0.5, requirement="nope")
    plain = safemap_run.map_spec(study, ("K1", "K2"), 0.5, coarse=2, depth=0, per_look=16,
                                 looks=1)
    assert "requirement" not in plain.canonical()      # barrier maps keep their settings
    spec = dataclasses.replace(plain, requirement="lateral")
    safemap_run.run_map(study, spec, tmp_path / "m")
    res = pd.read_parquet(tmp_path / "m" / "results.parquet")
    cells = pd.read_parquet(tmp_path / "m" / "cells.parquet")
    fails = (~res["satisfied.lateral"]).groupby(res["cell"]).sum()
    assert fails.sum() > 0 and fails.sum() != (res["status"] != "ok").sum()
    assert int(cells["k"].sum()) == int(fails.sum())
