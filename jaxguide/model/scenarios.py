"""The paper's Section IV scenarios: ST, CVT, MT on P-Kinematic / P-Uncertain.

Read as in docs/errata.md ("Reading choices"): pursuer at [0, 0, 15] m, target at
[12, 12, 15] m (so r(0) = √288 = 16.97 m, θ = 0, ψ = 45°; the printed 18 m is
docs/errata.md item 5), γ_P = χ_P = 10° relative to the initial LOS, V_P(0) = V_d,
a = 5 m, b = 15 m, K1 = 0.008, K2 = 30, w1 = w2 = 0.5, K_v = 1 s⁻¹ (not given
in the paper), 100 s.

* ST: stationary target; r_d = 8 m, V_d = 5 m/s.
* CVT: 2 m/s along γ_T = χ_T = 10° relative to the initial LOS, constant in
  the inertial frame; r_d = 8 m, V_d = 5 m/s.
* MT: v_T(t) = [3.5, 1.5 sin(4πt/100), sin(8πt/100)] m/s inertial;
  r_d = 12 m, V_d = 8 m/s.
"""

from __future__ import annotations

import math

import numpy as np

from jaxguide.model.names import SCENARIOS
from jaxguide.model.params import Bounds, EngagementParams, Gains, InitialCondition, TargetSpec
from jaxguide.model.plants import resolve_plant

PAPER_TF = 100.0
P0 = np.array([0.0, 0.0, 15.0])
T0 = np.array([12.0, 12.0, 15.0])


def paper_target(name: str) -> TargetSpec:
    """Target spec of a named paper scenario."""
    if name == "ST":
        return TargetSpec.make()
    if name == "CVT":
        return TargetSpec.make(V_T0=2.0, gamma_T0=np.deg2rad(10.0), chi_T0=np.deg2rad(10.0))
    if name == "MT":
        return TargetSpec.make(v_offset=(3.5, 0.0, 0.0), sin_amp=(0.0, 1.5, 1.0),
                               sin_omega=(0.0, 4 * np.pi / 100, 8 * np.pi / 100))
    raise ValueError(f"scenario: unknown scenario {name!r}; allowed: {', '.join(SCENARIOS)}")


def paper_bounds(name: str) -> Bounds:
    """a, b, r_d, V_d of a named paper scenario."""
    if name not in SCENARIOS:
        paper_target(name)  # raises the named error
    r_d, V_d = (12.0, 8.0) if name == "MT" else (8.0, 5.0)
    return Bounds.make(a=5.0, b=15.0, r_d=r_d, V_d=V_d)


def paper_initial(V_d: float) -> InitialCondition:
    """The paper's initial geometry (docs/errata.md item 5 for r(0))."""
    # Scalar libm calls, not NumPy's CPU-dispatched ufuncs: a study's base values
    # are the same on every machine (jaxguide.study.portable).
    dx, dy, dz = (float(c) for c in T0 - P0)
    r0 = math.sqrt(dx * dx + dy * dy + dz * dz)
    return InitialCondition.make(p_P0=P0, r0=r0, theta0=math.asin(dz / r0),
                                 psi0=math.atan2(dy, dx), V_P0=V_d,
                                 gamma_P0=np.deg2rad(10.0), chi_P0=np.deg2rad(10.0))


def paper_scenario(name: str, plant: str = "kinematic", gains: Gains | None = None,
                   **kw) -> EngagementParams:
    """EngagementParams of a paper scenario on a plant (P-Kinematic, P-Uncertain, ...).

    ``plant`` is a user-facing value of :data:`jaxguide.model.plants.PLANT_CHOICES`;
    the parameters take its disturbance (:func:`jaxguide.model.plants.resolve_plant`),
    the plant model itself is ``SimConfig.plant``.
    """
    bounds = paper_bounds(name)
    return EngagementParams.make(gains=gains or Gains.make(), bounds=bounds,
                                 init=paper_initial(float(bounds.V_d)),
                                 target=paper_target(name),
                                 disturbance=resolve_plant(plant)[1], **kw)
