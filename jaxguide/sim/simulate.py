"""Fixed-step integration of one engagement: RK4 / Euler inside ``lax.scan``.

Guidance runs at its own rate with a zero-order hold: the command is
recomputed every ``params.guidance_period_steps`` steps (1 = every step, the
default) and held, piecewise constant, through the integrator's stages.  The
target's random maneuver and the random disturbance are piecewise constant on
the step grid too, drawn by :func:`uniform_draw`, a counter-based hash of
(key, stream, segment index): a function of the engagement key and time only,
so results do not depend on batching.

A batch is simulated in structure-of-arrays layout: :func:`simulate_batch`
moves the batch axis of every parameter to the end (3-vectors become
``(3, B)``, :mod:`jaxguide.model.frames`) and runs the same elementwise code as
:func:`simulate`, so each step is a handful of fused loops over contiguous
per-component arrays instead of ``vmap``-ed ``(B, 3)`` operations.

Streaming metrics live in the carry (:mod:`jaxguide.model.metrics`); a trajectory
is recorded only when ``SimConfig.save_stride`` is set, every that many steps.
"""

from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp

from jaxguide.model import metrics
from jaxguide.sim.draws import key_words, profile_draw, segment_index, stream_key, uniform_draw
from jaxguide.model.engagement import (EngagementState, derivatives, geometry, initial_state, project_speed,
                         step_actuations)
from jaxguide.model.frames import norm
from jaxguide.model.guidance import Command, guidance
from jaxguide.model.params import EngagementParams, SimConfig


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


def _record(t, s: EngagementState, cmd: Command):
    return dict(t=t + jnp.zeros_like(cmd.a_r), p_P=s.p_P, v_P=s.v_P, p_T=s.p_T, v_T=s.v_T, a_r=cmd.a_r,
                a_gamma=cmd.a_gamma, a_chi=cmd.a_chi, U=cmd.U, z=cmd.z, J=cmd.J, D=cmd.D)


def simulate(key, params: EngagementParams, config: SimConfig):
    """Simulate one engagement.

    Args:
        key: PRNG key of this engagement (used only with ``random_inputs``).
        params: swept values (a pytree; vmap over it for a batch).
        config: static settings.

    Returns:
        ``(metrics, trajectory)``: the metric dict of :mod:`jaxguide.model.metrics`
        and, when ``config.save_stride`` is set, a dict of arrays sampled every
        ``save_stride`` steps from t = 0 (else ``None``).
    """
    k0, k1 = key_words(key)
    return _simulate(k0, k1, params, config)


