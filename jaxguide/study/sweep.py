"""Execute a study: fixed-shape chunks, one compile, Parquet chunk by chunk, resume, rerun.

Data flow (DESIGN.md)::

    Plan (studies.expand) ── rows → batched pytrees ──► simulate_chunk (jit, one compile)
        ──► metrics + status + steady-state columns ──► DIR/chunks/chunk_000012.parquet
        ──► DIR/results.parquet (merged at the end)

* **Chunks.** Rows ``[j·C, (j+1)·C)`` form chunk j.  Every chunk is padded
  to the same shape (the last row repeated, its results dropped) and
  rounded up to a multiple of the device count, so the study compiles the
  simulator once.  On a CPU with several cores the chunk is split over
  ``jax_num_cpu_devices`` host devices with ``shard_map`` (XLA runs one
  fused loop on one thread; the CLI asks for one device per core).  By
  default every local device is used (``devices=n``: the first n).
* **Cluster.** ``scheduler=`` (``--scheduler tcp://HOST:PORT``) computes the
  missing chunks as Dask distributed tasks (:mod:`jaxguide.study.dask_runner`); the
  chunk tables come back and are written here as in a local run.
* **Keys.** Engagement ``id`` simulates with ``fold_in(key(seed), id)``;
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
* **Storage.** ``DIR/study.toml`` (the study as run), ``DIR/meta.json``
  (versions, device, seed, chunk, timings; rewritten atomically),
  ``DIR/chunks/chunk_%06d.parquet`` (each written to a temporary name, then
  ``os.replace``: a chunk file exists only complete), ``DIR/results.parquet``
  (all chunks in id order; no wall-clock values, so a resumed run gives the
  same file as an uninterrupted one).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import math
import os
import platform
import time
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from jaxguide import __version__

from jaxguide.sim import simulate as integrate

from jaxguide.study import studies

from jaxguide.model import theory
from jaxguide.model.metrics import METRIC_NAMES
from jaxguide.model.params import SimConfig
from jaxguide.study.studies import Plan
from jaxguide.sim.validation import InputError

STATUS = ("ok", "violated", "nonfinite")
SS_COLUMNS = ("delta_bound", "guidance_h", "ss_bound_printed", "ss_bound_holds",
              "ss_bound_corrected", "ss_bound_corrected_holds", "k2_condition_met",
              "k2_condition_met_tight")
BOOL_METRICS = ("violated", "nonfinite")
CHUNK_NAME = "chunk_{:06d}.parquet"
# Rerun comparison when metrics are not bitwise equal (documented fallback;
# with the pinned ISA they are bitwise equal).


# --------------------------------------------------------------------------- compiled chunk


def _batch_simulate(keys, params, config):
    if hasattr(integrate, "simulate_soa"):
        return integrate.simulate_soa(keys, params, config)[0]
    return jax.vmap(integrate.simulate, in_axes=(0, 0, None))(keys, params, config)[0]


def _chunk_body(config: SimConfig):
    def body(root_key, ids, params):
        keys = jax.vmap(lambda i: jax.random.fold_in(root_key, i))(ids)
        return _batch_simulate(keys, params, config)

    return body


_JIT_CACHE: dict = {}


def _compiled_chunk_fn(config: SimConfig, devices: tuple):
    """The jitted ``(root_key, ids, params) -> metrics`` for a config and device set (cached,
    so a process that runs a study twice, or resumes it, compiles once)."""
    key = (config, devices)
    if key in _JIT_CACHE:
        return _JIT_CACHE[key]
    body = _chunk_body(config)
    sharding = None
    if len(devices) > 1:
        from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

        try:
            from jax import shard_map
        except ImportError:   # older JAX
            from jax.experimental.shard_map import shard_map
        mesh = Mesh(np.array(devices), ("b",))
        kw = dict(mesh=mesh, in_specs=(P(), P("b"), P("b")), out_specs=P("b"))
        try:   # per-shard scan carries mix sharded and constant values: no VMA check
            fn = shard_map(body, check_vma=False, **kw)
        except TypeError:     # older JAX
            fn = shard_map(body, check_rep=False, **kw)
        sharding = NamedSharding(mesh, P("b"))
        fn = jax.jit(fn)
    else:
        fn = jax.jit(body)
    _JIT_CACHE[key] = (fn, sharding)
    return fn, sharding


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


def _chunk_rows(n: int, chunk: int, j: int, padded: int) -> tuple[np.ndarray, int]:
    """Row indices of chunk j padded to ``padded`` (last row repeated), and the real count."""
    lo, hi = j * chunk, min(n, (j + 1) * chunk)
    idx = np.arange(lo, hi)
    return np.concatenate([idx, np.full(padded - len(idx), hi - 1)]), hi - lo


# --------------------------------------------------------------------------- result columns


def derived_columns(rows: pd.DataFrame, metrics: dict, config: SimConfig) -> dict:
    """Status and steady-state-bound columns of a block of engagements (host, float64)."""
    hp = studies.params_from_table(rows, host=True)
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


def _compute_chunk(plan: Plan, runner: ChunkRunner, chunk: int, j: int) -> pd.DataFrame:
    table = plan.table
    padded = runner.padded_size(chunk)
    idx, n_real = _chunk_rows(len(table), chunk, j, padded)
    rows = table.iloc[idx]
    params = studies.params_from_table(rows)
    m = jax.device_get(runner(np.asarray(rows["id"]), params))
    m = {k: np.asarray(v)[:n_real] for k, v in m.items()}
    return result_frame(table.iloc[idx[:n_real]], m, plan.config)


# --------------------------------------------------------------------------- storage


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _atomic_parquet(df: pd.DataFrame, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    df.to_parquet(tmp, index=False)
    with open(tmp, "rb") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _write_json(path: Path, obj: dict) -> None:
    _atomic_write_bytes(path, (json.dumps(obj, indent=2, default=_jsonable) + "\n").encode())


def _jsonable(x):
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        return float(x)
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


def _x64() -> bool:
    return bool(jax.config.jax_enable_x64)


def device_description(devices=None) -> dict:
    devices = list(devices if devices is not None else jax.local_devices())
    d = devices[0]
    return {"platform": d.platform, "device_kind": getattr(d, "device_kind", ""),
            "n_devices": len(devices), "host": platform.node(), "cpu": platform.processor()
            or platform.machine(), "cpu_count": os.cpu_count()}


class RunDir:
    """Paths of a sweep's run directory."""

    def __init__(self, path):
        self.path = Path(path)
        self.chunks = self.path / "chunks"
        self.meta = self.path / "meta.json"
        self.study = self.path / "study.toml"
        self.results = self.path / "results.parquet"

    def chunk(self, j: int) -> Path:
        return self.chunks / CHUNK_NAME.format(j)

    def read_meta(self) -> dict:
        try:
            return json.loads(self.meta.read_text())
        except (OSError, ValueError) as exc:
            raise InputError(f"--out: cannot read {self.meta}: {exc}") from None


