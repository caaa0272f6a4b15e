"""Parameter pytrees (swept values) and the static simulation configuration.

Every value a user may sweep is an array *leaf* of a dataclass registered as a
pytree, so ``jax.vmap`` batches it and changing it never recompiles.  What
fixes array shapes or program structure (step size, number of steps,
integrator, law variant, trajectory stride) lives in the frozen, hashable
:class:`SimConfig`, passed as a static argument.

Angles are in radians, lengths in m, speeds in m/s, accelerations in m/s².
Three-vectors of body-frame accelerations are ordered ``(r, gamma, chi)``:
radial (along the velocity), pitch-plane lateral, yaw-plane lateral, as in the
paper's ``u_i = [a_i^r, a_i^gamma, a_i^chi]``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from jaxguide.model.names import HOLD_CHOICES, LAG_CHOICES, PLANT_MODELS  # noqa: F401 (re-exported)


def _leaf(x) -> jax.Array:
    """A parameter value as an array of JAX's default float dtype (f32 or f64)."""
    return jnp.asarray(x, dtype=jnp.result_type(float))


def _vec3(x) -> jax.Array:
    return jnp.broadcast_to(_leaf(x), (3,))


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Gains:
    """Guidance gains.

    Attributes:
        K1: gain of the stabilizing function alpha, eq. (stab_fcn), m⁻² s⁻¹.
        K2: sliding gain of the range law, eq. (ctrl), m/s².
        K_v: speed-law gain, eq. (rad_ctrl), s⁻¹. The paper gives none; the
            default 1 s⁻¹ (docs/errata.md, "Reading choices") gives a 1 s speed time
            constant, slower than the range loop's reaching dynamics.
        w1, w2: pitch / yaw weights of the allocation cost J (Theorem 3).
        phi: boundary-layer width of the switching term in m/s; 0 selects the
            paper's exact ``sign(z)``, phi > 0 uses ``sat(z / phi)``.
    """

    K1: jax.Array
    K2: jax.Array
    K_v: jax.Array
    w1: jax.Array
    w2: jax.Array
    phi: jax.Array

    @classmethod
    def make(cls, K1=0.008, K2=30.0, K_v=1.0, w1=0.5, w2=0.5, phi=0.0) -> "Gains":
        return cls(*(_leaf(v) for v in (K1, K2, K_v, w1, w2, phi)))


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Bounds:
    """Desired range and speed and the asymmetric range-error bounds.

    The safe set is ``-a < eps < b`` with ``eps = r - r_d``, i.e.
    ``r_T = r_d - a < r < r_C = r_d + b`` (Section II-B).
    """

    a: jax.Array
    b: jax.Array
    r_d: jax.Array
    V_d: jax.Array

    @classmethod
    def make(cls, a=5.0, b=15.0, r_d=8.0, V_d=5.0) -> "Bounds":
        return cls(*(_leaf(v) for v in (a, b, r_d, V_d)))


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Limits:
    """Actuator limits and the allocation guard (``inf`` = no limit, the paper).

    Attributes:
        a_lat_max: limit on the lateral norm ``||(a^gamma, a^chi)||``; the
            command is scaled as a vector so its direction, and hence the sign
            of the achieved U, is kept.
        a_r_max: limit on ``|a^r|`` (clipped).
        D_min: floor on the allocation denominator D of Theorem 3 (see
            :func:`jaxguide.model.guidance.allocate`).
    """

    a_lat_max: jax.Array
    a_r_max: jax.Array
    D_min: jax.Array

    @classmethod
    def make(cls, a_lat_max=np.inf, a_r_max=np.inf, D_min=1e-4) -> "Limits":
        return cls(*(_leaf(v) for v in (a_lat_max, a_r_max, D_min)))


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class InitialCondition:
    """Initial engagement in the paper's relative variables.

    The pursuer starts at ``p_P0``; the target at ``p_P0 + r0 X_L(theta0, psi0)``.
    ``gamma_P0, chi_P0`` are measured from the initial LOS frame (docs/errata.md,
    "Reading choices").
    """

    p_P0: jax.Array
    r0: jax.Array
    theta0: jax.Array
    psi0: jax.Array
    V_P0: jax.Array
    gamma_P0: jax.Array
    chi_P0: jax.Array

    @classmethod
    def make(cls, p_P0=(0.0, 0.0, 15.0), r0=float(np.sqrt(288.0)), theta0=0.0,
             psi0=np.pi / 4, V_P0=5.0, gamma_P0=np.deg2rad(10.0),
             chi_P0=np.deg2rad(10.0)) -> "InitialCondition":
        return cls(_vec3(p_P0), *(_leaf(v) for v in (r0, theta0, psi0, V_P0, gamma_P0, chi_P0)))


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class TargetSpec:
    """Target motion: the sum of three terms, each zero by default.

    * a constant part: initial speed ``V_T0`` along the LOS-relative direction
      ``(gamma_T0, chi_T0)`` plus an inertial velocity ``v_offset``;
    * inertial sinusoidal velocity ``sin_amp * sin(sin_omega t + sin_phase)``
      per axis (the paper's MT is ``v_offset = (3.5, 0, 0)``,
      ``sin_amp = (0, 1.5, 1)``, ``sin_omega = (0, 4π/100, 8π/100)``);
    * body-frame accelerations ``(a^r, a^gamma, a^chi)`` = ``body_bias`` plus
      a bounded random piecewise-constant term uniform in
      ``[-body_amax, body_amax]`` redrawn every ``body_hold`` s, the sum
      clipped to ``±body_amax`` (needs ``SimConfig.random_inputs``).
    """

    V_T0: jax.Array
    gamma_T0: jax.Array
    chi_T0: jax.Array
    v_offset: jax.Array
    sin_amp: jax.Array
    sin_omega: jax.Array
    sin_phase: jax.Array
    body_amax: jax.Array
    body_bias: jax.Array
    body_hold: jax.Array
    # Optional deterministic maneuver (worst-case search, jaxguide.analysis.worst_case): unit
    # draws of shape (K, 3) replacing the random draw when
    # SimConfig.target_profile_points = K > 0 (None: no leaf, the default).
    profile: jax.Array | None = None

    @classmethod
    def make(cls, V_T0=0.0, gamma_T0=0.0, chi_T0=0.0, v_offset=0.0, sin_amp=0.0,
             sin_omega=0.0, sin_phase=0.0, body_amax=0.0, body_bias=0.0,
             body_hold=1.0, profile=None) -> "TargetSpec":
        return cls(_leaf(V_T0), _leaf(gamma_T0), _leaf(chi_T0), _vec3(v_offset),
                   _vec3(sin_amp), _vec3(sin_omega), _vec3(sin_phase),
                   _vec3(body_amax), _vec3(body_bias), _leaf(body_hold),
                   None if profile is None else _leaf(profile))


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class DisturbanceSpec:
    """Additive disturbance on the pursuer's achieved body-frame accelerations.

    ``d(t) = amp * sin(omega t + phase) + rand`` per channel ``(r, gamma, chi)``,
    where ``rand`` is uniform in ``[-rand_amp, rand_amp]``, piecewise constant
    over ``rand_hold`` s (needs ``SimConfig.random_inputs``).  P-Uncertain is
    ``amp = 1, omega = 1`` on all three channels (docs/errata.md, "Reading choices").
    """

    amp: jax.Array
    omega: jax.Array
    phase: jax.Array
    rand_amp: jax.Array
    rand_hold: jax.Array

    @classmethod
    def make(cls, amp=0.0, omega=1.0, phase=0.0, rand_amp=0.0, rand_hold=1.0) -> "DisturbanceSpec":
        return cls(_vec3(amp), _vec3(omega), _vec3(phase), _vec3(rand_amp), _leaf(rand_hold))


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class PlantSpec:
    """Parameters of the higher-fidelity pursuer plants (:mod:`jaxguide.sim.hifi`) and sensors
    (:mod:`jaxguide.sim.sensors`).

    Used only when ``SimConfig.plant`` is ``"lagged"`` / ``"quadrotor"`` or
    ``SimConfig.sensors == "filtered"`` or ``SimConfig.delay_max > 0``; the
    kinematic plant ignores them.  Field ``EngagementParams.plant_spec``.  Defaults: a typical 1.5 kg quadrotor (table
    and sources in :mod:`jaxguide.sim.hifi`).

    Lagged plant (the inertial acceleration vector, :mod:`jaxguide.sim.hifi`): ``tau``
    first-order time constant, s (0 = none); ``tau2`` optional second cascaded pole, s (0 =
    first order); ``acc_max`` per body-channel clip of the command, m/s² (inf = none);
    ``jerk_max`` limit on the norm of the lagged vector's rate, m/s³ (inf = none);
    ``rate_max`` per-channel rate limit of the ``SimConfig.lag = "component"`` option, m/s³.

    Quadrotor (PX4 names and defaults: the table in :mod:`jaxguide.sim.hifi`): ``mass`` kg;
    ``thrust_weight`` max thrust / weight (1/MPC_THR_HOVER); ``thr_min``, ``thr_max``
    collective thrust limits as fractions of the max thrust (MPC_THR_MIN, MPC_THR_MAX);
    ``tilt_max`` rad (MPC_TILTMAX_AIR); ``acc_decouple`` 1 = tilt from (a_x, a_y, g)
    (MPC_ACC_DECOUPLE), 0 = from the full vector; attitude P gain ``att_p`` 1/s
    (MC_ROLL_P = MC_PITCH_P), body-rate loop bandwidth ``rate_bw`` rad/s (inf = ideal rate
    loop), body-rate limit ``att_rate_max`` rad/s (MC_ROLLRATE_MAX = MC_PITCHRATE_MAX);
    ``drag`` linear drag coefficient, kg/s; ``drag_ff`` 0..1, the fraction of the drag fed
    forward (0: an acceleration set-point gets none); ``g`` m/s²; wind ``wind`` (xyz, m/s) +
    ``gust_amp ⊙ sin(gust_omega t)`` + bounded piecewise-constant ``gust_rand`` ⊙ u redrawn
    every ``gust_hold`` s.

    Sensors: ``noise_r`` m, ``noise_ang`` rad (bounded uniform, per guidance
    sample); ``ab_alpha``, ``ab_beta`` gains of the alpha-beta filter;
    ``delay`` measurement delay in guidance periods (int, ≤ ``SimConfig.delay_max``).
    """

    tau: jax.Array
    tau2: jax.Array
    acc_max: jax.Array
    jerk_max: jax.Array
    rate_max: jax.Array
    mass: jax.Array
    thrust_weight: jax.Array
    thr_min: jax.Array
    thr_max: jax.Array
    tilt_max: jax.Array
    acc_decouple: jax.Array
    att_p: jax.Array
    rate_bw: jax.Array
    att_rate_max: jax.Array
    drag: jax.Array
    drag_ff: jax.Array
    g: jax.Array
    wind: jax.Array
    gust_amp: jax.Array
    gust_omega: jax.Array
    gust_rand: jax.Array
    gust_hold: jax.Array
    noise_r: jax.Array
    noise_ang: jax.Array
    ab_alpha: jax.Array
    ab_beta: jax.Array
    delay: jax.Array

    @classmethod
    def make(cls, tau=0.1, tau2=0.0, acc_max=np.inf, jerk_max=np.inf, rate_max=np.inf,
             mass=1.5, thrust_weight=2.0, thr_min=0.12, thr_max=1.0, tilt_max=np.deg2rad(45.0),
             acc_decouple=1.0, att_p=6.5, rate_bw=40.0, att_rate_max=np.deg2rad(220.0),
             drag=0.25, drag_ff=0.0, g=9.81, wind=0.0, gust_amp=0.0, gust_omega=1.0,
             gust_rand=0.0, gust_hold=1.0, noise_r=0.0, noise_ang=0.0, ab_alpha=0.5,
             ab_beta=0.2, delay=0) -> "PlantSpec":
        scalars = (tau, tau2)
        quad = (mass, thrust_weight, thr_min, thr_max, tilt_max, acc_decouple, att_p, rate_bw,
                att_rate_max, drag, drag_ff, g)
        return cls(*(_leaf(v) for v in scalars), _vec3(acc_max), _leaf(jerk_max), _vec3(rate_max),
                   *(_leaf(v) for v in quad), _vec3(wind), _vec3(gust_amp), _vec3(gust_omega),
                   _vec3(gust_rand), _leaf(gust_hold), _leaf(noise_r), _leaf(noise_ang),
                   _leaf(ab_alpha), _leaf(ab_beta), jnp.asarray(delay, dtype=jnp.int32))


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class EngagementParams:
    """Everything one engagement needs that may vary across a sweep.

    ``guidance_period_steps`` is the zero-order-hold guidance period in
    integration steps (1 = guidance every step); an integer leaf so a sweep
    over guidance rates does not recompile.
    """

    gains: Gains
    bounds: Bounds
    limits: Limits
    init: InitialCondition
    target: TargetSpec
    disturbance: DisturbanceSpec
    guidance_period_steps: jax.Array
    plant_spec: PlantSpec = field(default_factory=lambda: PlantSpec.make())

    @classmethod
    def make(cls, gains=None, bounds=None, limits=None, init=None, target=None,
             disturbance=None, guidance_period_steps=1, plant_spec=None) -> "EngagementParams":
        return cls(gains or Gains.make(), bounds or Bounds.make(), limits or Limits.make(),
                   init or InitialCondition.make(), target or TargetSpec.make(),
                   disturbance or DisturbanceSpec.make(),
                   jnp.asarray(guidance_period_steps, dtype=jnp.int32),
                   plant_spec or PlantSpec.make())

    def replace(self, **changes) -> "EngagementParams":
        # A bare Python int would become a weakly typed leaf and recompile.
        if "guidance_period_steps" in changes:
            changes["guidance_period_steps"] = jnp.asarray(changes["guidance_period_steps"],
                                                           dtype=jnp.int32)
        return dataclasses.replace(self, **changes)


