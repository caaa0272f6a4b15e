"""Gradient-based worst-case search, gain sensitivities and rare-event estimates.

Worst-case target maneuver (falsification)
    The target's body-frame acceleration is a piecewise-constant profile of K
    control points per channel, ``a_T = a_max ⊙ tanh(θ)``, θ of shape (K, 3),
    so ``|a_T| ≤ a_max`` holds by construction (core hook:
    ``SimConfig.target_profile_points = K`` and ``TargetSpec.profile``, the
    unit profile ``tanh θ``).  The objective is the robustness margin
    ``ρ = min_t min(b − ε, ε + a)``: the search descends a *soft* minimum,
    ``ρ_T = −T log Σ_t [e^{−(b−ε_t)/T} + e^{−(ε_t+a)/T}]`` (a streaming
    log-sum-exp in the scan carry, ``ρ − T log(2N) ≤ ρ_T ≤ ρ``), the verdict is
    the exact ``margin_min``.  Searches:

    * ``gradient``: Adam on θ from many random starts at once (the batch runs
      structure-of-arrays, ``grad`` of the batch sum = per-start gradients),
      reverse mode through ``lax.scan`` with ``jax.checkpoint`` on the step;
      starts are random bang-bang profiles (θ = ±2) by default, ``init="uniform"``
      starts inside the box (found no violation in the MT runs, where the
      margin is flat away from the box corners);
    * ``cem``: cross-entropy method (diagonal Gaussian on θ, elite fraction);
    * ``vertices``: random bang-bang profiles (u ∈ {−1, 1}), a strong
      gradient-free heuristic for bounded-input worst cases;
    * ``mc``: plain Monte Carlo of the nominal maneuver distribution
      (u uniform in [−1, 1], the simulator's random piecewise-constant target).

    Equal budgets: one gradient evaluation (forward + reverse pass) counts as
    ``grad_cost`` simulations (default 3; the measured wall-time ratio is
    reported next to it).

Gain sensitivities
    :func:`gain_sensitivities`: ∂/∂θ of ``margin_min``, the soft margin and
    ``eps_ss`` for θ in (K1, K2, K_v, a, b, w1, w2) by ``jax.jacrev``, with
    central finite differences next to them.

Rare events
    :func:`importance_sampling`: a defensive mixture proposal
    ``(1−λ) p + λ q``, p the nominal uniform maneuver distribution, q a
    truncated normal around the worst profile; weights ``p / ((1−λ)p + λq) ≤
    1/(1−λ)``.  :func:`plain_mc_probability` for comparison.

See docs/differentiation.md for how the non-smooth parts behave under ``grad``.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from jaxguide.sim import simulate as integrate

from jaxguide.model import metrics

from jaxguide.model import scenarios
from jaxguide.model.frames import norm
from jaxguide.model.params import EngagementParams, SimConfig, TargetSpec

GAIN_NAMES = ("K1", "K2", "K_v", "a", "b", "w1", "w2")
METHODS = ("gradient", "cem", "vertices", "mc")


# ----------------------------------------------------------------------------- setup

def setup(params: EngagementParams, a_max, K: int = 10, tf: float = 30.0, dt: float = 0.01,
          law: str = "corrected", integrator: str = "rk4"):
    """Params (target bounds ``a_max``, bias 0, a zero profile) and the config of a search."""
    fdt = jnp.result_type(float)
    t = params.target
    target = dataclasses.replace(
        t, body_amax=jnp.broadcast_to(jnp.asarray(a_max, fdt), (3,)),
        body_bias=jnp.zeros(3, fdt), profile=jnp.zeros((int(K), 3), fdt))
    # random_inputs: validation asks for it when body_amax > 0; the profile then
    # replaces the target's random draw (the disturbance's draw is kept).
    config = SimConfig.from_duration(tf, dt, law=law, integrator=integrator,
                                     random_inputs=True, target_profile_points=int(K))
    return params.replace(target=target), config


def scenario_setup(scenario: str = "MT", plant: str = "kinematic", a_max=(1.0, 3.0, 3.0),
                   K: int = 10, tf: float = 30.0, dt: float = 0.01, phi: float = 0.0,
                   law: str = "corrected", **gains):
    """:func:`setup` for a paper scenario (the target's maneuver is added to its motion)."""
    from jaxguide.model.params import Gains
    g = Gains.make(**{"phi": phi, **gains})
    return setup(scenarios.paper_scenario(scenario, plant, gains=g), a_max, K, tf, dt, law)


def with_profile(params: EngagementParams, unit_profile) -> EngagementParams:
    """``params`` with the target's unit profile (K, 3) (or (B, K, 3) for a batch)."""
    return params.replace(target=dataclasses.replace(params.target, profile=unit_profile))


def _broadcast(params: EngagementParams, B: int) -> EngagementParams:
    return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (B,) + jnp.shape(x)), params)


