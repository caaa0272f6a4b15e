"""Run an expanded study: chunk by chunk, locally or on a Dask cluster, resumable.

Data flow::

    Plan (table.expand) ── rows → batched pytrees ──► chunks.compute_chunk (jit, one compile)
        ──► metrics + status + steady-state columns ──► DIR/chunks/chunk_000012.parquet
        ──► DIR/results.parquet (merged at the end)

:func:`run_plan` opens (or resumes) the run directory
(:mod:`jaxguide.study.rundir`), computes the missing chunks
(:mod:`jaxguide.study.chunks`; with ``scheduler=`` as Dask distributed tasks,
:mod:`jaxguide.study.dask_runner`), writes each as it arrives, merges them and
records the invocation (timings, compiles, devices) and the summary
(:func:`summarize`) in ``meta.json``.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
import os
import platform
import subprocess
import time
import warnings
from pathlib import Path
from typing import Callable

import jax
import jaxlib
import numpy as np
import pandas as pd
from scipy.stats import beta

from jaxguide import __version__
from jaxguide.model.metrics import (failed, nonfinite_positions, ss_evaluated, ss_fractions,
                                    worst_order)
from jaxguide.model.theory import K2_CONDITION
from jaxguide.sim.validation import InputError
from jaxguide.stl import verdicts as requirement_verdicts
from jaxguide.study import dask_runner
from jaxguide.study.chunks import ChunkRunner, chunk_bounds, compute_chunk
from jaxguide.study.refine import SOURCES
from jaxguide.study.rundir import RunDir, RunDirWarning, file_sha256, open_run_dir, x64_enabled
from jaxguide.study.table import Plan

# --------------------------------------------------------------------------- provenance


def code_revision() -> str:
    """The git commit of the jaxguide source ("+dirty" if modified), or "" outside a checkout.

    Results change with the code, not only with the version number; this makes
    a run directory traceable to the exact source that produced it.
    """
    here = str(Path(__file__).resolve().parents[1])     # the jaxguide package
    try:
        rev = subprocess.run(["git", "-C", here, "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5).stdout.strip()
        dirty = subprocess.run(["git", "-C", here, "status", "--porcelain", "--", "."],
                               capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""
    return rev + ("+dirty" if rev and dirty else "")


def device_description(devices=None) -> dict:
    devices = list(devices if devices is not None else jax.local_devices())
    d = devices[0]
    return {"platform": d.platform, "device_kind": getattr(d, "device_kind", ""),
            "n_devices": len(devices), "host": platform.node(), "cpu": platform.processor()
            or platform.machine(), "cpu_count": os.cpu_count()}


def _base_meta(plan: Plan, chunk: int, runner: ChunkRunner, n_chunks: int) -> dict:
    st, cfg = plan.study, plan.config
    return {
        "study": st.name, "description": st.description, "fingerprint": st.fingerprint(),
        "jaxguide_version": __version__, "code_revision": code_revision(), "jax_version": jax.__version__,
        "jaxlib_version": getattr(jaxlib, "__version__", ""), "numpy_version": np.__version__,
        "python": platform.python_version(), "device": device_description(runner.devices),
        "xla_flags": os.environ.get("XLA_FLAGS", ""), "x64": x64_enabled(),
        "seed": st.seed, "samples": st.samples, "sampler": st.sampler, "chunk": int(chunk),
        "chunk_padded": runner.padded_size(chunk), "n_engagements": len(plan.table),
        "n_cells": st.n_cells, "n_chunks": n_chunks, "grid_axes": st.grid_names,
        "grid_columns": plan.grid_columns, "dt": cfg.dt, "tf": cfg.tf, "n_steps": cfg.n_steps,
        "integrator": cfg.integrator, "law": cfg.law, "ss_fraction": cfg.ss_fraction,
        "random_inputs": cfg.random_inputs,
    }


def _load_avg():
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else None


# --------------------------------------------------------------------------- the sweep


@dataclasses.dataclass
class Progress:
    done: int
    total: int
    elapsed_s: float
    rate: float          # engagements/s computed in this invocation
    eta_s: float
    phase: str = "running"   # "compiling": sent once before the first chunk (it compiles)


@dataclasses.dataclass
class _Clock:
    """When and how this invocation started (wall, CPU, load)."""

    t_start: float
    cpu_start: float
    load_start: float | None
    started: str

    @classmethod
    def start(cls) -> "_Clock":
        return cls(time.perf_counter(), time.process_time(), _load_avg(),
                   _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"))


@dataclasses.dataclass
class _Loop:
    """What the chunk loop computed."""

    frames: dict
    computed: int = 0
    loop_s: float = 0.0
    first_chunk_s: float | None = None
    first_n: int = 0
    executor: object = None


def _chunk_size(chunk: int | None, plan: Plan) -> int:
    chunk = int(chunk or plan.study.chunk)
    if chunk < 1:
        raise InputError(f"--chunk: {chunk} is out of range; allowed: >= 1")
    return min(chunk, len(plan.table))   # no chunk larger than the study (results do not depend on it)


def _rows(N: int, chunk: int, j: int) -> int:
    lo, hi = chunk_bounds(N, chunk, j)
    return hi - lo


def _start_run_dir(rd: RunDir, plan: Plan, chunk: int, runner: ChunkRunner, n_chunks: int,
                   stored: dict, started: str) -> tuple[list[int], dict]:
    """Remove stale temporaries, find the chunks to compute, write meta.json as "running".

    A chunk is computed when its file is missing or does not match its record
    (checksum, ids: :meth:`RunDir.chunk_problem`); the latter with a warning.
    """
    N = len(plan.table)
    rd.remove_temporaries()
    todo = []
    for j in range(n_chunks):
        problem = rd.chunk_problem(j, *chunk_bounds(N, chunk, j))
        if problem is not None and problem != "missing":
            warnings.warn(f"--resume: chunk {j}: {problem}; recomputing it", RunDirWarning,
                          stacklevel=2)
        if problem is not None:
            todo.append(j)
    meta = {**_base_meta(plan, chunk, runner, n_chunks), "status": "running",
            "created": stored.get("created", started),
            "invocations": list(stored.get("invocations", []))}
    rd.write_meta(meta)
    return todo, meta


def _compute(plan: Plan, runner: ChunkRunner, chunk: int, todo: list[int], done: int,
             rd: RunDir | None, scheduler, progress) -> _Loop:
    """Compute chunks ``todo`` (locally or on the cluster), storing each as it arrives."""
    N = len(plan.table)
    loop = _Loop(frames={})
    t_loop = time.perf_counter()
    if scheduler is not None:
        chunks = loop.executor = dask_runner.DaskChunks(scheduler, plan, chunk, todo)
    else:
        chunks = ((j, compute_chunk(plan, runner, chunk, j)) for j in todo)
    t0 = time.perf_counter()
    if progress is not None and todo:
        progress(Progress(done, N, 0.0, 0.0, math.inf, phase="compiling"))
    for j, df in chunks:
        if loop.first_chunk_s is None:
            loop.first_chunk_s, loop.first_n = time.perf_counter() - t0, len(df)
        if rd is not None:
            rd.write_chunk(j, df)
        else:
            loop.frames[j] = df
        loop.computed += len(df)
        done += len(df)
        if progress is not None:
            el = time.perf_counter() - t_loop
            rate = loop.computed / el if el > 0 else math.inf
            progress(Progress(done, N, el, rate, (N - done) / rate if rate > 0 else math.inf))
    loop.loop_s = time.perf_counter() - t_loop
    return loop


def _invocation(clock: _Clock, loop: _Loop, n_todo: int, runner: ChunkRunner, steps: int) -> dict:
    """This invocation's record in meta.json (timings, rates, compiles)."""
    computed, loop_s, first_n, first_s = loop.computed, loop.loop_s, loop.first_n, loop.first_chunk_s
    rated = loop_s > 0 and computed
    inv = {"started": clock.started, "wall_time_s": time.perf_counter() - clock.t_start,
           "chunks_computed": n_todo, "engagements_computed": computed, "compute_s": loop_s,
           "first_chunk_s": first_s,
           "engagements_per_s": computed / loop_s if rated else None,
           "engagement_steps_per_s": computed * steps / loop_s if rated else None,
           # the same rate without the first chunk (which includes the compilation)
           "engagement_steps_per_s_after_first": (
               (computed - first_n) * steps / (loop_s - first_s)
               if first_n and computed > first_n and loop_s > first_s else None),
           "compiles": runner.compiles, "n_devices": runner.n_devices,
           # CPU seconds of this process (all threads) and the 1-min load average at the
           # start and end: a shared machine inflates wall time, not CPU time
           "cpu_time_s": time.process_time() - clock.cpu_start, "load_avg_start": clock.load_start,
           "load_avg_end": _load_avg()}
    if loop.executor is not None:
        inv["executor"] = loop.executor.description()
    return inv


