"""NumPy peer: the batch-vectorized simulator a NumPy user would write.

Same integrator (fixed-step RK4), same step formulation as jaxguide (see
:mod:`benchmarks.peers`): every quantity is a ``(B,)`` array, every 3-vector a
``(3, B)`` array, and one Python-level step advances the whole batch.
"""

from __future__ import annotations

import numpy as np

from . import common


def _norm(v):
    sq = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
    return np.sqrt(sq)


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _los_frame(rel):
    r = _norm(rel)
    X = rel / np.where(r > 0, r, 1.0)
    c_th = np.sqrt(X[0] * X[0] + X[1] * X[1])
    ok = c_th > 1e-9
    inv = 1.0 / np.where(ok, c_th, 1.0)
    zero = np.zeros_like(r)
    Y = np.stack([np.where(ok, -X[1] * inv, zero), np.where(ok, X[0] * inv, 1.0), zero])
    Z = np.stack([-X[2] * Y[1], X[2] * Y[0], X[0] * Y[1] - X[1] * Y[0]])
    return X, Y, Z, r


def _unit_velocity(v, X_L):
    speed = _norm(v)
    ok = speed > 1e-12
    return speed, np.where(ok, v / np.where(ok, speed, 1.0), X_L)


def _direction(u, X, Y, Z):
    cgcx, cgsx, sg = _dot(u, X), _dot(u, Y), _dot(u, Z)
    cg2 = cgcx * cgcx + cgsx * cgsx
    ok = cg2 > 1e-12
    cg = np.where(ok, np.sqrt(np.where(ok, cg2, 1.0)), 0.0)
    inv = 1.0 / np.where(ok, cg, 1.0)
    return cgcx, cgsx, sg, cg, np.where(ok, cgcx * inv, 1.0), np.where(ok, cgsx * inv, 0.0)


def _lateral(a_g, a_c, d, X, Y, Z):
    cgcx, cgsx, sg, cg, cx, sx = d
    cX = -a_c * sx - a_g * sg * cx
    cY = a_c * cx - a_g * sg * sx
    cZ = a_g * cg
    return cX * X + cY * Y + cZ * Z


def _actuate(radial, lateral, v):
    speed = _norm(v)
    Xv = v / np.where(speed > 0, speed, 1.0)
    return radial * Xv + (lateral - _dot(lateral, Xv) * Xv)


def guidance(r, r_dot, centripetal, V_P, cgcx, sgcx, sx, p, law="corrected"):
    """(a_r, a_gamma, a_chi, J) of the law (jaxguide.model.guidance.guidance)."""
    a_r = np.clip(-p["K_v"] * (V_P - p["V_d"]), -p["a_r_max"], p["a_r_max"])
    eps = r - p["r_d"]
    pos = eps > 0
    c = np.where(pos, p["b"], p["a"])
    e2 = eps * eps
    alpha = -(c * c - e2) * p["K1"] * eps ** 3
    z = r_dot - alpha
    alpha_dot = -p["K1"] * e2 * (3.0 * c * c - 5.0 * e2) * r_dot
    bl = p["phi"] > 0
    sw = np.where(bl, np.clip(z / np.where(bl, p["phi"], 1.0), -1.0, 1.0), np.sign(z))
    a2, b2 = p["a"] ** 2, p["b"] ** 2
    den = np.where(pos, b2 - e2, a2 - e2) if law == "corrected" else np.where(pos, a2 - e2, b2 - e2)
    U = -centripetal + a_r * cgcx + alpha_dot - p["K2"] * sw - eps / den
    w1s, w2s = p["w1"] ** 2, p["w2"] ** 2
    D = sgcx * sgcx * w1s + sx * sx * w2s
    k = U / np.maximum(D, p["D_min"])
    a_g, a_c = sgcx * w1s * k, sx * w2s * k
    n = np.sqrt(a_g * a_g + a_c * a_c)
    s = np.minimum(1.0, p["a_lat_max"] / np.where(n > 0, n, 1.0))
    a_g, a_c = a_g * s, a_c * s
    J = np.sqrt((a_g / p["w1"]) ** 2 + (a_c / p["w2"]) ** 2)
    return a_r, a_g, a_c, J


