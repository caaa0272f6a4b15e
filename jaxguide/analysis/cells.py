"""Per-cell statistics of a results table: the one per-cell aggregation.

One row per grid cell (or per value combination of any columns): how many
engagements failed, with exact intervals, and the distribution of the
metrics.  The report, :func:`jaxguide.api.grid_view` and the notebooks all
aggregate with :func:`cell_table`.

* **Failure** of an engagement: :func:`jaxguide.model.metrics.failed`, i.e.
  the range error left the safe set (``violated``) *or* the state became
  non-finite (``nonfinite``; safety unknown, counted as a failure —
  conservative).  The count of each is kept separately.
* **Recommendation**: the Pareto set of cells over :data:`OBJECTIVES`
  (:func:`recommend`), ranked by :func:`rank_recommended`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

import numpy as np
import pandas as pd

from jaxguide.analysis import stats
from jaxguide.model.metrics import failed

FAILURE_NOTE = ("failure = violated (ε left (−a, b)) or non-finite (state became NaN/Inf; "
                "counted as a failure)")
OBJECTIVES = {"upper": "min", "margin_worst": "max", "effort_median": "min", "t_conv_p90": "min"}
OBJECTIVE_LABELS = {
    "upper": "violation probability, one-sided 95 % upper bound (↓)",
    "margin_worst": "worst margin min(b − ε, ε + a) over the cell (m, ↑)",
    "effort_median": "median effort ∫J dt (↓)",
    "t_conv_p90": "90th-percentile convergence time (s; ∞ if > 10 % never settle; ↓)",
}


def axis_name(col: str) -> str:
    """A grid axis's name from its results column (``grid.K1`` → ``K1``)."""
    return col[len("grid."):] if str(col).startswith("grid.") else str(col)


def nonfinite_mask(df: pd.DataFrame) -> pd.Series:
    """True where an engagement's state became non-finite (False if the table has no flag)."""
    if "nonfinite" not in df:
        return pd.Series(False, index=df.index)
    return df["nonfinite"].astype(bool)


def status_counts(df: pd.DataFrame) -> tuple[int, int]:
    """(violated, non-finite) counts; a non-finite engagement is not counted as violated,
    so the two add up to the failures of :func:`jaxguide.model.metrics.failed`."""
    nf = nonfinite_mask(df)
    v = df["violated"].astype(bool) if "violated" in df else pd.Series(False, index=df.index)
    return int((v & ~nf).sum()), int(nf.sum())


def _bool_col(df, name) -> pd.Series:
    if name not in df:
        return pd.Series(np.nan, index=df.index)
    return df[name].astype("float")


def _q(x: pd.Series, q: float) -> float:
    v = pd.to_numeric(x, errors="coerce").to_numpy(dtype=float)
    v = v[np.isfinite(v)]
    return float(np.quantile(v, q)) if v.size else math.nan


def _fraction_holds(sub: pd.DataFrame, clean: pd.DataFrame) -> dict:
    """Fractions of the steady-state checks: the bounds among finite engagements where
    they are defined, the K2 condition among all."""
    out = {}
    for col, bcol, key in (("ss_bound_holds", "ss_bound_printed", "ss_printed_holds"),
                           ("ss_bound_corrected_holds", "ss_bound_corrected", "ss_corrected_holds"),
                           ("k2_condition_met", None, "k2_met")):
        base = sub if bcol is None else clean
        if bcol is not None and bcol in base:
            base = base[pd.to_numeric(base[bcol], errors="coerce").notna()]
        v = _bool_col(base, col)
        out[key] = float(v.mean()) if v.notna().any() else math.nan
    return out


def _convergence(sub: pd.DataFrame) -> dict:
    if "t_conv" not in sub:
        return {}
    t = pd.to_numeric(sub["t_conv"], errors="coerce").dropna().to_numpy(float)
    # inverted_cdf picks a sample (∞ allowed) instead of interpolating (∞ − ∞ = NaN)
    return dict(t_conv_n=int(t.size),
                t_conv_settled=float(np.isfinite(t).mean()) if t.size else math.nan,
                t_conv_median=float(np.quantile(t, 0.5, method="inverted_cdf")) if t.size else math.nan,
                t_conv_p90=float(np.quantile(t, 0.9, method="inverted_cdf")) if t.size else math.nan)


def aggregate(sub: pd.DataFrame, confidence: float = stats.DEFAULT_CONFIDENCE) -> dict:
    """The statistics of one group of engagements (one row of :func:`cell_table`)."""
    n, k = len(sub), int(failed(sub).sum())
    ps = stats.proportion_summary(k, n, confidence)
    nonf = nonfinite_mask(sub)
    clean = sub[~nonf] if "nonfinite" in sub else sub
    nv, nf = status_counts(sub)
    out = dict(n=n, k=k, n_violated=nv, n_nonfinite=nf,
               p_hat=ps["p_hat"], ci_lo=ps["ci_lo"], ci_hi=ps["ci_hi"], upper=ps["upper"],
               rule_of_three=ps["rule_of_three"],
               margin_worst=(-math.inf if nonf.any() else _q(sub["margin_min"], 0.0))
               if "margin_min" in sub else math.nan,
               margin_median=_q(sub["margin_min"], 0.5) if "margin_min" in sub else math.nan,
               eps_ss_median=_q(clean["eps_ss"], 0.5) if "eps_ss" in sub else math.nan,
               eps_ss_p95=_q(clean["eps_ss"], 0.95) if "eps_ss" in sub else math.nan,
               effort_median=_q(clean["effort"], 0.5) if "effort" in sub else math.nan,
               effort_p95=_q(clean["effort"], 0.95) if "effort" in sub else math.nan)
    for col, key in (("ss_bound_printed", "ss_bound_printed_med"),
                     ("ss_bound_corrected", "ss_bound_corrected_med")):
        out[key] = _q(sub[col], 0.5) if col in sub else math.nan
    out.update(_fraction_holds(sub, clean))
    out.update(_convergence(sub))
    return out


