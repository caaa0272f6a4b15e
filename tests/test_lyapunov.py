"""Theorem 2: V₂ = V₁(ε) + ½ z², z = ṙ − α, with V₁ = ½[q log(b²/(b²−ε²)) + (1−q) log(a²/(a²−ε²))].

1. Continuous time, at random states: the exact dV₂/dt along the inertial
   motion under the law (jax.jvp of V₂ of the inertial state) equals
   −K1 ε⁴ − K2|z| + Δ z for the corrected law — the proof of Theorem 2.  With
   V₁ as printed (no ½, ERRATA item 6) or with the printed barrier term
   (ERRATA item 1) a cross term B ε z survives.
2. Discrete time, along ideal-plant trajectories of the paper's ST and CVT
   (Δ = 0, P-Kinematic), float64, RK4, dt = 1 ms, 40 s, save_stride = 1:

   * corrected: V₂ falls from 3.4e5 to < 1e-3.  After the first 10 ms its
     step increments never exceed ½(K2 dt)² (× 1.05): the discrete sliding
     mode chatters in a band |z| ≲ K2 dt, and ½ z² can grow by at most
     ½(K2 dt)² per step there.  In the first few steps V₂ rises by up to
     ~0.2 % of V₂(0) (the law starts with a ~2400 m/s² lateral command, a turn
     rate of ~480 rad/s at 5 m/s that a 1 ms zero-order hold does not
     resolve); that rise shrinks by > 2× per halving of dt, so it is
     discretisation, not the law.
   * as_printed: V₂ is non-increasing to the same tolerance but stalls at
     V₂* ≈ 2.04e4 (6 % of V₂(0)): ε sticks at ε* = (1/K2 + √(1/K2² + 4a²))/2
     ≈ 5.0167 m, just above the printed pole at ε = +a = 5 m, with
     z* = −α(ε*) ≈ 202 m/s and ṙ = 0.  Derivation: for ε > a the printed term
     −ε/(a² − ε²) is positive, and ż = −K2 sign(z) − B_printed(ε) ε = 0 at
     ε² − ε/K2 − a² = 0 — a spurious equilibrium of the printed law.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxguide.model import engagement
from jaxguide.model import frames
from jaxguide.model import guidance as G
from jaxguide.sim import simulate as integrate
from jaxguide.model import scenarios
from jaxguide.model.params import Bounds, Gains, Limits, SimConfig

TRANSIENT = 0.01       # s: the unresolved initial turn (see module docstring)
CHATTER = 1.05         # ΔV₂ ≤ CHATTER · ½ (K2 dt)² after the transient


def V1(eps, a, b, half=True):
    v = jnp.where(eps > 0, jnp.log(b**2 / (b**2 - eps**2)), jnp.log(a**2 / (a**2 - eps**2)))
    return 0.5 * v if half else v


def V2_of_state(p_P, v_P, p_T, v_T, gains, bounds, half=True):
    rs = frames.relative_state(p_P, v_P, p_T, v_T)
    eps = rs.r - bounds.r_d
    z = rs.r_dot - G.alpha(eps, gains, bounds)
    return V1(eps, bounds.a, bounds.b, half) + 0.5 * z * z


# --------------------------------------------------------------------------- continuous time


def random_safe_states(rng, n, bounds):
    """Inertial states with ε ∈ (−a, b), away from the frame singularities."""
    u = lambda lo, hi, *shape: rng.uniform(lo, hi, size=(n, *shape))
    a, b, r_d = (float(x) for x in (bounds.a, bounds.b, bounds.r_d))
    r = r_d + u(-a + 0.05, b - 0.05)
    lim = np.deg2rad(75.0)
    th, ps = u(-lim, lim), u(-np.pi, np.pi)
    X = np.stack([np.cos(th) * np.cos(ps), np.cos(th) * np.sin(ps), np.sin(th)], -1)
    p_P = u(-20, 20, 3)
    p_T = p_P + r[:, None] * X

    def vel(V, g, c, pP, pT):
        los, _ = frames.los_frame(pT - pP)
        return frames.velocity_from_angles(V, g, c, los)

    v_P = jax.vmap(vel)(*(jnp.asarray(x) for x in (u(1, 8), u(-lim, lim), u(-np.pi, np.pi), p_P, p_T)))
    v_T = jax.vmap(vel)(*(jnp.asarray(x) for x in (u(0.5, 4), u(-lim, lim), u(-np.pi, np.pi), p_P, p_T)))
    return jnp.asarray(p_P), v_P, jnp.asarray(p_T), v_T, jnp.asarray(u(-3, 3, 3))


def dV2_along_law(state, acc_T_body, gains, bounds, limits, law, half=True):
    """Exact dV₂/dt (jvp) under the law's command, the law's signals, and Δ."""
    def one(p_P, v_P, p_T, v_T, aT):
        s = engagement.EngagementState(p_P, v_P, p_T, v_T)
        g = engagement.geometry(s)
        cmd = G.guidance(g.inputs, gains, bounds, limits, law)
        a_P = frames.body_to_inertial(cmd.body, g.dir_P, g.frame)
        _, XT = frames.unit_velocity(v_T, g.frame)
        dT = frames.direction_in_los(XT, g.frame)
        a_T = frames.body_to_inertial(aT, dT, g.frame)
        V2, dV2 = jax.jvp(lambda *x: V2_of_state(*x, gains, bounds, half),
                          (p_P, v_P, p_T, v_T), (v_P, a_P, v_T, a_T))
        delta = jnp.dot(a_T, g.frame.X)             # Δ = a_T · X_L (ERRATA item 3)
        eps = g.inputs.r - bounds.r_d
        return dict(V2=V2, dV2=dV2, eps=eps, z=cmd.z, delta=delta, D=cmd.D, U=cmd.U,
                    B=G.barrier_term(eps, bounds, "corrected"), Bp=G.barrier_term(eps, bounds, "as_printed"))
    return {k: np.asarray(v) for k, v in jax.vmap(one)(*state, acc_T_body).items()}


@pytest.fixture
def random_case(x64, rng):
    gains, bounds, limits = Gains.make(), Bounds.make(), Limits.make(D_min=1e-8)
    *state, acc_T = random_safe_states(rng, 400, bounds)
    return gains, bounds, limits, tuple(state), acc_T


def _check_identity(out, rhs, what, rtol=1e-9):
    ok = out["D"] > 1e-6                       # the allocation is exact (no guard) there
    assert ok.mean() > 0.95
    scale = 1.0 + np.abs(out["z"]) * (np.abs(out["U"]) + 30.0 + np.abs(out["delta"])) + np.abs(rhs)
    err = np.abs(out["dV2"] - rhs)[ok] / scale[ok]
    assert err.max() < rtol, f"{what}: max scaled error {err.max():.3g}"


@pytest.mark.parametrize("phi", [0.0, 0.5])
def test_dV2dt_is_theorem2_identity_for_corrected_law(random_case, phi):
    """dV₂/dt = −K1 ε⁴ − K2 z·sw(z) + Δ z exactly (sw = sign, or sat(z/φ))."""
    _, bounds, limits, state, acc_T = random_case
    gains = Gains.make(phi=phi)
    out = dV2_along_law(state, acc_T, gains, bounds, limits, "corrected")
    z, e = out["z"], out["eps"]
    sw = np.sign(z) if phi == 0 else np.clip(z / phi, -1, 1)
    rhs = -0.008 * e**4 - 30.0 * z * sw + out["delta"] * z
    _check_identity(out, rhs, "corrected law")
    # with Δ = 0 (target not accelerating) it is negative definite
    out0 = dV2_along_law(state, jnp.zeros_like(acc_T), gains, bounds, limits, "corrected")
    ok = out0["D"] > 1e-6
    assert np.all(out0["dV2"][ok] < 0)


def test_dV2dt_keeps_a_cross_term_for_printed_barrier_or_printed_V1(random_case):
    """ERRATA 1: the printed barrier leaves (B − B_printed) ε z; ERRATA 6: V₁ without ½ leaves B ε z."""
    gains, bounds, limits, state, acc_T = random_case
    out = dV2_along_law(state, acc_T, gains, bounds, limits, "as_printed")
    z, e, dl = out["z"], out["eps"], out["delta"]
    theorem = -0.008 * e**4 - 30.0 * np.abs(z) + dl * z
    cross = (out["B"] - out["Bp"]) * z
    _check_identity(out, theorem + cross, "as_printed with its cross term")
    ok = (out["D"] > 1e-6) & (np.abs(e) > 0.1)
    gap = np.abs(out["dV2"] - theorem)[ok]
    assert np.median(gap / (1 + np.abs(theorem[ok]))) > 1e-3 and gap.max() > 10.0

    out2 = dV2_along_law(state, acc_T, gains, bounds, limits, "corrected", half=False)
    theorem2 = -2 * 0.008 * e**4 - 30.0 * np.abs(z) + dl * z
    _check_identity(out2, theorem2 + out2["B"] * z, "printed V1 with its cross term")
    gap2 = np.abs(out2["dV2"] - theorem2)[ok]
    assert np.median(gap2 / (1 + np.abs(theorem2[ok]))) > 1e-4 and gap2.max() > 1.0


# --------------------------------------------------------------------------- trajectories


def _V2_series(traj, gains, bounds):
    with jax.enable_x64(True):
        V2 = jax.vmap(lambda *x: V2_of_state(*x, gains, bounds))(
            *(jnp.asarray(traj[k]) for k in ("p_P", "v_P", "p_T", "v_T")))
        rs = jax.vmap(frames.relative_state)(*(jnp.asarray(traj[k]) for k in ("p_P", "v_P", "p_T", "v_T")))
        eps = np.asarray(rs.r - bounds.r_d)
        z = np.asarray(rs.r_dot - G.alpha(rs.r - bounds.r_d, gains, bounds))
    return np.asarray(V2), eps, z


@pytest.fixture(scope="module")
def ideal_runs():
    """ST and CVT, P-Kinematic (Δ = 0), both laws: float64, RK4, dt = 1 ms, 40 s, stride 1."""
    out = {}
    with jax.enable_x64(True):
        for law in ("corrected", "as_printed"):
            cfg = SimConfig.from_duration(40.0, 1e-3, save_stride=1, law=law)
            for name in ("ST", "CVT"):
                p = scenarios.paper_scenario(name, "kinematic")
                m, traj = integrate.simulate_jit(jax.random.PRNGKey(0), p, cfg)
                traj = {k: np.asarray(v) for k, v in traj.items()}
                V2, eps, z = _V2_series(traj, p.gains, p.bounds)
                out[law, name] = dict(V2=V2, eps=eps, z=z, t=traj["t"], dt=cfg.dt,
                                      m={k: np.asarray(v) for k, v in m.items()})
    return out


def _increments(run):
    dV = np.diff(run["V2"])
    late = run["t"][1:] > TRANSIENT
    return dV, late


@pytest.mark.parametrize("name", ["ST", "CVT"])
def test_V2_nonincreasing_along_ideal_trajectory_corrected(ideal_runs, name):
    run = ideal_runs["corrected", name]
    V2, dt = run["V2"], run["dt"]
    dV, late = _increments(run)
    tol = CHATTER * 0.5 * (30.0 * dt) ** 2
    assert dV[late].max() <= tol, f"max late increase {dV[late].max():.3g} > {tol:.3g}"
    # the increases that do occur are the sliding-mode chatter: only inside |z| ≲ K2 dt
    inc = late & (dV > 0)
    assert np.all(np.abs(run["z"][:-1][inc]) <= 1.5 * 30.0 * dt)
    # the initial transient: a rise of < 0.5 % of V₂(0) in the first 10 ms
    assert dV[~late].max() < 5e-3 * V2[0]
    # overall: a real decrease, to the sliding surface and ε → small
    assert V2[0] > 3e5 and V2[-1] < 1e-3 and abs(run["eps"][-1]) < 0.5
    assert not run["m"]["violated"] and not run["m"]["nonfinite"]


@pytest.mark.parametrize("name", ["ST", "CVT"])
def test_V2_stalls_at_spurious_equilibrium_for_printed_law(ideal_runs, name):
    """as_printed: V₂ does not increase (after the transient) but stalls at V₂(ε*, z*) > 0."""
    run = ideal_runs["as_printed", name]
    V2, dt = run["V2"], run["dt"]
    dV, late = _increments(run)
    assert dV[late].max() <= CHATTER * 0.5 * (30.0 * dt) ** 2
    K2, a, b, K1 = 30.0, 5.0, 15.0, 0.008
    eps_star = (1 / K2 + np.sqrt(1 / K2**2 + 4 * a * a)) / 2
    z_star = (b * b - eps_star**2) * K1 * eps_star**3            # = −α(ε*)
    V2_star = 0.5 * np.log(b * b / (b * b - eps_star**2)) + 0.5 * z_star**2
    assert abs(eps_star - 5.01669) < 1e-5
    np.testing.assert_allclose(run["eps"][-1], eps_star, atol=1e-4)
    np.testing.assert_allclose(run["z"][-1], z_star, rtol=1e-3)
    np.testing.assert_allclose(V2[-1], V2_star, rtol=1e-3)
    assert V2[-1] > 0.05 * V2[0]               # no convergence: ~6 % of V₂(0) remains
    np.testing.assert_allclose(run["m"]["eps_final"], eps_star, atol=1e-4)
    # and the corrected law converges from the same start
    assert abs(ideal_runs["corrected", name]["m"]["eps_final"]) < 1.0


def test_initial_V2_rise_is_discretisation(x64, ideal_runs):
    """The first-steps rise of V₂ shrinks by > 2× per halving of dt (ST, first 20 ms)."""
    p = scenarios.paper_scenario("ST", "kinematic")
    rises = []
    for dt in (2e-3, 1e-3, 5e-4):
        if dt == 1e-3:        # already simulated (40 s) by the module fixture
            V2 = ideal_runs["corrected", "ST"]["V2"][:21]
        else:
            cfg = SimConfig.from_duration(0.02, dt, save_stride=1)
            _, traj = integrate.simulate_jit(jax.random.PRNGKey(0), p, cfg)
            V2, _, _ = _V2_series({k: np.asarray(v) for k, v in traj.items()}, p.gains, p.bounds)
        rises.append(np.diff(V2).max() / V2[0])
    assert rises[0] > 0, "expected a visible first-step rise at dt = 2 ms"
    assert rises[1] < rises[0] / 2 and rises[2] < rises[1] / 2, rises
