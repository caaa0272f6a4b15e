"""The guidance law of Section III: speed law, range law, optimal allocation.

All functions are pure and elementwise; they take only relative quantities
(the law needs no target acceleration).  Law variants:

* ``law="corrected"`` (default) uses the barrier term
  ``[q/(b²−ε²) + (1−q)/(a²−ε²)] ε``, the one the proof of Theorem 2 cancels
  (docs/errata.md item 1); ``law="as_printed"`` uses eq. (ctrl) as printed,
  ``[q/(a²−ε²) + (1−q)/(b²−ε²)] ε``, which has a pole at ε = +a inside the safe
  set when a < b.
* ``Gains.phi == 0`` is the exact ``sign(z)``; ``phi > 0`` the boundary layer
  ``sat(z/phi)``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from jaxguide.model.names import LAWS
from jaxguide.model.params import Bounds, Gains, Limits, LawVariant


class GuidanceInputs(NamedTuple):
    """Relative measurements the law uses.

    Attributes:
        r, r_dot: range and range rate.
        centripetal: rθ̇² + r cos²θ ψ̇² (= |v_rel ⊥ LOS|² / r).
        V_P: pursuer speed.
        cgcx, sgcx, sx: cγ_P cχ_P, sγ_P cχ_P, sχ_P.
    """

    r: jnp.ndarray
    r_dot: jnp.ndarray
    centripetal: jnp.ndarray
    V_P: jnp.ndarray
    cgcx: jnp.ndarray
    sgcx: jnp.ndarray
    sx: jnp.ndarray


class Command(NamedTuple):
    """Guidance output: body-frame commands and the law's internal signals."""

    a_r: jnp.ndarray
    a_gamma: jnp.ndarray
    a_chi: jnp.ndarray
    U: jnp.ndarray       # effective lateral input demanded by eq. (ctrl)
    z: jnp.ndarray       # sliding variable ṙ − α
    J: jnp.ndarray       # allocation cost of the applied (a^γ, a^χ)
    D: jnp.ndarray       # allocation denominator of Theorem 3 (unguarded)

    @property
    def body(self):
        return jnp.stack([self.a_r, self.a_gamma, self.a_chi])


def speed_law(V_P, gains: Gains, bounds: Bounds):
    """Eq. (rad_ctrl): a_P^r = −K_v (V_P − V_d)."""
    return -gains.K_v * (V_P - bounds.V_d)


def switch_q(eps):
    """q(ε) = 1 if ε > 0 else 0 (after eq. (ctrl))."""
    return (eps > 0).astype(eps.dtype)


def active_bound(eps, bounds: Bounds):
    """The bound c the active barrier uses: b for ε > 0, a for ε ≤ 0."""
    return jnp.where(eps > 0, bounds.b, bounds.a)


def alpha(eps, gains: Gains, bounds: Bounds):
    """Stabilizing function, eq. (stab_fcn): α = −(c² − ε²) K1 ε³, c = active bound."""
    c = active_bound(eps, bounds)
    return -(c * c - eps * eps) * gains.K1 * eps**3


def alpha_prime(eps, gains: Gains, bounds: Bounds):
    """dα/dε = −K1 ε² (3c² − 5ε²), continuous at ε = 0 where q switches."""
    c = active_bound(eps, bounds)
    return -gains.K1 * eps * eps * (3.0 * c * c - 5.0 * eps * eps)


def alpha_dot(eps, eps_dot, gains: Gains, bounds: Bounds):
    """α̇ = α'(ε) ε̇ (analytic; ε̇ = ṙ since r_d is constant)."""
    return alpha_prime(eps, gains, bounds) * eps_dot


def barrier_term(eps, bounds: Bounds, law: LawVariant = "corrected"):
    """B(ε) ε, the last term of eq. (ctrl).

    corrected:  [q/(b²−ε²) + (1−q)/(a²−ε²)] ε — ∂V₁/∂ε for
    V₁ = ½[q log(b²/(b²−ε²)) + (1−q) log(a²/(a²−ε²))] (docs/errata.md items 1, 6).
    as_printed: [q/(a²−ε²) + (1−q)/(b²−ε²)] ε.
    """
    a2, b2, e2 = bounds.a**2, bounds.b**2, eps * eps
    pos = eps > 0
    if law == "corrected":
        den = jnp.where(pos, b2 - e2, a2 - e2)
    elif law == "as_printed":
        den = jnp.where(pos, a2 - e2, b2 - e2)
    else:
        raise ValueError(f"law: unknown variant {law!r}; allowed: {', '.join(LAWS)}")
    return eps / den


