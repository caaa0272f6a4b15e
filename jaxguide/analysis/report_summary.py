"""Compute the safety report of a sweep run: every number it prints, without rendering
(:mod:`jaxguide.analysis.report_render` renders it).  A section that cannot be computed
(re-simulation of a run from an older schema, XLA failing:
:data:`jaxguide.analysis.resimulate.RESIMULATION_ERRORS`) is :class:`Failed`, saying why; the
rest of the report is still computed.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable

import jax
import numpy as np
import pandas as pd

from jaxguide.analysis import resimulate as rs
from jaxguide.analysis import report_requirements, report_sensitivity, stats, tuning
from jaxguide.analysis.cells import (FAILURE_NOTE, IID, OBJECTIVES, Design, aggregate,
                                     attach_axes, cell_table, interval, nonfinite_mask,
                                     ranked_recommendation, recommend, status_counts,
                                     worst_engagements)
from jaxguide.analysis.steady_state import ss_verdict, window_start
from jaxguide.model.metrics import SETTLE_BAND
from jaxguide.study.rundir import Run
from jaxguide.study.runner import verdict_summary
from jaxguide.study.table import params_from_table

SENS_TF_MAX = 20.0      # s: the sensitivities use min(tf, this) of flight
CERTIFY_TARGETS = (1e-2, 1e-3, 1e-4)
WORST_COLUMNS = ("id", "cell", "status", "margin_min", "eps_min", "eps_max", "t_violation",
                 "eps_ss", "effort")
RECOMMEND_COLUMNS = ("recommended", "cell", "n", "k", "upper", "margin_worst", "effort_median",
                     "t_conv_settled", "t_conv_median", "t_conv_p90")
HOLDOUT_COLUMNS = ("n", "k", "n_nonfinite", "method", "p_hat", "ci_lo", "ci_hi", "upper",
                   "margin_worst")


def with_axes(df: pd.DataFrame, columns, axes) -> pd.DataFrame:
    """The ``columns`` of ``df`` (those it has), with the grid ``axes`` right after ``cell``."""
    at = columns.index("cell") + 1
    return df[[c for c in (*columns[:at], *axes, *columns[at:]) if c in df]]


@dataclasses.dataclass(frozen=True)
class Failed:
    """A section that could not be computed; ``error``: ``Type: first line of the message``."""

    error: str

    def as_dict(self) -> dict:
        return dict(error=self.error)


def _guarded(what: str, say, fn, *args):
    """``fn(*args)``, or :class:`Failed` when re-simulating fails (the report goes on)."""
    try:
        return fn(*args)
    except rs.RESIMULATION_ERRORS as exc:
        msg = str(exc).strip().splitlines()
        failed = Failed(f"{type(exc).__name__}: {msg[0][:200] if msg else ''}")
        say(f"report: warning: {what} failed ({failed.error})")
        return failed


@dataclasses.dataclass(frozen=True)
class ReportOptions:
    """What the report computes: the keyword arguments of :func:`compute_summary` and
    :func:`jaxguide.analysis.report.build_report`."""

    worst: int = 5              # worst engagements to tabulate and re-simulate
    holdout: int = 0            # fresh samples per recommended cell (0 = none)
    confidence: float = stats.DEFAULT_CONFIDENCE    # level of all intervals
    target_p: float = 1e-3      # violation probability to certify with zero failures
    conv_samples: int = 8       # engagements per cell re-simulated for the convergence time
    #                             when not streamed (0: left out of the recommendation)
    conv_tol: float = SETTLE_BAND   # settling band, fraction of min(a, b)
    holdout_cells: int = 3      # how many of the ranked Pareto cells the hold-out re-runs
    holdout_seed: int | None = None     # seed of the hold-out (None: the run's seed + 1)
    rerun: bool = True          # re-simulate at all (False: no trajectories, no t_conv)
    sensitivities: bool = True  # gain sensitivities (forward mode, finite differences) of one
    #   engagement of the top recommended cell over min(tf, 20 s); if they fail, a note


# ====================================================================== sections

@dataclasses.dataclass
class WorstGroup:
    title: str
    rows: pd.DataFrame          # the engagements (rows of the results table)
    table: pd.DataFrame         # the columns shown (and the re-simulated margin)
    records: list[dict]         # their summary.json entries
    n_differ: int               # re-simulations off the stored margin_min by > 0.1 %


@dataclasses.dataclass
class Worst:
    groups: list[WorstGroup]
    resimulated: bool           # metrics and trajectories below are present
    rerun_error: str | None     # why the re-simulation failed
    trajectories: dict          # results index -> trajectory table


@dataclasses.dataclass
class Recommendation:
    mask: np.ndarray            # Pareto mask over the cell table's rows
    used: list[str]             # the objectives present
    ranked: pd.DataFrame        # the Pareto cells, ranked, with a 'recommended' column
    rule: str
    table: pd.DataFrame         # the columns shown

    @property
    def recommended_cells(self) -> list:
        return self.ranked.loc[self.ranked["recommended"], "cell"].tolist()

    def as_dict(self) -> dict:
        return dict(objectives={c: OBJECTIVES[c] for c in self.used},
                    pareto_cells=self.ranked["cell"].tolist(),
                    recommended_cells=self.recommended_cells,
                    rule=self.rule, table=self.table, selection_note="chosen on the same samples")


@dataclasses.dataclass
class Sensitivities:
    id: int
    cell: int | None
    recommended_cell: bool
    tf: float
    dt: float
    phi: float
    temperature: float
    chattering_note: bool       # phi = 0: the derivative is that of the chattering sequence
    notes: list[str]
    table: pd.DataFrame         # one row per parameter: derivatives and the FD check
    long: pd.DataFrame          # tuning.gain_sensitivities' table
    wall_s: float
    ss_fraction: float          # these two only for the report's text, not in summary.json
    axis_values: dict           # grid-axis column -> value of the engagement

    def as_dict(self) -> dict:
        return {k: v for k, v in vars(self).items() if k not in ("ss_fraction", "axis_values")}


@dataclasses.dataclass
class Holdout:
    seed: int
    samples: int
    table: pd.DataFrame

    def as_dict(self) -> dict:
        return dict(vars(self))


@dataclasses.dataclass
class ReportSummary:
    """Every number of the report (and the tables and trajectories its figures show)."""

    run: Run
    options: ReportOptions
    df: pd.DataFrame            # the results, with t_conv where known (streamed or re-simulated)
    conv_note: str
    cells: pd.DataFrame         # cell_table with the grid axes
    overall: dict
    certification: dict
    zero_failure_upper: float | None   # 1 − β^(1/n) when there is no failure
    certify_table: pd.DataFrame
    figure_axes: list[str]
    figure_cells: pd.DataFrame
    pool_note: str
    ss: dict
    window: float | None
    worst: Worst
    recommendation: Recommendation
    sensitivity_indices: pd.DataFrame | None    # of a sensitivity study (report_sensitivity)
    provenance: pd.DataFrame                    # meta.json as (field, value) rows
    study_text: str                             # the study file ('' without a study)
    sensitivities: Sensitivities | Failed | None = None     # None: not asked
    holdout: Holdout | Failed | None = None                 # None: not asked
    verdicts: dict = dataclasses.field(default_factory=dict)  # runner.verdict_summary
    requirements: pd.DataFrame | None = None    # report_requirements.table (None: none stated)

    def as_dict(self) -> dict:
        """``summary.json`` (DataFrames where it holds tables; timing added by the caller)."""
        return dict(study=self.run.name, run_dir=str(self.run.dir), grid_axes=self.run.axes,
                    confidence=self.options.confidence, failure_definition=FAILURE_NOTE,
                    convergence_time_definition=self.conv_note, overall=self.overall,
                    certification=self.certification, cells=self.cells,
                    sensitivities=None if self.sensitivities is None else self.sensitivities.as_dict(),
                    ss_bound=self.ss,
                    worst=dict(groups=[dict(title=g.title, engagements=g.records)
                                       for g in self.worst.groups]),
                    recommendation=self.recommendation.as_dict(),
                    holdout=None if self.holdout is None else self.holdout.as_dict(),
                    verdicts=self.verdicts, requirements=self.requirements)


# ====================================================================== convergence time

def with_convergence(run: Run, df: pd.DataFrame, o: ReportOptions, say) -> tuple[pd.DataFrame, str]:
    """``df`` with a ``t_conv`` column (NaN where not computed), and the definition the report
    prints.

    At the streamed band (``conv_tol`` = :data:`jaxguide.model.metrics.SETTLE_BAND`) every
    engagement's ``t_settle`` is the convergence time, at the step's resolution: nothing is
    re-simulated.  Otherwise (another band, or a run directory written before ``t_settle``
    existed) ``conv_samples`` engagements per cell are re-simulated with their trajectories.
    """
    definition = (f"the first time after which |ε| ≤ {o.conv_tol:g}·min(a, b) until the end of "
                  "the run (∞ if it never settles, e.g. a non-finite run); a cell is rated by "
                  "the 90th percentile over")
    if o.conv_tol == SETTLE_BAND and "t_settle" in df:
        return (df.assign(t_conv=pd.to_numeric(df["t_settle"], errors="coerce")),
                f"for every engagement (the streamed metric t_settle), {definition} its engagements")
    if not o.rerun:
        return df, "not computed (needs re-simulation, and re-simulation is off)"
    say(f"report: convergence time from {o.conv_samples} re-simulated engagement(s) per cell")
    picks = (df.groupby("cell", group_keys=False).head(o.conv_samples)
             if "cell" in df else df.head(o.conv_samples))
    tconv = _guarded("convergence time: re-simulation", say, rs.convergence_times, run, picks,
                     o.conv_tol)
    if isinstance(tconv, Failed):
        return df, f"not computed: re-simulation failed ({tconv.error})"
    df = df.assign(t_conv=np.nan)
    df.loc[tconv.index, "t_conv"] = tconv
    return df, (f"for {o.conv_samples} re-simulated engagement(s) per cell (its first samples), "
                f"{definition} its re-simulated engagements")


# ====================================================================== study, overall, figures

def provenance_rows(run: Run) -> pd.DataFrame:
    """``meta.json`` flattened to (field, value) rows (the invocations counted, the last shown)."""
    def flat(d, prefix=""):
        for k, v in d.items():
            if isinstance(v, dict):
                yield from flat(v, f"{prefix}{k}.")
            else:
                yield f"{prefix}{k}", v

    meta = dict(run.meta)
    inv = meta.pop("invocations", None)
    if isinstance(inv, list) and inv:
        meta["invocations"] = len(inv)
        if isinstance(inv[-1], dict):
            meta["last_invocation"] = inv[-1]
    items = dict(flat(meta))
    items.setdefault("engagements (results rows)", len(run.df))
    short = lambda v: ((", ".join(map(str, v)) if len(v) <= 12 else f"{len(v)} items")  # noqa: E731
                       if isinstance(v, (list, tuple)) else v)
    return pd.DataFrame([dict(field=k, value=short(v)) for k, v in items.items()])


def study_text(run: Run) -> str:
    """The run's ``study.toml`` (cut at 6000 characters), else its study as JSON."""
    p = run.dir / "study.toml"
    if p.is_file():
        text = p.read_text(encoding="utf-8")
        return text if len(text) < 6000 else text[:6000] + "\n# … (truncated)"
    return json.dumps(run.study, indent=2)


