"""Gains under automatic differentiation: their sensitivities, and gradient-guided tuning.

* :func:`gain_sensitivities`: ∂/∂θ of ``margin_min``, the soft margin and
  ``eps_ss`` for θ in (K1, K2, K_v, a, b, w1, w2) by ``jax.jacrev`` (or
  ``jax.jacfwd``), with central finite differences next to them;
* :func:`tune_gains`: Adam (``optax.adam``) *ascent* over log-gains of the
  batch soft-min margin, with an optional effort penalty.

The soft margin is :func:`jaxguide.analysis.worst_case.rollout`'s.  See
docs/differentiation.md for how the non-smooth parts behave under ``grad``.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from jaxguide.analysis.worst_case import ADAM, broadcast_params, rollout, with_profile
from jaxguide.model import metrics
from jaxguide.model.names import TUNE_NAMES
from jaxguide.model.params import EngagementParams, SimConfig
from jaxguide.sim import simulate as integrate
from jaxguide.sim.draws import key_words

GAIN_NAMES = ("K1", "K2", "K_v", "a", "b", "w1", "w2")


# ----------------------------------------------------------------------- sensitivities

def _with_gains(params: EngagementParams, vals: dict) -> EngagementParams:
    g = dataclasses.replace(params.gains, **{k: vals[k] for k in ("K1", "K2", "K_v", "w1", "w2")})
    b = dataclasses.replace(params.bounds, a=vals["a"], b=vals["b"])
    return params.replace(gains=g, bounds=b)


def gain_sensitivities(params: EngagementParams, config: SimConfig, temperature: float = 0.05,
                       names=GAIN_NAMES, fd_rel: float = 1e-5, check_fd: bool = True,
                       mode: str = "rev", checkpoint: bool = True, key=None) -> pd.DataFrame:
    """∂(margin_min, soft margin, eps_ss)/∂θ by reverse mode, with central differences.

    ``mode="fwd"`` uses forward mode instead (the same pathwise derivative;
    one tangent per parameter, cheaper to compile for the few parameters here;
    with the differences' evaluations in the same vmapped ``jvp``),
    ``checkpoint=False`` no ``jax.checkpoint`` on the step (faster to compile,
    more memory in reverse mode).  ``key``: the engagement's PRNG key for its random target
    and disturbance inputs (None: key 0).

    ``margin_min`` (a min over time) and ``eps_ss`` (a mean of |ε|) are
    differentiable almost everywhere; ``grad`` gives the derivative at the
    argmin sample / with sign(ε) (see docs/differentiation.md).  Use float64
    and a boundary layer (phi > 0) for a meaningful FD comparison.

    Columns: param, value, metric, grad, fd, abs_err, rel_err.
    """
    base = {k: (getattr(params.gains, k) if k in ("K1", "K2", "K_v", "w1", "w2")
                else getattr(params.bounds, k)) for k in GAIN_NAMES}

    def f(sub):
        vals = {**base, **sub}
        soft, m = rollout(_with_gains(params, vals), config, temperature, checkpoint=checkpoint,
                          words=None if key is None else key_words(key))
        return dict(margin_min=m["margin_min"], soft_margin=soft, eps_ss=m["eps_ss"])

    if mode not in ("rev", "fwd"):
        raise ValueError(f"mode: {mode!r}; allowed: rev, fwd")
    x0 = {k: base[k] for k in names}
    steps = {k: fd_rel * max(abs(float(x0[k])), 1e-3) for k in names}
    if mode == "fwd":
        jac, fp, fm = _forward_with_differences(f, x0, steps if check_fd else None)
    else:
        jf = jax.jit(f)
        jac = jax.jit(jax.jacrev(f))(x0)
        fp = {k: jf({**x0, k: x0[k] + steps[k]}) for k in names} if check_fd else None
        fm = {k: jf({**x0, k: x0[k] - steps[k]}) for k in names} if check_fd else None
    rows = []
    for k in names:
        for met in ("margin_min", "soft_margin", "eps_ss"):
            gval = float(jac[met][k])
            fd = float((fp[k][met] - fm[k][met]) / (2 * steps[k])) if check_fd else np.nan
            err = abs(gval - fd)
            rows.append(dict(param=k, value=float(x0[k]), metric=met, grad=gval, fd=fd,
                             abs_err=err, rel_err=err / max(abs(fd), 1e-12)))
    return pd.DataFrame(rows)


def _forward_with_differences(f, x0: dict, steps: dict | None):
    """``jacfwd(f)(x0)`` and ``f`` at x0 ± steps[k]·e_k, from one vmapped ``jvp``: f is traced
    (and compiled) once, where ``jacfwd`` plus a jitted ``f`` traced the simulator twice.

    Rows of the batch: x0 with each basis tangent (the Jacobian's columns), then (unless
    ``steps`` is None) x0 + h_k e_k and x0 − h_k e_k with a zero tangent (the central
    differences' evaluations).

    Returns:
        ``(jac, f_plus, f_minus)``: ``jac[metric][k]``; ``f_plus[k]``, ``f_minus[k]``: f's
        dicts (None without ``steps``).
    """
    names = list(x0)
    n = len(names)
    blocks = 1 if steps is None else 3
    sign = np.concatenate([np.zeros(n), np.ones(n), -np.ones(n)])[:blocks * n]
    row_of = np.tile(np.arange(n), blocks)
    dtype = {k: jnp.result_type(x0[k]) for k in names}
    h = steps or dict.fromkeys(names, 0.0)
    points = {k: (jnp.asarray(x0[k]) + sign * h[k] * (row_of == i)).astype(dtype[k])
              for i, k in enumerate(names)}
    tangents = {k: jnp.asarray(np.arange(blocks * n) == i, dtype[k]) for i, k in enumerate(names)}
    primal, tangent = jax.jit(jax.vmap(lambda x, t: jax.jvp(f, (x,), (t,))))(points, tangents)
    jac = {met: {k: v[i] for i, k in enumerate(names)} for met, v in tangent.items()}
    if steps is None:
        return jac, None, None
    f_plus = {k: {met: v[n + i] for met, v in primal.items()} for i, k in enumerate(names)}
    f_minus = {k: {met: v[2 * n + i] for met, v in primal.items()} for i, k in enumerate(names)}
    return jac, f_plus, f_minus


# ----------------------------------------------------------------------- gain tuning

def _set_gains(params: EngagementParams, vals: dict) -> EngagementParams:
    g = params.gains
    new = {k: jnp.broadcast_to(jnp.asarray(v, jnp.result_type(g.K1)), jnp.shape(getattr(g, k)))
           for k, v in vals.items()}
    return params.replace(gains=dataclasses.replace(g, **new))


def _tune_batch(params: EngagementParams, units=None) -> EngagementParams:
    """Batch-leading params (leaves ``(B,)``/``(B, 3)``/...): a single engagement becomes a
    batch of 1, or of ``len(units)`` with those target unit profiles ``(B, K, 3)``."""
    single = jnp.ndim(params.bounds.r_d) == 0
    if units is not None:
        units = jnp.asarray(units, jnp.result_type(float))
        if not single:
            raise ValueError("units: give them with a single engagement, not a batch")
        return with_profile(broadcast_params(params, units.shape[0]), units)
    return broadcast_params(params, 1) if single else params


@functools.partial(jax.jit, static_argnames=("config", "names", "temperature", "batch_temperature",
                                             "effort_budget", "effort_weight"))
def _tune_objective(logg, params, config, names, temperature, batch_temperature,
                    effort_budget, effort_weight):
    def obj(lg):
        p = _set_gains(params, {k: jnp.exp(lg[i]) for i, k in enumerate(names)})
        soft, m = rollout(integrate.to_soa(p), config, temperature, checkpoint=True)
        Tb = batch_temperature
        worst = -Tb * jax.scipy.special.logsumexp(-soft / Tb)       # soft-min over the batch
        effort = jnp.mean(m["effort"])
        pen = 0.0
        if effort_budget is not None:
            pen = effort_weight * jnp.maximum(effort / effort_budget - 1.0, 0.0) ** 2
        return worst - pen, (worst, effort, {k: m[k] for k in ("margin_min", "nonfinite")})

    (val, aux), g = jax.value_and_grad(obj, has_aux=True)(logg)
    return val, aux, g


def tune_gains(params: EngagementParams, config: SimConfig, steps: int = 20, lr: float = 0.05,
               effort_budget: float | None = None, names=("K1", "K2"), units=None,
               temperature: float = 0.05, batch_temperature: float = 0.05,
               effort_weight: float = 10.0):
    """Gradient-guided gain tuning: Adam *ascent* (``optax.adam``, the searches' settings
    :data:`jaxguide.analysis.worst_case.ADAM`) over log-gains (positive by construction).

    Objective ``J = softmin_b ρ_T,b − w · max(0, E/E_budget − 1)²``: ``ρ_T,b`` the soft
    margin of engagement b of the batch (:func:`rollout`), combined by a soft minimum
    ``−T_b log Σ_b e^{−ρ_T,b/T_b}`` (worst case over the batch), ``E`` the mean effort
    ``∫J dt`` over the batch; no penalty when ``effort_budget`` is None.

    Args:
        params: one engagement (scalar leaves; with ``units`` (B, K, 3) target unit
            profiles it becomes a batch of B) or a batch-leading batch (leaves ``(B,)``).
        names: the gains tuned (any of :data:`TUNE_NAMES`); the others stay fixed.

    Returns:
        ``(history, gains)``: a DataFrame with one row per evaluated iterate (step
        0 … ``steps``; the last is evaluated, not updated) and columns ``step``, the
        gains, ``soft_margin`` (batch soft-min), ``effort`` (batch mean),
        ``objective``, ``margin_min`` (exact, worst over the batch; −inf if a run
        diverged), ``grad_norm``; and the dict of the final gains (iterate ``steps``).
    """
    names = tuple(names)
    bad = [n for n in names if n not in TUNE_NAMES]
    if bad or not names:
        raise ValueError(f"names: {bad or names!r}; allowed: a non-empty subset of {TUNE_NAMES}")
    if effort_budget is not None and not effort_budget > 0:
        raise ValueError(f"effort_budget: {effort_budget!r}; allowed: > 0 or None")
    batch = _tune_batch(params, units)
    g0 = [float(np.asarray(getattr(batch.gains, k)).reshape(-1)[0]) for k in names]
    if not all(v > 0 for v in g0):
        raise ValueError(f"initial gains {dict(zip(names, g0))}: log-gain tuning needs them > 0")
    x = jnp.log(jnp.asarray(g0, jnp.result_type(float)))
    import optax  # lazy: the report imports this module for sensitivities, only tuning needs optax
    opt = optax.adam(lr, **ADAM)
    state = opt.init(x)
    eb = None if effort_budget is None else float(effort_budget)
    rows = []
    for i in range(int(steps) + 1):
        val, (soft, effort, mmin), g = _tune_objective(
            x, batch, config, names, float(temperature), float(batch_temperature), eb,
            float(effort_weight))
        gains = np.exp(np.asarray(x))
        rows.append(dict(step=i, **{k: float(gv) for k, gv in zip(names, gains)},
                         soft_margin=float(soft), effort=float(effort), objective=float(val),
                         margin_min=float(metrics.compared_margin(jax.device_get(mmin)).min()),
                         grad_norm=float(jnp.linalg.norm(g))))
        if i == steps:
            break
        # ascend J: Adam descends −J (the update of −g is the negated update of g)
        step, state = opt.update(-jnp.where(jnp.isfinite(g), g, 0.0), state)
        x = optax.apply_updates(x, step)
    hist = pd.DataFrame(rows)
    return hist, {k: float(hist[k].iloc[-1]) for k in names}
