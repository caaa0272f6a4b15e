"""Fixed-step integration of one engagement: RK4 / Euler inside ``lax.scan``.

Guidance runs at its own rate with a zero-order hold: the command is
recomputed every ``params.guidance_period_steps`` steps (1 = every step, the
default) and held, piecewise constant, through the integrator's stages.  The
target's random maneuver and the random disturbance are piecewise constant on
the step grid too, drawn by :func:`jaxguide.sim.draws.uniform_draw`, a
counter-based hash of (key, stream, segment index): a function of the
engagement key and time only, so results do not depend on batching.

One step (:func:`make_step`) is the kinematic plant's
(:func:`jaxguide.sim.stepkit.make_kinematic_step`) unless the configuration
needs a higher-fidelity plant or sensor model (:func:`needs_hifi`,
:func:`jaxguide.sim.hifi.make_step`); both are built from the pieces of
:mod:`jaxguide.sim.stepkit`.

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

import jax
import jax.numpy as jnp

from jaxguide.model import metrics
from jaxguide.model.engagement import EngagementState
from jaxguide.model.guidance import Command
from jaxguide.model.params import EngagementParams, SimConfig
from jaxguide.sim import hifi
from jaxguide.sim.draws import key_words
from jaxguide.sim.stepkit import make_kinematic_step
from jaxguide.stl import stream as stl_stream

#: Rows per vector register at the widest ISA (AVX-512, float32).  Every batch a
#: sweep, a rerun or a report computes holds a multiple of this many rows per
#: device, so the same loops (no batch-1 program, no scalar remainder) compute
#: every engagement: results are bitwise independent of batching at native ISA.
LANES = 16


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


def needs_hifi(config: SimConfig) -> bool:
    """Whether a configuration needs the higher-fidelity step (else the kinematic fast path)."""
    return (getattr(config, "plant", "kinematic") != "kinematic"
            or getattr(config, "sensors", "truth") != "truth"
            or int(getattr(config, "delay_max", 0)) > 0)


def make_step(k0, k1, params: EngagementParams, config: SimConfig):
    """Initial scan carry and the one-step function ``step(carry, k) -> (carry, None)``.

    Parameters of any batch shape (3-vectors ``(3, *batch)``).  Exposed so the
    cost of exactly one step can be compiled and inspected
    (:func:`jaxguide.sim.workload.step_cost`).  The kinematic plant with truth
    sensors takes the fast path (:func:`jaxguide.sim.stepkit.make_kinematic_step`,
    carry ``(s, held, acc)``); the lagged and quadrotor plants and the sensor
    models have their own step (:func:`jaxguide.sim.hifi.make_step`, carry
    ``(s, held, acc, ext)``), built from the same pieces.
    """
    if needs_hifi(config):
        return hifi.make_step(k0, k1, params, config)
    return make_kinematic_step(k0, k1, params, config)


#: Steps between the early-exit checks of a run without a trajectory (the largest divisor
#: of n_steps up to this; below :data:`MIN_EXIT_BLOCK` the run has no early exit).
EXIT_BLOCK, MIN_EXIT_BLOCK = 500, 50


def exit_block(n_steps: int) -> int | None:
    """Steps per early-exit block: the largest divisor of ``n_steps`` ≤ :data:`EXIT_BLOCK`,
    or None when it is below :data:`MIN_EXIT_BLOCK` (a check every few steps costs more
    than it saves)."""
    best = max(d for d in range(1, min(EXIT_BLOCK, n_steps) + 1) if n_steps % d == 0)
    return best if best >= MIN_EXIT_BLOCK else None


def finalize(acc, params: EngagementParams, config: SimConfig, k_done=None) -> dict:
    """The metric dict, with the requirements' ``robustness.<name>`` / ``satisfied.<name>``
    when the configuration streams any (:mod:`jaxguide.stl.stream`; ``k_done``: the last
    sample of a scan that ended early)."""
    m = metrics.finalize(acc, params.bounds, config.dt)
    if config.requirements:
        pl = stl_stream.plan(config.requirements, config.dt, config.n_steps)
        stl = acc.stl if k_done is None else stl_stream.flush(pl, acc.stl, k_done)
        m.update(stl_stream.finalize(pl, stl, acc.nonfinite))
    return m


def _simulate(k0, k1, params: EngagementParams, config: SimConfig):
    """The simulator on parameters of any batch shape (3-vectors ``(3, *batch)``).

    Without a trajectory the scan runs in blocks and ends when every engagement of the
    batch has stopped (:attr:`jaxguide.model.metrics.Accumulator.stopped`: a stopped
    run's state and metrics are frozen, so the remaining steps change nothing).
    """
    dt, n_steps = config.dt, config.n_steps
    carry0, step = make_step(k0, k1, params, config)
    block_len = None if config.save_stride else exit_block(n_steps)
    if block_len is not None:
        def running(c):
            j, carry = c
            return (j * block_len < n_steps) & ~jnp.all(carry[2].stopped)

        def advance(c):
            j, carry = c
            carry, _ = jax.lax.scan(step, carry, j * block_len + jnp.arange(block_len, dtype=jnp.int32))
            return j + 1, carry

        j, carry = jax.lax.while_loop(running, advance, (jnp.int32(0), carry0))
        return finalize(carry[2], params, config, j * block_len), None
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
    return finalize(acc, params, config), traj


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


def simulate_jit(key, params: EngagementParams, config: SimConfig):
    """``simulate`` for one engagement, computed as row 0 of a :data:`LANES`-row batch.

    A batch of one is a different program (XLA drops the unit batch axis and
    contracts a·b + c into FMAs elsewhere than in the batched loops), whose
    last bits differ from a sweep's; padded to :data:`LANES` copies it runs
    the sweep's own batched code, so its metrics equal the sweep row's bit for
    bit at the native instruction set (tests/test_speed_paths.py).  The copies
    are made outside ``jit`` so XLA cannot fold them back into scalar code.
    """
    keys, batch = pad_one(key, params)
    m, traj = simulate_batch(keys, batch, config)
    return jax.tree_util.tree_map(lambda x: x[0], (m, traj))


simulate_jit._cache_size = lambda: simulate_batch._cache_size()   # compile count (reproduce)


def pad_one(key, params: EngagementParams):
    """``(keys, params)`` of :data:`LANES` copies of one engagement (a leading batch axis)."""
    keys = jnp.stack([key] * LANES)
    return keys, jax.tree_util.tree_map(lambda x: jnp.stack([jnp.asarray(x)] * LANES), params)


def lanes_multiple(n: int, n_devices: int = 1) -> int:
    """``n`` rounded up so each of ``n_devices`` shards holds a multiple of :data:`LANES` rows."""
    step = LANES * max(1, int(n_devices))
    return -(-max(1, int(n)) // step) * step


@functools.partial(jax.jit, static_argnames="config")
def simulate_batch(keys, params: EngagementParams, config: SimConfig):
    """``simulate`` over a leading batch axis of ``keys`` and every param leaf.

    Equivalent to ``jax.vmap(simulate, in_axes=(0, 0, None))`` (same outputs,
    batch axis first) but laid out as structure-of-arrays, see
    :func:`simulate_soa`.
    """
    return simulate_soa(keys, params, config)
