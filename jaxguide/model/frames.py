"""Frames of the engagement (Section II-A; docs/errata.md, "Frames").

LOS frame from inertial (P → T):
    X_L = [cθ cψ, cθ sψ, sθ],  Y_L = [−sψ, cψ, 0],  Z_L = [−sθ cψ, −sθ sψ, cθ].
Body frame of vehicle i from the LOS frame through (γ_i, χ_i):
    X_i = cγ cχ X_L + cγ sχ Y_L + sγ Z_L   (velocity direction),
    Y_i = −sχ X_L + cχ Y_L                  (yaw-plane lateral),
    Z_i = −sγ cχ X_L − sγ sχ Y_L + cγ Z_L   (pitch-plane lateral),
and the inertial acceleration is a_i = a_i^r X_i + a_i^χ Y_i + a_i^γ Z_i.

The simulation's hot path builds these frames from vectors, with no
trigonometric call: ``Y_L = e_z × X_L / |e_z × X_L|`` and ``Z_L = X_L × Y_L``;
the direction cosines of the velocity in the LOS frame are dot products.
Angles are only produced by :func:`relative_state`, for output and tests.

Vectors are indexed along their *first* axis: a 3-vector is an array of shape
``(3, *batch)`` and its components ``v[0], v[1], v[2]`` have shape ``batch``
(``()`` for one engagement).  Every function here is elementwise over the
trailing batch axes, so a batch is simulated in structure-of-arrays layout
(each component contiguous) without ``vmap`` (:func:`jaxguide.sim.simulate.simulate_batch`);
dot and cross products are written out by component, so there is no
``dot_general`` over a size-3 axis in the hot path.

Coordinate singularities, each guarded where it lives:
  * θ = ±π/2 (LOS vertical): Y_L undefined; falls back to Y_L = e_y.
  * γ_i = ±π/2 (velocity along Z_L): χ_i undefined; falls back to χ_i = 0.
  * speed 0 (a stationary target): X_i undefined; falls back to X_i = X_L.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

_TINY = 1e-12


def _norm_from_sq(sq):
    pos = sq > 0
    # else-branch ``sq * 0.0``: 0 for sq == 0, but NaN for a NaN vector, so a
    # non-finite state is not reported as a zero range (a fake collision).
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), sq * 0.0)


def safe_norm(v, axis=-1):
    """Euclidean norm with a finite gradient at 0 (double-where)."""
    return _norm_from_sq(jnp.sum(v * v, axis=axis))


def dot(a, b):
    """a · b of two 3-vectors (component axis first, batch axes broadcast)."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a, b):
    """a × b of two 3-vectors (component axis first)."""
    return jnp.stack([a[1] * b[2] - a[2] * b[1],
                      a[2] * b[0] - a[0] * b[2],
                      a[0] * b[1] - a[1] * b[0]])


def norm(v):
    """|v| of a 3-vector (component axis first) with a finite gradient at 0."""
    return _norm_from_sq(dot(v, v))


class LOSFrame(NamedTuple):
    X: jnp.ndarray
    Y: jnp.ndarray
    Z: jnp.ndarray


class Direction(NamedTuple):
    """Direction cosines of a velocity in the LOS frame: (cγcχ, cγsχ, sγ), and cγ, cχ, sχ."""

    cgcx: jnp.ndarray
    cgsx: jnp.ndarray
    sg: jnp.ndarray
    cg: jnp.ndarray
    cx: jnp.ndarray
    sx: jnp.ndarray


def los_frame(rel_pos) -> tuple[LOSFrame, jnp.ndarray]:
    """LOS frame and range from the relative position ``p_T − p_P``."""
    r = norm(rel_pos)
    X = rel_pos / jnp.where(r > 0, r, 1.0)
    # e_z × X_L = cθ · Y_L = (−X_y, X_x, 0); cθ → 0 (LOS vertical) falls back to Y_L = e_y.
    c_theta = _norm_from_sq(X[0] * X[0] + X[1] * X[1])
    ok = c_theta > 1e-9
    inv = 1.0 / jnp.where(ok, c_theta, 1.0)
    zero = jnp.zeros_like(X[0])
    Y = jnp.stack([jnp.where(ok, -X[1] * inv, zero), jnp.where(ok, X[0] * inv, zero + 1.0), zero])
    # Z = X × Y with Y_z = 0.
    Z = jnp.stack([-X[2] * Y[1], X[2] * Y[0], X[0] * Y[1] - X[1] * Y[0]])
    return LOSFrame(X, Y, Z), r