# -------------------------------------------------------------------------- rollouts

def rollout(params_soa: EngagementParams, config: SimConfig, temperature: float = 0.05,
            checkpoint: bool = True):
    """Soft margin ρ_T and the exact metric dict, for params in SoA layout (any batch shape).

    The soft minimum is accumulated per step in the scan carry (memory O(1) in
    time); ``jax.checkpoint`` on the step makes reverse mode store only the
    carry per step and recompute the step's internals.
    """
    T = float(temperature)
    bounds = params_soa.bounds
    shape = jnp.shape(bounds.r_d)
    k0 = k1 = jnp.zeros(shape, jnp.uint32)
    carry0, step = integrate.make_step(k0, k1, params_soa, config)

    def terms(s):
        eps = norm(s.p_T - s.p_P) - bounds.r_d
        return jnp.logaddexp(-(bounds.b - eps) / T, -(eps + bounds.a) / T)

    def body(c, k):
        inner, lse = c
        inner, _ = step(inner, k)
        lse = jnp.logaddexp(lse, terms(inner[0]))
        return (inner, lse), None

    if checkpoint:
        body = jax.checkpoint(body)
    (inner, lse), _ = jax.lax.scan(body, (carry0, terms(carry0[0])),
                                   jnp.arange(config.n_steps, dtype=jnp.int32))
    return -T * lse, metrics.finalize(inner[2])


@functools.partial(jax.jit, static_argnames=("config", "temperature"))
def evaluate(units, params: EngagementParams, config: SimConfig, temperature: float = 0.05):
    """Soft and exact margins (and all metrics) of a batch of unit profiles ``(B, K, 3)``."""
    p = with_profile(_broadcast(params, units.shape[0]), units)
    soft, m = rollout(integrate.to_soa(p), config, temperature, checkpoint=False)
    return soft, m


@functools.partial(jax.jit, static_argnames=("config", "temperature"))
def soft_margin_and_grad(theta, params: EngagementParams, config: SimConfig,
                         temperature: float = 0.05):
    """(soft, exact margin_min, ∂soft/∂θ) for a batch θ of shape (B, K, 3)."""
    def loss(th):
        p = with_profile(_broadcast(params, th.shape[0]), jnp.tanh(th))
        soft, m = rollout(integrate.to_soa(p), config, temperature)
        return jnp.sum(soft), (soft, m["margin_min"])

    (_, (soft, exact)), g = jax.value_and_grad(loss, has_aux=True)(theta)
    return soft, exact, g


DEFAULT_CHUNK = 256


def evaluate_chunked(units: np.ndarray, params, config, temperature=0.05, chunk: int | None = None):
    """:func:`evaluate` in chunks of ``chunk`` (default :data:`DEFAULT_CHUNK`) profiles, the
    last one padded, so one compilation serves every call; numpy (soft, exact) margins."""
    units = np.asarray(units)
    n = units.shape[0]
    chunk = chunk or DEFAULT_CHUNK
    soft, exact = [], []
    for i in range(0, n, chunk):
        u = units[i:i + chunk]
        pad = chunk - u.shape[0]
        if pad:
            u = np.concatenate([u, np.zeros((pad,) + u.shape[1:], u.dtype)])
        s, m = evaluate(jnp.asarray(u, jnp.result_type(float)), params, config, temperature)
        soft.append(np.asarray(s)[:chunk - pad])
        exact.append(np.asarray(m["margin_min"])[:chunk - pad])
    return np.concatenate(soft), np.concatenate(exact)


# ---------------------------------------------------------------------------- searches

@dataclasses.dataclass
class SearchResult:
    method: str
    sims: int                 # simulation-equivalents spent
    best_margin: float        # exact margin_min of the best profile found
    best_unit: np.ndarray     # (K, 3) unit profile
    n_violations: int         # evaluated profiles with margin_min <= 0
    n_evaluated: int
    wall_s: float
    history: list             # best exact margin so far, per iteration / chunk


