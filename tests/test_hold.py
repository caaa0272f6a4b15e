"""Command-hold conventions (SimConfig.hold, jaxguide.sim.stepkit.pursuer_actuation).

* ``inertial`` and ``turning`` agree as the guidance period -> 0: on CVT with a boundary
  layer, the largest |Δε| over 10 s shrinks with the period and is below 1e-3 m at one step.
* ``turning`` keeps the held lateral acceleration normal to the velocity and of constant
  magnitude over a hold (to 1e-5 relative); ``inertial`` does not (its projection shrinks).
* a constant held ``turning`` command flies a circle of radius V²/a (to 5e-5 relative over one
  revolution of 14,050 float32 RK4 steps; the same vector held ``inertial`` does not).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxguide.model import engagement, scenarios
from jaxguide.model.params import Gains, Limits, SimConfig
from jaxguide.sim import simulate as integrate
from jaxguide.sim.stepkit import rk4_step
from jaxguide.sim.validation import InputError, validate_config

V0 = jnp.asarray([5.0, 0.0, 0.0])
LAT = jnp.asarray([0.0, 2.0, 1.0])          # |a| = sqrt(5) m/s^2, normal to V0


def _fly_point(act, T, dt=0.001):
    """Integrate a point under one held actuation for T s (RK4 in a compiled scan); the
    positions, velocities and accelerations at the start of every step."""
    def f(t, s):
        return (s[1], engagement.actuate(act, s[1]))

    def step(s, k):
        return rk4_step(f, k * dt, s, dt), (s[0], s[1], engagement.actuate(act, s[1]))

    n = int(round(T / dt))
    _, (ps, vs, accs) = jax.jit(lambda: jax.lax.scan(step, (jnp.zeros(3), V0),
                                                     jnp.arange(n, dtype=jnp.int32)))()
    return np.asarray(ps), np.asarray(vs), np.asarray(accs)


def _turning_act():
    return engagement.Actuation(jnp.asarray(0.0), jnp.zeros(3), engagement.turning(LAT, V0))


def test_turning_keeps_lateral_normal_and_constant():
    _, vs, accs = _fly_point(_turning_act(), 2.0)
    a = np.linalg.norm(LAT)
    np.testing.assert_allclose(np.linalg.norm(accs, axis=1), a, rtol=1e-5)
    cosang = np.sum(accs * vs, axis=1) / np.linalg.norm(vs, axis=1) / a
    assert np.abs(cosang).max() < 1e-5
    # the inertial hold of the same vector, re-projected, loses magnitude as the velocity turns
    _, _, acc_i = _fly_point(engagement.Actuation(jnp.asarray(0.0), LAT), 2.0)
    assert np.linalg.norm(acc_i, axis=1).min() < 0.9 * a


def test_constant_turning_command_flies_a_circle():
    V, a = 5.0, float(np.linalg.norm(LAT))
    R = V * V / a
    T = 2 * np.pi * R / V                            # one revolution
    ps, vs, _ = _fly_point(_turning_act(), T)
    center = R * np.asarray(LAT) / a
    np.testing.assert_allclose(np.linalg.norm(ps - center, axis=1), R, rtol=5e-5)   # float32, 14k steps
    np.testing.assert_allclose(np.linalg.norm(vs, axis=1), V, rtol=1e-5)
    normal = np.cross(np.asarray(V0), np.asarray(LAT))
    assert np.abs(ps @ normal).max() < 1e-4 * R * np.linalg.norm(normal)   # planar


def _max_eps_gap(periods, dt=0.005, tf=10.0):
    p = scenarios.paper_scenario("CVT", gains=Gains.make(phi=1.0), limits=Limits.make(a_lat_max=10.0))
    P = jax.tree_util.tree_map(lambda x: jnp.stack([x] * len(periods)), p)
    P = P.replace(guidance_period_steps=jnp.asarray(periods, dtype=jnp.int32))
    keys = jax.random.split(jax.random.PRNGKey(0), len(periods))
    eps = {}
    for hold in ("inertial", "turning"):
        cfg = SimConfig.from_duration(tf, dt, save_stride=20, hold=hold)
        _, tr = integrate.simulate_batch(keys, P, cfg)
        eps[hold] = np.linalg.norm(np.asarray(tr["p_T"] - tr["p_P"]), axis=-1)
    return np.abs(eps["inertial"] - eps["turning"]).max(axis=1)


def test_inertial_and_turning_agree_as_period_goes_to_zero():
    gaps = _max_eps_gap([8, 4, 2, 1])
    assert np.all(np.diff(gaps) < 0), gaps
    assert gaps[-1] < 1e-3 and gaps[0] > 10 * gaps[-1], gaps


def test_unknown_hold_is_an_input_error():
    with pytest.raises(InputError, match="hold"):
        validate_config(SimConfig(hold="banked"))


def test_hold_is_a_study_key_and_a_cli_flag(tmp_path):
    import json
    from pathlib import Path

    from jaxguide import cli
    from jaxguide.study import parse, table

    path = Path(__file__).resolve().parents[1] / "studies" / "guidance_rate_conventions.toml"
    assert table.expand(parse.load_study(path)).config.hold == "inertial"
    raw = {"base": {"scenario": "ST"}, "sim": {"tf": 1.0, "hold": "turning"}}
    st = parse.parse_study(raw)
    assert st.config(False).hold == "turning"
    assert parse.parse_study({"base": {"scenario": "ST"}}).fingerprint() != st.fingerprint()
    with pytest.raises(InputError, match="sim.hold"):
        parse.parse_study({"base": {"scenario": "ST"}, "sim": {"hold": "banked"}})
    assert cli.main(["simulate", "--scenario", "ST", "--hold", "turning", "--tf", "0.5",
                     "--guidance-dt", "0.05", "--out", str(tmp_path)]) == 0
    assert json.loads((tmp_path / "metrics.json").read_text())["hold"] == "turning"
