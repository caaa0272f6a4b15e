"""One engagement's directory of files, and re-running one engagement into it.

write_engagement_dir is the one writer of an engagement directory
(metrics.json, trajectory.parquet and the three figures trajectory_3d.png,
errors.png, controls.png), used by jaxguide simulate and reproduce
(jaxguide.analysis.reproduce), by rerun_sweep_engagement and by rerun_saved.

rerun_sweep_engagement re-simulates engagement id of a sweep from its results
row and compares the metrics with the stored ones (bitwise, or within
RERUN_RTOL / RERUN_ATOL); save_engagement, load_engagement and rerun_saved do
the same for a single engagement saved as .npz (the falsifier's worst cases).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
import zipfile
from pathlib import Path

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from jaxguide.analysis import plots
from jaxguide.model.metrics import METRIC_NAMES
from jaxguide.model.params import EngagementParams, SimConfig, TargetSpec
from jaxguide.sim import trajectory
from jaxguide.sim.draws import engagement_keys
from jaxguide.sim.trajectory import BOOL_METRICS
from jaxguide.sim.validation import InputError
from jaxguide.study import refine
from jaxguide.study.chunks import SS_COLUMNS
from jaxguide.study.parse import load_study
from jaxguide.study.rundir import RunDir, write_json, x64_enabled
from jaxguide.study.schema import INPUT_COLUMNS
from jaxguide.study.table import row_params

RERUN_RTOL = 1e-4
RERUN_ATOL = 1e-5

FIGURES = ("trajectory_3d.png", "errors.png", "controls.png")
ENGAGEMENT_FILES = ("trajectory.parquet", "metrics.json", *FIGURES)


# --------------------------------------------------------------------- the directory

def engagement_files(figures: bool = True, fig_format: str = "png") -> list[str]:
    """The names write_engagement_dir writes, in the order it writes them."""
    figs = [f.replace(".png", f".{fig_format}") for f in FIGURES] if figures else []
    return [*ENGAGEMENT_FILES[:2], *figs]


def write_engagement_dir(out, traj_df: pd.DataFrame, bounds, title: str, record: dict,
                         figures: bool = True, fig_format: str = "png") -> list[str]:
    """Write one engagement's files into out (created).

    Args:
        out: the directory.
        traj_df: the trajectory table (jaxguide.sim.trajectory.to_frame),
            written as trajectory.parquet without its index.
        bounds: (a, b) or a Bounds, for the dashed lines of errors.png.
        title: the figures' title.
        record: the metrics.json content, written as indented strict JSON
            (jaxguide.sim.jsonio: non-finite floats as null).
        figures: also write trajectory_3d.png, errors.png, controls.png.
        fig_format: their format, png (150 dpi), svg or pdf (the suffix follows).

    Returns:
        the names of the files written (engagement_files).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    traj_df.to_parquet(out / "trajectory.parquet", index=False)
    write_json(out / "metrics.json", record)
    if figures:
        plots.plot_trajectory_3d(traj_df, title=title, path=out / f"trajectory_3d.{fig_format}")
        plots.plot_errors(traj_df, bounds, title=title, path=out / f"errors.{fig_format}")
        plots.plot_controls(traj_df, title=title, path=out / f"controls.{fig_format}")
    return engagement_files(figures, fig_format)


# --------------------------------------------------------------------- comparing and re-running

def _bits(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x)
    if x.dtype == bool:
        return x.astype(np.uint8)
    return x.view(np.uint32 if x.dtype == np.float32 else np.uint64)


