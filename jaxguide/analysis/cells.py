"""Per-cell statistics of a results table: the one per-cell aggregation, used by the report,
:func:`jaxguide.api.grid_view` and the notebooks.  **Failure** of an engagement
(:func:`jaxguide.model.metrics.failed`): the range error left the safe set (``violated``) *or*
the state became non-finite (``nonfinite``; safety unknown, counted as a failure —
conservative), each counted apart; its interval is the one valid for the sampling :class:`Design`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping

import numpy as np
import pandas as pd

from jaxguide.analysis import stats, tolerance
from jaxguide.analysis.intervals import SAMPLERS, failure_interval
from jaxguide.model import metrics
from jaxguide.model.metrics import failed
from jaxguide.sim.validation import InputError
from jaxguide.study.designs import DESIGNS

FAILURE_NOTE = ("failure = violated (ε left (−a, b)) or non-finite (state became NaN/Inf; "
                "counted as a failure)")
#: The steady-state bounds: (column saying whether it holds, column of its value, label).
SS_BOUNDS = (("ss_bound_holds", "ss_bound_printed", "printed"),
             ("ss_bound_corrected_holds", "ss_bound_corrected", "corrected"))
#: The recommendation's objectives: the failure bound and the tolerance bounds of the
#: continuous metrics (:mod:`jaxguide.analysis.tolerance`) ...
OBJECTIVES = {"upper": "min", "margin_tol": "max", "effort_tol": "min", "t_conv_tol": "min"}
#: ... or, where a bound is undefined in every cell (too few samples, a non-i.i.d. design),
#: the point estimate it stands for.
POINT_OBJECTIVES = {"margin_tol": ("margin_worst", "max"), "effort_tol": ("effort_median", "min"),
                    "t_conv_tol": ("t_conv_p90", "min")}


@dataclasses.dataclass(frozen=True)
class Design:
    """How a run drew its samples: ``sampler`` (random / lhs / sobol, or a sensitivity design)
    and ``replicates`` R, the independent randomizations of the design per cell."""

    sampler: str = "random"
    replicates: int = 1

    @classmethod
    def of(cls, study: Mapping | None, meta: Mapping | None = None) -> "Design":
        """The design of a run from its study dict (``study.toml``), else ``meta.json``."""
        study, meta = study or {}, meta or {}
        sampler = study.get("sampler", meta.get("sampler", "random"))
        R = study.get("replicates", meta.get("replicates", 1))
        if (sampler not in SAMPLERS + DESIGNS or isinstance(R, bool) or not isinstance(R, int)
                or R < 1):
            raise InputError(f"study.toml: sampler = {sampler!r}, replicates = {R!r} is not a "
                             f"sampling design; allowed: sampler in {', '.join(SAMPLERS + DESIGNS)}"
                             ", replicates an integer >= 1")
        return cls(sampler, R)

    def replicate_ids(self, sub: pd.DataFrame) -> np.ndarray | None:
        """Replicate of each row: R consecutive blocks of the ``sample`` index (as the study
        draws them); None where the design is i.i.d. (random, or a sensitivity design) or the rows
        do not say (no ``sample`` column, or R does not divide the samples): the interval is then
        the one :func:`jaxguide.analysis.intervals.failure_interval` gives without replicates."""
        if self.sampler == "random" or self.sampler in DESIGNS or "sample" not in sub:
            return None
        s = sub["sample"].to_numpy(dtype=np.int64)
        per_cell = int(s.max()) + 1 if s.size else 0
        if per_cell % self.replicates:
            return None
        return s * self.replicates // max(per_cell, 1)


IID = Design()


def axis_name(col: str) -> str:
    """A grid axis's name from its results column (``grid.K1`` → ``K1``)."""
    return str(col).removeprefix("grid.")


def nonfinite_mask(df: pd.DataFrame) -> pd.Series:
    """True where an engagement's state became non-finite (False if the table has no flag)."""
    return df["nonfinite"].astype(bool) if "nonfinite" in df else pd.Series(False, index=df.index)


