"""The guidance law of Section III: α, α̇, the barrier term, the range law, Theorem 3.

ERRATA items checked here: 1 (barrier term a/b swap; the printed one has a
pole at ε = +a), 6 (the ½ of V_1), 7 (D vanishes for γ_P = 0 and
χ_P ∈ {0, π}; D = w² sin²σ_P for w1 = w2 = w).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from jaxguide.model import guidance as G
from jaxguide.model.guidance import GuidanceInputs
from jaxguide.model.params import Bounds, Gains, Limits

A, B = 5.0, 15.0


def V1(eps, a, b):
    """The proof's barrier Lyapunov function with the ½ of ERRATA item 6."""
    return jnp.where(eps > 0, 0.5 * jnp.log(b**2 / (b**2 - eps**2)),
                     0.5 * jnp.log(a**2 / (a**2 - eps**2)))


def V1_printed(eps, a, b):
    """V_1 exactly as printed in the proof (no ½)."""
    return 2.0 * V1(eps, a, b)


@pytest.fixture
def law(strict_x64):
    return Gains.make(), Bounds.make(a=A, b=B, r_d=8.0, V_d=5.0)


def eps_grid(n=401, margin=1e-3):
    e = np.linspace(-A + margin, B - margin, n)
    return jnp.asarray(np.concatenate([e, [0.0, 1e-9, -1e-9, A - 1e-3]]))


# --------------------------------------------------------------------------- α, α', α̇


def test_alpha_prime_equals_autodiff_and_finite_differences(law):
    gains, bounds = law
    eps = eps_grid()
    grad = jax.vmap(jax.grad(lambda e: G.alpha(e, gains, bounds)))(eps)
    ana = G.alpha_prime(eps, gains, bounds)
    np.testing.assert_allclose(ana, grad, rtol=1e-12, atol=1e-12)
    h = 1e-6
    fd = (G.alpha(eps + h, gains, bounds) - G.alpha(eps - h, gains, bounds)) / (2 * h)
    away = np.abs(np.asarray(eps)) > 1e-4     # central FD straddles the q switch at 0
    np.testing.assert_allclose(np.asarray(ana)[away], np.asarray(fd)[away], rtol=1e-7, atol=1e-7)
    # the closed form of ERRATA.md "Numerics": α' = −K1 ε² (3c² − 5ε²)
    c = np.where(np.asarray(eps) > 0, B, A)
    e = np.asarray(eps)
    np.testing.assert_allclose(ana, -0.008 * e**2 * (3 * c**2 - 5 * e**2), rtol=1e-12, atol=1e-14)


def test_alpha_dot_is_the_time_derivative_along_eps(law, rng):
    gains, bounds = law
    eps0 = jnp.asarray(rng.uniform(-A + 0.5, B - 0.5, 64))
    epsd = jnp.asarray(rng.uniform(-10, 10, 64))
    _, tangent = jax.jvp(lambda e: G.alpha(e, gains, bounds), (eps0,), (epsd,))
    np.testing.assert_allclose(G.alpha_dot(eps0, epsd, gains, bounds), tangent, rtol=1e-12)


def test_alpha_is_continuous_and_c1_at_zero(law):
    gains, bounds = law
    for f in (G.alpha, G.alpha_prime):
        assert abs(float(f(jnp.asarray(1e-7), gains, bounds)) - float(f(jnp.asarray(-1e-7), gains, bounds))) < 1e-12
    # and α has the sign that drives ε to 0
    e = eps_grid()
    nz = np.abs(np.asarray(e)) > 1e-6
    assert np.all(np.sign(np.asarray(G.alpha(e, gains, bounds)))[nz] == -np.sign(np.asarray(e))[nz])


# --------------------------------------------------------------------------- barrier term


def test_corrected_barrier_term_is_dV1_deps(law):
    """ERRATA items 1, 6: B(ε)ε of the corrected law is exactly ∂V₁/∂ε with the ½."""
    _, bounds = law
    eps = eps_grid()
    grad = jax.vmap(jax.grad(lambda e: V1(e, A, B)))(eps)
    np.testing.assert_allclose(G.barrier_term(eps, bounds, "corrected"), grad, rtol=1e-12, atol=1e-15)
    # without the ½ (V₁ as printed) the derivative is twice the term: item 6
    grad2 = jax.vmap(jax.grad(lambda e: V1_printed(e, A, B)))(eps)
    nz = np.abs(np.asarray(eps)) > 1e-3
    ratio = np.asarray(grad2)[nz] / np.asarray(G.barrier_term(eps, bounds, "corrected"))[nz]
    np.testing.assert_allclose(ratio, 2.0, rtol=1e-12)