def _geometry(pP, vP, pT, vT):
    X, Y, Z, r = _los_frame(pT - pP)
    V_P, X_P = _unit_velocity(vP, X)
    d = _direction(X_P, X, Y, Z)
    v_rel = vT - vP
    r_dot = _dot(v_rel, X)
    centripetal = np.maximum(_dot(v_rel, v_rel) - r_dot * r_dot, 0.0) / np.where(r > 0, r, 1.0)
    return (X, Y, Z), d, (r, r_dot, centripetal, V_P, d[0], d[2] * d[4], d[5])


def simulate(keys, params, n_steps, dt=0.01, random_inputs=True, law="corrected", dtype=np.float64):
    """Simulate a batch; returns the metric dict of :data:`common.METRICS` (each (B,))."""
    p = common.pack(params, dtype)
    pP, vP, pT, vT = common.initial_state(params, dtype)
    k0, k1 = common.key_words(keys)
    skT, skD = common.stream_key(k0, k1, 0), common.stream_key(k0, k1, 1)
    B = pP.shape[1]
    zeros3 = np.zeros((3, B), dtype)
    frame, d, m = _geometry(pP, vP, pT, vT)
    held = guidance(*m, p, law)
    eps = m[0] - p["r_d"]
    acc = dict(eps_min=eps.copy(), eps_max=eps.copy(), eps_final=eps.copy(),
               margin_min=np.minimum(p["b"] - eps, eps + p["a"]), r_min=m[0].copy(),
               effort=np.zeros(B, dtype))
    period = p["period"].astype(np.int64)
    for k in range(n_steps):
        t = k * dt
        frame, d, m = _geometry(pP, vP, pT, vT)
        new = guidance(*m, p, law)
        upd = (k % period) == 0
        held = tuple(np.where(upd, a, b) for a, b in zip(new, held))
        if random_inputs:
            u_T = common.uniform_draw(skT, common.segment_index(k, dt, p["body_hold"]), dtype)
            u_D = common.uniform_draw(skD, common.segment_index(k, dt, p["rand_hold"]), dtype)
        else:
            u_T = u_D = zeros3
        tm = t + 0.5 * dt
        dist = p["amp"] * np.sin(p["omega"] * tm + p["phase"]) + p["rand_amp"] * u_D
        aP = np.stack(held[:3]) + dist
        X, Y, Z = frame
        _, X_T = _unit_velocity(vT, X)
        d_T = _direction(X_T, X, Y, Z)
        aT = np.clip(p["body_bias"] + p["body_amax"] * u_T, -p["body_amax"], p["body_amax"])
        radP, latP = aP[0], _lateral(aP[1], aP[2], d, X, Y, Z)
        radT, latT = aT[0], _lateral(aT[1], aT[2], d_T, X, Y, Z)
        so, sw, sph = p["sin_amp"] * p["sin_omega"], p["sin_omega"], p["sin_phase"]

        def f(tt, s):
            return (s[1], _actuate(radP, latP, s[1]), s[3],
                    _actuate(radT, latT, s[3]) + so * np.cos(sw * tt + sph))

        s = (pP, vP, pT, vT)
        k1_ = f(t, s)
        k2_ = f(t + 0.5 * dt, tuple(x + 0.5 * dt * q for x, q in zip(s, k1_)))
        k3_ = f(t + 0.5 * dt, tuple(x + 0.5 * dt * q for x, q in zip(s, k2_)))
        k4_ = f(t + dt, tuple(x + dt * q for x, q in zip(s, k3_)))
        pP, vP, pT, vT = (x + (dt / 6.0) * (a + 2.0 * b + 2.0 * c + e)
                          for x, a, b, c, e in zip(s, k1_, k2_, k3_, k4_))
        # exact speed V + dt·a^r restored (jaxguide.model.engagement.project_speed)
        V_num = _norm(vP)
        vP = vP * (np.maximum(_norm(s[1]) + dt * radP, 0.0) / np.where(V_num > 0, V_num, 1.0))
        r = _norm(pT - pP)
        eps = r - p["r_d"]
        np.minimum(acc["eps_min"], eps, out=acc["eps_min"])
        np.maximum(acc["eps_max"], eps, out=acc["eps_max"])
        np.minimum(acc["margin_min"], np.minimum(p["b"] - eps, eps + p["a"]), out=acc["margin_min"])
        np.minimum(acc["r_min"], r, out=acc["r_min"])
        acc["effort"] += held[3] * dt
        acc["eps_final"] = eps
    return acc
