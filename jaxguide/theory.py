"""The paper's closed-form claims, as functions to test against.

* K2 sufficient condition of Theorem 2 (printed: K2 > |a_max^r| + |a_max^γ| + |a_max^χ|;
  with Δ = a_T·X_L (ERRATA item 3) the tighter K2 > sup ||a_T|| suffices).
* The printed steady-state bound (|Δ| / (max(a, b)² K1 K2))^(1/3) (Section III-B).
* The fast mode of the sliding dynamics ε̇ = α(ε) (ERRATA.md, "Numerics").

All take NumPy or JAX arrays and broadcast; the bounds on Δ are computed from
an engagement's own target and disturbance specs.
"""

from __future__ import annotations

import numpy as np

from .params import EngagementParams


def _norm3(x):
    x = np.asarray(x, dtype=float)
    return np.sqrt(np.sum(x * x, axis=-1))


def target_accel_bound(params: EngagementParams):
    """sup ||a_T||: body-frame bounds plus the inertial sinusoid's A ω."""
    t = params.target
    return _norm3(t.body_amax) + _norm3(np.asarray(t.sin_amp) * np.asarray(t.sin_omega))


def target_accel_bound_printed(params: EngagementParams):
    """|a_max^r| + |a_max^γ| + |a_max^χ| (the sum the paper bounds Δ by)."""
    t = params.target
    return (np.sum(np.abs(np.asarray(t.body_amax)), axis=-1)
            + np.sum(np.abs(np.asarray(t.sin_amp) * np.asarray(t.sin_omega)), axis=-1))


def disturbance_bound(params: EngagementParams):
    """sup ||d||: its contribution to the range dynamics is bounded by this norm."""
    d = params.disturbance
    return _norm3(np.abs(np.asarray(d.amp)) + np.abs(np.asarray(d.rand_amp)))


def delta_bound(params: EngagementParams):
    """Bound on |Δ| (target maneuver plus pursuer disturbance), ERRATA item 3."""
    return target_accel_bound(params) + disturbance_bound(params)


def k2_condition_met(params: EngagementParams, printed: bool = True):
    """Whether K2 exceeds the bound on |Δ| (the paper's sufficient condition)."""
    bound = (target_accel_bound_printed(params) if printed else target_accel_bound(params))
    return np.asarray(params.gains.K2) > bound + disturbance_bound(params)


def ss_bound_printed(delta, a, b, K1, K2):
    """The paper's steady-state bound (|Δ| / (max(a, b)² K1 K2))^(1/3), in m."""
    c = np.maximum(a, b)
    return np.cbrt(np.abs(delta) / (c * c * K1 * K2))


def fast_mode_rate(K1, c):
    """max over 0 < ε < c of |α'(ε)| on the decaying side: 0.45 K1 c⁴, s⁻¹.

    α'(ε) = −K1 ε² (3c² − 5ε²) is extremal at ε² = 3c²/10.
    """
    return 0.45 * K1 * c**4


def max_stable_step(K1, c, integrator: str = "rk4"):
    """Largest step for which the linearized fast mode is stable: 2/λ (Euler), 2.785/λ (RK4)."""
    edge = {"euler": 2.0, "rk4": 2.785}[integrator]
    return edge / fast_mode_rate(K1, c)


def target_speed_bound(params: EngagementParams):
    """An upper bound on the target speed when it has no body-frame maneuver (else inf)."""
    t = params.target
    v = np.abs(np.asarray(t.V_T0)) + _norm3(t.v_offset) + _norm3(t.sin_amp)
    return np.where(_norm3(t.body_amax) > 0, np.inf, v)
