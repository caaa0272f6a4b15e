"""The pieces every plant's scan step is built from, and the kinematic plant's step.

One step of the simulator, for every plant (:mod:`jaxguide.sim.simulate`
dispatches between the kinematic step here and the higher-fidelity step of
:mod:`jaxguide.sim.hifi`):

1. the law's command, refreshed every ``params.guidance_period_steps`` steps
   and held, piecewise constant, through the integrator's stages
   (:func:`hold_command`, a zero-order hold);
2. the step's unit draws of the target maneuver and the disturbance
   (:func:`input_draws`, counter-based, :mod:`jaxguide.sim.draws`);
3. the held actuations: the pursuer's under the hold convention ``SimConfig.hold``
   (:func:`pursuer_actuation`), the target's (:func:`jaxguide.model.engagement.target_actuation`),
   integrated by RK4 or Euler (:data:`INTEGRATORS`) — on the kinematic plant
   followed by the exact-speed projection (:func:`fly_kinematic`);
4. padding mask and streaming metrics (:func:`close_step`,
   :mod:`jaxguide.model.metrics`).

The kinematic scan carry is ``(state, held command, metric accumulator, held lateral)``
(:func:`initial_carry`); the higher-fidelity plants keep the held lateral in their fourth
element ``ext`` (key ``hold``) with their own state.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from jaxguide.model import disturbances, metrics
from jaxguide.model.engagement import (Actuation, derivatives, geometry, hold_body, initial_state,
                                      project_speed, target_actuation, turning)
from jaxguide.model.frames import dot, norm
from jaxguide.model.guidance import Command, guidance
from jaxguide.model.params import EngagementParams, SimConfig
from jaxguide.stl import stream as stl_stream
from jaxguide.sim.draws import profile_draw, segment_index, stream_key, uniform_draw


def rk4_step(f: Callable, t, s, dt):
    """Classical fourth-order Runge–Kutta step for ``ds/dt = f(t, s)`` on pytrees."""
    tm = jax.tree_util.tree_map
    k1 = f(t, s)
    k2 = f(t + 0.5 * dt, tm(lambda x, k: x + 0.5 * dt * k, s, k1))
    k3 = f(t + 0.5 * dt, tm(lambda x, k: x + 0.5 * dt * k, s, k2))
    k4 = f(t + dt, tm(lambda x, k: x + dt * k, s, k3))
    return tm(lambda x, a, b, c, d: x + (dt / 6.0) * (a + 2.0 * b + 2.0 * c + d), s, k1, k2, k3, k4)


def euler_step(f: Callable, t, s, dt):
    """Explicit Euler step."""
    return jax.tree_util.tree_map(lambda x, k: x + dt * k, s, f(t, s))


INTEGRATORS = {"rk4": rk4_step, "euler": euler_step}


def initial_carry(params: EngagementParams, config: SimConfig):
    """State, first command and metric accumulator at t = 0 (shared by every plant's step)."""
    s0 = initial_state(params)
    g0 = geometry(s0)
    cmd0 = guidance(g0.inputs, params.gains, params.bounds, params.limits, config.law)
    v_err0 = g0.inputs.V_P - params.bounds.V_d
    acc0 = metrics.init(g0.inputs.r, params.bounds, v_err0, g0.inputs.r_dot)
    if config.requirements:
        sig = stl_stream.signals(0.0 * g0.inputs.r, g0.inputs.r, g0.inputs.r_dot, v_err0, cmd0,
                                 params.bounds, config.tf)
        go = metrics.folds(acc0._replace(nonfinite=False), sig["eps"], v_err0, cmd0)[1]
        acc0 = acc0._replace(stl=stl_stream.init(_plan(config), sig, go))
    return s0, cmd0, acc0, jnp.zeros_like(s0.v_P)   # held lateral: set at k = 0 (a guidance instant)


def pursuer_actuation(k, t_mid, s, g_law, cmd_body, hact, params: EngagementParams,
                      config: SimConfig, dist_draw):
    """``(act_P, act_cmd, hact)``: the pursuer's actuation over step k (command plus
    disturbance), the command's alone, and the new held lateral state.

    The disturbance is sampled at the step's midpoint ``t_mid`` (second-order accurate for
    a smooth d(t)) and acts in the current body axes.  The command's lateral part is held
    between guidance updates by ``SimConfig.hold`` (:class:`~jaxguide.model.params.SimConfig`):
    ``inertial`` keeps the inertial vector L of the guidance instant (``hact`` = L),
    ``turning`` its turn vector X₀ × L (:func:`jaxguide.model.engagement.turning`),
    ``body`` re-expresses the body components in the current axes (no ``hact``).  At a
    guidance instant ``inertial`` is bit for bit the body-axes actuation of that instant.
    The command is expressed in the frame the law believes in (``g_law``).
    """
    a_body = disturbances.achieved_acceleration(t_mid, cmd_body, params.disturbance, dist_draw)
    now = hold_body(a_body, g_law.dir_P, g_law.frame)
    cmd_now = hold_body(cmd_body, g_law.dir_P, g_law.frame)
    if config.hold == "body":
        return now, cmd_now, hact
    update = (k % params.guidance_period_steps) == 0
    dist_lat = now.lateral - cmd_now.lateral
    if config.hold == "turning":
        hact = jnp.where(update, turning(cmd_now.lateral, s.v_P), hact)
        return (Actuation(now.radial, dist_lat, hact), Actuation(cmd_now.radial, 0.0 * hact, hact),
                hact)
    hact = jnp.where(update, cmd_now.lateral, hact)
    return (Actuation(now.radial, jnp.where(update, now.lateral, hact + dist_lat)),
            Actuation(cmd_now.radial, hact), hact)


def input_draws(k, k0, k1, params: EngagementParams, config: SimConfig):
    """Unit draws (u_T, u_D) of step k for the target maneuver and the disturbance.

    Random piecewise-constant segments when ``random_inputs``, zeros otherwise;
    a falsification profile (``target_profile_points``) replaces u_T.
    """
    zeros3 = jnp.zeros((3,) + jnp.shape(params.bounds.r_d), jnp.result_type(float))
    u_T = u_D = zeros3
    if config.random_inputs:
        u_T = uniform_draw(stream_key(k0, k1, 0), segment_index(k, config.dt, params.target.body_hold))
        u_D = uniform_draw(stream_key(k0, k1, 1),
                           segment_index(k, config.dt, params.disturbance.rand_hold))
    if config.target_profile_points:
        u_T = profile_draw(params.target.profile, k, config.n_steps, config.target_profile_points)
    return u_T, u_D


def hold_command(k, g, held: Command, params: EngagementParams, config: SimConfig,
                 inputs=None) -> Command:
    """The law's command, refreshed every ``guidance_period_steps`` steps, else held.

    ``inputs`` are the measurements the law sees (default: the truth ``g.inputs``).
    """
    new = guidance(g.inputs if inputs is None else inputs, params.gains, params.bounds,
                   params.limits, config.law)
    update = (k % params.guidance_period_steps) == 0
    return jax.tree_util.tree_map(lambda a, b: jnp.where(update, a, b), new, held)


def close_step(k, s, s_next, held: Command, acc, params: EngagementParams, config: SimConfig):
    """Fold the new sample into the metrics; freeze the state once the run has stopped.

    A stopped run (ε left (−a, b), or the state became non-finite:
    :attr:`jaxguide.model.metrics.Accumulator.stopped`) keeps its state — the
    law is undefined outside the set — and padding steps of a decimated scan
    are masked the same way.
    """
    dt, n_steps = config.dt, config.n_steps
    stride = config.save_stride or n_steps
    active = True
    keep = acc.stopped
    if -(-n_steps // stride) * stride != n_steps:    # static: only then can a step be inactive
        active = k < n_steps
        keep = keep | ~active
    s_next = jax.tree_util.tree_map(lambda a, b: jnp.where(keep, b, a), s_next, s)
    ss_start = int(round((1.0 - config.ss_fraction) * n_steps))
    rel = s_next.p_T - s_next.p_P
    r = norm(rel)
    rdot = dot(s_next.v_T - s_next.v_P, rel) / jnp.where(r > 0, r, 1.0)
    V_P, V_P0 = norm(s_next.v_P), norm(s.v_P)
    turn = jnp.sqrt(held.a_gamma * held.a_gamma + held.a_chi * held.a_chi) / jnp.where(
        V_P0 > 0, V_P0, 1.0)
    v_err = V_P - params.bounds.V_d
    stl = acc.stl
    if config.requirements:     # static: streamed only when the study states requirements
        sig = stl_stream.signals(k * dt + dt, r, rdot, v_err, held, params.bounds, config.tf)
        go = metrics.folds(acc, sig["eps"], v_err, held, active)[1]
        stl = stl_stream.update(_plan(config), stl, k + 1, sig, go, active)
    acc = metrics.update(acc, k * dt + dt, r, v_err, held, params.bounds, dt,
                         (k + 1) > ss_start, active, rdot=rdot,
                         speeds=V_P + norm(s_next.v_T), turn=turn, K1=params.gains.K1)
    return s_next, acc._replace(stl=stl)


def _plan(config: SimConfig):
    return stl_stream.plan(config.requirements, config.dt, config.n_steps)


def fly_kinematic(t, s, act_P, act_T, params: EngagementParams, config: SimConfig):
    """The kinematic plant over one step: integrate under the held actuations, then
    restore the pursuer's exact speed (:func:`jaxguide.model.engagement.project_speed`)."""
    dt = config.dt
    step_fn = INTEGRATORS[config.integrator]
    s_next = step_fn(lambda tt, ss: derivatives(tt, ss, act_P, act_T, params), t, s, dt)
    return project_speed(s_next, s, act_P, dt)


def make_kinematic_step(k0, k1, params: EngagementParams, config: SimConfig):
    """Initial carry ``(state, held, acc, hact)`` and step of the kinematic plant with truth sensors.

    The fast path: no plant state, the law sees the true geometry.
    """
    dt = config.dt

    def step(carry, k):
        s, held, acc, hact = carry
        t = k * dt
        g = geometry(s)
        held = hold_command(k, g, held, params, config)
        u_T, u_D = input_draws(k, k0, k1, params, config)
        act_P, _, hact = pursuer_actuation(k, t + 0.5 * dt, s, g, held.body, hact, params, config, u_D)
        act_T = target_actuation(s, g, params, u_T)
        s_next = fly_kinematic(t, s, act_P, act_T, params, config)
        s_next, acc = close_step(k, s, s_next, held, acc, params, config)
        return (s_next, held, acc, hact), None

    return initial_carry(params, config), step
