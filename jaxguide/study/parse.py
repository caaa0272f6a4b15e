"""Study files: read and check the whole file before anything is traced.

A study is a TOML file (``studies/*.toml``) read with :mod:`tomllib`.  It names
a paper scenario as its base, overrides any parameter, sweeps some parameters
over a grid, and disperses others randomly with ``samples`` draws per grid
cell.  :func:`load_study` checks the *whole* file (errors are
:class:`~jaxguide.sim.validation.InputError` naming the key, e.g.
``grid.K2: ...``) and returns a :class:`~jaxguide.study.spec.Study`;
:func:`jaxguide.study.table.expand` turns that into the engagement table.

Schema (every key optional unless marked)::

    name = "gain_grid"              # default: the file's stem
    description = "..."
    seed = 0                        # int in [0, 2**31): table draws and in-simulation keys
    samples = 200                   # engagements per grid cell (default 1)
    sampler = "random"              # "random" | "lhs" (Latin hypercube) | "sobol" (scrambled)
                                    # | "saltelli" | "morris" (sensitivity designs: study.designs)
    replicates = 1                  # lhs/sobol: independent randomized designs per cell (a
                                    # divisor of samples); R >= 2 gives a valid interval
    chunk = 256                     # default engagements per compiled chunk

    [sim]
    tf = 100.0                      # simulated time, s (default 100)
    dt = 0.01                       # integration step, s (default 0.01)
    integrator = "rk4"              # "rk4" | "euler"
    law = "corrected"               # "corrected" | "as_printed"
    ss_fraction = 0.2               # trailing fraction averaged into eps_ss
    hold = "inertial"               # "inertial" | "turning" | "body" (SimConfig.hold)
    lag = "vector"                  # lagged plant: "vector" | "component" (SimConfig.lag)
    refine = true                   # re-simulate unresolved engagements until the verdict converges

    [base]
    scenario = "MT"                 # required: "ST" | "CVT" | "MT" (scenarios.paper_scenario)
    plant = "kinematic"             # "kinematic" | "uncertain" | "lagged" | "quadrotor"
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

    [correlation]                   # rank correlations of some dispersions (study.copula)
    inputs = ["r0", "theta0"]       # dispersions by parameter name (target.V_T0, ...)
    spearman = [[1.0, 0.5], [0.5, 1.0]]   # symmetric, unit diagonal, positive definite

Parameters: the flat names of :mod:`jaxguide.study.schema` (a 3-vector ``v`` is
also addressable per component as ``v_x, v_y, v_z`` (inertial) or ``v_r,
v_gamma, v_chi`` (body channels)): gains ``K1 K2 K_v w1 w2 phi``; bounds ``a b
r_d V_d``; limits ``a_lat_max a_r_max D_min``; initial condition ``r0 theta0
psi0 V_P0 gamma_P0 chi_P0 p_P0``; ``guidance_dt`` (s, a multiple of ``dt``; it
becomes the integer ``guidance_period_steps``); ``target.*`` and
``disturbance.*`` (with the multipliers ``target.sin_amp_scale``,
``target.body_amax_scale``, ``disturbance.amp_scale``,
``disturbance.rand_amp_scale``); the higher-fidelity plant's ``tau tau2
acc_max rate_max mass ...``.

Each parameter component gets its value from at most one place; a value set
twice (say ``[base] K2`` and ``[grid] K2``) is an error.  The table stores
the unscaled vectors and the scales; :func:`jaxguide.study.table.params_from_table`
applies them.
"""

from __future__ import annotations

import difflib
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from jaxguide.model import scenarios
from jaxguide.model.names import INTEGRATORS, LAWS
from jaxguide.model.params import HOLD_CHOICES, LAG_CHOICES
from jaxguide.sim import validation
from jaxguide.sim.errors import BYTES_PER_ENGAGEMENT, MAX_ENGAGEMENTS, read_toml
from jaxguide.sim.validation import InputError
from jaxguide.stl.formula import parse_requirements
from jaxguide.study.copula import parse_correlation
from jaxguide.study.designs import DESIGNS, check_design
from jaxguide.study.dists import number, parse_dist
from jaxguide.study.portable import geometric_values, linear_values
from jaxguide.study.schema import (ADDRESS, ALLOWED_DOMAIN, COLUMN_PARAM, PARAMS, STUDY_PLANTS,
                                   TARGET_FAMILIES)
from jaxguide.study.spec import Axis, Dispersion, Source, Study
from jaxguide.study.table import base_columns, cell_grid_values

