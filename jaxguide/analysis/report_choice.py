"""The report's gain recommendation and its hold-out check: the Pareto cells ranked, the
recommended ones (:func:`jaxguide.analysis.cells.ranked_recommendation`), what the hold-out
changes (:func:`holdout_decides`: a cell that fails it is not recommended) and the next
command when the bound misses the target (:func:`with_next_step`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd

from jaxguide.analysis import resimulate as rs
from jaxguide.analysis.cells import (IID, Design, aggregate, axis_name, ranked_recommendation,
                                     recommend, used_objectives, with_holdout)
from jaxguide.study.rundir import Run

RECOMMEND_COLUMNS = ("recommended", "cell", "n", "k", "upper", "holdout n", "holdout k",
                     "t_conv_tol", "margin_tol", "effort_tol", "margin_worst", "effort_median",
                     "t_conv_settled", "t_conv_median", "t_conv_p90")
HOLDOUT_COLUMNS = ("n", "k", "n_nonfinite", "method", "p_hat", "ci_lo", "ci_hi", "upper",
                   "margin_worst")


def with_axes(df: pd.DataFrame, columns, axes) -> pd.DataFrame:
    """The ``columns`` of ``df`` (those it has), with the grid ``axes`` right after ``cell``."""
    at = columns.index("cell") + 1
    return df[[c for c in (*columns[:at], *axes, *columns[at:]) if c in df]]


@dataclasses.dataclass
class Recommendation:
    mask: np.ndarray            # Pareto mask over the cell table's rows
    used: dict[str, str]        # the objectives ranked on (column → min/max)
    ranked: pd.DataFrame        # the Pareto cells, ranked, with a 'recommended' column
    rule: str
    table: pd.DataFrame         # the columns shown
    axes: list[str]             # the grid axes (the gains of a cell)
    holdout_note: str = ""      # what the hold-out changed, or why a recommended cell has none
    bound: float = math.nan     # the top recommended cell's upper bound (hold-out's if run)
    next_command: str | None = None     # `jaxguide certify …` when the bound misses target_p

    @property
    def recommended_cells(self) -> list:
        return self.ranked.loc[self.ranked["recommended"], "cell"].tolist()

    def gains(self, cell) -> dict:
        """The grid-axis values (``K1`` → 0.006, …) of a ranked cell."""
        row = self.ranked.loc[self.ranked["cell"] == cell].iloc[0]
        return {axis_name(a): float(row[a]) for a in self.axes if a in row}

    def as_dict(self) -> dict:
        return dict(objectives=dict(self.used),
                    pareto_cells=self.ranked["cell"].tolist(),
                    recommended_cells=self.recommended_cells,
                    recommended_gains=[dict(cell=c, **self.gains(c))
                                       for c in self.recommended_cells],
                    rule=self.rule, holdout_note=self.holdout_note, bound=self.bound,
                    next_command=self.next_command, table=self.table,
                    selection_note="chosen on the same samples")


@dataclasses.dataclass
class Holdout:
    seed: int
    samples: int
    table: pd.DataFrame

    def as_dict(self) -> dict:
        return dict(vars(self))


# ====================================================================== recommendation

def compute_recommendation(run: Run, cells: pd.DataFrame) -> Recommendation:
    """The Pareto set over the objectives present, ranked, with the recommended cells."""
    mask = recommend(cells)
    used = used_objectives(cells)
    ranked, rule = ranked_recommendation(cells, mask)
    return Recommendation(mask, used, ranked, rule, with_axes(ranked, RECOMMEND_COLUMNS, run.axes),
                          list(run.axes))


def holdout_decides(rec: Recommendation, hold, n_asked: int) -> Recommendation:
    """``rec`` after the hold-out ``hold`` (:class:`Holdout`, :class:`Failed` or None): a cell
    that failed its hold-out is recommended no more; ``holdout_note`` says which, and how many
    recommended cells had no hold-out (``n_asked``: how many the hold-out was asked to run)."""
    before = rec.recommended_cells
    table = hold.table if isinstance(hold, Holdout) else None
    ranked = with_holdout(rec.ranked, table)
    dropped = [c for c in before if c not in set(ranked.loc[ranked["recommended"], "cell"])]
    notes = []
    if dropped:
        notes.append(f"{len(dropped)} cell(s) failed their hold-out and are not recommended: "
                     + "; ".join(_gains_text(rec, c) for c in dropped))
    checked = 0 if table is None else len(table)
    if before and isinstance(hold, Holdout) and checked < len(before):
        notes.append(f"{len(before) - checked} of the {len(before)} recommended cells had no "
                     f"hold-out (--holdout-cells {n_asked}): they rest on the selection run alone")
    rule = rec.rule
    if before and not ranked["recommended"].any():
        rule = "no recommendation: every recommended cell failed its hold-out"
    return dataclasses.replace(rec, ranked=ranked, rule=rule, holdout_note="; ".join(notes),
                               table=with_axes(ranked, RECOMMEND_COLUMNS, list(rec.axes)))


def with_next_step(run: Run, rec: Recommendation, target_p: float) -> Recommendation:
    """``rec`` with the top recommended cell's ``bound`` (the hold-out's upper bound where it ran,
    else the selection run's) and, when that bound does not reach ``target_p``, the
    ``jaxguide certify`` command that would decide it."""
    top = rec.recommended_cells[:1]
    if not top:
        return rec
    row = rec.ranked.loc[rec.ranked["cell"] == top[0]].iloc[0]
    bound = float(row["upper"])
    if pd.notna(row.get("holdout upper", math.nan)):
        bound = float(row["holdout upper"])
    cmd = None
    if not bound < target_p:
        cmd = (f"jaxguide certify {run.dir / 'study.toml'} --cell {int(top[0])} "
               f"--target-p {target_p:g} --out {run.dir / f'certify_cell{int(top[0])}'}")
    return dataclasses.replace(rec, bound=bound, next_command=cmd)


def _gains_text(rec: Recommendation, cell) -> str:
    """``K1 = 0.006, K2 = 40 (cell 23)``."""
    g = ", ".join(f"{k} = {v:g}" for k, v in rec.gains(cell).items())
    return f"{g} (cell {cell})" if g else f"cell {cell}"


# ====================================================================== hold-out

def compute_holdout(run: Run, o: ReportOptions, recommended_cells: list, say,
                    run_cells: pd.DataFrame, design: Design = IID) -> Holdout:
    """``o.holdout`` fresh samples (seed: :func:`jaxguide.analysis.resimulate.holdout_seed` of the
    run's unless ``o.holdout_seed``) of the top ``o.holdout_cells`` recommended cells (None: all),
    with exact intervals beside the selection run's bound."""
    cells, n = recommended_cells[:o.holdout_cells], o.holdout
    seed = o.holdout_seed if o.holdout_seed is not None else rs.holdout_seed(rs.run_seed(run))
    say(f"report: hold-out, {n} fresh samples (seed {seed}) for {len(cells)} recommended cell(s)")
    values = [run.df.loc[run.df["cell"] == cell, run.axes].iloc[0].to_dict() if run.axes else {}
              for cell in cells]
    rows = []
    runs = rs.holdout_runs(run, values, n, seed, progress=getattr(say, "update", None))
    for cell, vals, res in zip(cells, values, runs):
        a = aggregate(res, o.confidence, design)
        same = run_cells.loc[run_cells["cell"] == cell, "upper"]
        rows.append(dict(cell=cell, **vals, **{c: a[c] for c in HOLDOUT_COLUMNS},
                         **{"upper (selection run)": float(same.iloc[0]) if len(same) else math.nan}))
    return Holdout(seed, n, pd.DataFrame(rows))
