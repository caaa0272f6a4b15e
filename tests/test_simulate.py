"""The simulator: paper scenarios, batching, jit, step-size and precision convergence,
compile reuse, streaming metrics, zero-order-hold guidance, divergence, random inputs.

Tolerances (stated with each test):
* dt-halving (dt = 0.01 → 0.005 s, 40 s, float64): with the boundary layer
  φ = 0.5 m/s, ε-metrics (eps_min, margin_min, r_min, eps_final, eps_ss)
  move < 2e-3 m, eps_max < 0.02 m (it is set in the first steps, where the
  2400 m/s² initial command is least resolved), v_err_final < 2e-3 m/s
  (first order: the speed loop runs through the zero-order hold).  With the
  paper's exact sign (φ = 0) the sliding-mode chatter makes the end-of-run
  ε-metrics depend on dt at the 0.1 m level, so only eps_max and the
  safety margin are checked, the margin to 0.25 m (5 % of a).
* float32 vs float64 (dt = 0.01, 40 s): the same metrics, φ = 0.5: 5e-3 m;
  φ = 0: eps_max 1e-4 m, margin_min 0.25 m.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxguide.model import engagement
from jaxguide.model import guidance
from jaxguide.sim import simulate as integrate
from jaxguide.model import metrics
from jaxguide.model import scenarios
from jaxguide.model import theory
from jaxguide.sim import validation
from jaxguide.model.params import (Bounds, DisturbanceSpec, EngagementParams, Gains, InitialCondition,
                             Limits, SimConfig, TargetSpec)

KEY = jax.random.PRNGKey(0)
EPS_METRICS = ("eps_min", "margin_min", "r_min", "eps_final", "eps_ss")


def run(params, config, key=KEY):
    m, traj = integrate.simulate_jit(key, params, config)
    m = {k: np.asarray(v) for k, v in m.items()}
    return m, (None if traj is None else {k: np.asarray(v) for k, v in traj.items()})


def stack(plist):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *plist)


def assert_tree_close(a, b, rtol, atol=0.0, what=""):
    for k in a:
        np.testing.assert_allclose(np.asarray(a[k], float), np.asarray(b[k], float), rtol=rtol,
                                   atol=atol, equal_nan=True, err_msg=f"{what}{k}")


# --------------------------------------------------------------------------- paper scenarios

PAPER = [(n, p) for n in scenarios.SCENARIOS for p in ("kinematic", "uncertain")]


@pytest.fixture(scope="module")
def paper_metrics():
    """The six paper simulations (dt = 0.01 s, 100 s) with both laws; one compile per law."""
    out = {}
    for law in ("corrected", "as_printed"):
        cfg = SimConfig.from_duration(scenarios.PAPER_TF, 0.01, law=law)
        for name, plant in PAPER:
            out[law, name, plant] = run(scenarios.paper_scenario(name, plant), cfg)[0]
    return out


@pytest.mark.parametrize("name,plant", PAPER)
def test_paper_scenarios_stay_in_the_safe_set(paper_metrics, name, plant):
    m = paper_metrics["corrected", name, plant]
    a, b = 5.0, 15.0
    assert not m["violated"] and not m["nonfinite"]
    assert np.isnan(m["t_violation"])
    assert -a < m["eps_min"] <= m["eps_max"] < b and m["margin_min"] > 0
    assert m["eps_ss"] < 0.5                  # and it converges into a small band
    assert abs(m["v_err_final"]) < (1e-3 if plant == "kinematic" else 1.0)


@pytest.mark.parametrize("name,plant", PAPER)
def test_printed_law_in_paper_scenarios(paper_metrics, name, plant):
    """as_printed: ST and CVT stick at ε* ≈ 5.0167 m (just past the pole at +a); MT, which
    starts at ε(0) = 4.97 m < a and never crosses the pole, converges."""
    m = paper_metrics["as_printed", name, plant]
    assert not m["violated"] and not m["nonfinite"]
    if name == "MT":
        assert m["eps_ss"] < 0.5
    else:
        eps_star = (1 / 30 + np.sqrt(1 / 900 + 100)) / 2
        assert abs(m["eps_ss"] - eps_star) < 2e-3 and abs(m["eps_final"] - eps_star) < 2e-3


# --------------------------------------------------------------------------- batching, jit


def varied_batch(phi=0.2):
    """Six engagements differing in gains, bounds, limits, ICs, target, disturbance, ZOH.

    With the boundary layer φ > 0 the closed loop is Lipschitz; with the exact
    sign a last-bit difference can flip sign(z) in the sliding phase and the
    runs drift apart by K2·dt per flip, so layout comparisons use φ > 0.
    """
    base = scenarios.paper_scenario("CVT", "uncertain", gains=Gains.make(phi=phi))
    return [
        base,
        base.replace(gains=Gains.make(K1=0.004, K2=40.0, phi=0.5),
                     bounds=Bounds.make(a=3.0, b=12.0, r_d=10.0, V_d=5.0)),
        base.replace(init=InitialCondition.make(r0=12.0, gamma_P0=-0.3, chi_P0=0.8, V_P0=3.0)),
        base.replace(target=TargetSpec.make(V_T0=1.0, body_amax=(0.5, 1.0, 1.5), body_hold=0.25)),
        base.replace(limits=Limits.make(a_lat_max=300.0, a_r_max=2.0)),
        base.replace(disturbance=DisturbanceSpec.make(amp=0.5, omega=2.0, rand_amp=0.7, rand_hold=0.3),
                     guidance_period_steps=2),
    ]


def test_batch_equals_loop_of_single_engagements(x64):
    """simulate_batch (SoA layout) = loop of simulate_jit = jax.vmap(simulate), to 1e-9.

    The step and ZOH period are kept inside the fast mode's stability limit
    (0.005 s × 2 < 0.015 s, theory.max_stable_step), φ > 0, and the runs stay
    away from the allocation singularity (min D ≥ 0.01 here).  Beyond the step
    limit (0.01 s × 3), or through D ≈ 1e-5…1e-7 (σ_P → 0, ERRATA item 7), the
    closed loop amplifies last-bit differences of the two layouts (vectorised
    vs scalar code) to O(1) — seen: 13 % in effort, 4 % in a^γ, 34 m/s in v_P
    after 1.5 s — ill-conditioning of the law there, not a batching bug.
    """
    plist = varied_batch()
    cfg = SimConfig.from_duration(1.5, 0.005, save_stride=10, random_inputs=True)
    keys = jax.random.split(jax.random.PRNGKey(3), len(plist))
    mb, tb = integrate.simulate_batch(keys, stack(plist), cfg)
    for i, p in enumerate(plist):
        m, t = run(p, cfg, keys[i])
        assert_tree_close({k: np.asarray(v)[i] for k, v in mb.items()}, m, 1e-9, 1e-9, f"[{i}] ")
        assert_tree_close({k: np.asarray(v)[i] for k, v in tb.items()}, t, 1e-9, 1e-9, f"traj[{i}] ")
    # and jax.vmap of the single-engagement simulator gives the same batch
    mv, _ = jax.jit(jax.vmap(integrate.simulate, (0, 0, None)), static_argnums=2)(keys, stack(plist), cfg)
    assert_tree_close(mv, mb, 1e-9, 1e-9, "vmap ")
    # the engagements really differ
    assert np.unique(np.round(np.asarray(mb["eps_final"]), 6)).size == len(plist)


def test_jit_equals_eager(x64):
    p = scenarios.paper_scenario("MT", "uncertain").replace(guidance_period_steps=2)
    cfg = SimConfig.from_duration(0.12, 0.01, save_stride=4)
    mj, tj = run(p, cfg)
    with jax.disable_jit():
        me, te = integrate.simulate(KEY, p, cfg)
    assert_tree_close({k: np.asarray(v) for k, v in me.items()}, mj, 1e-11, 1e-11, "eager ")
    assert_tree_close({k: np.asarray(v) for k, v in te.items()}, tj, 1e-11, 1e-11, "eager traj ")
    assert tj["t"].shape == (4,) and tj["p_P"].shape == (4, 3)


# --------------------------------------------------------------------------- convergence


CONV_CASES = [("ST", "kinematic"), ("CVT", "uncertain"), ("MT", "kinematic")]


def _conv_metrics(phi, dt, tf=40.0):
    cfg = SimConfig.from_duration(tf, dt)
    return [run(scenarios.paper_scenario(n, pl, gains=Gains.make(phi=phi)), cfg)[0]
            for n, pl in CONV_CASES]


def test_halving_dt_changes_metrics_little(x64):
    for phi in (0.5, 0.0):
        coarse, fine = _conv_metrics(phi, 0.01), _conv_metrics(phi, 0.005)
        for (n, pl), mc, mf in zip(CONV_CASES, coarse, fine):
            what = f"{n}/{pl} phi={phi}"
            assert abs(mc["eps_max"] - mf["eps_max"]) < 0.02, what
            np.testing.assert_allclose(mc["a_chi_peak"], mf["a_chi_peak"], rtol=1e-6, err_msg=what)
            if phi > 0:
                for k in EPS_METRICS:
                    assert abs(mc[k] - mf[k]) < 2e-3, f"{what} {k}: {mc[k]} vs {mf[k]}"
                assert abs(mc["v_err_final"] - mf["v_err_final"]) < 2e-3, what
            else:
                # Exact sign: the settled ε is set by the step-rate chatter, which
                # does not converge with dt; it must stay inside the chatter band
                # of theory.ss_bound_corrected (Δ = 0, h = dt) for both steps.
                band = theory.ss_bound_corrected(0.0, 5.0, 15.0, 0.008, 30.0, 0.0, 0.01)
                assert 0.3 < band < 2.0
                assert abs(mc["margin_min"] - mf["margin_min"]) < band, what
                assert mc["eps_ss"] < band and mf["eps_ss"] < band, what
            assert not mc["violated"] and not mf["violated"]


def test_float64_agrees_with_float32():
    res = {}
    for x64 in (False, True):
        with jax.enable_x64(x64):
            res[x64] = {phi: _conv_metrics(phi, 0.01) for phi in (0.5, 0.0)}
            assert res[x64][0.5][0]["eps_min"].dtype == (np.float64 if x64 else np.float32)
    for phi in (0.5, 0.0):
        for (n, pl), m32, m64 in zip(CONV_CASES, res[False][phi], res[True][phi]):
            what = f"{n}/{pl} phi={phi}"
            assert abs(m32["eps_max"] - m64["eps_max"]) < 1e-4, what
            np.testing.assert_allclose(m32["a_chi_peak"], m64["a_chi_peak"], rtol=1e-5, err_msg=what)
            if phi > 0:
                for k in EPS_METRICS:
                    assert abs(m32[k] - m64[k]) < 5e-3, f"{what} {k}"
                np.testing.assert_allclose(m32["effort"], m64["effort"], rtol=1e-3, err_msg=what)
            else:
                assert abs(m32["margin_min"] - m64["margin_min"]) < 0.25, what


# --------------------------------------------------------------------------- compile reuse


def test_new_values_do_not_recompile():
    """Gains, bounds, limits, ICs, target/disturbance values and the ZOH period are leaves."""
    cfg = SimConfig(dt=0.01, n_steps=17, random_inputs=True)   # a config no other test uses
    variants = [varied_batch(), varied_batch()[::-1],
                [p.replace(guidance_period_steps=4) for p in varied_batch()],
                [p.replace(gains=Gains.make(K1=0.01 * (i + 1))) for i, p in enumerate(varied_batch())]]
    keys = jax.random.split(KEY, 6)
    for fn, calls in ((integrate.simulate_batch, [(keys + i, stack(v)) for i, v in enumerate(variants)]),
                      (integrate.simulate_jit, [(KEY, p) for p in variants[2] + variants[3]])):
        before = fn._cache_size()
        outs = [fn(*calls[0], cfg)[0]["eps_final"]]
        first = fn._cache_size()
        assert first - before <= 1          # the first call compiles (at most once)
        outs += [fn(*c, cfg)[0]["eps_final"] for c in calls[1:]]
        assert fn._cache_size() == first, f"{fn.__name__} recompiled for new values"
        assert not np.allclose(outs[0], outs[-1])       # the values really changed


# --------------------------------------------------------------------------- metrics


def _hermite_crossing(t0, dt, e0, d0, e1, d1, level):
    """First root in (0, 1] of the cubic Hermite interpolant of ε minus ``level``, as a time."""
    h00, h10, h01, h11 = np.array([2, -3, 0, 1]), np.array([1, -2, 1, 0]), np.array([-2, 3, 0, 0]), np.array([1, -1, 0, 0])
    poly = e0 * h00 + d0 * dt * h10 + e1 * h01 + d1 * dt * h11 - np.array([0, 0, 0, level])
    roots = [z.real for z in np.roots(poly) if abs(z.imag) < 1e-9 and -1e-9 <= z.real <= 1 + 1e-9]
    return t0 + dt * min(roots)


def trajectory_metrics(traj, p: EngagementParams, cfg: SimConfig):
    """The metric definitions of jaxguide.model.metrics, recomputed from a stride-1 trajectory."""
    a, b, r_d, V_d = (float(x) for x in (p.bounds.a, p.bounds.b, p.bounds.r_d, p.bounds.V_d))
    K1, dt = float(p.gains.K1), cfg.dt
    rel, v_rel = traj["p_T"] - traj["p_P"], traj["v_T"] - traj["v_P"]
    r = np.linalg.norm(rel, axis=-1)
    rdot = np.sum(v_rel * rel, axis=-1) / r
    eps = r - r_d
    n = cfg.n_steps
    ss_start = int(round((1 - cfg.ss_fraction) * n))
    out = eps <= -a
    out |= eps >= b
    t = traj["t"]
    # the run stops at the first sample outside the set: nothing after it counts
    last = int(out.argmax()) if out.any() else len(t) - 1
    t, eps, r, rdot = t[:last + 1], eps[:last + 1], r[:last + 1], rdot[:last + 1]
    unsettled = np.flatnonzero(~(np.abs(eps) <= metrics.SETTLE_BAND * min(a, b)))
    t_settle = (np.inf if unsettled.size and unsettled[-1] == len(t) - 1 else
                t[unsettled[-1] + 1] if unsettled.size else t[0])
    t_v = np.nan
    if out.any():
        t_v = 0.0 if last == 0 else _hermite_crossing(t[-2], dt, eps[-2], rdot[-2], eps[-1], rdot[-1],
                                                      b if eps[-1] >= b else -a)
    # step-resolution indicators of the samples k >= 1 (jaxguide.model.metrics.resolution_indicator)
    margin = np.minimum(b - eps, eps + a)
    speeds = np.linalg.norm(traj["v_P"][1:last + 1], axis=-1) + np.linalg.norm(traj["v_T"][1:last + 1], axis=-1)
    jump = np.abs(np.diff(r)) / (metrics.JUMP_TOL * speeds * dt)
    turn = np.hypot(traj["a_gamma"][1:last + 1], traj["a_chi"][1:last + 1]) / np.linalg.norm(traj["v_P"][:last], axis=-1)
    turn = np.where(margin[1:] < metrics.NEAR_FRACTION * min(a, b), turn * dt / metrics.TURN_TOL, 0.0)
    c = np.where(eps[1:] > 0, b, a)
    slope = K1 * eps[1:] ** 2 * (5 * eps[1:] ** 2 - 3 * c ** 2)
    rate = dt * np.where(slope > 0, slope / metrics.GROW_EDGE, -slope / metrics.DECAY_EDGE)
    approach = margin[1:] < metrics.APPROACH_TIME * np.abs(rdot[1:])
    resolution = np.max(np.where(approach, 0.0, np.maximum.reduce([jump, turn, rate])), initial=0.0)
    proximity = np.max(np.where(margin[1:] > 0, np.abs(rdot[1:]) * dt / np.where(margin[1:] > 0, margin[1:], 1), 0.0),
                       initial=0.0)
    window = np.abs(eps[ss_start + 1:])
    cmd = slice(1, last + 1)
    return dict(t_settle=t_settle, eps_min=eps.min(), eps_max=eps.max(), eps_final=eps[-1],
                eps_ss=window.mean() if window.size else np.nan,
                eps_ss_max=window.max() if window.size else np.nan,
                margin_min=margin.min(), r_min=r.min(), violated=bool(out.any()), t_violation=t_v,
                v_err_final=np.linalg.norm(traj["v_P"][last]) - V_d,
                a_r_peak=np.abs(traj["a_r"][cmd]).max(), a_gamma_peak=np.abs(traj["a_gamma"][cmd]).max(),
                a_chi_peak=np.abs(traj["a_chi"][cmd]).max(), effort=dt * traj["J"][cmd].sum(),
                nonfinite=False, resolution=resolution, unresolved=resolution > 1,
                proximity=proximity)


@pytest.mark.parametrize("case", ["safe", "violating", "settling"])
def test_streaming_metrics_equal_trajectory_metrics(x64, case):
    p = scenarios.paper_scenario("CVT", "uncertain").replace(
        target=TargetSpec.make(V_T0=2.0, gamma_T0=0.17, chi_T0=0.17, body_amax=(0.5, 1.0, 1.0)))
    if case == "violating":
        # a constant 20 m/s² lateral disturbance against a 5 m/s² lateral limit pushes ε
        # through b = 9.5 m at t ≈ 0.71 s; the limits keep the run finite after that
        p = p.replace(bounds=Bounds.make(b=9.5), limits=Limits.make(a_lat_max=5.0, a_r_max=2.0),
                      disturbance=DisturbanceSpec.make(amp=(0.0, 20.0, 20.0), omega=0.0,
                                                       phase=np.pi / 2))
    tf = 3.0
    if case == "settling":
        # the paper's MT case (kinematic plant) settles into the 0.1·min(a, b) band at t ≈ 7.4 s
        p, tf = scenarios.paper_scenario("MT"), 15.0
    cfg = SimConfig.from_duration(tf, 0.01, save_stride=1, random_inputs=True)
    m, traj = run(p, cfg)
    assert traj["t"].shape == (cfg.n_steps + 1,)
    np.testing.assert_allclose(traj["t"], np.arange(cfg.n_steps + 1) * cfg.dt, atol=1e-12)
    want = trajectory_metrics(traj, p, cfg)
    assert set(m) == set(metrics.METRIC_NAMES)
    assert_tree_close({k: v for k, v in m.items() if k != "t_violation"}, want, 1e-12, 1e-12, f"{case} ")
    np.testing.assert_allclose(m["t_violation"], want["t_violation"], rtol=0, atol=1e-9)
    assert bool(m["violated"]) == (case == "violating") and not m["nonfinite"]
    if case == "violating":
        assert 0.5 < m["t_violation"] < 1.0 and m["eps_max"] > 9.5 and m["margin_min"] < 0
        # stopped at the crossing: the state is frozen there, the last record repeats it
        np.testing.assert_array_equal(traj["p_P"][-1], traj["p_P"][int(np.ceil(m["t_violation"] / 0.01))])
    assert np.isfinite(m["t_settle"]) == (case == "settling"), m["t_settle"]
    # the trajectory-free run (save_stride None) and a stride that does not divide n_steps agree
    for stride in (None, 7):
        cfg2 = SimConfig.from_duration(tf, 0.01, save_stride=stride, random_inputs=True)
        assert_tree_close(run(p, cfg2)[0], m, 1e-12, 1e-12, f"stride={stride} ")


def test_zero_order_hold_guidance_period(x64):
    steps = validation.guidance_period_steps(0.05, 0.01)      # the paper's 20 Hz on dt = 0.01
    assert steps == 5
    p = scenarios.paper_scenario("MT", "kinematic")
    cfg = SimConfig.from_duration(1.0, 0.01, save_stride=1)
    _, held = run(p.replace(guidance_period_steps=steps), cfg)
    _, every = run(p, cfg)
    n = cfg.n_steps
    for k in ("a_r", "a_gamma", "a_chi", "U", "z", "J"):
        # record i ≥ 1 holds the command flown during step i − 1; updates at steps 0, 5, 10, …
        blocks = held[k][1:].reshape(n // steps, steps)
        np.testing.assert_array_equal(blocks, np.repeat(blocks[:, :1], steps, axis=1), err_msg=k)
        if k != "a_r":       # (a_r = −K_v(V_P − V_d) stays ≈ 0 here: V_P(0) = V_d)
            assert np.all(np.diff(blocks[:, 0]) != 0), k
            assert np.count_nonzero(np.diff(every[k][1:])) > n - 5, k
    # each held command is the law evaluated at the state where it was sampled
    for j in range(0, n, steps):
        s = engagement.EngagementState(*(jnp.asarray(held[k][j]) for k in ("p_P", "v_P", "p_T", "v_T")))
        cmd = guidance.guidance(engagement.geometry(s).inputs, p.gains, p.bounds, p.limits)
        np.testing.assert_allclose(held["a_gamma"][j + 1], cmd.a_gamma, rtol=1e-12)
        np.testing.assert_allclose(held["a_chi"][j + 1], cmd.a_chi, rtol=1e-12)
    assert not np.allclose(held["p_P"][-1], every["p_P"][-1])


# --------------------------------------------------------------------------- divergence


def _all_finite_but_t_violation(m):
    """Every metric finite except t_violation (NaN: no violation) and t_settle (inf: not settled)."""
    return all(np.isfinite(m[k]) for k in metrics.METRIC_NAMES if k not in ("t_violation", "t_settle"))


def test_unstable_step_does_not_converge_but_stays_finite():
    """dt = 0.1 s is far above the fast-mode limit (~0.015 s for RK4): no convergence.

    The reaching dynamics are never resolved, so ε stays near ε(0); the speed
    projection (engagement.project_speed) keeps the state finite, where plain
    RK4 used to blow the speed up to Inf.  Divergence to NaN is covered below.
    """
    assert 0.1 > 5 * theory.max_stable_step(0.008, 15.0, "rk4")
    m, _ = run(scenarios.paper_scenario("ST"), SimConfig.from_duration(20.0, 0.1))
    m_ok, _ = run(scenarios.paper_scenario("ST"), SimConfig.from_duration(20.0, 0.01))
    assert not m["nonfinite"] and _all_finite_but_t_violation(m)
    assert m["eps_min"] > 8.5 and m_ok["eps_min"] < 6.0   # eps(0) = 8.97 m
    assert abs(m["v_err_final"]) < 1e-3


@pytest.mark.parametrize("what", ["disturbance", "target"])
def test_nan_state_is_flagged_not_counted_as_a_collision(what):
    """A NaN state (here from NaN/inf inputs validation would reject) sets ``nonfinite`` at once;
    it must not be read as r = 0 (eps_min = −r_d, violated), and metrics keep the last finite values."""
    base = scenarios.paper_scenario("CVT")
    p = (base.replace(disturbance=DisturbanceSpec.make(amp=np.nan)) if what == "disturbance" else
         base.replace(target=TargetSpec.make(sin_amp=(0.0, 1.0, 0.0), sin_omega=(0.0, np.inf, 0.0))))
    for gps in (1, 5):
        m, _ = run(p.replace(guidance_period_steps=gps), SimConfig.from_duration(1.0, 0.01))
        # eps_ss is undefined (NaN, not 0): the state went non-finite before its window had a sample
        finite = [k for k in metrics.METRIC_NAMES
                  if k not in ("t_violation", "eps_ss", "eps_ss_max", "t_settle")]
        assert m["nonfinite"] and all(np.isfinite(m[k]) for k in finite) and np.isnan(m["eps_ss"])
        assert m["t_settle"] == np.inf   # a non-finite state never settles
        assert not m["violated"] and np.isnan(m["t_violation"])
        eps0 = float(base.init.r0 - base.bounds.r_d)
        np.testing.assert_allclose([m["eps_min"], m["eps_max"], m["eps_final"]], eps0, rtol=1e-6)
        assert m["r_min"] > 16.0 and m["effort"] == 0.0
    # in a batch, one NaN engagement leaves the others untouched
    mb, _ = integrate.simulate_batch(jax.random.split(KEY, 3), stack([base, p, base]),
                                     SimConfig.from_duration(1.0, 0.01))
    good, _ = run(base, SimConfig.from_duration(1.0, 0.01))
    assert list(np.asarray(mb["nonfinite"])) == [False, True, False]
    for k in ("eps_final", "effort", "margin_min"):
        np.testing.assert_allclose(np.asarray(mb[k])[[0, 2]], good[k], rtol=1e-5)


# --------------------------------------------------------------------------- random inputs


def test_random_target_reproducible_and_bounded(x64):
    amax = np.array([0.8, 1.5, 2.0])
    p = scenarios.paper_scenario("CVT").replace(
        target=TargetSpec.make(V_T0=2.0, gamma_T0=0.17, chi_T0=0.17, body_amax=amax, body_hold=0.2))
    cfg = SimConfig.from_duration(4.0, 0.01, save_stride=1, random_inputs=True)
    k1, k2 = jax.random.PRNGKey(11), jax.random.PRNGKey(12)
    _, t1 = run(p, cfg, k1)
    _, t1b = run(p, cfg, k1)
    _, t2 = run(p, cfg, k2)
    for k in t1:
        np.testing.assert_array_equal(t1[k], t1b[k], err_msg=k)
    assert np.abs(t1["p_T"][-1] - t2["p_T"][-1]).max() > 0.05
    # the non-random part alone is a straight line at 2 m/s
    _, t0 = run(p.replace(target=TargetSpec.make(V_T0=2.0, gamma_T0=0.17, chi_T0=0.17)), cfg, k1)
    assert np.abs(t1["p_T"][-1] - t0["p_T"][-1]).max() > 0.05
    for traj in (t1, t2):
        dv = np.diff(traj["v_T"], axis=0) / cfg.dt
        # ‖a_T‖ ≤ ‖a_max‖ (radial + lateral re-projected normal to v: each stage is bounded)
        assert np.linalg.norm(dv, axis=1).max() <= np.linalg.norm(amax) * (1 + 1e-9)
        assert np.linalg.norm(dv, axis=1).max() > 0.5 * amax.min()
        # speed changes only through a^r: |d|v|/dt| ≤ a_max^r + |a_lat|² dt / (2V) (lateral
        # acceleration turns v but, over a finite step, lengthens it to second order)
        speed = np.linalg.norm(traj["v_T"], axis=1)
        dspeed = np.diff(speed) / cfg.dt
        slack = (amax[1] ** 2 + amax[2] ** 2) * cfg.dt / (2 * speed.min()) + 1e-9
        assert np.abs(dspeed).max() <= amax[0] + slack
        # and the rest (the turn) is bounded by the lateral limits
        lat = np.sqrt(np.maximum(np.sum(dv**2, 1) - dspeed**2, 0))
        assert lat.max() <= np.hypot(amax[1], amax[2]) + slack


def test_target_body_acceleration_is_clipped(strict_x64, rng):
    from jaxguide.model import targets
    spec = TargetSpec.make(body_amax=(0.5, 1.0, 2.0), body_bias=(0.4, -3.0, 1.0))
    draws = jnp.asarray(rng.uniform(-1, 1, (500, 3)))
    acc = np.asarray(jax.vmap(lambda u: targets.body_acceleration(spec, u))(draws))
    assert np.all(np.abs(acc) <= np.array([0.5, 1.0, 2.0]) + 1e-15)
    np.testing.assert_allclose(acc[:, 1], -1.0)                       # bias beyond the bound: clipped
    unbiased = np.asarray(jax.vmap(lambda u: targets.body_acceleration(TargetSpec.make(body_amax=(0.5, 1.0, 2.0)), u))(draws))
    np.testing.assert_allclose(unbiased, np.asarray(draws) * np.array([0.5, 1.0, 2.0]), rtol=1e-15)