def gradient_search(params, config, starts: int = 16, iters: int = 30, lr: float = 0.3,
                    temperature: float = 0.05, seed: int = 0, grad_cost: float = 3.0,
                    init: str = "vertices"):
    """Adam on θ from ``starts`` random starts at once; tracks the exact margin of every iterate.

    ``init``: ``"uniform"`` (u = 0.9·U[−1, 1]) or ``"vertices"`` (u = ±0.96, random
    bang-bang starts, θ = ±2).
    """
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    K = config.target_profile_points
    if init == "vertices":
        th0 = 2.0 * rng.choice([-1.0, 1.0], (starts, K, 3))
    elif init == "uniform":
        th0 = np.arctanh(0.9 * rng.uniform(-1, 1, (starts, K, 3)))
    else:
        raise ValueError(f"init: unknown {init!r}; allowed: uniform, vertices")
    theta = jnp.asarray(th0, jnp.result_type(float))
    m = jnp.zeros_like(theta)
    v = jnp.zeros_like(theta)
    b1, b2, eps = 0.9, 0.999, 1e-8
    best, best_u, hist, n_viol = np.inf, None, [], 0
    for i in range(iters):
        soft, exact, g = soft_margin_and_grad(theta, params, config, temperature)
        exact = np.asarray(exact)
        n_viol += int(np.sum(exact <= 0))
        j = int(np.nanargmin(exact))
        if exact[j] < best:
            best, best_u = float(exact[j]), np.tanh(np.asarray(theta[j]))
        hist.append(best)
        g = jnp.where(jnp.isfinite(g), g, 0.0)
        m = b1 * m + (1 - b1) * g
        v = b2 * v + (1 - b2) * g * g
        mh, vh = m / (1 - b1 ** (i + 1)), v / (1 - b2 ** (i + 1))
        theta = jnp.clip(theta - lr * mh / (jnp.sqrt(vh) + eps), -4.0, 4.0)  # descend ρ_T
    # the last iterate and its bang-bang rounding (2 forward sims per start)
    last = np.tanh(np.asarray(theta))
    cand = np.concatenate([last, np.sign(last)])
    _, ex = evaluate_chunked(cand, params, config, temperature)
    n_viol += int(np.sum(ex <= 0))
    j = int(np.nanargmin(ex))
    if ex[j] < best:
        best, best_u = float(ex[j]), cand[j]
    hist.append(best)
    sims = int(round(starts * iters * grad_cost)) + cand.shape[0]
    return SearchResult("gradient", sims, best, best_u, n_viol, starts * iters + cand.shape[0],
                        time.perf_counter() - t0, hist)


def _sampled(method, sampler, budget, params, config, temperature, chunk=None):
    chunk = chunk or DEFAULT_CHUNK
    t0 = time.perf_counter()
    best, best_u, hist, n_viol, n = np.inf, None, [], 0, 0
    while n < budget:
        u = sampler(min(chunk, budget - n))
        _, ex = evaluate_chunked(u, params, config, temperature, chunk)
        n_viol += int(np.sum(ex <= 0))
        j = int(np.nanargmin(ex))
        if ex[j] < best:
            best, best_u = float(ex[j]), u[j]
        n += u.shape[0]
        hist.append(best)
    return SearchResult(method, n, best, best_u, n_viol, n, time.perf_counter() - t0, hist)


def mc_search(params, config, budget: int, temperature=0.05, seed: int = 1, chunk=None):
    """Plain Monte Carlo: unit profiles uniform in [−1, 1] (the nominal distribution)."""
    rng = np.random.default_rng(seed)
    K = config.target_profile_points
    return _sampled("mc", lambda n: rng.uniform(-1, 1, (n, K, 3)), budget, params, config,
                    temperature, chunk)


def vertex_search(params, config, budget: int, temperature=0.05, seed: int = 2, chunk=None):
    """Random bang-bang profiles, u ∈ {−1, 1} per control point and channel."""
    rng = np.random.default_rng(seed)
    K = config.target_profile_points
    return _sampled("vertices", lambda n: rng.choice([-1.0, 1.0], (n, K, 3)), budget, params,
                    config, temperature, chunk)


