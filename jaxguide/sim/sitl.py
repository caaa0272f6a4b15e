"""The paper's P-SITL-like case: a paper scenario on the quadrotor plant at 20 Hz guidance.

The paper flew its SITL case through PX4 and Gazebo with guidance at 20 Hz;
here it is the quadrotor plant of :mod:`jaxguide.sim.hifi`
(``SimConfig(plant="quadrotor")``) with the guidance period, boundary layer and
lateral command limit below.
"""

from __future__ import annotations

import numpy as np

from jaxguide.model.params import EngagementParams, Gains, Limits, PlantSpec
from jaxguide.model.scenarios import paper_scenario

SITL_GUIDANCE_DT = 0.05     # the paper's 20 Hz guidance loop
# Boundary layer, m/s: the sampled z-loop z+ = (1 - K2 h / phi) z + h Delta is stable only for
# phi > K2 h / 2 = 0.75 m/s (K2 = 30, h = 0.05 s).  At 0.5 the P-SITL cases ride a
# full-authority limit cycle; 1.0 is the smallest tried value clear of the rule with no late
# sample at the lateral limit on ST, CVT and MT (python -m benchmarks.guidance_rate --only phi).
SITL_PHI = 1.0


def sitl_a_lat_max(spec: PlantSpec | None = None) -> float:
    """Lateral command limit matched to the airframe: g tan(tilt_max) (≈ 9.8 m/s² at 45°)."""
    spec = spec or PlantSpec.make()
    return float(np.round(float(spec.g) * np.tan(float(spec.tilt_max)), 1))


def sitl_scenario(name: str, dt: float = 0.01, spec: PlantSpec | None = None,
                  guidance_dt: float = SITL_GUIDANCE_DT, phi: float = SITL_PHI,
                  a_lat_max: float | None = None) -> EngagementParams:
    """A paper scenario as the P-SITL-like case: quadrotor plant (``SimConfig(plant="quadrotor")``),
    guidance at 20 Hz with zero-order hold, boundary layer φ = :data:`SITL_PHI` and the lateral
    command limited to the airframe's tilt-limited authority."""
    spec = spec or PlantSpec.make()
    amax = sitl_a_lat_max(spec) if a_lat_max is None else a_lat_max
    return paper_scenario(name, gains=Gains.make(phi=phi), limits=Limits.make(a_lat_max=amax),
                          guidance_period_steps=max(1, int(round(guidance_dt / dt))), plant_spec=spec)
