"""The report's requirement table: per STL requirement of the study (jaxguide.stl), the
failure rate with its interval by the design's method, and the worst engagement by
robustness with the command that re-runs it."""

from __future__ import annotations

import pandas as pd

from jaxguide.analysis import resimulate as rs
from jaxguide.analysis.cells import Design
from jaxguide.analysis.intervals import failure_interval
from jaxguide.stl import verdicts
from jaxguide.stl.formula import DEFAULT


def table(run, df: pd.DataFrame, confidence: float, design: Design) -> pd.DataFrame | None:
    """One row per requirement; None when the study states none of its own."""
    if not verdicts.stated(df):
        return None
    formulas = {DEFAULT[0]: DEFAULT[1],
                **{t.get("name"): t.get("formula") for t in (run.study or {}).get("requirement", [])}}
    rows = []
    for r in verdicts.table(df):
        iv = failure_interval(~df[f"satisfied.{r['name']}"].to_numpy(bool), design.sampler,
                              design.replicate_ids(df), confidence)
        rows.append(dict(requirement=r["name"], formula=formulas.get(r["name"], ""), n=iv["n"],
                         k=iv["k"], p_hat=iv["p_hat"], ci_lo=iv["ci_lo"], ci_hi=iv["ci_hi"],
                         upper=iv["upper"], method=iv["method"], worst_id=r["worst_id"],
                         worst_robustness=r["worst_robustness"],
                         rerun=rs.rerun_command(run.dir, r["worst_id"])))
    return pd.DataFrame(rows)


def section(doc, tbl: pd.DataFrame | None, pct: str, fmt: dict) -> None:
    """The "Requirements" section (nothing without a table)."""
    if tbl is None:
        return
    doc.h(2, "Requirements")
    doc.p(f"Each requirement is an STL formula evaluated at t = 0 on every engagement (its "
          f"robustness streamed in the sweep; > 0: satisfied). k = engagements that do not "
          f"satisfy it (a non-finite run does not), p_hat = k/n, [ci_lo, ci_hi] two-sided {pct} "
          f"and upper one-sided {pct} by `method`; the worst engagement has the lowest "
          "robustness, `rerun` re-runs it bit for bit.")
    doc.table(tbl, fmt=fmt)