NON_IID_NOTE = ("{sampler} draws are not independent: no zero-failure certification "
                "(the (1 − ε)^n ≤ β argument needs i.i.d. draws) and no exact binomial "
                "interval; intervals are from {replicates} randomized replicate(s) of the "
                "design (study key `replicates`) or withheld with the reason")


def overall_summary(df: pd.DataFrame, cells: pd.DataFrame, confidence: float,
                    target_p: float, design: Design = IID) -> tuple[dict, dict]:
    """(overall interval with the violated / non-finite counts, certification).

    The interval is the one valid for ``design`` (its ``method`` key names it);
    the zero-failure certification (``cells_meeting``) is claimed only for
    i.i.d. draws: for LHS / Sobol it is None and ``note`` says why.
    """
    nv, nf = status_counts(df)
    overall = dict(interval(df, confidence, design), confidence=float(confidence),
                   sampler=design.sampler, n_violated=nv, n_nonfinite=nf)
    n_cert = stats.samples_to_certify(target_p, confidence)
    iid = design.sampler == "random"
    cert = dict(target_p=target_p, confidence=confidence, zero_failure_samples=n_cert,
                samples_per_cell=int(cells["n"].min()) if len(cells) else 0,
                sampler=design.sampler, certifiable=iid,
                note="" if iid else NON_IID_NOTE.format(sampler=design.sampler,
                                                       replicates=design.replicates),
                cells_meeting=(int(((cells["k"] == 0) & (cells["n"] >= n_cert)).sum())
                               if len(cells) else 0) if iid else None)
    return overall, cert


