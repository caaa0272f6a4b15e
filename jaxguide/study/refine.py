"""Verdicts of the guidance law, not of the integrator: refine unresolved engagements.

Near the barriers one fixed step decides many verdicts: the sliding dynamics grow at
up to 2 K1 c⁴ (810 s⁻¹ at K1 = 0.008, b = 15 m, against dt = 10 ms), commands hit the
D_min floor and RK4's stages move the pursuer further in one step than the speeds
allow.  The simulator flags such runs (:func:`jaxguide.model.metrics.resolution_indicator`,
the ``unresolved`` metric) and this module re-simulates them:

* **Ladder.** Level L runs at dt / 4^L (:data:`FACTOR`) in the study's precision, up
  to :data:`MAX_LEVEL`.  An engagement is re-simulated when its step is unresolved,
  when it came within one step of a bound (``proximity`` > 1), or when it is violated
  or non-finite (a crossing is a verdict too: :func:`needs_refinement`).  At level L
  its verdict is accepted when every step there resolved the dynamics and either the
  run stayed safe more than a step from the bounds (``verdict_source`` "resolved") or
  it agrees with level L − 1 (:func:`agree`: status, side and time of a crossing, the
  final ε of a safe run; "agreement").  Two coarse steps can agree on the same wrong
  verdict (the law's first command turns by radians per step; near b the barrier
  rate reaches 2 K1 b⁴), hence both conditions.  Else the finest is kept
  ("unconverged").  Rows the study's step resolves keep their result ("step").
  ``resolved_dt`` records the step that decided.
* **What refinement changes.** The integration step only: a guidance period the study
  sets in seconds (``guidance_dt``, sampled guidance: a property of the vehicle) is kept
  in seconds; a law evaluated every step is evaluated every finer step, converging to the
  continuous-time law.  Random inputs are piecewise constant in *time*
  (:func:`jaxguide.sim.draws.segment_index`), so a finer step sees the same draws.
* **Evidence.** A random subsample of every study (:func:`check_members`: at least
  :data:`CHECK_MIN` engagements or :data:`CHECK_FRACTION`, at most :data:`CHECK_MAX`;
  membership a hash of (seed, id)) is re-simulated at dt / :data:`CHECK_FACTOR` in
  float64 (``check_status``, ``check_t_violation``), and the run's summary counts the
  verdicts that changed (:func:`jaxguide.study.runner.summarize`).

Reproducible: an engagement's refinement depends on its own row and key only, and every
re-simulation runs one fixed program shape (:data:`BATCH` rows on one device), so results
are bitwise the same for any chunk size, device count, resume, Dask or ``rerun``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from jaxguide.model.metrics import METRIC_NAMES
from jaxguide.model.params import SimConfig
from jaxguide.sim import simulate as integrate
from jaxguide.sim.batching import padded_indices
from jaxguide.sim.draws import engagement_keys
from jaxguide.study.table import params_from_table

FACTOR = 4                 # each level divides the step by this
MAX_LEVEL = 4              # dt / 256 at most
CHECK_FACTOR = 10          # the convergence subsample runs at dt / 10, float64
CHECK_MIN, CHECK_FRACTION, CHECK_MAX = 256, 0.02, 4096
BATCH = 4 * integrate.LANES    # rows per re-simulation call: one program shape for every study
#: Crossing times agree between two steps when within max(CROSSING_TOL, 2 × the coarser step).
CROSSING_TOL = 0.1
#: Safe runs agree when their final ε differ by at most this fraction of min(a, b): two
#: steps that follow different trajectories are not both converged.
FINAL_TOL = 0.05

STATUSES = ("ok", "violated", "nonfinite")
SOURCES = ("step", "resolved", "agreement", "unconverged", "unrefined")


def status_of(metrics: dict) -> np.ndarray:
    """ok / violated / nonfinite per engagement (a crossing stops the run, so never both)."""
    nonfinite = np.asarray(metrics["nonfinite"], bool)
    violated = np.asarray(metrics["violated"], bool)
    return np.where(nonfinite, "nonfinite", np.where(violated, "violated", "ok"))


def agree(a: dict, b: dict, coarse_dt: float, bound_scale) -> np.ndarray:
    """Two runs of the same engagements (metric dicts) agree: the same status; for a
    violation the same side (sign of the final ε) and crossing times within
    max(:data:`CROSSING_TOL`, 2 ``coarse_dt``); for a safe run final ε within
    :data:`FINAL_TOL` · ``bound_scale`` (min(a, b) per engagement)."""
    sa, sb = status_of(a), status_of(b)
    ea, eb = np.asarray(a["eps_final"], float), np.asarray(b["eps_final"], float)
    tol = max(CROSSING_TOL, 2.0 * coarse_dt)
    with np.errstate(invalid="ignore"):
        same_crossing = (np.sign(ea) == np.sign(eb)) & (
            np.abs(np.asarray(a["t_violation"], float) - np.asarray(b["t_violation"], float)) <= tol)
        same_end = np.abs(ea - eb) <= FINAL_TOL * np.asarray(bound_scale, float)
    return (sa == sb) & np.where(sa == "violated", same_crossing, (sa == "nonfinite") | same_end)


def finer(config: SimConfig, factor: int) -> SimConfig:
    """The configuration at step dt / factor over the same duration."""
    return dataclasses.replace(config, dt=config.dt / factor, n_steps=config.n_steps * factor,
                               save_stride=None)


def finer_rows(rows: pd.DataFrame, factor: int, keep_guidance_period: bool) -> pd.DataFrame:
    """Table rows at step dt / factor: a guidance period set in seconds keeps its seconds."""
    if not keep_guidance_period:
        return rows
    out = rows.copy()
    out["guidance_period_steps"] = np.asarray(rows["guidance_period_steps"], np.int64) * factor
    return out


_PROGRAMS: dict = {}


def _program(config: SimConfig):
    """The jitted ``(root_key, ids, params) -> metrics`` at one configuration."""
    if config not in _PROGRAMS:
        def body(root_key, ids, params):
            return integrate.simulate_soa(engagement_keys(root_key, ids), params, config)[0]
        _PROGRAMS[config] = jax.jit(body)
    return _PROGRAMS[config]


def simulate_rows(rows: pd.DataFrame, config: SimConfig, seed: int, device=None,
                  x64: bool | None = None, order=None) -> dict:
    """Metrics (host arrays) of ``rows`` at ``config``, :data:`BATCH` rows a call, in
    float64 (``x64=True``) or the process's precision (None).

    Every call is the same program shape on one device, so an engagement's bits do not
    depend on which others are re-simulated with it.  ``order`` (a sort key per row)
    groups rows into calls: rows that stop early together (violations at similar times)
    end their call early (:func:`jaxguide.sim.simulate.exit_block`).
    """
    if order is not None and len(rows):
        perm = np.argsort(np.asarray(order), kind="stable")
        m = simulate_rows(rows.iloc[perm], config, seed, device, x64)
        return {k: v[np.argsort(perm)] for k, v in m.items()}
    device = device or jax.local_devices()[0]
    parts = []
    with jax.enable_x64(bool(jax.config.jax_enable_x64) if x64 is None else x64):
        fn, root = _program(config), jax.random.key(seed)
        for lo in range(0, len(rows), BATCH):
            hi = min(lo + BATCH, len(rows))
            batch = rows.iloc[padded_indices(lo, hi, BATCH)]
            args = (root, jnp.asarray(batch["id"].to_numpy(), jnp.int32), params_from_table(batch))
            m = jax.device_get(fn(*jax.device_put(args, device)))
            parts.append({k: np.asarray(v)[:hi - lo] for k, v in m.items()})
    # every metric, the requirements' robustness.* / satisfied.* included
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]} if parts else {}


def _stop_order(metrics: dict) -> np.ndarray:
    """Rows by when they stopped at the coarser step (crossing time; inf: ran to the end)."""
    return np.nan_to_num(np.asarray(metrics["t_violation"], float), nan=np.inf)


def needs_refinement(metrics: dict) -> np.ndarray:
    """Rows whose verdict the step may have decided: unresolved, within a step of a bound,
    violated or non-finite."""
    return (np.asarray(metrics["unresolved"], bool) | (np.asarray(metrics["proximity"]) > 1.0)
            | np.asarray(metrics["violated"], bool) | np.asarray(metrics["nonfinite"], bool))


@dataclasses.dataclass(frozen=True)
class Refined:
    """Per-row outcome of :func:`converge` (host arrays, one per engagement)."""

    metrics: dict
    resolved_dt: np.ndarray
    verdict_source: np.ndarray


def converge(rows: pd.DataFrame, metrics: dict, config: SimConfig, seed: int,
             keep_guidance_period: bool, refine: bool = True, device=None) -> Refined:
    """Refine the rows :func:`needs_refinement` flags until their verdict converges.

    ``metrics`` are the rows' results at the study's ``config``; refined rows get the
    metrics of the level that decided, cast to the dtypes of ``metrics``.  With
    ``refine=False`` nothing is re-simulated and flagged rows are "unrefined".
    """
    n = len(rows)
    out = {k: np.array(v, copy=True) for k, v in metrics.items()}
    resolved_dt = np.full(n, config.dt)
    source = np.full(n, "step", dtype=object)
    todo = np.flatnonzero(needs_refinement(metrics))
    if not refine:
        source[todo] = "unrefined"
        return Refined(out, resolved_dt, source)
    scale = np.minimum(np.asarray(rows["a"], float), np.asarray(rows["b"], float))
    prev = {k: np.asarray(v)[todo] for k, v in metrics.items()}
    for level in range(1, MAX_LEVEL + 1):
        if not len(todo):
            break
        factor = FACTOR ** level
        cfg = finer(config, factor)
        m = simulate_rows(finer_rows(rows.iloc[todo], factor, keep_guidance_period), cfg, seed,
                          device, order=_stop_order(prev))
        steps_ok = ~np.asarray(m["unresolved"], bool)
        resolved = steps_ok & (status_of(m) == "ok") & (np.asarray(m["proximity"]) <= 1.0)
        agreed = steps_ok & agree(m, prev, config.dt / FACTOR ** (level - 1), scale[todo])
        done = resolved | agreed | (level == MAX_LEVEL)
        for k in out:
            out[k][todo] = m[k].astype(out[k].dtype)
        resolved_dt[todo] = cfg.dt
        source[todo] = np.where(resolved, "resolved", np.where(agreed, "agreement", "unconverged"))
        keep = ~done
        todo, prev = todo[keep], {k: v[keep] for k, v in m.items()}
    return Refined(out, resolved_dt, source)


# --------------------------------------------------------------------------- evidence


def _splitmix64(x: np.ndarray) -> np.ndarray:
    x = (x + np.uint64(0x9E3779B97F4A7C15)).astype(np.uint64)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def check_fraction(n_total: int) -> float:
    """Expected fraction of a study in the convergence subsample."""
    want = min(max(CHECK_MIN, CHECK_FRACTION * n_total), CHECK_MAX)
    return min(1.0, want / max(1, n_total))


def check_members(seed: int, ids: np.ndarray, n_total: int) -> np.ndarray:
    """Whether each engagement is in the convergence subsample: a Bernoulli draw of
    probability :func:`check_fraction` hashed from (seed, id), so the subsample is an
    i.i.d. random sample that does not depend on chunking."""
    with np.errstate(over="ignore"):
        h = _splitmix64(_splitmix64(np.full(len(ids), seed, np.uint64))
                        ^ np.asarray(ids, np.uint64))
    u = (h >> np.uint64(11)).astype(np.float64) * 2.0 ** -53
    return u < check_fraction(n_total)


def check_columns(rows: pd.DataFrame, metrics: dict, config: SimConfig, seed: int,
                  n_total: int, keep_guidance_period: bool, device=None) -> dict:
    """``check_status`` ("" where not in the subsample) and ``check_t_violation`` of the
    rows at dt / :data:`CHECK_FACTOR` in float64 (``metrics``: their stored results, which
    order the re-simulation calls)."""
    member = check_members(seed, rows["id"].to_numpy(), n_total)
    status = np.full(len(rows), "", dtype=object)
    t_v = np.full(len(rows), np.nan)
    idx = np.flatnonzero(member)
    if len(idx):
        m = simulate_rows(finer_rows(rows.iloc[idx], CHECK_FACTOR, keep_guidance_period),
                          finer(config, CHECK_FACTOR), seed, device, x64=True,
                          order=_stop_order({"t_violation": np.asarray(metrics["t_violation"])[idx]}))
        status[idx], t_v[idx] = status_of(m), m["t_violation"]
    return {"check_status": status, "check_t_violation": t_v}
