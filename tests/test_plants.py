"""Higher-fidelity plants and sensors (jaxguide.sim.hifi, jaxguide.sim.sensors): limits, physics, noise.

Tolerances (stated with each test):
* lagged plant with tau = 0 vs the kinematic plant (ST, 10 s, phi = 0.5):
  epsilon metrics within 1e-3 m, v_err within 1e-3 m/s (the vector lag's
  decomposition into a^r and a lateral vector only rounds differently); the
  component lag (SimConfig.lag = "component") with tau = 0 likewise.
* ideal quadrotor (att_p = inf, no drag, thrust/tilt effectively unlimited, no thrust
  floor, no tilt decoupling, commands limited below 0.9 g) vs kinematic: epsilon metrics within 0.05 m, v_err within 0.02 m/s (the
  quadrotor holds its inertial thrust vector over a step, the kinematic plant
  re-projects the held body command at every RK stage: an O(dt) difference).
* lag step response: the exact discretization matches 1 - exp(-t/tau) to 1e-6.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxguide.sim import draws
from jaxguide.sim import hifi as plants_hifi
from jaxguide.sim import sensors
from jaxguide.sim import simulate as integrate
from jaxguide.sim.sitl import sitl_scenario
from jaxguide.model import scenarios
from jaxguide.model.params import Gains, Limits, PlantSpec, SimConfig

KEY = jax.random.PRNGKey(0)
EPS = ("eps_min", "eps_max", "margin_min", "eps_final", "eps_ss")


def run(params, config, key=KEY):
    m, _ = integrate.simulate_jit(key, params, config)
    return {k: np.asarray(v) for k, v in m.items()}


def close(m1, m2, tol_eps, tol_v):
    for k in EPS:
        assert abs(float(m1[k]) - float(m2[k])) < tol_eps, (k, m1[k], m2[k])
    assert abs(float(m1["v_err_final"]) - float(m2["v_err_final"])) < tol_v


def base(spec=None, **kw):
    return scenarios.paper_scenario("ST", gains=Gains.make(phi=0.5), plant_spec=spec, **kw)


@pytest.fixture(scope="module")
def kin():
    return run(base(), SimConfig.from_duration(10.0, 0.01))


@pytest.mark.parametrize("lag", ["vector", "component"])
def test_lagged_zero_tau_is_kinematic(kin, lag):
    m = run(base(PlantSpec.make(tau=0.0)), SimConfig.from_duration(10.0, 0.01, plant="lagged",
                                                                   lag=lag))
    close(m, kin, 1e-3, 1e-3)
    assert not m["violated"]


def test_vector_lag_rotates_with_the_command_and_limits_jerk():
    """The vector lag's state follows a command that turns at constant magnitude without
    shrinking across channels, and its change per step never exceeds jerk_max · dt."""
    tau, dt = 0.1, 0.01
    a = jnp.zeros(3)
    for k in range(400):
        c = 5.0 * jnp.asarray([np.cos(0.5 * k * dt), np.sin(0.5 * k * dt), 0.0])
        a, _ = plants_hifi.lag_update_vector(a, c, tau, jnp.inf, dt)
    # a first-order lag of a phasor: |a| = |c| / sqrt(1 + (w tau)^2) (up to discretization)
    np.testing.assert_allclose(float(jnp.linalg.norm(a)), 5.0 / np.sqrt(1 + 0.05 ** 2), rtol=2e-3)
    a1, _ = plants_hifi.lag_update_vector(jnp.zeros(3), jnp.asarray([30.0, 40.0, 0.0]), 0.0, 100.0, dt)
    np.testing.assert_allclose(np.asarray(a1), [0.6, 0.8, 0.0], rtol=1e-6)


def test_ideal_quadrotor_is_kinematic():
    """Commands kept below the thrust floor's reach (|a| < 0.9 g: a quadrotor cannot push
    down harder than gravity pulls), so only the idealized limits remain."""
    lim = Limits.make(a_lat_max=8.0, a_r_max=0.5)
    kin = run(base(limits=lim), SimConfig.from_duration(10.0, 0.01))
    spec = PlantSpec.make(att_p=np.inf, drag=0.0, thrust_weight=1e4, tilt_max=np.pi / 2 - 1e-6,
                          thr_min=0.0, acc_decouple=0.0)
    m = run(base(spec, limits=lim), SimConfig.from_duration(10.0, 0.01, plant="quadrotor"))
    close(m, kin, 0.05, 0.02)


def test_truth_sensors_with_zero_delay_buffer_match_kinematic(kin):
    m = run(base(PlantSpec.make(delay=0)), SimConfig.from_duration(10.0, 0.01, delay_max=2))
    close(m, kin, 1e-3, 1e-3)


def test_lag_step_response_is_analytic():
    tau, dt = 0.3, 0.01
    a = jnp.zeros(3)
    ys, means = [], []
    for _ in range(200):
        a_new, mean = plants_hifi.lag_update(a, jnp.ones(3), tau, jnp.inf, dt)
        means.append(float(mean[0]))
        a = a_new
        ys.append(float(a[0]))
    t = dt * np.arange(1, 201)
    np.testing.assert_allclose(ys, 1 - np.exp(-t / tau), atol=1e-6)
    # the step is flown with the exact mean of the continuous response over it
    exact_mean = 1 - tau / dt * (np.exp(-(t - dt) / tau) - np.exp(-t / tau))
    np.testing.assert_allclose(means, exact_mean, atol=1e-5)


def test_lag_rate_limit():
    a, _ = plants_hifi.lag_update(jnp.zeros(3), jnp.full(3, 10.0), 0.0, jnp.full(3, 50.0), 0.01)
    np.testing.assert_allclose(np.asarray(a), 0.5, rtol=1e-6)


def test_hover_thrust_equals_weight():
    spec = PlantSpec.make()
    T, n, _ = plants_hifi.thrust_setpoint(jnp.zeros(3), jnp.zeros(3), spec)
    np.testing.assert_allclose(float(T), 1.5 * 9.81, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(n), [0.0, 0.0, 1.0], atol=1e-7)
    phi, theta = plants_hifi.attitude_from_direction(n)
    assert abs(float(phi)) < 1e-7 and abs(float(theta)) < 1e-7


def test_tilt_and_thrust_limits_respected():
    spec = PlantSpec.make(tilt_max=np.deg2rad(35.0))
    a = jnp.asarray(np.random.default_rng(0).normal(scale=30.0, size=(3, 2000)))
    T, n, _ = plants_hifi.thrust_setpoint(a, jnp.zeros((3, 2000)), spec)
    phi, theta = plants_hifi.attitude_from_direction(n)
    tilt = np.asarray(plants_hifi.tilt_angle(phi, theta))
    assert tilt.max() <= np.deg2rad(35.0) + 1e-5
    assert np.asarray(T).max() <= 2.0 * 1.5 * 9.81 * (1 + 1e-6)
    # the body z axis the attitude setpoint produces is the thrust direction
    np.testing.assert_allclose(np.asarray(plants_hifi.body_z(phi, theta)), np.asarray(n), atol=1e-5)


def test_simulated_tilt_stays_near_limit():
    """The closed PX4 attitude loop (poles 8.2 and 31.8 rad/s, no overshoot) keeps the achieved
    tilt near its limit."""
    spec = PlantSpec.make(tilt_max=np.deg2rad(35.0))
    p = sitl_scenario("CVT", spec=spec)
    cfg = SimConfig.from_duration(10.0, 0.01, plant="quadrotor")

    @jax.jit
    def tilts():
        carry, step = integrate.make_step(*draws.key_words(KEY), p, cfg)

        def body(c, k):
            c, _ = step(c, k)
            att = c[3]["att"]
            return c, plants_hifi.tilt_angle(att.phi, att.theta)

        return jax.lax.scan(body, carry, jnp.arange(1000, dtype=jnp.int32))[1]

    tilt = np.asarray(tilts())
    assert tilt.max() <= np.deg2rad(35.0) * 1.05
    assert tilt.max() > np.deg2rad(30.0)      # the limit is actually reached


def test_noise_bounded_and_reproducible():
    spec = PlantSpec.make(noise_r=0.2, noise_ang=np.deg2rad(1.0))
    skey = draws.stream_key(*draws.key_words(KEY), 2)
    u = draws.uniform_draw(skey, jnp.arange(5000))
    p_rel = jnp.broadcast_to(jnp.asarray([10.0, 5.0, 2.0])[:, None], (3, 5000))
    z = sensors.measure(p_rel, spec, u)
    dr = np.asarray(jnp.linalg.norm(z, axis=0)) - float(np.linalg.norm([10.0, 5.0, 2.0]))
    assert np.abs(dr).max() <= 0.2 + 1e-4 and np.abs(dr).max() > 0.15
    ang = np.arccos(np.clip(np.asarray((z * p_rel).sum(0) / jnp.linalg.norm(z, axis=0)
                                       / jnp.linalg.norm(p_rel, axis=0)), -1, 1))
    assert ang.max() <= np.sqrt(2) * np.deg2rad(1.0) + 1e-4
    cfg = SimConfig.from_duration(10.0, 0.01, sensors="filtered", delay_max=2)
    p = sitl_scenario("MT", spec=PlantSpec.make(noise_r=0.1, noise_ang=np.deg2rad(0.5),
                                                            delay=1))
    m1, m2 = run(p, cfg), run(p, cfg)
    m3 = run(p, cfg, key=jax.random.PRNGKey(1))
    for k in m1:
        np.testing.assert_array_equal(m1[k], m2[k])
    assert float(m1["eps_final"]) != float(m3["eps_final"])
    assert not m1["nonfinite"] and not m1["violated"]


def test_sitl_cases_stay_in_safe_set():
    """P-SITL-like: quadrotor, 20 Hz ZOH guidance, phi = SITL_PHI, a_lat_max = g tan(45 deg)."""
    cfg = SimConfig.from_duration(scenarios.PAPER_TF, 0.01, plant="quadrotor")
    plist = [sitl_scenario(n) for n in scenarios.SCENARIOS]
    P = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *plist)
    m, _ = integrate.simulate_batch(jax.random.split(KEY, 3), P, cfg)
    m = {k: np.asarray(v) for k, v in m.items()}
    assert not m["violated"].any() and not m["nonfinite"].any()
    assert (m["margin_min"] > 0).all()


def test_cli_simulate_quadrotor_defaults(tmp_path):
    import json

    from jaxguide import cli

    assert cli.main(["simulate", "--scenario", "ST", "--plant", "quadrotor", "--tf", "1",
                     "--out", str(tmp_path)]) == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["plant"] == "quadrotor" and m["guidance_period_steps"] == 5
    assert m["phi"] == 1.0 and abs(m["amax"] - 9.8) < 1e-9  # SITL_PHI > K2 h / 2 = 0.75


@pytest.mark.parametrize("name,plant", [("autopilot_lag", "lagged"), ("quadrotor_wind", "quadrotor")])
def test_plant_studies_expand(name, plant):
    from pathlib import Path

    from jaxguide.study import parse, table

    path = Path(__file__).resolve().parents[1] / "studies" / f"{name}.toml"
    plan = table.expand(parse.load_study(path))
    assert plan.config.plant == plant
    ps = table.params_from_table(plan.table).plant_spec
    n = len(plan.table)
    assert ps.tau.shape == (n,) and ps.wind.shape == (n, 3) and ps.delay.shape == (n,)
    grid = "tau" if plant == "lagged" else "wind_x"
    assert len(np.unique(np.asarray(plan.table[grid]))) > 1
