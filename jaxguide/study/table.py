"""The engagement table of a study, and the parameter pytrees built from it.

:func:`expand` turns a :class:`~jaxguide.study.spec.Study` into a
:class:`Plan`: one row per engagement (columns ``id, cell, sample,
grid.*``, every input column of :mod:`jaxguide.study.schema`, and
``guidance_period_steps``) and the static
:class:`~jaxguide.model.params.SimConfig`.  Rows are ordered by grid cell (C
order over the axes, first axis slowest), then sample.

Randomness: the dispersion draws of grid cell ``c`` come from
``numpy.random.SeedSequence([seed, c])`` (and, for ``lhs``/``sobol``, a
space-filling design of ``samples`` points per cell, or ``replicates``
independent designs of samples/replicates points; :func:`unit_samples`),
so the table depends only on the study, never on chunking.  In-simulation
randomness uses the key of each engagement (:func:`jaxguide.sim.draws.engagement_keys`).

:func:`params_from_table` is the inverse of :func:`param_columns`: batched
:class:`~jaxguide.model.params.EngagementParams` from table columns, with the
vector multipliers (``*_scale``) applied (:func:`effective`).
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass
from typing import Mapping

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
from scipy.stats import qmc

from jaxguide.model import scenarios
from jaxguide.model.plants import resolve_plant
from jaxguide.model.params import EngagementParams, SimConfig, TargetSpec
from jaxguide.sim import validation
from jaxguide.sim.validation import InputError
from jaxguide.study import copula, designs, schema
from jaxguide.study.spec import Study

# --------------------------------------------------------------------------- columns <-> pytrees


def param_columns(params: EngagementParams, guidance_dt: float) -> dict[str, float]:
    """Table columns of one (unbatched) EngagementParams, as float64 (multipliers 1)."""
    out: dict[str, float] = {}
    for p in schema.PARAMS:
        if p.group is not None:
            value = getattr(getattr(params, p.group), p.field)
        else:
            value = guidance_dt if p is schema.GUIDANCE_DT else 1.0
        v = np.asarray(value, dtype=np.float64)
        if p.comps is None:
            out[p.name] = float(v)
        else:
            for c, x in zip(p.columns, np.broadcast_to(v, (3,))):
                out[c] = float(x)
    return out


def effective(table: Mapping, name: str) -> np.ndarray:
    """A parameter's effective value per row (vectors ``(N, 3)``, scales applied), float64."""
    p = schema.PARAM_BY_NAME[name]
    if p.comps is None:
        return np.asarray(table[name], dtype=np.float64)
    v = np.stack([np.asarray(table[c], dtype=np.float64) for c in p.columns], axis=-1)
    if name in schema.SCALES:
        v = v * np.asarray(table[schema.SCALES[name]], dtype=np.float64)[:, None]
    return v


def needs_random_inputs(table: Mapping) -> bool:
    """Whether any engagement has a random input: a random target maneuver
    (``target.body_amax`` > 0) or a random disturbance (``disturbance.rand_amp`` > 0);
    :attr:`SimConfig.random_inputs` is this."""
    return bool(np.any(effective(table, "target.body_amax") > 0)
                or np.any(effective(table, "disturbance.rand_amp") > 0))


def _converters(host: bool):
    if host:
        return (lambda x: np.asarray(x, dtype=np.float64)), (lambda x: np.asarray(x, dtype=np.int64))
    fdt = jnp.result_type(float)
    return (lambda x: jnp.asarray(x, dtype=fdt)), (lambda x: jnp.asarray(np.asarray(x), dtype=jnp.int32))


def _group_from_table(table: Mapping, group: str, cls: type, n: int, conv, iconv):
    """One parameter group: table columns where the study sets them; for a field not in the
    table, the dataclass default for every row (or its field default, e.g. no profile)."""
    kw, defaults = {}, None
    for f in dataclasses.fields(cls):
        name = schema.public_name(group, f.name)
        if name in schema.PARAM_BY_NAME:
            kw[f.name] = conv(effective(table, name))
        elif f.default is dataclasses.MISSING:
            defaults = defaults if defaults is not None else cls.make()
            x = getattr(defaults, f.name)
            if np.asarray(x).dtype.kind in "iu":
                kw[f.name] = iconv(np.broadcast_to(np.asarray(x, dtype=np.int64), (n,) + np.shape(x)))
            else:
                kw[f.name] = conv(np.broadcast_to(np.asarray(x, dtype=np.float64), (n,) + np.shape(x)))
    return cls(**kw)


