"""SciPy peer: ``scipy.integrate.solve_ivp`` (adaptive RK45), one engagement at a time in a Python loop.

What differs from jaxguide, by necessity: ``solve_ivp`` integrates an ODE
``dy/dt = f(t, y)``; it has no notion of a command computed at the start of a
fixed step and held through its stages.  So the guidance law is evaluated
*continuously*, at every right-hand-side call, and the body-frame
accelerations are applied in the frame of the current state (no held lateral
vector).  The random target maneuver keeps its semantics (piecewise constant,
redrawn each ``body_hold`` s, same hash), as a function of t.  Metrics are
sampled on the same dt grid (``t_eval``); effort is the rectangle rule of J on
that grid.  With the exact ``sign(z)`` the right-hand side is discontinuous on
the sliding surface, so the adaptive step collapses while the law chatters:
that cost is part of what this peer measures.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from . import common
from .numpy_peer import _actuate, _direction, _lateral, _los_frame, _unit_velocity, guidance


def _rhs(p, e, skT, skD, random_inputs, law):
    sc = {k: v[e] for k, v in p.items() if v.ndim == 1}
    vec = {k: v[:, e] for k, v in p.items() if v.ndim == 2}

    def f(t, y):
        pP, vP, pT, vT = y[0:3], y[3:6], y[6:9], y[9:12]
        X, Y, Z, r = _los_frame(pT - pP)
        V_P, X_P = _unit_velocity(vP, X)
        d = _direction(X_P, X, Y, Z)
        v_rel = vT - vP
        r_dot = float(v_rel @ X)
        cen = max(float(v_rel @ v_rel) - r_dot * r_dot, 0.0) / (r if r > 0 else 1.0)
        a_r, a_g, a_c, _ = guidance(r, r_dot, cen, V_P, d[0], d[2] * d[4], d[5], sc, law)
        if random_inputs:
            uT = common.uniform_draw(skT[e], int(np.floor(t / sc["body_hold"])))
            uD = common.uniform_draw(skD[e], int(np.floor(t / sc["rand_hold"])))
        else:
            uT = uD = np.zeros(3)
        dist = vec["amp"] * np.sin(vec["omega"] * t + vec["phase"]) + vec["rand_amp"] * uD
        aP = np.array([a_r, a_g, a_c]) + dist
        _, X_T = _unit_velocity(vT, X)
        d_T = _direction(X_T, X, Y, Z)
        aT = np.clip(vec["body_bias"] + vec["body_amax"] * uT, -vec["body_amax"], vec["body_amax"])
        accP = _actuate(aP[0], _lateral(aP[1], aP[2], d, X, Y, Z), vP)
        accT = (_actuate(aT[0], _lateral(aT[1], aT[2], d_T, X, Y, Z), vT)
                + vec["sin_amp"] * vec["sin_omega"] * np.cos(vec["sin_omega"] * t + vec["sin_phase"]))
        return np.concatenate([vP, accP, vT, accT])

    return f, sc


def simulate(keys, params, n_steps, dt=0.01, random_inputs=True, law="corrected",
             rtol=1e-6, atol=1e-9, method="RK45"):
    """Metric dict (each (B,)) and the total number of RHS evaluations (``nfev``)."""
    p = common.pack(params)
    S0 = np.concatenate(common.initial_state(params))
    k0, k1 = common.key_words(keys)
    skT, skD = common.stream_key(k0, k1, 0), common.stream_key(k0, k1, 1)
    B = S0.shape[1]
    grid = np.arange(n_steps + 1) * dt
    out = {k: np.empty(B) for k in common.METRICS}
    nfev = 0
    for e in range(B):
        f, sc = _rhs(p, e, skT, skD, random_inputs, law)
        sol = solve_ivp(f, (0.0, grid[-1]), S0[:, e], method=method, t_eval=grid, rtol=rtol, atol=atol)
        nfev += sol.nfev
        y = sol.y
        rel = y[6:9] - y[0:3]
        r = np.sqrt(np.sum(rel * rel, axis=0))
        eps = r - sc["r_d"]
        J = np.empty(y.shape[1])
        for i in range(y.shape[1]):     # J of the law at each grid state
            pP, vP, pT, vT = y[0:3, i], y[3:6, i], y[6:9, i], y[9:12, i]
            X, Y, Z, rr = _los_frame(pT - pP)
            V_P, X_P = _unit_velocity(vP, X)
            d = _direction(X_P, X, Y, Z)
            v_rel = vT - vP
            r_dot = float(v_rel @ X)
            cen = max(float(v_rel @ v_rel) - r_dot * r_dot, 0.0) / rr
            J[i] = guidance(rr, r_dot, cen, V_P, d[0], d[2] * d[4], d[5], sc, law)[3]
        out["eps_min"][e], out["eps_max"][e], out["eps_final"][e] = eps.min(), eps.max(), eps[-1]
        out["margin_min"][e] = np.minimum(sc["b"] - eps, eps + sc["a"]).min()
        out["r_min"][e] = r.min()
        out["effort"][e] = float(np.sum(J[:-1]) * dt)
    return out, nfev