def cem_search(params, config, budget: int, generations: int = 8, elite: float = 0.1,
               smoothing: float = 0.7, temperature=0.05, seed: int = 3):
    """Cross-entropy method on θ (diagonal Gaussian, μ=0, σ=1 to start), u = tanh θ.

    Ranks by the exact margin (gradient-free; needs no smoothing).
    """
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    K = config.target_profile_points
    pop = max(8, budget // generations)
    mu, sd = np.zeros((K, 3)), np.ones((K, 3))
    best, best_u, hist, n_viol, n = np.inf, None, [], 0, 0
    while n < budget:
        P = min(pop, budget - n)
        th = mu + sd * rng.standard_normal((P, K, 3))
        u = np.tanh(th)
        _, ex = evaluate_chunked(u, params, config, temperature)
        n += P
        n_viol += int(np.sum(ex <= 0))
        order = np.argsort(np.where(np.isfinite(ex), ex, -np.inf))
        if ex[order[0]] < best:
            best, best_u = float(ex[order[0]]), u[order[0]]
        hist.append(best)
        e = th[order[:max(2, int(elite * P))]]
        mu = smoothing * e.mean(0) + (1 - smoothing) * mu
        sd = smoothing * e.std(0) + (1 - smoothing) * sd + 1e-3
    return SearchResult("cem", n, best, best_u, n_viol, n, time.perf_counter() - t0, hist)


def grad_cost_ratio(params, config, starts: int = 16, temperature=0.05, repeat: int = 2) -> float:
    """Measured wall time of one batched gradient evaluation / one batched forward evaluation."""
    K = config.target_profile_points
    th = jnp.zeros((starts, K, 3), jnp.result_type(float)) + 0.1
    jax.block_until_ready(soft_margin_and_grad(th, params, config, temperature))
    jax.block_until_ready(evaluate(jnp.tanh(th), params, config, temperature))
    tg = tf = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(soft_margin_and_grad(th, params, config, temperature))
        tg = min(tg, time.perf_counter() - t0)
        t0 = time.perf_counter()
        jax.block_until_ready(evaluate(jnp.tanh(th), params, config, temperature))
        tf = min(tf, time.perf_counter() - t0)
    return tg / tf


def compare(params, config, starts=16, iters=30, lr=0.3, temperature=0.05, grad_cost=3.0,
            seed=0, generations=8, init="vertices"):
    """All four searches at the same simulation budget; (table, results)."""
    g = gradient_search(params, config, starts, iters, lr, temperature, seed, grad_cost, init)
    budget = g.sims
    res = [g, cem_search(params, config, budget, generations, temperature=temperature, seed=seed + 3),
           vertex_search(params, config, budget, temperature, seed + 2),
           mc_search(params, config, budget, temperature, seed + 1)]
    rows = [dict(method=r.method, sims=r.sims, evaluated=r.n_evaluated,
                 best_margin_min=r.best_margin, violated=r.best_margin <= 0,
                 violating_evaluations=r.n_violations, wall_s=round(r.wall_s, 2)) for r in res]
    return pd.DataFrame(rows), res


def _with_gains(params: EngagementParams, vals: dict) -> EngagementParams:
    g = dataclasses.replace(params.gains, **{k: vals[k] for k in ("K1", "K2", "K_v", "w1", "w2")})
    b = dataclasses.replace(params.bounds, a=vals["a"], b=vals["b"])
    return params.replace(gains=g, bounds=b)


def gain_sensitivities(params: EngagementParams, config: SimConfig, temperature: float = 0.05,
                       names=GAIN_NAMES, fd_rel: float = 1e-5, check_fd: bool = True,
                       mode: str = "rev", checkpoint: bool = True) -> pd.DataFrame:
    """∂(margin_min, soft margin, eps_ss)/∂θ by reverse mode, with central differences.

    ``mode="fwd"`` uses ``jax.jacfwd`` instead (the same pathwise derivative;
    one tangent per parameter, cheaper to compile for the few parameters here),
    ``checkpoint=False`` no ``jax.checkpoint`` on the step (faster to compile,
    more memory in reverse mode).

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
        soft, m = rollout(_with_gains(params, vals), config, temperature, checkpoint=checkpoint)
        return dict(margin_min=m["margin_min"], soft_margin=soft, eps_ss=m["eps_ss"])

    if mode not in ("rev", "fwd"):
        raise ValueError(f"mode: {mode!r}; allowed: rev, fwd")
    x0 = {k: base[k] for k in names}
    jf = jax.jit(f)
    jac = jax.jit((jax.jacrev if mode == "rev" else jax.jacfwd)(f))(x0)
    rows = []
    for k in names:
        v = float(x0[k])
        h = fd_rel * max(abs(v), 1e-3)
        if check_fd:
            fp = jf({**x0, k: x0[k] + h})
            fm = jf({**x0, k: x0[k] - h})
        for met in ("margin_min", "soft_margin", "eps_ss"):
            gval = float(jac[met][k])
            fd = float((fp[met] - fm[met]) / (2 * h)) if check_fd else np.nan
            err = abs(gval - fd)
            rows.append(dict(param=k, value=v, metric=met, grad=gval, fd=fd, abs_err=err,
                             rel_err=err / max(abs(fd), 1e-12)))
    return pd.DataFrame(rows)


# ----------------------------------------------------------------------- rare events

def _truncnorm_logpdf(u, mu, sd):
    from scipy.stats import norm as N
    a, b = (-1 - mu) / sd, (1 - mu) / sd
    return (N.logpdf((u - mu) / sd) - np.log(sd) - np.log(N.cdf(b) - N.cdf(a))).sum(axis=(-2, -1))


def importance_sampling(params, config, center, n: int = 2000, lam: float = 0.5,
                        sigma: float = 0.3, seed: int = 0, temperature=0.05) -> dict:
    """P(margin_min ≤ 0) under the nominal maneuver distribution (unit profile uniform in
    [−1, 1]^{K×3}) by defensive importance sampling.

    Proposal ``(1−λ) U[−1,1] + λ TN(center, σ², [−1, 1])`` per coordinate;
    weight ``w = p/q_mix``.  Returns p_hat, std_err, cv (std_err / p_hat),
    ci95 (normal approximation), n, n_hits, ess.
    """
    rng = np.random.default_rng(seed)
    center = np.asarray(center, dtype=np.float64)
    _, ex, w = _mixture_is(params, config, center, sigma, n, lam, rng, temperature)
    hit = ex <= 0          # non-finite margins come back as −inf: failures
    x = w * hit
    p = float(x.mean())
    se = float(x.std(ddof=1) / np.sqrt(n))
    ess = float(x.sum() ** 2 / max((x * x).sum(), 1e-300))
    return dict(method="importance_sampling", p_hat=p, std_err=se,
                cv=se / p if p > 0 else np.inf, ci95_lo=max(0.0, p - 1.96 * se),
                ci95_hi=p + 1.96 * se, n=n, n_hits=int(hit.sum()), ess_hits=ess,
                lam=lam, sigma=sigma)


def plain_mc_probability(params, config, n: int = 2000, seed: int = 1, temperature=0.05) -> dict:
    """P(margin_min ≤ 0) by plain Monte Carlo with a Wilson 95 % interval."""
    rng = np.random.default_rng(seed)
    K = config.target_profile_points
    _, ex = evaluate_chunked(rng.uniform(-1, 1, (n, K, 3)), params, config, temperature)
    k = int(np.sum((ex <= 0) | ~np.isfinite(ex)))
    p = k / n
    z = 1.96
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    se = math.sqrt(max(p * (1 - p), 1e-300) / n)
    return dict(method="plain_mc", p_hat=p, std_err=se, cv=se / p if p > 0 else np.inf,
                ci95_lo=max(0.0, c - h), ci95_hi=c + h, n=n, n_hits=k)


def _mixture_is(params, config, mu, sd, n, lam, rng, temperature):
    """Defensive IS with proposal (1−λ) U[−1,1]^d + λ TN(mu, sd²); returns (u, margins, w)."""
    from scipy.stats import truncnorm
    K = mu.shape[0]
    d = 3 * K
    from_q = rng.uniform(size=n) < lam
    u = rng.uniform(-1, 1, (n, K, 3))
    a, b = (-1 - mu) / sd, (1 - mu) / sd
    tn = truncnorm.rvs(np.broadcast_to(a, (n, K, 3)), np.broadcast_to(b, (n, K, 3)),
                       loc=np.broadcast_to(mu, (n, K, 3)), scale=np.broadcast_to(sd, (n, K, 3)),
                       random_state=rng)
    u[from_q] = tn[from_q]
    logp = -d * np.log(2.0)
    logq = _truncnorm_logpdf(u, mu, sd)
    if lam >= 1.0:
        w = np.exp(logp - logq)
    else:
        w = np.exp(logp - np.logaddexp(np.log1p(-lam) + logp, np.log(lam) + logq))
    _, ex = evaluate_chunked(u, params, config, temperature)
    ex = np.where(np.isfinite(ex), ex, -np.inf)
    return u, ex, w


def cross_entropy_is(params, config, n_level: int = 500, rho: float = 0.1, n_final: int = 2000,
                     max_levels: int = 10, lam: float = 0.8, seed: int = 0,
                     temperature=0.05) -> dict:
    """P(margin_min ≤ 0) by multilevel cross-entropy importance sampling.

    Proposal family: independent truncated normals TN(μ, σ², [−1, 1]) per control
    point and channel, started at μ = 0, σ = 1.  Each level samples ``n_level``
    profiles from the defensive mixture, sets the level γ = max(ρ-quantile of
    margin_min, 0) and refits μ, σ to the likelihood-ratio-weighted samples with
    margin ≤ γ; stops when γ = 0.  The estimate is a fresh defensive-mixture IS
    run with ``n_final`` samples (unbiased for any proposal; the levels only
    choose it).  Simulations spent: levels × n_level + n_final (reported).
    """
    rng = np.random.default_rng(seed)
    K = config.target_profile_points
    mu, sd = np.zeros((K, 3)), np.ones((K, 3))
    sims, levels = 0, []
    for _ in range(max_levels):
        u, ex, w = _mixture_is(params, config, mu, sd, n_level, lam, rng, temperature)
        sims += n_level
        gamma = max(float(np.quantile(ex, rho)), 0.0)
        e = ex <= gamma
        we = w[e] / w[e].sum()
        mu = np.einsum("n,nkc->kc", we, u[e])
        sd = np.sqrt(np.einsum("n,nkc->kc", we, (u[e] - mu) ** 2)) + 0.05
        levels.append(gamma)
        if gamma <= 0:
            break
    u, ex, w = _mixture_is(params, config, mu, sd, n_final, lam, rng, temperature)
    sims += n_final
    x = w * (ex <= 0)
    p = float(x.mean())
    se = float(x.std(ddof=1) / np.sqrt(n_final))
    return dict(method="cross_entropy_is", p_hat=p, std_err=se,
                cv=se / p if p > 0 else np.inf, ci95_lo=max(0.0, p - 1.96 * se),
                ci95_hi=p + 1.96 * se, n=n_final, n_hits=int((ex <= 0).sum()),
                ess_hits=float(x.sum() ** 2 / max((x * x).sum(), 1e-300)), lam=lam,
                sigma=float(sd.mean()), sims_total=sims, levels=len(levels),
                level_values=json.dumps([round(g, 4) for g in levels]))


# ----------------------------------------------------------------------- gain tuning

TUNE_NAMES = ("K1", "K2", "K_v", "w1", "w2")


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
        return with_profile(_broadcast(params, units.shape[0]), units)
    return _broadcast(params, 1) if single else params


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
        return worst - pen, (worst, effort, jnp.min(m["margin_min"]))

    (val, aux), g = jax.value_and_grad(obj, has_aux=True)(logg)
    return val, aux, g


def tune_gains(params: EngagementParams, config: SimConfig, steps: int = 20, lr: float = 0.05,
               effort_budget: float | None = None, names=("K1", "K2"), units=None,
               temperature: float = 0.05, batch_temperature: float = 0.05,
               effort_weight: float = 10.0):
    """Gradient-guided gain tuning: Adam *ascent* over log-gains (positive by construction).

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
        ``objective``, ``margin_min`` (exact, worst over the batch), ``grad_norm``; and
        the dict of the final gains (iterate ``steps``).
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
    m = jnp.zeros_like(x)
    v = jnp.zeros_like(x)
    b1, b2, eps = 0.9, 0.999, 1e-8
    eb = None if effort_budget is None else float(effort_budget)
    rows = []
    for i in range(int(steps) + 1):
        val, (soft, effort, mmin), g = _tune_objective(
            x, batch, config, names, float(temperature), float(batch_temperature), eb,
            float(effort_weight))
        gains = np.exp(np.asarray(x))
        rows.append(dict(step=i, **{k: float(gv) for k, gv in zip(names, gains)},
                         soft_margin=float(soft), effort=float(effort), objective=float(val),
                         margin_min=float(mmin), grad_norm=float(jnp.linalg.norm(g))))
        if i == steps:
            break
        g = jnp.where(jnp.isfinite(g), g, 0.0)
        m = b1 * m + (1 - b1) * g
        v = b2 * v + (1 - b2) * g * g
        mh, vh = m / (1 - b1 ** (i + 1)), v / (1 - b2 ** (i + 1))
        x = x + lr * mh / (jnp.sqrt(vh) + eps)                     # ascend J
    hist = pd.DataFrame(rows)
    return hist, {k: float(hist[k].iloc[-1]) for k in names}
