"""Run a safe-region map (:mod:`jaxguide.analysis.safemap`) on the sweep engine.

Every engagement is a row of a normal run directory (:class:`jaxguide.study.rundir.RunDir`):
``study.toml``, ``meta.json`` (``kind = "map"``), ``chunks/chunk_*.parquet``,
``results.parquet`` (columns of a sweep; ``cell`` is the map cell, ``grid.K1`` /
``grid.K2`` its centre), plus ``cells.parquet`` (one row per final cell),
``map.json`` (settings, stop reason, counts) and ``map.png``.

* **Rows.** The engagements of look ``j`` of a cell: the study's base values, the cell
  centre's gains and i.i.d. dispersion draws from :func:`jaxguide.study.table.unit_samples`
  keyed by :func:`~jaxguide.analysis.safemap.block_key` (``sampler = "random"`` whatever
  the study's sampler: the verdicts need i.i.d. draws); ids 0 … N−1 in round order.
* **One compile.** Every round's rows go through :func:`jaxguide.study.chunks.compute_chunk`
  with one :class:`~jaxguide.study.chunks.ChunkRunner` (one ``SimConfig``, one padded
  chunk shape), so the whole map compiles the simulator once.
* **Resume.** The rounds are a deterministic function of the study, the map settings
  and the results, so a resumed map replays them, reading each chunk whose file is
  complete (its ids checked) and computing the others: after a kill it ends with the
  same files as an uninterrupted run.
* **Dask** (``scheduler=``, ``jaxguide map --scheduler tcp://HOST:PORT``).  A round's
  missing chunks go to the cluster through :class:`jaxguide.study.dask_runner.DaskChunks`,
  each task carrying the round's recipe :class:`RoundRows` (the study's TOML dict, the
  settings, the round's ``(depth, i, j, look)`` blocks and its first id: a few kB); the
  worker rebuilds the round's table with the client's code (:class:`_Rows`, checked
  against the client's digest of it) and runs the chunk with the same chunk code.  The
  client writes the chunk files and decides the next round as in a local run, so the
  files are the local map's bit for bit and a killed cluster map resumes like a local one
  (``tests/test_map_dask.py``); every worker compiles once for all levels.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import hashlib
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa

from jaxguide.analysis import safemap as sm
from jaxguide.analysis import safemap_plot
from jaxguide.analysis.sizes import check_map_sizes, check_target_p
from jaxguide.sim import validation
from jaxguide.sim.errors import check_engagements
from jaxguide.sim.validation import InputError
from jaxguide.stl import verdicts as requirement_verdicts
from jaxguide.study import dask_runner
from jaxguide.study.chunks import ChunkRunner, compute_chunk
from jaxguide.study.rundir import (RunDir, atomic_parquet, atomic_write_bytes, create_dir,
                                   write_json, x64_enabled)
from jaxguide.study.runner import code_revision, device_description, summarize
from jaxguide.study.spec import Study
from jaxguide.study.table import (Plan, base_columns, dispersion_draws, needs_random_inputs,
                                  params_from_table, period_steps_column, unit_samples)
from jaxguide.study.toml_io import study_text

MAP_JSON, CELLS, FIGURE = "map.json", "cells.parquet", "map.png"
#: what the readers of map.json use (load_map checks them)
MAP_KEYS = ("map", "cells", "verdicts", "engagements", "rounds", "stop", "look_confidence")


# --------------------------------------------------------------------------- settings


def map_spec(study: Study, axes: tuple[str, str], target_p: float, **kw) -> sm.MapSpec:
    """The map's settings on ``study``'s two grid axes ``axes`` (range and spacing from it;
    ``requirement=NAME`` in ``kw``: map that requirement's failures)."""
    if kw.get("requirement") is not None:
        requirement_verdicts.check_requirement(study, kw["requirement"])
    by_name = {ax.source.name: ax for ax in study.axes}
    if len(axes) != 2 or axes[0] == axes[1]:
        raise InputError(f"--axes: need two different grid axes, got {','.join(axes)}")
    for a in axes:
        if a not in by_name:
            raise InputError(f"--axes: {a!r} is not a grid axis of the study; allowed: "
                             f"{', '.join(by_name) or 'none (the study has no [grid])'}")
    others = [n for n in by_name if n not in axes]
    if others:
        raise InputError(f"--axes: the study's grid also has {', '.join(others)}; allowed: a "
                         "study whose [grid] holds only the two mapped axes (fix the others)")
    spec_raw = study.raw.get("grid", {})
    out = []
    for a in axes:
        v = by_name[a].values
        lo, hi = float(np.min(v)), float(np.max(v))
        if not lo < hi:
            raise InputError(f"grid.{a}: the map needs a range; got a single value {lo:g}")
        out.append(sm.MapAxis(a, lo, hi, sm.axis_scale(v, spec_raw.get(a))))
    check_target_p("--target-p", target_p)
    spec = sm.MapSpec(tuple(out), float(target_p), **kw)
    if not 0.5 < spec.confidence < 1.0:
        raise InputError(f"--confidence: {spec.confidence:g} is out of range; allowed: "
                         "0.5 < C < 1")
    check_map_sizes(spec.coarse, spec.depth, spec.per_look, spec.looks, spec.dense,
                    spec.confidence, spec.budget, None)
    cost = spec.per_look * (spec.looks if spec.dense else 1)
    if spec.budget is not None and spec.budget < cost:
        raise InputError(f"--budget: {spec.budget} is below one look of one cell; allowed: "
                         f">= {cost} (--per-look{' x --looks' if spec.dense else ''})")
    return spec


# --------------------------------------------------------------------------- rows


class _Rows:
    """The engagement rows of a look of a cell (a function of study, cell and look only)."""

    def __init__(self, study: Study, spec: sm.MapSpec):
        self.study, self.spec = study, spec
        self.base = base_columns(study)
        self.draws = dataclasses.replace(study, samples=spec.per_look, sampler="random")
        self.axes = [next(ax for ax in study.axes if ax.source.name == a.name) for a in spec.axes]

    def block(self, depth: int, i: int, j: int, look: int) -> pd.DataFrame:
        spec, m = self.spec, self.spec.per_look
        uid = sm.cell_uid(spec, depth, i, j)
        front = {"id": np.zeros(m, np.int64), "cell": np.full(m, uid, np.int64),
                 "sample": np.arange(look * m, (look + 1) * m, dtype=np.int64)}
        cols = {k: np.full(m, v, dtype=np.float64) for k, v in self.base.items()}
        for ax, x in zip(self.axes, sm.cell_centre(spec, depth, i, j)):
            front[f"grid.{ax.source.name}"] = np.full(m, x)
            for col in ax.source.columns:
                cols[col] = np.full(m, x)
        if self.study.dispersions:
            u = unit_samples(self.draws, sm.block_key(spec, uid, look),
                             len(self.study.dispersions))
            for dsp, x in zip(self.study.dispersions, dispersion_draws(self.study, u)):
                for col in dsp.source.columns:
                    cols[col] = x.copy()
        steps = period_steps_column(cols["guidance_dt"], self.study.dt)
        return pd.DataFrame({**front, **cols, "guidance_period_steps": steps})

    def blocks(self, wanted: list[sm.Cell]) -> tuple[tuple[int, int, int, int], ...]:
        """A round's ``(depth, i, j, look)`` blocks: one look per wanted cell (dense: all its
        looks at once)."""
        return tuple((c.depth, c.i, c.j, look) for c in wanted
                     for look in (range(self.spec.looks) if self.spec.dense else [c.looks]))

    def round_table(self, blocks, first_id: int) -> pd.DataFrame:
        """All rows of a round's ``blocks``, ids from ``first_id``."""
        table = pd.concat([self.block(*b) for b in blocks], ignore_index=True)
        table["id"] = np.arange(first_id, first_id + len(table), dtype=np.int64)
        return table


def table_digest(table: pd.DataFrame) -> str:
    """A checksum of a round's table (values, columns and order), to check a worker's copy."""
    h = hashlib.sha256(",".join(table.columns).encode())
    h.update(pd.util.hash_pandas_object(table, index=True).to_numpy().tobytes())
    return h.hexdigest()[:16]


@dataclasses.dataclass(frozen=True)
class RoundRows:
    """A map round's rows recipe for the Dask workers (:mod:`jaxguide.study.dask_runner`):
    everything :class:`_Rows` needs to rebuild the round's table, and its digest."""

    raw: dict = dataclasses.field(compare=False, repr=False)
    fingerprint: str = ""
    spec: str = ""                  # json of MapSpec.canonical()
    random_inputs: bool = False     # the map's one SimConfig (fixed by its first round)
    blocks: tuple = ()
    first_id: int = 0
    digest: str = ""

    def plan(self) -> Plan:
        study = dask_runner.worker_study(self.raw, self.fingerprint)
        table = _Rows(study, spec_from_json(json.loads(self.spec))).round_table(
            self.blocks, self.first_id)
        if table_digest(table) != self.digest:
            raise RuntimeError(f"jaxguide worker: the map round (ids from {self.first_id}) "
                               "rebuilt on this worker differs from the client's "
                               "(different jaxguide versions?)")
        return Plan(study, table, study.config(self.random_inputs))


# --------------------------------------------------------------------------- chunks


class _Chunks:
    """Rounds of rows → chunk files, numbered in order; complete files are read back.
    ``scheduler``: None (computed here) or a Dask scheduler address / ``distributed.Client``
    (connected at the first chunk to compute, so a finished map resumes without one)."""

    def __init__(self, rd: RunDir, study: Study, spec: sm.MapSpec, chunk: int, devices,
                 scheduler=None):
        self.rd, self.study, self.spec, self.chunk = rd, study, spec, chunk
        self.devices, self.scheduler = devices, scheduler
        self.next, self.runner, self.config = 0, None, None
        self.rows = self.computed = 0
        self.frames: list[pd.DataFrame] = []
        self.client, self._own, self.address = None, False, str(scheduler)
        self.tasks = self.worker_compiles = 0
        self.workers: dict = {}

    def _stored(self, j: int, ids: np.ndarray):
        """Chunk ``j`` from its file if the run directory vouches for it holding ``ids`` (a
        round's ids are consecutive: :meth:`RunDir.chunk_problem`'s checksum and id check),
        else None: recompute."""
        lo, hi = int(ids[0]), int(ids[-1]) + 1
        if self.rd.chunk_problem(j, lo, hi) is not None:
            return None
        return pd.read_parquet(self.rd.chunk(j))

    def run(self, table: pd.DataFrame, blocks) -> pd.DataFrame:
        """The results of a round's ``table`` (its rows ``blocks``), chunk by chunk."""
        if self.runner is None:   # the first round fixes the one SimConfig of the map
            self.config = self.study.config(needs_random_inputs(table))
            self.runner = ChunkRunner(self.config, self.study.seed, self.devices)
        validation.validate(params_from_table(table), self.config, warn=self.next == 0)
        plan = Plan(self.study, table, self.config)
        n, ids = -(-len(table) // self.chunk), table["id"].to_numpy()
        out = {jl: self._stored(self.next + jl, ids[jl * self.chunk:(jl + 1) * self.chunk])
               for jl in range(n)}
        todo = [jl for jl, df in out.items() if df is None]
        for jl, df in self._compute(plan, blocks, todo):
            self.rd.write_chunk(self.next + jl, df)
            self.computed += len(df)
            out[jl] = df
        frames = [out[jl] for jl in range(n)]
        self.next += n
        self.rows += len(table)
        self.frames.extend(frames)
        return pd.concat(frames, ignore_index=True)

    def _compute(self, plan: Plan, blocks, todo: list[int]):
        """``(jl, chunk frame)`` of the round's chunks ``todo``: here, or on the cluster."""
        if self.scheduler is None or not todo:
            yield from ((jl, compute_chunk(plan, self.runner, self.chunk, jl)) for jl in todo)
            return
        if self.client is None:
            self.client, self._own = dask_runner.connect(self.scheduler)
            self.address = self.client.scheduler.address
        st = self.study
        rows = RoundRows(st.raw, st.fingerprint(), json.dumps(self.spec.canonical()),
                         bool(self.config.random_inputs), tuple(blocks),
                         int(plan.table["id"].iloc[0]), table_digest(plan.table))
        dc = dask_runner.DaskChunks(self.client, plan, self.chunk, todo, rows=rows)
        yield from dc
        self.tasks += len(todo)
        self.worker_compiles += dc.compiles
        self.workers.update(dc.workers)

    def executor(self) -> dict:
        """For map.json / meta.json: where the chunks were computed."""
        if self.scheduler is None:
            return {"kind": "local"}
        return {"kind": "dask", "scheduler": self.address, "tasks": self.tasks,
                "compiles": self.worker_compiles,
                "workers": sorted(self.workers.values(), key=lambda w: str(w["worker"]))}

    def close(self) -> None:
        if self._own:
            self.client.close()


# --------------------------------------------------------------------------- the directory


def _check_open(rd: RunDir, study: Study, spec: sm.MapSpec, chunk: int,
                resume: bool) -> dict | None:
    """Every check of :func:`_open`, with nothing written: the stored meta of a map to resume,
    or None (a new directory)."""
    if rd.meta.exists():
        if not resume:
            raise InputError(f"--out: {str(rd.path)!r} already holds a run; pass --resume to "
                             "continue it, or choose another directory")
        try:   # not rd.read_meta(): a running map's meta has no engagement count yet
            meta = json.loads(rd.meta.read_text())
        except (OSError, ValueError) as exc:
            raise InputError(f"--resume: cannot read {rd.meta} (damaged: {exc}); remove "
                             f"{str(rd.path)!r} and run the map again") from None
        same = json.loads(json.dumps(spec.canonical()))
        if not isinstance(meta, dict) or meta.get("kind") != "map" \
                or meta.get("fingerprint") != study.fingerprint() or meta.get("map") != same:
            raise InputError(f"--resume: {str(rd.path)!r} holds a different study or map "
                             "settings; use a new --out directory")
        if meta.get("chunk") != chunk or bool(meta.get("x64")) != x64_enabled():
            raise InputError(f"--chunk/--x64: resume with the interrupted map's chunk "
                             f"{meta.get('chunk')} and x64 = {meta.get('x64')}")
        return meta
    if rd.path.exists() and any(rd.path.iterdir()):
        raise InputError(f"--out: {str(rd.path)!r} exists and is not a run directory "
                         "(no meta.json); choose a new or empty directory")
    return None


def _open(rd: RunDir, study: Study, spec: sm.MapSpec, chunk: int, resume: bool) -> dict:
    """Create the map's directory (:func:`jaxguide.study.rundir.create_dir`: ``chunks/``,
    ``study.toml``, a ``meta.json`` "created") or check the one to resume; returns the stored
    meta (``{}``: new).  The directory is locked on return; the caller unlocks it."""
    stored = _check_open(rd, study, spec, chunk, resume)
    if stored is None:
        def fill(tmp: Path) -> None:
            (tmp / "chunks").mkdir()
            atomic_write_bytes(tmp / "study.toml", study_text(study).encode())
            write_json(tmp / "meta.json", _meta(study, spec, chunk, "created"))

        create_dir(rd.path, fill)
    rd.lock()
    try:     # again under the lock: the run that held it may have changed meta.json
        stored = _check_open(rd, study, spec, chunk, True) or {}
    except InputError:
        rd.unlock()
        raise
    rd.remove_temporaries()
    return stored


def _first_round(rows: "_Rows", spec: sm.MapSpec) -> None:
    """Check the first round's parameters before anything is written (the refusal of a bad
    value leaves no directory); later rounds are checked as they come."""
    table = rows.round_table(rows.blocks(sm.initial_cells(spec)), 0)
    config = rows.study.config(needs_random_inputs(table))
    validation.validate(params_from_table(table, host=True), config, warn=False)


def _meta(study: Study, spec: sm.MapSpec, chunk: int, status: str) -> dict:
    names = [a.name for a in spec.axes]
    return {"kind": "map", "study": study.name, "description": study.description,
            "fingerprint": study.fingerprint(), "map": spec.canonical(), "status": status,
            "code_revision": code_revision(), "device": device_description(), "x64": x64_enabled(),
            "seed": study.seed, "sampler": "random", "chunk": int(chunk), "grid_axes": names,
            "grid_columns": [f"grid.{n}" for n in names], "dt": study.dt, "tf": study.tf}


def run_map(study: Study, spec: sm.MapSpec, out, chunk: int | None = None, resume: bool = False,
            devices=None, progress=None, scheduler=None) -> dict:
    """Build the map into run directory ``out``; returns ``map.json``'s content.

    ``chunk``: engagements per compiled chunk (default ``4·per_look``; every chunk is
    padded to it).  ``progress(round, engagements so far)`` is called after each round.
    ``scheduler``: a Dask scheduler address (``tcp://HOST:PORT``) or ``distributed.Client``:
    each round's chunks are computed on its workers (same files as a local map).
    """
    t0 = time.perf_counter()
    if chunk is not None:
        check_engagements("--chunk", chunk, "a chunk")
    chunk = int(chunk or 4 * spec.per_look)
    rows, rd = _Rows(study, spec), RunDir(out)
    _check_open(rd, study, spec, chunk, resume)       # the cheap refusals first
    _first_round(rows, spec)
    stored = _open(rd, study, spec, chunk, resume)    # locks rd
    try:
        return _run_locked(rd, study, spec, chunk, stored, rows, devices, progress, scheduler, t0)
    finally:
        rd.unlock()


def _run_locked(rd: RunDir, study: Study, spec: sm.MapSpec, chunk: int, stored: dict,
                rows: _Rows, devices, progress, scheduler, t0: float) -> dict:
    """:func:`run_map` once its directory is open and locked."""
    now = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    created = stored.get("created") or now
    rd.write_meta({**_meta(study, spec, chunk, "running"), "created": created})
    chunks = _Chunks(rd, study, spec, chunk, devices, scheduler)

    def look(wanted):
        blocks = rows.blocks(wanted)
        res = chunks.run(rows.round_table(blocks, chunks.rows), blocks)
        k = pd.Series(requirement_verdicts.failures(res, spec.requirement),
                      index=res.index).groupby(res["cell"].to_numpy()).sum()
        n = res.groupby("cell").size()
        return {int(u): (int(k[u]), int(n[u])) for u in n.index}

    try:
        cells, info = sm.refine(spec, look, progress)
    finally:
        chunks.close()
    return _finish(rd, study, spec, chunk, cells, chunks, dict(
        **info, created=created, computed=chunks.computed,
        compiles=(chunks.runner.compiles if chunks.runner else 0) + chunks.worker_compiles,
        executor=chunks.executor(), wall_time_s=round(time.perf_counter() - t0, 3)))


def _finish(rd: RunDir, study: Study, spec: sm.MapSpec, chunk: int, cells, chunks: _Chunks,
            info: dict) -> dict:
    frame = sm.cell_frame(spec, cells)
    frame["safe_family_wise"] = sm.holm_safe(spec, frame)
    results = (pd.concat(chunks.frames, ignore_index=True).sort_values("id", kind="stable")
               .reset_index(drop=True) if chunks.frames else pd.DataFrame())
    rd.write_results(results)
    atomic_parquet(frame, rd.path / CELLS)
    counts = {v: int((frame["verdict"] == v).sum()) for v in sm.VERDICTS}
    summary = {"map": spec.canonical(), **info, "cells": len(frame), "verdicts": counts,
               "resolution": spec.resolution, "look_confidence": sm.look_confidence(
                   spec, 1 if spec.dense else spec.looks), "error_control": (
                   "single-look" if spec.dense else sm.ERROR_CONTROL),
               "map_error": sm.map_error(spec, frame)}
    write_json(rd.path / MAP_JSON, summary)
    safemap_plot.save(safemap_plot.map_figure(spec, frame, info["engagements"]), rd.path / FIGURE)
    meta = {**_meta(study, spec, chunk, "complete"), "n_engagements": len(results),
            "random_inputs": bool(chunks.config.random_inputs) if chunks.config else False,
            "n_chunks": chunks.next, "n_cells": len(frame), **info}
    meta["summary"] = summarize(results) if len(results) else {}
    rd.write_meta(meta)
    return summary


# --------------------------------------------------------------------------- reading


def spec_from_json(d: dict) -> sm.MapSpec:
    return sm.MapSpec(**{**d, "axes": tuple(sm.MapAxis(**a) for a in d["axes"])})


def is_map_dir(run_dir) -> bool:
    p = Path(run_dir)
    return (p / MAP_JSON).is_file() and (p / CELLS).is_file()


def load_map(run_dir, what: str = "RUN_DIR") -> tuple[sm.MapSpec, pd.DataFrame, dict]:
    """``(spec, cells.parquet, map.json)`` of a map's run directory; a damaged file is an
    InputError naming it (``what``: the argument that named the directory)."""
    p = Path(run_dir)
    if not is_map_dir(p):
        raise InputError(f"{what}: {str(p)!r} holds no map ({MAP_JSON}, {CELLS}); allowed: "
                         "a directory written by 'jaxguide map'")
    redo = f"re-run the map with --resume on {str(p)!r} to rewrite it"
    try:
        info = json.loads((p / MAP_JSON).read_text(encoding="utf-8"))
        missing = [k for k in MAP_KEYS if k not in info]
        if missing:
            raise KeyError(missing[0])
        spec = spec_from_json(info["map"])
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise InputError(f"{what}: {p / MAP_JSON} is damaged ({type(exc).__name__}: {exc}); "
                         f"{redo}") from None
    try:
        cells = pd.read_parquet(p / CELLS)
    except (OSError, ValueError, pa.ArrowException) as exc:
        raise InputError(f"{what}: {p / CELLS} is damaged ({exc}); {redo}") from None
    missing = [c for c in sm.CELL_COLUMNS if c not in cells.columns]
    if missing:
        raise InputError(f"{what}: {p / CELLS} is damaged (no column {missing[0]!r}); {redo}")
    return spec, cells, info


def dense_baseline(spec: sm.MapSpec, dense_dir) -> tuple[pd.DataFrame, dict]:
    """``(cells, map.json)`` of the ``--dense`` run a map of ``spec`` is compared with,
    refused (InputError) if it is none or has other settings: checked before the map runs."""
    dspec, dcells, dinfo = load_map(dense_dir, "--compare")
    if not dspec.dense:
        raise InputError(f"--compare: {str(dense_dir)!r} is not a --dense run")
    plain = dataclasses.replace(dspec, dense=False, budget=None)
    if plain != dataclasses.replace(spec, budget=None):
        raise InputError("--compare: the dense run's settings differ from the map's (axes, P, "
                         "confidence, coarse, depth, per-look, looks must match)")
    return dcells, dinfo


def compare_dirs(map_dir, dense_dir) -> dict:
    """:func:`jaxguide.analysis.safemap.compare` of a map and its dense run (same settings)."""
    spec, cells, info = load_map(map_dir)
    dcells, dinfo = dense_baseline(spec, dense_dir)
    return sm.compare(spec, cells, dcells, info["engagements"], dinfo["engagements"])
