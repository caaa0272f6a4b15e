"""The paper's closed-form claims, as functions to test against.

* K2 sufficient condition of Theorem 2 (printed: K2 > |a_max^r| + |a_max^γ| + |a_max^χ|;
  with Δ = a_T·X_L (docs/errata.md item 3) the tighter K2 > sup ||a_T|| suffices).
* The printed steady-state bound (|Δ| / (max(a, b)² K1 K2))^(1/3) (Section III-B).
* The fast mode of the sliding dynamics ε̇ = α(ε) (docs/errata.md, "Numerics"): decaying
  at up to 0.45 K1 c⁴ inside, growing near the barrier at up to 2 K1 c⁴ (the step-size
  rule, :func:`initial_step_rate`).

All take NumPy or JAX arrays and broadcast; the bounds on Δ are computed from
an engagement's own target and disturbance specs.
"""

from __future__ import annotations

import numpy as np

from jaxguide.model.params import EngagementParams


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
    """Bound on |Δ| (target maneuver plus pursuer disturbance), docs/errata.md item 3."""
    return target_accel_bound(params) + disturbance_bound(params)


#: The one name of the paper's sufficient condition on K2, as every message prints it (its
#: value: :func:`k2_threshold`).  ``k2_condition_met_tight`` (the norm bound sup|Δ|, smaller)
#: is a diagnostic column only.
K2_CONDITION = "K2 > Δ̄ (the paper's K2 condition, Δ̄ = Σ|a_T,max| + sup‖d‖)"


def k2_threshold(params: EngagementParams):
    """Δ̄ of :data:`K2_CONDITION`: the paper's bound on |Δ| the condition compares K2 with."""
    return target_accel_bound_printed(params) + disturbance_bound(params)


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


def barrier_rate(K1, c):
    """α'(ε) → 2 K1 c⁴ as ε → c: the growth rate of the sliding dynamics at the barrier, s⁻¹.

    α'(ε) = −K1 ε² (3c² − 5ε²) is positive for ε² > 3c²/5: there errors grow, and a step
    resolves the dynamics only for dt α' ≤ 1 (810 s⁻¹ at K1 = 0.008, b = 15 m: 1.2 ms).
    """
    return 2.0 * K1 * c**4


def initial_step_rate(K1, a, b, eps0, dt):
    """dt × the sliding dynamics' worst rate between r_d and ε₀, as a fraction of what a
    step resolves (> 1: the study's dt cannot resolve these initial conditions).

    On [0, |ε₀|] (c = b above r_d, a below): the decaying side's |α'| (peak 0.45 K1 c⁴ at
    ε² = 3c²/10) against its sampled stability edge 2, and the growing side's α'(ε₀) > 0
    (ε₀² > 3c²/5, up to :func:`barrier_rate`) against 1 — the same normalization as the
    simulator's resolution monitor (:func:`jaxguide.model.metrics.barrier_rate_steps`).
    """
    e2 = np.asarray(eps0, dtype=float) ** 2
    c = np.where(np.asarray(eps0) > 0, b, a)
    c2 = np.asarray(c, dtype=float) ** 2
    peak = np.minimum(e2, 0.3 * c2)
    decaying = K1 * peak * (3 * c2 - 5 * peak)
    growing = np.maximum(K1 * e2 * (5 * e2 - 3 * c2), 0.0)
    return dt * np.maximum(decaying / 2.0, growing)


def max_stable_step(K1, c, integrator: str = "rk4"):
    """Largest step for which the linearized fast mode is stable: 2/λ (Euler), 2.785/λ (RK4)."""
    edge = {"euler": 2.0, "rk4": 2.785}[integrator]
    return edge / fast_mode_rate(K1, c)


def target_speed_bound(params: EngagementParams):
    """An upper bound on the target speed (inf where none holds).

    Without a body-frame maneuver: |V_T0| + |v_offset| + |sin_amp|.  With a
    purely lateral one (a_max^r = 0) and no sinusoid the speed is constant,
    since lateral accelerations are normal to the velocity.  A radial
    maneuver lets the speed drift without bound.
    """
    t = params.target
    amax = np.asarray(t.body_amax)
    base = np.abs(np.asarray(t.V_T0)) + _norm3(t.v_offset)
    v = base + _norm3(t.sin_amp)
    lateral_only = (amax[..., 0] == 0) & (_norm3(t.sin_amp) == 0)
    return np.where(_norm3(amax) > 0, np.where(lateral_only, base, np.inf), v)


