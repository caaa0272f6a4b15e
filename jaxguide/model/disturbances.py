"""Pursuer plants: what the pursuer achieves for a guidance command.

* ``kinematic`` (P-Kinematic): the point-mass kinematics of eq. (2) — the
  achieved body-frame accelerations equal the command.
* ``uncertain`` (P-Uncertain): the same plus the paper's ``1·sin(t)``
  disturbance.  Where it enters (ERRATA.md, "Reading choices"): added to each
  of the pursuer's *achieved* body-frame accelerations a^r, a^γ, a^χ, after
  the guidance computed its command, so the law never sees it; it reaches the
  range dynamics through Δ' = −d^r cγ_P cχ_P + d^γ sγ_P cχ_P + d^χ sχ_P,
  |Δ'| ≤ ||d||.
Both are :class:`~jaxguide.model.params.DisturbanceSpec` values (``uncertain`` is
:func:`uncertain_disturbance`), so a sweep over disturbance amplitude never
recompiles.

Higher-fidelity plants (``SimConfig.plant = "lagged" | "quadrotor"``: autopilot
lag, a PX4-style quadrotor with thrust/tilt limits, drag and wind), sensor
noise, alpha-beta rate estimation and measurement delay live in
:mod:`jaxguide.sim.hifi`, with their table of default physical parameters.
"""

from __future__ import annotations


from jaxguide.model import fastmath
from jaxguide.model.params import DisturbanceSpec

PLANTS = ("kinematic", "uncertain")


def uncertain_disturbance() -> DisturbanceSpec:
    """The paper's P-Uncertain disturbance, d(t) = 1·sin(t) m/s² on every channel."""
    return DisturbanceSpec.make(amp=1.0, omega=1.0, phase=0.0)


def disturbance_for(plant: str) -> DisturbanceSpec:
    """The disturbance a named paper plant implies."""
    if plant == "kinematic":
        return DisturbanceSpec.make()
    if plant == "uncertain":
        return uncertain_disturbance()
    raise ValueError(f"plant: unknown plant {plant!r}; allowed: {', '.join(PLANTS)}")


def disturbance(t, spec: DisturbanceSpec, unit_draw):
    """d(t) = amp ⊙ sin(ω t + φ) + rand_amp ⊙ u, body components (r, γ, χ)."""
    return spec.amp * fastmath.sin(spec.omega * t + spec.phase) + spec.rand_amp * unit_draw


def achieved_acceleration(t, command_body, spec: DisturbanceSpec, unit_draw):
    """Body-frame accelerations the pursuer actually flies."""
    return command_body + disturbance(t, spec, unit_draw)
