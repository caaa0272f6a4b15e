"""Statistics of Monte Carlo safety results: exact binomial bounds and Pareto sets.

A sweep gives, per grid cell, ``k`` violating engagements out of ``n``
independent samples.  The violation probability ``p`` of that cell is
bounded with the *exact* (Clopper–Pearson) interval, which never has less
than its nominal coverage:

* two-sided, level ``1 − β`` (default 95 %)::

      lo = Beta⁻¹(β/2; k, n − k + 1)        (0 if k = 0)
      hi = Beta⁻¹(1 − β/2; k + 1, n − k)    (1 if k = n)

* one-sided upper, level ``1 − β``: ``Beta⁻¹(1 − β; k + 1, n − k)``; for
  ``k = 0`` this is the closed form ``1 − β^(1/n)`` (solve ``(1 − p)^n = β``).
  The *rule of three* ``3/n`` is its large-n approximation at 95 %
  (``−ln 0.05 = 2.996``), slightly conservative.

Note that for ``k = 0`` the two-sided 95 % upper limit is ``1 − 0.025^(1/n)``
(≈ 3.69/n), the one-sided 95 % limit ``1 − 0.05^(1/n)`` (≈ 3.00/n): reports
print both and say which is which.

Zero-failure certification: to claim ``p < ε_p`` at confidence ``1 − β``
from a run with no violation needs ``(1 − ε_p)^n ≤ β``, i.e.
``n = ⌈ln β / ln(1 − ε_p)⌉`` samples (≈ 2996 for ε_p = 10⁻³ at 95 %).

:func:`pareto_mask` marks the non-dominated rows of a table over several
objectives, each minimized or maximized.

All functions take NumPy arrays or scalars and broadcast.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd
from scipy import stats as _sps

DEFAULT_CONFIDENCE = 0.95


def _beta_level(confidence: float) -> float:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence: {confidence!r} is out of range; allowed: 0 < confidence < 1")
    return 1.0 - float(confidence)


def _kn(k, n):
    k = np.asarray(k, dtype=float)
    n = np.asarray(n, dtype=float)
    if np.any(n < 0) or np.any(k < 0) or np.any(k > n):
        raise ValueError("k, n: need 0 <= k <= n")
    return k, n


def clopper_pearson(k, n, confidence: float = DEFAULT_CONFIDENCE):
    """Exact two-sided Clopper–Pearson interval for a binomial proportion.

    Args:
        k: number of successes (here: violating engagements).
        n: number of trials; ``n = 0`` gives the uninformative ``(0, 1)``.
        confidence: two-sided level ``1 − β``.

    Returns:
        ``(lo, hi)`` arrays (floats for scalar input).
    """
    beta = _beta_level(confidence)
    k, n = _kn(k, n)
    with np.errstate(invalid="ignore", divide="ignore"):
        lo = np.where(k > 0, _sps.beta.ppf(beta / 2, k, n - k + 1), 0.0)
        hi = np.where(k < n, _sps.beta.ppf(1 - beta / 2, k + 1, n - k), 1.0)
    lo = np.where(n > 0, lo, 0.0)
    hi = np.where(n > 0, hi, 1.0)
    if lo.ndim == 0:
        return float(lo), float(hi)
    return lo, hi


def upper_bound(k, n, confidence: float = DEFAULT_CONFIDENCE):
    """Exact one-sided (Clopper–Pearson) upper confidence bound ``Beta⁻¹(1 − β; k + 1, n − k)``.

    Equals :func:`upper_bound_zero` for ``k = 0``; 1 for ``k = n``.
    """
    beta = _beta_level(confidence)
    k, n = _kn(k, n)
    with np.errstate(invalid="ignore", divide="ignore"):
        hi = np.where(k < n, _sps.beta.ppf(1 - beta, k + 1, n - k), 1.0)
    hi = np.where(n > 0, hi, 1.0)
    return float(hi) if hi.ndim == 0 else hi


def upper_bound_zero(n, confidence: float = DEFAULT_CONFIDENCE):
    """Exact one-sided upper bound for zero failures in ``n`` trials: ``1 − β^(1/n)``."""
    beta = _beta_level(confidence)
    n = np.asarray(n, dtype=float)
    with np.errstate(divide="ignore"):
        out = np.where(n > 0, -np.expm1(np.log(beta) / np.where(n > 0, n, 1.0)), 1.0)
    return float(out) if out.ndim == 0 else out


def rule_of_three(n):
    """The rule-of-three approximation ``3/n`` of the 95 % zero-failure upper bound (capped at 1)."""
    n = np.asarray(n, dtype=float)
    with np.errstate(divide="ignore"):
        out = np.where(n > 0, np.minimum(3.0 / np.where(n > 0, n, 1.0), 1.0), 1.0)
    return float(out) if out.ndim == 0 else out


def samples_to_certify(eps_p, confidence: float = DEFAULT_CONFIDENCE):
    """Zero-failure sample size ``n = ⌈ln β / ln(1 − ε_p)⌉`` to claim ``p < ε_p`` at ``1 − β``.

    With ``n`` independent violation-free engagements, ``P(no failure | p ≥ ε_p)
    ≤ (1 − ε_p)^n ≤ β``.
    """
    beta = _beta_level(confidence)
    eps_p = np.asarray(eps_p, dtype=float)
    if np.any((eps_p <= 0) | (eps_p >= 1)):
        raise ValueError("eps_p: need 0 < eps_p < 1")
    # a relative nudge so that an exact integer ratio is not pushed up by rounding
    n = np.ceil(np.log(beta) / np.log1p(-eps_p) * (1 - 1e-12))
    return int(n) if n.ndim == 0 else n.astype(int)


def proportion_summary(k: int, n: int, confidence: float = DEFAULT_CONFIDENCE) -> dict:
    """Everything a report prints about ``k`` violations in ``n`` samples.

    Keys: ``k, n, p_hat`` (NaN if n = 0), ``ci_lo, ci_hi`` (two-sided exact),
    ``upper`` (one-sided exact), ``rule_of_three`` (3/n, only meaningful for
    k = 0; NaN otherwise), ``confidence``.
    """
    k, n = int(k), int(n)
    lo, hi = clopper_pearson(k, n, confidence)
    return dict(k=k, n=n, p_hat=(k / n) if n else math.nan, ci_lo=lo, ci_hi=hi,
                upper=upper_bound(k, n, confidence),
                rule_of_three=rule_of_three(n) if k == 0 else math.nan,
                confidence=float(confidence))


def ecdf(x) -> tuple[np.ndarray, np.ndarray]:
    """Empirical CDF of the finite values of x: sorted values and ``F = i/n``."""
    x = np.asarray(x, dtype=float)
    x = np.sort(x[np.isfinite(x)])
    return x, np.arange(1, x.size + 1) / max(x.size, 1)


Direction = str  # "min" or "max"


def pareto_mask(values, directions: Sequence[Direction] | Mapping[str, Direction] | None = None):
    """Non-dominated rows of a table over several objectives.

    Row i dominates row j if it is at least as good in every objective and
    strictly better in one.  NaN counts as the worst possible value (a row
    with NaN in an objective is dominated there by any finite row).
    Duplicate rows are all kept.

    Args:
        values: a DataFrame (then ``directions`` is a mapping column →
            ``"min"``/``"max"``, and only those columns are used) or an
            ``(n, m)`` array (then ``directions`` is a sequence of length m;
            default all ``"min"``).

    Returns:
        Boolean array of length n: True where the row is Pareto-optimal.
    """
    if isinstance(values, pd.DataFrame):
        if not isinstance(directions, Mapping):
            raise TypeError("directions: a mapping column -> 'min'/'max' is needed for a DataFrame")
        cols = list(directions)
        arr = values[cols].to_numpy(dtype=float)
        dirs = [directions[c] for c in cols]
    else:
        arr = np.asarray(values, dtype=float)
        if arr.ndim == 1:
            arr = arr[:, None]
        dirs = list(directions) if directions is not None else ["min"] * arr.shape[1]
    if arr.ndim != 2 or len(dirs) != arr.shape[1]:
        raise ValueError("values, directions: need an (n, m) table and m directions")
    sign = []
    for d in dirs:
        if d not in ("min", "max"):
            raise ValueError(f"directions: unknown {d!r}; allowed: min, max")
        sign.append(1.0 if d == "min" else -1.0)
    cost = arr * np.asarray(sign)  # all objectives minimized
    cost = np.where(np.isnan(cost), np.inf, cost)
    n = cost.shape[0]
    if n == 0:
        return np.zeros(0, bool)
    le = np.all(cost[:, None, :] <= cost[None, :, :], axis=2)  # le[i, j]: i <= j everywhere
    lt = np.any(cost[:, None, :] < cost[None, :, :], axis=2)
    dominated = np.any(le & lt, axis=0)  # some i dominates j
    return ~dominated


def pareto_front(df: pd.DataFrame, directions: Mapping[str, Direction]) -> pd.DataFrame:
    """The Pareto-optimal rows of ``df`` (see :func:`pareto_mask`)."""
    return df[pareto_mask(df, directions)]