def ss_evaluated(df: pd.DataFrame) -> pd.Series:
    """:func:`jaxguide.model.metrics.ss_evaluated` of a table, as a Series (a table without
    a ``nonfinite`` flag counts as finite)."""
    return pd.Series(metrics.ss_evaluated(df.assign(nonfinite=nonfinite_mask(df))),
                     index=df.index)


def status_counts(df: pd.DataFrame) -> tuple[int, int]:
    """(violated, non-finite) counts; a non-finite engagement is not counted as violated,
    so the two add up to the failures of :func:`jaxguide.model.metrics.failed`."""
    nf = nonfinite_mask(df)
    v = df["violated"].astype(bool) if "violated" in df else pd.Series(False, index=df.index)
    return int((v & ~nf).sum()), int(nf.sum())


def _q(sub: pd.DataFrame, col: str, q: float) -> float:
    """The q-quantile of ``sub[col]`` over its finite values (NaN if none, or no such column)."""
    if col not in sub:
        return math.nan
    v = pd.to_numeric(sub[col], errors="coerce").to_numpy(dtype=float)
    v = v[np.isfinite(v)]
    return float(np.quantile(v, q)) if v.size else math.nan


def _mean(sub: pd.DataFrame, col: str) -> float:
    return float(sub[col].astype(float).mean()) if col in sub else math.nan


def _fraction_holds(sub: pd.DataFrame) -> dict:
    """Fractions of the steady-state checks: each bound among the engagements where ε_ss was
    evaluated and the bound is defined, the K2 condition among all; ``ss_not_evaluated``: the
    finite engagements with an empty ε_ss window."""
    evaluated = sub[ss_evaluated(sub)]
    out = {"ss_not_evaluated": int((~nonfinite_mask(sub)).sum() - len(evaluated))}
    for col, bound, label in SS_BOUNDS:
        defined = (evaluated[pd.to_numeric(evaluated[bound], errors="coerce").notna()]
                   if bound in evaluated else evaluated)
        out[f"ss_{label}_holds"] = _mean(defined, col)
    out["k2_met"] = _mean(sub, "k2_condition_met")
    return out


def _convergence(sub: pd.DataFrame) -> dict:
    if "t_conv" not in sub:
        return {}
    t = pd.to_numeric(sub["t_conv"], errors="coerce").dropna().to_numpy(float)
    if not t.size:
        return dict(t_conv_n=0, t_conv_settled=math.nan, t_conv_median=math.nan,
                    t_conv_p90=math.nan)
    # inverted_cdf picks a sample (∞ allowed) instead of interpolating (∞ − ∞ = NaN)
    med, p90 = np.quantile(t, (0.5, 0.9), method="inverted_cdf")
    return dict(t_conv_n=int(t.size), t_conv_settled=float(np.isfinite(t).mean()),
                t_conv_median=float(med), t_conv_p90=float(p90))


def interval(sub: pd.DataFrame, confidence: float = stats.DEFAULT_CONFIDENCE,
             design: Design = IID) -> dict:
    """The failure-probability interval of a group of engagements, valid for ``design``:
    ``n, k, method, p_hat, ci_lo, ci_hi, upper, certifiable, interval_note`` (why an
    interval is approximate or withheld; '' if exact), ``replicates``, ``rule_of_three``
    (3/n, i.i.d. and k = 0 only, else NaN)."""
    iv = failure_interval(failed(sub), design.sampler, design.replicate_ids(sub), confidence)
    none_failed = iv["k"] == 0 and iv["n"] and iv["certifiable"]
    return dict({c: iv[c] for c in ("n", "k", "method", "p_hat", "ci_lo", "ci_hi", "upper", "certifiable")},
                interval_note=iv["reason"], replicates=iv["replicates"],
                rule_of_three=stats.rule_of_three(iv["n"]) if none_failed else math.nan)


