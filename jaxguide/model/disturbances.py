"""Disturbance presets: what the pursuer achieves for a guidance command.

The paper's two plants are one plant model (the point-mass kinematics of
eq. (2), ``SimConfig.plant = "kinematic"``) with two disturbance presets,
:data:`DISTURBANCE_PRESETS`:

* ``kinematic`` (P-Kinematic): no disturbance — the achieved body-frame
  accelerations equal the command.
* ``uncertain`` (P-Uncertain): the paper's ``1·sin(t)`` disturbance.  Where
  it enters (docs/errata.md, "Reading choices"): added to each of the
  pursuer's *achieved* body-frame accelerations a^r, a^γ, a^χ, after the
  guidance computed its command, so the law never sees it; it reaches the
  range dynamics through Δ' = −d^r cγ_P cχ_P + d^γ sγ_P cχ_P + d^χ sχ_P,
  |Δ'| ≤ ||d||.
Both are :class:`~jaxguide.model.params.DisturbanceSpec` values
(:func:`disturbance_preset`), so a sweep over disturbance amplitude never
recompiles.  The user-facing ``plant`` value (one of the presets or a plant
model) is resolved by :func:`jaxguide.model.plants.resolve_plant`.

Higher-fidelity plant models (``SimConfig.plant = "lagged" | "quadrotor"``:
autopilot lag, a PX4-style quadrotor with thrust/tilt limits, drag and wind)
live in :mod:`jaxguide.sim.hifi`, with their table of default physical
parameters; sensor noise, alpha-beta rate estimation and measurement delay in
:mod:`jaxguide.sim.sensors`.
"""

from __future__ import annotations

from jaxguide.model import fastmath
from jaxguide.model.names import DISTURBANCE_PRESETS
from jaxguide.model.params import DisturbanceSpec


def uncertain_disturbance() -> DisturbanceSpec:
    """The paper's P-Uncertain disturbance, d(t) = 1·sin(t) m/s² on every channel."""
    return DisturbanceSpec.make(amp=1.0, omega=1.0, phase=0.0)


def disturbance_preset(name: str) -> DisturbanceSpec:
    """The disturbance of a named preset (:data:`DISTURBANCE_PRESETS`)."""
    if name == "kinematic":
        return DisturbanceSpec.make()
    if name == "uncertain":
        return uncertain_disturbance()
    raise ValueError(f"plant: unknown disturbance preset {name!r}; "
                     f"allowed: {', '.join(DISTURBANCE_PRESETS)}")



def disturbance(t, spec: DisturbanceSpec, unit_draw):
    """d(t) = amp ⊙ sin(ω t + φ) + rand_amp ⊙ u, body components (r, γ, χ)."""
    return spec.amp * fastmath.sin(spec.omega * t + spec.phase) + spec.rand_amp * unit_draw


def achieved_acceleration(t, command_body, spec: DisturbanceSpec, unit_draw):
    """Body-frame accelerations the pursuer actually flies."""
    return command_body + disturbance(t, spec, unit_draw)