def cell_table(df: pd.DataFrame, by: list[str] | None = None,
               confidence: float = stats.DEFAULT_CONFIDENCE,
               extra: Mapping[str, Callable[[pd.DataFrame], float]] | None = None) -> pd.DataFrame:
    """Per-cell statistics (one row per value combination of ``by``; default the ``cell`` column).

    Columns: the ``by`` columns (and ``cell``), ``n, k`` (failures,
    :func:`jaxguide.model.metrics.failed`), ``n_violated, n_nonfinite``
    (adding up to ``k``), ``p_hat, ci_lo, ci_hi`` (two-sided exact),
    ``upper`` (one-sided exact), ``rule_of_three`` (k = 0 only),
    ``margin_worst`` (−∞ if the cell has a non-finite engagement),
    ``margin_median``, ``eps_ss_median, eps_ss_p95``, ``effort_median,
    effort_p95`` (over finite engagements), ``ss_bound_printed_med, ss_bound_corrected_med``,
    ``ss_printed_holds, ss_corrected_holds`` (fractions among finite
    engagements where the bound is defined), ``k2_met`` (fraction), and
    ``t_conv_n, t_conv_settled`` (fraction), ``t_conv_median, t_conv_p90``
    (∞ counts as never settled) when ``t_conv`` is present (NaN rows: not
    re-simulated).  Passing a subset of the grid axes as ``by`` gives the marginal
    over the others.  ``extra`` maps further column names to reductions of a
    cell's rows (e.g. a mean the caller needs).
    """
    keys = list(by) if by else (["cell"] if "cell" in df else [])

    def stats_of(sub):
        row = aggregate(sub, confidence)
        row.update({name: fn(sub) for name, fn in (extra or {}).items()})
        return row

    if not keys:
        return pd.DataFrame([dict(cell=0, **stats_of(df))])
    rows = []
    for key, sub in df.groupby(keys, sort=True, dropna=False):
        key = key if isinstance(key, tuple) else (key,)
        row = dict(zip(keys, key))
        if "cell" not in row and "cell" in sub:
            cells = sub["cell"].unique()
            row["cell"] = cells[0] if len(cells) == 1 else f"{len(cells)} cells"
        row.update(stats_of(sub))
        rows.append(row)
    return pd.DataFrame(rows)


def attach_axes(cells: pd.DataFrame, df: pd.DataFrame, axes: list[str]) -> pd.DataFrame:
    """Add the grid-axis values of each cell to a ``cell``-keyed table."""
    if not axes or "cell" not in df:
        return cells
    vals = df.groupby("cell")[axes].first().reset_index()
    return cells.drop(columns=[a for a in axes if a in cells]).merge(vals, on="cell", how="left")


def worst_engagements(df: pd.DataFrame, n: int) -> pd.DataFrame:
    """The n engagements with the smallest ``margin_min`` (non-finite ones first)."""
    if n <= 0 or not len(df):
        return df.iloc[:0]
    key = pd.to_numeric(df["margin_min"], errors="coerce").fillna(-np.inf)
    if "nonfinite" in df:
        key = key.where(~df["nonfinite"].astype(bool), -np.inf)
    order = np.argsort(key.to_numpy(), kind="stable")[:n]
    return df.iloc[order]


def recommend(cells: pd.DataFrame, objectives: dict[str, str] | None = None) -> np.ndarray:
    """Pareto mask of grid cells over ``objectives`` (default :data:`OBJECTIVES`,
    those present; columns entirely NaN are left out)."""
    obj = dict(objectives or OBJECTIVES)
    obj = {c: d for c, d in obj.items() if c in cells and cells[c].notna().any()}
    if not obj or not len(cells):
        return np.zeros(len(cells), bool)
    return stats.pareto_mask(cells, obj)


def rank_recommended(cells: pd.DataFrame, mask) -> pd.DataFrame:
    """Pareto cells ordered: upper bound ↑, convergence time (p90) ↑, worst margin ↓, effort ↑."""
    sub = cells[np.asarray(mask, bool)].copy()
    keys, asc = [], []
    for c, a in (("upper", True), ("t_conv_p90", True), ("margin_worst", False),
                 ("effort_median", True)):
        if c in sub:
            keys.append(c)
            asc.append(a)
    return sub.sort_values(keys, ascending=asc, na_position="last") if keys else sub


def ranked_recommendation(cells: pd.DataFrame, mask=None) -> tuple[pd.DataFrame, str]:
    """The ranked Pareto cells with a ``recommended`` column, and the rule used.

    Recommended: the Pareto cells without any observed failure (k = 0), else
    those with the smallest upper bound.
    """
    mask = recommend(cells) if mask is None else mask
    ranked = rank_recommended(cells, mask)
    safe = ranked["k"] == 0
    if safe.any():
        rule = "Pareto cells with no failure observed (k = 0)"
        ranked["recommended"] = safe.to_numpy()
    else:
        best = ranked["upper"].min()
        rule = "no cell is failure-free: the Pareto cells with the smallest upper bound"
        ranked["recommended"] = (ranked["upper"] == best).to_numpy()
    return ranked, rule
