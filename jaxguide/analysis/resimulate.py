"""Re-simulating engagements of a finished run (with their trajectories; the metrics bit for bit
the sweep's), their convergence times, and fresh samples of some of its cells (the hold-out).
"""

from __future__ import annotations

import copy
import dataclasses
import math
from pathlib import Path

import jax
import numpy as np
import pandas as pd

from jaxguide.analysis.cells import axis_name
from jaxguide.model.metrics import METRIC_NAMES, SETTLE_BAND
from jaxguide.model.params import SimConfig
from jaxguide.sim import simulate as integrate
from jaxguide.sim import trajectory
from jaxguide.sim.batching import batches
from jaxguide.sim.draws import engagement_keys
from jaxguide.sim.validation import InputError
from jaxguide.study import refine
from jaxguide.study.parse import load_study
from jaxguide.study.rundir import Run
from jaxguide.study.runner import run_plan
from jaxguide.study.spec import Study
from jaxguide.study.table import expand, needs_random_inputs, params_from_table

RERUN_CHUNK = 32     # fixed batch shape of re-simulations (one compile per report)
RERUN_SAMPLE_DT = 0.02
#: Largest hold-out chunk at least (a chunk of metrics holds about 2 KiB per engagement; a
#: larger tile amortises the step's fixed cost per loop: benchmarks/results/interleaved_tile.md)
HOLDOUT_CHUNK = 8192

#: What re-simulating a stored run can raise, so that a report catches it and goes on: a study or
#: results table the current code cannot use (InputError from the study parser, KeyError for a
#: missing input column, ValueError for a malformed one), XLA failing (XlaRuntimeError, a RuntimeError).
RESIMULATION_ERRORS = (InputError, KeyError, ValueError, RuntimeError)


def run_study_of(run: Run) -> Study:
    """The checked study of a run (its ``study.toml``, else the raw dict)."""
    src = run.dir / "study.toml"
    return load_study(src if src.is_file() else run.study)


def run_config(run: Run, *, study: Study | None = None) -> SimConfig:
    """The SimConfig the run used (random inputs on iff any engagement needs them)."""
    ri = bool(run.meta["random_inputs"]) if "random_inputs" in run.meta else needs_random_inputs(run.df)
    return (study or run_study_of(run)).config(ri)


def run_seed(run: Run) -> int:
    """The run's seed (``meta.json``, else the study; 0 if neither has one)."""
    for src in (run.meta, run.study):
        try:
            return int(src["seed"])
        except (KeyError, TypeError, ValueError):
            continue
    return 0


#: the streams of fresh seeds derived from a run's (:func:`fresh_seed`)
HOLDOUT_STREAM, CERTIFY_STREAM = 0x401D, 0xCE27


def fresh_seed(seed: int, stream: int, index: int = 0) -> int:
    """A seed in [0, 2**31) hashed from (``seed``, ``stream``, ``index``): independent of the run
    at ``seed`` and of a run at any other study seed (``seed + 1`` included), so fresh samples
    drawn with it never repeat a sweep's."""
    return int(np.random.SeedSequence([int(seed), int(stream), int(index)]).generate_state(1)[0]
               % 2**31)


def holdout_seed(seed: int) -> int:
    """The hold-out's seed for a run at ``seed`` (:func:`fresh_seed`, stream ``HOLDOUT_STREAM``)."""
    return fresh_seed(seed, HOLDOUT_STREAM)


def simulate_rows(run: Run, rows: pd.DataFrame, sample_dt: float = RERUN_SAMPLE_DT,
                  chunk: int = RERUN_CHUNK):
    """Re-simulate engagements (rows of the results table, each with its own key): ``(metrics,
    trajs)``, the metrics (index of ``rows``) from the sweep's metrics-only program (bit for bit
    the stored rows) and the trajectory tables (:func:`jaxguide.sim.trajectory.to_frame`) from the
    recording one.  A row whose verdict was refined runs at the step that decided it
    (``resolved_dt``, :mod:`jaxguide.study.refine`).  Fixed-shape batches of ``chunk`` (the last
    one padded): one compile per ``sample_dt`` and step."""
    if not len(rows):
        return pd.DataFrame(columns=METRIC_NAMES), []
    st = run_study_of(run)
    base = dataclasses.replace(run_config(run, study=st), save_stride=None)
    factor = (np.rint(st.dt / rows["resolved_dt"].to_numpy(float)).astype(int)
              if "resolved_dt" in rows else np.ones(len(rows), int))
    mparts, trajs = [], {}
    for f in np.unique(factor):
        group = refine.finer_rows(rows[factor == f], int(f), st.sets_guidance_period)
        metrics_cfg = refine.finer(base, int(f))
        cfg = dataclasses.replace(metrics_cfg,
                                  save_stride=max(1, int(round(sample_dt / st.dt))) * int(f))
        for lo, hi, idx in batches(len(group), chunk):
            part, padded = group.iloc[lo:hi], group.iloc[idx]
            params = params_from_table(padded)
            keys = engagement_keys(st.seed, padded["id"].to_numpy())
            m, _ = jax.block_until_ready(integrate.simulate_batch(keys, params, metrics_cfg))
            _, traj = jax.block_until_ready(integrate.simulate_batch(keys, params, cfg))
            mparts.append(pd.DataFrame({k: np.asarray(m[k])[: len(part)] for k in METRIC_NAMES},
                                       index=part.index))
            traj = {k: np.asarray(v) for k, v in traj.items()}
            host = params_from_table(part, host=True)
            for i, label in enumerate(part.index):
                one = {k: v[i] for k, v in traj.items()}
                p_i = jax.tree_util.tree_map(lambda x: x[i], host)
                trajs[label] = trajectory.to_frame(one, p_i, cfg)
    return pd.concat(mparts).loc[rows.index], [trajs[label] for label in rows.index]


