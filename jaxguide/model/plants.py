"""The user-facing ``plant`` value: one name for a plant model and a disturbance preset.

Users type one of :data:`PLANT_CHOICES` (``--plant``, the study key
``plant``).  Two of them are the paper's plants, the kinematic plant model
with a disturbance preset (:data:`~jaxguide.model.disturbances.DISTURBANCE_PRESETS`:
``kinematic`` = P-Kinematic, ``uncertain`` = P-Uncertain); the other two are
higher-fidelity plant models (:data:`~jaxguide.model.params.PLANT_MODELS`,
:mod:`jaxguide.sim.hifi`) without disturbance.  :func:`resolve_plant` is the
one place that maps the value to ``(SimConfig.plant, EngagementParams.disturbance)``.
"""

from __future__ import annotations

from jaxguide.model.disturbances import DISTURBANCE_PRESETS, disturbance_preset
from jaxguide.model.names import PLANT_CHOICES
from jaxguide.model.params import DisturbanceSpec


def resolve_plant(name: str) -> tuple[str, DisturbanceSpec]:
    """``(plant model, disturbance)`` of a user-facing plant value (:data:`PLANT_CHOICES`).

    ``kinematic`` / ``uncertain``: the kinematic plant model with that
    disturbance preset; ``lagged`` / ``quadrotor``: that plant model, no
    disturbance (the quadrotor's disturbance is its wind).
    """
    if name not in PLANT_CHOICES:
        raise ValueError(f"plant: unknown plant {name!r}; allowed: {', '.join(PLANT_CHOICES)}")
    if name in DISTURBANCE_PRESETS:
        return "kinematic", disturbance_preset(name)
    return name, disturbance_preset("kinematic")
