"""Target maneuvers (Section IV scenarios and Monte Carlo families).

A target is a point mass whose inertial acceleration is the sum of
  * the derivative of an inertial sinusoidal velocity
    ``v(t) = sin_amp · sin(sin_omega t + sin_phase)`` (the paper's MT), and
  * body-frame accelerations ``(a^r, a^γ, a^χ)`` in the target's frame F_T
    (built from its velocity and the LOS frame, as for the pursuer), bounded
    per channel by ``body_amax``: |a_T^r| ≤ a_max^r etc. (Section II-A).
Its initial velocity is ``V_T0`` along (γ_T0, χ_T0) in the initial LOS frame,
plus ``v_offset`` plus the sinusoid's value at t = 0.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxguide.model import fastmath

from jaxguide.model import frames
from jaxguide.model.params import TargetSpec


def initial_velocity(spec: TargetSpec, los0: frames.LOSFrame):
    """Target velocity at t = 0 (inertial)."""
    v = frames.velocity_from_angles(spec.V_T0, spec.gamma_T0, spec.chi_T0, los0)
    return v + spec.v_offset + spec.sin_amp * jnp.sin(spec.sin_phase)


def inertial_acceleration(t, spec: TargetSpec):
    """d/dt of the sinusoidal velocity: A ω cos(ω t + φ)."""
    return spec.sin_amp * spec.sin_omega * fastmath.cos(spec.sin_omega * t + spec.sin_phase)


def body_acceleration(spec: TargetSpec, unit_draw):
    """Body-frame accelerations: bias + a_max ⊙ u, clipped to ±a_max.

    ``unit_draw`` is the current uniform draw in [−1, 1]³ (zeros when the
    random part is off).
    """
    return jnp.clip(spec.body_bias + spec.body_amax * unit_draw, -spec.body_amax, spec.body_amax)