def compare_metrics(stored: dict, rerun: dict, dtype) -> dict:
    """Per metric: bitwise equal?, abs diff, ULP diff; overall verdict."""
    per = {}
    verdict = "bitwise"
    for name in (n for n in METRIC_NAMES if n in stored):   # a run written before a metric existed
        if name in BOOL_METRICS:
            a, b = bool(stored[name]), bool(rerun[name])
            per[name] = {"bitwise": a == b}
            if a != b:
                verdict = "mismatch"
            continue
        a = np.asarray(stored[name], dtype=dtype)
        b = np.asarray(rerun[name], dtype=dtype)
        same = bool(_bits(a) == _bits(b)) or bool(np.isnan(a) and np.isnan(b))
        diff = float(abs(float(a) - float(b))) if np.isfinite(a) and np.isfinite(b) else (
            0.0 if same else math.inf)
        ulp = 0 if same else (int(abs(int(_bits(a).astype(np.int64)) - int(_bits(b).astype(np.int64))))
                              if np.isfinite(a) and np.isfinite(b) else None)
        per[name] = {"bitwise": same, "abs_diff": diff, "ulp_diff": ulp}
        if not same:
            if np.isfinite(diff) and diff <= RERUN_ATOL + RERUN_RTOL * abs(float(a)):
                verdict = "tolerance" if verdict == "bitwise" else verdict
            else:
                verdict = "mismatch"
    return {"equal": verdict, "rtol": RERUN_RTOL, "atol": RERUN_ATOL, "metrics": per}


def _sweep_row(rd: RunDir, meta: dict, eid: int) -> pd.DataFrame:
    """The one-row results table of engagement eid (from results.parquet, else its chunk)."""
    N = int(meta["n_engagements"])
    if not (isinstance(eid, int) and 0 <= eid < N):
        raise InputError(f"--id: {eid!r} is out of range; allowed: 0 <= id < {N}")
    if rd.results.exists():
        df = rd.read_results()
        rd.check_results(meta)
    else:
        chunk = int(meta["chunk"])
        j = eid // chunk
        problem = rd.chunk_problem(j, j * chunk, min(N, (j + 1) * chunk))
        if problem == "missing":
            raise InputError(f"--id: engagement {eid} has not been computed yet "
                             f"(no {rd.chunk(j).name})")
        if problem is not None:
            raise InputError(f"RUN_DIR: chunk {j} is damaged: {problem} (resume the sweep "
                             "to recompute it)")
        df = pd.read_parquet(rd.chunk(j))
    df = df[df["id"] == eid]
    if len(df) != 1:
        raise InputError(f"RUN_DIR: {rd.results} is damaged: {len(df)} rows with id {eid}")
    return df


def _item(v):
    return v.item() if hasattr(v, "item") else v


