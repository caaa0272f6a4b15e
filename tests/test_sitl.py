"""The P-SITL default boundary layer.

``SITL_PHI`` is chosen from ``python -m benchmarks.guidance_rate --only phi``: the sampled
z-loop z⁺ = (1 − K2 h/φ) z + hΔ is stable only for φ > K2 h / 2 (0.75 m/s at 20 Hz with the
paper's K2 = 30).  Below it (φ = 0.5, the earlier default) the ST case rides a full-authority
limit cycle; at the default it does not.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxguide.model.params import SimConfig
from jaxguide.sim import simulate as integrate
from jaxguide.sim.sitl import SITL_GUIDANCE_DT, SITL_PHI, sitl_a_lat_max, sitl_scenario


def test_sitl_phi_meets_the_sampled_stability_rule():
    p = sitl_scenario("ST", dt=0.01)
    assert float(p.gains.phi) == SITL_PHI
    assert int(p.guidance_period_steps) * 0.01 == pytest.approx(SITL_GUIDANCE_DT)
    assert SITL_PHI > float(p.gains.K2) * SITL_GUIDANCE_DT / 2


def test_sitl_phi_ends_the_full_authority_limit_cycle():
    """ST, 60 s: after convergence the φ = 0.5 loop grows into a limit cycle (from about 40 s);
    in 50–60 s its lateral command sits at the limit in over a third of the samples, at
    SITL_PHI in almost none, and SITL_PHI's ε offset is smaller."""
    cfg = SimConfig.from_duration(60.0, 0.01, plant="quadrotor", save_stride=1)
    plist = [sitl_scenario("ST", phi=phi) for phi in (0.5, SITL_PHI)]
    P = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *plist)
    m, traj = integrate.simulate_batch(jax.random.split(jax.random.PRNGKey(0), 2), P, cfg)
    late = np.asarray(traj["t"][0]) > 50.0
    lat = np.hypot(np.asarray(traj["a_gamma"]), np.asarray(traj["a_chi"]))[:, late]
    at_limit = np.mean(lat >= 0.97 * sitl_a_lat_max(), axis=1)
    assert at_limit[0] > 0.35 and at_limit[1] < 0.02, at_limit
    eps_ss = np.asarray(m["eps_ss"])
    assert eps_ss[1] < eps_ss[0], eps_ss


@pytest.mark.parametrize("r,V", [(8.0, 5.0), (12.0, 8.0)])
def test_alpha_beta_range_rate_bias_on_an_orbit(r, V):
    """The α-β filter (default gains, 20 Hz) on a circular orbit: the estimated range rate is
    biased by (2α − β)/(2β) · (V²/r) T, as the sensors module docstring states."""
    from jaxguide.model.params import PlantSpec
    from jaxguide.sim.sensors import alpha_beta

    spec, T, w = PlantSpec.make(), SITL_GUIDANCE_DT, V / r
    a, b = float(spec.ab_alpha), float(spec.ab_beta)
    t = np.arange(0.0, 40.0, T)
    p = np.stack([r * np.cos(w * t), r * np.sin(w * t), 0 * t])
    x, v, rdot = p[:, 0], np.array([0.0, V, 0.0]), []
    for k in range(1, len(t)):
        x, v = (np.asarray(y) for y in alpha_beta(x, v, p[:, k], T, spec))
        rdot.append(v @ x / np.linalg.norm(x))
    assert np.mean(rdot[-100:]) == pytest.approx((2 * a - b) / (2 * b) * V ** 2 / r * T, rel=0.02)
