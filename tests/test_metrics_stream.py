"""The streaming metrics that are derived, not carried, equal their definition bit for bit.

``violated`` (any sample outside (−a, b)) is read from ``t_violation``, and ``margin_min``
(min over the samples of min(b − ε, ε + a)) from ``eps_min``/``eps_max``
(:class:`jaxguide.model.metrics.Accumulator`).  Checked against a plain NumPy fold of the
same samples in the same dtype: samples inside and outside the bounds, on a bound, a
non-finite state inside the set, and inactive padding steps.  The fold stops at the first
sample outside the set (included) or the first non-finite one (excluded): nothing after
either counts, and a violation is never non-finite.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxguide.model import metrics
from jaxguide.model.guidance import Command
from jaxguide.model.params import Bounds


def _fold(rs, active, dtype):
    """finalize(init(rs[0]) then update(rs[k]) for k ≥ 1), jitted as one scan."""
    bounds = Bounds.make()
    z = jnp.zeros((), dtype)
    cmd = Command(z, z, z, z, z, z, jnp.ones((), dtype))

    def step(acc, x):
        k, r, act = x
        t = (k + 1).astype(dtype) * 0.5
        return metrics.update(acc, t, r, z, cmd, bounds, 0.5, jnp.asarray(False), act,
                              rdot=z, speeds=z + 1, turn=z, K1=z), None

    @jax.jit
    def run(rs, active):
        acc0 = metrics.init(rs[0], bounds, z)
        ks = jnp.arange(len(rs) - 1)
        acc, _ = jax.lax.scan(step, acc0, (ks, rs[1:], active[1:]))
        return metrics.finalize(acc, bounds, 0.5)

    return run(jnp.asarray(rs, dtype), jnp.asarray(active)), bounds


def _reference(rs, active, dtype):
    """margin_min, violated, the sample time of the crossing, nonfinite by definition
    (NumPy, the same dtype)."""
    a, b, rd = dtype(5.0), dtype(15.0), dtype(8.0)
    margin, violated, t_v, nonfinite = None, False, np.nan, False
    for k, (r, act) in enumerate(zip(rs, active)):
        eps = dtype(r) - rd
        if k and not act:
            continue
        if not np.isfinite(eps):
            nonfinite = True
            break
        m = min(b - eps, eps + a)
        margin = m if margin is None else min(margin, m)
        if eps <= -a or eps >= b:
            violated, t_v = True, 0.5 * k
            break
    return margin, violated, t_v, nonfinite


@pytest.mark.parametrize("dtype", (np.float32, np.float64))
@pytest.mark.parametrize("case", ("inside", "violating", "on_bound", "nonfinite",
                                  "violating_then_nan", "padded"))
def test_derived_metrics_equal_their_definition(dtype, case):
    rng = np.random.default_rng(7)
    rs = (8.0 + rng.uniform(-4.9, 14.9, 200)).astype(dtype)
    active = np.ones(len(rs), bool)
    if case == "violating":
        rs[[40, 90]] = dtype(2.0), dtype(30.0)
    if case == "on_bound":
        rs[55] = dtype(23.0)                 # ε = b exactly: a violation, margin 0
    if case == "nonfinite":
        rs[120] = np.nan                     # inside the set, then NaN: frozen there
        rs[150] = dtype(-50.0)               # after the NaN: must not count
    if case == "violating_then_nan":
        rs[70], rs[120] = dtype(1.0), np.nan  # a violation stops the run: never non-finite
    if case == "padded":
        active[180:] = False
        rs[190] = dtype(40.0)                # inactive: must not count
    with jax.enable_x64(dtype == np.float64):
        m, _ = _fold(rs, active, dtype)
        margin, violated, t_v, nonfinite = _reference(rs, active, dtype)
        assert np.asarray(m["margin_min"]).dtype == dtype
        assert float(m["margin_min"]) == float(margin)            # bit for bit
        assert bool(m["violated"]) is violated
        if violated:    # interpolated inside the step that crossed: (t_k - dt, t_k]
            assert t_v - 0.5 < float(m["t_violation"]) <= t_v
        else:
            assert np.isnan(float(m["t_violation"]))
        assert bool(m["nonfinite"]) is nonfinite is (case == "nonfinite")
        if case == "on_bound":
            assert float(m["margin_min"]) == 0.0 and violated


@pytest.mark.parametrize("dtype", (np.float32, np.float64))
def test_crossing_time_is_the_root_of_the_hermite_interpolant(dtype):
    """ε(t) = 14 + (t − 3)³ / 10 (r_d = 8, b = 15) sampled every 0.5 s with its exact ṙ:
    the cubic Hermite interpolant is the cubic itself, so the crossing is its root
    t = 3 + 10^(1/3) = 5.154 s (between the samples at 5.0 and 5.5 s), not 5.5 s."""
    bounds = Bounds.make()
    z = jnp.zeros((), dtype)
    cmd = Command(z, z, z, z, z, z, jnp.ones((), dtype))
    ts = np.arange(0.0, 6.0, 0.5)
    eps, rdot = 14.0 + (ts - 3.0) ** 3 / 10, 0.3 * (ts - 3.0) ** 2
    with jax.enable_x64(dtype == np.float64):
        acc = metrics.init(jnp.asarray(8.0 + eps[0], dtype), bounds, z, jnp.asarray(rdot[0], dtype))
        for t, e, d in zip(ts[1:], eps[1:], rdot[1:]):
            acc = metrics.update(acc, jnp.asarray(t, dtype), jnp.asarray(8.0 + e, dtype), z, cmd,
                                 bounds, 0.5, jnp.asarray(False), rdot=jnp.asarray(d, dtype),
                                 speeds=z + 100, turn=z, K1=z)
        m = metrics.finalize(acc, bounds, 0.5)
    assert bool(m["violated"]) and float(m["eps_final"]) == pytest.approx(14.0 + 2.5 ** 3 / 10)
    tol = 1e-5 if dtype == np.float32 else 1e-12
    assert float(m["t_violation"]) == pytest.approx(3.0 + 10.0 ** (1 / 3), abs=tol)
