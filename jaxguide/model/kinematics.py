"""The paper's relative kinematics, eqs. (1)–(2), as pure functions.

These equations are the paper's model and the reference the inertial-frame
simulator is checked against (tests/test_kinematics.py); they are *not* what
the simulator integrates.  They divide by ``r cos θ``, ``V_i`` and ``cos γ_i``
and so are singular when the LOS is vertical, a vehicle stops, or a velocity
is normal to the LOS horizontal plane — states a Monte Carlo sweep will meet.
The simulator instead integrates both vehicles' inertial position and velocity
(:mod:`jaxguide.sim.simulate`), which has none of these singularities, and
derives the relative variables from it (:func:`jaxguide.model.frames.relative_state`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp


class RelKinState(NamedTuple):
    """State of eqs. (1)–(2): (r, θ, ψ) and each vehicle's (V, γ, χ)."""

    r: jnp.ndarray
    theta: jnp.ndarray
    psi: jnp.ndarray
    V_P: jnp.ndarray
    gamma_P: jnp.ndarray
    chi_P: jnp.ndarray
    V_T: jnp.ndarray
    gamma_T: jnp.ndarray
    chi_T: jnp.ndarray


def los_rates(s: RelKinState):
    """Eq. (1): ṙ, θ̇, ψ̇ of the LOS."""
    r_dot = (s.V_T * jnp.cos(s.gamma_T) * jnp.cos(s.chi_T)
             - s.V_P * jnp.cos(s.gamma_P) * jnp.cos(s.chi_P))
    theta_dot = (s.V_T * jnp.sin(s.gamma_T) - s.V_P * jnp.sin(s.gamma_P)) / s.r
    psi_dot = ((s.V_T * jnp.cos(s.gamma_T) * jnp.sin(s.chi_T)
                - s.V_P * jnp.cos(s.gamma_P) * jnp.sin(s.chi_P)) / (s.r * jnp.cos(s.theta)))
    return r_dot, theta_dot, psi_dot


def heading_rates(V, gamma, chi, acc_body, theta, theta_dot, psi_dot):
    """Eq. (2) for one vehicle: (V̇, γ̇, χ̇) from body accelerations (a^r, a^γ, a^χ).

    Eq. (chi_Pdot) is printed with V_P in the first term; for vehicle i it is
    V_i (docs/errata.md item 4), which this function uses.
    """
    a_r, a_g, a_c = acc_body[0], acc_body[1], acc_body[2]
    st, ct = jnp.sin(theta), jnp.cos(theta)
    cg, tg = jnp.cos(gamma), jnp.tan(gamma)
    sx, cx = jnp.sin(chi), jnp.cos(chi)
    gamma_dot = a_g / V - psi_dot * st * sx - theta_dot * cx
    chi_dot = a_c / (V * cg) + psi_dot * tg * cx * st - psi_dot * ct - theta_dot * tg * sx
    return a_r, gamma_dot, chi_dot


def relative_rhs(s: RelKinState, acc_P, acc_T) -> RelKinState:
    """Time derivative of the relative state, eqs. (1)–(2)."""
    r_dot, theta_dot, psi_dot = los_rates(s)
    VPd, gPd, cPd = heading_rates(s.V_P, s.gamma_P, s.chi_P, acc_P, s.theta, theta_dot, psi_dot)
    VTd, gTd, cTd = heading_rates(s.V_T, s.gamma_T, s.chi_T, acc_T, s.theta, theta_dot, psi_dot)
    return RelKinState(r_dot, theta_dot, psi_dot, VPd, gPd, cPd, VTd, gTd, cTd)


def centripetal_term(s: RelKinState):
    """r θ̇² + r cos²θ ψ̇², the first two terms of eq. (eff_Sta2)."""
    _, theta_dot, psi_dot = los_rates(s)
    return s.r * theta_dot**2 + s.r * jnp.cos(s.theta) ** 2 * psi_dot**2


def range_accel(s: RelKinState, acc_P, acc_T):
    """r̈ of eq. (eff_Sta2) with the corrected sign of the a_P^r term (docs/errata.md item 2).

    r̈ = rθ̇² + r cos²θ ψ̇² − a_P^r cγ_P cχ_P + U + Δ, with
    U = sγ_P cχ_P a_P^γ + sχ_P a_P^χ and
    Δ = a_T^r cγ_T cχ_T − sγ_T cχ_T a_T^γ − sχ_T a_T^χ (docs/errata.md item 3).
    """
    U = effective_input(s.gamma_P, s.chi_P, acc_P)
    delta = target_term(s.gamma_T, s.chi_T, acc_T)
    return (centripetal_term(s) - acc_P[0] * jnp.cos(s.gamma_P) * jnp.cos(s.chi_P) + U + delta)


def effective_input(gamma_P, chi_P, acc_P):
    """U = sγ_P cχ_P a_P^γ + sχ_P a_P^χ (Section III-B)."""
    return jnp.sin(gamma_P) * jnp.cos(chi_P) * acc_P[1] + jnp.sin(chi_P) * acc_P[2]


def target_term(gamma_T, chi_T, acc_T):
    """Δ = a_T · X_L in the target's body components (docs/errata.md item 3)."""
    return (acc_T[0] * jnp.cos(gamma_T) * jnp.cos(chi_T)
            - jnp.sin(gamma_T) * jnp.cos(chi_T) * acc_T[1] - jnp.sin(chi_T) * acc_T[2])

