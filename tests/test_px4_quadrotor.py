"""The quadrotor plant against PX4's multicopter controller (jaxguide.sim.hifi).

* defaults are PX4's (MC_ROLL_P 6.5, MC_ROLLRATE_MAX 220 °/s, MPC_THR_MIN 0.12, MPC_THR_MAX 1,
  MPC_TILTMAX_AIR 45°, MPC_ACC_DECOUPLE 1, no drag feed-forward), every one named in the
  module docstring's table and settable from a study;
* the attitude loop without the rate limit is s² + rate_bw s + rate_bw att_p (small-step
  response within 1e-3 of the analytic one with poles 8.17 and 31.8 rad/s);
* the body rate never exceeds att_rate_max (to 1e-6);
* tilt decoupling scales the horizontal specific thrust by 1 + a_up/g (to 1e-5), the
  coupled conversion does not; the vertical demand is met in both;
* the collective thrust floor is thr_min of the max thrust; vertical priority at thr_max.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxguide.model.params import PlantSpec
from jaxguide.sim import hifi
from jaxguide.study import schema

G = 9.81


def test_defaults_are_px4_and_documented_and_sweepable():
    s = PlantSpec.make()
    assert float(s.att_p) == 6.5 and float(s.rate_bw) == 40.0
    np.testing.assert_allclose(float(s.att_rate_max), np.deg2rad(220.0), rtol=1e-6)
    np.testing.assert_allclose([float(s.thr_min), float(s.thr_max)], [0.12, 1.0], rtol=1e-6)
    np.testing.assert_allclose(float(s.tilt_max), np.deg2rad(45.0), rtol=1e-6)
    assert float(s.acc_decouple) == 1.0 and float(s.drag_ff) == 0.0
    for px4 in ("MC_ROLL_P", "MC_PITCH_P", "MC_ROLLRATE_MAX", "MC_PITCHRATE_MAX", "MPC_THR_MIN",
                "MPC_THR_MAX", "MPC_THR_HOVER", "MPC_TILTMAX_AIR", "MPC_ACC_DECOUPLE"):
        assert px4 in hifi.__doc__, px4
    for name in ("att_p", "rate_bw", "att_rate_max", "thr_min", "thr_max", "acc_decouple",
                 "tilt_max", "thrust_weight", "drag_ff", "jerk_max"):
        assert name in schema.PARAM_BY_NAME, name


def _att_response(spec, step, T=1.0, dt=1e-4):
    """Euler-integrated attitude-loop step response (compiled scan): φ, p and t."""
    def body(att, _):
        d = hifi.att_deriv(att, jnp.asarray(step), jnp.asarray(0.0), spec)
        att = hifi.Att(*(x + dt * dx for x, dx in zip(att, d)))
        return att, (att.phi, att.p)

    n = int(round(T / dt))
    _, (phi, p) = jax.jit(lambda: jax.lax.scan(body, hifi.Att(*(jnp.asarray(0.0),) * 4), None, n))()
    return np.asarray(phi), np.asarray(p), dt * np.arange(1, n + 1)


def test_attitude_loop_poles_without_rate_limit():
    spec = PlantSpec.make(att_rate_max=np.inf)
    phi, _, t = _att_response(spec, 0.01)
    p1, p2 = np.roots([1.0, 40.0, 260.0])
    assert abs(abs(min(abs(p1), abs(p2))) - 8.17) < 0.01
    # step response of two real poles: 1 + (p2 e^{p1 t} - p1 e^{p2 t}) / (p1 - p2)
    exact = 0.01 * (1 + (p2 * np.exp(p1 * t) - p1 * np.exp(p2 * t)) / (p1 - p2))
    np.testing.assert_allclose(phi, exact, atol=1e-3 * 0.01)


def test_body_rate_limited():
    spec = PlantSpec.make()
    _, p, _ = _att_response(spec, np.deg2rad(80.0), T=0.5)
    assert np.abs(p).max() <= np.deg2rad(220.0) * (1 + 1e-6)
    assert np.abs(p).max() > 0.99 * np.deg2rad(220.0)     # the limit acts on an 80° step
    _, p_free, _ = _att_response(PlantSpec.make(att_rate_max=np.inf), np.deg2rad(80.0), T=0.5)
    assert np.abs(p_free).max() > 1.2 * np.deg2rad(220.0)


def test_tilt_decoupling_scales_horizontal_by_vertical_demand():
    a = jnp.asarray([3.0, 0.0, 2.0])
    _, _, F_dec = hifi.thrust_setpoint(a, jnp.zeros(3), PlantSpec.make())
    _, _, F_cpl = hifi.thrust_setpoint(a, jnp.zeros(3), PlantSpec.make(acc_decouple=0.0))
    np.testing.assert_allclose(np.asarray(F_dec), [3.0 * (1 + 2.0 / G), 0.0, G + 2.0], rtol=1e-5)
    np.testing.assert_allclose(np.asarray(F_cpl), [3.0, 0.0, G + 2.0], rtol=1e-5)


def test_thrust_floor_and_vertical_priority():
    spec = PlantSpec.make()
    T, n, _ = hifi.thrust_setpoint(jnp.asarray([0.0, 0.0, -G]), jnp.zeros(3), spec)
    np.testing.assert_allclose(float(T) / 1.5, 0.12 * 2.0 * G, rtol=1e-5)      # 0.24 g
    T, n, F = hifi.thrust_setpoint(jnp.asarray([5.0, 0.0, 15.0]), jnp.zeros(3), spec)
    np.testing.assert_allclose(np.asarray(F), [0.0, 0.0, 2.0 * G], atol=1e-4)   # all to vertical
    # drag feed-forward is off by default: the velocity does not change the set-point
    _, _, F0 = hifi.thrust_setpoint(jnp.asarray([1.0, 0.0, 0.0]), jnp.asarray([5.0, 0.0, 0.0]), spec)
    _, _, F1 = hifi.thrust_setpoint(jnp.asarray([1.0, 0.0, 0.0]), jnp.zeros(3), spec)
    np.testing.assert_array_equal(np.asarray(F0), np.asarray(F1))
