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
per-step cost are constant in time.  The batch is sharded over every local
device of the default backend (on a CPU, ``jax_num_cpu_devices`` host
devices, one per core: XLA's CPU client runs one fused loop on one thread, so
this is how both cores are used) with ``shard_map``; each device simulates its
slice independently, no communication.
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
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

try:
    from jax import shard_map
except ImportError:  # older JAX: still in jax.experimental
    from jax.experimental.shard_map import shard_map

from jaxguide.model.params import EngagementParams, SimConfig, TargetSpec
from jaxguide.model.scenarios import paper_scenario
from jaxguide.sim import simulate as integrate
from jaxguide.sim.draws import key_words

BODY_AMAX = (0.2, 1.0, 1.0)
BODY_HOLD = 1.0


def configure_cpu_devices(n: int | None = None) -> None:
    """Ask for ``n`` host devices (default: one per core); must run before JAX starts its backend."""
    n = int(n or os.cpu_count() or 1)
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except Exception:  # older JAX or backend already up: fall back to the XLA flag
        flag = f"--xla_force_host_platform_device_count={n}"
        if flag not in os.environ.get("XLA_FLAGS", ""):
            os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + flag).strip()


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


def sharded_simulator(config: SimConfig, devices=None):
    """A jitted ``(keys, params) -> metrics`` with the batch split over ``devices``."""
    devices = list(devices if devices is not None else jax.local_devices())
    if len(devices) == 1:
        return jax.jit(lambda k, p: integrate.simulate_soa(k, p, config)[0]), None
    mesh = Mesh(np.array(devices), ("b",))
    body = lambda k, p: integrate.simulate_soa(k, p, config)[0]  # noqa: E731
    try:  # each shard's scan carry mixes per-shard and constant values: no VMA check
        fn = shard_map(body, mesh=mesh, in_specs=(P("b"), P("b")), out_specs=P("b"), check_vma=False)
    except TypeError:  # older JAX
        fn = shard_map(body, mesh=mesh, in_specs=(P("b"), P("b")), out_specs=P("b"), check_rep=False)
    return jax.jit(fn), NamedSharding(mesh, P("b"))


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
    draw are not FLOPs.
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
        ca = jax.jit(f).lower(k0, k1, soa).compile().cost_analysis()
        ca = ca[0] if isinstance(ca, (list, tuple)) else ca
        return {k: float(ca.get(k, 0.0)) for k in ("flops", "transcendentals", "bytes accessed")}

    full, init = cost(one), cost(init_only)
    return {k: (full[k] - init[k]) / batch for k in full}


def _dtype_name():
    return str(jnp.zeros(()).dtype)


def measure(batch: int, n_steps: int, dt: float = 0.01, repeats: int = 3, devices=None,
            seed: int = 0) -> dict:
    """Time jaxguide's batch simulator on the benchmark workload.

    Compile time (lowering + XLA compile) is reported apart; the rate is the
    median over ``repeats`` timed runs after one warm-up run.
    """
    devices = list(devices if devices is not None else jax.local_devices())
    n_dev = len(devices)
    if batch % n_dev:
        devices, n_dev = devices[:1], 1
    config = workload_config(n_steps, dt)
    keys, params = workload(batch, seed)
    fn, sharding = sharded_simulator(config, devices)
    if sharding is not None:
        keys, params = jax.device_put((keys, params), sharding)
    t0 = time.perf_counter()
    compiled = fn.lower(keys, params).compile()
    compile_s = time.perf_counter() - t0
    out = compiled(keys, params)
    jax.block_until_ready(out)
    times = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        out = compiled(keys, params)
        jax.block_until_ready(out)
        times.append(time.perf_counter() - t0)
    med = statistics.median(times)
    eps_max = np.asarray(out["eps_max"])
    dev = devices[0]
    return dict(
        impl="jaxguide", batch=int(batch), steps=int(n_steps), dt=float(dt), tf=float(n_steps * dt),
        dtype=_dtype_name(), device=f"{dev.platform}:{getattr(dev, 'device_kind', '')}".rstrip(":"),
        n_devices=n_dev, compile_s=compile_s, run_s=times, median_s=med,
        engagement_steps_per_s=batch * n_steps / med, best_engagement_steps_per_s=batch * n_steps / min(times),
        peak_rss_mb=peak_rss_mb(), finite=bool(np.isfinite(eps_max).all()),
        eps_max_mean=float(np.nanmean(eps_max)), jax_version=jax.__version__,
        cpu=platform.processor() or platform.machine(), load_avg=os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
    )
