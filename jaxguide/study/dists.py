"""Scalar distributions of a study's dispersions: parse a ``{dist = ...}`` table, sample by inverse CDF.

``uniform`` on [low, high]; ``normal`` (mean, std), truncated to [low, high]
when either is given (``truncnormal`` requires both).  A distribution maps a
uniform u in (0, 1) to its value (:meth:`Dist.ppf`), so random, Latin
hypercube and Sobol designs all sample it the same way.  The transforms use
:mod:`jaxguide.study.portable` only, so a draw is the same on every machine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from jaxguide.sim.validation import InputError
from jaxguide.study.portable import normal_cdf, truncated_normal_ppf

DIST_KEYS = {"uniform": ("dist", "low", "high"),
             "normal": ("dist", "mean", "std", "low", "high"),
             "truncnormal": ("dist", "mean", "std", "low", "high")}


@dataclass(frozen=True)
class Dist:
    """A scalar distribution, sampled by its inverse CDF from u in (0, 1).

    ``uniform`` on [low, high]; ``normal`` (mean, std), truncated to
    [low, high] when either is given (``truncnormal`` requires both).
    """

    kind: str
    low: float
    high: float
    mean: float = 0.0
    std: float = 0.0

    @property
    def support(self) -> tuple[float, float]:
        return self.low, self.high

    def ppf(self, u: np.ndarray) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        if self.kind == "uniform":
            return self.low + u * (self.high - self.low)
        x = truncated_normal_ppf(u, self.mean, self.std, self.low, self.high)
        return np.clip(x, self.low, self.high)

    def canonical(self) -> dict:
        d = {"dist": self.kind, "low": self.low, "high": self.high}
        if self.kind != "uniform":
            d.update(mean=self.mean, std=self.std)
        return d


def is_number(x) -> bool:
    """An int or float (not a bool), as TOML gives them."""
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def number(key: str, x, what="a number") -> float:
    """``x`` as a float; :class:`InputError` naming ``key`` if it is not a number."""
    if not is_number(x):
        raise InputError(f"{key}: expected {what}, got {type(x).__name__} {x!r}")
    return float(x)


def _uniform(key: str, vals: dict) -> Dist:
    for k in ("low", "high"):
        if k not in vals:
            raise InputError(f"{key}: uniform needs '{k}'")
    lo, hi = vals["low"], vals["high"]
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise InputError(f"{key}: uniform bounds must be finite, got [{lo:g}, {hi:g}]")
    if not lo < hi:
        raise InputError(f"{key}: uniform needs low < high, got [{lo:g}, {hi:g}] "
                         "(a fixed value belongs in [base])")
    return Dist("uniform", lo, hi)


def _normal(key: str, kind: str, vals: dict) -> Dist:
    for k in ("mean", "std"):
        if k not in vals:
            raise InputError(f"{key}: {kind} needs '{k}'")
    if kind == "truncnormal":
        for k in ("low", "high"):
            if k not in vals:
                raise InputError(f"{key}: truncnormal needs '{k}' (or use dist = \"normal\")")
    mean, std = vals["mean"], vals["std"]
    lo, hi = vals.get("low", -math.inf), vals.get("high", math.inf)
    if not (math.isfinite(mean) and math.isfinite(std) and std > 0):
        raise InputError(f"{key}: normal needs a finite mean and std > 0, got mean = {mean:g}, "
                         f"std = {std:g}")
    if math.isnan(lo) or math.isnan(hi) or not lo < hi:
        raise InputError(f"{key}: truncation needs low < high, got [{lo:g}, {hi:g}]")
    mass = normal_cdf((hi - mean) / std) - normal_cdf((lo - mean) / std)
    if not mass > 1e-12:
        raise InputError(f"{key}: truncation interval [{lo:g}, {hi:g}] has no probability mass "
                         f"under normal(mean = {mean:g}, std = {std:g})")
    return Dist("normal", lo, hi, mean, std)


def parse_dist(key: str, spec: Mapping) -> Dist:
    """A distribution table ``{dist = ..., ...}`` (``key`` names it in errors)."""
    kind = spec.get("dist")
    if not isinstance(kind, str) or kind not in DIST_KEYS:
        raise InputError(f"{key}.dist: unknown distribution {kind!r}; allowed: "
                         f"{', '.join(DIST_KEYS)}")
    for k in spec:
        if k not in DIST_KEYS[kind]:
            raise InputError(f"{key}.{k}: unknown key for dist = {kind!r}; allowed: "
                             f"{', '.join(DIST_KEYS[kind][1:])}")
    vals = {k: number(f"{key}.{k}", v) for k, v in spec.items() if k != "dist"}
    if kind == "uniform":
        return _uniform(key, vals)
    return _normal(key, kind, vals)
