"""The inertial-frame point-mass model that the simulator integrates.

State: both vehicles' inertial position and velocity.  Why this state and not
the paper's (r, θ, ψ, V, γ, χ): eqs. (1)–(2) divide by r cosθ, V_i and cosγ_i,
coordinate singularities that random initial conditions and maneuvers reach
(a vertical LOS, a stationary target, a velocity normal to the LOS plane).
The Cartesian state is regular everywhere, its right-hand side needs no
trigonometric call (frames are built from vectors, :mod:`jaxguide.model.frames`),
and the paper's relative variables are recovered exactly from it.  The
relative equations are kept as the paper's model and checked against this one
(tests/test_kinematics.py).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from jaxguide.model import frames, targets
from jaxguide.model.frames import dot, norm
from jaxguide.model.guidance import GuidanceInputs
from jaxguide.model.params import EngagementParams


class EngagementState(NamedTuple):
    """Inertial state; each field a 3-vector of shape ``(3, *batch)`` (:mod:`jaxguide.model.frames`)."""

    p_P: jnp.ndarray  # pursuer position (3,), m
    v_P: jnp.ndarray  # pursuer velocity (3,), m/s
    p_T: jnp.ndarray  # target position (3,), m
    v_T: jnp.ndarray  # target velocity (3,), m/s


def initial_state(params: EngagementParams) -> EngagementState:
    """Inertial state from the relative initial condition and the target spec."""
    ic = params.init
    X_L = frames.los_direction(ic.theta0, ic.psi0)
    p_T = ic.p_P0 + ic.r0 * X_L
    los0, _ = frames.los_frame(p_T - ic.p_P0)
    v_P = frames.velocity_from_angles(ic.V_P0, ic.gamma_P0, ic.chi_P0, los0)
    return EngagementState(ic.p_P0, v_P, p_T, targets.initial_velocity(params.target, los0))


class Geometry(NamedTuple):
    """Relative geometry of a state, computed once and shared by law and plant."""

    frame: frames.LOSFrame
    dir_P: frames.Direction
    inputs: GuidanceInputs


def geometry(s: EngagementState) -> Geometry:
    """LOS frame, pursuer direction cosines, and the law's measurements.

    rθ̇² + r cos²θ ψ̇² is computed as |v_rel ⊥ X_L|² / r (same quantity, no angles).
    """
    frame, r = frames.los_frame(s.p_T - s.p_P)
    V_P, X_P = frames.unit_velocity(s.v_P, frame)
    d = frames.direction_in_los(X_P, frame)
    v_rel = s.v_T - s.v_P
    r_dot = dot(v_rel, frame.X)
    v_perp2 = jnp.maximum(dot(v_rel, v_rel) - r_dot * r_dot, 0.0)
    centripetal = v_perp2 / jnp.where(r > 0, r, 1.0)
    return Geometry(frame, d, GuidanceInputs(r, r_dot, centripetal, V_P, d.cgcx, d.sg * d.cx, d.sx))


class Actuation(NamedTuple):
    """Accelerations held over one step, in a singularity-free form.

    A body-frame triple (a^r, a^γ, a^χ) is stored as its radial magnitude and
    its lateral *vector* a^γ Z_i + a^χ Y_i at the start of the step.  At each
    integrator stage the radial part acts along the current velocity and the
    lateral vector is re-projected normal to it.  At the hold instant this is
    exactly eq. (2)'s body-frame acceleration; during the hold it rotates with
    the velocity, as body axes do.  Why not re-evaluate Y_i, Z_i at every
    stage: they are defined from the LOS frame and turn by up to 180° between
    neighbouring states near γ_i = ±90° (an orbit plane containing Z_L), so a
    held body triple applied in re-evaluated axes jumps — seen in the paper's
    ST case as a spurious speed gain of ~0.9 m/s at dt = 0.01 s.
    """

    radial: jnp.ndarray    # (,) magnitude along the velocity
    lateral: jnp.ndarray   # (3,) inertial vector normal to the velocity at hold time
    # (3,) turn vector X₀ × L of a lateral command L held as a constant-bank turn
    # (SimConfig.hold = "turning", :func:`turning`); None: no turning part.
    turn: jnp.ndarray | None = None


def hold_body(acc_body, d: frames.Direction, frame: frames.LOSFrame) -> Actuation:
    """Actuation from body-frame accelerations (a^r, a^γ, a^χ) at the current state."""
    lateral = frames.body_to_inertial(acc_body.at[0].set(0.0), d, frame)
    return Actuation(acc_body[0], lateral)


def turning(lateral, v):
    """Turn vector X₀ × L of a lateral vector L held at velocity v (``hold = "turning"``).

    Its norm is |L| (L ⊥ X₀) and it is normal to the turn plane span(X₀, L); at a later
    velocity X the held lateral acceleration is |L| · unit(turn × X) (:func:`actuate`):
    normal to X, of constant magnitude, turning with the velocity at the rate it imposes
    (a constant-bank turn: a circle of radius V²/|L|).
    """
    speed = norm(v)
    X = v / jnp.where(speed > 0, speed, 1.0)
    return frames.cross(X, lateral)


def actuate(act: Actuation, v):
    """Inertial acceleration of a vehicle with velocity v under a held actuation."""
    speed = norm(v)
    X = v / jnp.where(speed > 0, speed, 1.0)
    lat = act.lateral - dot(act.lateral, X) * X
    if act.turn is not None:
        n = frames.cross(act.turn, X)
        n_norm = norm(n)
        lat = lat + n * (norm(act.turn) / jnp.where(n_norm > 0, n_norm, 1.0))
    return act.radial * X + lat


def target_actuation(s: EngagementState, g: Geometry, params: EngagementParams, target_draw):
    """The target's held actuation for the step starting at ``s``: its body-frame maneuver
    (piecewise constant on the step grid) in its current body axes."""
    _, X_T = frames.unit_velocity(s.v_T, g.frame)
    d_T = frames.direction_in_los(X_T, g.frame)
    return hold_body(targets.body_acceleration(params.target, target_draw), d_T, g.frame)


def derivatives(t, s: EngagementState, act_P: Actuation, act_T: Actuation,
                params: EngagementParams) -> EngagementState:
    """d/dt of the inertial state under held actuations (one integrator stage)."""
    a_P = actuate(act_P, s.v_P)
    a_T = actuate(act_T, s.v_T) + targets.inertial_acceleration(t, params.target)
    return EngagementState(s.v_P, a_P, s.v_T, a_T)


def project_speed(s_next: EngagementState, s: EngagementState, act_P: Actuation, dt) -> EngagementState:
    """Restore the pursuer's exact speed after a step (an invariant-preserving projection).

    Under a held actuation the lateral part is normal to the velocity, so the
    speed obeys V̇ = a^r exactly and V(t + dt) = V(t) + dt·a^r.  RK4 keeps this
    only while the turn per step is small; the law's first command (~2400 m/s²
    at 5 m/s in the paper's cases, a 4.8 rad turn in one 0.01 s step) broke it
    by +6.5 m/s, a transient that then took 5 s to decay.  The direction from
    RK4 is kept; only its length is reset.  A non-finite state stays non-finite.
    """
    V_exact = jnp.maximum(norm(s.v_P) + dt * act_P.radial, 0.0)
    V_num = norm(s_next.v_P)
    return s_next._replace(v_P=s_next.v_P * (V_exact / jnp.where(V_num > 0, V_num, 1.0)))

