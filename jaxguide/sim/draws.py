"""Counter-based random draws and the per-engagement key convention.

Every random input of an engagement (target maneuver, disturbance, sensor
noise, gusts) is a pure function of the engagement's key, a stream number and
the index of the piecewise-constant segment holding the current step, so an
engagement computes the same numbers whatever batch, chunk or device it runs
in.  The key of engagement ``id`` of a study with seed ``s`` is
``fold_in(key(s), id)`` (:func:`engagement_keys`), the one place that
convention is written.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def engagement_keys(root, ids):
    """Keys ``fold_in(root, id)`` of engagements ``ids``; ``root`` a seed (int) or a PRNG key.

    Works on the host and inside ``jit`` (``ids`` an int32 array there).
    """
    if isinstance(root, (int, np.integer)):
        root = jax.random.key(int(root))
    ids = jnp.asarray(np.asarray(ids) if not isinstance(ids, jax.Array) else ids, jnp.int32)
    return jax.vmap(lambda i: jax.random.fold_in(root, i))(ids)


_M1 = 0x7FEB352D   # lowbias32 multipliers (C. Wellons, "hash prospector")
_M2 = 0x846CA68B
_GOLDEN = 0x9E3779B9


def _mix32(x):
    """A 32-bit integer finalizer (bijective, full avalanche); uint32 in and out."""
    x = x ^ (x >> 16)
    x = x * jnp.uint32(_M1)
    x = x ^ (x >> 15)
    x = x * jnp.uint32(_M2)
    return x ^ (x >> 16)


def key_words(key):
    """The two uint32 words of a PRNG key (a raw ``uint32[..., 2]`` or a typed key)."""
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    key = jnp.asarray(key).astype(jnp.uint32)
    return key[..., 0], key[..., 1]


def stream_key(k0, k1, stream: int):
    """Per-engagement, per-stream 32-bit seed of :func:`uniform_draw` (loop-invariant)."""
    return _mix32(k0 ^ _mix32(k1 + jnp.uint32((stream + 1) * _GOLDEN & 0xFFFFFFFF)))


def uniform_draw(skey, seg):
    """Uniform draw in (−1, 1)³ (component axis first), a pure function of (stream key, segment).

    Counter-based: ``h_c = mix(mix(skey ^ mix(seg)) + c·φ)`` for channel c,
    with ``mix`` the lowbias32 finalizer and φ the golden-ratio constant; the
    top 24 bits give ``u = (j − 2²³ + ½) 2⁻²³``, exact and symmetric in both
    float32 and float64 (so f32 and f64 runs draw the same maneuver).  Not a
    cryptographic generator; about 60 integer operations per step instead of
    the ~10 rolled threefry rounds of ``fold_in`` + ``uniform``.
    """
    h = _mix32(skey ^ _mix32(jnp.asarray(seg).astype(jnp.uint32)))
    fdt = jnp.result_type(float)
    out = []
    for c in range(3):
        hc = _mix32(h + jnp.uint32(c * _GOLDEN & 0xFFFFFFFF)) if c else _mix32(h)
        j = (hc >> 8).astype(jnp.int32) - (1 << 23)
        out.append((j.astype(fdt) + 0.5) * (2.0 ** -23))
    return jnp.stack(out)


def segment_index(k, dt, hold):
    """Index of the ``hold``-s segment holding step k (piecewise constant on the step grid)."""
    return jnp.floor((k.astype(jnp.result_type(float)) + 0.5) * dt / hold).astype(jnp.int32)


def profile_draw(profile, k, n_steps: int, K: int):
    """Row ``seg = floor((k + ½) K / n_steps)`` (clipped to [0, K−1]) of a ``(K, 3, *batch)``
    profile: K equal segments of the run, integer arithmetic (exact on the step grid)."""
    seg = jnp.clip(((2 * k + 1) * K) // (2 * n_steps), 0, K - 1)
    return jax.lax.dynamic_index_in_dim(profile, seg, axis=0, keepdims=False)