def switching(z, phi):
    """sign(z) for phi = 0, the boundary layer sat(z/phi) for phi > 0."""
    bl = phi > 0
    return jnp.where(bl, jnp.clip(z / jnp.where(bl, phi, 1.0), -1.0, 1.0), jnp.sign(z))


def range_law(m: GuidanceInputs, a_r, gains: Gains, bounds: Bounds, law: LawVariant = "corrected"):
    """Effective lateral input U of eq. (ctrl), and the sliding variable z.

    U = −(rθ̇² + r cos²θ ψ̇²) − K_v(V_P − V_d) cγ_P cχ_P + α̇ − K2 sign(ṙ − α) − B(ε)ε.
    The third term is written as ``+ a_r cγ_P cχ_P`` with the commanded a_r
    (equal to it when a_r is unlimited) so that a radial limit is compensated
    with the radial command actually flown.
    """
    eps = m.r - bounds.r_d
    z = m.r_dot - alpha(eps, gains, bounds)
    U = (-m.centripetal + a_r * m.cgcx + alpha_dot(eps, m.r_dot, gains, bounds)
         - gains.K2 * switching(z, gains.phi) - barrier_term(eps, bounds, law))
    return U, z


def allocate(U, sgcx, sx, gains: Gains, D_min):
    """Optimal allocation of Theorem 3.

    a^γ = sγcχ w1² U / D,  a^χ = sχ w2² U / D,  D = (sγcχ)² w1² + sχ² w2²,
    the minimum-J solution of U = sγcχ a^γ + sχ a^χ.

    Guard: D vanishes when the pursuer flies along the LOS (γ_P = 0 and
    χ_P ∈ {0, π}; docs/errata.md item 7) and the constraint then has no bounded
    solution.  D is floored at ``D_min``: exact for D ≥ D_min; below it the
    commands stay bounded by |U| max(w)/√D_min and fall to zero with √D, so
    the achieved U is U·D/D_min — a documented loss of authority, not a NaN.
    """
    w1s, w2s = gains.w1**2, gains.w2**2
    D = sgcx * sgcx * w1s + sx * sx * w2s
    k = U / jnp.maximum(D, D_min)
    return sgcx * w1s * k, sx * w2s * k, D


def limit_lateral(a_gamma, a_chi, a_lat_max):
    """Scale (a^γ, a^χ) to norm ≤ a_lat_max, keeping its direction (and U's sign)."""
    n = jnp.sqrt(a_gamma * a_gamma + a_chi * a_chi)
    # = minimum(1, a_lat_max / n) bit for bit (n > L iff L/n < 1 up to rounding to 1),
    # written with a double where so reverse mode gets 0, not 0·inf = NaN, for L = inf.
    over = n > a_lat_max
    s = jnp.where(over, a_lat_max / jnp.where(over, n, 1.0), 1.0)
    return a_gamma * s, a_chi * s


def allocation_cost(a_gamma, a_chi, gains: Gains):
    """J = sqrt((a^γ/w1)² + (a^χ/w2)²) (Section III-C)."""
    return jnp.sqrt((a_gamma / gains.w1) ** 2 + (a_chi / gains.w2) ** 2)


def guidance(m: GuidanceInputs, gains: Gains, bounds: Bounds, limits: Limits,
             law: LawVariant = "corrected") -> Command:
    """The full law: speed law, range law, allocation, then optional limits."""
    a_r = jnp.clip(speed_law(m.V_P, gains, bounds), -limits.a_r_max, limits.a_r_max)
    U, z = range_law(m, a_r, gains, bounds, law)
    a_g, a_c, D = allocate(U, m.sgcx, m.sx, gains, limits.D_min)
    a_g, a_c = limit_lateral(a_g, a_c, limits.a_lat_max)
    return Command(a_r, a_g, a_c, U, z, allocation_cost(a_g, a_c, gains), D)
