"""Numba peer: a per-engagement scalar loop, ``@njit(parallel=True)`` with ``prange`` over engagements.

Same formulation as jaxguide and the NumPy peer (see :mod:`benchmarks.peers`),
written the way a Numba user would: one engagement's whole time loop in
scalar code, engagements spread over the cores.  Optional: needs ``numba``
(``pip install -e ".[bench]"``); :data:`AVAILABLE` says whether it imported.
"""

from __future__ import annotations

import math

import numpy as np

from . import common

try:
    import numba
    from numba import njit, prange

    AVAILABLE = True
except ImportError:  # pragma: no cover - exercised where numba is absent
    numba = None
    AVAILABLE = False

# Row layout of the packed parameter matrix (NPAR, B).
_SC = common.SCALARS
_VEC = common.VECTORS
_IDX = {n: i for i, n in enumerate(_SC)}
for _j, _n in enumerate(_VEC):
    _IDX[_n] = len(_SC) + 3 * _j
NPAR = len(_SC) + 3 * len(_VEC)


def pack_matrix(params, dtype=np.float64):
    p = common.pack(params, dtype)
    B = p["K1"].shape[0]
    P = np.empty((NPAR, B), dtype)
    for n in _SC:
        P[_IDX[n]] = p[n]
    for n in _VEC:
        P[_IDX[n]:_IDX[n] + 3] = p[n]
    return P


