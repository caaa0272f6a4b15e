"""The parameter table: every value a study may set, its table columns, domain and unit.

The names, their order and their grouping are read from the parameter
dataclasses of :mod:`jaxguide.model.params` (``dataclasses.fields`` of each
group of :class:`~jaxguide.model.params.EngagementParams`): a group's field
``f`` is the parameter ``f`` (``target.f`` and ``disturbance.f`` for the
target and disturbance groups).  What a dataclass does not say is written
here once per parameter: its domain, unit and, for a 3-vector, whether its
components are inertial (``_x _y _z``) or body channels (``_r _gamma _chi``).
A field that is missing from that table (or listed in :data:`NOT_IN_TABLE`)
fails at import, so a new field cannot be silently left out.

Parameters that are no dataclass field: ``guidance_dt`` (s; the table's
``guidance_period_steps`` is ``guidance_dt / dt``) and the multipliers
``target.sin_amp_scale``, ``target.body_amax_scale``,
``disturbance.amp_scale``, ``disturbance.rand_amp_scale`` (default 1) of
the vector they scale.

Every parameter is one table column (a scalar) or three (``v_x, v_y, v_z`` /
``v_r, v_gamma, v_chi``); :data:`ADDRESS` maps every addressable name (a
whole parameter or one component) to its columns.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass

from jaxguide.model.plants import PLANT_CHOICES
from jaxguide.model.params import EngagementParams

XYZ = ("x", "y", "z")
RGC = ("r", "gamma", "chi")
STUDY_PLANTS = PLANT_CHOICES
ALLOWED_DOMAIN = {"pos": "> 0", "pos_inf": "> 0 or inf", "nonneg": ">= 0", "any": "any finite value"}


@dataclass(frozen=True)
class ParamDef:
    """One sweepable parameter.

    Attributes:
        name: public name (``K1``, ``target.sin_amp``, ...).
        comps: component suffixes of a 3-vector, or ``None`` for a scalar.
        domain: ``pos`` (> 0), ``pos_inf`` (> 0 or inf), ``nonneg`` (>= 0), ``any``.
        unit: for messages.
        group: the :class:`EngagementParams` field holding it (``gains``, ...);
            ``None`` for a parameter of the table only (``guidance_dt``, scales).
        field: its field name in that group.
    """

    name: str
    comps: tuple[str, ...] | None
    domain: str
    unit: str = ""
    group: str | None = None
    field: str | None = None

    @property
    def columns(self) -> tuple[str, ...]:
        if self.comps is None:
            return (self.name,)
        return tuple(f"{self.name}_{c}" for c in self.comps)


def _i(domain="any", unit="", comps=None):
    return domain, unit, comps


# Domain, unit and components of every dataclass field in the table (by public name).
_FIELD_INFO = {
    "K1": _i("pos"), "K2": _i("pos", "m/s^2"), "K_v": _i("pos", "1/s"), "w1": _i("pos"),
    "w2": _i("pos"), "phi": _i("nonneg", "m/s"),
    "a": _i("pos", "m"), "b": _i("pos", "m"), "r_d": _i("pos", "m"), "V_d": _i("pos", "m/s"),
    "a_lat_max": _i("pos_inf", "m/s^2"), "a_r_max": _i("pos_inf", "m/s^2"), "D_min": _i("pos"),
    "p_P0": _i(unit="m", comps=XYZ), "r0": _i("pos", "m"), "theta0": _i(unit="rad"),
    "psi0": _i(unit="rad"), "V_P0": _i("pos", "m/s"), "gamma_P0": _i(unit="rad"),
    "chi_P0": _i(unit="rad"),
    "target.V_T0": _i(unit="m/s"), "target.gamma_T0": _i(unit="rad"),
    "target.chi_T0": _i(unit="rad"), "target.v_offset": _i(unit="m/s", comps=XYZ),
    "target.sin_amp": _i(unit="m/s", comps=XYZ), "target.sin_omega": _i(unit="rad/s", comps=XYZ),
    "target.sin_phase": _i(unit="rad", comps=XYZ),
    "target.body_amax": _i("nonneg", "m/s^2", RGC), "target.body_bias": _i(unit="m/s^2", comps=RGC),
    "target.body_hold": _i("pos", "s"),
    "disturbance.amp": _i(unit="m/s^2", comps=RGC), "disturbance.omega": _i(unit="rad/s", comps=RGC),
    "disturbance.phase": _i(unit="rad", comps=RGC),
    "disturbance.rand_amp": _i("nonneg", "m/s^2", RGC), "disturbance.rand_hold": _i("pos", "s"),
    # higher-fidelity plants (PlantSpec; used with base.plant = "lagged" | "quadrotor")
    "tau": _i("nonneg", "s"), "tau2": _i("nonneg", "s"),
    "acc_max": _i("pos_inf", "m/s^2", RGC), "jerk_max": _i("pos_inf", "m/s^3"),
    "rate_max": _i("pos_inf", "m/s^3", RGC),
    "mass": _i("pos", "kg"), "thrust_weight": _i("pos"), "thr_min": _i("nonneg"),
    "thr_max": _i("pos"), "tilt_max": _i("pos", "rad"), "acc_decouple": _i("nonneg"),
    "att_p": _i("pos_inf", "1/s"), "rate_bw": _i("pos_inf", "rad/s"),
    "att_rate_max": _i("pos_inf", "rad/s"), "drag": _i("nonneg", "kg/s"),
    "drag_ff": _i("nonneg"), "wind": _i(unit="m/s", comps=XYZ), "gust_amp": _i(unit="m/s", comps=XYZ),
    "gust_omega": _i(unit="rad/s", comps=XYZ), "gust_rand": _i("nonneg", "m/s", XYZ),
    "gust_hold": _i("pos", "s"),
}
# Fields a study cannot set: every engagement gets the dataclass default.
NOT_IN_TABLE = ("target.profile", "g", "noise_r", "noise_ang", "ab_alpha", "ab_beta", "delay")
# Name prefix of a group's parameters (other groups: none).
_PREFIX = {"target": "target.", "disturbance": "disturbance."}
# The vectors that have a multiplier ``NAME_scale``, and the parameter each multiplier follows.
SCALED = {"target.sin_amp": "target.sin_phase", "target.body_amax": "target.body_amax",
          "disturbance.amp": "disturbance.amp", "disturbance.rand_amp": "disturbance.rand_amp"}
SCALES = {v: f"{v}_scale" for v in SCALED}
GUIDANCE_DT = ParamDef("guidance_dt", None, "pos", "s")
_GUIDANCE_DT_AFTER = "init"     # its column follows the initial condition's


def _groups() -> tuple[tuple[str, type], ...]:
    """``(field name, dataclass)`` of the parameter groups of EngagementParams, in order."""
    hints = typing.get_type_hints(EngagementParams)
    return tuple((f.name, hints[f.name]) for f in dataclasses.fields(EngagementParams)
                 if dataclasses.is_dataclass(hints[f.name]))


GROUPS = _groups()


def public_name(group: str, field: str) -> str:
    """The parameter name of field ``field`` of group ``group`` (``target.V_T0``, ``K1``)."""
    return _PREFIX.get(group, "") + field


def _scale_def(vector: ParamDef) -> ParamDef:
    return ParamDef(SCALES[vector.name], None, vector.domain)


def _derive() -> tuple[ParamDef, ...]:
    info = dict(_FIELD_INFO)
    out: list[ParamDef] = []
    for group, cls in GROUPS:
        for f in dataclasses.fields(cls):
            name = public_name(group, f.name)
            if name in NOT_IN_TABLE:
                continue
            if name not in info:
                raise TypeError(f"jaxguide.study.schema: {cls.__name__}.{f.name} has no domain and "
                                "unit (_FIELD_INFO) and is not in NOT_IN_TABLE")
            domain, unit, comps = info.pop(name)
            out.append(ParamDef(name, comps, domain, unit, group, f.name))
        if group == _GUIDANCE_DT_AFTER:
            out.append(GUIDANCE_DT)
    if info:
        raise TypeError(f"jaxguide.study.schema: _FIELD_INFO names no dataclass field: {sorted(info)}")
    for vector, after in SCALED.items():
        pos = next(i for i, p in enumerate(out) if p.name == after)
        out.insert(pos + 1, _scale_def(next(p for p in out if p.name == vector)))
    return tuple(out)


PARAMS: tuple[ParamDef, ...] = _derive()
PARAM_BY_NAME = {p.name: p for p in PARAMS}
PLANT_SPEC_FIELDS = tuple(p.field for p in PARAMS if p.group == "plant_spec")
INPUT_COLUMNS: tuple[str, ...] = tuple(c for p in PARAMS for c in p.columns)
COLUMN_PARAM = {c: p for p in PARAMS for c in p.columns}


def _addresses() -> dict[str, tuple[str, ...]]:
    out: dict[str, tuple[str, ...]] = {}
    for p in PARAMS:
        out[p.name] = p.columns
        if p.comps:
            for c in p.columns:
                out[c] = (c,)
    return out


# Every addressable name (whole parameter or one component) -> the columns it sets.
ADDRESS: dict[str, tuple[str, ...]] = _addresses()

TARGET_FAMILIES: dict[str, tuple[str, ...] | None] = {
    # family -> target parameters it uses (None: all)
    "scenario": None,
    "stationary": (),
    "constant_velocity": ("V_T0", "gamma_T0", "chi_T0", "v_offset"),
    "paper_mt": ("v_offset", "sin_amp", "sin_omega", "sin_phase", "sin_amp_scale"),
    "random_accel": ("body_amax", "body_amax_scale", "body_bias", "body_hold", "V_T0",
                     "gamma_T0", "chi_T0", "v_offset"),
}