def _finish_run_dir(rd: RunDir, meta: dict, inv: dict, results: pd.DataFrame) -> None:
    rd.write_results(results)      # before attrs: pandas would store them
    meta["invocations"] = meta["invocations"] + [inv]
    meta.update(status="complete", wall_time_s=sum(r["wall_time_s"] for r in meta["invocations"]),
                engagements_per_s=inv["engagements_per_s"],
                engagement_steps_per_s=inv["engagement_steps_per_s"],
                compiles=inv["compiles"], summary=summarize(results),
                results_sha256=file_sha256(rd.results))    # load_run checks it
    rd.write_meta(meta)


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
    clock = _Clock.start()
    rd = RunDir(out) if out is not None else None
    stored: dict = {}
    if rd is not None:
        chunk, stored = open_run_dir(rd, plan, chunk, resume)     # locks rd
    try:
        return _run_locked(plan, rd, chunk, stored, clock, progress, devices, scheduler)
    finally:
        if rd is not None:
            rd.unlock()


def _run_locked(plan: Plan, rd: RunDir | None, chunk, stored: dict, clock: _Clock, progress,
                devices, scheduler) -> pd.DataFrame:
    """:func:`run_plan` once the run directory (if any) is open and locked."""
    N = len(plan.table)
    chunk = _chunk_size(chunk, plan)
    n_chunks = -(-N // chunk)
    runner = ChunkRunner(plan.config, plan.study.seed, devices)
    if rd is not None:
        todo, meta = _start_run_dir(rd, plan, chunk, runner, n_chunks, stored, clock.started)
    else:
        todo, meta = list(range(n_chunks)), {}
    done = N - sum(_rows(N, chunk, j) for j in todo)
    loop = _compute(plan, runner, chunk, todo, done, rd, scheduler, progress)
    if rd is not None:
        results = rd.read_chunks(n_chunks)
    else:
        results = pd.concat([loop.frames[j] for j in range(n_chunks)], ignore_index=True)
    if not np.array_equal(results["id"].to_numpy(), np.arange(N)):
        raise RuntimeError("sweep: merged chunks do not cover ids 0..N-1 exactly")
    inv = _invocation(clock, loop, len(todo), runner, plan.config.n_steps)
    if rd is not None:
        _finish_run_dir(rd, meta, inv, results)
    results.attrs["grid_columns"] = plan.grid_columns
    results.attrs["run"] = inv
    return results


# --------------------------------------------------------------------------- summary


def summarize(df: pd.DataFrame) -> dict:
    """Headline numbers of a results table.

    ``violations`` are the failures (:func:`jaxguide.model.metrics.failed`)
    whose state stayed finite; ``nonfinite`` the others; ``failures`` both.  The worst
    engagement is :func:`jaxguide.model.metrics.worst_order`'s first (the worst violation by
    margin; non-finite rows apart).  The steady-state fractions are
    :func:`jaxguide.model.metrics.ss_fractions` (each with its denominator), and
    ``ss_k2_met`` / ``ss_printed_holds_k2_met``: the evaluated engagements meeting
    :data:`jaxguide.model.theory.K2_CONDITION` and the printed bound's fraction among them.
    """
    n = len(df)
    nonf = int(nonfinite_positions(df).size)
    viol = int(failed(df).sum()) - nonf
    order = worst_order(df)
    worst_id = worst = None
    if order.size and np.isfinite(float(df["margin_min"].iloc[order[0]])):
        worst, worst_id = float(df["margin_min"].iloc[order[0]]), int(df["id"].iloc[order[0]])
    ss = ss_fractions(df)
    ev = ss_evaluated(df)
    met = ev & df["k2_condition_met"].astype(bool).to_numpy() if "k2_condition_met" in df else ev
    holds = df["ss_bound_holds"].astype(bool).to_numpy()
    settled = ev & df["settled_before_ss"].astype(bool).to_numpy() if "settled_before_ss" in df else ev & False
    return {
        **verdict_summary(df),
        "requirements": requirement_verdicts.table(df) if requirement_verdicts.stated(df) else [],
        "engagements": n, "violations": viol, "violation_rate": viol / n if n else math.nan,
        "nonfinite": nonf, "failures": int(failed(df).sum()),
        "worst_margin_min": worst, "worst_margin_id": worst_id,
        "ss_not_evaluated": n - nonf - ss["evaluated"], **{f"ss_{k}": v for k, v in ss.items()},
        "ss_k2_met": int(met.sum()),
        "ss_printed_holds_k2_met": float(holds[met].mean()) if met.any() else math.nan,
        # the bounds as steady-state claims: on the engagements settled before the window,
        # for the window's mean |eps| and its max |eps| (one denominator for all four)
        "ss_settled": int(settled.sum()),
        **{f"ss_settled_{name}": (float(df.loc[settled, name].astype(bool).mean())
                                  if settled.any() else math.nan)
           for name in ("ss_bound_holds", "ss_max_bound_holds", "ss_bound_corrected_holds",
                        "ss_max_bound_corrected_holds") if name in df},
    }


#: Confidence of the convergence subsample's upper bound on the verdict disagreement.
CHECK_CONFIDENCE = 0.95
#: A disagreement bound above this fraction gets a warning (sweep and report).
CHECK_TOLERANCE = 0.02


def verdict_summary(df: pd.DataFrame) -> dict:
    """How the verdicts were decided (``verdict_source`` counts) and the convergence
    subsample: rows re-simulated at dt/10 in float64, how many changed status, and the
    exact one-sided Clopper–Pearson upper bound on that fraction (the subsample is an
    i.i.d. Bernoulli sample of the study, :func:`jaxguide.study.refine.check_members`)."""
    if "verdict_source" not in df:
        return {}
    sources = df["verdict_source"].astype(str).value_counts()
    checked = df["check_status"].astype(str) != ""
    n = int(checked.sum())
    changed = int((df.loc[checked, "check_status"].astype(str)
                   != df.loc[checked, "status"].astype(str)).sum())
    if n == 0:
        upper = math.nan
    elif changed == n:
        upper = 1.0
    else:
        upper = float(beta.ppf(CHECK_CONFIDENCE, changed + 1, n - changed))
    return {"verdict_sources": {k: int(sources.get(k, 0)) for k in SOURCES},
            "converged": bool(sources.get("unrefined", 0) == 0 and n > 0),
            "check_n": n, "check_changed": changed, "check_upper": upper,
            "check_confidence": CHECK_CONFIDENCE,
            "check_warning": bool(n > 0 and upper > CHECK_TOLERANCE)}


def format_verdicts(s: dict) -> list[str]:
    """The sweep's lines on how its verdicts were decided (:func:`verdict_summary`)."""
    if "verdict_sources" not in s:
        return []
    src = s["verdict_sources"]
    refined = {k: v for k, v in src.items() if k not in ("step", "unrefined") and v}
    if src.get("unrefined"):
        lines = [f"verdicts:           UNCONVERGED (--no-refine): {src['unrefined']} of "
                 f"{s['engagements']} were decided by one unresolved step"]
    else:
        lines = [f"verdicts:           converged: {sum(refined.values())} of {s['engagements']} "
                 "refined (" + (", ".join(f"{v} {k}" for k, v in refined.items()) or "none") + ")"]
    if s["check_n"]:
        lines.append(f"convergence check:  {s['check_changed']} of {s['check_n']} changed at dt/10 "
                     f"(float64), <= {100 * s['check_upper']:.2g}% at {s['check_confidence']:.0%}"
                     + (f" -- above the {CHECK_TOLERANCE:.0%} tolerance" if s["check_warning"] else ""))
    return lines


def format_summary(s: dict) -> str:
    """The sweep's closing lines: every percentage with its denominator."""
    def pct(x, of):
        return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.1f}% of {of}"

    worst = ("n/a" if s["worst_margin_min"] is None
             else f"{s['worst_margin_min']:.4g} m (id {s['worst_margin_id']}; worst finite "
                  "engagement by margin, non-finite ones counted apart)")
    return "\n".join([
        f"engagements:        {s['engagements']}",
        f"violations:         {s['violations']} ({pct(s['violation_rate'], s['engagements'])})",
        f"nonfinite:          {s['nonfinite']}",
        f"failures:           {s['failures']} (failures = violations + non-finite)",
        f"worst margin_min:   {worst}",
        f"ss bounds, where both are defined: printed holds "
        f"{pct(s['ss_printed_holds_both'], s['ss_both_defined'])}, corrected holds "
        f"{pct(s['ss_corrected_holds_both'], s['ss_both_defined'])}",
        f"ss bound (printed) alone: holds {pct(s['ss_printed_holds'], s['ss_printed_defined'])} "
        f"(where defined); {pct(s['ss_printed_holds_k2_met'], s['ss_k2_met'])} where "
        f"{K2_CONDITION}",
        *([f"ss bound not evaluated: {s['ss_not_evaluated']} (empty eps_ss window: "
           "ss_fraction x n_steps < 1)"] if s["ss_not_evaluated"] else []),
        *([f"ss bounds on the {s['ss_settled']} settled before the window: printed holds "
           f"{pct(s['ss_settled_ss_bound_holds'], s['ss_settled'])} (mean |eps|) / "
           f"{pct(s['ss_settled_ss_max_bound_holds'], s['ss_settled'])} (max |eps|); corrected "
           f"{pct(s['ss_settled_ss_bound_corrected_holds'], s['ss_settled'])} / "
           f"{pct(s['ss_settled_ss_max_bound_corrected_holds'], s['ss_settled'])}"]
          if s.get("ss_settled_ss_max_bound_holds") is not None else []),
        *format_verdicts(s),
        *requirement_verdicts.format_lines(s.get("requirements", [])),
    ])