def figure_cells(run: Run, df: pd.DataFrame, cells: pd.DataFrame, confidence,
                 design: Design = IID) -> tuple[list[str], pd.DataFrame, str]:
    """(axes used, cell table for figures, note): at most three axes (``cells``, the run's
    cell table, when it has no more); more are pooled."""
    axes = run.axes
    if len(axes) <= 3:
        return axes, cells, ""
    cells = cell_table(df, by=axes[:3], confidence=confidence, design=design)
    note = (f"The study has {len(axes)} grid axes; the grid figures show {', '.join(axes[:3])} "
            f"and pool the engagements over {', '.join(axes[3:])} (the marginal).")
    return axes[:3], cells, note


# ====================================================================== worst engagements

def _worst_group(run: Run, title: str, wdf: pd.DataFrame, mdf: pd.DataFrame | None) -> WorstGroup:
    table = with_axes(wdf, WORST_COLUMNS, run.axes).copy()
    records = [dict(id=int(r["id"]), cell=int(r["cell"]) if "cell" in r else None,
                    status=r.get("status"), margin_min=float(r["margin_min"]),
                    command=rs.rerun_command(run.dir, int(r["id"]))) for _, r in wdf.iterrows()]
    if mdf is not None:
        rm = mdf.loc[wdf.index, "margin_min"].to_numpy(float)
        table["rerun margin_min"] = rm
        stored = table["margin_min"].to_numpy(float)
        with np.errstate(invalid="ignore"):     # inf - inf: NaN, matched below
            diff = np.abs(rm - stored)
        tol = 1e-3 * np.maximum(1.0, np.abs(stored))
        for rec, v, s_, d, t_ in zip(records, rm, stored, diff, tol):
            rec["rerun_margin_min"] = float(v)
            # equal infinities and two NaNs match; a NaN against a number does not
            rec["rerun_matches"] = bool(d <= t_ or v == s_ or (np.isnan(v) and np.isnan(s_)))
    return WorstGroup(title, wdf, table, records,
                      n_differ=sum(not rec.get("rerun_matches", True) for rec in records))


