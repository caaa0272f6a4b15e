"""Study files: parse, validate, and expand into an engagement table.

A study is a TOML file (``studies/*.toml``) read with :mod:`tomllib`.  It names
a paper scenario as its base, overrides any parameter, sweeps some parameters
over a grid, and disperses others randomly with ``samples`` draws per grid
cell.  :func:`load_study` checks the *whole* file before anything is traced
(errors are :class:`~jaxguide.sim.validation.InputError` naming the key, e.g.
``grid.K2: ...``); :func:`expand` turns it into a :class:`Plan` holding the
engagement table (one row per engagement, every input value a column) and the
static :class:`~jaxguide.model.params.SimConfig`.

Schema (every key optional unless marked)::

    name = "gain_grid"              # default: the file's stem
    description = "..."
    seed = 0                        # int in [0, 2**31): table draws and in-simulation keys
    samples = 200                   # engagements per grid cell (default 1)
    sampler = "random"              # "random" | "lhs" (Latin hypercube) | "sobol" (scrambled)
    chunk = 256                     # default engagements per compiled chunk

    [sim]
    tf = 100.0                      # simulated time, s (default 100)
    dt = 0.01                       # integration step, s (default 0.01)
    integrator = "rk4"              # "rk4" | "euler"
    law = "corrected"               # "corrected" | "as_printed"
    ss_fraction = 0.2               # trailing fraction averaged into eps_ss

    [base]
    scenario = "MT"                 # required: "ST" | "CVT" | "MT" (scenarios.paper_scenario)
    plant = "kinematic"             # "kinematic" | "uncertain"
    K2 = 20.0                       # fixed override of any parameter (names below)
    guidance_dt = 0.05              # guidance period, s (multiple of dt)

    [target]                        # the maneuver family and its values
    family = "random_accel"         # scenario | stationary | constant_velocity | paper_mt | random_accel
    body_amax = [0.0, 1.0, 1.0]     # fixed value (3-vectors: a number broadcasts)
    V_T0 = {dist = "uniform", low = 1.0, high = 3.0}   # a distribution = a dispersion

    [disturbance]                   # pursuer disturbance d = amp*sin(omega t + phase) + rand
    amp = [0.0, 0.7071, 0.7071]
    phase_gamma = {dist = "uniform", low = 0.0, high = 6.2832}

    [grid]                          # Cartesian product, first axis slowest
    K1 = {logspace = [1e-3, 3e-2, 12]}   # endpoint VALUES, geometric spacing
    K2 = {linspace = [1.0, 60.0, 12]}
    a_lat_max = [5.0, 10.0, inf]    # or a plain list

    [dispersion]                    # per-engagement random values
    r0 = {dist = "uniform", low = 10.0, high = 20.0}
    theta0 = {dist = "normal", mean = 0.0, std = 0.2, low = -0.6, high = 0.6}  # truncated
    psi0 = {dist = "normal", mean = 0.0, std = 0.3}                         # untruncated

Parameters (flat names; a 3-vector ``v`` is also addressable per component as
``v_x, v_y, v_z`` (inertial) or ``v_r, v_gamma, v_chi`` (body channels)):

* gains ``K1 K2 K_v w1 w2 phi``; bounds ``a b r_d V_d``; limits
  ``a_lat_max a_r_max D_min``; initial condition ``r0 theta0 psi0 V_P0
  gamma_P0 chi_P0 p_P0[xyz]``; ``guidance_dt`` (s, a multiple of ``dt``; it
  becomes the integer ``guidance_period_steps``);
* ``target.V_T0 gamma_T0 chi_T0 body_hold``, ``target.v_offset sin_amp
  sin_omega sin_phase`` (xyz), ``target.body_amax body_bias`` (r, γ, χ);
  ``target.sin_amp_scale`` and ``target.body_amax_scale`` multiply those
  vectors (default 1; e.g. a random MT amplitude);
* ``disturbance.amp omega phase rand_amp`` (r, γ, χ), ``disturbance.rand_hold``,
  ``disturbance.amp_scale`` and ``disturbance.rand_amp_scale`` (multipliers).

Each parameter component gets its value from at most one place; a value set
twice (say ``[base] K2`` and ``[grid] K2``) is an error.  The table stores
the unscaled vectors and the scales; :func:`params_from_table` applies them.

Randomness: the dispersion draws of grid cell ``c`` come from
``numpy.random.SeedSequence([seed, c])`` (and, for ``lhs``/``sobol``, a
space-filling design of ``samples`` points per cell), so the table depends
only on the study, never on chunking; a distribution maps a uniform u to its
value by the inverse CDF.  In-simulation randomness (random maneuvers and
disturbances) uses the key ``fold_in(key(seed), id)`` of each engagement.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import math
import re
import tomllib
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import jax.numpy as jnp
import numpy as np
import pandas as pd

from jaxguide.model import scenarios

from jaxguide.sim import validation
from jaxguide.model.params import (Bounds, DisturbanceSpec, EngagementParams, Gains, InitialCondition, Limits,
                     PlantSpec, SimConfig, TargetSpec)
from jaxguide.model.disturbances import PLANTS, disturbance_for
from jaxguide.sim.hifi import HIFI_PLANTS
from jaxguide.sim.validation import InputError

XYZ = ("x", "y", "z")
RGC = ("r", "gamma", "chi")


@dataclass(frozen=True)
class ParamDef:
    """One sweepable parameter.

    Attributes:
        name: public name (``K1``, ``target.sin_amp``, ...).
        comps: component suffixes of a 3-vector, or ``None`` for a scalar.
        domain: ``pos`` (> 0), ``pos_inf`` (> 0 or inf), ``nonneg`` (>= 0), ``any``.
        unit: for messages.
    """

    name: str
    comps: tuple[str, ...] | None
    domain: str
    unit: str = ""

    @property
    def columns(self) -> tuple[str, ...]:
        if self.comps is None:
            return (self.name,)
        return tuple(f"{self.name}_{c}" for c in self.comps)


def _p(name, domain="any", comps=None, unit=""):
    return ParamDef(name, comps, domain, unit)


PARAMS: tuple[ParamDef, ...] = (
    _p("K1", "pos"), _p("K2", "pos", unit="m/s^2"), _p("K_v", "pos", unit="1/s"),
    _p("w1", "pos"), _p("w2", "pos"), _p("phi", "nonneg", unit="m/s"),
    _p("a", "pos", unit="m"), _p("b", "pos", unit="m"), _p("r_d", "pos", unit="m"),
    _p("V_d", "pos", unit="m/s"),
    _p("a_lat_max", "pos_inf", unit="m/s^2"), _p("a_r_max", "pos_inf", unit="m/s^2"),
    _p("D_min", "pos"),
    _p("p_P0", comps=XYZ, unit="m"), _p("r0", "pos", unit="m"), _p("theta0", unit="rad"),
    _p("psi0", unit="rad"), _p("V_P0", "pos", unit="m/s"), _p("gamma_P0", unit="rad"),
    _p("chi_P0", unit="rad"),
    _p("guidance_dt", "pos", unit="s"),
    _p("target.V_T0", unit="m/s"), _p("target.gamma_T0", unit="rad"),
    _p("target.chi_T0", unit="rad"), _p("target.v_offset", comps=XYZ, unit="m/s"),
    _p("target.sin_amp", comps=XYZ, unit="m/s"), _p("target.sin_omega", comps=XYZ, unit="rad/s"),
    _p("target.sin_phase", comps=XYZ, unit="rad"), _p("target.sin_amp_scale"),
    _p("target.body_amax", "nonneg", comps=RGC, unit="m/s^2"),
    _p("target.body_amax_scale", "nonneg"),
    _p("target.body_bias", comps=RGC, unit="m/s^2"), _p("target.body_hold", "pos", unit="s"),
    _p("disturbance.amp", comps=RGC, unit="m/s^2"), _p("disturbance.amp_scale"),
    _p("disturbance.omega", comps=RGC, unit="rad/s"),
    _p("disturbance.phase", comps=RGC, unit="rad"),
    _p("disturbance.rand_amp", "nonneg", comps=RGC, unit="m/s^2"),
    _p("disturbance.rand_amp_scale", "nonneg"),
    _p("disturbance.rand_hold", "pos", unit="s"),
    # higher-fidelity plants (params.PlantSpec; used with base.plant = "lagged" | "quadrotor")
    _p("tau", "nonneg", unit="s"), _p("tau2", "nonneg", unit="s"),
    _p("acc_max", "pos_inf", comps=RGC, unit="m/s^2"),
    _p("rate_max", "pos_inf", comps=RGC, unit="m/s^3"),
    _p("mass", "pos", unit="kg"), _p("thrust_weight", "pos"), _p("tilt_max", "pos", unit="rad"),
    _p("att_wn", "pos_inf", unit="rad/s"), _p("att_zeta", "pos"), _p("drag", "nonneg", unit="kg/s"),
    _p("drag_ff", "nonneg"), _p("wind", comps=XYZ, unit="m/s"),
    _p("gust_amp", comps=XYZ, unit="m/s"), _p("gust_omega", comps=XYZ, unit="rad/s"),
    _p("gust_rand", "nonneg", comps=XYZ, unit="m/s"), _p("gust_hold", "pos", unit="s"),
)
PLANT_SPEC_FIELDS = ("tau", "tau2", "acc_max", "rate_max", "mass", "thrust_weight", "tilt_max",
                     "att_wn", "att_zeta", "drag", "drag_ff", "wind", "gust_amp", "gust_omega",
                     "gust_rand", "gust_hold")
STUDY_PLANTS = PLANTS + HIFI_PLANTS


def _plant_disturbance(plant: str) -> DisturbanceSpec:
    return disturbance_for(plant if plant in PLANTS else "kinematic")
PARAM_BY_NAME = {p.name: p for p in PARAMS}
INPUT_COLUMNS: tuple[str, ...] = tuple(c for p in PARAMS for c in p.columns)
COLUMN_PARAM = {c: p for p in PARAMS for c in p.columns}
# Every addressable name (whole parameter or one component) -> the columns it sets.
ADDRESS: dict[str, tuple[str, ...]] = {}
for _pd in PARAMS:
    ADDRESS[_pd.name] = _pd.columns
    if _pd.comps:
        for _c in _pd.columns:
            ADDRESS[_c] = (_c,)

ALLOWED_DOMAIN = {"pos": "> 0", "pos_inf": "> 0 or inf", "nonneg": ">= 0", "any": "any finite value"}

TARGET_FAMILIES: dict[str, tuple[str, ...] | None] = {
    # family -> target parameters it uses (None: all)
    "scenario": None,
    "stationary": (),
    "constant_velocity": ("V_T0", "gamma_T0", "chi_T0", "v_offset"),
    "paper_mt": ("v_offset", "sin_amp", "sin_omega", "sin_phase", "sin_amp_scale"),
    "random_accel": ("body_amax", "body_amax_scale", "body_bias", "body_hold", "V_T0",
                     "gamma_T0", "chi_T0", "v_offset"),
}
SAMPLERS = ("random", "lhs", "sobol")
TOP_KEYS = ("name", "description", "seed", "samples", "sampler", "chunk",
            "sim", "base", "target", "disturbance", "grid", "dispersion")
SIM_KEYS = ("tf", "dt", "integrator", "law", "ss_fraction")
GRID_SPEC_KEYS = ("linspace", "logspace")
DIST_KEYS = {"uniform": ("dist", "low", "high"),
             "normal": ("dist", "mean", "std", "low", "high"),
             "truncnormal": ("dist", "mean", "std", "low", "high")}
DEFAULT_CHUNK = 256
MAX_ENGAGEMENTS = 50_000_000


# --------------------------------------------------------------------------- distributions


@dataclass(frozen=True)
class Dist:
    """A scalar distribution, sampled by its inverse CDF from u in (0, 1).

    ``uniform`` on [low, high]; ``normal`` (mean, std), truncated to
    [low, high] when either is given (``truncnormal`` requires both).
    """

    kind: str
    low: float
    high: float
    mean: float = 0.0
    std: float = 0.0

    @property
    def support(self) -> tuple[float, float]:
        return self.low, self.high

    def ppf(self, u: np.ndarray) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        if self.kind == "uniform":
            return self.low + u * (self.high - self.low)
        from scipy.stats import truncnorm

        a = (self.low - self.mean) / self.std
        b = (self.high - self.mean) / self.std
        x = truncnorm.ppf(u, a, b, loc=self.mean, scale=self.std)
        return np.clip(x, self.low, self.high)

    def canonical(self) -> dict:
        d = {"dist": self.kind, "low": self.low, "high": self.high}
        if self.kind != "uniform":
            d.update(mean=self.mean, std=self.std)
        return d


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _num(key: str, x, what="a number") -> float:
    if not _is_number(x):
        raise InputError(f"{key}: expected {what}, got {type(x).__name__} {x!r}")
    return float(x)


def parse_dist(key: str, spec: Mapping) -> Dist:
    """A distribution table ``{dist = ..., ...}`` (``key`` names it in errors)."""
    kind = spec.get("dist")
    if not isinstance(kind, str) or kind not in DIST_KEYS:
        raise InputError(f"{key}.dist: unknown distribution {kind!r}; allowed: "
                         f"{', '.join(DIST_KEYS)}")
    for k in spec:
        if k not in DIST_KEYS[kind]:
            raise InputError(f"{key}.{k}: unknown key for dist = {kind!r}; allowed: "
                             f"{', '.join(DIST_KEYS[kind][1:])}")
    vals = {k: _num(f"{key}.{k}", v) for k, v in spec.items() if k != "dist"}
    if kind == "uniform":
        for k in ("low", "high"):
            if k not in vals:
                raise InputError(f"{key}: uniform needs '{k}'")
        lo, hi = vals["low"], vals["high"]
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise InputError(f"{key}: uniform bounds must be finite, got [{lo:g}, {hi:g}]")
        if not lo < hi:
            raise InputError(f"{key}: uniform needs low < high, got [{lo:g}, {hi:g}] "
                             "(a fixed value belongs in [base])")
        return Dist("uniform", lo, hi)
    for k in ("mean", "std"):
        if k not in vals:
            raise InputError(f"{key}: {kind} needs '{k}'")
    if kind == "truncnormal":
        for k in ("low", "high"):
            if k not in vals:
                raise InputError(f"{key}: truncnormal needs '{k}' (or use dist = \"normal\")")
    mean, std = vals["mean"], vals["std"]
    lo, hi = vals.get("low", -math.inf), vals.get("high", math.inf)
    if not (math.isfinite(mean) and math.isfinite(std) and std > 0):
        raise InputError(f"{key}: normal needs a finite mean and std > 0, got mean = {mean:g}, "
                         f"std = {std:g}")
    if math.isnan(lo) or math.isnan(hi) or not lo < hi:
        raise InputError(f"{key}: truncation needs low < high, got [{lo:g}, {hi:g}]")
    from scipy.special import ndtr

    mass = float(ndtr((hi - mean) / std) - ndtr((lo - mean) / std))
    if not mass > 1e-12:
        raise InputError(f"{key}: truncation interval [{lo:g}, {hi:g}] has no probability mass "
                         f"under normal(mean = {mean:g}, std = {std:g})")
    return Dist("normal", lo, hi, mean, std)


# --------------------------------------------------------------------------- study spec


@dataclass(frozen=True)
class Source:
    """Where a parameter value comes from (for messages): a key like ``grid.K2``."""

    key: str
    name: str                 # addressable parameter name
    columns: tuple[str, ...]


@dataclass(frozen=True)
class Axis:
    source: Source
    values: np.ndarray        # float64, shape (n,)


@dataclass(frozen=True)
class Dispersion:
    source: Source
    dist: Dist


@dataclass
class Study:
    """A parsed, checked study (before expansion)."""

    name: str
    description: str
    seed: int
    samples: int
    sampler: str
    chunk: int
    tf: float
    dt: float
    integrator: str
    law: str
    ss_fraction: float
    scenario: str
    plant: str
    family: str
    fixed: list[tuple[Source, Any]] = field(default_factory=list)   # value: float or 3-list
    axes: list[Axis] = field(default_factory=list)
    dispersions: list[Dispersion] = field(default_factory=list)
    raw: dict = field(default_factory=dict)
    text: str | None = None    # the source text when read from a file

    @property
    def n_cells(self) -> int:
        return int(np.prod([len(ax.values) for ax in self.axes])) if self.axes else 1

    @property
    def n_engagements(self) -> int:
        return self.n_cells * self.samples

    @property
    def grid_names(self) -> list[str]:
        return [ax.source.name for ax in self.axes]

    def canonical(self) -> dict:
        """Everything that determines the results (not name, description, chunk)."""
        return {
            "seed": self.seed, "samples": self.samples, "sampler": self.sampler,
            "sim": {"tf": self.tf, "dt": self.dt, "integrator": self.integrator,
                    "law": self.law, "ss_fraction": self.ss_fraction},
            "scenario": self.scenario, "plant": self.plant, "family": self.family,
            "fixed": [[s.name, v] for s, v in self.fixed],
            "axes": [[ax.source.name, [_json_float(v) for v in ax.values]] for ax in self.axes],
            "dispersions": [[d.source.name, {k: _json_float(v) for k, v in d.dist.canonical().items()}]
                            for d in self.dispersions],
        }

    def fingerprint(self) -> str:
        blob = json.dumps(self.canonical(), sort_keys=True, default=_json_float)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def config(self, random_inputs: bool) -> SimConfig:
        return SimConfig.from_duration(self.tf, self.dt, integrator=self.integrator, law=self.law,
                                       random_inputs=bool(random_inputs),
                                       ss_fraction=self.ss_fraction,
                                       plant=self.plant if self.plant in HIFI_PLANTS else "kinematic")


def _json_float(v):
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if not math.isfinite(v):
            return repr(v)
        return v
    if isinstance(v, (list, tuple)):
        return [_json_float(x) for x in v]
    return v


def _flatten(prefix: str, table: Mapping, is_spec) -> dict[str, Any]:
    """Dotted keys / sub-tables -> flat ``{'target.V_T0': value}`` (specs stay whole)."""
    out: dict[str, Any] = {}
    for k, v in table.items():
        name = f"{prefix}{k}"
        # a table under a parameter's own name is that parameter's spec
        if isinstance(v, dict) and not is_spec(v) and name not in ADDRESS:
            out.update(_flatten(name + ".", v, is_spec))
        else:
            out[name] = v
    return out


def _unknown(section: str, key: str, allowed) -> InputError:
    close = difflib.get_close_matches(key, list(allowed), n=1, cutoff=0.5)
    hint = f"; did you mean '{close[0]}'?" if close else ""
    return InputError(f"{section}{key}: unknown key{hint}")


def _param_address(section: str, name: str) -> tuple[str, ...]:
    if name not in ADDRESS:
        close = difflib.get_close_matches(name, list(ADDRESS), n=1, cutoff=0.5)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        raise InputError(f"{section}{name}: unknown parameter{hint} (parameters: "
                         f"{', '.join(p.name for p in PARAMS)})")
    return ADDRESS[name]


def _fixed_value(key: str, name: str, value):
    """A fixed value: a number; a 3-vector also takes a list of 3 numbers."""
    p = COLUMN_PARAM[ADDRESS[name][0]]
    whole_vec = p.comps is not None and name == p.name
    if isinstance(value, list):
        if not whole_vec:
            raise InputError(f"{key}: expected a number, got a list")
        if len(value) != 3:
            raise InputError(f"{key}: expected a number or a list of 3 numbers, got {len(value)} items")
        return [_num(f"{key}[{i}]", v) for i, v in enumerate(value)]
    if isinstance(value, dict):
        raise InputError(f"{key}: expected a number{' or a list of 3 numbers' if whole_vec else ''}, "
                         "got a table (distributions belong in [dispersion], [target] or [disturbance])")
    return _num(key, value, "a number" + (" or a list of 3 numbers" if whole_vec else ""))


def _axis_values(key: str, spec) -> np.ndarray:
    if isinstance(spec, list):
        if not spec:
            raise InputError(f"{key}: empty grid axis; allowed: a non-empty list of numbers, "
                             "{linspace = [lo, hi, n]} or {logspace = [lo, hi, n]} with n >= 1")
        vals = np.array([_num(f"{key}[{i}]", v) for i, v in enumerate(spec)], dtype=float)
    elif isinstance(spec, dict):
        kinds = [k for k in spec if k in GRID_SPEC_KEYS]
        extra = [k for k in spec if k not in GRID_SPEC_KEYS]
        if extra:
            raise InputError(f"{key}.{extra[0]}: unknown key; allowed: a list, "
                             "{linspace = [lo, hi, n]} or {logspace = [lo, hi, n]}")
        if len(kinds) != 1:
            raise InputError(f"{key}: give exactly one of linspace, logspace")
        kind = kinds[0]
        args = spec[kind]
        if not (isinstance(args, list) and len(args) == 3):
            raise InputError(f"{key}.{kind}: expected [lo, hi, n], got {args!r}")
        lo = _num(f"{key}.{kind}[0]", args[0])
        hi = _num(f"{key}.{kind}[1]", args[1])
        n = args[2]
        if not (isinstance(n, int) and not isinstance(n, bool)):
            raise InputError(f"{key}.{kind}[2]: n must be an integer, got {n!r}")
        if n < 1:
            raise InputError(f"{key}: empty grid axis ({kind} with n = {n}); allowed: n >= 1")
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise InputError(f"{key}.{kind}: endpoints must be finite, got [{lo:g}, {hi:g}]")
        if kind == "linspace":
            vals = np.linspace(lo, hi, n)
        else:
            if not (lo > 0 and hi > 0):
                raise InputError(f"{key}.logspace: endpoints are values (geometric spacing) and "
                                 f"must be > 0, got [{lo:g}, {hi:g}]")
            vals = np.geomspace(lo, hi, n)
    else:
        raise InputError(f"{key}: expected a list of numbers or a {{linspace|logspace = [lo, hi, n]}} "
                         f"table, got {type(spec).__name__} {spec!r}")
    if np.isnan(vals).any():
        raise InputError(f"{key}: NaN in grid axis")
    if len(np.unique(vals)) != len(vals):
        raise InputError(f"{key}: duplicate values in grid axis {vals.tolist()}")
    return vals


def _check_domain(key: str, name: str, lo: float, hi: float, what: str) -> None:
    p = COLUMN_PARAM[ADDRESS[name][0]]
    dom = p.domain
    if lo == hi:          # a fixed value: finite unless the domain allows inf
        ok = {"pos": lo > 0 and math.isfinite(lo), "pos_inf": lo > 0,
              "nonneg": lo >= 0 and math.isfinite(lo), "any": math.isfinite(lo)}[dom]
    else:                 # a distribution's support (its draws are finite)
        ok = {"pos": lo > 0, "pos_inf": lo > 0, "nonneg": lo >= 0, "any": True}[dom]
    if math.isnan(lo) or math.isnan(hi) or not ok:
        if lo == hi:
            raise InputError(f"{key}: {lo:g} is out of range; allowed: {name} {ALLOWED_DOMAIN[dom]}"
                             f"{' ' + p.unit if p.unit and dom != 'any' else ''}")
        raise InputError(f"{key}: {what} [{lo:g}, {hi:g}] can give {name} outside its range; "
                         f"allowed: {name} {ALLOWED_DOMAIN[dom]}"
                         + (" (truncate the normal with low/high)" if not math.isfinite(lo - hi) else ""))


def parse_study(raw: Mapping, name: str = "study", text: str | None = None) -> Study:
    """Check a study dict (as from :func:`tomllib.loads`) and build a :class:`Study`.

    Raises:
        InputError: naming the offending key.
    """
    if not isinstance(raw, Mapping):
        raise InputError(f"study: expected a table, got {type(raw).__name__}")
    for k in raw:
        if k not in TOP_KEYS:
            raise _unknown("", k, TOP_KEYS)
    for k in ("sim", "base", "target", "disturbance", "grid", "dispersion"):
        if k in raw and not isinstance(raw[k], dict):
            raise InputError(f"{k}: expected a table [{k}], got {type(raw[k]).__name__}")

    def get_int(key, default, lo, hi=None):
        v = raw.get(key, default)
        if not (isinstance(v, int) and not isinstance(v, bool)):
            raise InputError(f"{key}: expected an integer, got {type(v).__name__} {v!r}")
        if v < lo or (hi is not None and v >= hi):
            raise InputError(f"{key}: {v} is out of range; allowed: {lo} <= {key}"
                             + (f" < {hi}" if hi is not None else ""))
        return v

    def get_str(table, key, default, allowed=None, prefix=""):
        v = table.get(key, default)
        if not isinstance(v, str):
            raise InputError(f"{prefix}{key}: expected a string, got {type(v).__name__} {v!r}")
        if allowed is not None and v not in allowed:
            raise InputError(f"{prefix}{key}: unknown {v!r}; allowed: {', '.join(allowed)}")
        return v

    st_name = get_str(raw, "name", name)
    description = get_str(raw, "description", "")
    seed = get_int("seed", 0, 0, 2**31)
    samples = get_int("samples", 1, 1)
    sampler = get_str(raw, "sampler", "random", SAMPLERS)
    chunk = get_int("chunk", DEFAULT_CHUNK, 1)

    sim = raw.get("sim", {})
    for k in sim:
        if k not in SIM_KEYS:
            raise _unknown("sim.", k, SIM_KEYS)
    tf = _num("sim.tf", sim.get("tf", scenarios.PAPER_TF))
    dt = _num("sim.dt", sim.get("dt", 0.01))
    if not (math.isfinite(dt) and dt > 0):
        raise InputError(f"sim.dt: {dt:g} is out of range; allowed: dt > 0 s")
    if not (math.isfinite(tf) and tf >= dt):
        raise InputError(f"sim.tf: {tf:g} is out of range; allowed: tf >= dt = {dt:g} s")
    integrator = get_str(sim, "integrator", "rk4", ("rk4", "euler"), "sim.")
    law = get_str(sim, "law", "corrected", ("corrected", "as_printed"), "sim.")
    ss_fraction = _num("sim.ss_fraction", sim.get("ss_fraction", 0.2))
    if not 0.0 < ss_fraction <= 1.0:
        raise InputError(f"sim.ss_fraction: {ss_fraction:g} is out of range; allowed: (0, 1]")

    base = raw.get("base")
    if base is None or "scenario" not in base:
        raise InputError("base.scenario: required; allowed: " + ", ".join(scenarios.SCENARIOS))
    scenario = get_str(base, "scenario", None, scenarios.SCENARIOS, "base.")
    plant = get_str(base, "plant", "kinematic", STUDY_PLANTS, "base.")
    target_tbl = dict(raw.get("target", {}))
    family = get_str(target_tbl, "family", "scenario", tuple(TARGET_FAMILIES), "target.")
    target_tbl.pop("family", None)

    study = Study(st_name, description, seed, samples, sampler, chunk, tf, dt, integrator, law,
                  ss_fraction, scenario, plant, family, raw=dict(raw), text=text)
    owner: dict[str, str] = {}   # column -> source key that sets it

    def claim(src: Source):
        for c in src.columns:
            if c in owner:
                raise InputError(f"{src.key}: {c} is already set by {owner[c]}; give each value once")
            owner[c] = src.key

    def check_family(key: str, name: str):
        if not name.startswith("target."):
            return
        allowed = TARGET_FAMILIES[family]
        if allowed is None:
            return
        p = COLUMN_PARAM[ADDRESS[name][0]]
        short = p.name[len("target."):]
        if short not in allowed:
            raise InputError(f"{key}: not a parameter of target family {family!r}; allowed: "
                             + (", ".join(allowed) if allowed else "none"))

    def add_fixed(key, name, value):
        src = Source(key, name, _param_address(key[: len(key) - len(name)], name))
        check_family(key, name)
        claim(src)
        v = _fixed_value(key, name, value)
        for x in (v if isinstance(v, list) else [v]):
            _check_domain(key, name, x, x, "value")
        if name == "guidance_dt":
            _period_steps(key, v, dt)
        study.fixed.append((src, v))

    def add_dispersion(key, name, spec):
        src = Source(key, name, _param_address(key[: len(key) - len(name)], name))
        check_family(key, name)
        claim(src)
        if name == "guidance_dt":
            raise InputError(f"{key}: cannot be dispersed (it must be a multiple of dt); "
                             "sweep it in [grid]")
        if not isinstance(spec, dict) or "dist" not in spec:
            raise InputError(f"{key}: expected a distribution table {{dist = ..., ...}}, "
                             f"got {type(spec).__name__} {spec!r}")
        d = parse_dist(key, spec)
        if name != "r0":   # r0 gets the stronger eps(0) check below
            _check_domain(key, name, d.low, d.high, f"{d.kind} support")
        study.dispersions.append(Dispersion(src, d))

    is_dist = lambda v: "dist" in v  # noqa: E731
    # [base]: fixed overrides
    for k, v in _flatten("", {k: v for k, v in base.items() if k not in ("scenario", "plant")},
                         is_dist).items():
        if isinstance(v, dict):
            raise InputError(f"base.{k}: a distribution belongs in [dispersion]")
        add_fixed(f"base.{k}", k, v)
    # [target] / [disturbance]: short names, fixed values or distributions
    for section, tbl in (("target", target_tbl), ("disturbance", raw.get("disturbance", {}))):
        for name, v in _flatten(f"{section}.", tbl, is_dist).items():
            k = name[len(section) + 1:]
            if name not in ADDRESS:
                raise _unknown(f"{section}.", k,
                               [a[len(section) + 1:] for a in ADDRESS if a.startswith(section + ".")]
                               + (["family"] if section == "target" else []))
            if isinstance(v, dict):
                add_dispersion(name, name, v)
            else:
                add_fixed(name, name, v)
    # [grid]
    if "grid" in raw:
        grid = _flatten("", raw["grid"], lambda v: any(k in v for k in GRID_SPEC_KEYS))
        if not grid:
            raise InputError("grid: empty [grid] table; give at least one axis or remove [grid]")
        for k, v in grid.items():
            key = f"grid.{k}"
            src = Source(key, k, _param_address("grid.", k))
            check_family(key, k)
            claim(src)
            vals = _axis_values(key, v)
            for x in vals:
                _check_domain(key, k, x, x, "value")
            if k == "guidance_dt":
                for x in vals:
                    _period_steps(key, float(x), dt)
            study.axes.append(Axis(src, vals))
    # [dispersion]
    for k, v in _flatten("", raw.get("dispersion", {}), is_dist).items():
        add_dispersion(f"dispersion.{k}", k, v)

    if study.n_engagements > MAX_ENGAGEMENTS:
        raise InputError(f"samples: {study.n_cells} cells x {samples} samples = "
                         f"{study.n_engagements} engagements; allowed: <= {MAX_ENGAGEMENTS}")
    _check_eps0(study)
    return study


def _period_steps(key: str, guidance_dt, dt: float) -> int:
    try:
        return validation.guidance_period_steps(float(guidance_dt), dt)
    except InputError as exc:
        raise InputError(f"{key}: {str(exc).split(': ', 1)[1]}") from None


def load_study(path_or_text: str | Path | Mapping, samples: int | None = None) -> Study:
    """Read and check a study: a path to a TOML file, or an already parsed dict.

    Args:
        samples: override of the file's ``samples``.
    """
    if isinstance(path_or_text, Mapping):
        raw, text, name = dict(path_or_text), None, str(path_or_text.get("name", "study"))
    else:
        path = Path(path_or_text)
        try:
            text = path.read_text()
        except OSError as exc:
            raise InputError(f"study: cannot read {str(path)!r}: {exc.strerror}") from None
        try:
            raw = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise InputError(f"study: {path.name} is not valid TOML: {exc}") from None
        name = path.stem
    if samples is not None:
        if not (isinstance(samples, int) and samples >= 1):
            raise InputError(f"--samples: {samples!r} is out of range; allowed: >= 1")
        if raw.get("samples") != samples:
            raw["samples"] = samples
            text = None   # the stored copy is regenerated from the dict
    return parse_study(raw, name=name, text=text)


# --------------------------------------------------------------------------- base values


def _leaf_columns(params: EngagementParams, guidance_dt: float) -> dict[str, float]:
    """Table columns of one (unbatched) EngagementParams, as float64."""
    g, bd, lim, ic, t, d = (params.gains, params.bounds, params.limits, params.init,
                            params.target, params.disturbance)
    vals: dict[str, Any] = {
        "K1": g.K1, "K2": g.K2, "K_v": g.K_v, "w1": g.w1, "w2": g.w2, "phi": g.phi,
        "a": bd.a, "b": bd.b, "r_d": bd.r_d, "V_d": bd.V_d,
        "a_lat_max": lim.a_lat_max, "a_r_max": lim.a_r_max, "D_min": lim.D_min,
        "p_P0": ic.p_P0, "r0": ic.r0, "theta0": ic.theta0, "psi0": ic.psi0, "V_P0": ic.V_P0,
        "gamma_P0": ic.gamma_P0, "chi_P0": ic.chi_P0, "guidance_dt": guidance_dt,
        "target.V_T0": t.V_T0, "target.gamma_T0": t.gamma_T0, "target.chi_T0": t.chi_T0,
        "target.v_offset": t.v_offset, "target.sin_amp": t.sin_amp,
        "target.sin_omega": t.sin_omega, "target.sin_phase": t.sin_phase,
        "target.sin_amp_scale": 1.0, "target.body_amax": t.body_amax,
        "target.body_amax_scale": 1.0, "target.body_bias": t.body_bias,
        "target.body_hold": t.body_hold,
        "disturbance.amp": d.amp, "disturbance.amp_scale": 1.0, "disturbance.omega": d.omega,
        "disturbance.phase": d.phase, "disturbance.rand_amp": d.rand_amp,
        "disturbance.rand_amp_scale": 1.0, "disturbance.rand_hold": d.rand_hold,
        **{n: getattr(params.plant_spec, n) for n in PLANT_SPEC_FIELDS},
    }
    out: dict[str, float] = {}
    for p in PARAMS:
        v = np.asarray(vals[p.name], dtype=np.float64)
        if p.comps is None:
            out[p.name] = float(v)
        else:
            for c, x in zip(p.columns, np.broadcast_to(v, (3,))):
                out[c] = float(x)
    return out


def _family_target(study: Study, base: EngagementParams) -> TargetSpec:
    fam = study.family
    if fam == "scenario":
        return base.target
    if fam == "paper_mt":
        return scenarios.paper_target("MT")
    return TargetSpec.make()


def base_columns(study: Study) -> dict[str, float]:
    """Column values before grid and dispersion: scenario, plant, family, then [base] etc."""
    import jax

    # Built in float64 so the table holds the scenario's decimal values whatever
    # the run's precision (the simulator rounds them to its dtype).
    with jax.enable_x64(True):
        params = scenarios.paper_scenario(study.scenario, plant=study.plant if study.plant in PLANTS
                                          else "kinematic")
        params = params.replace(target=_family_target(study, params),
                                disturbance=_plant_disturbance(study.plant))
        cols = _leaf_columns(params, study.dt)
    for src, v in study.fixed:
        vals = v if isinstance(v, list) else [v] * len(src.columns)
        for c, x in zip(src.columns, vals):
            cols[c] = float(x)
    return cols


# --------------------------------------------------------------------------- checks


def _cell_grid_values(study: Study) -> list[np.ndarray]:
    """Per axis, the value of that axis in every cell (C order, first axis slowest)."""
    if not study.axes:
        return []
    shape = tuple(len(ax.values) for ax in study.axes)
    idx = np.unravel_index(np.arange(study.n_cells), shape)
    return [ax.values[i] for ax, i in zip(study.axes, idx)]


def _column_interval(study: Study, base: Mapping[str, float], col: str, cell_vals):
    """(lo, hi, source key) of a column over each grid cell (arrays of n_cells)."""
    n = study.n_cells
    for ax, vals in zip(study.axes, cell_vals):
        if col in ax.source.columns:
            return vals, vals, ax.source.key
    for dsp in study.dispersions:
        if col in dsp.source.columns:
            return np.full(n, dsp.dist.low), np.full(n, dsp.dist.high), dsp.source.key
    key = next((s.key for s, _ in study.fixed if col in s.columns), f"base.scenario ({study.scenario})")
    return np.full(n, base[col]), np.full(n, base[col]), key


def _check_eps0(study: Study) -> None:
    """Every possible eps(0) = r0 - r_d of every grid cell must lie in (-a, b).

    Interval arithmetic over the supports: need min r0 - max r_d > -min a and
    max r0 - min r_d < min b (a dispersion's support counts whole; an
    untruncated normal has unbounded support).
    """
    base = base_columns(study)
    cell_vals = _cell_grid_values(study)
    r0_lo, r0_hi, r0_key = _column_interval(study, base, "r0", cell_vals)
    rd_lo, rd_hi, _ = _column_interval(study, base, "r_d", cell_vals)
    a_lo, _, _ = _column_interval(study, base, "a", cell_vals)
    b_lo, _, _ = _column_interval(study, base, "b", cell_vals)
    with np.errstate(invalid="ignore"):
        lo_ok = (r0_lo - rd_hi) > -a_lo
        hi_ok = (r0_hi - rd_lo) < b_lo
    bad = ~(lo_ok & hi_ok)
    if bad.any():
        c = int(np.argmax(bad))
        where = ""
        if study.axes:
            labels = ", ".join(f"{ax.source.name} = {v[c]:g}" for ax, v in zip(study.axes, cell_vals))
            where = f" in grid cell {c} ({labels})"
        raise InputError(
            f"{r0_key}: r0 in [{r0_lo[c]:g}, {r0_hi[c]:g}] m can put eps(0) = r0 - r_d outside "
            f"(-a, b){where}: eps(0) in [{r0_lo[c] - rd_hi[c]:g}, {r0_hi[c] - rd_lo[c]:g}] m, "
            f"allowed: {-a_lo[c]:g} < eps(0) < {b_lo[c]:g} m (r_d in [{rd_lo[c]:g}, {rd_hi[c]:g}])")


# --------------------------------------------------------------------------- sampling


def _qmc_engine(kind: str, d: int, rng: np.random.Generator):
    from scipy.stats import qmc

    cls = qmc.LatinHypercube if kind == "lhs" else qmc.Sobol
    try:
        return cls(d, rng=rng)
    except TypeError:   # scipy < 1.15
        return cls(d, seed=rng)


def unit_samples(study: Study, cell: int, d: int) -> np.ndarray:
    """u in (0, 1)^(samples x d) of grid cell ``cell``: a function of (seed, cell) only."""
    n = study.samples
    if d == 0:
        return np.zeros((n, 0))
    rng = np.random.default_rng(np.random.SeedSequence([study.seed, cell]))
    if study.sampler == "random":
        u = rng.random((n, d))
    else:
        engine = _qmc_engine(study.sampler, d, rng)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")   # Sobol balance warning for n not a power of 2
            u = engine.random(n)
    tiny = np.finfo(float).eps
    return np.clip(u, tiny, 1.0 - tiny)


# --------------------------------------------------------------------------- expansion


@dataclass
class Plan:
    """An expanded study: the engagement table and the static configuration."""

    study: Study
    table: pd.DataFrame
    config: SimConfig

    @property
    def grid_columns(self) -> list[str]:
        return [f"grid.{n}" for n in self.study.grid_names]


def expand(study: Study, validate: bool = True, warn: bool = True) -> Plan:
    """The engagement table of a study (columns ``id, cell, sample, grid.*``, inputs).

    Rows are ordered by cell (C order over the grid axes, first axis slowest),
    then sample.  ``validate`` runs :func:`jaxguide.sim.validation.validate` on the
    whole batch (messages give the first offending engagement id as the index).
    """
    n_cells, S = study.n_cells, study.samples
    N = n_cells * S
    base = base_columns(study)
    cols = {c: np.full(N, base[c], dtype=np.float64) for c in INPUT_COLUMNS}
    cell = np.repeat(np.arange(n_cells, dtype=np.int64), S)
    sample = np.tile(np.arange(S, dtype=np.int64), n_cells)
    front: dict[str, np.ndarray] = {"id": np.arange(N, dtype=np.int64), "cell": cell, "sample": sample}
    for ax, vals in zip(study.axes, _cell_grid_values(study)):
        per_row = vals[cell]
        front[f"grid.{ax.source.name}"] = per_row
        for c in ax.source.columns:
            cols[c] = per_row.copy()
    if study.dispersions:
        d = len(study.dispersions)
        u = np.concatenate([unit_samples(study, c, d) for c in range(n_cells)], axis=0)
        for j, dsp in enumerate(study.dispersions):
            x = dsp.dist.ppf(u[:, j])
            for c in dsp.source.columns:
                cols[c] = x.copy()
    uniq, inv = np.unique(cols["guidance_dt"], return_inverse=True)
    steps = np.array([validation.guidance_period_steps(float(h), study.dt) for h in uniq],
                     dtype=np.int64)[inv.reshape(-1)]
    table = pd.DataFrame({**front, **cols, "guidance_period_steps": steps})
    random_inputs = bool(np.any(effective(table, "target.body_amax") > 0)
                         or np.any(effective(table, "disturbance.rand_amp") > 0))
    config = study.config(random_inputs)
    plan = Plan(study, table, config)
    if validate:
        try:
            validation.validate(params_from_table(table), config, warn=warn)
        except InputError as exc:
            raise InputError(f"expanded study (index = engagement id): {exc}") from None
    return plan


SCALES = {"target.sin_amp": "target.sin_amp_scale", "target.body_amax": "target.body_amax_scale",
          "disturbance.amp": "disturbance.amp_scale",
          "disturbance.rand_amp": "disturbance.rand_amp_scale"}


def effective(table: Mapping, name: str) -> np.ndarray:
    """A parameter's effective value per row (vectors ``(N, 3)``, scales applied), float64."""
    p = PARAM_BY_NAME[name]
    if p.comps is None:
        return np.asarray(table[name], dtype=np.float64)
    v = np.stack([np.asarray(table[c], dtype=np.float64) for c in p.columns], axis=-1)
    if name in SCALES:
        v = v * np.asarray(table[SCALES[name]], dtype=np.float64)[:, None]
    return v


