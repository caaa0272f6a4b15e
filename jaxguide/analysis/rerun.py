"""Re-running one engagement with its full trajectory, and the file it can be saved to.

:func:`rerun_sweep_engagement` re-simulates engagement ``id`` of a sweep from
its results row and compares the metrics with the stored ones (bitwise, or
within :data:`RERUN_RTOL` / :data:`RERUN_ATOL`); :func:`save_engagement` /
:func:`load_engagement` / :func:`rerun_saved` do the same for a single
engagement saved as ``.npz`` (the falsifier's worst cases).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from jaxguide.analysis import plots
from jaxguide.model.metrics import METRIC_NAMES
from jaxguide.model.params import EngagementParams, SimConfig, TargetSpec
from jaxguide.sim import trajectory
from jaxguide.sim.validation import InputError
from jaxguide.study import studies
from jaxguide.study.sweep import BOOL_METRICS, SS_COLUMNS, RunDir, _write_json, _x64

RERUN_RTOL = 1e-4
RERUN_ATOL = 1e-5


def _bits(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x)
    if x.dtype == bool:
        return x.astype(np.uint8)
    return x.view(np.uint32 if x.dtype == np.float32 else np.uint64)


def compare_metrics(stored: dict, rerun: dict, dtype) -> dict:
    """Per metric: bitwise equal?, abs diff, ULP diff; overall verdict."""
    per = {}
    verdict = "bitwise"
    for name in METRIC_NAMES:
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


def rerun_sweep_engagement(run_dir, eid: int, out, figures: bool = True, save_stride: int = 1) -> dict:
    """Re-simulate engagement ``eid`` of a sweep with its full trajectory.

    Rebuilds the engagement's parameters from its results row, simulates it
    with ``fold_in(key(seed), id)`` and ``save_stride`` (1 = every step),
    writes ``trajectory.parquet``, ``metrics.json`` and (``figures``) the
    three PNGs, and compares the metrics with the stored row.

    Returns:
        the ``metrics.json`` content (``comparison.equal`` is ``"bitwise"``,
        ``"tolerance"`` or ``"mismatch"``).
    """
    rd = RunDir(run_dir)
    if not rd.meta.exists():
        raise InputError(f"RUN_DIR: {str(rd.path)!r} is not a sweep directory (no meta.json)")
    meta = rd.read_meta()
    if bool(meta.get("x64")) != _x64():
        raise InputError(f"--x64: the sweep in {str(rd.path)!r} ran with x64 = {meta.get('x64')}; "
                         "rerun with the same precision" + (" (pass --x64)" if meta.get("x64") else ""))
    study = studies.load_study(rd.study)
    N = int(meta["n_engagements"])
    if not (isinstance(eid, int) and 0 <= eid < N):
        raise InputError(f"--id: {eid!r} is out of range; allowed: 0 <= id < {N}")
    if rd.results.exists():
        df = pd.read_parquet(rd.results, filters=[("id", "=", eid)])
    else:
        path = rd.chunk(eid // int(meta["chunk"]))
        if not path.exists():
            raise InputError(f"--id: engagement {eid} has not been computed yet (no {path.name})")
        df = pd.read_parquet(path)
        df = df[df["id"] == eid]
    row = df.iloc[0]
    params = studies.row_params(df.iloc[[0]])
    config = dataclasses.replace(study.config(bool(meta["random_inputs"])), save_stride=int(save_stride))
    key = jax.random.fold_in(jax.random.key(study.seed), eid)
    t0 = time.perf_counter()
    m, traj_df = trajectory.run_single(params, config, key=key, warn=False)
    wall = time.perf_counter() - t0
    dtype = np.float64 if _x64() else np.float32
    stored = {k: row[k] for k in METRIC_NAMES}
    comparison = compare_metrics(stored, m, dtype)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    traj_df.to_parquet(out / "trajectory.parquet", index=False)
    files = ["trajectory.parquet", "metrics.json"]
    if figures:
        label = f"{study.name} id {eid}"
        plots.plot_trajectory_3d(traj_df, title=label, path=out / "trajectory_3d.png")
        plots.plot_errors(traj_df, (float(row["a"]), float(row["b"])), title=label,
                          path=out / "errors.png")
        plots.plot_controls(traj_df, title=label, path=out / "controls.png")
        files += ["trajectory_3d.png", "errors.png", "controls.png"]
    inputs = {c: (row[c].item() if hasattr(row[c], "item") else row[c])
              for c in ["id", "cell", "sample", *[c for c in df.columns if c.startswith("grid.")],
                        *studies.INPUT_COLUMNS, "guidance_period_steps"]}
    doc = {
        "id": eid, "run_dir": str(rd.path), "study": study.name, "seed": study.seed,
        "status": str(row["status"]), "save_stride": int(save_stride), "wall_s": wall,
        "metrics": trajectory.jsonable(m),
        "stored": trajectory.jsonable({k: (bool(v) if k in BOOL_METRICS else float(v))
                                       for k, v in stored.items()}),
        "comparison": comparison,
        "steady_state": trajectory.jsonable({k: (row[k].item() if hasattr(row[k], "item") else row[k])
                                             for k in SS_COLUMNS}),
        "inputs": trajectory.jsonable(inputs), "files": files,
    }
    _write_json(out / "metrics.json", doc)
    return doc


def save_engagement(path, params: EngagementParams, config: SimConfig, extra: dict | None = None):
    """``path`` (.npz): every param leaf by its pytree path, the config and ``extra`` as JSON."""
    flat, _ = jax.tree_util.tree_flatten_with_path(params)
    arrs = {jax.tree_util.keystr(k): np.asarray(v) for k, v in flat}
    meta = dict(config=dataclasses.asdict(config), **(extra or {}))
    np.savez(path, __meta__=np.asarray(json.dumps(meta, default=float)), **arrs)


def load_engagement(path):
    """(params, config, extra) saved by :func:`save_engagement`."""
    z = np.load(path)
    meta = json.loads(str(z["__meta__"]))
    config = SimConfig(**meta.pop("config"))
    K = config.target_profile_points
    template = EngagementParams.make(
        target=TargetSpec.make(profile=np.zeros((K, 3))) if K else None)
    flat, treedef = jax.tree_util.tree_flatten_with_path(template)
    leaves = [jnp.asarray(z[jax.tree_util.keystr(k)], dtype=v.dtype) for k, v in flat]
    return jax.tree_util.tree_unflatten(treedef, leaves), config, meta


def rerun_saved(path, out) -> dict:
    """Re-simulate a saved engagement: metrics.json, trajectory.parquet and the three figures."""
    params, config, meta = load_engagement(path)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    m, df = trajectory.run_single(params, config, warn=False)
    df.to_parquet(out / "trajectory.parquet")
    title = f"worst case ({meta.get('method', '?')})"
    plots.plot_trajectory_3d(df, title=title, path=out / "trajectory_3d.png")
    plots.plot_errors(df, params.bounds, title=title, path=out / "errors.png")
    plots.plot_controls(df, title=title, path=out / "controls.png")
    (out / "metrics.json").write_text(json.dumps(trajectory.jsonable(m), indent=2))
    import matplotlib.pyplot as plt  # noqa: only here: figures are closed after a rerun
    plt.close("all")
    return m


# --------------------------------------------------------------------- sensitivities