def compute_worst(run: Run, df: pd.DataFrame, n: int, rerun: bool, say) -> Worst:
    """The worst ``n`` engagements by ``margin_min`` (non-finite first), re-simulated.

    If some of those are non-finite (a numerical blow-up, typically K1 too large
    for dt), the worst ``n`` *finite* engagements follow too: those are the
    safety failures of the law itself.
    """
    first, nonf = worst_engagements(df, n), nonfinite_mask(df)
    if not len(first):
        return Worst([], False, None, {})
    groups = [("smallest margin_min (non-finite first)", first)]
    if nonf[first.index].any() and (~nonf).any():
        groups.append(("finite engagements with the smallest margin_min",
                       worst_engagements(df[~nonf], n)))
    union = pd.concat([g for _, g in groups])
    union = union[~union.index.duplicated()]
    mdf, trajs, error = None, {}, None
    if rerun:
        say(f"report: re-simulating the {len(union)} worst engagement(s)")
        res = _guarded("re-simulation", say, rs.simulate_rows, run, union)
        if isinstance(res, Failed):
            error = res.error
        else:
            mdf, trajs = res[0], dict(zip(union.index, res[1]))
    return Worst([_worst_group(run, t, w, mdf) for t, w in groups], mdf is not None, error, trajs)


# ====================================================================== recommendation

def compute_recommendation(run: Run, cells: pd.DataFrame) -> Recommendation:
    """The Pareto set over the objectives present, ranked, with the recommended cells."""
    mask = recommend(cells)
    used = [c for c in OBJECTIVES if c in cells and cells[c].notna().any()]
    ranked, rule = ranked_recommendation(cells, mask)
    return Recommendation(mask, used, ranked, rule, with_axes(ranked, RECOMMEND_COLUMNS, run.axes))


# ====================================================================== sensitivities