def params_from_table(table: Mapping, host: bool = False) -> EngagementParams:
    """Batched EngagementParams (leaves ``(N,)`` / ``(N, 3)``) from table columns.

    ``host=False``: JAX arrays of the default float dtype (what the simulator
    gets); ``host=True``: float64 NumPy leaves (for :mod:`jaxguide.model.theory`).
    """
    if host:
        conv = lambda x: np.asarray(x, dtype=np.float64)  # noqa: E731
        iconv = lambda x: np.asarray(x, dtype=np.int64)  # noqa: E731
    else:
        fdt = jnp.result_type(float)
        conv = lambda x: jnp.asarray(x, dtype=fdt)  # noqa: E731
        iconv = lambda x: jnp.asarray(np.asarray(x), dtype=jnp.int32)  # noqa: E731
    e = lambda name: conv(effective(table, name))  # noqa: E731
    return EngagementParams(
        gains=Gains(*(e(n) for n in ("K1", "K2", "K_v", "w1", "w2", "phi"))),
        bounds=Bounds(*(e(n) for n in ("a", "b", "r_d", "V_d"))),
        limits=Limits(*(e(n) for n in ("a_lat_max", "a_r_max", "D_min"))),
        init=InitialCondition(*(e(n) for n in ("p_P0", "r0", "theta0", "psi0", "V_P0",
                                                "gamma_P0", "chi_P0"))),
        target=TargetSpec(*(e(f"target.{n}") for n in (
            "V_T0", "gamma_T0", "chi_T0", "v_offset", "sin_amp", "sin_omega", "sin_phase",
            "body_amax", "body_bias", "body_hold"))),
        disturbance=DisturbanceSpec(*(e(f"disturbance.{n}") for n in (
            "amp", "omega", "phase", "rand_amp", "rand_hold"))),
        guidance_period_steps=iconv(table["guidance_period_steps"]),
        plant_spec=_plant_spec_from_table(table, e, conv, iconv),
    )


