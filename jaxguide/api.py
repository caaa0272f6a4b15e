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

from jaxguide.study import studies

from jaxguide.study import sweep
from jaxguide.study.sweep import load_results, rerun, summarize  # noqa: F401  (re-exported)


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
        progress: callback receiving a :class:`jaxguide.study.sweep.Progress` per chunk.
        devices: devices to split each chunk over (default: all local devices;
            an int n: the first n).
        scheduler: a Dask distributed scheduler address (``tcp://HOST:PORT``) or
            ``distributed.Client``: run the chunks on its workers (README,
            "Running on a cluster"); same files and results as a local run.

    Raises:
        jaxguide.sim.validation.InputError: an invalid study (naming the key).
    """
    st = studies.load_study(study, samples=samples)
    plan = studies.expand(st)
    return sweep.run_plan(plan, out=out, chunk=chunk, resume=resume, progress=progress,
                          devices=devices, scheduler=scheduler)


def _grid_columns(df: pd.DataFrame) -> list[str]:
    cols = df.attrs.get("grid_columns")
    if cols is None:
        cols = [c for c in df.columns if c.startswith("grid.")]
    return [c for c in cols if c in df.columns]


def grid_view(df: pd.DataFrame) -> pd.DataFrame:
    """One row per grid cell of a results table.

    Columns: ``cell``, the grid values (named without the ``grid.`` prefix),
    ``n``, ``violations``, ``violation_rate``, ``violation_rate_ucb95``
    (exact one-sided 95 % Clopper–Pearson upper bound), ``nonfinite``,
    ``worst_margin_min`` (over finite engagements; −inf when the cell has a
    non-finite one, which is a failure whose margin is unknown),
    ``eps_ss_median``, ``eps_ss_p95``, ``effort_mean`` (finite engagements),
    ``ss_bound_holds_rate``, ``ss_bound_corrected_holds_rate``.
    """
    from jaxguide.analysis.stats import upper_bound

    gcols = _grid_columns(df)
    status = df["status"].astype(str)
    work = df.assign(_viol=(status == "violated"), _nonf=(status == "nonfinite"),
                     _margin=df["margin_min"].where(status != "nonfinite"),
                     _eps=df["eps_ss"].where(status != "nonfinite"),
                     _effort=df["effort"].where(status != "nonfinite"))
    g = work.groupby("cell", sort=True)
    out = pd.DataFrame({"cell": np.asarray(list(g.groups.keys()), dtype=np.int64)})
    if gcols:
        first = g[gcols].first().reset_index(drop=True)
        first.columns = [c[len("grid."):] for c in gcols]
        out = pd.concat([out, first], axis=1)
    n = g.size().to_numpy()
    k = g["_viol"].sum().to_numpy().astype(np.int64)
    out["n"] = n
    out["violations"] = k
    out["violation_rate"] = k / n
    out["violation_rate_ucb95"] = upper_bound(k, n, 0.95)
    out["nonfinite"] = g["_nonf"].sum().to_numpy().astype(np.int64)
    out["worst_margin_min"] = np.where(out["nonfinite"] > 0, -np.inf, g["_margin"].min().to_numpy())
    out["eps_ss_median"] = g["_eps"].median().to_numpy()
    out["eps_ss_p95"] = g["_eps"].quantile(0.95).to_numpy()
    out["effort_mean"] = g["_effort"].mean().to_numpy()
    out["ss_bound_holds_rate"] = g["ss_bound_holds"].mean().to_numpy()
    out["ss_bound_corrected_holds_rate"] = g["ss_bound_corrected_holds"].mean().to_numpy()
    return out
