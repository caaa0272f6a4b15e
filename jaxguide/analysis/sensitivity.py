"""Global sensitivity of a study's outputs to its dispersed inputs: Sobol indices and Morris screening.

The design is the study's sampler (:mod:`jaxguide.study.designs`), so the
engagements run through the ordinary sweep engine and the run directory is
like any other; this module turns a study into its sensitivity study
(:func:`sensitivity_raw`), runs it (:func:`run_sensitivity`) and computes,
per output and input (per grid cell if the study has a grid):

* **Sobol** first-order ``S1`` (Saltelli et al. 2010, eq. (b) of their
  Table 2: ``V_i ≈ mean(f_B (f_ABi − f_A))``) and total ``ST`` (Jansen 1999:
  ``V_Ti ≈ mean((f_A − f_ABi)²) / 2``), both over ``Var(Y)`` of ``[f_A, f_B]``,
  with the output centred by its mean over the design (as SALib does, which
  the tests check on the same samples); ``*_conf`` is the half-width
  ``z_{(1+C)/2} · sd`` of ``B`` bootstrap replicates (base samples resampled).
* **Morris** ``mu_star`` = mean |EE|, ``sigma`` = sd of EE (ddof 1), ``mu`` =
  mean EE, with EE = Δy / (±Δ) in unit-cube coordinates (Morris 1991;
  Campolongo et al. 2007); ``mu_star_conf`` by bootstrap over trajectories.

Outputs (:data:`OUTPUTS`): ``failed`` (0/1, :func:`jaxguide.model.metrics.failed`),
``margin_min``, ``eps_ss``, ``effort``, and ``t_violation`` censored at
``tf`` where ε never left (−a, b) (the metric itself is NaN there, and a
variance decomposition needs a value for every engagement).  An index that
is undefined (a constant output, e.g. no failure at all; non-finite values)
is NaN and the ``note`` column says why.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from scipy.stats import norm

from jaxguide.analysis.cells import nonfinite_mask
from jaxguide.analysis.plots import save_figure
from jaxguide.analysis.sizes import check_bootstrap
from jaxguide.model.metrics import failed
from jaxguide.sim.errors import check_engagements
from jaxguide.sim.validation import InputError
from jaxguide.study.designs import DESIGNS, block_size, morris_delta
from jaxguide.study.parse import load_study
from jaxguide.study.rundir import RunDir, atomic_write_bytes, load_run
from jaxguide.study.runner import run_plan, summarize
from jaxguide.study.spec import Study
from jaxguide.study.table import expand, needs_random_inputs, unit_samples

OUTPUTS = ("failed", "margin_min", "eps_ss", "effort", "t_violation")
METHODS = {"sobol": "saltelli", "morris": "morris"}      # --method -> the study's sampler
SOBOL_COLUMNS = ("output", "input", "S1", "S1_conf", "ST", "ST_conf")
MORRIS_COLUMNS = ("output", "input", "mu_star", "sigma", "mu", "mu_star_conf")
INDICES_FILE = "indices.csv"
#: random maneuvers / disturbances are drawn in the simulation from each engagement's own key,
#: so rows of one Saltelli block (or Morris trajectory) differ in them too
RANDOM_INPUTS_NOTE = ("in-simulation random inputs (maneuvers, disturbances) differ between the "
                      "rows of a block: an unlisted input whose share inflates every ST (and EE)")
DEFAULT_BOOTSTRAP = 500
DEFAULT_CONFIDENCE = 0.95


# --------------------------------------------------------------------------- estimators


def _blocks(y: np.ndarray, d: int):
    """Saltelli layout -> ``(f_A (N,), f_AB (N, d), f_B (N,))``."""
    m = y.reshape(-1, d + 2)
    return m[:, 0], m[:, 1:d + 1], m[:, d + 1]


def _sobol_point(fa, fab, fb):
    """S1 (Saltelli 2010) and ST (Jansen) per input; fa, fb ``(..., N)``, fab ``(..., N, d)``."""
    var = np.var(np.concatenate([fa, fb], axis=-1), axis=-1)[..., None]
    var = np.where(var > 0, var, np.nan)   # a constant resample has no index (NaN, not inf)
    v1 = np.mean(fb[..., None] * (fab - fa[..., None]), axis=-2)
    vt = 0.5 * np.mean((fa[..., None] - fab) ** 2, axis=-2)
    return v1 / var, vt / var


def undefined_reason(y: np.ndarray, name: str) -> str:
    """Why no index of output ``name`` can be computed from the (finite) ``y`` ('' if it can)."""
    if not y.size:
        return f"no engagement with a finite value of {name}: no variance decomposition"
    if np.ptp(y) <= np.finfo(float).eps * max(1.0, float(np.abs(y).max())):
        return f"{name} is constant over the design ({y.flat[0]:g}): no variance to apportion"
    return ""


def complete_blocks(y: np.ndarray, m: int, name: str, what: str) -> tuple[np.ndarray, str]:
    """The blocks of ``m`` rows whose every value is finite, and a note on those dropped.

    A non-finite engagement has no value of a continuous output; its whole
    base sample (trajectory) goes, as the estimators need every row of a block.
    """
    blocks = y.reshape(-1, m)
    keep = np.isfinite(blocks).all(axis=1)
    dropped = int((~keep).sum())
    note = (f"{dropped} of {len(blocks)} {what} dropped (an engagement without a finite "
            f"{name}: its state became non-finite)") if dropped else ""
    return blocks[keep].ravel(), note


def sobol_indices(y, d: int, n_boot: int = DEFAULT_BOOTSTRAP,
                  confidence: float = DEFAULT_CONFIDENCE, rng=None, name: str = "y") -> dict:
    """First-order and total Sobol indices of ``d`` inputs from outputs in the Saltelli layout.

    Args:
        y: ``N (d + 2)`` outputs, blocks ``A, AB_1 … AB_d, B`` per base sample.
        n_boot: bootstrap replicates for the ``*_conf`` half-widths (0: NaN).
        rng: a seed or Generator for the bootstrap.

    Returns:
        ``S1, S1_conf, ST, ST_conf`` (arrays of d) and ``note`` (why NaN, else '').
    """
    y = np.asarray(y, dtype=float)
    if y.size % (d + 2):
        raise ValueError(f"y: {y.size} outputs is not a multiple of d + 2 = {d + 2}")
    nan = np.full(d, np.nan)
    y, dropped = complete_blocks(y, d + 2, name, "base samples")
    note = undefined_reason(y, name)
    if note:
        return dict(S1=nan, S1_conf=nan, ST=nan, ST_conf=nan, note="; ".join(filter(None, [note, dropped])))
    y = (y - y.mean()) / y.std()                       # centred (scale cancels), as SALib
    fa, fab, fb = _blocks(y, d)
    s1, st = _sobol_point(fa, fab, fb)
    out = dict(S1=s1, ST=st, S1_conf=nan, ST_conf=nan, note=dropped)
    if n_boot:
        r = np.random.default_rng(rng).integers(len(fa), size=(n_boot, len(fa)))
        b1, bt = _sobol_point(fa[r], fab[r], fb[r])
        z = norm.ppf(0.5 + confidence / 2)
        out.update(S1_conf=z * np.nanstd(b1, axis=0, ddof=1), ST_conf=z * np.nanstd(bt, axis=0, ddof=1))
    return out


def elementary_effects(u: np.ndarray, y: np.ndarray, delta: float) -> np.ndarray:
    """EE ``(r, d)`` of ``r`` Morris trajectories (unit design ``u``, outputs ``y``)."""
    r_d1, d = u.shape
    uu = u.reshape(-1, d + 1, d)
    yy = np.asarray(y, dtype=float).reshape(-1, d + 1)
    step = np.diff(uu, axis=1)                          # (r, d, d): one nonzero per row
    moved = np.argmax(np.abs(step), axis=2)             # which input moved at each step
    sign = np.sign(np.take_along_axis(step, moved[..., None], axis=2)[..., 0])
    ee = np.empty((uu.shape[0], d))
    rows = np.arange(uu.shape[0])[:, None]
    ee[rows, moved] = np.diff(yy, axis=1) / (sign * delta)
    return ee


def morris_indices(u, y, n_boot: int = DEFAULT_BOOTSTRAP, confidence: float = DEFAULT_CONFIDENCE,
                   rng=None, name: str = "y") -> dict:
    """Morris ``mu_star, sigma, mu, mu_star_conf`` per input, and ``note``."""
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    d = u.shape[1]
    nan = np.full(d, np.nan)
    keep = np.isfinite(y.reshape(-1, d + 1)).all(axis=1)
    y, dropped = complete_blocks(y, d + 1, name, "trajectories")
    note = undefined_reason(y, name)
    if note:
        return dict(mu_star=nan, sigma=nan, mu=nan, mu_star_conf=nan,
                    note="; ".join(filter(None, [note, dropped])))
    ee = elementary_effects(u.reshape(-1, d + 1, d)[keep].reshape(-1, d), y, morris_delta())
    out = dict(mu_star=np.abs(ee).mean(axis=0), sigma=ee.std(axis=0, ddof=1) if len(ee) > 1 else nan,
               mu=ee.mean(axis=0), mu_star_conf=nan, note=dropped)
    if n_boot:
        r = np.random.default_rng(rng).integers(len(ee), size=(n_boot, len(ee)))
        z = norm.ppf(0.5 + confidence / 2)
        out["mu_star_conf"] = z * np.abs(ee[r]).mean(axis=1).std(axis=0, ddof=1)
    return out


# --------------------------------------------------------------------------- outputs of a run


def output_values(df: pd.DataFrame, name: str, tf: float) -> np.ndarray:
    """Output ``name`` per engagement: ``failed`` as 0/1, ``t_violation`` censored at tf;
    NaN for a continuous output of a non-finite engagement (its metrics are those of its
    last finite sample, not of the engagement)."""
    if name == "failed":
        return failed(df).astype(float)
    y = df[name].to_numpy(dtype=float)
    if name == "t_violation":
        y = np.where(np.isnan(y), float(tf), y)
    return np.where(nonfinite_mask(df).to_numpy(), np.nan, y)


def input_names(study: Study) -> list[str]:
    """The inputs of a sensitivity study: its dispersions, in design-column order."""
    return [dsp.source.name for dsp in study.dispersions]


def _cell_rows(study: Study, cell: int, df: pd.DataFrame, n_boot, confidence) -> list[dict]:
    sub = df[df["cell"] == cell].sort_values("sample")
    d = len(study.dispersions)
    names = input_names(study)
    rows = []
    for j, out in enumerate(OUTPUTS):
        y = output_values(sub, out, study.tf)
        rng = np.random.SeedSequence([study.seed, cell, j])       # same numbers every time
        if study.sampler == "saltelli":
            res = sobol_indices(y, d, n_boot, confidence, rng, out)
        else:
            res = morris_indices(unit_samples(study, cell, d), y, n_boot, confidence, rng, out)
        note = res.pop("note")
        if out == "t_violation" and np.isfinite(res["ST" if "ST" in res else "mu_star"]).any():
            note = "; ".join(filter(None, [f"censored at tf = {study.tf:g} s where never violated",
                                           note]))
        for i, inp in enumerate(names):
            rows.append({"cell": cell, "output": out, "input": inp,
                         **{k: float(v[i]) for k, v in res.items()}, "note": note})
    return rows


def indices_table(study: Study, df: pd.DataFrame, n_boot: int = DEFAULT_BOOTSTRAP,
                  confidence: float = DEFAULT_CONFIDENCE) -> pd.DataFrame:
    """The indices of a finished sensitivity run: one row per (cell, output, input).

    Columns: :data:`SOBOL_COLUMNS` or :data:`MORRIS_COLUMNS`, then ``note``;
    with a grid, ``cell`` and the ``grid.*`` columns first.
    """
    if study.sampler not in DESIGNS:
        raise InputError(f"sampler: {study.sampler!r} is not a sensitivity design; allowed: "
                         f"{', '.join(DESIGNS)} (jaxguide sensitivity sets it)")
    rows = [r for c in range(study.n_cells) for r in _cell_rows(study, c, df, n_boot, confidence)]
    cols = list(SOBOL_COLUMNS if study.sampler == "saltelli" else MORRIS_COLUMNS) + ["note"]
    table = pd.DataFrame(rows)
    if needs_random_inputs(df):
        table["note"] = [("; ".join(filter(None, [RANDOM_INPUTS_NOTE, n]))) for n in table["note"]]
    if not study.axes:
        return table[cols]
    first = df.groupby("cell")[[f"grid.{n}" for n in study.grid_names]].first()
    return table.join(first, on="cell")[["cell", *first.columns, *cols]]


# --------------------------------------------------------------------------- the study and the run


def _grid_as_dispersions(raw: dict, study: Study) -> None:
    """Grid axes become uniform dispersions over their [min, max] (``--grid-inputs``)."""
    raw.pop("grid", None)
    disp = raw.setdefault("dispersion", {})
    for ax in study.axes:
        lo, hi = float(ax.values.min()), float(ax.values.max())
        if lo == hi:
            raise InputError(f"{ax.source.key}: one value, nothing to vary; allowed: an axis with "
                             "two or more values for --grid-inputs")
        disp[ax.source.name] = {"dist": "uniform", "low": lo, "high": hi}


def sensitivity_raw(study: Study, method: str, samples: int | None = None,
                    grid_inputs: bool = False) -> dict:
    """The study dict of a sensitivity study: sampler and ``samples`` for ``method``.

    Args:
        method: ``sobol`` (Saltelli design) or ``morris``.
        samples: base samples N (sobol) or trajectories r (morris); default: the
            study's (divided by the block size when it already is such a design).
        grid_inputs: treat the grid axes as uniform inputs over their range.
    """
    if method not in METHODS:
        raise InputError(f"--method: unknown {method!r}; allowed: {', '.join(METHODS)}")
    raw = copy.deepcopy(study.raw)
    if grid_inputs and study.axes:
        _grid_as_dispersions(raw, study)
    d = len(study.dispersions) + (len(study.axes) if grid_inputs else 0)
    if d == 0:
        raise InputError("dispersion: the study disperses no input; allowed: at least one "
                         "[dispersion] / [target] / [disturbance] distribution (or --grid-inputs)")
    sampler = METHODS[method]
    if samples is None:
        samples = study.samples // block_size(study.sampler, len(study.dispersions)) \
            if study.sampler in DESIGNS else study.samples
    if samples < 2:
        raise InputError(f"--samples: {samples} is out of range; allowed: >= 2")
    cells = 1 if grid_inputs else study.n_cells
    check_engagements("--samples", cells * int(samples) * block_size(sampler, d),
                      f"{cells} cells x {samples} x {block_size(sampler, d)} (the design's block)")
    raw.update(sampler=sampler, samples=int(samples) * block_size(sampler, d))
    raw.pop("replicates", None)
    return raw


def run_sensitivity(study_path, out, method: str = "sobol", samples: int | None = None,
                    grid_inputs: bool = False, n_boot: int = DEFAULT_BOOTSTRAP,
                    confidence: float = DEFAULT_CONFIDENCE, **run_kw) -> pd.DataFrame:
    """Run the sensitivity study of a study file into run directory ``out``; write the indices.

    ``run_kw`` go to :func:`jaxguide.study.runner.run_plan` (``chunk``,
    ``resume``, ``progress``, ``devices``, ``scheduler``).  Writes
    ``out/indices.csv`` and one bar chart per output (``out/indices_OUTPUT.png``); the
    table's ``attrs["summary"]`` is :func:`jaxguide.study.runner.summarize` of the runs.
    """
    base = load_study(study_path)
    raw = sensitivity_raw(base, method, samples, grid_inputs)
    raw.setdefault("name", base.name)
    study = load_study(raw)
    check_bootstrap("--bootstrap", n_boot, study.samples)     # before anything is computed
    df = run_plan(expand(study), out=out, **run_kw)
    table = indices_table(study, df, n_boot, confidence)
    rd = RunDir(out)
    rd.lock()       # run_plan has let go of it: hold it again while the indices are written
    try:
        write_indices(out, table)
    finally:
        rd.unlock()
    table.attrs["summary"] = summarize(df)    # the sweep's closing numbers (failure counts)
    return table


def write_indices(out, table: pd.DataFrame) -> list[Path]:
    """``indices.csv`` and one bar chart per output (:func:`bar_chart`)."""
    out = Path(out)
    text = table.to_csv(index=False, float_format="%.6g", na_rep="NaN")
    atomic_write_bytes(out / INDICES_FILE, text.encode())
    paths = [out / INDICES_FILE]
    for name, sub in table.groupby("output", sort=False):
        fig = bar_chart(sub, str(name))
        paths.append(out / f"indices_{name}.png")
        save_figure(fig, paths[-1])
    return paths


def bar_chart(sub: pd.DataFrame, output: str) -> Figure:
    """S1 and ST (or mu_star and sigma) per input of one output, with the bootstrap half-widths.

    With a grid, the first cell's indices (the report tabulates the others).
    """
    if "cell" in sub:
        sub = sub[sub["cell"] == sub["cell"].min()]
    sobol = "S1" in sub
    keys = (("S1", "S1_conf"), ("ST", "ST_conf")) if sobol else (("mu_star", "mu_star_conf"),
                                                                  ("sigma", None))
    fig = Figure(figsize=(6.4, 0.9 + 0.35 * len(sub)), layout="constrained")
    ax = fig.add_subplot()
    y = np.arange(len(sub))
    for k, (col, conf) in enumerate(keys):
        err = sub[conf].to_numpy(dtype=float) if conf else None
        ax.barh(y + (k - 0.5) * 0.4, sub[col].to_numpy(dtype=float), height=0.4, xerr=err,
                label=col, capsize=2)
    ax.set_yticks(y, sub["input"].tolist())
    ax.invert_yaxis()
    ax.axvline(0.0, color="0.3", lw=0.6)
    note = sub["note"].iloc[0] if len(sub) else ""
    ax.set_title(f"{output}" + (f"\n{note}" if note else ""), fontsize=9)
    ax.set_xlabel("Sobol index" if sobol else "elementary effect (per unit of input range)")
    ax.legend(fontsize=8)
    return fig


def is_sensitivity_run(run_dir) -> bool:
    """Whether a run directory holds a sensitivity study (its sampler is a design)."""
    try:
        return RunDir(run_dir).read_study().get("sampler") in DESIGNS
    except InputError:
        return False


def read_indices(path) -> pd.DataFrame:
    """``indices.csv`` as :func:`write_indices` wrote it; a damaged, half-written or foreign
    file is an InputError naming it."""
    path = Path(path)
    redo = f"re-run 'jaxguide sensitivity' with --resume on {str(path.parent)!r} to rewrite it"
    try:
        data = path.read_bytes()
        if not data.endswith(b"\n"):       # to_csv ends every row with one
            raise ValueError("truncated: its last row is incomplete" if data else "empty")
        table = pd.read_csv(path, keep_default_na=False, na_values=["NaN"])
    except (OSError, ValueError) as exc:      # pandas' EmptyDataError, ParserError too
        raise InputError(f"RUN_DIR: {path} is damaged ({exc}); {redo}") from None
    cols = SOBOL_COLUMNS if "ST" in table else MORRIS_COLUMNS
    missing = [c for c in (*cols, "note") if c not in table.columns]
    bad = [c for c in cols[2:] if c in table and not pd.api.types.is_numeric_dtype(table[c])]
    if missing or bad or not set(table["output"]) <= set(OUTPUTS):
        what = (f"no column {missing[0]!r}" if missing else f"column {bad[0]!r} is not numeric"
                if bad else "an unknown output")
        raise InputError(f"RUN_DIR: {path} is damaged ({what}); {redo}")
    return table


def load_indices(run_dir, n_boot: int = DEFAULT_BOOTSTRAP) -> pd.DataFrame:
    """The indices of a finished sensitivity run (recomputed from its results: same numbers)."""
    run = load_run(run_dir)
    study = load_study(RunDir(run_dir).study)
    return indices_table(study, run.df, n_boot)
