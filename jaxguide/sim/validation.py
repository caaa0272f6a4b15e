"""Host-side input checks, run before anything is traced.

Errors are :class:`InputError` (a ``ValueError``, defined JAX-free in
:mod:`jaxguide.sim.errors` and re-exported here) with a one-line message
that names the field and its allowed range; the CLI prints it and exits with
status 2.  Conditions the paper only calls *sufficient* (the K2 bound, V_d
above the target's top speed) are warnings, not errors.  Arrays may be
batched: every element is checked and the first offending index is named.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from jaxguide.model import theory
from jaxguide.model.names import INTEGRATORS, LAWS, SENSOR_CHOICES
from jaxguide.model.params import HOLD_CHOICES, LAG_CHOICES, PLANT_MODELS, EngagementParams, SimConfig
# Re-exported: the errors and pure-Python checks live JAX-free in errors.py (fast CLI errors).
from jaxguide.sim.errors import (MAX_STEPS, GuaranteeWarning, InputError,  # noqa: F401
                                 available_memory, check_memory, guidance_period_steps, n_steps)


def _where(bad):
    idx = np.argwhere(np.atleast_1d(bad))
    return "" if bad.ndim == 0 else f" (first at index {tuple(int(i) for i in idx[0])})"


def _check(name, value, ok, allowed, allow_inf=False):
    v = np.asarray(value, dtype=float)
    nonfinite = ~np.isfinite(v) if not allow_inf else np.isnan(v)
    if nonfinite.any():
        raise InputError(f"{name}: must be a finite number{_where(nonfinite)}; allowed: {allowed}")
    bad = ~ok(v)
    if bad.any():
        shown = v[tuple(np.argwhere(np.atleast_1d(bad))[0])] if v.ndim else v
        raise InputError(f"{name}: {float(shown):g} is out of range{_where(bad)}; allowed: {allowed}")


def validate_config(config: SimConfig) -> None:
    """Check the static configuration."""
    if not (isinstance(config.dt, (int, float)) and math.isfinite(config.dt) and config.dt > 0):
        raise InputError(f"dt: {config.dt!r} is out of range; allowed: dt > 0 s")
    if not 1 <= int(config.n_steps) <= MAX_STEPS:
        raise InputError(f"tf: gives {config.n_steps} steps; allowed: 1 <= tf / dt <= {MAX_STEPS}")
    if config.integrator not in INTEGRATORS:
        raise InputError(f"integrator: unknown {config.integrator!r}; allowed: {', '.join(INTEGRATORS)}")
    if config.law not in LAWS:
        raise InputError(f"law: unknown {config.law!r}; allowed: {', '.join(LAWS)}")
    if getattr(config, "hold", "inertial") not in HOLD_CHOICES:
        raise InputError(f"hold: unknown {config.hold!r}; allowed: {', '.join(HOLD_CHOICES)}")
    if getattr(config, "lag", "vector") not in LAG_CHOICES:
        raise InputError(f"lag: unknown {config.lag!r}; allowed: {', '.join(LAG_CHOICES)}")
    if config.save_stride is not None and int(config.save_stride) < 1:
        raise InputError(f"save_stride: {config.save_stride} is out of range; allowed: >= 1")
    if not 0.0 < config.ss_fraction <= 1.0:
        raise InputError(f"ss_fraction: {config.ss_fraction} is out of range; allowed: (0, 1]")
    if getattr(config, "plant", "kinematic") not in PLANT_MODELS:
        raise InputError(f"plant: unknown {config.plant!r}; allowed: {', '.join(PLANT_MODELS)}")
    if getattr(config, "sensors", "truth") not in SENSOR_CHOICES:
        raise InputError(f"sensors: unknown {config.sensors!r}; allowed: {', '.join(SENSOR_CHOICES)}")
    if int(getattr(config, "delay_max", 0)) < 0:
        raise InputError(f"delay_max: {config.delay_max} is out of range; allowed: >= 0")


def validate(params: EngagementParams, config: SimConfig, warn: bool = True) -> None:
    """Check an engagement (or a batch of them) before simulation.

    Raises:
        InputError: naming the first invalid field.
    """
    validate_config(config)
    g, bd, lim, ic = params.gains, params.bounds, params.limits, params.init
    pos = "> 0"
    for name, val in (("K1", g.K1), ("K2", g.K2), ("K_v", g.K_v), ("w1", g.w1), ("w2", g.w2),
                      ("a", bd.a), ("b", bd.b), ("V_d", bd.V_d), ("r_d", bd.r_d)):
        _check(name, val, lambda v: v > 0, pos)
    bad = np.asarray(bd.a) > np.asarray(bd.r_d)
    if bad.any():
        raise InputError(f"a: exceeds r_d{_where(bad)}; allowed: 0 < a <= r_d "
                         "(the threat radius r_T = r_d - a must be >= 0)")
    _check("phi", g.phi, lambda v: v >= 0, ">= 0 m/s (0 = exact sign)")
    _check("a_lat_max", lim.a_lat_max, lambda v: v > 0, "> 0 m/s^2 or inf", allow_inf=True)
    _check("a_r_max", lim.a_r_max, lambda v: v > 0, "> 0 m/s^2 or inf", allow_inf=True)
    _check("D_min", lim.D_min, lambda v: v > 0, "> 0")
    ps = getattr(params, "plant_spec", None)
    if ps is not None and getattr(config, "plant", "kinematic") != "kinematic":
        _check("tau", ps.tau, lambda v: v >= 0, ">= 0 s")
        _check("tau2", ps.tau2, lambda v: v >= 0, ">= 0 s")
        _check("mass", ps.mass, lambda v: v > 0, "> 0 kg")
        _check("thrust_weight", ps.thrust_weight, lambda v: v > 1, "> 1 (must lift its weight)")
        _check("tilt_max", ps.tilt_max, lambda v: (v > 0) & (v < np.pi / 2), "(0, pi/2) rad")
        _check("att_p", ps.att_p, lambda v: v > 0, "> 0 1/s or inf", allow_inf=True)
        _check("rate_bw", ps.rate_bw, lambda v: v > 0, "> 0 rad/s or inf", allow_inf=True)
        _check("att_rate_max", ps.att_rate_max, lambda v: v > 0, "> 0 rad/s or inf", allow_inf=True)
        _check("thr_max", ps.thr_max, lambda v: (v > 0) & (v <= 1), "(0, 1] of the max thrust")
        _check("thr_min", ps.thr_min, lambda v: (v >= 0) & (v < np.asarray(ps.thr_max)),
               "[0, thr_max) of the max thrust")
        _check("acc_decouple", ps.acc_decouple, lambda v: (v == 0) | (v == 1), "0 or 1")
        _check("jerk_max", ps.jerk_max, lambda v: v > 0, "> 0 m/s^3 or inf", allow_inf=True)
    if ps is not None:
        bad = np.asarray(ps.delay) > int(getattr(config, "delay_max", 0))
        if np.any(bad):
            raise InputError(f"delay: exceeds SimConfig.delay_max = {config.delay_max}{_where(bad)}; "
                             "allowed: 0 <= delay <= delay_max")
    _check("r0", ic.r0, lambda v: v > 0, "> 0 m")
    _check("V_P0", ic.V_P0, lambda v: v > 0, "> 0 m/s")
    for name, val in (("p_P0", ic.p_P0), ("theta0", ic.theta0), ("psi0", ic.psi0),
                      ("gamma_P0", ic.gamma_P0), ("chi_P0", ic.chi_P0)):
        _check(name, val, lambda v: np.ones_like(v, bool), "any finite value")
    eps0 = np.asarray(ic.r0) - np.asarray(bd.r_d)
    a, b = np.asarray(bd.a), np.asarray(bd.b)
    bad = ~((eps0 > -a) & (eps0 < b))
    if bad.any():
        i = tuple(np.argwhere(np.atleast_1d(bad))[0]) if bad.ndim else ()
        e, lo, hi = (float(np.broadcast_to(x, bad.shape)[i]) for x in (eps0, -a, b))
        raise InputError(f"r0: initial range error eps(0) = r0 - r_d = {e:g} m{_where(bad)}; "
                         f"allowed: -a < eps(0) < b, i.e. {lo:g} < eps(0) < {hi:g} m")
    t, d = params.target, params.disturbance
    for name, val in (("target.V_T0", t.V_T0), ("target.gamma_T0", t.gamma_T0),
                      ("target.chi_T0", t.chi_T0), ("target.v_offset", t.v_offset),
                      ("target.sin_amp", t.sin_amp), ("target.sin_omega", t.sin_omega),
                      ("target.sin_phase", t.sin_phase), ("target.body_bias", t.body_bias),
                      ("disturbance.amp", d.amp), ("disturbance.omega", d.omega),
                      ("disturbance.phase", d.phase)):
        _check(name, val, lambda v: np.ones_like(v, bool), "any finite value")
    _check("target.body_amax", t.body_amax, lambda v: v >= 0, ">= 0 m/s^2 per channel")
    _check("target.body_hold", t.body_hold, lambda v: v > 0, "> 0 s")
    _check("disturbance.rand_amp", d.rand_amp, lambda v: v >= 0, ">= 0 m/s^2 per channel")
    _check("disturbance.rand_hold", d.rand_hold, lambda v: v > 0, "> 0 s")
    _check("guidance_period_steps", params.guidance_period_steps, lambda v: v >= 1,
           ">= 1 step (guidance_dt must be a positive multiple of dt)")
    needs_random = (np.asarray(t.body_amax) > 0).any() or (np.asarray(d.rand_amp) > 0).any()
    if needs_random and not config.random_inputs:
        raise InputError("random_inputs: target.body_amax or disturbance.rand_amp is > 0 but "
                         "SimConfig.random_inputs is False; allowed: set random_inputs=True")
    if warn:
        _warn_guarantees(params)
        _warn_step(params, config)


def _warn_step(params: EngagementParams, config: SimConfig) -> None:
    """Warn where the study's step cannot resolve the initial conditions (the step-size rule
    of :func:`jaxguide.model.theory.initial_step_rate`)."""
    b, init = params.bounds, params.init
    rate = theory.initial_step_rate(np.asarray(params.gains.K1), np.asarray(b.a), np.asarray(b.b),
                                    np.asarray(init.r0) - np.asarray(b.r_d), config.dt)
    bad = np.asarray(rate) > 1.0
    if np.any(bad):
        warnings.warn(f"sim.dt: {config.dt:g} s does not resolve the initial conditions of "
                      f"{int(np.sum(bad))} engagement(s): the sliding dynamics between r_d and "
                      f"r(0) reach dt*|alpha'| = {np.max(rate):.3g} (step-size rule: dt |alpha'| "
                      "< 2 decaying, <= 1 growing, up to 2 K1 c^4 at the barrier; "
                      "theory.initial_step_rate); their verdicts are refined (sim.refine)",
                      GuaranteeWarning, stacklevel=3)


def _warn_guarantees(params: EngagementParams) -> None:
    """Warn where the paper's sufficient conditions are not met."""
    if not np.all(theory.k2_condition_met(params, printed=True)):
        bound = np.max(theory.k2_threshold(params))
        warnings.warn(f"K2: {theory.K2_CONDITION} is not met for some engagements (Δ̄ up to "
                      f"{bound:.3g} m/s^2); the barrier guarantee is not proven there",
                      GuaranteeWarning, stacklevel=3)
    vmax = theory.target_speed_bound(params)
    if np.any(np.asarray(params.bounds.V_d) <= vmax):
        warnings.warn(f"V_d: not above the target's top speed ({np.max(vmax):g} m/s) for some "
                      "engagements; the paper assumes V_d > sup V_T", GuaranteeWarning, stacklevel=3)
