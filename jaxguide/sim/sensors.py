"""Sensor models: noisy range/LOS measurements, an alpha-beta filter, measurement delay.

Selected statically by ``SimConfig.sensors`` and ``SimConfig.delay_max``;
their parameters are leaves of :class:`~jaxguide.model.params.PlantSpec`.
With ``sensors="truth"`` and no delay the law sees the true geometry and this
module is not entered.  The estimator's state rides in the fourth element of
the scan carry, ``ext`` (keys ``x``, ``v``, ``buf``), next to the plant's
(:mod:`jaxguide.sim.hifi`).

Sensors (all plants)
    ``sensors="filtered"``: at each guidance instant the range and LOS angles
    are measured with bounded uniform noise (``noise_r``, ``noise_ang``;
    stream 2 of the engagement key, one draw per guidance sample), turned into
    a measured relative position z = r_m X_L(θ_m, ψ_m), and an alpha-beta
    filter on the Cartesian relative position (period T = guidance period)
        x̂⁻ = x̂ + T v̂,  e = z − x̂⁻,  x̂ = x̂⁻ + α e,  v̂ = v̂ + (β/T) e
    gives r̂ = |x̂|, ṙ̂ = v̂·X̂_L and the LOS-normal term |v̂ ⊥ X̂_L|²/r̂ the law
    needs (track initialized at t = 0 with the true relative state, the
    hand-over).  The own velocity (V_P, and its direction against the
    estimated LOS) is the navigation solution, taken as exact.
    ``delay_max > 0``: measurements pass a ring buffer of that static length
    and the law uses the one ``PlantSpec.delay`` guidance periods old (no
    prediction).  With ``sensors="truth"`` the delayed measurement is the
    true relative position and velocity.

Default gains (``PlantSpec.make``): noise off (set per study, e.g. 0.1 m /
0.5° for UWB / vision), α = 0.5, β = 0.2, close to the Benedict–Bordner relation
β = α²/(2 − α) (= 0.167 at α = 0.5; Benedict & Bordner 1962).  (Kalata's 1984 tracking index
Λ gives a different relation, the steady-state Kalman gains of a white-acceleration model;
it is not used here.)

Lag on an orbit.  The filter is unbiased only for constant relative velocity.  On a circular
orbit the relative position accelerates by V²/r toward the target, and an α-β filter under a
constant acceleration A settles with the biases
    v̂ − v = −(2α − β)/(2β) · A T,   x̂ − x = −(1 − α)/β · A T²
so the law sees the range opening at ṙ̂ − ṙ = (2α − β)/(2β) · (V²/r) T and r̂ − r =
(1 − α)/β · (V²/r) T²: at the defaults and 20 Hz, 0.31 m/s and 0.02 m on the ST/CVT orbit
(V = 5 m/s, r = 8 m), 0.53 m/s and 0.03 m on MT's (8 m/s, 12 m) — a range-rate error of the
order of the boundary layer φ, not modelled away (``tests/test_sitl.py`` checks the ṙ̂ bias).
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxguide.model import frames
from jaxguide.model.engagement import EngagementState, geometry
from jaxguide.model.frames import norm
from jaxguide.model.params import EngagementParams, PlantSpec, SimConfig
from jaxguide.sim.draws import stream_key, uniform_draw


def measure(p_rel, spec: PlantSpec, u):
    """Noisy relative position from range and LOS angles (u: uniform draw in (−1, 1)³)."""
    r = norm(p_rel)
    theta = jnp.arcsin(jnp.clip(p_rel[2] / jnp.where(r > 0, r, 1.0), -1.0, 1.0))
    psi = jnp.arctan2(p_rel[1], p_rel[0])
    r_m = r + spec.noise_r * u[0]
    return r_m * frames.los_direction(theta + spec.noise_ang * u[1], psi + spec.noise_ang * u[2])


def alpha_beta(x, v, z, T, spec: PlantSpec):
    """One alpha-beta filter update with period T (per element)."""
    xp = x + T * v
    e = z - xp
    return xp + spec.ab_alpha * e, v + (spec.ab_beta / T) * e


def inputs_from(p_rel, v_rel, v_P):
    """Geometry (LOS frame, own direction, law inputs) from a relative position/velocity."""
    zero = jnp.zeros_like(p_rel)
    return geometry(EngagementState(zero, v_P, p_rel, v_P + v_rel))


def uses_estimate(config: SimConfig) -> bool:
    """Whether the law sees an estimate (filtered or delayed measurements) instead of the truth."""
    return config.sensors == "filtered" or int(config.delay_max) > 0


def sensor_carry(s0: EngagementState, params: EngagementParams, config: SimConfig) -> dict:
    """Initial estimator state: the true relative state at t = 0 (the hand-over),
    and the delay buffer filled with it."""
    filtered, L = config.sensors == "filtered", int(config.delay_max)
    p_rel0, v_rel0 = s0.p_T - s0.p_P, s0.v_T - s0.v_P
    ext0 = {}
    if filtered or L:
        ext0["x"], ext0["v"] = p_rel0, v_rel0      # estimate (or delayed truth) in use
    if L:
        ext0["buf"] = jnp.broadcast_to(jnp.concatenate([p_rel0, v_rel0])[None],
                                       (L + 1,) + (6,) + jnp.shape(params.bounds.r_d))
    return ext0


def delay_line(meas, buf, update, sample, delay, L: int):
    """Ring buffer of ``L + 1`` measurements: store ``meas`` at a guidance instant
    (``update``), read the one ``min(delay, L)`` samples old.  Returns ``(read, buf)``."""
    idx = jnp.arange(L + 1).reshape((L + 1,) + (1,) * (meas.ndim))
    slot = sample % (L + 1)
    buf = jnp.where(update & (idx == slot), meas[None], buf)
    read = (sample - jnp.minimum(delay, L)) % (L + 1)
    return jnp.sum(jnp.where(idx == read, buf, 0.0), axis=0), buf


def make_estimator(k0, k1, params: EngagementParams, config: SimConfig):
    """``estimate(k, s, ext) -> (g_law, ext)``: the geometry the law sees at step k.

    Measures at each guidance instant (noisy when ``sensors="filtered"``, else the
    truth), delays through :func:`delay_line` when ``delay_max > 0``, filters
    with :func:`alpha_beta` when filtered, and holds the estimate in between.
    """
    spec, period = params.plant_spec, params.guidance_period_steps
    filtered, L = config.sensors == "filtered", int(config.delay_max)
    T_g = period.astype(jnp.result_type(float)) * config.dt
    skey_N = stream_key(k0, k1, 2)

    def estimate(k, s: EngagementState, ext: dict):
        ext = dict(ext)
        update = (k % period) == 0
        sample = k // period
        p_rel, v_rel = s.p_T - s.p_P, s.v_T - s.v_P
        zmeas = measure(p_rel, spec, uniform_draw(skey_N, sample)) if filtered else p_rel
        meas = jnp.concatenate([zmeas, v_rel])
        if L:
            meas, ext["buf"] = delay_line(meas, ext["buf"], update, sample, spec.delay, L)
        if filtered:
            x_new, v_new = alpha_beta(ext["x"], ext["v"], meas[:3], T_g, spec)
            x_new = jnp.where(k == 0, ext["x"], x_new)
            v_new = jnp.where(k == 0, ext["v"], v_new)
        else:
            x_new, v_new = meas[:3], meas[3:]
        ext["x"] = jnp.where(update, x_new, ext["x"])
        ext["v"] = jnp.where(update, v_new, ext["v"])
        return inputs_from(ext["x"], ext["v"], s.v_P), ext

    return estimate
