"""Higher-fidelity pursuer plants and sensors: the paper's SITL case without Gazebo.

Selected statically by ``SimConfig.plant`` (``"lagged"``, ``"quadrotor"``;
``"kinematic"`` is :mod:`jaxguide.model.disturbances`) and ``SimConfig.sensors`` /
``SimConfig.delay_max``; their parameters are the pytree leaves of
:class:`~jaxguide.model.params.PlantSpec` (``EngagementParams.plant_spec``), so they are
swept without recompiling.  The kinematic plant with truth sensors never
enters this module (:func:`jaxguide.sim.simulate.make_step` dispatches here only
otherwise), so its numerics are unchanged.  The plant's internal state rides
in a fourth element of the scan carry, ``(state, held, acc, ext)``.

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

Sensors (all plants)
    ``sensors="filtered"``: at each guidance instant the range and LOS angles
    are measured with bounded uniform noise (``noise_r``, ``noise_ang``;
    stream 2 of the engagement key, one draw per guidance sample), turned into
    a measured relative position z = r_m X_L(θ_m, ψ_m), and an alpha-beta
    filter on the Cartesian relative position (period T = guidance period)
        x̂⁻ = x̂ + T v̂,  e = z − x̂⁻,  x̂ = x̂⁻ + α e,  v̂ = v̂ + (β/T) e
    gives r̂ = |x̂|, ṙ̂ = v̂·X̂_L and the LOS-normal term |v̂ ⊥ X̂_L|²/r̂ the law
    needs (track initialized at t = 0 with the true relative state, the
    hand-over).  The own velocity (V_P, and its direction against the
    estimated LOS) is the navigation solution, taken as exact.
    ``delay_max > 0``: measurements pass a ring buffer of that static length
    and the law uses the one ``PlantSpec.delay`` guidance periods old (no
    prediction).  With ``sensors="truth"`` the delayed measurement is the
    true relative position and velocity.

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
ab_alpha, ab_beta  0.5, 0.2         alpha-beta tracker, β ≈ α²/(2−α) (Kalata)
=================  ===============  ==============================================
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from jaxguide.model import engagement

from jaxguide.model import frames

from jaxguide.model import disturbances as plants
from jaxguide.model.engagement import EngagementState, geometry, step_actuations
from jaxguide.model.frames import norm
from jaxguide.model.params import EngagementParams, PlantSpec, SimConfig

HIFI_PLANTS = ("lagged", "quadrotor")


def needs_hifi(config: SimConfig) -> bool:
    """Whether a configuration needs this module's step (else the kinematic fast path)."""
    return (getattr(config, "plant", "kinematic") != "kinematic"
            or getattr(config, "sensors", "truth") != "truth"
            or int(getattr(config, "delay_max", 0)) > 0)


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


# --------------------------------------------------------------------------- sensors

def measure(p_rel, spec: PlantSpec, u):
    """Noisy relative position from range and LOS angles (u: uniform draw in (−1, 1)³)."""
    r = norm(p_rel)
    theta = jnp.arcsin(jnp.clip(p_rel[2] / jnp.where(r > 0, r, 1.0), -1.0, 1.0))
    psi = jnp.arctan2(p_rel[1], p_rel[0])
    r_m = r + spec.noise_r * u[0]
    return r_m * frames.los_direction(theta + spec.noise_ang * u[1], psi + spec.noise_ang * u[2])


def alpha_beta(x, v, z, T, spec: PlantSpec):
    """One alpha-beta filter update with period T (per element)."""
    xp = x + T * v
    e = z - xp
    return xp + spec.ab_alpha * e, v + (spec.ab_beta / T) * e


def inputs_from(p_rel, v_rel, v_P):
    """Geometry (LOS frame, own direction, law inputs) from a relative position/velocity."""
    zero = jnp.zeros_like(p_rel)
    return geometry(EngagementState(zero, v_P, p_rel, v_P + v_rel))


# --------------------------------------------------------------------------- the step

