"""Shared pieces of the peers: parameters as NumPy arrays, the initial state, the random draw.

``pack(params)`` turns a batch of :class:`jaxguide.model.params.EngagementParams`
(leaves ``(B,)`` / ``(B, 3)``) into a dict of float64 NumPy arrays in
structure-of-arrays layout (scalars ``(B,)``, 3-vectors ``(3, B)``), the
layout every peer uses.  ``uniform_draw`` is the exact NumPy twin of
:func:`jaxguide.sim.simulate.uniform_draw`, so peers fly the same maneuvers.
"""

from __future__ import annotations

import numpy as np

M1, M2, GOLDEN = 0x7FEB352D, 0x846CA68B, 0x9E3779B9
METRICS = ("eps_min", "eps_max", "eps_final", "margin_min", "r_min", "effort")

SCALARS = ("K1", "K2", "K_v", "w1", "w2", "phi", "a", "b", "r_d", "V_d",
           "a_lat_max", "a_r_max", "D_min", "body_hold", "rand_hold", "period")
VECTORS = ("sin_amp", "sin_omega", "sin_phase", "body_amax", "body_bias",
           "amp", "omega", "phase", "rand_amp")


def pack(params, dtype=np.float64) -> dict:
    """Batched EngagementParams -> dict of NumPy arrays (scalars (B,), vectors (3, B))."""
    g, bd, lim, tg, ds = params.gains, params.bounds, params.limits, params.target, params.disturbance
    f = lambda x: np.asarray(x, dtype=dtype)  # noqa: E731
    v = lambda x: np.ascontiguousarray(np.asarray(x, dtype=dtype).T)  # noqa: E731
    out = dict(K1=f(g.K1), K2=f(g.K2), K_v=f(g.K_v), w1=f(g.w1), w2=f(g.w2), phi=f(g.phi),
               a=f(bd.a), b=f(bd.b), r_d=f(bd.r_d), V_d=f(bd.V_d),
               a_lat_max=f(lim.a_lat_max), a_r_max=f(lim.a_r_max), D_min=f(lim.D_min),
               body_hold=f(tg.body_hold), rand_hold=f(ds.rand_hold),
               period=np.asarray(params.guidance_period_steps, dtype=np.int64).astype(dtype),
               sin_amp=v(tg.sin_amp), sin_omega=v(tg.sin_omega), sin_phase=v(tg.sin_phase),
               body_amax=v(tg.body_amax), body_bias=v(tg.body_bias),
               amp=v(ds.amp), omega=v(ds.omega), phase=v(ds.phase), rand_amp=v(ds.rand_amp))
    return out


def initial_state(params, dtype=np.float64):
    """(p_P, v_P, p_T, v_T), each (3, B), as :func:`jaxguide.model.engagement.initial_state`."""
    from jaxguide.model import engagement
    from jaxguide.sim import simulate as integrate

    s = engagement.initial_state(integrate.to_soa(params))
    return tuple(np.array(x, dtype=dtype) for x in s)


def key_words(keys):
    """(k0, k1) uint32 arrays of a batch of raw PRNG keys (B, 2)."""
    k = np.asarray(keys).astype(np.uint32)
    return k[..., 0], k[..., 1]


@np.errstate(over="ignore")
def _mix32(x):
    x = np.array(x, dtype=np.uint32)
    x ^= x >> np.uint32(16)
    x *= np.uint32(M1)
    x ^= x >> np.uint32(15)
    x *= np.uint32(M2)
    x ^= x >> np.uint32(16)
    return x


@np.errstate(over="ignore")
def stream_key(k0, k1, stream: int):
    return _mix32(np.asarray(k0, np.uint32) ^ _mix32(np.asarray(k1, np.uint32)
                                                   + np.uint32(((stream + 1) * GOLDEN) & 0xFFFFFFFF)))


@np.errstate(over="ignore")
def uniform_draw(skey, seg, dtype=np.float64):
    """(3, B) uniform draw in (-1, 1): bit-identical to jaxguide.sim.simulate.uniform_draw."""
    h = _mix32(np.asarray(skey, np.uint32) ^ _mix32(np.asarray(seg).astype(np.int64).astype(np.uint32)))
    out = []
    for c in range(3):
        hc = _mix32(h + np.uint32((c * GOLDEN) & 0xFFFFFFFF)) if c else _mix32(h)
        j = (hc >> np.uint32(8)).astype(np.int64) - (1 << 23)
        out.append((j.astype(dtype) + 0.5) * 2.0 ** -23)
    return np.stack(out)


def segment_index(k, dt, hold):
    return np.floor((k + 0.5) * dt / hold).astype(np.int64)
