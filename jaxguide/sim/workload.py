"""Throughput workload of jaxguide's own batch simulator (``jaxguide bench``).

The workload is fixed so numbers from different machines compare: the paper's
CVT geometry (pursuer at [0, 0, 15] m, target 16.97 m away moving at 2 m/s,
r_d = 8 m, V_d = 5 m/s, K1 = 0.008, K2 = 30, exact ``sign`` (phi = 0), the
corrected law) with a *bounded random body-frame target maneuver*:
``body_amax = (0.2, 1.0, 1.0)`` m/s², redrawn every 1 s
(``SimConfig(random_inputs=True)``), each engagement with its own key;
fixed-step RK4 at ``dt`` (0.01 s by default), metrics only (no trajectory).

The figure of merit is *engagement-steps per second* (batch × steps / s),
independent of the simulated duration because the simulator's memory and
per-step cost are constant in time.  What is timed is the sweep's own path
(:func:`measure`): the batch in tiles of ``chunk`` engagements, each tile one
call of the sweep's compiled chunk (the whole time scan inside it), split over
every local device with one thread per device (on a CPU, ``jax_num_cpu_devices``
host devices, one per core: XLA's CPU client runs one fused loop on one thread,
so this is how both cores are used).  The runner is passed in
(:class:`jaxguide.study.chunks.ChunkRunner`, the study layer's), so the bench
cannot drift from what a sweep runs.
"""

from __future__ import annotations

import os
import platform
import resource
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxguide.model.params import EngagementParams, SimConfig, TargetSpec
from jaxguide.model.scenarios import paper_scenario
from jaxguide.sim import simulate as integrate
from jaxguide.sim.batching import padded_indices
from jaxguide.sim.draws import key_words

BODY_AMAX = (0.2, 1.0, 1.0)
BODY_HOLD = 1.0


def workload_params(random_maneuver: bool = True) -> EngagementParams:
    """One engagement of the benchmark family (float dtype = JAX's default at call time)."""
    p = paper_scenario("CVT")
    amax = BODY_AMAX if random_maneuver else 0.0
    tgt = TargetSpec.make(V_T0=2.0, gamma_T0=np.deg2rad(10.0), chi_T0=np.deg2rad(10.0),
                          body_amax=amax, body_hold=BODY_HOLD)
    return p.replace(target=tgt)


def workload(batch: int, seed: int = 0, random_maneuver: bool = True):
    """``(keys, params)`` of a batch: shared parameters, one key per engagement."""
    p = workload_params(random_maneuver)
    params = jax.tree_util.tree_map(lambda x: jnp.array(np.broadcast_to(np.asarray(x), (batch,) + x.shape)), p)
    keys = jax.random.split(jax.random.PRNGKey(seed), batch)
    return keys, params


def workload_config(n_steps: int, dt: float = 0.01) -> SimConfig:
    return SimConfig(dt=float(dt), n_steps=int(n_steps), integrator="rk4", law="corrected",
                     save_stride=None, random_inputs=True)


