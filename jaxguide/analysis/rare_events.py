"""Rare-event probabilities of a violation under the nominal maneuver distribution.

P(margin_min ≤ 0) when the target's unit profile (K control points × 3
channels, :mod:`jaxguide.analysis.worst_case`) is uniform in [−1, 1]^{K×3}:

* :func:`plain_mc_probability`: plain Monte Carlo with a Wilson 95 % interval;
* :func:`importance_sampling`: a defensive mixture proposal ``(1−λ) p + λ q``,
  p the nominal uniform distribution, q a truncated normal around the worst
  profile; weights ``p / ((1−λ)p + λq) ≤ 1/(1−λ)``;
* :func:`cross_entropy_is`: multilevel cross-entropy choice of q, then a
  fresh defensive-mixture estimate.

A non-finite margin counts as a violation (the failure definition of
:func:`jaxguide.model.metrics.failed`).
"""

from __future__ import annotations

import json
import math

import numpy as np
from scipy.stats import norm as N
from scipy.stats import truncnorm

from jaxguide.analysis.worst_case import evaluate_chunked


def _truncnorm_logpdf(u, mu, sd):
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
    k = int(np.sum(ex <= 0))   # non-finite runs come back as −inf: failures
    p = k / n
    z = 1.96
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    se = math.sqrt(max(p * (1 - p), 1e-300) / n)
    return dict(method="plain_mc", p_hat=p, std_err=se, cv=se / p if p > 0 else np.inf,
                ci95_lo=max(0.0, c - h), ci95_hi=c + h, n=n, n_hits=k)


def _mixture_is(params, config, mu, sd, n, lam, rng, temperature):
    """Defensive IS with proposal (1−λ) U[−1,1]^d + λ TN(mu, sd²); returns (u, margins, w)."""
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
    _, ex = evaluate_chunked(u, params, config, temperature)   # −inf: non-finite (failed)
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
        # a sample, not an interpolation (−inf − −inf would be NaN)
        gamma = max(float(np.quantile(ex, rho, method="inverted_cdf")), 0.0)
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