SAMPLERS = ("random", "lhs", "sobol") + DESIGNS   # designs: jaxguide.study.designs
TOP_KEYS = ("name", "description", "seed", "samples", "sampler", "replicates", "chunk",
            "sim", "base", "target", "disturbance", "grid", "dispersion", "correlation",
            "requirement")
SECTIONS = ("sim", "base", "target", "disturbance", "grid", "dispersion", "correlation")
SIM_KEYS = ("tf", "dt", "integrator", "law", "ss_fraction", "hold", "lag", "refine")
GRID_SPEC_KEYS = ("linspace", "logspace")
DEFAULT_CHUNK = 256
#: The most values of a linspace / logspace grid axis (each computed exactly, ~0.1 ms).
MAX_AXIS_VALUES = 10_000


# --------------------------------------------------------------------------- small parsers


def _is_dist(v: Mapping) -> bool:
    return "dist" in v


def _is_grid_spec(v: Mapping) -> bool:
    return any(k in v for k in GRID_SPEC_KEYS)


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


def _hint(key: str, allowed) -> str:
    """"; did you mean 'K1'?": a name equal but for case first, else the closest (any case)."""
    allowed = list(allowed)
    same = [a for a in allowed if a.lower() == key.lower()]
    if not same:
        lower = {a.lower(): a for a in allowed}
        close = difflib.get_close_matches(key.lower(), list(lower), n=1, cutoff=0.5)
        same = [lower[c] for c in close]
    return f"; did you mean '{same[0]}'?" if same else ""


def _unknown(section: str, key: str, allowed) -> InputError:
    return InputError(f"{section}{key}: unknown key{_hint(key, allowed)}")


def _param_address(section: str, name: str) -> tuple[str, ...]:
    if name not in ADDRESS:
        hint = _hint(name, ADDRESS)
        raise InputError(f"{section}{name}: unknown parameter{hint} (parameters: "
                         f"{', '.join(p.name for p in PARAMS)})")
    return ADDRESS[name]


def _get_int(raw: Mapping, key: str, default, lo: int, hi: int | None = None) -> int:
    v = raw.get(key, default)
    if not (isinstance(v, int) and not isinstance(v, bool)):
        raise InputError(f"{key}: expected an integer, got {type(v).__name__} {v!r}")
    if v < lo or (hi is not None and v >= hi):
        raise InputError(f"{key}: {v} is out of range; allowed: {lo} <= {key}"
                         + (f" < {hi}" if hi is not None else ""))
    return v


def _get_str(table: Mapping, key: str, default, allowed=None, prefix: str = "") -> str:
    v = table.get(key, default)
    if not isinstance(v, str):
        raise InputError(f"{prefix}{key}: expected a string, got {type(v).__name__} {v!r}")
    if allowed is not None and v not in allowed:
        raise InputError(f"{prefix}{key}: unknown {v!r}; allowed: {', '.join(allowed)}")
    return v


def _fixed_value(key: str, name: str, value):
    """A fixed value: a number; a 3-vector also takes a list of 3 numbers."""
    p = COLUMN_PARAM[ADDRESS[name][0]]
    whole_vec = p.comps is not None and name == p.name
    if isinstance(value, list):
        if not whole_vec:
            raise InputError(f"{key}: expected a number, got a list")
        if len(value) != 3:
            raise InputError(f"{key}: expected a number or a list of 3 numbers, got {len(value)} items")
        return [number(f"{key}[{i}]", v) for i, v in enumerate(value)]
    if isinstance(value, dict):
        raise InputError(f"{key}: expected a number{' or a list of 3 numbers' if whole_vec else ''}, "
                         "got a table (distributions belong in [dispersion], [target] or [disturbance])")
    return number(key, value, "a number" + (" or a list of 3 numbers" if whole_vec else ""))


def _spaced_values(key: str, spec: Mapping) -> np.ndarray:
    """``{linspace = [lo, hi, n]}`` or ``{logspace = [lo, hi, n]}`` (endpoint values)."""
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
    lo = number(f"{key}.{kind}[0]", args[0])
    hi = number(f"{key}.{kind}[1]", args[1])
    n = args[2]
    if not (isinstance(n, int) and not isinstance(n, bool)):
        raise InputError(f"{key}.{kind}[2]: n must be an integer, got {n!r}")
    if not 1 <= n <= MAX_AXIS_VALUES:     # before the values are computed one by one
        raise InputError(f"{key}.{kind}[2]: n = {n} is out of range; allowed: "
                         f"1 <= n <= {MAX_AXIS_VALUES} (the most values of a spaced grid axis)")
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise InputError(f"{key}.{kind}: endpoints must be finite, got [{lo:g}, {hi:g}]")
    if kind == "linspace":
        return linear_values(lo, hi, n)
    if not (lo > 0 and hi > 0):
        raise InputError(f"{key}.logspace: endpoints are values (geometric spacing) and "
                         f"must be > 0, got [{lo:g}, {hi:g}]")
    return geometric_values(lo, hi, n)


