"""One chunk of a study: the compiled simulator, the padded batch, the result table.

* **Chunks.** Rows ``[j·C, (j+1)·C)`` form chunk j.  Every chunk is padded
  to the same shape (the last row repeated, its results dropped;
  :func:`jaxguide.sim.batching.padded_indices`) and rounded up to a multiple
  of LANES × the device count, so the study compiles the simulator once (per
  device).  On a CPU with several cores the chunk is split over
  ``jax_num_cpu_devices`` host devices, each running the one-device program
  on its slice (XLA runs one fused loop on one thread; the CLI asks for one
  device per core).  By default every local device is used
  (``devices=n``: the first n).
* **Keys.** Engagement ``id`` simulates with the key
  :func:`jaxguide.sim.draws.engagement_keys` gives it (``fold_in(key(seed), id)``);
  dispersion values are in the table (a function of the study only).  Each
  device's shard holds a multiple of :data:`jaxguide.sim.simulate.LANES`
  rows, so every engagement runs through the same vectorized loops (never a
  batch-1 program, which rounds differently where XLA contracts FMAs): at
  the native instruction set the results are bitwise independent of chunk
  size, padding, device count and of whether a trajectory is recorded; this
  is tested.
* **Status.** ``violated`` (ε left (−a, b); the run stopped at the crossing),
  ``nonfinite`` (the state became NaN/Inf inside the set; metrics frozen at the last
  finite sample), else ``ok``.  Nothing raises inside the compiled code; the sweep
  always finishes.
* **Converged verdicts** (:mod:`jaxguide.study.refine`): rows the study's step does not
  resolve are re-simulated at finer steps until their verdict converges
  (``resolved_dt``, ``verdict_source``), and the convergence subsample's rows carry
  their verdict at dt/10 in float64 (``check_status``, ``check_t_violation``).
* **Steady-state columns** (host side, float64, from the engagement's own
  inputs): ``delta_bound`` (:func:`theory.delta_bound`), ``guidance_h``
  (guidance period in s), ``ss_bound_printed`` / ``ss_bound_holds``
  (``eps_ss <= bound``), ``ss_bound_corrected`` / ``ss_bound_corrected_holds``
  (NaN bound and False where no bound is derived), ``k2_condition_met``
  (printed sum of bounds) and ``k2_condition_met_tight`` (norm bound).
  Holds-columns are False for non-finite engagements, and False where ``eps_ss`` is
  NaN (an empty ε_ss window: the test was not evaluated, which the analysis counts
  apart, :func:`jaxguide.analysis.cells.ss_evaluated`).  The same tests on the
  window's max |ε| (``eps_ss_max``): ``ss_max_bound_holds``,
  ``ss_max_bound_corrected_holds``; ``settled_before_ss`` is whether the run settled
  (``t_settle``) before the window opened, the engagements on which the bound is a
  steady-state claim.

Both runners use this module: the local one (:mod:`jaxguide.study.runner`)
and the Dask workers (:mod:`jaxguide.study.dask_runner`).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from jaxguide.model import theory
from jaxguide.model.metrics import METRIC_NAMES, failed
from jaxguide.model.params import SimConfig
from jaxguide.sim import simulate as integrate
from jaxguide.sim.batching import padded_indices
from jaxguide.sim.draws import engagement_keys
from jaxguide.sim.validation import InputError
from jaxguide.stl.formula import DEFAULT as DEFAULT_REQUIREMENT
from jaxguide.study import refine
from jaxguide.study.table import Plan, params_from_table

STATUS = refine.STATUSES
SS_COLUMNS = ("delta_bound", "guidance_h", "ss_bound_printed", "ss_bound_holds",
              "ss_bound_corrected", "ss_bound_corrected_holds", "k2_condition_met",
              "k2_condition_met_tight", "ss_max_bound_holds", "ss_max_bound_corrected_holds",
              "settled_before_ss")
BOOL_METRICS = ("violated", "nonfinite", "unresolved")
VERDICT_COLUMNS = ("resolved_dt", "verdict_source", "check_status", "check_t_violation")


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


def _compiled_chunk_fn(config: SimConfig):
    """The jitted ``(root_key, ids, params) -> metrics`` of a config (cached, so a process
    that runs a study twice, or resumes it, compiles once per device)."""
    if config not in _JIT_CACHE:
        _JIT_CACHE[config] = jax.jit(_chunk_body(config))
    return _JIT_CACHE[config]


def _on_devices(fn, devices: tuple, root_key, ids: np.ndarray, params) -> dict:
    """``fn`` on consecutive equal slices of the batch, one slice per device, concurrently.

    Every device runs the same single-device program on its slice, so an
    engagement's bits do not depend on the device count: a ``shard_map`` over
    n ≥ 2 devices is another program (the SPMD partitioner's), which rounds
    differently from the one-device program at the native ISA (FMA
    contraction).  One thread per device: XLA compiles and runs without the GIL.
    """
    per = len(ids) // len(devices)

    def one(j):
        part = (root_key, jnp.asarray(ids[j * per:(j + 1) * per], dtype=jnp.int32),
                jax.tree_util.tree_map(lambda x: x[j * per:(j + 1) * per], params))
        return jax.device_get(fn(*jax.device_put(part, devices[j])))

    if len(devices) == 1:
        return one(0)
    with ThreadPoolExecutor(len(devices)) as pool:
        outs = list(pool.map(one, range(len(devices))))
    return {k: np.concatenate([np.asarray(o[k]) for o in outs]) for k in outs[0]}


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
        self.fn = _compiled_chunk_fn(config)
        self._cache0 = int(self.fn._cache_size())

    @property
    def n_devices(self) -> int:
        return len(self.devices)

    def padded_size(self, chunk: int) -> int:
        """Rows a chunk of ``chunk`` is padded to: a multiple of LANES per device."""
        return integrate.lanes_multiple(chunk, self.n_devices)

    def __call__(self, ids: np.ndarray, params) -> dict:
        """Metrics (host arrays) of a padded batch (:meth:`padded_size` rows)."""
        return _on_devices(self.fn, self.devices, self.root_key, np.asarray(ids), params)

    @property
    def compiles(self) -> int:
        """Compilations since this runner was made (one per device for a new study)."""
        return int(self.fn._cache_size()) - self._cache0


# --------------------------------------------------------------------------- result columns


def derived_columns(rows: pd.DataFrame, metrics: dict, config: SimConfig) -> dict:
    """Status and steady-state-bound columns of a block of engagements (host, float64)."""
    hp = params_from_table(rows, host=True)
    nonfinite = np.asarray(metrics["nonfinite"], bool)
    status = refine.status_of(metrics)
    g, bd = hp.gains, hp.bounds
    delta = np.asarray(theory.delta_bound(hp), dtype=np.float64)
    h = np.asarray(rows["guidance_period_steps"], dtype=np.float64) * config.dt
    printed = np.asarray(theory.ss_bound_printed(delta, bd.a, bd.b, g.K1, g.K2), dtype=np.float64)
    corrected = np.asarray(theory.ss_bound_corrected(delta, bd.a, bd.b, g.K1, g.K2, g.phi, h),
                           dtype=np.float64)
    eps_ss = np.asarray(metrics["eps_ss"], dtype=np.float64)
    eps_ss_max = np.asarray(metrics["eps_ss_max"], dtype=np.float64)
    with np.errstate(invalid="ignore"):
        holds = (eps_ss <= printed) & ~nonfinite
        holds_c = (eps_ss <= corrected) & ~nonfinite
        holds_max = (eps_ss_max <= printed) & ~nonfinite
        holds_max_c = (eps_ss_max <= corrected) & ~nonfinite
    ss_start = round((1.0 - config.ss_fraction) * config.n_steps) * config.dt
    settled = np.asarray(metrics["t_settle"], dtype=np.float64) <= ss_start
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
        "ss_max_bound_holds": holds_max,
        "ss_max_bound_corrected_holds": holds_max_c,
        "settled_before_ss": settled & ~nonfinite,
    }


def requirement_columns(metrics: dict, config: SimConfig) -> dict:
    """``robustness.<name>`` / ``satisfied.<name>`` per requirement: the default barrier
    requirement from the metrics themselves (robustness ``margin_min``, −inf where the
    state became non-finite; satisfied exactly where the run did not fail), then the
    study's own, streamed (:mod:`jaxguide.stl.stream`)."""
    name = DEFAULT_REQUIREMENT[0]
    margin = np.asarray(metrics["margin_min"])
    out = {f"robustness.{name}": np.where(np.asarray(metrics["nonfinite"], bool),
                                          margin.dtype.type(-np.inf), margin),
           f"satisfied.{name}": ~failed(metrics)}
    for name, _ in config.requirements:
        for kind in ("robustness", "satisfied"):
            out[f"{kind}.{name}"] = np.asarray(metrics[f"{kind}.{name}"])
    return out


def result_frame(rows: pd.DataFrame, metrics: dict, config: SimConfig,
                 verdicts: dict | None = None) -> pd.DataFrame:
    """Table rows + metrics (as computed: f32 or f64; bools) + derived columns
    + the verdict columns (:data:`VERDICT_COLUMNS`) when given."""
    out = rows.reset_index(drop=True).copy()
    for name in METRIC_NAMES:
        v = np.asarray(metrics[name])
        out[name] = v.astype(bool) if name in BOOL_METRICS else v
    for k, v in derived_columns(out, metrics, config).items():
        out[k] = v
    for k, v in requirement_columns(metrics, config).items():
        out[k] = v
    for k, v in (verdicts or {}).items():
        out[k] = v
    return out


def converged_frame(plan: Plan, rows: pd.DataFrame, metrics: dict, device=None) -> pd.DataFrame:
    """:func:`result_frame` of rows simulated at the study's step, with their verdicts
    converged (:func:`jaxguide.study.refine.converge`) and the convergence subsample's
    checks (:func:`jaxguide.study.refine.check_columns`; empty with ``refine = false``)."""
    st, cfg = plan.study, plan.config
    keep = st.sets_guidance_period
    ref = refine.converge(rows, metrics, cfg, st.seed, keep, refine=st.refine, device=device)
    if st.refine:
        checks = refine.check_columns(rows, ref.metrics, cfg, st.seed, st.n_engagements, keep,
                                      device)
    else:
        checks = {"check_status": np.full(len(rows), "", dtype=object),
                  "check_t_violation": np.full(len(rows), np.nan)}
    verdicts = {"resolved_dt": ref.resolved_dt, "verdict_source": ref.verdict_source, **checks}
    return result_frame(rows, ref.metrics, cfg, verdicts)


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
    return converged_frame(plan, table.iloc[idx[:hi - lo]], m, runner.devices[0])