def initial_carry(params: EngagementParams, config: SimConfig):
    """State, first command and metric accumulator at t = 0 (shared by every plant's step)."""
    s0 = initial_state(params)
    g0 = geometry(s0)
    cmd0 = guidance(g0.inputs, params.gains, params.bounds, params.limits, config.law)
    acc0 = metrics.init(g0.inputs.r, params.bounds, g0.inputs.V_P - params.bounds.V_d)
    return s0, cmd0, acc0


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
    """Mask padding steps of a decimated scan and fold the new sample into the metrics."""
    dt, n_steps = config.dt, config.n_steps
    stride = config.save_stride or n_steps
    active = True
    if -(-n_steps // stride) * stride != n_steps:    # static: only then can a step be inactive
        active = k < n_steps
        s_next = jax.tree_util.tree_map(lambda a, b: jnp.where(active, a, b), s_next, s)
    ss_start = int(round((1.0 - config.ss_fraction) * n_steps))
    r = norm(s_next.p_T - s_next.p_P)
    v_err = norm(s_next.v_P) - params.bounds.V_d
    acc = metrics.update(acc, k * dt + dt, r, v_err, held, params.bounds, dt,
                         (k + 1) > ss_start, active)
    return s_next, acc


def make_step(k0, k1, params: EngagementParams, config: SimConfig):
    """Initial scan carry and the one-step function ``step(carry, k) -> (carry, None)``.

    Parameters of any batch shape (3-vectors ``(3, *batch)``).  Exposed so the
    cost of exactly one step can be compiled and inspected
    (:func:`jaxguide.sim.workload.step_cost`).  The lagged and quadrotor plants and
    the sensor models have their own step (:mod:`jaxguide.sim.hifi`), built
    from the same pieces.
    """
    from jaxguide.sim import hifi as plants_hifi
    if plants_hifi.needs_hifi(config):  # lagged/quadrotor plants, sensors: carry (s, held, acc, ext)
        return plants_hifi.make_step(k0, k1, params, config)
    dt = config.dt
    step_fn = INTEGRATORS[config.integrator]

    def step(carry, k):
        s, held, acc = carry
        t = k * dt
        g = geometry(s)
        held = hold_command(k, g, held, params, config)
        u_T, u_D = input_draws(k, k0, k1, params, config)
        act_P, act_T = step_actuations(t + 0.5 * dt, s, g, held.body, params, u_T, u_D)
        s_next = step_fn(lambda tt, ss: derivatives(tt, ss, act_P, act_T, params), t, s, dt)
        s_next = project_speed(s_next, s, act_P, dt)
        s_next, acc = close_step(k, s, s_next, held, acc, params, config)
        return (s_next, held, acc), None

    return initial_carry(params, config), step


def _simulate(k0, k1, params: EngagementParams, config: SimConfig):
    """The simulator on parameters of any batch shape (3-vectors ``(3, *batch)``)."""
    dt, n_steps = config.dt, config.n_steps
    carry0, step = make_step(k0, k1, params, config)
    stride = config.save_stride or n_steps
    n_outer = -(-n_steps // stride)

    def block(carry, j):
        carry, _ = jax.lax.scan(step, carry, j * stride + jnp.arange(stride, dtype=jnp.int32))
        s, held = carry[0], carry[1]
        t_end = jnp.minimum((j + 1) * stride, n_steps) * dt
        return carry, (_record(t_end, s, held) if config.save_stride else None)

    carry, recs = jax.lax.scan(block, carry0, jnp.arange(n_outer, dtype=jnp.int32))
    acc = carry[2]
    traj = None
    if config.save_stride:
        first = _record(jnp.zeros_like(params.bounds.r_d), carry0[0], carry0[1])
        traj = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b]), first, recs)
    return metrics.finalize(acc), traj


def to_soa(params: EngagementParams) -> EngagementParams:
    """Batch-leading parameters (leaves ``(B,)``, ``(B, 3)``) to the simulator's layout
    (``(B,)``, ``(3, B)``)."""
    return jax.tree_util.tree_map(lambda x: jnp.moveaxis(x, 0, -1), params)


def simulate_soa(keys, params: EngagementParams, config: SimConfig):
    """:func:`simulate_batch` without ``jit`` (for ``shard_map`` or an outer ``jit``).

    Same inputs and outputs as :func:`simulate_batch`; the batch runs as
    structure-of-arrays (no ``vmap``), each engagement computing exactly what
    :func:`simulate` computes for it.
    """
    k0, k1 = key_words(keys)
    m, traj = _simulate(k0, k1, to_soa(params), config)
    if traj is not None:
        # (n_rec, B) -> (B, n_rec);  (n_rec, 3, B) -> (B, n_rec, 3)
        traj = jax.tree_util.tree_map(lambda x: jnp.moveaxis(x, -1, 0), traj)
    return m, traj


@functools.partial(jax.jit, static_argnames="config")
def simulate_jit(key, params: EngagementParams, config: SimConfig):
    """``simulate`` compiled for one engagement."""
    return simulate(key, params, config)


@functools.partial(jax.jit, static_argnames="config")
def simulate_batch(keys, params: EngagementParams, config: SimConfig):
    """``simulate`` over a leading batch axis of ``keys`` and every param leaf.

    Equivalent to ``jax.vmap(simulate, in_axes=(0, 0, None))`` (same outputs,
    batch axis first) but laid out as structure-of-arrays, see
    :func:`simulate_soa`.
    """
    return simulate_soa(keys, params, config)
