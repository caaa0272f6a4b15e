"""The streamed robustness against rtamt, an independent STL monitor, on recorded trajectories.

Each case simulates engagements of a shipped study with a stride-1 trajectory, recomputes
the signals from the recorded state in float64 (NumPy), holds the last folded sample
after the run stopped (the stream's convention, jaxguide.stl.stream), and asks rtamt's
offline discrete-time monitor for the robustness at t = 0 of every requirement.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest

from jaxguide.model.params import SimConfig
from jaxguide.sim import simulate as integrate
from jaxguide.stl import formula as F
from jaxguide.study.parse import load_study
from jaxguide.study.table import expand, params_from_table

rtamt = pytest.importorskip("rtamt")

#: rtamt's offline monitor costs O(samples x window) in Python: short runs at a coarse step.
TF, DT = 6.0, 0.05
#: Every operator: always, eventually, until (windows and the default [0, tf]), and, or,
#: not, implies, a comparison read at t = 0, abs and the arithmetic operators.
FORMULAS = {
    "barrier": F.DEFAULT[1],
    "settle": "always[2, tf] abs(eps) < 0.5 * b",
    "reach": "eventually[0.5, 2] (margin > 1 or rdot < -0.1)",
    "until": "(r > r_d - a / 2) until[0.25, 4] (abs(v_err) <= 0.2)",
    "impl": "not (always[0, 1.5] a_norm < 50) implies eventually[1.5, 5] a_lat <= 20 + t",
    "now": "eps < 0.9 * b and eventually[3, tf] (a_r + 1) * 2 > -40",
    "lat": "always[0.5, tf] a_lat <= 20",
}
STUDIES = ("paper_mt_dispersion", "near_barrier_mt")
ROWS = 3


def _rt_text(node, tf: float) -> str:
    """rtamt's spelling of an AST (signals prefixed s_; windows [t0:t1])."""
    if isinstance(node, F.Num):
        return repr(node.value)
    if isinstance(node, F.Var):
        return "s_" + node.name
    if isinstance(node, F.Neg):
        return f"(0 - {_rt_text(node.x, tf)})"
    if isinstance(node, F.Abs):
        return f"abs({_rt_text(node.x, tf)})"
    if isinstance(node, (F.Arith, F.Cmp, F.BoolOp)):
        return f"({_rt_text(node.lhs, tf)} {node.op} {_rt_text(node.rhs, tf)})"
    if isinstance(node, F.Not):
        return f"(not {_rt_text(node.f, tf)})"
    win = f"[{node.t0!r}:{tf if node.t1 is None else node.t1!r}]"
    if node.op == "until":
        return f"({_rt_text(node.f, tf)} until{win} {_rt_text(node.g, tf)})"
    return f"({node.op}{win} {_rt_text(node.f, tf)})"


def _signals(tr: dict, row, dt: float, tf: float = TF) -> dict:
    """Float64 signals of one recorded trajectory, frozen after the first sample outside."""
    rel = tr["p_T"] - tr["p_P"]
    r = np.linalg.norm(rel, axis=1)
    rdot = np.sum((tr["v_T"] - tr["v_P"]) * rel, axis=1) / r
    a, b, r_d = float(row["a"]), float(row["b"]), float(row["r_d"])
    eps = r - r_d
    lat = np.hypot(tr["a_gamma"], tr["a_chi"])
    sig = dict(eps=eps, r=r, rdot=rdot, margin=np.minimum(b - eps, eps + a),
               v_err=np.linalg.norm(tr["v_P"], axis=1) - float(row["V_d"]), a_lat=lat,
               a_r=tr["a_r"], a_norm=np.sqrt(tr["a_r"] ** 2 + lat ** 2),
               t=np.arange(len(r)) * dt)
    out = np.flatnonzero((eps <= -a) | (eps >= b))
    if len(out):
        sig = {k: np.where(np.arange(len(v)) > out[0], v[out[0]], v) for k, v in sig.items()}
    n = len(r)
    sig.update(a=np.full(n, a), b=np.full(n, b), r_d=np.full(n, r_d), tf=np.full(n, tf))
    return sig