def rerun_sweep_engagement(run_dir, eid: int, out, figures: bool = True, save_stride: int = 1,
                           fig_format: str = "png") -> dict:
    """Re-simulate engagement eid of a sweep with its full trajectory.

    Rebuilds the engagement's parameters from its results row, simulates it
    with its key (jaxguide.sim.draws.engagement_keys) and save_stride (1 =
    every step), writes trajectory.parquet, metrics.json and (figures) the
    three PNGs (write_engagement_dir), and compares the metrics with the
    stored row.

    Returns:
        the metrics.json content (comparison.equal is "bitwise", "tolerance"
        or "mismatch").
    """
    rd = RunDir(run_dir)
    if not rd.meta.exists():
        raise InputError(f"RUN_DIR: {str(rd.path)!r} is not a sweep directory (no meta.json)")
    meta = rd.read_meta("RUN_DIR")
    if "random_inputs" not in meta:
        raise InputError(f"RUN_DIR: {rd.meta} is damaged or the sweep never started: "
                         "no key 'random_inputs'")
    if bool(meta.get("x64")) != x64_enabled():
        raise InputError(f"--x64: the sweep in {str(rd.path)!r} ran with x64 = {meta.get('x64')}; "
                         "rerun with the same precision" + (" (pass --x64)" if meta.get("x64") else ""))
    study = load_study(rd.study)
    df = _sweep_row(rd, meta, eid)
    row = df.iloc[0]
    # a refined verdict is re-run at the step that decided it (jaxguide.study.refine), its
    # trajectory recorded on the study's time grid
    factor = int(round(study.dt / float(row["resolved_dt"]))) if "resolved_dt" in row else 1
    params = row_params(refine.finer_rows(df.iloc[[0]], factor, study.sets_guidance_period))
    config = refine.finer(study.config(bool(meta["random_inputs"])), factor)
    config = dataclasses.replace(config, save_stride=int(save_stride) * factor)
    key = engagement_keys(study.seed, [eid])[0]
    t0 = time.perf_counter()
    m, traj_df = trajectory.run_single(params, config, key=key, warn=False)
    wall = time.perf_counter() - t0
    stored = {k: row[k] for k in METRIC_NAMES if k in row}
    comparison = compare_metrics(stored, m, np.float64 if x64_enabled() else np.float32)
    inputs = {c: _item(row[c])
              for c in ["id", "cell", "sample", *[c for c in df.columns if c.startswith("grid.")],
                        *INPUT_COLUMNS, "guidance_period_steps"]}
    doc = {
        "id": eid, "run_dir": str(rd.path), "study": study.name, "seed": study.seed,
        "status": str(row["status"]), "save_stride": int(save_stride), "wall_s": wall,
        "dt": config.dt, "verdict_source": str(row.get("verdict_source", "step")),
        "metrics": trajectory.jsonable(m),
        "stored": trajectory.jsonable({k: (bool(v) if k in BOOL_METRICS else float(v))
                                       for k, v in stored.items()}),
        "comparison": comparison,
        "steady_state": trajectory.jsonable({k: _item(row[k]) for k in SS_COLUMNS}),
        "inputs": trajectory.jsonable(inputs), "files": engagement_files(figures, fig_format),
    }
    write_engagement_dir(out, traj_df, (float(row["a"]), float(row["b"])), f"{study.name} id {eid}",
                         doc, figures=figures, fig_format=fig_format)
    return doc


def save_engagement(path, params: EngagementParams, config: SimConfig, extra: dict | None = None):
    """Save to path (.npz): every param leaf by its pytree path, the config and extra as JSON."""
    flat, _ = jax.tree_util.tree_flatten_with_path(params)
    arrs = {jax.tree_util.keystr(k): np.asarray(v) for k, v in flat}
    meta = dict(config=dataclasses.asdict(config), **(extra or {}))
    np.savez(path, __meta__=np.asarray(json.dumps(meta, default=float)), **arrs)


def load_engagement(path):
    """(params, config, extra) saved by save_engagement.

    Raises:
        InputError: naming the file, if it is not such a file (unreadable, not
            an .npz, a missing leaf or a damaged config).
    """
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["__meta__"]))
            config = SimConfig(**meta.pop("config"))
            K = config.target_profile_points
            template = EngagementParams.make(
                target=TargetSpec.make(profile=np.zeros((K, 3))) if K else None)
            flat, treedef = jax.tree_util.tree_flatten_with_path(template)
            leaves = [jnp.asarray(z[jax.tree_util.keystr(k)], dtype=v.dtype) for k, v in flat]
    except (OSError, ValueError, KeyError, TypeError, AttributeError, zipfile.BadZipFile) as exc:
        raise InputError(f"--rerun: {str(path)!r} is not an engagement saved by jaxguide "
                         f"falsify ({type(exc).__name__}: {exc}); allowed: a worst_*.npz") from None
    return jax.tree_util.tree_unflatten(treedef, leaves), config, meta


def rerun_saved(path, out) -> dict:
    """Re-simulate a saved engagement into out: metrics.json, trajectory.parquet, three figures."""
    params, config, meta = load_engagement(path)
    m, df = trajectory.run_single(params, config, warn=False)
    write_engagement_dir(out, df, params.bounds, f"worst case ({meta.get('method', '?')})", m)
    plt.close("all")   # as before a rerun ends: no pyplot figure left open (plots itself uses none)
    return m