def peak_rss_mb() -> float:
    """Peak resident set size of this process (VmHWM), MiB."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def step_cost(batch: int = 1024, dt: float = 0.01):
    """FLOPs, transcendentals and bytes of ONE step per engagement, from the compiled HLO.

    Compiles exactly one call of the scan body (:func:`jaxguide.sim.simulate.make_step`)
    on a batch and divides XLA's ``cost_analysis()`` by the batch size.  XLA
    counts each elementwise float add/mul/div/compare/select as one FLOP and
    sqrt (and any exp/log/trig) as a transcendental; integer ops of the random
    draw are not FLOPs.  ``kernels``: the loop fusions of one step (each a separate pass
    over the batch's arrays; a count per step, not per engagement).
    """
    keys, params = workload(batch)
    config = workload_config(100, dt)
    k0, k1 = key_words(keys)
    soa = integrate.to_soa(params)

    def one(k0, k1, soa):
        carry, step = integrate.make_step(k0, k1, soa, config)
        return step(carry, jnp.int32(7))[0]

    def init_only(k0, k1, soa):
        return integrate.make_step(k0, k1, soa, config)[0]

    def cost(f):
        compiled = jax.jit(f).lower(k0, k1, soa).compile()
        ca = compiled.cost_analysis()
        ca = ca[0] if isinstance(ca, (list, tuple)) else ca
        out = {k: float(ca.get(k, 0.0)) for k in ("flops", "transcendentals", "bytes accessed")}
        # each fusion of the entry computation is one loop over the batch (one kernel call)
        txt = compiled.as_text()
        out["kernels"] = float(txt[txt.find("ENTRY"):].count(" fusion("))
        return out

    full, init = cost(one), cost(init_only)
    res = {k: (full[k] - init[k]) / batch for k in full}
    res["kernels"] = full["kernels"] - init["kernels"]   # per step, not per engagement
    return res


def _dtype_name():
    return str(jnp.zeros(()).dtype)


def tile_params(padded: int, random_maneuver: bool = True) -> EngagementParams:
    """The parameters of one tile of ``padded`` rows (every engagement shares them)."""
    return workload(padded, random_maneuver=random_maneuver)[1]


def tile_ids(batch: int, chunk: int, padded: int) -> list[np.ndarray]:
    """Engagement ids of each tile of a ``batch``, as a sweep pads its chunks
    (:func:`jaxguide.sim.batching.padded_indices`)."""
    return [padded_indices(lo, min(batch, lo + chunk), padded) for lo in range(0, batch, chunk)]


def _run_tiles(runner, tiles, params, chunk: int, batch: int) -> dict:
    """Every tile through ``runner``, its padding rows dropped (as a sweep stores them)."""
    outs = [runner(ids, params) for ids in tiles]
    keep = [min(chunk, batch - j * chunk) for j in range(len(tiles))]
    return {k: np.concatenate([np.asarray(o[k])[:n] for o, n in zip(outs, keep)]) for k in outs[0]}


def measure(runner, batch: int, chunk: int, n_steps: int, dt: float = 0.01,
            repeats: int = 3) -> dict:
    """Time the sweep's path on the benchmark workload: ``batch`` engagements in tiles of
    ``chunk``, each tile one call of ``runner`` (``(ids, params) -> metrics``, padded to
    ``runner.padded_size(chunk)`` rows, split over ``runner.devices``).

    The rate is the median over ``repeats`` timed runs after one warm-up run;
    ``compile_s`` is the first tile's time less one tile's share of that median
    (the compilation, one per device, concurrently).
    """
    chunk = min(int(chunk), int(batch))
    padded = runner.padded_size(chunk)
    tiles, params = tile_ids(batch, chunk, padded), tile_params(padded)
    t0 = time.perf_counter()
    runner(tiles[0], params)
    first_s = time.perf_counter() - t0
    times = []
    for _ in range(1 + max(1, repeats)):
        t0 = time.perf_counter()
        out = _run_tiles(runner, tiles, params, chunk, batch)
        times.append(time.perf_counter() - t0)
    times = times[1:]                                # the first full run warms caches
    med = statistics.median(times)
    eps_max = out["eps_max"]
    dev = runner.devices[0]
    return dict(
        impl="jaxguide", path="tiles", batch=int(batch), chunk=chunk, chunk_padded=int(padded),
        n_tiles=len(tiles), steps=int(n_steps), dt=float(dt), tf=float(n_steps * dt),
        dtype=_dtype_name(), device=f"{dev.platform}:{getattr(dev, 'device_kind', '')}".rstrip(":"),
        n_devices=len(runner.devices), compile_s=max(first_s - med / len(tiles), 0.0), run_s=times,
        median_s=med, engagement_steps_per_s=batch * n_steps / med,
        best_engagement_steps_per_s=batch * n_steps / min(times),
        peak_rss_mb=peak_rss_mb(), finite=bool(np.isfinite(eps_max).all()),
        eps_max_mean=float(np.nanmean(eps_max)), jax_version=jax.__version__,
        xla_flags=os.environ.get("XLA_FLAGS", ""),
        cpu=platform.processor() or platform.machine(), load_avg=os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
    )