def axis_values(key: str, spec) -> np.ndarray:
    """The values of grid axis ``key``: a list, or a linspace / logspace table."""
    if isinstance(spec, list):
        if not spec:
            raise InputError(f"{key}: empty grid axis; allowed: a non-empty list of numbers, "
                             "{linspace = [lo, hi, n]} or {logspace = [lo, hi, n]} with n >= 1")
        vals = np.array([number(f"{key}[{i}]", v) for i, v in enumerate(spec)], dtype=float)
    elif isinstance(spec, dict):
        vals = _spaced_values(key, spec)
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


def _period_steps(key: str, guidance_dt, dt: float) -> int:
    try:
        return validation.guidance_period_steps(float(guidance_dt), dt)
    except InputError as exc:
        raise InputError(f"{key}: {str(exc).split(': ', 1)[1]}") from None


# --------------------------------------------------------------------------- the study's values


class _Values:
    """Adds a study's fixed values, grid axes and dispersions, each component from one key."""

    def __init__(self, study: Study):
        self.study = study
        self.owner: dict[str, str] = {}   # column -> source key that sets it

    def _source(self, key: str, name: str) -> Source:
        """The claimed source of parameter ``name`` given under ``key`` (``grid.K2``)."""
        src = Source(key, name, _param_address(key[: len(key) - len(name)], name))
        self._check_family(key, name)
        for c in src.columns:
            if c in self.owner:
                raise InputError(f"{src.key}: {c} is already set by {self.owner[c]}; give each value once")
            self.owner[c] = src.key
        return src

    def _check_family(self, key: str, name: str) -> None:
        if not name.startswith("target."):
            return
        family = self.study.family
        allowed = TARGET_FAMILIES[family]
        if allowed is None:
            return
        short = COLUMN_PARAM[ADDRESS[name][0]].name[len("target."):]
        if short not in allowed:
            raise InputError(f"{key}: not a parameter of target family {family!r}; allowed: "
                             + (", ".join(allowed) if allowed else "none"))

    def fixed(self, key: str, name: str, value) -> None:
        src = self._source(key, name)
        v = _fixed_value(key, name, value)
        for x in (v if isinstance(v, list) else [v]):
            _check_domain(key, name, x, x, "value")
        if name == "guidance_dt":
            _period_steps(key, v, self.study.dt)
        self.study.fixed.append((src, v))

    def dispersion(self, key: str, name: str, spec) -> None:
        src = self._source(key, name)
        if name == "guidance_dt":
            raise InputError(f"{key}: cannot be dispersed (it must be a multiple of dt); "
                             "sweep it in [grid]")
        if not isinstance(spec, dict) or "dist" not in spec:
            raise InputError(f"{key}: expected a distribution table {{dist = ..., ...}}, "
                             f"got {type(spec).__name__} {spec!r}")
        d = parse_dist(key, spec)
        if name != "r0":   # r0 gets the stronger eps(0) check (_check_eps0)
            _check_domain(key, name, d.low, d.high, f"{d.kind} support")
        self.study.dispersions.append(Dispersion(src, d))

    def axis(self, key: str, name: str, spec) -> None:
        src = self._source(key, name)
        vals = axis_values(key, spec)
        for x in vals:
            _check_domain(key, name, x, x, "value")
        if name == "guidance_dt":
            for x in vals:
                _period_steps(key, float(x), self.study.dt)
        self.study.axes.append(Axis(src, vals))


def _parse_base(values: _Values, base: Mapping) -> None:
    """[base]: fixed overrides (scenario and plant are read by :func:`_parse_header`)."""
    for k, v in _flatten("", {k: v for k, v in base.items() if k not in ("scenario", "plant")},
                         _is_dist).items():
        if isinstance(v, dict):
            raise InputError(f"base.{k}: a distribution belongs in [dispersion]")
        values.fixed(f"base.{k}", k, v)


def _parse_short_names(values: _Values, section: str, tbl: Mapping) -> None:
    """[target] / [disturbance]: short names, fixed values or distributions."""
    for name, v in _flatten(f"{section}.", tbl, _is_dist).items():
        k = name[len(section) + 1:]
        if name not in ADDRESS:
            raise _unknown(f"{section}.", k,
                           [a[len(section) + 1:] for a in ADDRESS if a.startswith(section + ".")]
                           + (["family"] if section == "target" else []))
        if isinstance(v, dict):
            values.dispersion(name, name, v)
        else:
            values.fixed(name, name, v)


