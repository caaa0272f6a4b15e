"""The streaming metrics that are derived, not carried, equal their definition bit for bit.

``violated`` (any sample outside (−a, b)) is read from ``t_violation``, and ``margin_min``
(min over the samples of min(b − ε, ε + a)) from ``eps_min``/``eps_max``
(:class:`jaxguide.model.metrics.Accumulator`).  Checked against a plain NumPy fold of the
same samples in the same dtype: samples inside and outside the bounds, on a bound, a
non-finite state (everything freezes from there) and inactive padding steps.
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
        return metrics.update(acc, t, r, z, cmd, bounds, 0.5, jnp.asarray(False), act), None

    @jax.jit
    def run(rs, active):
        acc0 = metrics.init(rs[0], bounds, z)
        ks = jnp.arange(len(rs) - 1)
        acc, _ = jax.lax.scan(step, acc0, (ks, rs[1:], active[1:]))
        return metrics.finalize(acc, bounds)

    return run(jnp.asarray(rs, dtype), jnp.asarray(active)), bounds


def _reference(rs, active, dtype):
    """margin_min, violated, t_violation by definition (NumPy, the same dtype)."""
    a, b, rd = dtype(5.0), dtype(15.0), dtype(8.0)
    margin, violated, t_v = None, False, np.nan
    for k, (r, act) in enumerate(zip(rs, active)):
        eps = dtype(r) - rd
        if k and not act:
            continue
        if not np.isfinite(eps):
            break
        m = min(b - eps, eps + a)
        margin = m if margin is None else min(margin, m)
        if (eps <= -a or eps >= b) and not violated:
            violated, t_v = True, 0.5 * k
    return margin, violated, t_v


@pytest.mark.parametrize("dtype", (np.float32, np.float64))
@pytest.mark.parametrize("case", ("inside", "violating", "on_bound", "nonfinite", "padded"))
def test_derived_metrics_equal_their_definition(dtype, case):
    rng = np.random.default_rng(7)
    rs = (8.0 + rng.uniform(-4.9, 14.9, 200)).astype(dtype)
    active = np.ones(len(rs), bool)
    if case == "violating":
        rs[[40, 90]] = dtype(2.0), dtype(30.0)
    if case == "on_bound":
        rs[55] = dtype(23.0)                 # ε = b exactly: a violation, margin 0
    if case == "nonfinite":
        rs[70], rs[120] = dtype(1.0), np.nan  # a violation, then NaN: frozen after it
        rs[150] = dtype(-50.0)               # after the NaN: must not count
    if case == "padded":
        active[180:] = False
        rs[190] = dtype(40.0)                # inactive: must not count
    with jax.enable_x64(dtype == np.float64):
        m, _ = _fold(rs, active, dtype)
        margin, violated, t_v = _reference(rs, active, dtype)
        assert np.asarray(m["margin_min"]).dtype == dtype
        assert float(m["margin_min"]) == float(margin)            # bit for bit
        assert bool(m["violated"]) is violated
        np.testing.assert_equal(float(m["t_violation"]), t_v)
        assert bool(m["nonfinite"]) is (case == "nonfinite")
        if case == "on_bound":
            assert float(m["margin_min"]) == 0.0 and violated
