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
* **Dask.** A round is a list of independent chunk computations, the unit the Dask
  runner distributes; :mod:`jaxguide.study.dask_runner` rebuilds a chunk's rows from the
  study file, which does not describe the map's rows, so a map runs locally for now.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd

from jaxguide.analysis import safemap as sm
from jaxguide.analysis import safemap_plot
from jaxguide.model.metrics import failed
from jaxguide.sim import validation
from jaxguide.sim.validation import InputError
from jaxguide.study.chunks import ChunkRunner, compute_chunk
from jaxguide.study.rundir import (RunDir, atomic_parquet, atomic_write_bytes, write_json,
                                   x64_enabled)
from jaxguide.study.runner import code_revision, device_description, summarize
from jaxguide.study.spec import Study
from jaxguide.study.table import (Plan, period_steps_column, base_columns, needs_random_inputs,
                                  params_from_table, unit_samples)
from jaxguide.study.toml_io import study_text

MAP_JSON, CELLS, FIGURE = "map.json", "cells.parquet", "map.png"


# --------------------------------------------------------------------------- settings


def map_spec(study: Study, axes: tuple[str, str], target_p: float, **kw) -> sm.MapSpec:
    """The map's settings on ``study``'s two grid axes ``axes`` (range and spacing from it)."""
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
    if not 0.0 < target_p < 1.0:
        raise InputError(f"--target-p: {target_p:g} is out of range; allowed: 0 < P < 1")
    spec = sm.MapSpec(tuple(out), float(target_p), **kw)
    if not 0.5 < spec.confidence < 1.0:
        raise InputError(f"--confidence: {spec.confidence:g} is out of range; allowed: "
                         "0.5 < C < 1")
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

    def block(self, c: sm.Cell, look: int) -> pd.DataFrame:
        spec, m = self.spec, self.spec.per_look
        front = {"id": np.zeros(m, np.int64), "cell": np.full(m, c.uid, np.int64),
                 "sample": np.arange(look * m, (look + 1) * m, dtype=np.int64)}
        cols = {k: np.full(m, v, dtype=np.float64) for k, v in self.base.items()}
        for ax, x in zip(self.axes, sm.cell_centre(spec, c.depth, c.i, c.j)):
            front[f"grid.{ax.source.name}"] = np.full(m, x)
            for col in ax.source.columns:
                cols[col] = np.full(m, x)
        if self.study.dispersions:
            u = unit_samples(self.draws, sm.block_key(spec, c.uid, look),
                             len(self.study.dispersions))
            for j, dsp in enumerate(self.study.dispersions):
                for col in dsp.source.columns:
                    cols[col] = dsp.dist.ppf(u[:, j])
        steps = period_steps_column(cols["guidance_dt"], self.study.dt)
        return pd.DataFrame({**front, **cols, "guidance_period_steps": steps})

    def round_table(self, wanted: list[sm.Cell], first_id: int) -> pd.DataFrame:
        """All rows of one round, ids from ``first_id``: one look per wanted cell (dense: all
        its looks at once)."""
        blocks = [self.block(c, look) for c in wanted
                  for look in (range(self.spec.looks) if self.spec.dense else [c.looks])]
        table = pd.concat(blocks, ignore_index=True)
        table["id"] = np.arange(first_id, first_id + len(table), dtype=np.int64)
        return table


# --------------------------------------------------------------------------- chunks