def convergence_time(traj: pd.DataFrame, a: float, b: float,
                     tol_frac: float = SETTLE_BAND) -> float:
    """First time after which |ε| ≤ tol_frac · min(a, b) for the rest of the run (∞ if never;
    NaN samples count as outside the band)."""
    t = traj["t"].to_numpy(dtype=float)
    e = np.abs(traj["eps"].to_numpy(dtype=float))
    if not t.size:
        return math.nan
    outside = ~(e <= tol_frac * min(a, b))  # NaN counts as outside
    if outside[-1]:
        return math.inf
    idx = np.nonzero(outside)[0]
    return float(t[0]) if not idx.size else float(t[idx[-1] + 1])


def convergence_times(run: Run, picks: pd.DataFrame, tol_frac: float) -> pd.Series:
    """Convergence time of each picked engagement (re-simulated in one batch)."""
    _, trajs = simulate_rows(run, picks)
    out = [convergence_time(tr, float(r["a"]), float(r["b"]), tol_frac)
           for tr, (_, r) in zip(trajs, picks.iterrows())]
    return pd.Series(out, index=picks.index, dtype=float)


def rerun_command(run_dir, eid: int, out: str | None = None) -> str:
    """The exact shell command that re-runs one engagement."""
    out = out or f"{Path(run_dir) / 'rerun'}/{int(eid)}"
    return f"jaxguide rerun {run_dir} --id {int(eid)} --out {out}"


def pin_study(raw: dict, axis_values: dict, samples: int, seed: int) -> dict:
    """A copy of a study dict with every grid axis pinned to one value, new samples and seed.

    ``axis_values`` maps grid-axis columns (``grid.K1``) or names (``K1``) to values.
    """
    s = copy.deepcopy(raw)
    s["grid"] = {axis_name(k): [float(v)] for k, v in axis_values.items()}
    if not s["grid"]:
        s.pop("grid")
    s["samples"] = int(samples)
    s["seed"] = int(seed)
    return s


def balanced_chunk(n: int, max_chunk: int) -> int:
    """The chunk that splits ``n`` rows into as few chunks as ``max_chunk`` allows, of equal size
    (a multiple of :data:`jaxguide.sim.simulate.LANES` per device): 1,200 rows in chunks of at
    most 1,024 compute 2 × 608, where chunks of 1,024 would compute 2,048."""
    n_chunks = -(-n // max(1, int(max_chunk)))
    return integrate.lanes_multiple(-(-n // n_chunks), len(jax.local_devices()))


def holdout_runs(run: Run, cells: list[dict], n: int, seed: int,
                 progress=None) -> list[pd.DataFrame]:
    """Fresh samples of grid cells (``cells``: one ``axis_values`` dict of :func:`pin_study`
    each): one results table per cell, in their order.  The pinned tables run stacked, one plan
    per simulator configuration (ids renumbered, so each cell gets its own random inputs), in
    :func:`balanced_chunk` chunks (the results do not depend on the chunk).  ``progress(done,
    total)``: called as chunks finish, over all the cells' engagements."""
    plans = [expand(load_study(pin_study(run.study, vals, n, seed))) for vals in cells]
    by_config: dict = {}    # cells whose simulator settings differ (random inputs) run apart
    for i, p in enumerate(plans):
        by_config.setdefault(p.config, []).append(i)
    out: list = [None] * len(plans)
    done, total = 0, n * len(plans)
    for idx in by_config.values():
        table = pd.concat([plans[i].table for i in idx], ignore_index=True)
        table["id"] = np.arange(len(table), dtype=np.int64)
        chunk = balanced_chunk(len(table), max(plans[idx[0]].study.chunk, HOLDOUT_CHUNK))
        tick = None if progress is None else (lambda p, d=done: progress(d + p.done, total))
        results = run_plan(dataclasses.replace(plans[idx[0]], table=table), out=None, chunk=chunk,
                           progress=tick)
        done += len(table)
        for j, i in enumerate(idx):
            out[i] = results.iloc[j * n:(j + 1) * n]
    return out
