"""Higher-fidelity pursuer plants: the paper's SITL case without Gazebo.

Selected statically by ``SimConfig.plant`` (``"lagged"``, ``"quadrotor"``;
``"kinematic"`` is the point mass of :mod:`jaxguide.model.engagement`, flown by
:func:`jaxguide.sim.stepkit.fly_kinematic`); the sensor models
(``SimConfig.sensors`` / ``SimConfig.delay_max``) are :mod:`jaxguide.sim.sensors`.
Their parameters are the pytree leaves of :class:`~jaxguide.model.params.PlantSpec`
(``EngagementParams.plant_spec``), so they are swept without recompiling.  The
kinematic plant with truth sensors never enters this module
(:func:`jaxguide.sim.simulate.make_step` dispatches here only otherwise), so its
numerics are unchanged.  The plant's and the estimator's internal state ride
in a fourth element of the scan carry, ``(state, held, acc, ext)``; the step
(:func:`make_step`) is built from the pieces of :mod:`jaxguide.sim.stepkit`.
The P-SITL-like scenario settings are :mod:`jaxguide.sim.sitl`.

Lagged plant
    The commanded inertial acceleration vector — the held command (``SimConfig.hold``) at the
    current state, after a per-body-channel clip ``acc_max`` — passes a first-order lag τ
    (optionally a second cascaded pole τ₂) with a jerk limit ``jerk_max`` on the norm of the
    vector's change (the thrust vector of an autopilot lags as a vector; lagging the
    LOS-referenced components instead mixes channels as the body axes turn, up to 6° per
    step on the inclined CVT/MT orbits).  Discretization: the lag state is advanced exactly
    over a step for the held input, a⁺ = c + (a − c) e^{−dt/τ}; the step is flown with the
    exact *mean* of the continuous response over the step, c + (a − c)(τ/dt)(1 − e^{−dt/τ}),
    its along-velocity part as a^r and the rest as a lateral vector re-projected normal to
    the velocity (plus the DisturbanceSpec, so "lagged + P-Uncertain" works).
    ``SimConfig.lag = "component"`` keeps the earlier lag of the body triple
    (a^r, a^γ, a^χ) with per-channel rate limit ``rate_max``, re-expressed every step.

Quadrotor (point mass, thrust + attitude; PX4 multicopter position → attitude → rate chain)
    Translational dynamics  m v̇ = T n(φ, θ) + m g − k_d (v − w(t)),
    g = (0, 0, −g), z up, n the body z axis for roll φ, pitch θ at yaw 0:
    n = (cφ sθ, −sφ, cφ cθ).  Yaw is held (yaw-rate setpoint 0): for a point
    mass with the attitude setpoint computed in the current yaw frame, the
    translational motion does not depend on yaw, so the yaw channel is omitted.
    Attitude loop per axis (PX4 mc_att_control + mc_rate_control): a P attitude
    controller giving a body-rate set-point, limited to ``att_rate_max``,
    p_sp = clip(att_p (φ_d − φ), ±att_rate_max), tracked by a first-order rate loop of
    bandwidth ``rate_bw``, ṗ = rate_bw (p_sp − p), φ̇ = p (the same for θ, q; Euler rates
    stand for body rates, exact at level attitude).  Closed loop without the limit:
    s² + rate_bw s + rate_bw·att_p, poles 8.2 and 31.8 rad/s for the PX4 defaults.
    ``att_p = inf`` is an ideal attitude loop (φ = φ_d); ``rate_bw = inf`` an ideal
    rate loop (φ̇ = p_sp).  Wind w(t) = ``wind`` + ``gust_amp`` ⊙ sin(``gust_omega`` t) +
    ``gust_rand`` ⊙ u, u uniform in (−1, 1)³ redrawn every ``gust_hold`` s (stream 3).

    Command chain (PX4 PositionControl::_accelerationControl and its thrust saturation, run
    every integration step on the held guidance command):
      1. guidance command → inertial a_cmd through the hold convention (``SimConfig.hold``);
      2. desired specific force f = a_cmd − g + drag_ff (k_d/m) v (``drag_ff = 0`` by
         default: an acceleration set-point gets no drag feed-forward in PX4);
      3. thrust direction: from (f_x, f_y, g) with ``acc_decouple = 1`` (MPC_ACC_DECOUPLE,
         the PX4 default; horizontal acceleration is then scaled by f_z/g = 1 + a_up/g) or
         from f with 0; tilted at most ``tilt_max`` from the vertical;
      4. collective specific thrust c = f_z / n_z (the vertical demand is met), at least
         ``thr_min`` · T_max/m (MPC_THR_MIN); then vertical priority at ``thr_max`` · T_max/m
         (MPC_THR_MAX): the vertical part clipped first, the horizontal part scaled to what
         is left; T_max = ``thrust_weight`` · m g;
      5. attitude set-point from the thrust direction n_d: φ_d = −asin(n_y), θ_d = atan2(n_x, n_z).
    The speed loop tracks V_d through a^r as on every plant.  The
    DisturbanceSpec is not applied to the quadrotor (its disturbance is wind).
    Not modelled: MPC_THR_XY_MARG (horizontal margin of the vertical priority), motor
    dynamics, the yaw channel.

Sensors (all plants): :mod:`jaxguide.sim.sensors`.

Default parameters (``PlantSpec.make``): PX4 v1.14 multicopter defaults on a 1.5 kg
quadrotor of the F450/X500 class:

==================  ==============  ===============================  =============================
parameter           default         PX4 parameter                    note
==================  ==============  ===============================  =============================
att_p               6.5 1/s         MC_ROLL_P, MC_PITCH_P (6.5)      attitude P gain
rate_bw             40 rad/s        none: the closed loop of         MC_ROLLRATE_P/I/D 0.15/0.2/
                                    MC_ROLLRATE_*, MC_PITCHRATE_*    0.003 on an X500's inertia
att_rate_max        220 °/s         MC_ROLLRATE_MAX (220),           body-rate set-point limit
                                    MC_PITCHRATE_MAX (220)
tilt_max            45°             MPC_TILTMAX_AIR (45)
acc_decouple        1               MPC_ACC_DECOUPLE (1)             tilt from (a_x, a_y, g)
thrust_weight       2.0             1 / MPC_THR_HOVER (0.5)          linear thrust curve
thr_min             0.12            MPC_THR_MIN (0.12)               0.24 g of specific thrust
thr_max             1.0             MPC_THR_MAX (1.0)
drag_ff             0               (none)                           acceleration set-points get
                                                                     no drag feed-forward
mass                1.5 kg          (airframe)                       F450 / X500 with battery
drag                0.25 kg/s       (airframe)                       linear drag, published fits
                                                                     0.1–0.3 kg/s for 1–2 kg
tau (lagged)        0.1 s           (none)                           acceleration time constant
noise_r/noise_ang   0 (off)         (sensor)                         e.g. 0.1 m / 0.5° (UWB)
ab_alpha, ab_beta   0.5, 0.2        (estimator)                      Benedict–Bordner, sensors
==================  ==============  ===============================  =============================

Attitude-loop sets of ``studies/guidance_rate_conventions.toml``: fast (``att_p`` 12.5,
``rate_bw`` 32, no rate limit: the earlier ω_n 20 rad/s, ζ 0.8 loop), PX4 default without
and with the 220 °/s limit, slow (``att_p`` 3.25: slow pole ≈ 3.6 rad/s).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax.numpy as jnp

from jaxguide.model import engagement
from jaxguide.model.engagement import Actuation, geometry, target_actuation
from jaxguide.model.frames import dot, norm
from jaxguide.model.params import PLANT_MODELS, EngagementParams, PlantSpec, SimConfig
from jaxguide.sim import sensors
from jaxguide.sim.draws import segment_index, stream_key, uniform_draw
from jaxguide.sim.stepkit import (INTEGRATORS, close_step, fly_kinematic, hold_command, initial_carry,
                                  input_draws, pursuer_actuation)


# --------------------------------------------------------------------------- lag

def _lag_coeffs(tau, dt):
    """(1 − e^{−dt/τ}, mean-over-step weight (1 − m)/(1 − e)); τ = 0 → (1, 1)."""
    pos = tau > 0
    x = dt / jnp.where(pos, tau, 1.0)
    e = jnp.exp(-x)
    one_m_e = jnp.where(pos, 1.0 - e, 1.0)
    mean_f = jnp.where(pos, (1.0 - e) / x, 0.0)          # (τ/dt)(1 − e^{−dt/τ})
    w = jnp.where(pos, (1.0 - mean_f) / jnp.where(pos, one_m_e, 1.0), 1.0)
    return one_m_e, w


def lag_update(a, c, tau, rate_max, dt):
    """One exact step of the lag ȧ = (c − a)/τ with a per-element rate limit.

    Returns ``(a_next, a_mean)``: the state at the end of the step and the mean
    over the step (what the step is flown with).
    """
    k, w = _lag_coeffs(tau, dt)
    lim = rate_max * dt
    delta = jnp.clip(k * (c - a), -lim, lim)
    return a + delta, a + w * delta


def lag_update_vector(a, c, tau, jerk_max, dt):
    """:func:`lag_update` on a 3-vector with the rate limit on its norm (a jerk limit)."""
    k, w = _lag_coeffs(tau, dt)
    delta = k * (c - a)
    n = norm(delta)
    delta = delta * jnp.minimum(1.0, jerk_max * dt / jnp.where(n > 0, n, 1.0))
    return a + delta, a + w * delta


def lag_achieved(ext, command_body, spec: PlantSpec, dt):
    """Component lag (``SimConfig.lag = "component"``): new (a1, a2) and the body triple flown."""
    a1, m1 = lag_update(ext["a1"], command_body, spec.tau, spec.rate_max, dt)
    a2, m2 = lag_update(ext["a2"], m1, spec.tau2, spec.rate_max, dt)
    return a1, a2, m2


def lag_vector_actuation(ext, s, act_P: Actuation, act_cmd: Actuation, spec: PlantSpec, dt):
    """Vector lag: ``(act, a1, a2)``, the lagged inertial command (step mean) flown as an
    along-velocity part plus a re-projected lateral vector, with the disturbance of ``act_P``."""
    c = engagement.actuate(act_cmd, s.v_P)
    a1, m1 = lag_update_vector(ext["a1"], c, spec.tau, spec.jerk_max, dt)
    a2, m2 = lag_update_vector(ext["a2"], m1, spec.tau2, spec.jerk_max, dt)
    speed = norm(s.v_P)
    X = s.v_P / jnp.where(speed > 0, speed, 1.0)
    radial = dot(m2, X)
    dist_r, dist_lat = act_P.radial - act_cmd.radial, act_P.lateral - act_cmd.lateral
    return Actuation(radial + dist_r, m2 - radial * X + dist_lat), a1, a2


# --------------------------------------------------------------------------- quadrotor

def gravity(spec: PlantSpec, like):
    z = jnp.zeros_like(like)
    return jnp.stack([z, z, z - spec.g])


def tilt_limited_direction(fx, fy, fz, tilt_max):
    """Unit vector along (fx, fy, fz) tilted at most ``tilt_max`` from +z (PX4 limitTilt)."""
    h = jnp.sqrt(fx * fx + fy * fy)
    ang = jnp.minimum(jnp.arctan2(h, fz), tilt_max)
    sh = jnp.sin(ang) / jnp.where(h > 0, h, 1.0)
    return jnp.stack([fx * sh, fy * sh, jnp.cos(ang)])


def thrust_setpoint(a_cmd, v, spec: PlantSpec):
    """PX4-style conversion of an inertial acceleration command (module docstring, steps 2–4).

    Returns ``(T, n_d, F)``: thrust (N), unit thrust direction, limited specific thrust vector.
    """
    f = a_cmd - gravity(spec, a_cmd[0]) + spec.drag_ff * spec.drag / spec.mass * v
    f_full = spec.thrust_weight * spec.g
    f_min, f_max = spec.thr_min * f_full, spec.thr_max * f_full
    fz_dir = jnp.where(spec.acc_decouple > 0.5, spec.g + 0.0 * f[2], f[2])
    n = tilt_limited_direction(f[0], f[1], fz_dir, spec.tilt_max)
    c = jnp.maximum(f[2] / n[2], f_min)
    Fz = jnp.minimum(c * n[2], f_max)                      # vertical priority
    h = c * jnp.sqrt(n[0] * n[0] + n[1] * n[1])
    h_max = jnp.sqrt(jnp.maximum(f_max * f_max - Fz * Fz, 0.0))
    sc = c * jnp.minimum(1.0, h_max / jnp.where(h > 0, h, 1.0))
    F = jnp.stack([n[0] * sc, n[1] * sc, Fz])
    fn = norm(F)
    return spec.mass * fn, F / fn, F


def attitude_from_direction(n):
    """(φ, θ) at yaw 0 with n = (cφ sθ, −sφ, cφ cθ)."""
    return -jnp.arcsin(jnp.clip(n[1], -1.0, 1.0)), jnp.arctan2(n[0], n[2])


def body_z(phi, theta):
    cphi = jnp.cos(phi)
    return jnp.stack([cphi * jnp.sin(theta), -jnp.sin(phi), cphi * jnp.cos(theta)])


def wind(t, spec: PlantSpec, gust_draw):
    return spec.wind + spec.gust_amp * jnp.sin(spec.gust_omega * t) + spec.gust_rand * gust_draw


def tilt_angle(phi, theta):
    """Angle between the body z axis and the vertical."""
    return jnp.arccos(jnp.clip(jnp.cos(phi) * jnp.cos(theta), -1.0, 1.0))


class Att(NamedTuple):
    phi: jnp.ndarray
    theta: jnp.ndarray
    p: jnp.ndarray
    q: jnp.ndarray


def quad_accel(t, v, att: Att, T, spec: PlantSpec, gust_draw):
    n = body_z(att.phi, att.theta)
    return (T / spec.mass) * n + gravity(spec, T) - spec.drag / spec.mass * (v - wind(t, spec, gust_draw))


def rate_setpoint(err, spec: PlantSpec):
    """PX4 attitude P controller: body-rate set-point att_p · err limited to ±att_rate_max."""
    return jnp.clip(spec.att_p * err, -spec.att_rate_max, spec.att_rate_max)


def att_deriv(att: Att, phi_d, theta_d, spec: PlantSpec):
    """Attitude P + first-order rate loop per axis (module docstring); ideal rate loop at
    ``rate_bw = inf`` (the rate follows its set-point)."""
    p_sp, q_sp = rate_setpoint(phi_d - att.phi, spec), rate_setpoint(theta_d - att.theta, spec)
    ideal_rate = ~jnp.isfinite(spec.rate_bw)
    bw = jnp.where(ideal_rate, 0.0, spec.rate_bw)
    return Att(jnp.where(ideal_rate, p_sp, att.p), jnp.where(ideal_rate, q_sp, att.q),
               bw * (p_sp - att.p), bw * (q_sp - att.q))


# --------------------------------------------------------------------------- the step

def plant_carry(params: EngagementParams, config: SimConfig) -> dict:
    """Initial plant state in ``ext``: lag states ``a1``, ``a2`` (lagged), attitude ``att`` (quadrotor)."""
    ext0 = {}
    if config.plant == "lagged":
        ext0["a1"] = ext0["a2"] = jnp.zeros((3,) + jnp.shape(params.bounds.r_d), jnp.result_type(float))
    if config.plant == "quadrotor":
        z = jnp.zeros_like(params.bounds.r_d)
        ext0["att"] = Att(z, z, z, z)
    return ext0


def make_quadrotor_flight(k0, k1, params: EngagementParams, config: SimConfig):
    """``fly(k, t, s, att, act_cmd, act_P, act_T) -> (s_next, att_next)``: the quadrotor over
    one step (module docstring: command chain 1–5, attitude loop, wind) on the held command
    ``act_cmd``.

    The pursuer's translational dynamics replace the point mass's; the target
    is flown under its held actuation ``act_T`` as on every plant.
    """
    dt, spec = config.dt, params.plant_spec
    step_fn = INTEGRATORS[config.integrator]
    skey_W = stream_key(k0, k1, 3)

    def fly(k, t, s, att: Att, act_cmd, act_P, act_T):
        T, n_d, _ = thrust_setpoint(engagement.actuate(act_cmd, s.v_P), s.v_P, spec)
        phi_d, theta_d = attitude_from_direction(n_d)
        ideal = ~jnp.isfinite(spec.att_p)
        att = Att(jnp.where(ideal, phi_d, att.phi), jnp.where(ideal, theta_d, att.theta),
                  jnp.where(ideal, 0.0, att.p), jnp.where(ideal, 0.0, att.q))
        u_W = uniform_draw(skey_W, segment_index(k, dt, spec.gust_hold))

        def f(tt, ss):
            es, at = ss
            d = engagement.derivatives(tt, es, act_P, act_T, params)
            a_P = quad_accel(tt, es.v_P, at, T, spec, u_W)
            da = att_deriv(at, phi_d, theta_d, spec)
            da = Att(*(jnp.where(ideal, 0.0, x) for x in da))
            return d._replace(v_P=a_P), da

        return step_fn(f, t, (s, att), dt)

    return fly


def make_flight(k0, k1, params: EngagementParams, config: SimConfig):
    """``fly(k, t, s, g, g_law, held, ext, u_T, u_D) -> (s_next, ext)``: the plant over one step.

    The held command is clipped and lagged (lagged plant), held by the hold convention
    (:func:`jaxguide.sim.stepkit.pursuer_actuation`, in the frame the pursuer believes in
    when the law sees an estimate), then flown by the quadrotor's dynamics or the kinematic
    plant's (:func:`jaxguide.sim.stepkit.fly_kinematic`).  The component lag re-expresses
    its lagged triple every step (hold ``body``).
    """
    dt, spec, plant = config.dt, params.plant_spec, config.plant
    quad = make_quadrotor_flight(k0, k1, params, config) if plant == "quadrotor" else None
    component = plant == "lagged" and config.lag == "component"
    hold_config = dataclasses.replace(config, hold="body") if component else config

    def fly(k, t, s, g, g_law, held, ext: dict, u_T, u_D):
        ext = dict(ext)
        cmd_body = held.body
        if plant == "lagged":
            cmd_body = jnp.clip(cmd_body, -spec.acc_max, spec.acc_max)
        if component:
            ext["a1"], ext["a2"], cmd_body = lag_achieved(ext, cmd_body, spec, dt)
        act_P, act_cmd, ext["hold"] = pursuer_actuation(k, t + 0.5 * dt, s, g_law, cmd_body,
                                                        ext["hold"], params, hold_config, u_D)
        act_T = target_actuation(s, g, params, u_T)
        if plant == "lagged" and not component:
            act_P, ext["a1"], ext["a2"] = lag_vector_actuation(ext, s, act_P, act_cmd, spec, dt)
        if quad is None:
            return fly_kinematic(t, s, act_P, act_T, params, config), ext
        s_next, ext["att"] = quad(k, t, s, ext["att"], act_cmd, act_P, act_T)
        return s_next, ext

    return fly


def make_step(k0, k1, params: EngagementParams, config: SimConfig):
    """Scan carry ``(state, held, acc, ext)`` and step for the non-kinematic configurations.

    Per step: the law's view (:func:`jaxguide.sim.sensors.make_estimator`, or the
    truth), the held command (:func:`jaxguide.sim.stepkit.hold_command`), the
    unit draws, the plant (:func:`make_flight`), metrics
    (:func:`jaxguide.sim.stepkit.close_step`).  ``ext`` holds the held lateral
    (``hold``), the plant's and the estimator's state.
    """
    if config.plant not in PLANT_MODELS:
        raise ValueError(f"plant: unknown {config.plant!r}; allowed: {', '.join(PLANT_MODELS)}")
    dt = config.dt
    s0, cmd0, acc0, hact0 = initial_carry(params, config)
    ext0 = {"hold": hact0, **plant_carry(params, config), **sensors.sensor_carry(s0, params, config)}
    estimate = sensors.make_estimator(k0, k1, params, config) if sensors.uses_estimate(config) else None
    fly = make_flight(k0, k1, params, config)

    def step(carry, k):
        s, held, acc, ext = carry
        t = k * dt
        g = geometry(s)
        g_law, ext = (g, ext) if estimate is None else estimate(k, s, ext)
        held = hold_command(k, g, held, params, config, inputs=g_law.inputs)
        u_T, u_D = input_draws(k, k0, k1, params, config)
        s_next, ext = fly(k, t, s, g, g_law, held, ext, u_T, u_D)
        s_next, acc = close_step(k, s, s_next, held, acc, params, config)
        return (s_next, held, acc, ext), None

    return (s0, cmd0, acc0, ext0), step
