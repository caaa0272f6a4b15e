"""The one definition of every list of names a user can type, free of JAX.

Only tuples of strings, no import beyond the standard library: the command line
checks a name (``--scenario``, ``--plant``, ``--law``, ``--integrator``,
``--hold``, ``--tune-names``, ...) against these lists, and refuses a wrong one in
milliseconds, before it imports the library and JAX.  The
modules that give each list its meaning import it from here and re-export it
(``jaxguide.model.scenarios.SCENARIOS``, ``jaxguide.model.plants.PLANT_CHOICES``, ...).
"""

from __future__ import annotations

#: The paper's Section IV scenarios (jaxguide.model.scenarios): stationary,
#: constant-velocity and maneuvering target.
SCENARIOS = ("ST", "CVT", "MT")

#: Pursuer plant models, SimConfig.plant (jaxguide.model.params).
PLANT_MODELS = ("kinematic", "lagged", "quadrotor")

#: Disturbance presets (jaxguide.model.disturbances): P-Kinematic, P-Uncertain.
DISTURBANCE_PRESETS = ("kinematic", "uncertain")

#: The user-facing ``plant`` values (jaxguide.model.plants.resolve_plant): the
#: disturbance presets on the kinematic plant, then the other plant models.
PLANT_CHOICES = DISTURBANCE_PRESETS + tuple(m for m in PLANT_MODELS if m not in DISTURBANCE_PRESETS)

#: How a lateral command is held between guidance updates, SimConfig.hold.
HOLD_CHOICES = ("inertial", "turning", "body")

#: How the lagged plant lags its command, SimConfig.lag.
LAG_CHOICES = ("vector", "component")

#: What the law sees, SimConfig.sensors: the true geometry or filtered noisy measurements.
SENSOR_CHOICES = ("truth", "filtered")

#: Law variants, SimConfig.law: the barrier term the proof of Theorem 2 needs
#: (docs/errata.md item 1) or eq. (ctrl) as printed.
LAWS = ("corrected", "as_printed")

#: Fixed-step integrators, SimConfig.integrator (jaxguide.sim.stepkit).
INTEGRATORS = ("rk4", "euler")

#: Figure file formats (--format; jaxguide.analysis.document).
FIGURE_FORMATS = ("png", "svg", "pdf")

#: Gains the gradient tuning may move (jaxguide.analysis.tuning.tune_gains).
TUNE_NAMES = ("K1", "K2", "K_v", "w1", "w2")

