"""Sensitivity designs as a study's sampler: Saltelli (Sobol indices) and Morris (elementary effects).

A study with ``sampler = "saltelli"`` or ``"morris"`` is an ordinary study
whose dispersion values per grid cell come from a sensitivity design instead
of i.i.d. or space-filling draws, so it runs through the same engine (one
compile, chunks, resume, Dask, rerun by id) and its run directory is like any
other.  ``samples`` counts the design's rows per cell:

* ``saltelli``: ``samples = N (D + 2)`` for ``N`` base samples and ``D``
  dispersions.  Rows come in blocks of ``D + 2`` per base sample: ``A``,
  ``AB_1 … AB_D`` (``A`` with column i taken from ``B``), ``B`` (the layout
  of SALib's ``saltelli.sample(..., calc_second_order=False)``, so SALib can
  analyse the same outputs).  ``[A | B]`` are the 2D columns of one scrambled
  Sobol sequence (Saltelli 2002; Saltelli et al. 2010).
* ``morris``: ``samples = r (D + 1)`` for ``r`` trajectories on a
  ``MORRIS_LEVELS``-level grid with step ``Δ = p / (2 (p − 1))`` (Morris 1991;
  Campolongo et al. 2007): each trajectory moves one input at a time by ±Δ,
  in a random order.

Both designs are functions of ``(seed, cell)`` only (the rng of
:func:`jaxguide.study.table.unit_samples`), hence independent of chunking.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.stats import qmc

from jaxguide.sim.validation import InputError

DESIGNS = ("saltelli", "morris")
MORRIS_LEVELS = 4


def block_size(sampler: str, d: int) -> int:
    """Rows per base sample (saltelli: D + 2) or per trajectory (morris: D + 1)."""
    return d + 2 if sampler == "saltelli" else d + 1


def morris_delta(levels: int = MORRIS_LEVELS) -> float:
    """The Morris step Δ = p / (2 (p − 1)) in the unit cube."""
    return levels / (2.0 * (levels - 1))


def saltelli(n_base: int, d: int, rng: np.random.Generator) -> np.ndarray:
    """The Saltelli design, ``(n_base (d + 2), d)``, blocks ``A, AB_1 … AB_d, B``."""
    try:
        engine = qmc.Sobol(2 * d, scramble=True, rng=rng)
    except TypeError:   # scipy < 1.15
        engine = qmc.Sobol(2 * d, scramble=True, seed=rng)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # balance warning for n not a power of 2
        base = engine.random(n_base)
    a, b = base[:, :d], base[:, d:]
    out = np.empty((n_base, d + 2, d))
    out[:, 0] = a
    for i in range(d):
        out[:, 1 + i] = a
        out[:, 1 + i, i] = b[:, i]
    out[:, d + 1] = b
    return out.reshape(n_base * (d + 2), d)


def morris(r: int, d: int, rng: np.random.Generator, levels: int = MORRIS_LEVELS) -> np.ndarray:
    """``r`` Morris trajectories, ``(r (d + 1), d)``: one input moves by ±Δ per row."""
    delta = morris_delta(levels)
    grid = np.arange(levels) / (levels - 1)
    low = grid[grid <= 1.0 - delta + 1e-12]          # starts from which +Δ stays in [0, 1]
    out = np.empty((r, d + 1, d))
    for t in range(r):
        x = rng.choice(low, size=d)
        up = rng.random(d) < 0.5                      # direction of each input's move
        x = np.where(up, x, x + delta)
        out[t, 0] = x
        for k, j in enumerate(rng.permutation(d)):
            x = x.copy()
            x[j] += delta if up[j] else -delta
            out[t, k + 1] = x
    return out.reshape(r * (d + 1), d)


def unit_design(sampler: str, n: int, d: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` rows of the design in the unit cube (``n`` a multiple of :func:`block_size`)."""
    blocks = n // block_size(sampler, d)
    if sampler == "saltelli":
        return saltelli(blocks, d, rng)
    return morris(blocks, d, rng)


def check_design(sampler: str, samples: int, dispersions) -> None:
    """A design needs dispersions, whole blocks of rows, and (morris) bounded supports.

    Raises:
        InputError: naming ``samples`` or the dispersion.
    """
    if sampler not in DESIGNS:
        return
    d = len(dispersions)
    if d == 0:
        raise InputError(f"sampler: {sampler!r} needs at least one dispersion (the inputs "
                         "whose sensitivity it measures)")
    m = block_size(sampler, d)
    if samples % m or samples < m:
        what = "N (D + 2) for N base samples" if sampler == "saltelli" else "r (D + 1) for r trajectories"
        raise InputError(f"samples: {samples} is out of range for sampler = {sampler!r} with D = {d} "
                         f"dispersions; allowed: a multiple of {m} ({what})")
    if sampler == "morris":
        for dsp in dispersions:
            if not np.all(np.isfinite(dsp.dist.support)):
                raise InputError(f"{dsp.source.key}: morris levels include the ends of the "
                                 "distribution; allowed: a bounded one (truncate the normal "
                                 "with low/high)")