def direction_in_los(unit_v, frame: LOSFrame) -> Direction:
    """Direction cosines of a unit vector in the LOS frame (γ, χ without angles)."""
    cgcx = dot(unit_v, frame.X)
    cgsx = dot(unit_v, frame.Y)
    sg = dot(unit_v, frame.Z)
    cg2 = cgcx * cgcx + cgsx * cgsx
    ok = cg2 > _TINY
    cg = jnp.where(ok, jnp.sqrt(jnp.where(ok, cg2, 1.0)), 0.0)
    inv = 1.0 / jnp.where(ok, cg, 1.0)
    cx = jnp.where(ok, cgcx * inv, 1.0)
    sx = jnp.where(ok, cgsx * inv, 0.0)
    return Direction(cgcx, cgsx, sg, cg, cx, sx)


def unit_velocity(v, frame: LOSFrame):
    """Speed and velocity direction; a zero velocity points along X_L."""
    speed = norm(v)
    ok = speed > _TINY
    X = jnp.where(ok, v / jnp.where(ok, speed, 1.0), frame.X)
    return speed, X


def body_to_inertial(acc_body, d: Direction, frame: LOSFrame):
    """Inertial acceleration from body-frame ``(a^r, a^γ, a^χ)``.

    a = a^r X_i + a^χ Y_i + a^γ Z_i with X_i, Y_i, Z_i expanded in the LOS
    frame from the direction cosines ``d``.
    """
    a_r, a_g, a_c = acc_body[0], acc_body[1], acc_body[2]
    cX = a_r * d.cgcx - a_c * d.sx - a_g * d.sg * d.cx
    cY = a_r * d.cgsx + a_c * d.cx - a_g * d.sg * d.sx
    cZ = a_r * d.sg + a_g * d.cg
    return cX * frame.X + cY * frame.Y + cZ * frame.Z


def los_direction(theta, psi):
    """X_L from the LOS angles (host-side/initialisation use)."""
    return jnp.stack([jnp.cos(theta) * jnp.cos(psi), jnp.cos(theta) * jnp.sin(psi), jnp.sin(theta)])


def velocity_from_angles(speed, gamma, chi, frame: LOSFrame):
    """Inertial velocity of speed V along the LOS-relative direction (γ, χ)."""
    return speed * (jnp.cos(gamma) * jnp.cos(chi) * frame.X
                    + jnp.cos(gamma) * jnp.sin(chi) * frame.Y
                    + jnp.sin(gamma) * frame.Z)


class RelativeState(NamedTuple):
    """The paper's relative variables (eqs. (1)–(2)) and the LOS rates."""

    r: jnp.ndarray
    theta: jnp.ndarray
    psi: jnp.ndarray
    V_P: jnp.ndarray
    gamma_P: jnp.ndarray
    chi_P: jnp.ndarray
    V_T: jnp.ndarray
    gamma_T: jnp.ndarray
    chi_T: jnp.ndarray
    r_dot: jnp.ndarray
    theta_dot: jnp.ndarray
    psi_dot: jnp.ndarray


def relative_state(p_P, v_P, p_T, v_T) -> RelativeState:
    """Inertial → relative: r, θ, ψ, (V_i, γ_i, χ_i) and ṙ, θ̇, ψ̇.

    The rates are the projections of the relative velocity on the LOS frame:
    ṙ = v_rel·X_L, r θ̇ = v_rel·Z_L, r cosθ ψ̇ = v_rel·Y_L.
    """
    rel = p_T - p_P
    frame, r = los_frame(rel)
    theta = jnp.arcsin(jnp.clip(frame.X[2], -1.0, 1.0))
    psi = jnp.arctan2(rel[1], rel[0])
    v_rel = v_T - v_P

    def angles(v):
        speed, X = unit_velocity(v, frame)
        d = direction_in_los(X, frame)
        return speed, jnp.arcsin(jnp.clip(d.sg, -1.0, 1.0)), jnp.arctan2(d.cgsx, d.cgcx)

    V_P, g_P, c_P = angles(v_P)
    V_T, g_T, c_T = angles(v_T)
    return RelativeState(r, theta, psi, V_P, g_P, c_P, V_T, g_T, c_T,
                         dot(v_rel, frame.X), dot(v_rel, frame.Z) / r,
                         dot(v_rel, frame.Y) / (r * jnp.cos(theta)))