def _study_diff(a: dict, b: dict) -> str:
    keys = [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
    return ", ".join(keys) or "?"


def _open_run_dir(rd: RunDir, plan: Plan, chunk: int | None, resume: bool) -> tuple[int, dict]:
    """Create or check the run directory; returns (chunk size, meta)."""
    st = plan.study
    if rd.meta.exists():
        if not resume:
            raise InputError(f"--out: {str(rd.path)!r} already holds a sweep; pass --resume to "
                             "continue it, or choose another directory")
        meta = rd.read_meta()
        try:
            stored = studies.load_study(rd.study)
        except InputError as exc:
            raise InputError(f"--resume: the stored study {rd.study} is unreadable: {exc}") from None
        if stored.fingerprint() != st.fingerprint() or meta.get("fingerprint") != st.fingerprint():
            raise InputError(
                f"--resume: the study differs from the one in {str(rd.path)!r} "
                f"(fingerprint {st.fingerprint()} vs {meta.get('fingerprint')}; differing: "
                f"{_study_diff(st.canonical(), stored.canonical())}); use a new --out directory")
        if chunk is not None and min(int(chunk), len(plan.table)) != int(meta["chunk"]):
            raise InputError(f"--chunk: {chunk} differs from the interrupted run's chunk size "
                             f"{meta['chunk']}; resume with --chunk {meta['chunk']} (or omit it)")
        if bool(meta.get("x64")) != _x64():
            raise InputError(f"--x64: the run in {str(rd.path)!r} used x64 = {meta.get('x64')}; "
                             "resume with the same precision")
        return int(meta["chunk"]), meta
    if rd.path.exists() and any(rd.path.iterdir()):
        raise InputError(f"--out: {str(rd.path)!r} exists and is not a sweep directory "
                         "(no meta.json); choose a new or empty directory")
    rd.chunks.mkdir(parents=True, exist_ok=True)
    _atomic_write_bytes(rd.study, studies.study_text(st).encode())
    return min(int(chunk or st.chunk), len(plan.table)), {}


def _chunk_complete(rd: RunDir, j: int, expected_rows: int) -> bool:
    path = rd.chunk(j)
    if not path.exists():
        return False
    try:
        import pyarrow.parquet as pq

        return pq.read_metadata(path).num_rows == expected_rows
    except Exception:
        return False


def code_revision() -> str:
    """The git commit of the jaxguide source ("+dirty" if modified), or "" outside a checkout.

    Results change with the code, not only with the version number; this makes
    a run directory traceable to the exact source that produced it.
    """
    import subprocess

    here = os.path.dirname(os.path.abspath(__file__))
    try:
        rev = subprocess.run(["git", "-C", here, "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5).stdout.strip()
        dirty = subprocess.run(["git", "-C", here, "status", "--porcelain", "--", "."],
                               capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""
    return rev + ("+dirty" if rev and dirty else "")


def _base_meta(plan: Plan, chunk: int, runner: ChunkRunner, n_chunks: int) -> dict:
    st, cfg = plan.study, plan.config
    import jaxlib

    return {
        "study": st.name, "description": st.description, "fingerprint": st.fingerprint(),
        "jaxguide_version": __version__, "code_revision": code_revision(), "jax_version": jax.__version__,
        "jaxlib_version": getattr(jaxlib, "__version__", ""), "numpy_version": np.__version__,
        "python": platform.python_version(), "device": device_description(runner.devices),
        "xla_flags": os.environ.get("XLA_FLAGS", ""), "x64": _x64(),
        "seed": st.seed, "samples": st.samples, "sampler": st.sampler, "chunk": int(chunk),
        "chunk_padded": runner.padded_size(chunk), "n_engagements": len(plan.table),
        "n_cells": st.n_cells, "n_chunks": n_chunks, "grid_axes": st.grid_names,
        "grid_columns": plan.grid_columns, "dt": cfg.dt, "tf": cfg.tf, "n_steps": cfg.n_steps,
        "integrator": cfg.integrator, "law": cfg.law, "ss_fraction": cfg.ss_fraction,
        "random_inputs": cfg.random_inputs,
    }


# --------------------------------------------------------------------------- the sweep


@dataclasses.dataclass
class Progress:
    done: int
    total: int
    elapsed_s: float
    rate: float          # engagements/s computed in this invocation
    eta_s: float


def run_plan(plan: Plan, out=None, chunk: int | None = None, resume: bool = False,
             progress: Callable[[Progress], None] | None = None, devices=None,
             scheduler=None) -> pd.DataFrame:
    """Run an expanded study; returns the results table (one row per engagement, id order).

    Args:
        out: run directory (None: in memory only, no files, no resume).
        chunk: engagements per chunk (default: the study's ``chunk``, or the
            interrupted run's when resuming).
        resume: continue an interrupted run in ``out``, computing only the
            chunks whose files are missing.
        progress: called after every chunk.
        devices: devices to split each chunk over (default all local devices;
            an int n: the first n).
        scheduler: a Dask distributed scheduler address (``tcp://HOST:PORT``)
            or ``distributed.Client``: one task per missing chunk on the
            cluster's workers (:mod:`jaxguide.study.dask_runner`); the chunk tables
            come back and are written here exactly as in a local run.
    """
    t_start = time.perf_counter()
    cpu_start = time.process_time()
    load_start = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    started = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    st = plan.study
    N = len(plan.table)
    rd = RunDir(out) if out is not None else None
    meta: dict = {}
    if rd is not None:
        chunk, meta = _open_run_dir(rd, plan, chunk, resume)
    chunk = int(chunk or st.chunk)
    if chunk < 1:
        raise InputError(f"--chunk: {chunk} is out of range; allowed: >= 1")
    chunk = min(chunk, N)    # no chunk larger than the study (results do not depend on it)
    n_chunks = -(-N // chunk)
    runner = ChunkRunner(plan.config, st.seed, devices)
    if rd is not None:
        for stale in rd.chunks.glob(".*.tmp-*"):
            stale.unlink(missing_ok=True)
        todo = [j for j in range(n_chunks)
                if not _chunk_complete(rd, j, min(N, (j + 1) * chunk) - j * chunk)]
        runs = list(meta.get("invocations", []))
        meta = {**_base_meta(plan, chunk, runner, n_chunks), "status": "running",
                "created": meta.get("created", started), "invocations": runs}
        _write_json(rd.meta, meta)
    else:
        todo = list(range(n_chunks))
    done = N - sum(min(N, (j + 1) * chunk) - j * chunk for j in todo)
    frames: dict[int, pd.DataFrame] = {}
    computed = 0
    t_loop = time.perf_counter()
    first_chunk_s, first_n = None, 0
    if scheduler is not None:
        from jaxguide.study import dask_runner as dask_sweep

        chunks = dask_sweep.DaskChunks(scheduler, plan, chunk, todo)
    else:
        chunks = ((j, _compute_chunk(plan, runner, chunk, j)) for j in todo)
    t0 = time.perf_counter()
    for j, df in chunks:
        if first_chunk_s is None:
            first_chunk_s, first_n = time.perf_counter() - t0, len(df)
        if rd is not None:
            _atomic_parquet(df, rd.chunk(j))
        else:
            frames[j] = df
        computed += len(df)
        done += len(df)
        if progress is not None:
            el = time.perf_counter() - t_loop
            rate = computed / el if el > 0 else math.inf
            progress(Progress(done, N, el, rate, (N - done) / rate if rate > 0 else math.inf))
    loop_s = time.perf_counter() - t_loop
    if rd is not None:
        results = pd.concat([pd.read_parquet(rd.chunk(j)) for j in range(n_chunks)],
                            ignore_index=True)
    else:
        results = pd.concat([frames[j] for j in range(n_chunks)], ignore_index=True)
    if not np.array_equal(results["id"].to_numpy(), np.arange(N)):
        raise RuntimeError("sweep: merged chunks do not cover ids 0..N-1 exactly")
    wall = time.perf_counter() - t_start
    steps = plan.config.n_steps
    inv = {"started": started, "wall_time_s": wall, "chunks_computed": len(todo),
           "engagements_computed": computed, "compute_s": loop_s,
           "first_chunk_s": first_chunk_s,
           "engagements_per_s": computed / loop_s if loop_s > 0 and computed else None,
           "engagement_steps_per_s": computed * steps / loop_s if loop_s > 0 and computed else None,
           # the same rate without the first chunk (which includes the compilation)
           "engagement_steps_per_s_after_first": (
               (computed - first_n) * steps / (loop_s - first_chunk_s)
               if first_n and computed > first_n and loop_s > first_chunk_s else None),
           "compiles": runner.compiles, "n_devices": runner.n_devices,
           # CPU seconds of this process (all threads) and the 1-min load average at the
           # start and end: a shared machine inflates wall time, not CPU time
           "cpu_time_s": time.process_time() - cpu_start, "load_avg_start": load_start,
           "load_avg_end": os.getloadavg()[0] if hasattr(os, "getloadavg") else None}
    if scheduler is not None:
        inv["executor"] = chunks.description()
    if rd is not None:
        _atomic_parquet(results, rd.results)      # before attrs: pandas would store them
        meta["invocations"] = meta["invocations"] + [inv]
        meta.update(status="complete", wall_time_s=sum(r["wall_time_s"] for r in meta["invocations"]),
                    engagements_per_s=inv["engagements_per_s"],
                    engagement_steps_per_s=inv["engagement_steps_per_s"],
                    compiles=inv["compiles"], summary=summarize(results))
        _write_json(rd.meta, meta)
    results.attrs["grid_columns"] = plan.grid_columns
    results.attrs["run"] = inv
    return results


# --------------------------------------------------------------------------- summary


def summarize(df: pd.DataFrame) -> dict:
    """Headline numbers of a results table."""
    n = len(df)
    status = df["status"].astype(str)
    viol = int((status == "violated").sum())
    nonf = int((status == "nonfinite").sum())
    finite = df[status != "nonfinite"]
    worst_id = worst = None
    margins = finite["margin_min"].to_numpy(dtype=float)
    if np.isfinite(margins).any():
        i = int(np.nanargmin(margins))
        worst, worst_id = float(margins[i]), int(finite["id"].iloc[i])
    applicable = df["ss_bound_corrected"].notna() & (status != "nonfinite")
    tight = df["k2_condition_met_tight"].astype(bool)
    frac = lambda s: float(s.mean()) if len(s) else math.nan  # noqa: E731
    return {
        "engagements": n, "violations": viol, "violation_rate": viol / n if n else math.nan,
        "nonfinite": nonf, "worst_margin_min": worst, "worst_margin_id": worst_id,
        "ss_bound_holds": frac(df["ss_bound_holds"].astype(bool)),
        "ss_bound_corrected_holds": frac(df["ss_bound_corrected_holds"].astype(bool)),
        "ss_bound_corrected_applicable": int(applicable.sum()),
        "ss_bound_corrected_holds_applicable": frac(df.loc[applicable, "ss_bound_corrected_holds"].astype(bool)),
        "k2_condition_met_tight": int(tight.sum()),
        "ss_bound_holds_k2_tight": frac(df.loc[tight, "ss_bound_holds"].astype(bool)),
        "ss_bound_corrected_holds_k2_tight": frac(df.loc[tight, "ss_bound_corrected_holds"].astype(bool)),
    }


def format_summary(s: dict) -> str:
    pct = lambda x: "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.1f}%"  # noqa: E731
    worst = ("n/a" if s["worst_margin_min"] is None
             else f"{s['worst_margin_min']:.4g} m (id {s['worst_margin_id']})")
    return "\n".join([
        f"engagements:        {s['engagements']}",
        f"violations:         {s['violations']} ({pct(s['violation_rate'])})",
        f"nonfinite:          {s['nonfinite']}",
        f"worst margin_min:   {worst}",
        f"ss bound (printed)   holds: {pct(s['ss_bound_holds'])} of all; "
        f"{pct(s['ss_bound_holds_k2_tight'])} where K2 > sup|Delta| ({s['k2_condition_met_tight']})",
        f"ss bound (corrected) holds: {pct(s['ss_bound_corrected_holds'])} of all; "
        f"{pct(s['ss_bound_corrected_holds_applicable'])} where derived "
        f"({s['ss_bound_corrected_applicable']})",
    ])


# --------------------------------------------------------------------------- rerun


def load_results(run_dir) -> pd.DataFrame:
    """``results.parquet`` of a run directory (with ``attrs['grid_columns']``)."""
    rd = RunDir(run_dir)
    if not rd.results.exists():
        raise InputError(f"RUN_DIR: {str(rd.path)!r} has no results.parquet (run or resume the sweep)")
    df = pd.read_parquet(rd.results)
    df.attrs["grid_columns"] = [c for c in df.columns if c.startswith("grid.")]
    return df