def sliding_residual_bound(delta, K2, phi, h):
    """Bound z̄ on the steady-state sliding variable |z| = |ṙ − α|, in m/s.

    The closed loop gives ż = −K2 s(z) − B(ε)ε + Δ with s the switching term.

    * Boundary layer (φ > 0): the fixed point of ż = −K2 z/φ + Δ is
      z = φΔ/K2, so |z_ss| ≤ φ|Δ|/K2 (needs |Δ| < K2 so the layer is entered).
      This holds for the sampled loop z⁺ = z(1 − hK2/φ) + hΔ only when the
      layer is resolved by the sampling, φ ≥ K2 h; a thinner layer acts like
      the exact sign below.
    * Exact sign (φ = 0) sampled with a zero-order hold of period h: z crosses
      0 and overshoots by at most one held step, so it chatters with
      |z| ≲ (K2 + |Δ|) h.  (The continuous-time sliding mode would give z → 0.)

    The printed Δ/K2 is dimensionless while z is in m/s: neither regime
    reproduces it.  The barrier term B(ε)ε = O(ε/c²) is neglected, as in the
    paper.
    """
    delta = np.abs(np.asarray(delta, dtype=float))
    K2, phi, h = (np.asarray(x, dtype=float) for x in (K2, phi, h))
    z_chatter = (K2 + delta) * h
    with np.errstate(divide="ignore", invalid="ignore"):
        z_layer = np.where(phi > 0, phi * delta / K2, np.inf)
    resolved = (phi > 0) & (phi >= K2 * h)
    return np.where(resolved, z_layer, np.maximum(np.where(phi > 0, z_layer, 0.0), z_chatter))


def ss_bound_corrected(delta, a, b, K1, K2, phi, h):
    """A corrected steady-state range-error bound, in m (NaN where none is derived).

    Derivation (docs/errata.md, "The steady-state claim").  On the sliding
    dynamics, ż = −K2 s(z) − B(ε)ε + Δ:

    1. |z_ss| ≤ z̄ (:func:`sliding_residual_bound`): φ|Δ|/K2 in a boundary
       layer sat(z/φ) resolved by the guidance period (φ ≥ K2 h, |Δ| < K2),
       else the chattering amplitude (K2 + |Δ|) h of the exact sign sampled
       with a zero-order hold of period h = guidance_period_steps · dt.
       (z is in m/s; the printed z_ss = Δ/K2 is dimensionally wrong.)
    2. ε̇ = z + α(ε) with α = −K1 (c² − ε²) ε³ and c the ACTIVE bound (b for
       ε > 0, a for ε ≤ 0); ε̇ = 0 gives K1 (c² − ε²) |ε|³ = |z| ≤ z̄.  The
       sign of ε is not known in advance, so c = min(a, b):

           |ε_ss| ≤ ε*,   K1 (min(a,b)² − ε*²) ε*³ = z̄,

       ≈ (z̄ / (K1 min(a,b)²))^(1/3) for ε* ≪ min(a, b).  The printed bound
       uses max(a, b), the optimistic side.  ε* is the smallest root, found
       by bisection on (0, c√(3/5)] where the left side increases; if
       z̄/K1 exceeds its maximum 0.4·0.6^1.5·c⁵ there is no quasi-static
       equilibrium inside the safe set and the result is NaN, as it is for
       |Δ| ≥ K2 (no sliding mode).

    This is a *steady-state* bound: ε̇ = α(ε) ≈ −K1 c² ε³ near 0 converges
    only algebraically, ε(t) ≈ ε0 / √(1 + 2 K1 c² ε0² t), so a finite run's
    trailing mean |ε| can exceed it long after the reaching phase.

    Args:
        delta: bound on |Δ| (target maneuver plus disturbance), m/s².
        a, b: range-error bounds, m.  K1, K2: gains.  phi: boundary-layer
        width (0 = exact sign), m/s.  h: guidance (zero-order-hold) period, s.
    """
    delta = np.abs(np.asarray(delta, dtype=float))
    a, b, K1, K2 = (np.asarray(x, dtype=float) for x in (a, b, K1, K2))
    c = np.minimum(a, b)
    zbar = sliding_residual_bound(delta, K2, phi, h)
    target = zbar / K1
    hi = c * np.sqrt(0.6)
    g_max = (c * c - hi * hi) * hi**3
    lo = np.zeros_like(target * hi)
    top = np.broadcast_to(hi, lo.shape).copy()
    for _ in range(80):
        mid = 0.5 * (lo + top)
        below = (c * c - mid * mid) * mid**3 < target
        lo = np.where(below, mid, lo)
        top = np.where(below, top, mid)
    eps = np.where(target == 0, 0.0, top)
    ok = (delta < K2) & np.isfinite(target) & (target <= g_max)
    return np.where(ok, eps, np.nan)
