"""One chunk of a study: the compiled simulator, the padded batch, the result table.

* **Chunks.** Rows ``[j·C, (j+1)·C)`` form chunk j.  Every chunk is padded
  to the same shape (the last row repeated, its results dropped;
  :func:`jaxguide.sim.batching.padded_indices`) and rounded up to a multiple
  of the device count, so the study compiles the simulator once.  On a CPU
  with several cores the chunk is split over ``jax_num_cpu_devices`` host
  devices with ``shard_map`` (XLA runs one fused loop on one thread; the CLI
  asks for one device per core).  By default every local device is used
  (``devices=n``: the first n).
* **Keys.** Engagement ``id`` simulates with the key
  :func:`jaxguide.sim.draws.engagement_keys` gives it (``fold_in(key(seed), id)``);
  dispersion values are in the table (a function of the study only).  With
  the CPU ISA pinned to AVX (``jaxguide/__init__.py``: no FMA contraction,
  so vectorized and scalar code round identically) the results are
  bitwise independent of chunk size, padding, device count and of whether a
  trajectory is recorded; this is tested.
* **Status.** ``nonfinite`` (the state became NaN/Inf; metrics frozen at the
  last finite sample), else ``violated`` (ε left (−a, b)), else ``ok``.
  Nothing raises inside the compiled code; the sweep always finishes.
* **Steady-state columns** (host side, float64, from the engagement's own
  inputs): ``delta_bound`` (:func:`theory.delta_bound`), ``guidance_h``
  (guidance period in s), ``ss_bound_printed`` / ``ss_bound_holds``
  (``eps_ss <= bound``), ``ss_bound_corrected`` / ``ss_bound_corrected_holds``
  (NaN bound and False where no bound is derived), ``k2_condition_met``
  (printed sum of bounds) and ``k2_condition_met_tight`` (norm bound).
  Holds-columns are False for non-finite engagements.

Both runners use this module: the local one (:mod:`jaxguide.study.runner`)
and the Dask workers (:mod:`jaxguide.study.dask_runner`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

try:
    from jax import shard_map
except ImportError:   # older JAX
    from jax.experimental.shard_map import shard_map

from jaxguide.model import theory
from jaxguide.model.metrics import METRIC_NAMES
from jaxguide.model.params import SimConfig
from jaxguide.sim import simulate as integrate
from jaxguide.sim.batching import padded_indices
from jaxguide.sim.draws import engagement_keys
from jaxguide.sim.validation import InputError
from jaxguide.study.table import Plan, params_from_table

STATUS = ("ok", "violated", "nonfinite")
SS_COLUMNS = ("delta_bound", "guidance_h", "ss_bound_printed", "ss_bound_holds",
              "ss_bound_corrected", "ss_bound_corrected_holds", "k2_condition_met",
              "k2_condition_met_tight")
BOOL_METRICS = ("violated", "nonfinite")


# --------------------------------------------------------------------------- compiled chunk


def _batch_simulate(keys, params, config):
    if hasattr(integrate, "simulate_soa"):
        return integrate.simulate_soa(keys, params, config)[0]
    return jax.vmap(integrate.simulate, in_axes=(0, 0, None))(keys, params, config)[0]


def _chunk_body(config: SimConfig):
    def body(root_key, ids, params):
        return _batch_simulate(engagement_keys(root_key, ids), params, config)

    return body


_JIT_CACHE: dict = {}


def _sharded(body, devices: tuple):
    """``body`` split over ``devices`` along the batch axis (ids and params; the key is shared)."""
    mesh = Mesh(np.array(devices), ("b",))
    kw = dict(mesh=mesh, in_specs=(P(), P("b"), P("b")), out_specs=P("b"))
    try:   # per-shard scan carries mix sharded and constant values: no VMA check
        fn = shard_map(body, check_vma=False, **kw)
    except TypeError:     # older JAX
        fn = shard_map(body, check_rep=False, **kw)
    return jax.jit(fn), NamedSharding(mesh, P("b"))


def _compiled_chunk_fn(config: SimConfig, devices: tuple):
    """The jitted ``(root_key, ids, params) -> metrics`` for a config and device set (cached,
    so a process that runs a study twice, or resumes it, compiles once)."""
    key = (config, devices)
    if key not in _JIT_CACHE:
        body = _chunk_body(config)
        _JIT_CACHE[key] = _sharded(body, devices) if len(devices) > 1 else (jax.jit(body), None)
    return _JIT_CACHE[key]


def resolve_devices(devices=None) -> tuple:
    """The devices a sweep splits its chunks over: ``None`` = every local device
    (``jax.local_devices()``), an int ``n`` = the first ``n`` of them, or a sequence."""
    local = jax.local_devices()
    if devices is None:
        return tuple(local)
    if isinstance(devices, (int, np.integer)):
        n = int(devices)
        if not 1 <= n <= len(local):
            raise InputError(f"--devices: {n} is out of range; allowed: 1 <= devices <= "
                             f"{len(local)} (the local {local[0].platform} devices; on a CPU, "
                             "ask for more before JAX starts: jax_num_cpu_devices)")
        return tuple(local[:n])
    return tuple(devices)


class ChunkRunner:
    """The study's compiled simulator: ``(ids, params) -> metrics`` for one chunk shape.

    One ``jax.jit`` per (SimConfig, devices); :attr:`compiles` counts the
    compilations since this runner was made (``_cache_size``): 1 for a new
    study, 0 when the process already compiled it.
    """

    def __init__(self, config: SimConfig, seed: int, devices=None):
        self.config = config
        self.root_key = jax.random.key(seed)
        self.devices = resolve_devices(devices)
        self.fn, self.sharding = _compiled_chunk_fn(config, self.devices)
        self._cache0 = int(self.fn._cache_size())

    @property
    def n_devices(self) -> int:
        return len(self.devices)

    def padded_size(self, chunk: int) -> int:
        d = self.n_devices
        return -(-chunk // d) * d

    def __call__(self, ids: np.ndarray, params):
        ids = jnp.asarray(ids, dtype=jnp.int32)
        if self.sharding is not None:
            ids, params = jax.device_put((ids, params), self.sharding)
        return self.fn(self.root_key, ids, params)

    @property
    def compiles(self) -> int:
        return int(self.fn._cache_size()) - self._cache0


# --------------------------------------------------------------------------- result columns


def derived_columns(rows: pd.DataFrame, metrics: dict, config: SimConfig) -> dict:
    """Status and steady-state-bound columns of a block of engagements (host, float64)."""
    hp = params_from_table(rows, host=True)
    nonfinite = np.asarray(metrics["nonfinite"], bool)
    violated = np.asarray(metrics["violated"], bool)
    status = np.where(nonfinite, "nonfinite", np.where(violated, "violated", "ok"))
    g, bd = hp.gains, hp.bounds
    delta = np.asarray(theory.delta_bound(hp), dtype=np.float64)
    h = np.asarray(rows["guidance_period_steps"], dtype=np.float64) * config.dt
    printed = np.asarray(theory.ss_bound_printed(delta, bd.a, bd.b, g.K1, g.K2), dtype=np.float64)
    corrected = np.asarray(theory.ss_bound_corrected(delta, bd.a, bd.b, g.K1, g.K2, g.phi, h),
                           dtype=np.float64)
    eps_ss = np.asarray(metrics["eps_ss"], dtype=np.float64)
    with np.errstate(invalid="ignore"):
        holds = (eps_ss <= printed) & ~nonfinite
        holds_c = (eps_ss <= corrected) & ~nonfinite
    return {
        "status": status,
        "delta_bound": delta,
        "guidance_h": h,
        "ss_bound_printed": printed,
        "ss_bound_holds": holds,
        "ss_bound_corrected": corrected,
        "ss_bound_corrected_holds": holds_c,
        "k2_condition_met": np.asarray(theory.k2_condition_met(hp, printed=True), bool),
        "k2_condition_met_tight": np.asarray(theory.k2_condition_met(hp, printed=False), bool),
    }


def result_frame(rows: pd.DataFrame, metrics: dict, config: SimConfig) -> pd.DataFrame:
    """Table rows + metrics (as computed: f32 or f64; bools) + derived columns."""
    out = rows.reset_index(drop=True).copy()
    for name in METRIC_NAMES:
        v = np.asarray(metrics[name])
        out[name] = v.astype(bool) if name in BOOL_METRICS else v
    for k, v in derived_columns(out, metrics, config).items():
        out[k] = v
    return out


def chunk_bounds(n: int, chunk: int, j: int) -> tuple[int, int]:
    """Rows ``[lo, hi)`` of chunk ``j`` of ``n`` rows in chunks of ``chunk``."""
    return j * chunk, min(n, (j + 1) * chunk)


def compute_chunk(plan: Plan, runner: ChunkRunner, chunk: int, j: int) -> pd.DataFrame:
    """The result table of chunk ``j`` (``chunk`` rows; the last chunk may hold fewer)."""
    table = plan.table
    lo, hi = chunk_bounds(len(table), chunk, j)
    idx = padded_indices(lo, hi, runner.padded_size(chunk))
    rows = table.iloc[idx]
    params = params_from_table(rows)
    m = jax.device_get(runner(np.asarray(rows["id"]), params))
    m = {k: np.asarray(v)[:hi - lo] for k, v in m.items()}
    return result_frame(table.iloc[idx[:hi - lo]], m, plan.config)