def params_from_table(table: Mapping, host: bool = False) -> EngagementParams:
    """Batched EngagementParams (leaves ``(N,)`` / ``(N, 3)``) from table columns.

    ``host=False``: JAX arrays of the default float dtype (what the simulator
    gets); ``host=True``: float64 NumPy leaves (for :mod:`jaxguide.model.theory`).
    Fields no study sets (:data:`jaxguide.study.schema.NOT_IN_TABLE`) get their defaults.
    """
    conv, iconv = _converters(host)
    steps = table["guidance_period_steps"]
    n = len(np.asarray(steps))
    groups = {g: _group_from_table(table, g, cls, n, conv, iconv) for g, cls in schema.GROUPS}
    return EngagementParams(**groups, guidance_period_steps=iconv(steps))


def row_params(row: Mapping | pd.Series) -> EngagementParams:
    """Unbatched EngagementParams of one table row (JAX leaves, default float dtype)."""
    frame = pd.DataFrame([dict(row)]) if not isinstance(row, pd.DataFrame) else row
    batched = params_from_table(frame)
    return jax.tree_util.tree_map(lambda x: x[0], batched)


# --------------------------------------------------------------------------- base values


def _family_target(study: Study, base: EngagementParams) -> TargetSpec:
    fam = study.family
    if fam == "scenario":
        return base.target
    if fam == "paper_mt":
        return scenarios.paper_target("MT")
    return TargetSpec.make()


def base_columns(study: Study) -> dict[str, float]:
    """Column values before grid and dispersion: scenario, plant, family, then [base] etc."""
    # Built in float64 so the table holds the scenario's decimal values whatever
    # the run's precision (the simulator rounds them to its dtype).
    with jax.enable_x64(True):
        params = scenarios.paper_scenario(study.scenario, plant=study.plant)
        params = params.replace(target=_family_target(study, params),
                                disturbance=resolve_plant(study.plant)[1])
        cols = param_columns(params, study.dt)
    for src, v in study.fixed:
        vals = v if isinstance(v, list) else [v] * len(src.columns)
        for c, x in zip(src.columns, vals):
            cols[c] = float(x)
    return cols


def cell_grid_values(study: Study) -> list[np.ndarray]:
    """Per axis, the value of that axis in every cell (C order, first axis slowest)."""
    if not study.axes:
        return []
    shape = tuple(len(ax.values) for ax in study.axes)
    idx = np.unravel_index(np.arange(study.n_cells), shape)
    return [ax.values[i] for ax, i in zip(study.axes, idx)]


# --------------------------------------------------------------------------- sampling


def _qmc_engine(kind: str, d: int, rng: np.random.Generator):
    cls = qmc.LatinHypercube if kind == "lhs" else qmc.Sobol
    try:
        return cls(d, rng=rng)      # scrambled (the default): a randomized design
    except TypeError:   # scipy < 1.15
        return cls(d, seed=rng)


def _one_design(kind: str, m: int, d: int, rng: np.random.Generator) -> np.ndarray:
    """m points in [0, 1)^d: i.i.d. uniforms (``random``) or one randomized LHS / Sobol design."""
    if d == 0:
        return np.zeros((m, 0))
    if kind == "random":
        return rng.random((m, d))
    if kind in designs.DESIGNS:      # sensitivity designs (Saltelli, Morris)
        return designs.unit_design(kind, m, d, rng)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # Sobol balance warning for m not a power of 2
        return _qmc_engine(kind, d, rng).random(m)


def _open_cube(u: np.ndarray) -> np.ndarray:
    tiny = np.finfo(float).eps      # the inverse-CDF mapping needs 0 < u < 1
    return np.clip(u, tiny, 1.0 - tiny)