def _rtamt_robustness(text: str, sig: dict, dt: float) -> float:
    spec = rtamt.StlDiscreteTimeSpecification()
    for name in sig:
        spec.declare_var("s_" + name, "float")
    spec.set_sampling_period(dt, "s", 0.1)
    spec.spec = text
    spec.parse()
    data = {"time": list(np.arange(len(sig["t"])) * dt)}
    data.update({"s_" + k: [float(x) for x in v] for k, v in sig.items()})
    return float(spec.evaluate(data)[0][1])


def _run(study_name: str, pick=None, tf: float = TF, formulas=FORMULAS):
    study = load_study(f"studies/{study_name}.toml")
    plan = expand(study, warn=False)
    reqs = F.signature(F.requirement(n, f, tf) for n, f in formulas.items())
    cfg = dataclasses.replace(plan.config, dt=DT, n_steps=int(round(tf / DT)),
                              requirements=reqs)
    rows = plan.table.iloc[np.arange(16) % ROWS if pick is None else np.full(16, pick)]
    keys = jax.random.split(jax.random.PRNGKey(study.seed), 16)
    m_fast, _ = integrate.simulate_batch(keys, params_from_table(rows), cfg)
    m, tr = integrate.simulate_batch(keys, params_from_table(rows),
                                     dataclasses.replace(cfg, save_stride=1))
    return rows, cfg, jax.device_get(m), jax.device_get(m_fast), jax.device_get(tr)


@pytest.mark.parametrize("f64", [False, True], ids=["float32", "float64"])
@pytest.mark.parametrize("study_name", STUDIES)
def test_stream_matches_rtamt(study_name, f64):
    with jax.enable_x64(f64):
        rows, cfg, m, m_fast, tr = _run(study_name)
    tol = 1e-9 if f64 else 2e-5
    for i in range(ROWS):
        assert not m["nonfinite"][i]
        sig = _signals({k: np.asarray(v[i], np.float64) for k, v in tr.items()},
                       rows.iloc[i], cfg.dt)
        for name, text in FORMULAS.items():
            want = _rtamt_robustness(_rt_text(F.parse_formula(text), TF), sig, cfg.dt)
            scale = max(1.0, max(float(np.max(np.abs(v))) for v in sig.values()))
            got = float(m[f"robustness.{name}"][i])
            assert abs(got - want) <= tol * scale, (study_name, i, name, got, want)
            # the early-exit program (no trajectory) streams the same robustness
            assert abs(float(m_fast[f"robustness.{name}"][i]) - got) <= tol * scale
            assert bool(m[f"satisfied.{name}"][i]) == (got > 0)


def test_early_exit_holds_the_frozen_sample():
    """A batch whose every run stopped ends its scan early: the windows still open then
    see the frozen last sample (jaxguide.stl.stream.flush), as the full scan does."""
    rows, _, m, _, _ = _run("near_barrier_mt")
    stopped = int(np.flatnonzero(m["violated"][:ROWS])[0])
    tf = 30.0     # 600 steps: early-exit blocks of 300 (jaxguide.sim.simulate.exit_block)
    late = {**FORMULAS, "late": "always[20, tf] eps < 0 or eventually[25, tf] t > 20"}
    rows, cfg, m, m_fast, tr = _run("near_barrier_mt", int(rows.index[stopped]), tf, late)
    assert m["violated"].all() and float(m["t_violation"][0]) < tf / 2
    assert integrate.exit_block(cfg.n_steps) == cfg.n_steps // 2
    sig = _signals({k: np.asarray(v[0], np.float64) for k, v in tr.items()}, rows.iloc[0], cfg.dt,
                   tf)
    for name, text in late.items():
        want = _rtamt_robustness(_rt_text(F.parse_formula(text), tf), sig, cfg.dt)
        assert float(m_fast[f"robustness.{name}"][0]) == float(m[f"robustness.{name}"][0])
        assert abs(float(m[f"robustness.{name}"][0]) - want) <= 2e-5 * max(1.0, abs(want))
