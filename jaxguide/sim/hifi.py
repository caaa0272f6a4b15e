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
    Commanded → achieved body-frame accelerations (a^r, a^γ, a^χ) through a
    first-order lag τ (optionally a second cascaded pole τ₂), after a
    per-channel clip ``acc_max`` and with a per-channel rate limit
    ``rate_max``.  Discretization: the lag state is advanced exactly over a
    step for the held input, a⁺ = c + (a − c) e^{−dt/τ} (the step response is
    exactly 1 − e^{−t/τ} at the step instants); the step is flown with the
    exact *mean* of the continuous response over the step, c + (a − c)(τ/dt)
    (1 − e^{−dt/τ}), so the velocity gained is exact too.  τ = 0 is no lag
    (achieved = command, bit for bit the kinematic plant's actuation).  The
    achieved triple is applied through the kinematic plant's Actuation hold
    (plus the DisturbanceSpec, so "lagged + P-Uncertain" works).

Quadrotor (point mass, thrust + attitude)
    Translational dynamics  m v̇ = T n(φ, θ) + m g − k_d (v − w(t)),
    g = (0, 0, −g), z up, n the body z axis for roll φ, pitch θ at yaw 0:
    n = (cφ sθ, −sφ, cφ cθ).  Yaw is held (yaw-rate setpoint 0): for a point
    mass with the attitude setpoint computed in the current yaw frame, the
    translational motion does not depend on yaw, so the yaw channel is omitted.
    Inner attitude loop: a second-order system per axis,
    φ̈ = ωn²(φ_d − φ) − 2ζωn φ̇ (same for θ), integrated with the state;
    ``att_wn = inf`` makes it ideal (φ = φ_d).  Wind w(t) = ``wind`` +
    ``gust_amp`` ⊙ sin(``gust_omega`` t) + ``gust_rand`` ⊙ u, u uniform in
    (−1, 1)³ redrawn every ``gust_hold`` s (stream 3 of the engagement key).

    Command chain (PX4-style position/velocity controller, run every
    integration step on the held guidance command):
      1. guidance body command (a^r, a^γ, a^χ) → inertial a_cmd through the
         Actuation hold at the current state (as the kinematic plant does);
      2. desired specific force f = a_cmd − g + drag_ff (k_d/m) v
         (drag feed-forward from ground velocity; the wind is unknown);
      3. vertical priority: f_z clipped to [0.1 g, T_max/m]; horizontal part
         scaled to |f_h| ≤ min(f_z tan(tilt_max), √((T_max/m)² − f_z²)) —
         tilt limit and thrust limit, keeping f_z (altitude first, as PX4);
      4. thrust T = m |f| along the body z axis; attitude setpoint from the
         thrust direction n_d = f/|f|: φ_d = −asin(n_y), θ_d = atan2(n_x, n_z).
    The speed loop tracks V_d through a^r as on every plant.  The
    DisturbanceSpec is not applied to the quadrotor (its disturbance is wind).

Sensors (all plants): :mod:`jaxguide.sim.sensors`.

Default physical parameters (``PlantSpec.make``), a typical 1.5 kg
quadrotor of the F450/X500 class flown by PX4:

=================  ===============  ==============================================
parameter          default          source / reasoning
=================  ===============  ==============================================
mass               1.5 kg           F450 / Holybro X500 class with battery
thrust_weight      2.0              usual hover throttle ≈ 50 % (PX4 MPC_THR_HOVER 0.5)
tilt_max           45°              PX4 MPC_TILTMAX_AIR default (35° leaves MT infeasible)
att_wn, att_zeta   20 rad/s, 0.8    attitude loop bandwidth ~3 Hz (MC_ROLL_P 6.5 + rate loop)
drag               0.25 kg/s        linear drag ≈ 0.17 s⁻¹ ·m, order of published fits
                                    for 1–2 kg quadrotors (0.1–0.3 kg/s)
tau (lagged)       0.1 s            autopilot acceleration time constant (order of
                                    the attitude loop's 1/ζωn ≈ 0.06 s plus thrust lag)
noise_r/noise_ang  0 (off)          set per study, e.g. 0.1 m / 0.5° (UWB / vision)
ab_alpha, ab_beta  0.5, 0.2         alpha-beta tracker, β ≈ α²/(2−α) (Kalata;
                                    :mod:`jaxguide.sim.sensors`)
=================  ===============  ==============================================
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from jaxguide.model import disturbances, engagement
from jaxguide.model.engagement import geometry, step_actuations
from jaxguide.model.frames import norm
from jaxguide.model.params import PLANT_MODELS, EngagementParams, PlantSpec, SimConfig
from jaxguide.sim import sensors
from jaxguide.sim.draws import segment_index, stream_key, uniform_draw
from jaxguide.sim.stepkit import INTEGRATORS, close_step, fly_kinematic, hold_command, initial_carry, input_draws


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
    """One exact step of the lag ȧ = (c − a)/τ with a rate limit.

    Returns ``(a_next, a_mean)``: the state at the end of the step and the mean
    over the step (what the step is flown with).
    """
    k, w = _lag_coeffs(tau, dt)
    lim = rate_max * dt
    delta = jnp.clip(k * (c - a), -lim, lim)
    return a + delta, a + w * delta


def lag_achieved(ext, command_body, spec: PlantSpec, dt):
    """Lagged plant: new (a1, a2) and the body triple flown over this step."""
    c = jnp.clip(command_body, -spec.acc_max, spec.acc_max)
    a1, m1 = lag_update(ext["a1"], c, spec.tau, spec.rate_max, dt)
    a2, m2 = lag_update(ext["a2"], m1, spec.tau2, spec.rate_max, dt)
    return a1, a2, m2


# --------------------------------------------------------------------------- quadrotor

def gravity(spec: PlantSpec, like):
    z = jnp.zeros_like(like)
    return jnp.stack([z, z, z - spec.g])


def thrust_setpoint(a_cmd, v, spec: PlantSpec):
    """PX4-style conversion of an inertial acceleration command (module docstring, steps 2–4).

    Returns ``(T, n_d, f)``: thrust (N), unit thrust direction, limited specific force.
    """
    f = a_cmd - gravity(spec, a_cmd[0]) + spec.drag_ff * spec.drag / spec.mass * v
    f_max = spec.thrust_weight * spec.g
    fz = jnp.clip(f[2], 0.1 * spec.g, f_max)
    h = jnp.sqrt(f[0] * f[0] + f[1] * f[1])
    h_max = jnp.minimum(fz * jnp.tan(spec.tilt_max), jnp.sqrt(jnp.maximum(f_max * f_max - fz * fz, 0.0)))
    s = jnp.minimum(1.0, h_max / jnp.where(h > 0, h, 1.0))
    f = jnp.stack([f[0] * s, f[1] * s, fz])
    fn = norm(f)
    return spec.mass * fn, f / fn, f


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


def att_deriv(att: Att, phi_d, theta_d, spec: PlantSpec):
    wn2, c = spec.att_wn ** 2, 2.0 * spec.att_zeta * spec.att_wn
    return Att(att.p, att.q, wn2 * (phi_d - att.phi) - c * att.p, wn2 * (theta_d - att.theta) - c * att.q)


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
    """``fly(k, t, s, att, body_cmd, g_law, act_P, act_T) -> (s_next, att_next)``: the
    quadrotor over one step (module docstring: command chain 1–4, attitude loop, wind).

    The pursuer's translational dynamics replace the point mass's; the target
    is flown under its held actuation ``act_T`` as on every plant.
    """
    dt, spec = config.dt, params.plant_spec
    step_fn = INTEGRATORS[config.integrator]
    skey_W = stream_key(k0, k1, 3)

    def fly(k, t, s, att: Att, body_cmd, g_law, act_P, act_T):
        a_cmd = engagement.actuate(engagement.hold_body(body_cmd, g_law.dir_P, g_law.frame), s.v_P)
        T, n_d, _ = thrust_setpoint(a_cmd, s.v_P, spec)
        phi_d, theta_d = attitude_from_direction(n_d)
        ideal = ~jnp.isfinite(spec.att_wn)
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

    The held command passes the lag (lagged plant); the actuations are held at
    the step's midpoint as on the kinematic plant, the pursuer's in the frame it
    believes in when the law sees an estimate; then the quadrotor's dynamics or
    the kinematic plant's (:func:`jaxguide.sim.stepkit.fly_kinematic`) fly them.
    """
    dt, spec, plant = config.dt, params.plant_spec, config.plant
    use_est = sensors.uses_estimate(config)
    quad = make_quadrotor_flight(k0, k1, params, config) if plant == "quadrotor" else None

    def fly(k, t, s, g, g_law, held, ext: dict, u_T, u_D):
        ext = dict(ext)
        cmd_body = held.body
        if plant == "lagged":
            ext["a1"], ext["a2"], cmd_body = lag_achieved(ext, cmd_body, spec, dt)
        t_mid = t + 0.5 * dt
        act_P, act_T = step_actuations(t_mid, s, g, cmd_body, params, u_T, u_D)
        if use_est:   # the command is expressed in the frame the pursuer believes in
            a_body_P = disturbances.achieved_acceleration(t_mid, cmd_body, params.disturbance, u_D)
            act_P = engagement.hold_body(a_body_P, g_law.dir_P, g_law.frame)
        if quad is None:
            return fly_kinematic(t, s, act_P, act_T, params, config), ext
        s_next, ext["att"] = quad(k, t, s, ext["att"], held.body, g_law, act_P, act_T)
        return s_next, ext

    return fly


def make_step(k0, k1, params: EngagementParams, config: SimConfig):
    """Scan carry ``(state, held, acc, ext)`` and step for the non-kinematic configurations.

    Per step: the law's view (:func:`jaxguide.sim.sensors.make_estimator`, or the
    truth), the held command (:func:`jaxguide.sim.stepkit.hold_command`), the
    unit draws, the plant (:func:`make_flight`), metrics
    (:func:`jaxguide.sim.stepkit.close_step`).
    """
    if config.plant not in PLANT_MODELS:
        raise ValueError(f"plant: unknown {config.plant!r}; allowed: {', '.join(PLANT_MODELS)}")
    dt = config.dt
    s0, cmd0, acc0 = initial_carry(params, config)
    ext0 = {**plant_carry(params, config), **sensors.sensor_carry(s0, params, config)}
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