class _Chunks:
    """Rounds of rows → chunk files, numbered in order; complete files are read back."""

    def __init__(self, rd: RunDir, study: Study, chunk: int, devices):
        self.rd, self.study, self.chunk, self.devices = rd, study, chunk, devices
        self.next, self.runner, self.config = 0, None, None
        self.rows = self.computed = 0
        self.frames: list[pd.DataFrame] = []

    def _stored(self, j: int, ids: np.ndarray):
        """Chunk ``j`` from its file if that holds exactly ``ids`` (else None: recompute)."""
        if not self.rd.chunk(j).exists():
            return None
        try:
            df = pd.read_parquet(self.rd.chunk(j))
        except Exception:      # any unreadable file is recomputed
            return None
        return df if "id" in df and np.array_equal(df["id"].to_numpy(), ids) else None

    def run(self, table: pd.DataFrame) -> pd.DataFrame:
        if self.runner is None:   # the first round fixes the one SimConfig of the map
            self.config = self.study.config(needs_random_inputs(table))
            self.runner = ChunkRunner(self.config, self.study.seed, self.devices)
        validation.validate(params_from_table(table), self.config, warn=self.next == 0)
        plan = Plan(self.study, table, self.config)
        out = []
        for jl in range(-(-len(table) // self.chunk)):
            ids = table["id"].to_numpy()[jl * self.chunk:(jl + 1) * self.chunk]
            df = self._stored(self.next, ids)
            if df is None:
                df = compute_chunk(plan, self.runner, self.chunk, jl)
                self.rd.write_chunk(self.next, df)
                self.computed += len(df)
            out.append(df)
            self.next += 1
        self.rows += len(table)
        self.frames.extend(out)
        return pd.concat(out, ignore_index=True)


# --------------------------------------------------------------------------- the directory


def _open(rd: RunDir, study: Study, spec: sm.MapSpec, chunk: int, resume: bool) -> dict:
    if rd.meta.exists():
        if not resume:
            raise InputError(f"--out: {str(rd.path)!r} already holds a run; pass --resume to "
                             "continue it, or choose another directory")
        try:   # not rd.read_meta(): a running map's meta has no engagement count yet
            meta = json.loads(rd.meta.read_text())
        except (OSError, ValueError) as exc:
            raise InputError(f"--resume: cannot read {rd.meta}: {exc}") from None
        same = json.loads(json.dumps(spec.canonical()))
        if meta.get("kind") != "map" or meta.get("fingerprint") != study.fingerprint() \
                or meta.get("map") != same:
            raise InputError(f"--resume: {str(rd.path)!r} holds a different study or map "
                             "settings; use a new --out directory")
        if int(meta.get("chunk", -1)) != chunk or bool(meta.get("x64")) != x64_enabled():
            raise InputError(f"--chunk/--x64: resume with the interrupted map's chunk "
                             f"{meta.get('chunk')} and x64 = {meta.get('x64')}")
        return meta
    if rd.path.exists() and any(rd.path.iterdir()):
        raise InputError(f"--out: {str(rd.path)!r} exists and is not a run directory "
                         "(no meta.json); choose a new or empty directory")
    rd.chunks.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(rd.study, study_text(study).encode())
    return {}


def _meta(study: Study, spec: sm.MapSpec, chunk: int, status: str) -> dict:
    names = [a.name for a in spec.axes]
    return {"kind": "map", "study": study.name, "description": study.description,
            "fingerprint": study.fingerprint(), "map": spec.canonical(), "status": status,
            "code_revision": code_revision(), "device": device_description(), "x64": x64_enabled(),
            "seed": study.seed, "sampler": "random", "chunk": int(chunk), "grid_axes": names,
            "grid_columns": [f"grid.{n}" for n in names], "dt": study.dt, "tf": study.tf}


def run_map(study: Study, spec: sm.MapSpec, out, chunk: int | None = None, resume: bool = False,
            devices=None, progress=None) -> dict:
    """Build the map into run directory ``out``; returns ``map.json``'s content.

    ``chunk``: engagements per compiled chunk (default ``4·per_look``; every chunk is
    padded to it).  ``progress(round, engagements so far)`` is called after each round.
    """
    t0 = time.perf_counter()
    chunk = int(chunk or 4 * spec.per_look)
    rd = RunDir(out)
    stored = _open(rd, study, spec, chunk, resume)
    rd.remove_temporaries()
    now = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    created = stored.get("created") or now
    rd.write_meta({**_meta(study, spec, chunk, "running"), "created": created})
    rows, chunks = _Rows(study, spec), _Chunks(rd, study, chunk, devices)

    def look(wanted):
        res = chunks.run(rows.round_table(wanted, chunks.rows))
        k = pd.Series(failed(res), index=res.index).groupby(res["cell"].to_numpy()).sum()
        n = res.groupby("cell").size()
        return {int(u): (int(k[u]), int(n[u])) for u in n.index}

    cells, info = sm.refine(spec, look, progress)
    return _finish(rd, study, spec, chunk, cells, chunks, dict(
        **info, created=created, computed=chunks.computed,
        compiles=chunks.runner.compiles if chunks.runner else 0,
        wall_time_s=round(time.perf_counter() - t0, 3)))


def _finish(rd: RunDir, study: Study, spec: sm.MapSpec, chunk: int, cells, chunks: _Chunks,
            info: dict) -> dict:
    frame = sm.cell_frame(spec, cells)
    results = (pd.concat(chunks.frames, ignore_index=True).sort_values("id", kind="stable")
               .reset_index(drop=True) if chunks.frames else pd.DataFrame())
    rd.write_results(results)
    atomic_parquet(frame, rd.path / CELLS)
    counts = {v: int((frame["verdict"] == v).sum()) for v in sm.VERDICTS}
    summary = {"map": spec.canonical(), **info, "cells": len(frame), "verdicts": counts,
               "resolution": spec.resolution, "look_confidence": sm.look_confidence(
                   spec, 1 if spec.dense else spec.looks), "error_control": (
                   "single-look" if spec.dense else sm.ERROR_CONTROL)}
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


def load_map(run_dir) -> tuple[sm.MapSpec, pd.DataFrame, dict]:
    """``(spec, cells.parquet, map.json)`` of a map's run directory."""
    p = Path(run_dir)
    if not is_map_dir(p):
        raise InputError(f"RUN_DIR: {str(p)!r} holds no map ({MAP_JSON}, {CELLS}); allowed: "
                         "a directory written by 'jaxguide map'")
    info = json.loads((p / MAP_JSON).read_text())
    return spec_from_json(info["map"]), pd.read_parquet(p / CELLS), info


def compare_dirs(map_dir, dense_dir) -> dict:
    """:func:`jaxguide.analysis.safemap.compare` of a map and its dense run (same settings)."""
    spec, cells, info = load_map(map_dir)
    dspec, dcells, dinfo = load_map(dense_dir)
    if not dspec.dense:
        raise InputError(f"--compare: {str(dense_dir)!r} is not a --dense run")
    plain = dataclasses.replace(dspec, dense=False, budget=None)
    if plain != dataclasses.replace(spec, budget=None):
        raise InputError("--compare: the dense run's settings differ from the map's (axes, P, "
                         "confidence, coarse, depth, per-look, looks must match)")
    return sm.compare(spec, cells, dcells, info["engagements"], dinfo["engagements"])
