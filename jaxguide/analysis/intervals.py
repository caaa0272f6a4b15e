"""Failure-probability intervals that match the sampling design of a study.

A study draws the engagements of a grid cell with one of three samplers, and
what can be said about the cell's failure probability ``p`` depends on it:

* ``random`` — i.i.d. draws, so the failure count is ``Binomial(n, p)`` and the
  exact Clopper–Pearson interval of :mod:`jaxguide.analysis.stats` holds (its
  coverage is never below nominal).  A zero-failure certification
  (:func:`~jaxguide.analysis.stats.samples_to_certify`) is valid too.
* ``lhs`` / ``sobol`` — Latin hypercube and scrambled Sobol points are *not*
  independent (they are spread out on purpose), so the count is not binomial
  and Clopper–Pearson has no guaranteed coverage; it is usually conservative
  (wider than needed), but nothing proves it for every failure set.  What is
  valid: split the cell into ``R`` independent randomizations of the design
  (independent LHS designs, independent Sobol scrambles).  Every point of a
  randomized design is uniform on the unit cube, so each replicate estimate
  ``p_r = k_r / m`` is unbiased for ``p``, and the ``p_r`` are i.i.d.; the
  Student-t interval on their mean is the standard randomized-QMC interval
  (Owen, *Monte Carlo theory, methods and examples*, ch. 17).  It is
  approximate (the ``p_r`` are not normal), which the coverage tests measure.
  No zero-failure certification is claimed from such a design: the
  ``(1 − ε_p)^n ≤ β`` argument needs independent draws.

:func:`failure_interval` is the one entry point; :func:`scrambled_design`
and :func:`replicate_ids` build the replicated designs.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats as _sps

from jaxguide.analysis.stats import DEFAULT_CONFIDENCE, clopper_pearson, upper_bound
from jaxguide.study.designs import DESIGNS
from jaxguide.study.table import replicated_design

SAMPLERS = ("random", "lhs", "sobol")
RESULT_KEYS = ("method", "n", "k", "p_hat", "ci_lo", "ci_hi", "upper", "certifiable",
               "reason", "replicates", "confidence")
_NAN = math.nan
# below this mean count per replicate the p_r are visibly skewed (cf. the np >= 5 rule)
FEW_PER_REPLICATE = 5


def _result(method, n, k, p_hat, lo, hi, up, certifiable, reason, replicates, confidence):
    return dict(method=method, n=int(n), k=int(k), p_hat=float(p_hat), ci_lo=float(lo),
                ci_hi=float(hi), upper=float(up), certifiable=bool(certifiable),
                reason=str(reason), replicates=int(replicates), confidence=float(confidence))


def _as_failed(failed) -> np.ndarray:
    f = np.asarray(failed).ravel()
    if f.dtype != bool:
        # 0/1 integers or floats are accepted; anything else is not a failure flag
        if f.size and not np.all((f == 0) | (f == 1)):
            raise ValueError("failed: need a boolean (or 0/1) array of engagements")
        f = f.astype(bool)
    return f


def _as_replicate(replicate, n: int) -> np.ndarray:
    r = np.asarray(replicate).ravel()
    if r.size != n:
        raise ValueError(f"replicate: {r.size} ids for {n} engagements; need one per engagement")
    if r.size and (r.dtype.kind not in "iu"):
        if not np.all(np.isfinite(r.astype(float)) & (r.astype(float) % 1 == 0)):
            raise ValueError("replicate: need integer replicate ids")
        r = r.astype(np.int64)
    return r


def failure_interval(failed, sampler: str, replicate=None,
                     confidence: float = DEFAULT_CONFIDENCE) -> dict:
    """Point estimate, two-sided interval and one-sided upper bound of ``p``, per design.

    Args:
        failed: bool array, one entry per engagement (of one cell, or overall).
        sampler: ``"random"``, ``"lhs"`` or ``"sobol"`` — how the draws were made
            (a sensitivity design, ``"saltelli"`` / ``"morris"``, gets no interval).
        replicate: int array (same length) naming the independent randomization
            of the design each engagement belongs to; used for lhs/sobol, ignored
            for random (i.i.d. draws stay i.i.d. when pooled).
        confidence: level of the two-sided interval and of the one-sided bound.

    Returns:
        dict with :data:`RESULT_KEYS`: ``method`` (``clopper-pearson``,
        ``replicate-t``, ``clopper-pearson-pooled`` or ``none``), ``n``, ``k``,
        ``p_hat``, ``ci_lo``, ``ci_hi``, ``upper``, ``certifiable`` (a
        zero-failure certification claim is valid for this design: random
        only), ``reason`` ('' when nothing is withheld), ``replicates`` (R, 0
        if none), ``confidence``.  Undefined values are NaN, never 0.
    """
    if sampler not in SAMPLERS + DESIGNS:
        raise ValueError(f"sampler: unknown {sampler!r}; allowed: "
                         f"{', '.join(SAMPLERS + DESIGNS)}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence: {confidence!r} is out of range; allowed: 0 < confidence < 1")
    f = _as_failed(failed)
    if sampler in DESIGNS:
        return _no_interval(f, sampler, 0, confidence)
    if sampler == "random":
        return _exact(f, confidence)
    if replicate is None:
        return _no_interval(f, sampler, 0, confidence)
    r = _as_replicate(replicate, f.size)
    if np.unique(r).size < 2:
        return _no_interval(f, sampler, np.unique(r).size, confidence)
    return _replicate_t(f, r, sampler, confidence)


def _exact(f: np.ndarray, confidence: float) -> dict:
    """Clopper–Pearson on i.i.d. draws: exact, never below nominal coverage."""
    n, k = f.size, int(f.sum())
    if n == 0:
        return _result("clopper-pearson", 0, 0, _NAN, _NAN, _NAN, _NAN, True,
                       "no engagements (n = 0): nothing to estimate", 0, confidence)
    lo, hi = clopper_pearson(k, n, confidence)
    return _result("clopper-pearson", n, k, k / n, lo, hi, upper_bound(k, n, confidence),
                   True, "", 0, confidence)


def _no_interval(f: np.ndarray, sampler: str, R: int, confidence: float) -> dict:
    """No interval: a single space-filling design gives one dependent sample, no variance."""
    n, k = f.size, int(f.sum())
    reason = (f"{sampler} draws are not i.i.d.: an interval needs R >= 2 independently "
              f"randomized replicates of the design (study key `replicates`), got R = {R}")
    if sampler in DESIGNS:
        reason = (f"{sampler} is a sensitivity design (structured rows, not a sample of the "
                  f"input distribution): no interval of the failure probability")
    if n == 0:
        reason = "no engagements (n = 0): nothing to estimate; " + reason
    return _result("none", n, k, k / n if n else _NAN, _NAN, _NAN, _NAN, False, reason, R,
                   confidence)


def _replicate_t(f: np.ndarray, r: np.ndarray, sampler: str, confidence: float) -> dict:
    """Student-t interval on the mean of R i.i.d. replicate estimates ``p_r = k_r / m_r``.

    The ``p_r`` are independent (independent randomizations) and unbiased
    (each randomized point is uniform on the cube), so ``(p̄ − p) / (s/√R)`` is
    approximately t with R − 1 degrees of freedom; with few failures per
    replicate the ``p_r`` are right-skewed and the upper limit covers somewhat
    less than nominal (measured in tests/test_intervals.py), which ``reason``
    then says.  ``p_hat`` is ``p̄``, the
    unweighted replicate mean (= k/n when the replicates are equal in size).
    The interval and bound are clipped to [0, 1].  If all ``p_r`` are equal
    (s = 0, e.g. no failure in any replicate) see :func:`_pooled_fallback`.
    """
    _, inv = np.unique(r, return_inverse=True)
    sizes = np.bincount(inv)
    p_r = np.bincount(inv, weights=f.astype(float)) / sizes
    R = p_r.size
    if np.all(p_r == p_r[0]):
        # test equality, not s == 0: the float std of equal values need not be 0
        return _pooled_fallback(f, sampler, R, confidence, _EQUAL_REASON.format(
            R=R, sampler=sampler, p=f.sum() / f.size))
    rare = min(int(f.sum()), f.size - int(f.sum())) / R
    if rare < FEW_PER_REPLICATE:
        # skewed p_r: the t bound undercovers (measured 0.926 at nominal 0.95)
        return _pooled_fallback(f, sampler, R, confidence, _FEW_REASON.format(
            rare=rare, few=FEW_PER_REPLICATE, R=R))
    mean, s = float(p_r.mean()), float(p_r.std(ddof=1))
    beta = 1.0 - confidence
    se = s / math.sqrt(R)
    half = float(_sps.t.ppf(1.0 - beta / 2.0, R - 1)) * se
    up = mean + float(_sps.t.ppf(1.0 - beta, R - 1)) * se
    reason = (f"{sampler} draws are not i.i.d.: interval from R = {R} randomized replicates "
              f"(Student t, approximate); no zero-failure certification from this design")
    return _result("replicate-t", f.size, int(f.sum()), mean, max(mean - half, 0.0),
                   min(mean + half, 1.0), min(up, 1.0), False, reason, R, confidence)


_EQUAL_REASON = ("all R = {R} replicate estimates of the {sampler} design are equal (p_r = "
                 "{p:.4g}), so the t interval would be a point")
_FEW_REASON = ("only {rare:.3g} failures (or successes) per replicate on average (R = {R}; "
               "below {few} the replicate estimates are skewed and the t bound covers less "
               "than nominal)")


def _pooled_fallback(f: np.ndarray, sampler: str, R: int, confidence: float, why: str) -> dict:
    """Exact Clopper–Pearson on the pooled count instead of the t interval, ``why`` said:
    all replicate estimates equal, or fewer than :data:`FEW_PER_REPLICATE` failures (or
    successes) per replicate.

    With s = 0 the t interval collapses to the point ``p̄``, a 100 %-certain
    claim no finite sample supports.  It is the common case for a safe cell
    (``k_r = 0`` in every replicate), so returning NaN would leave exactly the
    cells a safety report cares about without a bound.  With a few failures per
    replicate the ``p_r`` are right-skewed and the t upper bound undercovers
    (0.926 measured at nominal 0.95).  The pooled binomial
    bound is exact for i.i.d. draws; LHS is never much worse than i.i.d. (its
    variance is at most n/(n − 1) times the i.i.d. one, Owen 1997) and, for an
    axis-aligned failure set, strictly better, so the bound is conservative in
    practice — but only under the i.i.d. approximation, not proven for every
    failure set (and less so for Sobol), which ``reason`` says.  Still no
    certification claim.
    """
    n, k = f.size, int(f.sum())
    lo, hi = clopper_pearson(k, n, confidence)
    reason = (f"{why}: exact Clopper-Pearson bound on the pooled count instead, conservative "
              f"only under the i.i.d. approximation; no zero-failure certification from this "
              f"design")
    return _result("clopper-pearson-pooled", n, k, k / n, lo, hi, upper_bound(k, n, confidence),
                   False, reason, R, confidence)


def _check_replicates(n: int, replicates) -> int:
    if isinstance(replicates, bool) or int(replicates) != replicates or replicates < 1:
        raise ValueError(f"replicates: {replicates!r} is out of range; need an integer >= 1")
    if n < 0 or n % int(replicates):
        raise ValueError(f"replicates: {replicates!r} does not divide the {n} samples per cell; "
                         f"allowed: a divisor of {n}")
    return int(replicates)


def replicate_ids(n_per_cell: int, replicates: int) -> np.ndarray:
    """Replicate id of each of the ``n_per_cell`` samples: R consecutive blocks of n/R.

    Matches the row order of :func:`scrambled_design` (replicate 0's points first).
    """
    R = _check_replicates(int(n_per_cell), replicates)
    return np.repeat(np.arange(R, dtype=np.int64), int(n_per_cell) // R)


def scrambled_design(kind: str, n: int, d: int, replicates: int, seed):
    """R independent randomizations of a design, n/R points each, stacked.

    ``kind`` is ``"lhs"`` (independent Latin hypercubes), ``"sobol"``
    (independently scrambled Sobol sequences, first n/R points of each) or
    ``"random"`` (i.i.d. uniforms, for symmetry).  Replicate r uses the r-th
    child of ``numpy.random.SeedSequence(seed)``, so the replicates are
    independent and the design is a function of (seed, R) only.  It is the
    study's own design (:func:`jaxguide.study.table.replicated_design`).

    Returns:
        ``(u, ids)``: unit samples of shape (n, d), clipped into the open cube
        (as the study's inverse-CDF mapping needs), and :func:`replicate_ids`.
    """
    if kind not in SAMPLERS:
        raise ValueError(f"kind: unknown {kind!r}; allowed: {', '.join(SAMPLERS)}")
    ids = replicate_ids(n, replicates)
    return replicated_design(kind, n, d, int(replicates), np.random.SeedSequence(seed)), ids