LawVariant = Literal["corrected", "as_printed"]
Integrator = Literal["rk4", "euler"]
# The pursuer plant models SimConfig.plant selects (the user-facing ``plant``
# values are jaxguide.model.plants.PLANT_CHOICES).
PlantModel = Literal["kinematic", "lagged", "quadrotor"]
SensorModel = Literal["truth", "filtered"]
# How a lateral command is held between guidance updates (SimConfig.hold,
# jaxguide.model.engagement): a fixed inertial vector, a vector turning with the
# velocity (constant-bank turn), or the body components re-expressed every step.
HoldConvention = Literal["inertial", "turning", "body"]
LagMode = Literal["vector", "component"]


@dataclass(frozen=True)
class SimConfig:
    """Static configuration: changing any field recompiles.

    Attributes:
        dt: integration step, s.
        n_steps: number of steps (simulated time ``n_steps * dt``).
        integrator: ``"rk4"`` (default) or ``"euler"``.
        law: ``"corrected"`` (default; barrier term consistent with the proof
            of Theorem 2, docs/errata.md item 1) or ``"as_printed"`` (eq. (ctrl)).
        save_stride: record the trajectory every this many steps; ``None``
            records nothing (metrics only, memory independent of time).
        random_inputs: evaluate the random piecewise-constant target and
            disturbance terms (off: they are skipped at no cost).
        ss_fraction: trailing fraction of the run averaged into ``eps_ss``.
        plant: the pursuer plant model, one of :data:`PLANT_MODELS`
            (``"kinematic"``, the default, or the higher-fidelity ``"lagged"``,
            ``"quadrotor"`` of :mod:`jaxguide.sim.hifi`).
        sensors: ``"truth"`` (default) or ``"filtered"`` (noisy measurements
            and an alpha-beta filter, :mod:`jaxguide.sim.sensors`).
        delay_max: length of the measurement-delay buffer, guidance periods
            (0 = no delay; ``PlantSpec.delay`` picks the delay up to it).
        target_profile_points: K > 0 replaces the target's random draw by
            ``TargetSpec.profile[seg]`` (K equal segments of the run,
            ``seg = floor(K t / tf)``), a deterministic maneuver the
            worst-case search differentiates (:mod:`jaxguide.analysis.worst_case`).
        hold: how the pursuer's lateral command is held between guidance updates, one of
            :data:`HOLD_CHOICES`: ``"inertial"`` (default: the inertial vector of the
            guidance instant, re-projected normal to the velocity — a multirotor's
            acceleration set-point), ``"turning"`` (that vector turns with the velocity at
            the rate it imposes, magnitude kept — a fixed-wing's constant-bank turn),
            ``"body"`` (the body components re-expressed in the current LOS-referenced
            body axes every integration step, the pre-issue-15 behaviour).  With guidance
            every step the three differ only inside a step; ``"inertial"`` is then bit for
            bit the earlier hold.
        lag: the lagged plant lags the inertial acceleration ``"vector"`` (default) or the
            body ``"component"`` triple (a^r, a^γ, a^χ) (the pre-issue-15 lag).
        requirements: ``(name, formula)`` pairs of STL requirements whose robustness the
            scan streams (:mod:`jaxguide.stl`); () streams none (the barrier verdict is
            the metrics' own).
    """

    dt: float = 0.01
    n_steps: int = 10_000
    integrator: Integrator = "rk4"
    law: LawVariant = "corrected"
    save_stride: int | None = None
    random_inputs: bool = False
    ss_fraction: float = field(default=0.2)
    plant: PlantModel = "kinematic"
    sensors: SensorModel = "truth"
    delay_max: int = 0
    target_profile_points: int = 0
    hold: HoldConvention = "inertial"
    lag: LagMode = "vector"
    requirements: tuple = ()

    @property
    def tf(self) -> float:
        return self.n_steps * self.dt

    @classmethod
    def from_duration(cls, tf: float, dt: float = 0.01, **kw) -> "SimConfig":
        return cls(dt=float(dt), n_steps=int(round(tf / dt)), **kw)
