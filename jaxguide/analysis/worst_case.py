"""Worst-case target maneuver search (falsification) by gradients and without.

The target's body-frame acceleration is a piecewise-constant profile of K
control points per channel, ``a_T = a_max ⊙ tanh(θ)``, θ of shape (K, 3),
so ``|a_T| ≤ a_max`` holds by construction (core hook:
``SimConfig.target_profile_points = K`` and ``TargetSpec.profile``, the
unit profile ``tanh θ``).  The objective is the robustness margin
``ρ = min_t min(b − ε, ε + a)``: the search descends a *soft* minimum,
``ρ_T = −T log Σ_t [e^{−(b−ε_t)/T} + e^{−(ε_t+a)/T}]`` (a streaming
log-sum-exp in the scan carry, ``ρ − T log(2N) ≤ ρ_T ≤ ρ``), the verdict is
the exact ``margin_min``.  Searches:

* ``gradient``: Adam (``optax.adam``) on θ from many random starts at once
  (the batch runs structure-of-arrays, ``grad`` of the batch sum = per-start
  gradients), reverse mode through ``lax.scan`` with ``jax.checkpoint`` on the
  step; starts are random bang-bang profiles (θ = ±2) by default,
  ``init="uniform"`` starts inside the box (found no violation in the MT runs,
  where the margin is flat away from the box corners);
* ``cem``: cross-entropy method (diagonal Gaussian on θ, elite fraction);
* ``vertices``: random bang-bang profiles (u ∈ {−1, 1}), a strong
  gradient-free heuristic for bounded-input worst cases;
* ``mc``: plain Monte Carlo of the nominal maneuver distribution
  (u uniform in [−1, 1], the simulator's random piecewise-constant target).

Equal budgets: one gradient evaluation (forward + reverse pass) counts as
``grad_cost`` simulations (default 3; the measured wall-time ratio is
reported next to it).  Forward evaluations run in fixed-shape batches
(:func:`evaluate_chunked`, :mod:`jaxguide.sim.batching`).

See docs/differentiation.md for how the non-smooth parts behave under ``grad``.
"""

from __future__ import annotations

import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from jaxguide.model import metrics
from jaxguide.model import scenarios
from jaxguide.model.frames import norm
from jaxguide.model.params import EngagementParams, Gains, SimConfig
from jaxguide.sim import simulate as integrate
from jaxguide.sim.batching import batches

METHODS = ("gradient", "cem", "vertices", "mc")
ADAM = dict(b1=0.9, b2=0.999, eps=1e-8)   # optax.adam's defaults, written out: the searches' Adam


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
    g = Gains.make(**{"phi": phi, **gains})
    return setup(scenarios.paper_scenario(scenario, plant, gains=g), a_max, K, tf, dt, law)


def with_profile(params: EngagementParams, unit_profile) -> EngagementParams:
    """``params`` with the target's unit profile (K, 3) (or (B, K, 3) for a batch)."""
    return params.replace(target=dataclasses.replace(params.target, profile=unit_profile))


def broadcast_params(params: EngagementParams, B: int) -> EngagementParams:
    """``params`` with every leaf repeated along a new leading batch axis of length B."""
    return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (B,) + jnp.shape(x)), params)


# -------------------------------------------------------------------------- rollouts

def rollout(params_soa: EngagementParams, config: SimConfig, temperature: float = 0.05,
            checkpoint: bool = True, words=None):
    """Soft margin ρ_T and the exact metric dict, for params in SoA layout (any batch shape).

    The soft minimum is accumulated per step in the scan carry (memory O(1) in
    time); ``jax.checkpoint`` on the step makes reverse mode store only the
    carry per step and recompute the step's internals.  ``words``: the two uint32 words of
    the engagement's key (:func:`jaxguide.sim.draws.key_words`) for its random inputs
    (None: key 0).
    """
    T = float(temperature)
    bounds = params_soa.bounds
    shape = jnp.shape(bounds.r_d)
    k0 = k1 = jnp.zeros(shape, jnp.uint32)
    if words is not None:
        k0, k1 = (jnp.broadcast_to(w, shape).astype(jnp.uint32) for w in words)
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
    return -T * lse, metrics.finalize(inner[2], bounds, config.dt)


@functools.partial(jax.jit, static_argnames=("config", "temperature"))
def evaluate(units, params: EngagementParams, config: SimConfig, temperature: float = 0.05):
    """Soft and exact margins (and all metrics) of a batch of unit profiles ``(B, K, 3)``."""
    p = with_profile(broadcast_params(params, units.shape[0]), units)
    soft, m = rollout(integrate.to_soa(p), config, temperature, checkpoint=False)
    return soft, m


@functools.partial(jax.jit, static_argnames=("config", "temperature"))
def soft_margin_and_grad(theta, params: EngagementParams, config: SimConfig,
                         temperature: float = 0.05):
    """(soft, exact margin_min, nonfinite, ∂soft/∂θ) for a batch θ of shape (B, K, 3)."""
    def loss(th):
        p = with_profile(broadcast_params(params, th.shape[0]), jnp.tanh(th))
        soft, m = rollout(integrate.to_soa(p), config, temperature)
        return jnp.sum(soft), (soft, m["margin_min"], m["nonfinite"])

    (_, (soft, exact, nonfinite)), g = jax.value_and_grad(loss, has_aux=True)(theta)
    return soft, exact, nonfinite, g


DEFAULT_CHUNK = 256


def evaluate_chunked(units: np.ndarray, params, config, temperature=0.05, chunk: int | None = None):
    """:func:`evaluate` in batches of ``chunk`` (default :data:`DEFAULT_CHUNK`) profiles, the
    last one padded (:func:`jaxguide.sim.batching.batches`), so one compilation serves every
    call; numpy (soft, exact) margins, the exact one −inf for a non-finite run
    (:func:`jaxguide.model.metrics.compared_margin`: a diverged run is a failure)."""
    units = np.asarray(units)
    fdt = jnp.result_type(float)
    soft, exact = [], []
    for lo, hi, idx in batches(units.shape[0], chunk or DEFAULT_CHUNK):
        s, m = evaluate(jnp.asarray(units[idx], fdt), params, config, temperature)
        soft.append(np.asarray(s)[:hi - lo])
        exact.append(metrics.compared_margin(jax.device_get(m))[:hi - lo])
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
    """Adam (``optax.adam``, :data:`ADAM`) on θ from ``starts`` random starts at once; tracks the
    exact margin of every iterate.  Non-finite gradient entries are zeroed; θ is clipped to
    [−4, 4] after each step.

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
    import optax  # lazy: the sweep and the report import this module, only searches need optax (0.25 s)
    opt = optax.adam(lr, **ADAM)
    state = opt.init(theta)
    best, best_u, hist, n_viol = np.inf, None, [], 0
    for _ in range(iters):
        soft, exact, nonf, g = soft_margin_and_grad(theta, params, config, temperature)
        exact = metrics.compared_margin(dict(margin_min=exact, nonfinite=nonf))
        n_viol += int(np.sum(exact <= 0))
        j = int(np.nanargmin(exact))
        if exact[j] < best:
            best, best_u = float(exact[j]), np.tanh(np.asarray(theta[j]))
        hist.append(best)
        step, state = opt.update(jnp.where(jnp.isfinite(g), g, 0.0), state)
        theta = jnp.clip(optax.apply_updates(theta, step), -4.0, 4.0)  # descend ρ_T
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