def test_printed_barrier_term_differs_and_has_a_pole_at_plus_a(law):
    """ERRATA item 1: the printed [q/(a²−ε²) + (1−q)/(b²−ε²)]ε is not ∂V₁/∂ε and blows up at ε = +a."""
    _, bounds = law
    eps = eps_grid()
    printed = np.asarray(G.barrier_term(eps, bounds, "as_printed"))
    grad = np.asarray(jax.vmap(jax.grad(lambda e: V1(e, A, B)))(eps))
    nz = np.abs(np.asarray(eps)) > 1e-3
    rel = np.abs(printed - grad)[nz] / np.abs(grad)[nz]
    assert rel.min() > 0.1        # nowhere equal (a ≠ b), away from ε = 0
    # the pole at ε = +a inside the safe set (a < b): |B ε| → ∞ as ε → a, sign change across
    for d in (1e-2, 1e-4, 1e-6):
        lo = float(G.barrier_term(jnp.asarray(A - d), bounds, "as_printed"))
        hi = float(G.barrier_term(jnp.asarray(A + d), bounds, "as_printed"))
        assert lo > 0.4 / d and hi < -0.4 / d
    # the corrected term is finite and smooth there (only the bounds −a, b are poles)
    at_a = float(G.barrier_term(jnp.asarray(A), bounds, "corrected"))
    np.testing.assert_allclose(at_a, A / (B**2 - A**2), rtol=1e-12)
    assert abs(float(G.barrier_term(jnp.asarray(B - 1e-6), bounds, "corrected"))) > 1e5
    assert abs(float(G.barrier_term(jnp.asarray(-A + 1e-6), bounds, "corrected"))) > 1e5


def test_barrier_term_rejects_unknown_law(law):
    with pytest.raises(ValueError, match="law"):
        G.barrier_term(jnp.asarray(1.0), law[1], "bogus")


# --------------------------------------------------------------------------- range law


def random_inputs(rng, n):
    g = rng.uniform(-1.4, 1.4, n)
    c = rng.uniform(-np.pi, np.pi, n)
    return GuidanceInputs(
        r=jnp.asarray(8.0 + rng.uniform(-A + 0.1, B - 0.1, n)), r_dot=jnp.asarray(rng.uniform(-6, 6, n)),
        centripetal=jnp.asarray(rng.uniform(0, 5, n)), V_P=jnp.asarray(rng.uniform(1, 8, n)),
        cgcx=jnp.asarray(np.cos(g) * np.cos(c)), sgcx=jnp.asarray(np.sin(g) * np.cos(c)),
        sx=jnp.asarray(np.sin(c)))