def sensitivity_engagement(run: Run, df: pd.DataFrame, recommended_cells: list):
    """(row, params, config, cell, recommended) of the engagement whose gain sensitivities the
    report shows: the first engagement (lowest id) of the top recommended cell (else of
    the first cell), one engagement's parameters (scalar leaves, the current float dtype)
    and the run's config shortened to min(tf, SENS_TF_MAX), without trajectory recording."""
    cell, recommended, sub = None, False, df
    if "cell" in df:
        recommended = bool(recommended_cells)
        cell = recommended_cells[0] if recommended else sorted(df["cell"].unique())[0]
        sub = df[df["cell"] == cell]
    row = sub.sort_values("id").iloc[[0]] if "id" in sub else sub.iloc[[0]]
    params = jax.tree_util.tree_map(lambda x: x[0], params_from_table(row))
    cfg = rs.run_config(run)
    n = max(1, int(round(min(cfg.tf, SENS_TF_MAX) / cfg.dt)))
    cfg = dataclasses.replace(cfg, n_steps=n, save_stride=None)
    return row.iloc[0], params, cfg, cell, recommended


def _sensitivity_table(sens: pd.DataFrame) -> pd.DataFrame:
    """One row per parameter: the derivatives of the three metrics and the FD check."""
    piv = {met: sens[sens["metric"] == met].set_index("param") for met in
           ("margin_min", "soft_margin", "eps_ss")}
    rows = []
    for k in sens["param"].unique():
        mm, ee, so = piv["margin_min"].loc[k], piv["eps_ss"].loc[k], piv["soft_margin"].loc[k]
        err = max(float(mm["rel_err"]), float(ee["rel_err"]))
        ok = all(float(r["abs_err"]) <= 1e-6 or float(r["rel_err"]) <= 1e-2 for r in (mm, ee))
        rows.append({"parameter": k, "value": float(mm["value"]),
                     "d margin_min/dθ": float(mm["grad"]), "d eps_ss/dθ": float(ee["grad"]),
                     "d soft margin/dθ": float(so["grad"]),
                     "FD d margin_min/dθ": float(mm["fd"]), "FD d eps_ss/dθ": float(ee["fd"]),
                     "FD rel. error": err,
                     "FD check": "ok" if ok else "differs"})
    return pd.DataFrame(rows)


SENSITIVITY_CHATTERING_NOTE = (
    "**phi = 0 (exact sign, no boundary layer)**: the sliding law switches discontinuously "
    "(grad of sign(z) is 0), and the derivative describes the *chattering sequence* (the fixed "
    "sequence of sign values of this run); it is not the derivative of the averaged sliding "
    "motion, and finite differences across a sign switch disagree with it (see "
    "docs/differentiation.md). A boundary layer phi > 0 gives a smooth, meaningful derivative.")
SENSITIVITY_KEY0_NOTE = ("The run has random target / disturbance inputs: the sensitivities use "
                      "the draw of key 0, not this engagement's own key.")


def compute_sensitivities(run: Run, df: pd.DataFrame, recommended_cells: list, say,
                          temperature: float = 0.05) -> Sensitivities:
    """∂(margin_min, eps_ss)/∂θ of one engagement (forward mode, float64) with central
    differences (:func:`jaxguide.analysis.tuning.gain_sensitivities`)."""
    t0 = time.perf_counter()
    with jax.enable_x64(True):   # params built inside: float64 leaves, FD meaningful
        row, params, cfg, cell, recommended = sensitivity_engagement(run, df, recommended_cells)
        phi = float(np.asarray(params.gains.phi))
        say(f"report: gain sensitivities of engagement {int(row['id'])} (cell {cell}), "
            f"{cfg.tf:g} s")
        # forward mode: the same pathwise derivative as reverse mode, for 7 parameters
        # cheaper to compile (the section's runtime is mostly compilation)
        sens = tuning.gain_sensitivities(params, cfg, temperature=temperature, mode="fwd",
                                         checkpoint=False)
    notes = [n for n, on in ((SENSITIVITY_CHATTERING_NOTE, phi == 0.0),
                             (SENSITIVITY_KEY0_NOTE, bool(cfg.random_inputs))) if on]
    return Sensitivities(
        id=int(row["id"]), cell=None if cell is None else int(cell), recommended_cell=recommended,
        tf=float(cfg.tf), dt=float(cfg.dt), phi=phi, temperature=temperature,
        chattering_note=phi == 0.0, notes=notes,
        table=_sensitivity_table(sens), long=sens, wall_s=round(time.perf_counter() - t0, 3),
        ss_fraction=float(cfg.ss_fraction), axis_values={a: row[a] for a in run.axes if a in row})


