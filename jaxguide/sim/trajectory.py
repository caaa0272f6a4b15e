"""One engagement end to end: validate, simulate, and tabulate the trajectory.

:func:`to_frame` turns the trajectory dict of :func:`jaxguide.sim.simulate.simulate`
into a :class:`pandas.DataFrame`, one row per recorded sample, with the
paper's relative variables recovered from the inertial state
(:func:`jaxguide.model.frames.relative_state`).  :func:`run_single` runs one
engagement and returns its metrics as plain Python values next to the table.

Columns (SI units; angles in rad):

* ``t`` time, s; ``eps = r - r_d``, ``r``, ``r_dot``; ``V_P``, ``v_err = V_P - V_d``,
  ``V_T``;
* ``theta, psi`` LOS angles; ``gamma_P, chi_P`` the pursuer's LOS-relative
  flight-path angles;
* ``x_P, y_P, z_P, x_T, y_T, z_T`` inertial positions, m;
* ``a_r, a_gamma, a_chi`` the guidance command, m/s²; ``U`` the effective
  lateral input of eq. (ctrl), ``z`` the sliding variable ṙ − α (m/s), ``J``
  the allocation cost and ``D`` its (unguarded) denominator.

Timing convention of the command columns: the row at time t > 0 holds the
command that was flown over the last integration step ending at t (the row
at t = 0 holds the first command).  With a zero-order-hold guidance period it
is the held value.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from jaxguide.model import frames
from jaxguide.model.metrics import METRIC_NAMES
from jaxguide.model.params import EngagementParams, SimConfig
from jaxguide.sim import simulate as integrate
from jaxguide.sim import validation

COLUMNS = ("t", "eps", "r", "r_dot", "V_P", "v_err", "V_T", "theta", "psi", "gamma_P", "chi_P",
           "x_P", "y_P", "z_P", "x_T", "y_T", "z_T", "a_r", "a_gamma", "a_chi", "U", "z", "J", "D")

BOOL_METRICS = ("violated", "nonfinite")

MAX_ROWS = 20_000


def default_stride(config: SimConfig, sample_dt: float = 0.01, max_rows: int = MAX_ROWS) -> int:
    """A trajectory stride recording about every ``sample_dt`` s and at most ~``max_rows`` rows."""
    by_dt = max(1, int(round(sample_dt / config.dt)))
    by_rows = max(1, math.ceil(int(config.n_steps) / max_rows))
    return max(by_dt, by_rows)


def _scalar(x) -> float:
    return float(np.asarray(x).reshape(()))


#: The relative state of every sample of a trajectory, compiled once per trajectory length
#: (dispatched op by op it cost 0.3 s per engagement, most of a report's re-simulation time).
_relative_states = jax.jit(jax.vmap(frames.relative_state))


def to_frame(traj: dict, params: EngagementParams, config: SimConfig | None = None) -> pd.DataFrame:
    """The trajectory of one engagement as a table (columns :data:`COLUMNS`).

    Args:
        traj: the trajectory dict returned by ``integrate.simulate`` (leading
            time axis; no batch axis).
        params: the engagement's parameters (for r_d and V_d).
        config: the static configuration (unused for now; kept so callers
            need not change if columns come to depend on it).
    """
    del config
    arr = {k: np.asarray(v) for k, v in traj.items()}
    if arr["t"].ndim != 1:
        raise ValueError(f"traj: expected one engagement (t of shape (n,)), got t of shape "
                         f"{arr['t'].shape}; index the batch first")
    r_d = _scalar(params.bounds.r_d)
    V_d = _scalar(params.bounds.V_d)
    rel = _relative_states(*(jnp.asarray(arr[k]) for k in ("p_P", "v_P", "p_T", "v_T")))
    rel = {k: np.asarray(v) for k, v in rel._asdict().items()}
    p_P, p_T = arr["p_P"], arr["p_T"]
    data = {
        "t": arr["t"],
        "eps": rel["r"] - r_d,
        "r": rel["r"],
        "r_dot": rel["r_dot"],
        "V_P": rel["V_P"],
        "v_err": rel["V_P"] - V_d,
        "V_T": rel["V_T"],
        "theta": rel["theta"],
        "psi": rel["psi"],
        "gamma_P": rel["gamma_P"],
        "chi_P": rel["chi_P"],
        "x_P": p_P[:, 0], "y_P": p_P[:, 1], "z_P": p_P[:, 2],
        "x_T": p_T[:, 0], "y_T": p_T[:, 1], "z_T": p_T[:, 2],
        "a_r": arr["a_r"], "a_gamma": arr["a_gamma"], "a_chi": arr["a_chi"],
        "U": arr["U"], "z": arr["z"], "J": arr["J"], "D": arr["D"],
    }
    return pd.DataFrame({k: data[k] for k in COLUMNS})


def metrics_to_python(metrics: dict) -> dict:
    """Metric arrays → Python floats (bools for ``violated``, ``nonfinite``), in METRIC_NAMES order."""
    out = {}
    for name in METRIC_NAMES:
        v = np.asarray(metrics[name]).reshape(())
        out[name] = bool(v) if name in BOOL_METRICS else float(v)
    return out


def jsonable(d: dict) -> dict:
    """A copy with non-finite floats replaced by ``None`` (JSON ``null``) and numpy scalars unboxed."""
    out = {}
    for k, v in d.items():
        if isinstance(v, np.generic):
            v = v.item()
        if isinstance(v, float) and not math.isfinite(v):
            v = None
        out[k] = v
    return out


def run_single(params: EngagementParams, config: SimConfig, key=None, warn: bool = True):
    """Validate, simulate one engagement (``integrate.simulate_jit``) and tabulate it.

    A ``config`` without ``save_stride`` gets :func:`default_stride`.  The metrics come
    from the metrics-only program a sweep runs (bit for bit a sweep row's); the
    trajectory from the recording program, whose loop nest differs: at the native
    instruction set its last bits can differ, which a chattering engagement amplifies
    (the trajectory is then a close, not an exact, picture of the stored row).

    Returns:
        ``(metrics, df)``: the metrics as Python values (names of
        ``metrics.METRIC_NAMES``; NaN where undefined, e.g. ``t_violation``
        without a violation) and the trajectory DataFrame.

    Raises:
        validation.InputError: invalid parameters or configuration.
    """
    if config.save_stride is None:
        config = dataclasses.replace(config, save_stride=default_stride(config))
    validation.validate(params, config, warn=warn)
    if key is None:
        key = jax.random.PRNGKey(0)
    m, _ = jax.block_until_ready(integrate.simulate_jit(key, params,
                                                        dataclasses.replace(config, save_stride=None)))
    _, traj = jax.block_until_ready(integrate.simulate_jit(key, params, config))
    return metrics_to_python(m), to_frame(traj, params, config)