def _parse_grid(values: _Values, grid_tbl: Mapping) -> None:
    grid = _flatten("", grid_tbl, _is_grid_spec)
    if not grid:
        raise InputError("grid: empty [grid] table; give at least one axis or remove [grid]")
    for k, v in grid.items():
        values.axis(f"grid.{k}", k, v)


def _parse_dispersion(values: _Values, tbl: Mapping) -> None:
    for k, v in _flatten("", tbl, _is_dist).items():
        values.dispersion(f"dispersion.{k}", k, v)


# --------------------------------------------------------------------------- header and sim


def _check_top_level(raw) -> None:
    if not isinstance(raw, Mapping):
        raise InputError(f"study: expected a table, got {type(raw).__name__}")
    for k in raw:
        if k not in TOP_KEYS:
            raise _unknown("", k, TOP_KEYS)
    for k in SECTIONS:
        if k in raw and not isinstance(raw[k], dict):
            raise InputError(f"{k}: expected a table [{k}], got {type(raw[k]).__name__}")


def _parse_sim(sim: Mapping) -> tuple[float, float, str, str, float]:
    """[sim]: ``(tf, dt, integrator, law, ss_fraction)``."""
    for k in sim:
        if k not in SIM_KEYS:
            raise _unknown("sim.", k, SIM_KEYS)
    tf = number("sim.tf", sim.get("tf", scenarios.PAPER_TF))
    dt = number("sim.dt", sim.get("dt", 0.01))
    if not (math.isfinite(dt) and dt > 0):
        raise InputError(f"sim.dt: {dt:g} is out of range; allowed: dt > 0 s")
    if not (math.isfinite(tf) and tf >= dt):
        raise InputError(f"sim.tf: {tf:g} is out of range; allowed: tf >= dt = {dt:g} s")
    validation.n_steps(tf, dt, "sim.tf", "sim.dt")
    integrator = _get_str(sim, "integrator", "rk4", INTEGRATORS, "sim.")
    law = _get_str(sim, "law", "corrected", LAWS, "sim.")
    ss_fraction = number("sim.ss_fraction", sim.get("ss_fraction", 0.2))
    if not 0.0 < ss_fraction <= 1.0:
        raise InputError(f"sim.ss_fraction: {ss_fraction:g} is out of range; allowed: (0, 1]")
    return tf, dt, integrator, law, ss_fraction


def _parse_header(raw: Mapping, name: str, text: str | None) -> Study:
    """A :class:`Study` with the top-level keys, [sim], the base scenario and plant and
    the target family, and no values yet."""
    st_name = _get_str(raw, "name", name)
    description = _get_str(raw, "description", "")
    seed = _get_int(raw, "seed", 0, 0, 2**31)
    samples = _get_int(raw, "samples", 1, 1)
    sampler = _get_str(raw, "sampler", "random", SAMPLERS)
    replicates = _get_int(raw, "replicates", 1, 1)
    if replicates > 1 and sampler in DESIGNS:
        raise InputError(f"replicates: {replicates} is out of range for sampler = {sampler!r}; "
                         "allowed: 1 (replicates randomize an lhs / sobol design)")
    if samples % replicates:
        raise InputError(f"replicates: {replicates} does not divide samples = {samples}; "
                         f"allowed: a divisor of samples (each replicate is samples/replicates)")
    chunk = _get_int(raw, "chunk", DEFAULT_CHUNK, 1)
    tf, dt, integrator, law, ss_fraction = _parse_sim(raw.get("sim", {}))
    base = raw.get("base")
    if base is None or "scenario" not in base:
        raise InputError("base.scenario: required; allowed: " + ", ".join(scenarios.SCENARIOS))
    scenario = _get_str(base, "scenario", None, scenarios.SCENARIOS, "base.")
    plant = _get_str(base, "plant", "kinematic", STUDY_PLANTS, "base.")
    family = _get_str(raw.get("target", {}), "family", "scenario", tuple(TARGET_FAMILIES), "target.")
    sim = raw.get("sim", {})
    refine = sim.get("refine", True)
    if not isinstance(refine, bool):
        raise InputError(f"sim.refine: expected true or false, got {refine!r}")
    conventions = dict(hold=_get_str(sim, "hold", "inertial", HOLD_CHOICES, "sim."),
                       lag=_get_str(sim, "lag", "vector", LAG_CHOICES, "sim."), refine=refine)
    return Study(st_name, description, seed, samples, sampler, chunk, tf, dt, integrator, law,
                 ss_fraction, scenario, plant, family, raw=dict(raw), text=text,
                 replicates=replicates, **conventions)