def aggregate(sub: pd.DataFrame, confidence: float = stats.DEFAULT_CONFIDENCE,
              design: Design = IID) -> dict:
    """The statistics of one group of engagements (one row of :func:`cell_table`): those of
    :func:`interval`; ``n_violated, n_nonfinite`` (adding up to ``k``); ``margin_worst`` (−∞ if
    an engagement is non-finite), ``margin_median``; ``eps_ss`` and ``effort`` medians and 95th
    percentiles over the finite engagements; the bounds' medians; ``ss_printed_holds,
    ss_corrected_holds`` (fractions among finite engagements where the bound is defined and ε_ss
    was evaluated), ``ss_not_evaluated`` (finite engagements whose ε_ss window was empty: neither
    holding nor failing), ``k2_met``; with a ``t_conv`` column (NaN: not re-simulated)
    ``t_conv_n, t_conv_settled, t_conv_median, t_conv_p90`` (∞: never settled)."""
    nonf = nonfinite_mask(sub)
    clean = sub[~nonf]
    nv, nf = status_counts(sub)
    return dict(interval(sub, confidence, design), n_violated=nv, n_nonfinite=nf,
                margin_worst=-math.inf if nonf.any() and "margin_min" in sub
                else _q(sub, "margin_min", 0.0),
                margin_median=_q(sub, "margin_min", 0.5),
                eps_ss_median=_q(clean, "eps_ss", 0.5), eps_ss_p95=_q(clean, "eps_ss", 0.95),
                effort_median=_q(clean, "effort", 0.5), effort_p95=_q(clean, "effort", 0.95),
                ss_bound_printed_med=_q(sub, "ss_bound_printed", 0.5),
                ss_bound_corrected_med=_q(sub, "ss_bound_corrected", 0.5),
                **_fraction_holds(sub), **_convergence(sub),
                **tolerance.cell_bounds(sub, nonf, confidence, design.sampler))


def cell_table(df: pd.DataFrame, by: list[str] | None = None,
               confidence: float = stats.DEFAULT_CONFIDENCE,
               extra: Mapping[str, Callable[[pd.DataFrame], float]] | None = None,
               design: Design = IID) -> pd.DataFrame:
    """Per-cell statistics: one :func:`aggregate` row per value combination of ``by`` (default
    the ``cell`` column; a subset of the grid axes gives the marginal over the others), and
    ``extra``: further columns, each a reduction of a group's rows.  A group of several cells
    (a marginal) has ``cell`` = "N cells"."""
    keys = list(by) if by else (["cell"] if "cell" in df else [])

    def stats_of(sub) -> dict:
        return dict(aggregate(sub, confidence, design), **{k: fn(sub) for k, fn in (extra or {}).items()})

    if not keys:
        return pd.DataFrame([dict(cell=0, **stats_of(df))])
    rows = []
    for key, sub in df.groupby(keys, sort=True, dropna=False):   # key: a tuple (a list of keys)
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
    """The n worst engagements by ``margin_min`` among those whose state stayed finite
    (:func:`jaxguide.model.metrics.worst_order`: the worst violations first); the non-finite
    ones are :func:`nonfinite_engagements`."""
    if n <= 0 or not len(df):
        return df.iloc[:0]
    return df.iloc[metrics.worst_order(df)[:n]]


def nonfinite_engagements(df: pd.DataFrame, n: int) -> pd.DataFrame:
    """The first n engagements (by id) whose state became non-finite (numerical failures)."""
    if n <= 0 or not len(df):
        return df.iloc[:0]
    return df.iloc[metrics.nonfinite_positions(df)[:n]]


def used_objectives(cells: pd.DataFrame) -> dict[str, str]:
    """The :data:`OBJECTIVES` a cell table can rank on (column → min/max): each bound, or its
    :data:`POINT_OBJECTIVES` where the bound is NaN in every cell; columns all NaN left out."""
    out = {}
    for col, d in OBJECTIVES.items():
        if col not in cells or cells[col].isna().all():
            col, d = POINT_OBJECTIVES.get(col, (col, d))
        if col in cells and cells[col].notna().any():
            out[col] = d
    return out