# ====================================================================== hold-out

def compute_holdout(run: Run, o: ReportOptions, recommended_cells: list, say,
                    run_cells: pd.DataFrame, design: Design = IID) -> Holdout:
    """``o.holdout`` fresh samples (seed: the run's + 1 unless ``o.holdout_seed``) of the top
    ``o.holdout_cells`` recommended cells, with exact intervals beside the selection run's bound."""
    cells, n = recommended_cells[:o.holdout_cells], o.holdout
    seed = o.holdout_seed if o.holdout_seed is not None else rs.run_seed(run) + 1
    say(f"report: hold-out, {n} fresh samples (seed {seed}) for cell(s) {cells}")
    values = [run.df.loc[run.df["cell"] == cell, run.axes].iloc[0].to_dict() if run.axes else {}
              for cell in cells]
    rows = []
    for cell, vals, res in zip(cells, values, rs.holdout_runs(run, values, n, seed)):
        a = aggregate(res, o.confidence, design)
        same = run_cells.loc[run_cells["cell"] == cell, "upper"]
        rows.append(dict(cell=cell, **vals, **{c: a[c] for c in HOLDOUT_COLUMNS},
                         **{"upper (selection run)": float(same.iloc[0]) if len(same) else math.nan}))
    return Holdout(seed, n, pd.DataFrame(rows))


# ====================================================================== the summary

def compute_summary(run: Run, *, say: Callable[[str], None] = lambda *_: None,
                    before_long_runs: Callable[[ReportSummary], None] | None = None,
                    **options) -> ReportSummary:
    """Every number of the report of ``run``, re-simulating what it needs (the worst engagements,
    the sensitivities' engagement, the hold-out, convergence times not streamed); ``options``:
    the fields of :class:`ReportOptions`.

    ``before_long_runs`` is called with the summary so far (everything but the gain
    sensitivities and the hold-out, whose sections it leaves out) before those two are
    computed: the report draws its figures meanwhile."""
    o = ReportOptions(**options)
    df, conv_note = run.df.copy(), "not computed"
    if o.conv_samples > 0 and len(df):
        df, conv_note = with_convergence(run, df, o, say)
    design = Design.of(run.study, run.meta)
    cells = attach_axes(cell_table(df, confidence=o.confidence, design=design), df, run.axes)
    overall, cert = overall_summary(df, cells, o.confidence, o.target_p, design)
    fig_axes, fcells, pool_note = figure_cells(run, df, cells, o.confidence, design)
    window = window_start(run)
    rec = compute_recommendation(run, cells)
    so_far = ReportSummary(
        run=run, options=o, df=df, conv_note=conv_note, cells=cells, overall=overall,
        certification=cert,
        zero_failure_upper=(stats.upper_bound_zero(overall["n"], o.confidence)
                            if overall["k"] == 0 and overall["certifiable"] else None),
        certify_table=pd.DataFrame([{"target": f"{p:g}",
                                     "zero-failure n": stats.samples_to_certify(p, o.confidence)}
                                    for p in CERTIFY_TARGETS]),
        figure_axes=fig_axes, figure_cells=fcells, pool_note=pool_note,
        ss=ss_verdict(df, window), window=window,
        worst=compute_worst(run, df, o.worst, o.rerun, say), recommendation=rec,
        sensitivity_indices=report_sensitivity.indices(run.dir), provenance=provenance_rows(run),
        study_text=study_text(run) if run.study else "", verdicts=verdict_summary(df),
        requirements=report_requirements.table(run, df, o.confidence, design))
    if before_long_runs is not None:
        before_long_runs(so_far)
    top = rec.recommended_cells
    sens = (_guarded("gain sensitivities", say, compute_sensitivities, run, df, top, say)
            if o.sensitivities and len(df) else None)
    hold = (_guarded("hold-out", say, compute_holdout, run, o, top, say, cells, design)
            if o.holdout > 0 and top else None)
    return dataclasses.replace(so_far, sensitivities=sens, holdout=hold)