# --------------------------------------------------------------------------- whole-study checks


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
    cell_vals = cell_grid_values(study)
    r0_lo, r0_hi, r0_key = _column_interval(study, base, "r0", cell_vals)
    rd_lo, rd_hi, _ = _column_interval(study, base, "r_d", cell_vals)
    a_lo, _, _ = _column_interval(study, base, "a", cell_vals)
    b_lo, _, _ = _column_interval(study, base, "b", cell_vals)
    with np.errstate(invalid="ignore"):
        lo_ok = (r0_lo - rd_hi) > -a_lo
        hi_ok = (r0_hi - rd_lo) < b_lo
    bad = ~(lo_ok & hi_ok)
    if not bad.any():
        return
    c = int(np.argmax(bad))
    where = ""
    if study.axes:
        labels = ", ".join(f"{ax.source.name} = {v[c]:g}" for ax, v in zip(study.axes, cell_vals))
        where = f" in grid cell {c} ({labels})"
    raise InputError(
        f"{r0_key}: r0 in [{r0_lo[c]:g}, {r0_hi[c]:g}] m can put eps(0) = r0 - r_d outside "
        f"(-a, b){where}: eps(0) in [{r0_lo[c] - rd_hi[c]:g}, {r0_hi[c] - rd_lo[c]:g}] m, "
        f"allowed: {-a_lo[c]:g} < eps(0) < {b_lo[c]:g} m (r_d in [{rd_lo[c]:g}, {rd_hi[c]:g}])")


# --------------------------------------------------------------------------- entry points


def parse_study(raw: Mapping, name: str = "study", text: str | None = None) -> Study:
    """Check a study dict (as from :func:`tomllib.loads`) and build a :class:`Study`.

    Raises:
        InputError: naming the offending key.
    """
    _check_top_level(raw)
    study = _parse_header(raw, name, text)
    if "requirement" in raw:        # before anything is traced: one error naming the requirement
        study.requirements = parse_requirements(raw["requirement"], study.tf)
    values = _Values(study)
    _parse_base(values, raw["base"])
    target_tbl = {k: v for k, v in raw.get("target", {}).items() if k != "family"}
    _parse_short_names(values, "target", target_tbl)
    _parse_short_names(values, "disturbance", raw.get("disturbance", {}))
    if "grid" in raw:
        _parse_grid(values, raw["grid"])
    _parse_dispersion(values, raw.get("dispersion", {}))
    check_design(study.sampler, study.samples, study.dispersions)
    if "correlation" in raw:
        study.correlation = parse_correlation(raw["correlation"],
                                              [d.source.name for d in study.dispersions],
                                              study.sampler)
    if study.n_engagements > MAX_ENGAGEMENTS:
        raise InputError(f"samples: {study.n_cells} cells x {study.samples} samples = "
                         f"{study.n_engagements} engagements; allowed: <= {MAX_ENGAGEMENTS}")
    validation.check_memory("samples", study.n_engagements * BYTES_PER_ENGAGEMENT,
                            f"{study.n_cells} cells x {study.samples} samples = "
                            f"{study.n_engagements} engagements",
                            f"a study that fits in memory (about {BYTES_PER_ENGAGEMENT // 1024} "
                            "KiB per engagement)")
    _check_eps0(study)
    return study


def load_study(path_or_text: str | Path | Mapping, samples: int | None = None,
               refine: bool | None = None) -> Study:
    """Read and check a study: a path to a TOML file, or an already parsed dict.

    Args:
        samples: override of the file's ``samples``.
        refine: override of the file's ``sim.refine`` (``--no-refine``: False).
    """
    if isinstance(path_or_text, Mapping):
        raw, text, name = dict(path_or_text), None, str(path_or_text.get("name", "study"))
    else:
        path = Path(path_or_text)
        raw, text = read_toml(path)
        name = path.stem
    if samples is not None:
        if not (isinstance(samples, int) and samples >= 1):
            raise InputError(f"--samples: {samples!r} is out of range; allowed: >= 1")
        if raw.get("samples") != samples:
            raw["samples"] = samples
            text = None   # the stored copy is regenerated from the dict
    if refine is not None and raw.get("sim", {}).get("refine", True) != refine:
        raw["sim"] = {**raw.get("sim", {}), "refine": bool(refine)}
        text = None
    return parse_study(raw, name=name, text=text)