if AVAILABLE:
    I = _IDX  # noqa: E741
    iK1, iK2, iKv, iw1, iw2, iphi = I["K1"], I["K2"], I["K_v"], I["w1"], I["w2"], I["phi"]
    ia, ib, ird, iVd = I["a"], I["b"], I["r_d"], I["V_d"]
    ilat, iarm, iDmin, ihold, irhold, iper = (I["a_lat_max"], I["a_r_max"], I["D_min"],
                                              I["body_hold"], I["rand_hold"], I["period"])
    isa, iso, isp, iam, ibb = I["sin_amp"], I["sin_omega"], I["sin_phase"], I["body_amax"], I["body_bias"]
    idamp, idom, idph, idra = I["amp"], I["omega"], I["phase"], I["rand_amp"]
    MASK = np.uint64(0xFFFFFFFF)

    @njit(inline="always")
    def _mix32(x):
        x = x & MASK
        x ^= x >> np.uint64(16)
        x = (x * np.uint64(common.M1)) & MASK
        x ^= x >> np.uint64(15)
        x = (x * np.uint64(common.M2)) & MASK
        x ^= x >> np.uint64(16)
        return x

    @njit(inline="always")
    def _draw(skey, seg, c):
        h = _mix32(skey ^ _mix32(np.uint64(seg) & MASK))
        if c:
            h = _mix32((h + np.uint64((c * common.GOLDEN) & 0xFFFFFFFF)) & MASK)
        else:
            h = _mix32(h)
        j = np.int64(h >> np.uint64(8)) - (1 << 23)
        return (j + 0.5) * 2.0 ** -23

    @njit(inline="always")
    def _frame(rx, ry, rz):
        r = math.sqrt(rx * rx + ry * ry + rz * rz)
        rr = r if r > 0 else 1.0
        Xx, Xy, Xz = rx / rr, ry / rr, rz / rr
        c = math.sqrt(Xx * Xx + Xy * Xy)
        if c > 1e-9:
            Yx, Yy = -Xy / c, Xx / c
        else:
            Yx, Yy = 0.0, 1.0
        Zx, Zy, Zz = -Xz * Yy, Xz * Yx, Xx * Yy - Xy * Yx
        return r, Xx, Xy, Xz, Yx, Yy, Zx, Zy, Zz

    @njit(inline="always")
    def _direction(vx, vy, vz, Xx, Xy, Xz, Yx, Yy, Zx, Zy, Zz):
        sp = math.sqrt(vx * vx + vy * vy + vz * vz)
        if sp > 1e-12:
            ux, uy, uz = vx / sp, vy / sp, vz / sp
        else:
            ux, uy, uz = Xx, Xy, Xz
        cgcx = ux * Xx + uy * Xy + uz * Xz
        cgsx = ux * Yx + uy * Yy
        sg = ux * Zx + uy * Zy + uz * Zz
        cg2 = cgcx * cgcx + cgsx * cgsx
        if cg2 > 1e-12:
            cg = math.sqrt(cg2)
            cx, sx = cgcx / cg, cgsx / cg
        else:
            cg, cx, sx = 0.0, 1.0, 0.0
        return sp, cgcx, cgsx, sg, cg, cx, sx

    @njit(inline="always")
    def _lateral(ag, ac, sg, cg, cx, sx, Xx, Xy, Xz, Yx, Yy, Zx, Zy, Zz):
        cX = -ac * sx - ag * sg * cx
        cY = ac * cx - ag * sg * sx
        cZ = ag * cg
        return (cX * Xx + cY * Yx + cZ * Zx, cX * Xy + cY * Yy + cZ * Zy, cX * Xz + cZ * Zz)

    @njit(inline="always")
    def _actuate(rad, lx, ly, lz, vx, vy, vz):
        sp = math.sqrt(vx * vx + vy * vy + vz * vz)
        s = sp if sp > 0 else 1.0
        ux, uy, uz = vx / s, vy / s, vz / s
        d = lx * ux + ly * uy + lz * uz
        return rad * ux + lx - d * ux, rad * uy + ly - d * uy, rad * uz + lz - d * uz

    @njit(parallel=True, fastmath=False, cache=True)
    def _run(P, S0, skT, skD, n_steps, dt, random_inputs, corrected, out):
        B = P.shape[1]
        for e in prange(B):
            y = np.empty(12)
            for q in range(12):
                y[q] = S0[q, e]
            K1, K2, Kv, w1, w2, phi = P[iK1, e], P[iK2, e], P[iKv, e], P[iw1, e], P[iw2, e], P[iphi, e]
            a, b, rd, Vd = P[ia, e], P[ib, e], P[ird, e], P[iVd, e]
            latmax, armax, Dmin = P[ilat, e], P[iarm, e], P[iDmin, e]
            hold, rhold, period = P[ihold, e], P[irhold, e], np.int64(P[iper, e])
            kT, kD = skT[e], skD[e]
            w1s, w2s = w1 * w1, w2 * w2
            h_ar = h_ag = h_ac = h_J = 0.0
            eps_min = eps_max = eps_fin = margin = rmin = effort = 0.0
            ys = np.empty(12)
            kk = np.empty((4, 12))
            aT = np.zeros(3)
            for k in range(-1, n_steps):
                # geometry at the current state
                r, Xx, Xy, Xz, Yx, Yy, Zx, Zy, Zz = _frame(y[6] - y[0], y[7] - y[1], y[8] - y[2])
                if k == -1:
                    eps = r - rd
                    eps_min = eps_max = eps_fin = eps
                    margin = min(b - eps, eps + a)
                    rmin = r
                V_P, cgcx, cgsx, sg, cg, cx, sx = _direction(y[3], y[4], y[5], Xx, Xy, Xz, Yx, Yy, Zx, Zy, Zz)
                wx, wy, wz = y[9] - y[3], y[10] - y[4], y[11] - y[5]
                r_dot = wx * Xx + wy * Xy + wz * Xz
                cen = max(wx * wx + wy * wy + wz * wz - r_dot * r_dot, 0.0) / (r if r > 0 else 1.0)
                sgcx = sg * cx
                # guidance
                a_r = min(max(-Kv * (V_P - Vd), -armax), armax)
                eps = r - rd
                e2 = eps * eps
                c = b if eps > 0 else a
                alpha = -(c * c - e2) * K1 * eps * eps * eps
                z = r_dot - alpha
                adot = -K1 * e2 * (3.0 * c * c - 5.0 * e2) * r_dot
                if phi > 0:
                    sw = min(max(z / phi, -1.0), 1.0)
                else:
                    sw = 1.0 if z > 0 else (-1.0 if z < 0 else 0.0)
                if corrected:
                    den = b * b - e2 if eps > 0 else a * a - e2
                else:
                    den = a * a - e2 if eps > 0 else b * b - e2
                U = -cen + a_r * cgcx + adot - K2 * sw - eps / den
                D = sgcx * sgcx * w1s + sx * sx * w2s
                kq = U / max(D, Dmin)
                ag, ac = sgcx * w1s * kq, sx * w2s * kq
                nn = math.sqrt(ag * ag + ac * ac)
                sc = min(1.0, latmax / (nn if nn > 0 else 1.0))
                ag, ac = ag * sc, ac * sc
                J = math.sqrt((ag / w1) ** 2 + (ac / w2) ** 2)
                if k == -1 or (k % period) == 0:
                    h_ar, h_ag, h_ac, h_J = a_r, ag, ac, J
                if k == -1:
                    continue
                t = k * dt
                tm = t + 0.5 * dt
                aP0, aP1, aP2 = h_ar, h_ag, h_ac
                segT = np.int64(math.floor((k + 0.5) * dt / hold))
                segD = np.int64(math.floor((k + 0.5) * dt / rhold))
                for q in range(3):
                    uT = _draw(kT, segT, q) if random_inputs else 0.0
                    uD = _draw(kD, segD, q) if random_inputs else 0.0
                    dq = P[idamp + q, e] * math.sin(P[idom + q, e] * tm + P[idph + q, e]) + P[idra + q, e] * uD
                    if q == 0:
                        aP0 += dq
                    elif q == 1:
                        aP1 += dq
                    else:
                        aP2 += dq
                    am = P[iam + q, e]
                    aT[q] = min(max(P[ibb + q, e] + am * uT, -am), am)
                lPx, lPy, lPz = _lateral(aP1, aP2, sg, cg, cx, sx, Xx, Xy, Xz, Yx, Yy, Zx, Zy, Zz)
                _, tcgcx, tcgsx, tsg, tcg, tcx, tsx = _direction(y[9], y[10], y[11], Xx, Xy, Xz, Yx, Yy, Zx, Zy, Zz)
                lTx, lTy, lTz = _lateral(aT[1], aT[2], tsg, tcg, tcx, tsx, Xx, Xy, Xz, Yx, Yy, Zx, Zy, Zz)
                # RK4
                for st in range(4):
                    if st == 0:
                        for q in range(12):
                            ys[q] = y[q]
                        ts = t
                    else:
                        h = dt if st == 3 else 0.5 * dt
                        for q in range(12):
                            ys[q] = y[q] + h * kk[st - 1, q]
                        ts = t + h
                    ax, ay, az = _actuate(aP0, lPx, lPy, lPz, ys[3], ys[4], ys[5])
                    bx, by, bz = _actuate(aT[0], lTx, lTy, lTz, ys[9], ys[10], ys[11])
                    bx += P[isa, e] * P[iso, e] * math.cos(P[iso, e] * ts + P[isp, e])
                    by += P[isa + 1, e] * P[iso + 1, e] * math.cos(P[iso + 1, e] * ts + P[isp + 1, e])
                    bz += P[isa + 2, e] * P[iso + 2, e] * math.cos(P[iso + 2, e] * ts + P[isp + 2, e])
                    kk[st, 0], kk[st, 1], kk[st, 2] = ys[3], ys[4], ys[5]
                    kk[st, 3], kk[st, 4], kk[st, 5] = ax, ay, az
                    kk[st, 6], kk[st, 7], kk[st, 8] = ys[9], ys[10], ys[11]
                    kk[st, 9], kk[st, 10], kk[st, 11] = bx, by, bz
                V_exact = max(math.sqrt(y[3] * y[3] + y[4] * y[4] + y[5] * y[5]) + dt * aP0, 0.0)
                for q in range(12):
                    y[q] = y[q] + (dt / 6.0) * (kk[0, q] + 2.0 * kk[1, q] + 2.0 * kk[2, q] + kk[3, q])
                # exact speed restored (jaxguide.model.engagement.project_speed)
                V_num = math.sqrt(y[3] * y[3] + y[4] * y[4] + y[5] * y[5])
                sc = V_exact / (V_num if V_num > 0 else 1.0)
                y[3], y[4], y[5] = y[3] * sc, y[4] * sc, y[5] * sc
                dx, dy, dz = y[6] - y[0], y[7] - y[1], y[8] - y[2]
                r = math.sqrt(dx * dx + dy * dy + dz * dz)
                eps = r - rd
                eps_min = min(eps_min, eps)
                eps_max = max(eps_max, eps)
                margin = min(margin, min(b - eps, eps + a))
                rmin = min(rmin, r)
                effort += h_J * dt
                eps_fin = eps
            out[0, e], out[1, e], out[2, e] = eps_min, eps_max, eps_fin
            out[3, e], out[4, e], out[5, e] = margin, rmin, effort


def simulate(keys, params, n_steps, dt=0.01, random_inputs=True, law="corrected", dtype=np.float64):
    """Simulate a batch; returns the metric dict of :data:`common.METRICS` (each (B,))."""
    if not AVAILABLE:
        raise RuntimeError("numba is not installed (pip install -e '.[bench]')")
    P = pack_matrix(params, dtype)
    S0 = np.ascontiguousarray(np.concatenate(common.initial_state(params, dtype)), dtype)
    k0, k1 = common.key_words(keys)
    skT = common.stream_key(k0, k1, 0).astype(np.uint64)
    skD = common.stream_key(k0, k1, 1).astype(np.uint64)
    out = np.empty((6, P.shape[1]), dtype)
    _run(P, S0, skT, skD, int(n_steps), float(dt), bool(random_inputs), law == "corrected", out)
    return dict(zip(common.METRICS, out))
