"""Fixed-step integration of one engagement: RK4 / Euler inside ``lax.scan``.

Guidance runs at its own rate with a zero-order hold: the command is
recomputed every ``params.guidance_period_steps`` steps (1 = every step, the
default) and held, piecewise constant, through the integrator's stages.  The
target's random maneuver and the random disturbance are piecewise constant on
the step grid too, drawn from ``fold_in(key, segment)``: a function of the
engagement key and time only, so results do not depend on batching.

Streaming metrics live in the carry (:mod:`jaxguide.metrics`); a trajectory
is recorded only when ``SimConfig.save_stride`` is set, every that many steps.
"""

from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp

from . import metrics
from .engagement import EngagementState, derivatives, geometry, initial_state, step_actuations
from .frames import safe_norm
from .guidance import Command, guidance
from .params import EngagementParams, SimConfig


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


def _segment_draw(key, stream: int, k, dt, hold):
    """Uniform [−1, 1]³ draw held over segments of ``hold`` s, on the step grid."""
    seg = jnp.floor((k.astype(jnp.result_type(float)) + 0.5) * dt / hold).astype(jnp.int32)
    sub = jax.random.fold_in(jax.random.fold_in(key, stream), seg)
    return jax.random.uniform(sub, (3,), minval=-1.0, maxval=1.0)


def _record(t, s: EngagementState, cmd: Command):
    return dict(t=t, p_P=s.p_P, v_P=s.v_P, p_T=s.p_T, v_T=s.v_T, a_r=cmd.a_r,
                a_gamma=cmd.a_gamma, a_chi=cmd.a_chi, U=cmd.U, z=cmd.z, J=cmd.J, D=cmd.D)


def simulate(key, params: EngagementParams, config: SimConfig):
    """Simulate one engagement.

    Args:
        key: PRNG key of this engagement (used only with ``random_inputs``).
        params: swept values (a pytree; vmap over it for a batch).
        config: static settings.

    Returns:
        ``(metrics, trajectory)``: the metric dict of :mod:`jaxguide.metrics`
        and, when ``config.save_stride`` is set, a dict of arrays sampled every
        ``save_stride`` steps from t = 0 (else ``None``).
    """
    dt, n_steps = config.dt, config.n_steps
    step_fn = INTEGRATORS[config.integrator]
    gains, bounds, limits = params.gains, params.bounds, params.limits
    ss_start = int(round((1.0 - config.ss_fraction) * n_steps))
    zeros3 = jnp.zeros((3,), jnp.result_type(float))

    s0 = initial_state(params)
    g0 = geometry(s0)
    cmd0 = guidance(g0.inputs, gains, bounds, limits, config.law)
    acc0 = metrics.init(g0.inputs.r, bounds, g0.inputs.V_P - bounds.V_d)

    def step(carry, k):
        s, held, acc = carry
        t = k * dt
        g = geometry(s)
        new = guidance(g.inputs, gains, bounds, limits, config.law)
        update = (k % params.guidance_period_steps) == 0
        held = jax.tree_util.tree_map(lambda a, b: jnp.where(update, a, b), new, held)
        if config.random_inputs:
            u_T = _segment_draw(key, 0, k, dt, params.target.body_hold)
            u_D = _segment_draw(key, 1, k, dt, params.disturbance.rand_hold)
        else:
            u_T = u_D = zeros3
        act_P, act_T = step_actuations(t + 0.5 * dt, s, g, held.body, params, u_T, u_D)
        s_next = step_fn(lambda tt, ss: derivatives(tt, ss, act_P, act_T, params), t, s, dt)
        active = k < n_steps
        s_next = jax.tree_util.tree_map(lambda a, b: jnp.where(active, a, b), s_next, s)
        r = safe_norm(s_next.p_T - s_next.p_P)
        v_err = safe_norm(s_next.v_P) - bounds.V_d
        acc = metrics.update(acc, t + dt, r, v_err, held, bounds, dt, (k + 1) > ss_start, active)
        return (s_next, held, acc), None

    stride = config.save_stride or n_steps
    n_outer = -(-n_steps // stride)

    def block(carry, j):
        carry, _ = jax.lax.scan(step, carry, j * stride + jnp.arange(stride, dtype=jnp.int32))
        s, held, _ = carry
        t_end = jnp.minimum((j + 1) * stride, n_steps) * dt
        return carry, (_record(t_end, s, held) if config.save_stride else None)

    (_, _, acc), recs = jax.lax.scan(block, (s0, cmd0, acc0), jnp.arange(n_outer, dtype=jnp.int32))
    traj = None
    if config.save_stride:
        first = _record(jnp.zeros_like(bounds.r_d), s0, cmd0)
        traj = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b]), first, recs)
    return metrics.finalize(acc), traj


@functools.partial(jax.jit, static_argnames="config")
def simulate_jit(key, params: EngagementParams, config: SimConfig):
    """``simulate`` compiled for one engagement."""
    return simulate(key, params, config)


@functools.partial(jax.jit, static_argnames="config")
def simulate_batch(keys, params: EngagementParams, config: SimConfig):
    """``simulate`` vmapped over a leading batch axis of ``keys`` and every param leaf."""
    return jax.vmap(simulate, in_axes=(0, 0, None))(keys, params, config)
