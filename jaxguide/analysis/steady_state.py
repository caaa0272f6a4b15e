"""The steady-state bound verdict of a run: where the paper's printed bound on ε_ss and the
corrected one (:mod:`jaxguide.model.theory`; docs/errata.md, "The steady-state claim") hold,
also among the engagements whose sliding-mode reaching phase ends before the ε_ss window starts.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from jaxguide.analysis.cells import SS_BOUNDS, nonfinite_mask, ss_evaluated
from jaxguide.model.metrics import ss_fractions
from jaxguide.study.rundir import Run


def window_start(run: Run) -> float | None:
    """Start of the ε_ss averaging window, (1 − ss_fraction)·tf, from meta.json or the study."""
    sim = run.study.get("sim") or {}
    tf, frac = run.meta.get("tf", sim.get("tf")), run.meta.get("ss_fraction", sim.get("ss_fraction", 0.2))
    try:
        return (1.0 - float(frac)) * float(tf)
    except (TypeError, ValueError):
        return None


def reaching_time_estimate(df: pd.DataFrame) -> np.ndarray:
    """Estimated length of the sliding-mode reaching phase, |α(ε(0))| / (K2 − sup|Δ|), in s.

    The range law starts far off its sliding surface: z(0) = ṙ(0) − α(ε(0)) with
    α = −(c² − ε²) K1 ε³ (c the active bound), e.g. α ≈ −1.5·10³ m/s for
    K1 = 0.011, ε(0) = 11.5 m, b = 15 m, and ż = −K2 sign(z) + Δ closes it at
    no more than K2 − |Δ| m/s².  Until then ε is not in steady state.  (|ṙ(0)|
    ≤ V_P + V_T is neglected against |α|.)  ∞ where K2 ≤ sup|Δ|.
    """
    need = {"r0", "r_d", "a", "b", "K1", "K2"}
    if not need <= set(df):
        return np.full(len(df), np.nan)
    eps0 = df["r0"].to_numpy(float) - df["r_d"].to_numpy(float)
    c = np.where(eps0 > 0, df["b"].to_numpy(float), df["a"].to_numpy(float))
    alpha0 = np.abs((c * c - eps0 * eps0) * df["K1"].to_numpy(float) * eps0**3)
    delta = df["delta_bound"].to_numpy(float) if "delta_bound" in df else 0.0
    rate = df["K2"].to_numpy(float) - delta
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(rate > 0, alpha0 / np.where(rate > 0, rate, 1.0), np.inf)


def ss_verdict(df: pd.DataFrame, window: float | None = None) -> dict:
    """Where the steady-state bounds hold: among finite engagements where the bound is defined,
    and among those whose estimated reaching phase ends before the averaging window (starting
    at ``window`` s) starts.

    Returns the ``ss_bound`` entry of the report's summary: ``table`` (one row per bound),
    ``printed_fail_cells`` / ``corrected_fail_cells``, the fractions (None when nothing was
    evaluated), ``not_evaluated`` (finite engagements whose ε_ss window was empty,
    ``ss_fraction × n_steps < 1``: neither holding nor failing), the counts of zero / undefined
    bounds, and ``fractions`` (:func:`jaxguide.model.metrics.ss_fractions`: the two bounds on
    one denominator, the summary's sentence).
    """
    finite, evaluated = ~nonfinite_mask(df), ss_evaluated(df)
    not_evaluated = int((finite & ~evaluated).sum())
    settled = (None if window is None      # reaching phase over before the window starts
               else pd.Series(reaching_time_estimate(df) < window, index=df.index))
    table, out = [], {}
    for col, bcol, label in SS_BOUNDS:
        if col not in df:
            out[f"{label}_fail_cells"] = []
            continue
        applicable = evaluated
        if bcol in df:
            applicable = applicable & pd.to_numeric(df[bcol], errors="coerce").notna()
        holds = df.loc[applicable, col].astype(bool)
        frac = float(holds.mean()) if len(holds) else None
        row = {"bound": label, "finite engagements": int(finite.sum()),
               "not evaluated": not_evaluated, "bound defined": int(applicable.sum()),
               "fraction holds": math.nan if frac is None else frac, "fails": int((~holds).sum())}
        if window is not None:
            there = df.loc[applicable & settled, col].astype(bool)
            row["reached before window"] = len(there)
            row["fraction holds there"] = float(there.mean()) if len(there) else math.nan
            out[f"{label}_holds_fraction_reached"] = row["fraction holds there"]
        table.append(row)
        bad = df.loc[applicable][~holds]
        out[f"{label}_fail_cells"] = sorted(int(c) for c in bad["cell"].unique()) if "cell" in bad else []
        out[f"{label}_holds_fraction"] = frac
    out.update(table=table, not_evaluated=not_evaluated, fractions=ss_fractions(df))
    if window is not None:
        out.update(window_start_s=window, not_reached=int((finite & ~settled).sum()))
    if "ss_bound_printed" in df:
        out["zero_bound"] = int((pd.to_numeric(df.loc[finite, "ss_bound_printed"],
                                               errors="coerce") == 0).sum())
    if "ss_bound_corrected" in df:
        out["corrected_undefined"] = int(df.loc[finite, "ss_bound_corrected"].isna().sum())
    return out
