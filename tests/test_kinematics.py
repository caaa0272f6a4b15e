"""The paper's relative kinematics, eqs. (1)–(2) and (eff_Sta2), against the inertial model.

Reference: central finite differences of :func:`jaxguide.model.frames.relative_state`
along the inertial point-mass motion of both vehicles, whose inertial
accelerations are the body-frame accelerations mapped by the frames of
ERRATA.md ("Frames").  All in float64 over 256 random states away from the
coordinate singularities (|θ| < 80°, |γ_i| < 80°, V_i > 0.5 m/s, r > 1 m).

ERRATA items checked here: 2 (sign of the a_P^r term of r̈), 3 (sign of the
a_T^r term of Δ; |Δ| ≤ ‖a_T‖), 4 (eq. (chi_Pdot) divides by V_i, not V_P).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxguide.model import engagement
from jaxguide.model import frames
from jaxguide.model import kinematics
from jaxguide.model.kinematics import RelKinState
from jaxguide.model.params import EngagementParams

N = 256
H = 1e-5          # FD step, s (truncation ~H², rounding ~1e-16/H)
RTOL = 1e-6       # FD agreement: |model − FD| ≤ RTOL (1 + |FD|)
DEG = np.pi / 180.0
ANGLE_FIELDS = {"psi", "chi_P", "chi_T"}   # wrap at ±π


def random_engagements(rng, n=N, lim_deg=80.0, amax=5.0):
    """Random inertial states built from relative variables, plus body accelerations."""
    u = lambda lo, hi, *shape: rng.uniform(lo, hi, size=(n, *shape))
    lim = lim_deg * DEG
    rel = dict(r=u(1.0 + 1e-3, 30.0), theta=u(-lim, lim), psi=u(-np.pi, np.pi),
               V_P=u(0.5 + 1e-3, 10.0), gamma_P=u(-lim, lim), chi_P=u(-np.pi, np.pi),
               V_T=u(0.5 + 1e-3, 10.0), gamma_T=u(-lim, lim), chi_T=u(-np.pi, np.pi))
    p_P = u(-50.0, 50.0, 3)

    def inertial(r, th, ps, VP, gP, cP, VT, gT, cT, pP):
        X = frames.los_direction(th, ps)
        pT = pP + r * X
        los, _ = frames.los_frame(pT - pP)
        return (pP, frames.velocity_from_angles(VP, gP, cP, los), pT,
                frames.velocity_from_angles(VT, gT, cT, los))

    state = jax.vmap(inertial)(*(jnp.asarray(rel[k]) for k in RelKinState._fields), jnp.asarray(p_P))
    acc_P, acc_T = jnp.asarray(u(-amax, amax, 3)), jnp.asarray(u(-amax, amax, 3))
    return rel, state, acc_P, acc_T


def inertial_accel(p_P, v_P, p_T, v_T, acc_body, which):
    """Inertial acceleration of vehicle ``which`` for body-frame (a^r, a^γ, a^χ)."""
    frame, _ = frames.los_frame(p_T - p_P)
    v = v_P if which == "P" else v_T
    _, X = frames.unit_velocity(v, frame)
    return frames.body_to_inertial(acc_body, frames.direction_in_los(X, frame), frame)


def rel_kin(rs: frames.RelativeState) -> RelKinState:
    return RelKinState(*rs[:9])


def fd_along_motion(state, acc_P, acc_T, h=H):
    """Central FD of relative_state along p(t) = p + v t + ½ a t², v(t) = v + a t."""
    p_P, v_P, p_T, v_T = state
    a_P = jax.vmap(inertial_accel, (0, 0, 0, 0, 0, None))(p_P, v_P, p_T, v_T, acc_P, "P")
    a_T = jax.vmap(inertial_accel, (0, 0, 0, 0, 0, None))(p_P, v_P, p_T, v_T, acc_T, "T")

    def at(t):
        return jax.vmap(frames.relative_state)(p_P + v_P * t + 0.5 * a_P * t * t, v_P + a_P * t,
                                               p_T + v_T * t + 0.5 * a_T * t * t, v_T + a_T * t)

    plus, minus = at(h), at(-h)
    out = {}
    for name in frames.RelativeState._fields:
        d = np.asarray(getattr(plus, name)) - np.asarray(getattr(minus, name))
        if name in ANGLE_FIELDS:
            d = (d + np.pi) % (2 * np.pi) - np.pi
        out[name] = d / (2 * h)
    return out


def assert_fd_close(model, fd, what, rtol=RTOL):
    model, fd = np.asarray(model), np.asarray(fd)
    err = np.abs(model - fd) / (1.0 + np.abs(fd))
    assert np.all(np.isfinite(model)), what
    assert err.max() < rtol, f"{what}: max scaled error {err.max():.3g} at sample {err.argmax()}"


@pytest.fixture
def sample(strict_x64, rng):
    rel, state, acc_P, acc_T = random_engagements(rng)
    rs = jax.vmap(frames.relative_state)(*state)
    return rel, state, acc_P, acc_T, rs, rel_kin(rs)


# --------------------------------------------------------------------------- frames


def test_los_and_body_frames_match_errata_definitions(sample):
    rel, state, *_ = sample
    p_P, v_P, p_T, _ = state
    th, ps = rel["theta"], rel["psi"]
    ct, st, cp, sp = np.cos(th), np.sin(th), np.cos(ps), np.sin(ps)
    frame, r = jax.vmap(frames.los_frame)(p_T - p_P)
    np.testing.assert_allclose(r, rel["r"], rtol=1e-12)
    np.testing.assert_allclose(frame.X, np.stack([ct * cp, ct * sp, st], -1), atol=1e-12)
    np.testing.assert_allclose(frame.Y, np.stack([-sp, cp, 0 * sp], -1), atol=1e-12)
    np.testing.assert_allclose(frame.Z, np.stack([-st * cp, -st * sp, ct], -1), atol=1e-12)

    # Body axes from body_to_inertial of unit (a^r, a^γ, a^χ): X_P, Z_P, Y_P of ERRATA.md.
    g, c = rel["gamma_P"][:, None], rel["chi_P"][:, None]
    XL, YL, ZL = (np.asarray(a) for a in frame)
    X_i = np.cos(g) * np.cos(c) * XL + np.cos(g) * np.sin(c) * YL + np.sin(g) * ZL
    Y_i = -np.sin(c) * XL + np.cos(c) * YL
    Z_i = -np.sin(g) * np.cos(c) * XL - np.sin(g) * np.sin(c) * YL + np.cos(g) * ZL
    for unit, axis in (((1.0, 0, 0), X_i), ((0, 1.0, 0), Z_i), ((0, 0, 1.0), Y_i)):
        acc = jnp.broadcast_to(jnp.asarray(unit, jnp.float64), (N, 3))
        got = jax.vmap(inertial_accel, (0, 0, 0, 0, 0, None))(*state, acc, "P")
        np.testing.assert_allclose(got, axis, atol=1e-12)
    np.testing.assert_allclose(X_i, np.asarray(v_P) / rel["V_P"][:, None], atol=1e-12)
    # orthonormal and right-handed: X_i × Y_i = Z_i
    np.testing.assert_allclose(np.cross(X_i, Y_i), Z_i, atol=1e-12)
    np.testing.assert_allclose(np.einsum("ij,ij->i", X_i, Y_i), 0.0, atol=1e-12)


def test_relative_state_recovers_the_relative_variables(sample):
    rel, *_, rs, _ = sample
    for name in RelKinState._fields:
        got, want = np.asarray(getattr(rs, name)), rel[name]
        d = got - want
        if name in ANGLE_FIELDS:
            d = (d + np.pi) % (2 * np.pi) - np.pi
        assert np.abs(d).max() < 1e-9, name


def test_singular_configurations_stay_finite(strict_x64):
    """Vertical LOS, zero velocity, velocity along Z_L: frames fall back, no NaN."""
    vertical = jnp.array([0.0, 0.0, 3.0])
    frame, r = frames.los_frame(vertical)
    M = np.stack([np.asarray(a) for a in frame])
    np.testing.assert_allclose(M @ M.T, np.eye(3), atol=1e-12)
    assert float(r) == 3.0
    speed, X = frames.unit_velocity(jnp.zeros(3), frame)
    assert float(speed) == 0.0 and np.all(np.isfinite(X))
    d = frames.direction_in_los(frame.Z, frame)   # γ = 90°: χ undefined → 0
    assert np.all(np.isfinite(np.asarray(d))) and float(d.cx) == 1.0 and float(d.sx) == 0.0
    rs = frames.relative_state(jnp.zeros(3), jnp.zeros(3), jnp.array([1.0, 2.0, 2.0]), jnp.zeros(3))
    assert np.all(np.isfinite(np.asarray(rs)))


# --------------------------------------------------------------------------- eqs. (1)–(2)


def test_relative_rhs_matches_inertial_finite_differences(sample):
    """Eqs. (1)–(2) (with V_i in eq. (chi_Pdot)) equal d/dt of the inertial motion."""
    _, state, acc_P, acc_T, rs, s = sample
    fd = fd_along_motion(state, acc_P, acc_T)
    rhs = jax.vmap(kinematics.relative_rhs)(s, acc_P, acc_T)
    for name in RelKinState._fields:
        assert_fd_close(getattr(rhs, name), fd[name], f"d{name}/dt")
    # relative_state's LOS rates are eq. (1) evaluated at the same state
    for name, val in zip(("r_dot", "theta_dot", "psi_dot"), jax.vmap(kinematics.los_rates)(s)):
        np.testing.assert_allclose(val, getattr(rs, name), rtol=1e-10, atol=1e-10)


def test_relative_rhs_matches_exact_tangent(sample):
    """Same check with the exact tangent (jax.jvp) of relative_state: agreement to 1e-9."""
    _, state, acc_P, acc_T, _, s = sample
    p_P, v_P, p_T, v_T = state
    a_P = jax.vmap(inertial_accel, (0, 0, 0, 0, 0, None))(*state, acc_P, "P")
    a_T = jax.vmap(inertial_accel, (0, 0, 0, 0, 0, None))(*state, acc_T, "T")
    _, tangent = jax.jvp(jax.vmap(frames.relative_state), (p_P, v_P, p_T, v_T), (v_P, a_P, v_T, a_T))
    rhs = jax.vmap(kinematics.relative_rhs)(s, acc_P, acc_T)
    for name in RelKinState._fields:
        assert_fd_close(getattr(rhs, name), getattr(tangent, name), name, rtol=1e-9)


def test_simulated_model_applies_the_body_frame_accelerations(sample):
    """engagement.hold_body/actuate/derivatives reproduce a = a^r X_i + a^χ Y_i + a^γ Z_i."""
    _, state, acc_P, acc_T, _, _ = sample

    def one(p_P, v_P, p_T, v_T, aP, aT):
        frame, _ = frames.los_frame(p_T - p_P)
        _, XP = frames.unit_velocity(v_P, frame)
        _, XT = frames.unit_velocity(v_T, frame)
        actP = engagement.hold_body(aP, frames.direction_in_los(XP, frame), frame)
        actT = engagement.hold_body(aT, frames.direction_in_los(XT, frame), frame)
        return engagement.derivatives(0.0, engagement.EngagementState(p_P, v_P, p_T, v_T),
                                      actP, actT, EngagementParams.make())  # no inertial target term

    der = jax.vmap(one)(*state, acc_P, acc_T)
    want_P = jax.vmap(inertial_accel, (0, 0, 0, 0, 0, None))(*state, acc_P, "P")
    want_T = jax.vmap(inertial_accel, (0, 0, 0, 0, 0, None))(*state, acc_T, "T")
    np.testing.assert_allclose(der.v_P, want_P, atol=1e-12)
    np.testing.assert_allclose(der.v_T, want_T, atol=1e-12)
    np.testing.assert_allclose(der.p_P, state[1], atol=0)
    # the radial channel changes only the speed: d|v|/dt = a^r
    dspeed = np.einsum("ij,ij->i", np.asarray(state[1]), np.asarray(der.v_P)) / np.linalg.norm(state[1], axis=1)
    np.testing.assert_allclose(dspeed, acc_P[:, 0], atol=1e-12)


def test_guidance_measurements_equal_the_paper_variables(sample):
    """engagement.geometry (trig-free) gives rθ̇² + r cos²θ ψ̇², ṙ and the direction cosines."""
    _, state, _, _, rs, s = sample
    g = jax.vmap(lambda *x: engagement.geometry(engagement.EngagementState(*x)).inputs)(*state)
    np.testing.assert_allclose(g.centripetal, jax.vmap(kinematics.centripetal_term)(s), rtol=1e-10)
    np.testing.assert_allclose(g.r_dot, rs.r_dot, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(g.V_P, rs.V_P, rtol=1e-12)
    gP, cP = np.asarray(rs.gamma_P), np.asarray(rs.chi_P)
    np.testing.assert_allclose(g.cgcx, np.cos(gP) * np.cos(cP), atol=1e-12)
    np.testing.assert_allclose(g.sgcx, np.sin(gP) * np.cos(cP), atol=1e-12)
    np.testing.assert_allclose(g.sx, np.sin(cP), atol=1e-12)


# --------------------------------------------------------------------------- r̈, eq. (eff_Sta2)


def printed_range_accel(s, acc_P, acc_T):
    """Eq. (eff_Sta2) exactly as printed: + a_P^r cγ_P cχ_P and the printed Δ."""
    U = kinematics.effective_input(s.gamma_P, s.chi_P, acc_P)
    return (kinematics.centripetal_term(s) + acc_P[0] * jnp.cos(s.gamma_P) * jnp.cos(s.chi_P)
            + U + printed_delta(s, acc_T))


def printed_delta(s, acc_T):
    """Δ as printed: −a_T^r cγ_T cχ_T − sγ_T cχ_T a_T^γ − sχ_T a_T^χ."""
    return (-acc_T[0] * jnp.cos(s.gamma_T) * jnp.cos(s.chi_T)
            - jnp.sin(s.gamma_T) * jnp.cos(s.chi_T) * acc_T[1] - jnp.sin(s.chi_T) * acc_T[2])


def fd_range_accel(state, acc_P, acc_T):
    return fd_along_motion(state, acc_P, acc_T)["r_dot"]


def test_range_accel_matches_finite_differences(sample):
    """kinematics.range_accel (corrected signs, ERRATA items 2 and 3) equals FD of ṙ."""
    _, state, acc_P, acc_T, _, s = sample
    assert_fd_close(jax.vmap(kinematics.range_accel)(s, acc_P, acc_T),
                    fd_range_accel(state, acc_P, acc_T), "r_ddot")


def test_errata2_printed_sign_of_radial_term_disagrees_with_fd(sample):
    """ERRATA item 2: '+ a_P^r cγ_P cχ_P' is off by exactly 2 a_P^r cγ_P cχ_P."""
    _, state, acc_P, _, _, s = sample
    acc_T = jnp.zeros_like(acc_P)            # isolate the pursuer term
    fd = fd_range_accel(state, acc_P, acc_T)
    printed = np.asarray(jax.vmap(printed_range_accel)(s, acc_P, acc_T))
    term = np.asarray(acc_P[:, 0] * jnp.cos(s.gamma_P) * jnp.cos(s.chi_P))
    np.testing.assert_allclose(printed - fd, 2.0 * term, atol=1e-6)
    big = np.abs(term) > 0.5
    assert big.sum() > N // 4
    assert np.all(np.abs(printed - fd)[big] > 1.0)      # ≫ the FD tolerance


def test_errata3_printed_sign_of_delta_disagrees_with_fd(sample):
    """ERRATA item 3: Δ = a_T · X_L = +a_T^r cγ_T cχ_T − …; the printed −a_T^r is wrong."""
    _, state, acc_P, acc_T, _, s = sample
    a_r_only = acc_T * jnp.array([1.0, 0.0, 0.0])
    zero_P = jnp.zeros_like(acc_P)
    fd = fd_range_accel(state, zero_P, a_r_only)
    corrected = np.asarray(jax.vmap(kinematics.range_accel)(s, zero_P, a_r_only))
    printed_sign = corrected - 2.0 * np.asarray(jax.vmap(kinematics.target_term)(s.gamma_T, s.chi_T, a_r_only))
    printed = np.asarray(jax.vmap(lambda ss, a: kinematics.centripetal_term(ss) + printed_delta(ss, a))(s, a_r_only))
    np.testing.assert_allclose(printed, printed_sign, atol=1e-9)
    assert_fd_close(corrected, fd, "r_ddot with a_T^r only")
    term = np.abs(np.asarray(a_r_only[:, 0] * jnp.cos(s.gamma_T) * jnp.cos(s.chi_T)))
    big = term > 0.5
    assert big.sum() > N // 4 and np.all(np.abs(printed - fd)[big] > 1.0)

    # Δ is the LOS component of the target's inertial acceleration, so |Δ| ≤ ‖a_T‖.
    a_T = jax.vmap(inertial_accel, (0, 0, 0, 0, 0, None))(*state, acc_T, "T")
    frame_X = jax.vmap(lambda pP, pT: frames.los_frame(pT - pP)[0].X)(state[0], state[2])
    delta = np.asarray(jax.vmap(kinematics.target_term)(s.gamma_T, s.chi_T, acc_T))
    np.testing.assert_allclose(delta, np.einsum("ij,ij->i", a_T, frame_X), atol=1e-12)
    assert np.all(np.abs(delta) <= np.linalg.norm(acc_T, axis=1) + 1e-12)


def test_errata4_chi_dot_divides_by_own_speed(sample):
    """ERRATA item 4: eq. (chi_Pdot) with V_P for the target disagrees with FD when V_P ≠ V_T."""
    _, state, acc_P, acc_T, _, s = sample
    fd = fd_along_motion(state, acc_P, acc_T)["chi_T"]
    r_dot, th_dot, ps_dot = jax.vmap(kinematics.los_rates)(s)

    def chi_dot_T(V):   # eq. (chi_Pdot) for the target, dividing by the speed V
        _, _, cd = jax.vmap(kinematics.heading_rates)(V, s.gamma_T, s.chi_T, acc_T, s.theta,
                                                      th_dot, ps_dot)
        return np.asarray(cd)

    own, printed = chi_dot_T(s.V_T), chi_dot_T(s.V_P)
    assert_fd_close(own, fd, "chi_T_dot with V_T")
    expected_gap = np.asarray(acc_T[:, 2] / jnp.cos(s.gamma_T) * (1.0 / s.V_P - 1.0 / s.V_T))
    np.testing.assert_allclose(printed - own, expected_gap, rtol=1e-9, atol=1e-12)
    big = np.abs(expected_gap) > 0.1
    assert big.sum() > N // 4
    assert np.all(np.abs(printed - fd)[big] > 0.05)