def recommend(cells: pd.DataFrame, objectives: dict[str, str] | None = None) -> np.ndarray:
    """Pareto mask of grid cells over ``objectives`` (default :func:`used_objectives`;
    columns entirely NaN are left out)."""
    obj = {c: d for c, d in (objectives or used_objectives(cells)).items()
           if c in cells and cells[c].notna().any()}
    if not obj or not len(cells):
        return np.zeros(len(cells), bool)
    return stats.pareto_mask(cells, obj)


# each bound, then (ties, or the bound undefined) the point estimate it stands for
_RANKING = (("upper", True), ("t_conv_tol", True), ("t_conv_p90", True), ("margin_tol", False),
            ("margin_worst", False), ("effort_tol", True), ("effort_median", True))


def settles(cells: pd.DataFrame) -> pd.Series:
    """Whether each cell settles: its 90th-percentile convergence time is finite (True where
    the convergence time was not computed: NaN, nothing to decide on)."""
    if "t_conv_p90" not in cells:
        return pd.Series(True, index=cells.index)
    t = pd.to_numeric(cells["t_conv_p90"], errors="coerce")
    return t.isna() | np.isfinite(t)


RECOMMEND_RULE = ("Pareto cells with no failure observed (k = 0) whose 90th-percentile "
                  "convergence time is finite")


def ranked_recommendation(cells: pd.DataFrame, mask=None) -> tuple[pd.DataFrame, str]:
    """The Pareto cells (``mask``, default :func:`recommend`) ranked (upper bound ↑, convergence
    time ↑, margin ↓, effort ↑: each by its tolerance bound, then its point estimate) with a
    ``recommended`` column, and the rule used.

    Recommended: the Pareto cells without any observed failure (k = 0) that settle
    (:func:`settles`: a cell whose p90 convergence time is ∞ leaves more than 10 % of its
    engagements unsettled).  If none qualifies, none is recommended; the rule says why and
    names the least bad Pareto cell, which stays first in the ranking.
    """
    ranked = cells[np.asarray(recommend(cells) if mask is None else mask, bool)].copy()
    order = {c: ascending for c, ascending in _RANKING if c in ranked}
    if order:
        ranked = ranked.sort_values(list(order), ascending=list(order.values()), na_position="last")
    safe = (ranked["k"] == 0) & settles(ranked)
    ranked["recommended"] = safe.to_numpy()
    if safe.any():
        return ranked, RECOMMEND_RULE
    if not len(ranked):
        return ranked, "no recommendation: no cell to rank"
    if (ranked["k"] == 0).any():
        which = "every failure-free Pareto cell leaves more than 10 % of its engagements unsettled"
    elif (cells["k"] == 0).any():
        which = ("every Pareto cell (the failure-free ones are dominated) has at least one "
                 "failure (k > 0)")
    else:
        which = "every cell has at least one failure (k > 0)"
    rule = (f"no recommendation: {which}, so none is safe to recommend; least bad: cell "
            f"{ranked['cell'].iloc[0]} (ranked first)")
    return ranked, rule


def with_holdout(ranked: pd.DataFrame, holdout: pd.DataFrame | None) -> pd.DataFrame:
    """``ranked`` (:func:`ranked_recommendation`) after the hold-out: a recommended cell with a
    failure in its hold-out (``holdout``: a ``cell`` and a ``k`` column) is not recommended any
    more; ``holdout n`` / ``holdout k`` / ``holdout upper`` give the hold-out's numbers (NaN:
    no hold-out)."""
    out = ranked.copy()
    for col in ("n", "k", "upper"):
        out[f"holdout {col}"] = math.nan
    if holdout is not None and len(holdout):
        by_cell = holdout.set_index("cell")
        known = out["cell"].isin(by_cell.index)
        for col in ("n", "k", "upper"):
            out.loc[known, f"holdout {col}"] = by_cell.loc[out.loc[known, "cell"], col].to_numpy(float)
    out["recommended"] = out["recommended"].astype(bool) & ~(out["holdout k"] > 0)
    return out
