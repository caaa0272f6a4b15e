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

from jaxguide.analysis.cells import attach_axes, cell_table
from jaxguide.analysis.rerun import rerun_sweep_engagement as rerun  # noqa: F401  (re-exported)
from jaxguide.analysis.stats import upper_bound
from jaxguide.study.parse import load_study
from jaxguide.study.rundir import load_results  # noqa: F401  (re-exported)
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
    return run_plan(plan, out=out, chunk=chunk, resume=resume, progress=progress,
                    devices=devices, scheduler=scheduler)


def _grid_columns(df: pd.DataFrame) -> list[str]:
    cols = df.attrs.get("grid_columns")
    if cols is None:
        cols = [c for c in df.columns if c.startswith("grid.")]
    return [c for c in cols if c in df.columns]


def _finite_mean(col: str):
    """Mean of ``col`` over a cell's engagements whose state stayed finite."""
    return lambda sub: float(sub.loc[~sub["nonfinite"].astype(bool), col].mean())


def grid_view(df: pd.DataFrame) -> pd.DataFrame:
    """One row per grid cell of a results table (:func:`jaxguide.analysis.cells.cell_table`).

    Columns: ``cell``, the grid values (named without the ``grid.`` prefix),
    ``n``, ``violations`` (engagements that left the safe set),
    ``violation_rate``, ``violation_rate_ucb95`` (its exact one-sided 95 %
    Clopper–Pearson upper bound), ``nonfinite``, ``failures`` and
    ``failure_rate`` (violated or non-finite, :func:`jaxguide.model.metrics.failed`:
    what the report counts), ``worst_margin_min`` (over finite engagements;
    −inf when the cell has a non-finite one, which is a failure whose margin is
    unknown), ``eps_ss_median``, ``eps_ss_p95``, ``effort_mean`` (finite
    engagements), ``ss_bound_holds_rate``, ``ss_bound_corrected_holds_rate``
    (over all engagements; a non-finite one does not hold).
    """
    gcols = _grid_columns(df)
    extra = {"effort_mean": _finite_mean("effort"),
             "ss_bound_holds_rate": lambda sub: float(sub["ss_bound_holds"].mean()),
             "ss_bound_corrected_holds_rate": lambda sub: float(sub["ss_bound_corrected_holds"].mean())}
    cells = attach_axes(cell_table(df, confidence=0.95, extra=extra), df, gcols)
    out = pd.DataFrame({"cell": cells["cell"].to_numpy(dtype=np.int64)})
    for c in gcols:
        out[c[len("grid."):]] = cells[c].to_numpy()
    n = cells["n"].to_numpy()
    viol = cells["n_violated"].to_numpy().astype(np.int64)
    out["n"] = n
    out["violations"] = viol
    out["violation_rate"] = viol / n
    out["violation_rate_ucb95"] = upper_bound(viol, n, 0.95)
    out["nonfinite"] = cells["n_nonfinite"].to_numpy().astype(np.int64)
    for col, src in (("worst_margin_min", "margin_worst"), ("eps_ss_median", "eps_ss_median"),
                     ("eps_ss_p95", "eps_ss_p95"), ("effort_mean", "effort_mean"),
                     ("ss_bound_holds_rate", "ss_bound_holds_rate"),
                     ("ss_bound_corrected_holds_rate", "ss_bound_corrected_holds_rate")):
        out[col] = cells[src].to_numpy(dtype=float)
    out["failures"] = cells["k"].to_numpy().astype(np.int64)
    out["failure_rate"] = out["failures"] / n
    return out