@pytest.mark.parametrize("variant", ["corrected", "as_printed"])
@pytest.mark.parametrize("phi", [0.0, 0.5])
def test_range_law_is_eq_ctrl(law, rng, variant, phi):
    """U = −(rθ̇² + r cos²θ ψ̇²) − K_v(V_P − V_d)cγcχ + α̇ − K2 sw(z) − B ε, z = ṙ − α."""
    _, bounds = law
    gains = Gains.make(phi=phi)
    m = random_inputs(rng, 200)
    a_r = G.speed_law(m.V_P, gains, bounds)
    np.testing.assert_allclose(a_r, -1.0 * (np.asarray(m.V_P) - 5.0), rtol=1e-14)
    U, z = G.range_law(m, a_r, gains, bounds, variant)
    e = np.asarray(m.r) - 8.0
    c = np.where(e > 0, B, A)
    alpha = -(c**2 - e**2) * 0.008 * e**3
    alpha_dot = -0.008 * e**2 * (3 * c**2 - 5 * e**2) * np.asarray(m.r_dot)
    zz = np.asarray(m.r_dot) - alpha
    sw = np.sign(zz) if phi == 0 else np.clip(zz / phi, -1, 1)
    den = (np.where(e > 0, B**2 - e**2, A**2 - e**2) if variant == "corrected"
           else np.where(e > 0, A**2 - e**2, B**2 - e**2))
    want = (-np.asarray(m.centripetal) - 1.0 * (np.asarray(m.V_P) - 5.0) * np.asarray(m.cgcx)
            + alpha_dot - 30.0 * sw - e / den)
    np.testing.assert_allclose(z, zz, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(U, want, rtol=1e-10, atol=1e-9)


def test_switching_sign_and_boundary_layer(strict_x64):
    z = jnp.asarray([-3.0, -0.2, 0.0, 0.1, 2.0])
    np.testing.assert_array_equal(G.switching(z, jnp.asarray(0.0)), [-1, -1, 0, 1, 1])
    np.testing.assert_allclose(G.switching(z, jnp.asarray(0.5)), [-1, -0.4, 0, 0.2, 1])


# --------------------------------------------------------------------------- allocation


def random_allocation_problems(rng, n):
    g = rng.uniform(-1.5, 1.5, n)
    c = rng.uniform(-np.pi, np.pi, n)
    U = rng.uniform(-500, 500, n)
    w1, w2 = rng.uniform(0.1, 3, n), rng.uniform(0.1, 3, n)
    return np.sin(g) * np.cos(c), np.sin(c), U, w1, w2


def test_allocation_meets_the_constraint_exactly(strict_x64, rng):
    sgcx, sx, U, w1, w2 = random_allocation_problems(rng, 2000)
    gains = Gains.make(w1=w1, w2=w2)
    D_min = 1e-4
    ag, ac, D = G.allocate(jnp.asarray(U), jnp.asarray(sgcx), jnp.asarray(sx), gains, D_min)
    Dn = sgcx**2 * w1**2 + sx**2 * w2**2
    np.testing.assert_allclose(D, Dn, rtol=1e-13)
    ok = Dn >= D_min
    assert ok.mean() > 0.95
    achieved = sgcx * np.asarray(ag) + sx * np.asarray(ac)
    np.testing.assert_allclose(achieved[ok], U[ok], rtol=1e-12, atol=1e-9)
    # the minimum of the weighted norm on the constraint line: J* = |U| / √D
    J = np.asarray(G.allocation_cost(ag, ac, gains))
    np.testing.assert_allclose(J[ok], np.abs(U[ok]) / np.sqrt(Dn[ok]), rtol=1e-12)


def test_allocation_minimizes_J_against_a_1d_search(strict_x64, rng):
    """Theorem 3 vs scipy: minimise J(a^γ) with a^χ = (U − sγcχ a^γ)/sχ on the constraint line."""
    sgcx, sx, U, w1, w2 = random_allocation_problems(rng, 60)
    keep = np.abs(sx) > 0.2
    sgcx, sx, U, w1, w2 = (x[keep] for x in (sgcx, sx, U, w1, w2))
    gains = Gains.make(w1=w1, w2=w2)
    ag, ac, _ = G.allocate(jnp.asarray(U), jnp.asarray(sgcx), jnp.asarray(sx), gains, 1e-4)
    J_alloc = np.asarray(G.allocation_cost(ag, ac, gains))
    for i in range(len(U)):
        def J(x):
            return np.hypot(x / w1[i], (U[i] - sgcx[i] * x) / (sx[i] * w2[i]))
        span = 10 * abs(U[i]) / max(abs(sgcx[i]), 1e-3) + 1.0
        res = minimize_scalar(J, bounds=(-span, span), method="bounded",
                              options=dict(xatol=1e-10 * span, maxiter=2000))
        assert J_alloc[i] <= res.fun * (1 + 1e-9) + 1e-12
        np.testing.assert_allclose(J_alloc[i], res.fun, rtol=1e-7)
        np.testing.assert_allclose(float(ag[i]), res.x, atol=1e-5 * (1 + abs(res.x)))
        # and any move along the line costs more
        for dx in (-1e-2, 1e-2):
            assert J(float(ag[i]) + dx) > J_alloc[i]


def test_errata7_D_vanishes_flying_along_the_los(strict_x64, rng):
    """D = (sγcχ)²w1² + sχ²w2² vanishes for γ_P = 0 and χ_P ∈ {0, π}; = w² sin²σ_P for w1 = w2."""
    def D_of(gam, chi, w1=0.5, w2=0.5):
        return float(G.allocate(jnp.asarray(1.0), jnp.asarray(np.sin(gam) * np.cos(chi)),
                                jnp.asarray(np.sin(chi)), Gains.make(w1=w1, w2=w2), 1e-4)[2])
    assert D_of(0.0, 0.0) == 0.0
    assert D_of(0.0, np.pi) < 1e-30            # straight away from the target: also singular
    assert D_of(0.0, np.pi / 2) > 0.2 and D_of(0.3, 0.0) > 0.02 and D_of(0.3, np.pi) > 0.02
    g, c = rng.uniform(-1.5, 1.5, 500), rng.uniform(-np.pi, np.pi, 500)
    w = 0.7
    D = G.allocate(jnp.ones(500), jnp.asarray(np.sin(g) * np.cos(c)), jnp.asarray(np.sin(c)),
                   Gains.make(w1=w, w2=w), 1e-4)[2]
    sin2_sigma = 1.0 - (np.cos(g) * np.cos(c)) ** 2
    np.testing.assert_allclose(D, w**2 * sin2_sigma, rtol=1e-12, atol=1e-15)


def test_allocation_guard_bounds_the_commands_as_D_vanishes(strict_x64):
    """Near and at D = 0 the commands stay finite, ≤ |U| max(w)/√D_min, and fall to 0 with √D."""
    w1, w2, D_min, U = 0.5, 0.8, 1e-4, 2400.0
    gains = Gains.make(w1=w1, w2=w2)
    bound = abs(U) * max(w1, w2) / np.sqrt(D_min)
    for chi0 in (0.0, np.pi):
        t = np.concatenate([np.geomspace(1e-12, 1.0, 200), [0.0]])    # γ = t, χ = χ0 + t
        gam, chi = t, chi0 + t
        sgcx, sx = np.sin(gam) * np.cos(chi), np.sin(chi)
        ag, ac, D = (np.asarray(x) for x in G.allocate(jnp.full(t.shape, U), jnp.asarray(sgcx),
                                                        jnp.asarray(sx), gains, D_min))
        assert np.all(np.isfinite(ag)) and np.all(np.isfinite(ac))
        mag = np.hypot(ag, ac)
        assert mag.max() <= bound * (1 + 1e-12)
        assert np.asarray(G.allocation_cost(ag, ac, gains)).max() <= abs(U) / np.sqrt(D_min) * (1 + 1e-12)
        small = D < D_min
        assert small.sum() > 20
        # below the floor: exact direction, achieved U scaled by D / D_min (documented authority loss)
        achieved = sgcx * ag + sx * ac
        np.testing.assert_allclose(achieved[small], U * D[small] / D_min, rtol=1e-10, atol=1e-9)
        # commands → 0 with √D at D → 0, not ∞
        tiny = D < 1e-16
        assert np.all(mag[tiny] < bound * 1e-6)
    # and the gradient of the guarded allocation is finite at D = 0
    gr = jax.grad(lambda s: G.allocate(jnp.asarray(U), s, s, gains, D_min)[0])(jnp.asarray(0.0))
    assert np.isfinite(float(gr))


def test_limit_lateral_keeps_direction_and_sign_of_U(strict_x64, rng):
    n = 1000
    ag, ac = rng.normal(0, 100, n), rng.normal(0, 100, n)
    sgcx, sx = rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
    lim = 50.0
    lg, lc = (np.asarray(x) for x in G.limit_lateral(jnp.asarray(ag), jnp.asarray(ac), jnp.asarray(lim)))
    n0, n1 = np.hypot(ag, ac), np.hypot(lg, lc)
    assert np.all(n1 <= lim * (1 + 1e-12))
    under = n0 <= lim
    np.testing.assert_array_equal(lg[under], ag[under])
    np.testing.assert_array_equal(lc[under], ac[under])
    np.testing.assert_allclose(n1[~under], lim, rtol=1e-12)
    # same direction: parallel and not reversed
    np.testing.assert_allclose(ag * lc - ac * lg, 0.0, atol=1e-9 * n0.max() ** 2)
    assert np.all(ag * lg + ac * lc > 0)
    U0, U1 = sgcx * ag + sx * ac, sgcx * lg + sx * lc
    nz = np.abs(U0) > 1e-9
    assert np.all(np.sign(U1[nz]) == np.sign(U0[nz]))
    np.testing.assert_allclose(U1 / np.where(nz, U0, 1.0), np.where(nz, np.minimum(1, lim / n0), 1), rtol=1e-9)
    z = G.limit_lateral(jnp.zeros(3), jnp.zeros(3), jnp.asarray(lim))
    assert np.all(np.asarray(z) == 0.0)


def test_full_law_composes_speed_range_allocation_limits(strict_x64, rng):
    bounds = Bounds.make()
    m = random_inputs(rng, 300)
    gains = Gains.make()
    free = G.guidance(m, gains, bounds, Limits.make(D_min=1e-6))
    a_r = G.speed_law(m.V_P, gains, bounds)
    U, z = G.range_law(m, a_r, gains, bounds)
    np.testing.assert_allclose(free.a_r, a_r)
    np.testing.assert_allclose(free.U, U)
    np.testing.assert_allclose(free.z, z)
    ok = np.asarray(free.D) >= 1e-6
    achieved = np.asarray(m.sgcx) * np.asarray(free.a_gamma) + np.asarray(m.sx) * np.asarray(free.a_chi)
    np.testing.assert_allclose(achieved[ok], np.asarray(U)[ok], rtol=1e-9, atol=1e-8)
    # limits: |a^r| clipped, the radial term of U uses the clipped a^r, lateral norm capped
    lim = G.guidance(m, gains, bounds, Limits.make(a_lat_max=20.0, a_r_max=0.5, D_min=1e-6))
    assert np.all(np.abs(np.asarray(lim.a_r)) <= 0.5)
    U_lim, _ = G.range_law(m, jnp.clip(a_r, -0.5, 0.5), gains, bounds)
    np.testing.assert_allclose(lim.U, U_lim)
    assert np.all(np.hypot(np.asarray(lim.a_gamma), np.asarray(lim.a_chi)) <= 20.0 * (1 + 1e-12))
    np.testing.assert_allclose(lim.J, G.allocation_cost(lim.a_gamma, lim.a_chi, gains))
