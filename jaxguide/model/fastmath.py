"""Vectorizable sin / cos for the simulator's hot path.

XLA's CPU backend lowers ``sin`` and ``cos`` to scalar libm calls (about
7 ns an element here, against ~1 ns for a fused multiply-add loop), and the
step evaluates a dozen of them per engagement (the MT target's sinusoidal
velocity at each RK4 stage, the P-Uncertain disturbance).  These versions are
plain arithmetic, so XLA fuses and vectorizes them with the rest of the step.

Method (Cephes ``sinf``/``cosf`` and ``sin``/``cos``): Cody–Waite reduction
``x = k·π/2 + r`` with π/2 split in three parts, then minimax polynomials on
``|r| ≤ π/4`` chosen by ``k mod 4``.  Error: ≤ 2 ulp of the result for
``|x| ≤ 8192`` in float32 and ``|x| ≤ 1e8`` in float64 (tests/test_bench_peers.py
checks it against ``numpy.sin``/``cos``).  Beyond that the reduction loses
accuracy gradually — but there the argument ``ω t + φ`` itself already carries
a rounding error of ``|x|·ε`` that is larger.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

_TWO_OVER_PI = 0.63661977236758134308

# π/2 = P1 + P2 + P3, with P1, P2 short enough that k·P1, k·P2 are exact.
_P32 = (1.5703125, 4.837512969970703125e-4, 7.54978995489188216e-8)
_P64 = (1.57079625129699707031e0, 7.54978941586159635335e-8, 5.39030285815811905290e-15)

# Cephes minimax coefficients on [-π/4, π/4].
_SIN32 = (-1.9515295891e-4, 8.3321608736e-3, -1.6666654611e-1)
_COS32 = (2.443315711809948e-5, -1.388731625493765e-3, 4.166664568298827e-2)
_SIN64 = (1.58962301576546568060e-10, -2.50507477628578072866e-8, 2.75573136213857245213e-6,
          -1.98412698295895385996e-4, 8.33333333332211858878e-3, -1.66666666666666307295e-1)
_COS64 = (-1.13585365213876817300e-11, 2.08757008419747316778e-9, -2.75573141792967388112e-7,
          2.48015872888517045348e-5, -1.38888888888730564116e-3, 4.16666666666665929218e-2)


def _poly(z, coeffs):
    acc = jnp.full_like(z, coeffs[0])
    for c in coeffs[1:]:
        acc = acc * z + c
    return acc


def _kernels(x):
    """(sin r, cos r, k mod 4) for the reduced argument of x."""
    f64 = jnp.asarray(x).dtype == jnp.float64
    p1, p2, p3 = _P64 if f64 else _P32
    k = jnp.round(x * _TWO_OVER_PI)
    r = ((x - k * p1) - k * p2) - k * p3
    z = r * r
    s = r + r * z * _poly(z, _SIN64 if f64 else _SIN32)
    c = 1.0 - 0.5 * z + z * z * _poly(z, _COS64 if f64 else _COS32)
    q = k.astype(jnp.int32) & 3
    return s, c, q


def sin(x):
    """sin(x), elementwise, with no libm call (see module docstring for accuracy)."""
    x = jnp.asarray(x, dtype=jnp.result_type(x, float))
    s, c, q = _kernels(x)
    v = jnp.where((q & 1) == 1, c, s)
    return jnp.where(q >= 2, -v, v)


def cos(x):
    """cos(x), elementwise, with no libm call (see module docstring for accuracy)."""
    x = jnp.asarray(x, dtype=jnp.result_type(x, float))
    s, c, q = _kernels(x)
    v = jnp.where((q & 1) == 1, s, c)
    return jnp.where((q == 1) | (q == 2), -v, v)


def reference_error(dtype=np.float32, n=200_001, span=8192.0):
    """Max |fast − numpy| over a grid of [−span, span] (for tests and the benchmark notes)."""
    x = np.linspace(-span, span, n).astype(dtype)
    xs = x.astype(np.float64)
    es = float(np.max(np.abs(np.asarray(sin(jnp.asarray(x)), np.float64) - np.sin(xs))))
    ec = float(np.max(np.abs(np.asarray(cos(jnp.asarray(x)), np.float64) - np.cos(xs))))
    return max(es, ec)
