"""The safe set is the open interval -a < eps < b: eps = -a and eps = b are violations.

The streaming metrics decide 'outside' in :func:`jaxguide.model.metrics._outside`
(used by ``init`` and ``update``).  These tests put eps exactly on each bound
and one ulp inside it, in float32 and float64, and check that a strict
comparison (``<`` / ``>``) would be caught.

Floats: with the default bounds (a = 5, b = 15, r_d = 8) the boundary ranges
r_d - a = 3 and r_d + b = 23 are exact in both dtypes, and so is eps = r - r_d
for the inward ranges used: ``nextafter(23, r_d)`` (eps = 15 - ulp(23)) and
``r_d + nextafter(-a, 0)`` (eps one ulp above -a; r two ulps above 3).  The
range one ulp above 3 is *not* used as an inside case: there eps = r - r_d is
a tie that rounds onto -a (see the xfail at the end).  Every range case checks
that eps is the exact difference, so no case passes by rounding.
"""

from __future__ import annotations

from fractions import Fraction

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxguide.model import metrics
from jaxguide.model.guidance import Command
from jaxguide.model.params import Bounds

DTYPES = (np.float32, np.float64)


def _bounds(dtype):
    """Default bounds, built inside the x64 context so the leaves get ``dtype``."""
    b = Bounds.make()
    assert b.a.dtype == dtype
    return b


def _cases(dtype):
    """(eps, expected outside): each bound exactly, and one ulp inside it."""
    a, b, zero = dtype(5.0), dtype(15.0), dtype(0.0)
    return [(-a, True), (np.nextafter(-a, zero), False), (b, True), (np.nextafter(b, zero), False),
            (zero, False)]


def _mismatches(outside, dtype):
    """The cases where ``outside(eps, bounds)`` disagrees with the open safe set."""
    bounds = _bounds(dtype)
    bad = []
    for eps, want in _cases(dtype):
        got = bool(outside(jnp.asarray(eps, dtype), bounds))
        if got != want:
            bad.append((repr(eps), want, got))
    return bad


def _strict_outside(eps, bounds):
    # the mutation the boundary tests must catch
    return (eps < -bounds.a) | (eps > bounds.b)


@pytest.mark.parametrize("dtype", DTYPES)
def test_outside_counts_the_bounds_and_not_one_ulp_inside(dtype):
    with jax.enable_x64(dtype == np.float64):
        assert _mismatches(metrics._outside, dtype) == []


@pytest.mark.parametrize("dtype", DTYPES)
def test_a_strict_comparison_would_fail_the_boundary_test(dtype):
    with jax.enable_x64(dtype == np.float64):
        bad = _mismatches(_strict_outside, dtype)
    assert sorted(b[0] for b in bad) == sorted([repr(-dtype(5.0)), repr(dtype(15.0))])


def _command(dtype):
    z = jnp.zeros((), dtype)
    return Command(z, z, z, z, z, z, jnp.ones((), dtype))


def _step(r, dtype, jit):
    """One ``update`` from a safe t = 0 sample (r = r_d) to range r at t = 0.5."""
    bounds = _bounds(dtype)
    acc = metrics.init(bounds.r_d, bounds, jnp.zeros((), dtype))
    assert not bool(acc.violated)
    fn = jax.jit(metrics.update) if jit else metrics.update
    z = jnp.zeros((), dtype)
    return fn(acc, jnp.asarray(0.5, dtype), jnp.asarray(r, dtype), z, _command(dtype), bounds,
              jnp.asarray(0.01, dtype), jnp.asarray(False), rdot=z, speeds=z + 1, turn=z, K1=z)


def _range_cases(dtype):
    """(r, violated): each range bound, and the nearest ranges inside whose eps is exact."""
    rd, a, b, zero = dtype(8.0), dtype(5.0), dtype(15.0), dtype(0.0)
    return [(rd - a, True), (rd + np.nextafter(-a, zero), False),
            (rd + b, True), (np.nextafter(rd + b, rd), False), (rd, False)]


def _exact_eps(r, dtype):
    """eps = r - r_d as the metrics compute it, checked to be the exact difference."""
    eps = np.asarray(jnp.asarray(r, dtype) - _bounds(dtype).r_d)
    assert Fraction(float(eps)) == Fraction(float(r)) - Fraction(8), repr(r)
    return eps


@pytest.mark.parametrize("jit", [False, True])
@pytest.mark.parametrize("dtype", DTYPES)
def test_update_sets_violated_exactly_on_the_range_bounds(dtype, jit):
    with jax.enable_x64(dtype == np.float64):
        for r, want in _range_cases(dtype):
            eps = _exact_eps(r, dtype)
            assert bool(eps <= -5 or eps >= 15) is want   # the case is what it claims to be
            acc = _step(r, dtype, jit)
            assert bool(acc.violated) is want, (repr(r), repr(eps))
            assert bool(np.isnan(float(acc.t_violation))) is (not want)
            # margin_min = min(b - eps, eps + a) is exactly 0 on a bound, > 0 inside
            assert (float(acc.margin_min(_bounds(dtype))) <= 0.0) is want


@pytest.mark.parametrize("dtype", DTYPES)
def test_init_sets_violated_exactly_on_the_range_bounds(dtype):
    with jax.enable_x64(dtype == np.float64):
        bounds = _bounds(dtype)
        for r, want in _range_cases(dtype):
            _exact_eps(r, dtype)
            acc = metrics.init(jnp.asarray(r, dtype), bounds, jnp.zeros((), dtype))
            assert bool(acc.violated) is want, repr(r)


@pytest.mark.parametrize("dtype", DTYPES)
def test_update_with_a_strict_comparison_misses_the_bounds(dtype, monkeypatch):
    monkeypatch.setattr(metrics, "_outside", _strict_outside)
    with jax.enable_x64(dtype == np.float64):
        rd = dtype(8.0)
        for r in (rd - dtype(5.0), rd + dtype(15.0)):
            assert not bool(_step(r, dtype, jit=False).violated)


@pytest.mark.xfail(strict=True, reason=(
    "known, conservative: r = nextafter(r_d - a, +inf) lies strictly inside r_T < r, but "
    "eps = r - r_d is a tie that rounds (to even) onto -a, so it counts as a violation"))
@pytest.mark.parametrize("dtype", DTYPES)
def test_r_one_ulp_inside_lower_range_bound_rounds_onto_it(dtype):
    with jax.enable_x64(dtype == np.float64):
        rd, a = dtype(8.0), dtype(5.0)
        r = np.nextafter(rd - a, rd)
        assert not bool(_step(r, dtype, jit=False).violated)
