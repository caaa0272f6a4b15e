"""Distribution-free tolerance bounds of the continuous metrics, from order statistics.

An upper (p, γ) tolerance bound U says: with confidence γ, at least a proportion p of
all engagements have a value ≤ U ("with 95 % confidence, 95 % of engagements settle
within T").  From n i.i.d. values the k-th smallest x₍ₖ₎ is one whatever the
distribution (Wilks 1941): F(x₍ₖ₎) < p only if k or more of the n values fall below the
p-quantile, so P(F(x₍ₖ₎) ≥ p) ≥ P(Bin(n, p) ≤ k − 1).  The bound takes the smallest k
with P(Bin(n, p) ≤ k − 1) ≥ γ; it exists only when even k = n will do,
1 − pⁿ ≥ γ, i.e. n ≥ ln(1 − γ) / ln p (59 for p = γ = 0.95).  With fewer values the
bound is undefined (NaN, "needs n ≥ 59"), never a smaller number.  A lower bound is the
mirror image (the k-th largest value).

The report bounds, at the run's confidence γ and the proportion :data:`PROPORTION`,
each continuous metric it ranks on (:data:`METRICS`), over the same engagements as its
point estimate.  The bounds need i.i.d. draws: for a space-filling or sensitivity design
they are withheld with the reason.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import pandas as pd
from scipy import stats as _sps

#: The proportion p of engagements each bound covers.
PROPORTION = 0.95


class Metric(NamedTuple):
    """A bounded metric: results column, ``upper``/``lower`` side, which engagements count."""

    column: str
    side: str
    finite_only: bool   # True: finite engagements only (as the metric's median); False: all


#: Bounds of the report: ``<column>_tol`` per cell; margin's is a lower bound (its
#: larger-is-better), non-finite engagements count with margin −∞ and t_conv ∞.
METRICS = {"eps_ss_tol": Metric("eps_ss", "upper", True),
           "t_conv_tol": Metric("t_conv", "upper", False),
           "margin_tol": Metric("margin_min", "lower", False),
           "effort_tol": Metric("effort", "upper", True)}


def order_index(n: int, p: float, confidence: float) -> int | None:
    """The smallest k in 1 … n with P(Bin(n, p) ≤ k − 1) ≥ ``confidence``; None if none.

    Started from scipy's binomial quantile and settled by the CDF itself (the quantile
    may be one off at a tie), so it costs O(1) CDF calls whatever n.
    """
    if n < 1:
        return None
    cdf = lambda j: float(_sps.binom.cdf(j, n, p))   # noqa: E731
    if cdf(n - 1) < confidence:
        return None
    j = min(max(int(_sps.binom.ppf(confidence, n, p)), 0), n - 1)
    while j > 0 and cdf(j - 1) >= confidence:
        j -= 1
    while cdf(j) < confidence:
        j += 1
    return j + 1


def samples_needed(p: float, confidence: float) -> int:
    """The smallest n for which an order statistic is a (p, γ) bound (1 − pⁿ ≥ γ)."""
    n = max(1, math.ceil(math.log1p(-confidence) / math.log(p)) - 2)
    while order_index(n, p, confidence) is None:    # the same test as the bound itself
        n += 1
    return n


def bound(values, side: str = "upper", p: float = PROPORTION,
          confidence: float = 0.95) -> dict:
    """The (p, γ) tolerance bound of ``values`` (NaN dropped; ±∞ kept, they are values).

    Returns:
        ``bound`` (NaN where undefined), ``k`` (the order statistic used, from the
        ``side``'s end; None if undefined), ``n``, ``n_needed``, ``note`` ('' or why it is
        undefined).
    """
    x = np.asarray(values, dtype=float)
    x = np.sort(x[~np.isnan(x)])
    n, need = int(x.size), samples_needed(p, confidence)
    k = order_index(n, p, confidence)
    if k is None:
        return dict(bound=math.nan, k=None, n=n, n_needed=need, note=f"needs n ≥ {need}")
    value = x[k - 1] if side == "upper" else x[n - k]
    return dict(bound=float(value), k=k, n=n, n_needed=need, note="")


def metric_values(df: pd.DataFrame, m: Metric, nonfinite: np.ndarray) -> np.ndarray:
    """The values a bound is taken over: all engagements (a non-finite one's margin is −∞,
    its t_conv ∞ already) or, with ``finite_only``, those whose state stayed finite
    (``nonfinite``: :func:`jaxguide.analysis.cells.nonfinite_mask`)."""
    if m.column not in df:
        return np.zeros(0)
    v = pd.to_numeric(df[m.column], errors="coerce").to_numpy(dtype=float)
    nonfinite = np.asarray(nonfinite, bool)
    if m.finite_only:
        return v[~nonfinite]
    return np.where(nonfinite, -np.inf, v) if m.column == "margin_min" else v


def withheld(sampler: str) -> str:
    """Why a design has no bound ('' for i.i.d. draws, ``sampler = "random"``)."""
    return "" if sampler == "random" else (f"withheld: order-statistic bounds need i.i.d. "
                                           f"draws, sampler = {sampler!r} is not")


def cell_bounds(sub: pd.DataFrame, nonfinite, confidence: float, sampler: str) -> dict:
    """The ``<metric>_tol`` columns of one group of engagements and ``tol_note`` (why
    some are undefined: '' if none is)."""
    reason, out, notes = withheld(sampler), {}, []
    iid = not reason
    for name, m in METRICS.items():
        if m.column not in sub:
            continue
        if not iid:
            out[name] = math.nan
            continue
        b = bound(metric_values(sub, m, nonfinite), m.side, PROPORTION, confidence)
        out[name] = b["bound"]
        if b["note"]:
            notes.append(f"{m.column}: {b['note']}")
    if not iid and out:
        notes = [reason]
    return dict(out, tol_note="; ".join(notes))


def overall_table(df: pd.DataFrame, nonfinite, confidence: float, sampler: str) -> pd.DataFrame:
    """One row per bounded metric over all engagements: ``metric, side, proportion,
    confidence, n, n_needed, k, bound, quantile`` (the sample p-quantile, the point
    estimate beside it), ``note``."""
    rows, reason = [], withheld(sampler)
    for name, m in METRICS.items():
        if m.column not in df:
            continue
        v = metric_values(df, m, nonfinite)
        q = PROPORTION if m.side == "upper" else 1.0 - PROPORTION
        finite = v[~np.isnan(v)]
        point = float(np.quantile(finite, q, method="inverted_cdf")) if finite.size else math.nan
        b = (bound(v, m.side, PROPORTION, confidence) if not reason else
             dict(bound=math.nan, k=None, n=int(finite.size),
                  n_needed=samples_needed(PROPORTION, confidence), note=reason))
        rows.append(dict(metric=m.column, column=name, side=m.side, proportion=PROPORTION,
                         confidence=float(confidence), n=b["n"], n_needed=b["n_needed"],
                         k=b["k"], bound=b["bound"], quantile=point, note=b["note"]))
    return pd.DataFrame(rows)