def make_step(k0, k1, params: EngagementParams, config: SimConfig):
    """Scan carry ``(state, held, acc, ext)`` and step for the non-kinematic configurations."""
    from jaxguide.sim.simulate import (INTEGRATORS, close_step, hold_command, initial_carry, input_draws,
                            segment_index, stream_key, uniform_draw)

    dt = config.dt
    step_fn = INTEGRATORS[config.integrator]
    bounds, spec = params.bounds, params.plant_spec
    fdt = jnp.result_type(float)
    zeros3 = jnp.zeros((3,) + jnp.shape(bounds.r_d), fdt)
    plant, filtered, L = config.plant, config.sensors == "filtered", int(config.delay_max)
    if plant not in ("kinematic",) + HIFI_PLANTS:
        raise ValueError(f"plant: unknown {plant!r}; allowed: kinematic, lagged, quadrotor")
    period = params.guidance_period_steps
    T_g = period.astype(fdt) * dt

    s0, cmd0, acc0 = initial_carry(params, config)
    skey_N, skey_W = stream_key(k0, k1, 2), stream_key(k0, k1, 3)

    p_rel0, v_rel0 = s0.p_T - s0.p_P, s0.v_T - s0.v_P
    ext0 = {}
    if plant == "lagged":
        ext0["a1"] = ext0["a2"] = jnp.zeros_like(zeros3)
    if plant == "quadrotor":
        z = jnp.zeros_like(bounds.r_d)
        ext0["att"] = Att(z, z, z, z)
    if filtered or L:
        ext0["x"], ext0["v"] = p_rel0, v_rel0      # estimate (or delayed truth) in use
    if L:
        ext0["buf"] = jnp.broadcast_to(jnp.concatenate([p_rel0, v_rel0])[None],
                                       (L + 1,) + (6,) + jnp.shape(bounds.r_d))
    use_est = filtered or L > 0

    def step(carry, k):
        s, held, acc, ext = carry
        ext = dict(ext)
        t = k * dt
        g = geometry(s)
        update = (k % period) == 0
        if use_est:
            sample = k // period
            p_rel, v_rel = s.p_T - s.p_P, s.v_T - s.v_P
            zmeas = measure(p_rel, spec, uniform_draw(skey_N, sample)) if filtered else p_rel
            meas = jnp.concatenate([zmeas, v_rel])
            if L:
                idx = jnp.arange(L + 1).reshape((L + 1,) + (1,) * (meas.ndim))
                slot = sample % (L + 1)
                buf = jnp.where(update & (idx == slot), meas[None], ext["buf"])
                read = (sample - jnp.minimum(spec.delay, L)) % (L + 1)
                meas_d = jnp.sum(jnp.where(idx == read, buf, 0.0), axis=0)
                ext["buf"] = buf
            else:
                meas_d = meas
            if filtered:
                x_new, v_new = alpha_beta(ext["x"], ext["v"], meas_d[:3], T_g, spec)
                x_new = jnp.where(k == 0, ext["x"], x_new)
                v_new = jnp.where(k == 0, ext["v"], v_new)
            else:
                x_new, v_new = meas_d[:3], meas_d[3:]
            ext["x"] = jnp.where(update, x_new, ext["x"])
            ext["v"] = jnp.where(update, v_new, ext["v"])
            g_law = inputs_from(ext["x"], ext["v"], s.v_P)
        else:
            g_law = g
        held = hold_command(k, g, held, params, config, inputs=g_law.inputs)
        u_T, u_D = input_draws(k, k0, k1, params, config)
        cmd_body = held.body
        if plant == "lagged":
            ext["a1"], ext["a2"], cmd_body = lag_achieved(ext, cmd_body, spec, dt)
        t_mid = t + 0.5 * dt
        act_P, act_T = step_actuations(t_mid, s, g, cmd_body, params, u_T, u_D)
        if use_est:   # the command is expressed in the frame the pursuer believes in
            a_body_P = plants.achieved_acceleration(t_mid, cmd_body, params.disturbance, u_D)
            act_P = engagement.hold_body(a_body_P, g_law.dir_P, g_law.frame)

        if plant == "quadrotor":
            a_cmd = engagement.actuate(engagement.hold_body(held.body, g_law.dir_P, g_law.frame), s.v_P)
            T, n_d, _ = thrust_setpoint(a_cmd, s.v_P, spec)
            phi_d, theta_d = attitude_from_direction(n_d)
            ideal = ~jnp.isfinite(spec.att_wn)
            att = ext["att"]
            att = Att(jnp.where(ideal, phi_d, att.phi), jnp.where(ideal, theta_d, att.theta),
                      jnp.where(ideal, 0.0, att.p), jnp.where(ideal, 0.0, att.q))
            u_W = uniform_draw(skey_W, segment_index(k, dt, spec.gust_hold))
            spec_fin = spec

            def f(tt, ss):
                es, at = ss
                d = engagement.derivatives(tt, es, act_P, act_T, params)
                a_P = quad_accel(tt, es.v_P, at, T, spec_fin, u_W)
                da = att_deriv(at, phi_d, theta_d, spec_fin)
                da = Att(*(jnp.where(ideal, 0.0, x) for x in da))
                return d._replace(v_P=a_P), da

            s_next, att_next = step_fn(f, t, (s, att), dt)
            ext["att"] = att_next
        else:
            s_next = step_fn(lambda tt, ss: engagement.derivatives(tt, ss, act_P, act_T, params), t, s, dt)
            s_next = engagement.project_speed(s_next, s, act_P, dt)   # as the kinematic step
        s_next, acc = close_step(k, s, s_next, held, acc, params, config)
        return (s_next, held, acc, ext), None

    return (s0, cmd0, acc0, ext0), step


# --------------------------------------------------------------------------- P-SITL-like cases

SITL_GUIDANCE_DT = 0.05     # the paper's 20 Hz guidance loop
SITL_PHI = 0.5              # boundary layer, m/s (the exact sign chatters at 20 Hz)


def sitl_a_lat_max(spec: PlantSpec | None = None) -> float:
    """Lateral command limit matched to the airframe: g tan(tilt_max) (≈ 9.8 m/s² at 45°)."""
    import numpy as np

    spec = spec or PlantSpec.make()
    return float(np.round(float(spec.g) * np.tan(float(spec.tilt_max)), 1))


def sitl_scenario(name: str, dt: float = 0.01, spec: PlantSpec | None = None,
                  guidance_dt: float = SITL_GUIDANCE_DT, phi: float = SITL_PHI,
                  a_lat_max: float | None = None) -> EngagementParams:
    """A paper scenario as the P-SITL-like case: quadrotor plant (``SimConfig(plant="quadrotor")``),
    guidance at 20 Hz with zero-order hold, boundary layer φ = 0.5 m/s and the lateral
    command limited to the airframe's tilt-limited authority."""
    from jaxguide.model.params import Gains, Limits
    from jaxguide.model.scenarios import paper_scenario

    spec = spec or PlantSpec.make()
    amax = sitl_a_lat_max(spec) if a_lat_max is None else a_lat_max
    return paper_scenario(name, gains=Gains.make(phi=phi), limits=Limits.make(a_lat_max=amax),
                          guidance_period_steps=max(1, int(round(guidance_dt / dt))), plant_spec=spec)