def replicated_design(kind: str, n: int, d: int, replicates: int,
                      seq: np.random.SeedSequence) -> np.ndarray:
    """R = ``replicates`` independent randomizations of a design, n/R points each, stacked
    (replicate r: rows r·n/R … (r+1)·n/R − 1, drawn from the r-th child of ``seq``).

    Independent Latin hypercubes, or independently scrambled Sobol sequences:
    the replicate estimates are then i.i.d., which is what an interval for a
    space-filling design needs (:mod:`jaxguide.analysis.intervals`).
    """
    m = n // int(replicates)
    blocks = [_one_design(kind, m, d, np.random.default_rng(c)) for c in seq.spawn(int(replicates))]
    return _open_cube(np.concatenate(blocks, axis=0) if blocks else np.zeros((0, d)))


def unit_samples(study: Study, cell: int, d: int) -> np.ndarray:
    """u in (0, 1)^(samples x d) of grid cell ``cell``: a function of (seed, cell) only.

    With ``replicates`` R > 1 and an lhs / sobol sampler the cell's samples are R
    independent designs of samples/R points (:func:`replicated_design`); i.i.d.
    draws (``random``) are the same whatever R.
    """
    seq = np.random.SeedSequence([study.seed, cell])
    if study.replicates > 1 and study.sampler != "random":
        return replicated_design(study.sampler, study.samples, d, study.replicates, seq)
    return _open_cube(_one_design(study.sampler, study.samples, d, np.random.default_rng(seq)))


def dispersion_draws(study: Study, u: np.ndarray) -> list[np.ndarray]:
    """Each dispersion's values from the design's uniforms ``u`` (N, d), by its inverse CDF,
    after the Gaussian copula of the study's ``[correlation]`` if it has one
    (:mod:`jaxguide.study.copula`; without one, u is used as drawn)."""
    if study.correlation is not None:
        u = _open_cube(copula.correlate(u, study.correlation))
    return [dsp.dist.ppf(u[:, j]) for j, dsp in enumerate(study.dispersions)]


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


def _input_columns(study: Study, cell: np.ndarray, front: dict) -> dict[str, np.ndarray]:
    """Every input column per row: base values, then grid axes (also added to ``front``
    as ``grid.NAME``), then dispersion draws."""
    N = len(cell)
    base = base_columns(study)
    cols = {c: np.full(N, base[c], dtype=np.float64) for c in schema.INPUT_COLUMNS}
    for ax, vals in zip(study.axes, cell_grid_values(study)):
        per_row = vals[cell]
        front[f"grid.{ax.source.name}"] = per_row
        for c in ax.source.columns:
            cols[c] = per_row.copy()
    if study.dispersions:
        d = len(study.dispersions)
        u = np.concatenate([unit_samples(study, c, d) for c in range(study.n_cells)], axis=0)
        for dsp, x in zip(study.dispersions, dispersion_draws(study, u)):
            for c in dsp.source.columns:
                cols[c] = x.copy()
    return cols


def period_steps_column(guidance_dt: np.ndarray, dt: float) -> np.ndarray:
    uniq, inv = np.unique(guidance_dt, return_inverse=True)
    return np.array([validation.guidance_period_steps(float(h), dt) for h in uniq],
                    dtype=np.int64)[inv.reshape(-1)]


def expand(study: Study, validate: bool = True, warn: bool = True) -> Plan:
    """The engagement table of a study (columns ``id, cell, sample, grid.*``, inputs).

    Rows are ordered by cell (C order over the grid axes, first axis slowest),
    then sample.  ``validate`` runs :func:`jaxguide.sim.validation.validate` on the
    whole batch (messages give the first offending engagement id as the index).
    """
    n_cells, S = study.n_cells, study.samples
    N = n_cells * S
    cell = np.repeat(np.arange(n_cells, dtype=np.int64), S)
    sample = np.tile(np.arange(S, dtype=np.int64), n_cells)
    front: dict[str, np.ndarray] = {"id": np.arange(N, dtype=np.int64), "cell": cell, "sample": sample}
    cols = _input_columns(study, cell, front)
    steps = period_steps_column(cols["guidance_dt"], study.dt)
    table = pd.DataFrame({**front, **cols, "guidance_period_steps": steps})
    config = study.config(needs_random_inputs(table))
    plan = Plan(study, table, config)
    if validate:
        try:
            validation.validate(params_from_table(table), config, warn=warn)
        except InputError as exc:
            raise InputError(f"expanded study (index = engagement id): {exc}") from None
    return plan
