"""Correlated dispersions: a Gaussian copula over a study's inverse-CDF draws (``[correlation]``).

A study may give a rank (Spearman) correlation matrix over some of its dispersions::

    [correlation]
    inputs = ["disturbance.amp_scale", "target.sin_amp_scale"]   # dispersions, by parameter name
    spearman = [[1.0, 0.6],
                [0.6, 1.0]]

Each row of the design's uniforms u (random, LHS or Sobol; one column per
dispersion) is mapped to normal scores z = Φ⁻¹(u), the named columns are mixed
by the Cholesky factor L of the Pearson matrix ρ_P = 2 sin(π ρ_S / 6) (the
normal-score correlation whose rank correlation is ρ_S), z' = L z, and mapped
back, u' = Φ(z'); each dispersion then takes u' through its own inverse CDF as
before.  Marginals are unchanged (z' is standard normal) and the rank
correlation of the named inputs is ρ_S whatever their distributions (ranks are
invariant under the monotone inverse CDFs).
With an LHS or Sobol design the coupled columns keep uniform marginals but lose
the design's one-dimensional stratification (a rank correlation is what is asked
for); each randomized replicate stays independent of the others, so the
replicate intervals of :mod:`jaxguide.analysis.intervals` still hold.

Like every value on the way to the engagement table this is the same on every
machine: Φ⁻¹ and Φ come from :mod:`jaxguide.study.portable`, ρ_P and L are
computed in Python floats on scalars (no BLAS/LAPACK), and z' is summed column
by column in a fixed order.  A study without ``[correlation]`` never reaches
this module (its draws are bitwise those of an uncorrelated study).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from jaxguide.sim.validation import InputError
from jaxguide.study.designs import DESIGNS
from jaxguide.study.dists import is_number
from jaxguide.study.portable import normal_cdf_array, normal_ppf

KEYS = ("inputs", "spearman")
#: The smallest Cholesky pivot (a leading minor ratio) accepted as positive definite.
MIN_PIVOT = 1e-10


@dataclass(frozen=True)
class Correlation:
    """A checked ``[correlation]``: the named dispersions (``columns``: their positions in
    the study's dispersions), the requested Spearman matrix and the Cholesky factor of the
    Pearson matrix the copula uses (lower triangular, rows as tuples)."""

    inputs: tuple[str, ...]
    columns: tuple[int, ...]
    spearman: tuple[tuple[float, ...], ...]
    cholesky: tuple[tuple[float, ...], ...]

    def canonical(self) -> dict:
        """What the fingerprint hashes: the inputs and the requested matrix."""
        return {"inputs": list(self.inputs), "spearman": [list(r) for r in self.spearman]}


def pearson_from_spearman(rho_s: float) -> float:
    """The normal-score (Pearson) correlation with rank correlation ``rho_s``: 2 sin(π ρ_S / 6)."""
    return 2.0 * math.sin(math.pi * rho_s / 6.0)


def cholesky(m: list[list[float]]) -> list[list[float]] | int:
    """The lower Cholesky factor of the symmetric matrix ``m`` in Python floats, or the
    order (1-based) of the first leading minor whose pivot is below :data:`MIN_PIVOT`."""
    d = len(m)
    low = [[0.0] * d for _ in range(d)]
    for i in range(d):
        for j in range(i + 1):
            s = m[i][j] - math.fsum(low[i][k] * low[j][k] for k in range(j))
            if i == j:
                if not s > MIN_PIVOT:
                    return i + 1
                low[i][i] = math.sqrt(s)
            else:
                low[i][j] = s / low[j][j]
    return low


def _inputs(tbl: dict, names: list[str]) -> tuple[tuple[str, ...], tuple[int, ...]]:
    inputs = tbl.get("inputs")
    if not (isinstance(inputs, list) and len(inputs) >= 2
            and all(isinstance(x, str) for x in inputs)):
        raise InputError(f"correlation.inputs: expected a list of at least 2 dispersion names, "
                         f"got {inputs!r}; allowed: {', '.join(names) or 'none (no dispersion)'}")
    for x in inputs:
        if x not in names:
            raise InputError(f"correlation.inputs: {x!r} is not a dispersion of this study; "
                             f"allowed: {', '.join(names) or 'none'}")
    if len(set(inputs)) != len(inputs):
        raise InputError(f"correlation.inputs: {inputs!r} names a dispersion twice; give each once")
    return tuple(inputs), tuple(names.index(x) for x in inputs)


def _matrix(tbl: dict, d: int) -> tuple[tuple[float, ...], ...]:
    m = tbl.get("spearman")
    shape_ok = (isinstance(m, list) and len(m) == d
                and all(isinstance(r, list) and len(r) == d for r in m))
    if not shape_ok:
        raise InputError(f"correlation.spearman: expected a {d} x {d} matrix (a list of {d} "
                         f"rows of {d} numbers, one per input), got {m!r}")
    for i, row in enumerate(m):
        for j, v in enumerate(row):
            key = f"correlation.spearman[{i}][{j}]"
            if not is_number(v) or not -1.0 <= v <= 1.0:
                raise InputError(f"{key}: {v!r} is out of range; allowed: a number in [-1, 1]")
            if i == j and v != 1.0:
                raise InputError(f"{key}: {v!r} is out of range; allowed: 1 (unit diagonal)")
            if v != m[j][i]:
                raise InputError(f"{key}: {v!r} differs from spearman[{j}][{i}] = {m[j][i]!r}; "
                                 "allowed: a symmetric matrix")
    return tuple(tuple(float(v) for v in row) for row in m)


def parse_correlation(tbl, dispersion_names: list[str], sampler: str) -> Correlation:
    """Check a ``[correlation]`` table against the study's dispersions and sampler.

    Raises:
        InputError: naming the key (unknown keys, names that are not dispersions, a matrix
            that is not square, symmetric, with unit diagonal and positive definite, or a
            sensitivity design, whose indices assume independent inputs).
    """
    if sampler in DESIGNS:
        raise InputError(f"correlation: sampler = {sampler!r} is a sensitivity design, whose "
                         "Sobol / Morris indices assume independent inputs; allowed: no "
                         "[correlation] with a sensitivity design (sampler random, lhs or sobol)")
    for k in tbl:
        if k not in KEYS:
            raise InputError(f"correlation.{k}: unknown key; allowed: {', '.join(KEYS)}")
    inputs, columns = _inputs(tbl, dispersion_names)
    rho_s = _matrix(tbl, len(inputs))
    if isinstance(bad := cholesky([list(r) for r in rho_s]), int):
        raise InputError(f"correlation.spearman: not positive definite (leading {bad} x {bad} "
                         "minor); allowed: a positive definite correlation matrix")
    rho_p = [[pearson_from_spearman(v) if i != j else 1.0 for j, v in enumerate(row)]
             for i, row in enumerate(rho_s)]
    low = cholesky(rho_p)
    if isinstance(low, int):
        raise InputError(f"correlation.spearman: its normal-score matrix 2 sin(π ρ_S / 6) is not "
                         f"positive definite (leading {low} x {low} minor); allowed: a matrix "
                         "further from singular")
    return Correlation(inputs, columns, rho_s, tuple(tuple(r) for r in low))


def correlate(u: np.ndarray, corr: Correlation) -> np.ndarray:
    """The design's uniforms ``u`` (N, d) with the named columns coupled: Φ(L Φ⁻¹(u))
    (the other columns unchanged).  May reach 0 or 1 far in a tail: the caller clips."""
    z = normal_ppf(u[:, list(corr.columns)])
    out = np.array(u, dtype=np.float64, copy=True)
    for i, col in enumerate(corr.columns):
        zi = corr.cholesky[i][0] * z[:, 0]
        for j in range(1, i + 1):         # a fixed order of summation (no BLAS)
            zi = zi + corr.cholesky[i][j] * z[:, j]
        out[:, col] = normal_cdf_array(zi)
    return out