def _plant_spec_from_table(table, e, conv, iconv) -> PlantSpec:
    """PlantSpec leaves from the table; g, sensors and delay (not in the registry) at defaults."""
    n = len(np.asarray(table["guidance_period_steps"]))
    d = PlantSpec.make()
    const = lambda x: conv(np.broadcast_to(np.asarray(x, dtype=np.float64), (n,) + np.shape(x)))  # noqa: E731
    vals = {f: e(f) for f in PLANT_SPEC_FIELDS}
    for f in ("g", "noise_r", "noise_ang", "ab_alpha", "ab_beta"):
        vals[f] = const(getattr(d, f))
    vals["delay"] = iconv(np.zeros(n, dtype=np.int64))
    return PlantSpec(**vals)


def row_params(row: Mapping | pd.Series) -> EngagementParams:
    """Unbatched EngagementParams of one table row (JAX leaves, default float dtype)."""
    frame = pd.DataFrame([dict(row)]) if not isinstance(row, pd.DataFrame) else row
    batched = params_from_table(frame)
    import jax

    return jax.tree_util.tree_map(lambda x: x[0], batched)


# --------------------------------------------------------------------------- TOML output


_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _toml_key(k: str) -> str:
    return k if _BARE.match(k) else json.dumps(k)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dumps_toml(raw: Mapping, header: str = "") -> str:
    """A study dict as TOML (top-level values, then one [table] each; nested as inline tables)."""
    lines = [f"# {ln}" for ln in header.splitlines()] if header else []
    for k, v in raw.items():
        if not isinstance(v, dict):
            lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
    for k, v in raw.items():
        if isinstance(v, dict):
            lines.append("")
            lines.append(f"[{_toml_key(k)}]")
            for kk, vv in v.items():
                lines.append(f"{_toml_key(kk)} = {_toml_value(vv)}")
    return "\n".join(lines) + "\n"


def study_text(study: Study) -> str:
    """TOML text reproducing the study: the source text if unchanged, else regenerated."""
    if study.text is not None:
        return study.text
    return dumps_toml(study.raw, header=f"study {study.name!r} (generated by jaxguide)")
