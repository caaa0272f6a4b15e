"""Python API of the Monte Carlo sweep: run a study, view it per grid cell.

>>> from jaxguide.api import run_study, grid_view
>>> df = run_study("studies/gain_grid_k1_k2.toml", out="runs/gain", samples=20)
>>> cells = grid_view(df)          # one row per grid cell
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np
import pandas as pd
import xarray as xr

from jaxguide.analysis.cells import (IID, Design, attach_axes, cell_table, nonfinite_mask,
                                     ss_evaluated)
from jaxguide.analysis.intervals import failure_interval
from jaxguide.analysis.rerun import rerun_sweep_engagement as rerun  # noqa: F401  (re-exported)
from jaxguide.study.parse import load_study
from jaxguide.study.rundir import load_run
from jaxguide.study.runner import run_plan
from jaxguide.study.runner import summarize  # noqa: F401  (re-exported)
from jaxguide.study.table import expand


def run_study(study: Mapping | str | Path, out=None, chunk: int | None = None,
              samples: int | None = None, resume: bool = False, progress=None,
              devices=None, scheduler=None) -> pd.DataFrame:
    """Parse, validate, expand and run a study; returns one row per engagement.

    Args:
        study: a path to a TOML study file, or the study as a dict (the
            parsed TOML).
        out: run directory to write (``study.toml``, ``meta.json``,
            ``chunks/``, ``results.parquet``); None keeps everything in memory.
        chunk: engagements per compiled chunk (default: the study's ``chunk``,
            else 256).
        samples: override of the study's ``samples`` per grid cell.
        resume: continue an interrupted run in ``out``.
        progress: callback receiving a :class:`jaxguide.study.runner.Progress` per chunk.
        devices: devices to split each chunk over (default: all local devices;
            an int n: the first n).
        scheduler: a Dask distributed scheduler address (``tcp://HOST:PORT``) or
            ``distributed.Client``: run the chunks on its workers (README,
            "Running on a cluster"); same files and results as a local run.

    Raises:
        jaxguide.sim.validation.InputError: an invalid study (naming the key).
    """
    plan = expand(load_study(study, samples=samples))
    df = run_plan(plan, out=out, chunk=chunk, resume=resume, progress=progress,
                  devices=devices, scheduler=scheduler)
    df.attrs["design"] = Design(plan.study.sampler, plan.study.replicates)
    return df


def load_results(run_dir) -> pd.DataFrame:
    """``results.parquet`` of a run directory, with ``attrs['grid_columns']`` and
    ``attrs['design']`` (the sampling design :func:`grid_view` needs for valid intervals)."""
    run = load_run(run_dir)
    df = run.df
    df.attrs["design"] = Design.of(run.study, run.meta)
    return df


def _grid_columns(df: pd.DataFrame) -> list[str]:
    cols = df.attrs.get("grid_columns")
    if cols is None:
        cols = [c for c in df.columns if c.startswith("grid.")]
    return [c for c in cols if c in df.columns]


def _finite_mean(col: str):
    """Mean of ``col`` over a cell's engagements whose state stayed finite."""
    return lambda sub: float(sub.loc[~sub["nonfinite"].astype(bool), col].mean())


def _holds_rate(col: str):
    """Fraction of a cell's engagements where bound ``col`` holds, leaving out the finite ones
    whose ε_ss window was empty (not evaluated); a non-finite one does not hold.  NaN if none."""
    def rate(sub):
        judged = sub.loc[ss_evaluated(sub) | nonfinite_mask(sub), col]
        return float(judged.astype(float).mean()) if len(judged) else float("nan")
    return rate


def _violation_upper(design: Design):
    """One-sided 95 % upper bound of a cell's violation probability, valid for ``design``."""
    def upper(sub):
        return failure_interval(sub["violated"].astype(bool) & ~nonfinite_mask(sub),
                                design.sampler, design.replicate_ids(sub), 0.95)["upper"]
    return upper


def grid_view(df: pd.DataFrame, design: Design | None = None) -> pd.DataFrame:
    """One row per grid cell of a results table (:func:`jaxguide.analysis.cells.cell_table`).

    Columns: ``cell``, the grid values (named without the ``grid.`` prefix),
    ``n``, ``violations`` (engagements that left the safe set),
    ``violation_rate``, ``violation_rate_ucb95`` (its one-sided 95 % upper
    bound), ``nonfinite``, ``failures`` and ``failure_rate`` (violated or
    non-finite, :func:`jaxguide.model.metrics.failed`: what the report counts),
    ``failure_rate_ucb95``, ``method`` (how both bounds were computed, valid
    for the sampling design: ``clopper-pearson`` for i.i.d. draws; for LHS /
    Sobol a replicate interval or ``none`` (NaN bounds);
    :func:`jaxguide.analysis.intervals.failure_interval`), ``worst_margin_min`` (over finite engagements;
    −inf when the cell has a non-finite one, which is a failure whose margin is
    unknown), ``eps_ss_median``, ``eps_ss_p95``, ``effort_mean`` (finite
    engagements), ``ss_bound_holds_rate``, ``ss_bound_corrected_holds_rate``
    (over all engagements but the finite ones whose ε_ss window was empty, which
    were not evaluated; a non-finite one does not hold; NaN if none was judged).

    ``design`` defaults to ``df.attrs['design']`` (set by :func:`run_study` and
    :func:`load_results`), else i.i.d. sampling.
    """
    design = design or df.attrs.get("design") or IID
    gcols = _grid_columns(df)
    extra = {"effort_mean": _finite_mean("effort"),
             "ss_bound_holds_rate": _holds_rate("ss_bound_holds"),
             "ss_bound_corrected_holds_rate": _holds_rate("ss_bound_corrected_holds"),
             "violation_upper": _violation_upper(design)}
    cells = attach_axes(cell_table(df, confidence=0.95, extra=extra, design=design), df, gcols)
    out = pd.DataFrame({"cell": cells["cell"].to_numpy(dtype=np.int64)})
    for c in gcols:
        out[c[len("grid."):]] = cells[c].to_numpy()
    n = cells["n"].to_numpy()
    viol = cells["n_violated"].to_numpy().astype(np.int64)
    out["n"] = n
    out["violations"] = viol
    out["violation_rate"] = viol / n
    out["violation_rate_ucb95"] = cells["violation_upper"].to_numpy(dtype=float)
    out["nonfinite"] = cells["n_nonfinite"].to_numpy().astype(np.int64)
    for col, src in (("worst_margin_min", "margin_worst"), ("eps_ss_median", "eps_ss_median"),
                     ("eps_ss_p95", "eps_ss_p95"), ("effort_mean", "effort_mean"),
                     ("ss_bound_holds_rate", "ss_bound_holds_rate"),
                     ("ss_bound_corrected_holds_rate", "ss_bound_corrected_holds_rate")):
        out[col] = cells[src].to_numpy(dtype=float)
    out["failures"] = cells["k"].to_numpy().astype(np.int64)
    out["failure_rate"] = out["failures"] / n
    out["failure_rate_ucb95"] = cells["upper"].to_numpy(dtype=float)
    out["method"] = cells["method"].to_numpy()
    return out


def grid_dataset(run: str | Path | pd.DataFrame, design: Design | None = None) -> xr.Dataset:
    """:func:`grid_view` as an :class:`xarray.Dataset`: the grid axes (without ``grid.``) are
    its dimensions, each column a variable (``ds.failure_rate.plot()`` draws the K1 × K2 map).

    ``run`` is a run directory (read by :func:`load_results`) or a results table.  Without
    grid axes the one dimension is ``cell``.
    """
    df = run if isinstance(run, pd.DataFrame) else load_results(run)
    view = grid_view(df, design)
    dims = [c[len("grid."):] for c in _grid_columns(df)] or ["cell"]
    return view.set_index(dims).to_xarray()
