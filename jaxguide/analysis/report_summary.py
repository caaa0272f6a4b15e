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
from jaxguide.analysis import (report_correlation, report_requirements, report_sensitivity,
                               stats, tolerance, tuning)
from jaxguide.analysis.cells import (FAILURE_NOTE, IID, Design, attach_axes, cell_table,
                                     interval, nonfinite_engagements, nonfinite_mask,
                                     status_counts, worst_engagements)
from jaxguide.analysis.failure_regions import FailureRegions, parsed_study, run_regions
from jaxguide.analysis.report_choice import (Holdout, Recommendation, compute_holdout,
                                             compute_recommendation, holdout_decides,
                                             with_axes, with_next_step)
from jaxguide.analysis.steady_state import ss_verdict, window_start
from jaxguide.model import theory
from jaxguide.model.metrics import SETTLE_BAND
from jaxguide.sim.draws import engagement_keys
from jaxguide.study.rundir import Run
from jaxguide.study.runner import verdict_summary
from jaxguide.study.table import params_from_table

SENS_TF_MAX = 20.0      # s: the sensitivities use min(tf, this) of flight
CERTIFY_TARGETS = (1e-2, 1e-3, 1e-4)
WORST_COLUMNS = ("id", "cell", "status", "margin_min", "eps_min", "eps_max", "t_violation",
                 "eps_ss", "effort")



@dataclasses.dataclass(frozen=True)
class NotDefined:
    """A section whose quantity does not exist for this run (``reason``: one sentence); it
    costs nothing and the report prints the sentence alone."""

    reason: str

    def as_dict(self) -> dict:
        return dict(not_defined=self.reason)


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
    holdout_cells: int | None = None    # how many of the ranked recommended cells the
    #                                     hold-out re-runs (None: every one)
    holdout_seed: int | None = None     # seed of the hold-out (None: a hash of the run's seed,
    #                                     resimulate.holdout_seed)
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
    k2_threshold: float = math.nan     # largest Δ̄ of theory.K2_CONDITION where it is not met
    sensitivities: Sensitivities | NotDefined | Failed | None = None    # None: not asked
    holdout: Holdout | Failed | None = None                 # None: not asked
    tolerance: pd.DataFrame | None = None       # overall tolerance bounds (tolerance.overall_table)
    failure_regions: FailureRegions | None = None   # where failures concentrate (None: no rows)
    correlation: pd.DataFrame | None = None     # requested vs achieved (None: uncorrelated)
    verdicts: dict = dataclasses.field(default_factory=dict)  # runner.verdict_summary
    requirements: pd.DataFrame | None = None    # report_requirements.table (None: none stated)

    def as_dict(self) -> dict:
        """``summary.json`` (DataFrames where it holds tables; timing added by the caller)."""
        return dict(study=self.run.name, run_dir=str(self.run.dir), grid_axes=self.run.axes,
                    confidence=self.options.confidence, failure_definition=FAILURE_NOTE,
                    convergence_time_definition=self.conv_note, overall=self.overall,
                    certification=self.certification, cells=self.cells,
                    sensitivities=None if self.sensitivities is None else self.sensitivities.as_dict(),
                    ss_bound=self.ss, k2_condition=dict(name=theory.K2_CONDITION,
                                                        threshold_unmet=self.k2_threshold),
                    worst=dict(groups=[dict(title=g.title, engagements=g.records)
                                       for g in self.worst.groups]),
                    recommendation=self.recommendation.as_dict(),
                    holdout=None if self.holdout is None else self.holdout.as_dict(),
                    tolerance=self.tolerance,
                    failure_regions=None if self.failure_regions is None
                    else self.failure_regions.as_dict(), correlation=self.correlation,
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
                  f"the time {tolerance.PROPORTION:.0%} of its engagements settle within (its "
                  "tolerance bound, then the 90th percentile) over")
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


def k2_threshold_unmet(df: pd.DataFrame) -> float:
    """The largest Δ̄ (:func:`jaxguide.model.theory.k2_threshold`) among the engagements where
    :data:`jaxguide.model.theory.K2_CONDITION` is not met (NaN: none, or no parameter columns)."""
    if "k2_condition_met" not in df or "guidance_period_steps" not in df:
        return math.nan
    bad = df[~df["k2_condition_met"].astype(bool)]
    if not len(bad):
        return math.nan
    return float(np.max(theory.k2_threshold(params_from_table(bad, host=True))))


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


WORST_TITLE = "smallest margin_min (finite engagements: the worst violations first)"
NONFINITE_TITLE = "non-finite engagements (numerical failures, listed apart)"


def nonfinite_cause(run: Run, row) -> str:
    """Why an engagement's state became non-finite, where the data explain it: it left the safe
    set first (``t_violation``: outside (−a, b) the barrier law is singular), or the fixed step
    is beyond the stability edge of the range law's fast mode
    (:func:`jaxguide.model.theory.max_stable_step`, c = max(a, b))."""
    t_v = float(row["t_violation"]) if "t_violation" in row.index else math.nan
    if math.isfinite(t_v):
        return (f"left the safe set at t = {t_v:g} s (a violation), where the barrier law is "
                "singular; the state then blew up")
    sim = (run.study or {}).get("sim") or {}
    dt, integrator = run.meta.get("dt", sim.get("dt")), sim.get("integrator", "rk4")
    if dt is None or not {"K1", "a", "b"} <= set(row.index):
        return "state became non-finite (cause not identified)"
    c = max(float(row["a"]), float(row["b"]))
    edge = float(theory.max_stable_step(float(row["K1"]), c, integrator))
    if float(dt) > edge:
        return (f"numerical blow-up: dt = {float(dt):g} s is beyond the {integrator} stability "
                f"edge of the fast mode, {edge:.3g} s at K1 = {float(row['K1']):g}, "
                f"c = max(a, b) = {c:g} m")
    return (f"state became non-finite with dt = {float(dt):g} s inside the fast mode's "
            f"{integrator} stability edge ({edge:.3g} s): cause not identified")


def compute_worst(run: Run, df: pd.DataFrame, n: int, rerun: bool, say) -> Worst:
    """The worst ``n`` engagements by ``margin_min`` among the finite ones (the worst violations
    first, :func:`jaxguide.analysis.cells.worst_engagements`), re-simulated for their figures;
    the first ``n`` non-finite engagements (numerical failures: frozen metrics rank nothing)
    follow as a group of their own, with their cause and rerun commands, not re-simulated."""
    first, nonf = worst_engagements(df, n), nonfinite_engagements(df, n)
    groups = [(WORST_TITLE, first)] if len(first) else []
    if len(nonf):
        groups.append((NONFINITE_TITLE, nonf))
    if not groups:
        return Worst([], False, None, {})
    mdf, trajs, error = None, {}, None
    if rerun and len(first):
        say(f"report: re-simulating the {len(first)} worst engagement(s)")
        res = _guarded("re-simulation", say, rs.simulate_rows, run, first)
        if isinstance(res, Failed):
            error = res.error
        else:
            mdf, trajs = res[0], dict(zip(first.index, res[1]))
    out = []
    for title, w in groups:
        g = _worst_group(run, title, w, mdf if title == WORST_TITLE else None)
        if title == NONFINITE_TITLE:
            causes = [nonfinite_cause(run, r) for _, r in w.iterrows()]
            g.table["cause"] = causes
            for rec, cause in zip(g.records, causes):
                rec["cause"] = cause
        out.append(g)
    return Worst(out, mdf is not None, error, trajs)


# ====================================================================== sensitivities

def _sensitivity_row(df: pd.DataFrame, recommended_cells: list):
    """(row, cell, recommended) of the engagement whose gain sensitivities the report shows: the
    first engagement (lowest id) of the top recommended cell (else of the first cell)."""
    cell, recommended, sub = None, False, df
    if "cell" in df:
        recommended = bool(recommended_cells)
        cell = recommended_cells[0] if recommended else sorted(df["cell"].unique())[0]
        sub = df[df["cell"] == cell]
    row = sub.sort_values("id").iloc[[0]] if "id" in sub else sub.iloc[[0]]
    return row, cell, recommended


def sensitivity_undefined(df: pd.DataFrame, recommended_cells: list) -> str:
    """Why the gain derivatives of the report's engagement do not exist ('' if they do): with
    the exact sign (phi = 0) the law is discontinuous, and the pathwise derivative is that of a
    fixed chattering sequence, not of the engagement's metrics."""
    row, _, _ = _sensitivity_row(df, recommended_cells)
    phi = float(row["phi"].iloc[0]) if "phi" in row else math.nan
    if phi == 0.0:
        return ("the gains' derivatives do not exist here: the law uses the exact sign (phi = 0), "
                "so margin_min and eps_ss jump with every switch of sign(z) "
                "(docs/differentiation.md); a study with a boundary layer phi > 0 gets this "
                "section")
    return ""


def sensitivity_engagement(run: Run, df: pd.DataFrame, recommended_cells: list):
    """(row, params, config, cell, recommended, key) of the engagement whose gain sensitivities
    the report shows (:func:`_sensitivity_row`), one engagement's parameters (scalar leaves,
    the current float dtype), the run's config shortened to min(tf, SENS_TF_MAX) without
    trajectory recording, and the engagement's own key (the sweep's ``fold_in(seed, id)``)."""
    row, cell, recommended = _sensitivity_row(df, recommended_cells)
    params = jax.tree_util.tree_map(lambda x: x[0], params_from_table(row))
    cfg = rs.run_config(run)
    n = max(1, int(round(min(cfg.tf, SENS_TF_MAX) / cfg.dt)))
    cfg = dataclasses.replace(cfg, n_steps=n, save_stride=None)
    key = engagement_keys(rs.run_seed(run), row["id"].to_numpy())[0]
    return row.iloc[0], params, cfg, cell, recommended, key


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
SENSITIVITY_KEY_NOTE = ("The run has random target / disturbance inputs: the sensitivities use "
                        "this engagement's own key (its inputs as the sweep drew them).")


def compute_sensitivities(run: Run, df: pd.DataFrame, recommended_cells: list, say,
                          temperature: float = 0.05) -> Sensitivities:
    """∂(margin_min, eps_ss)/∂θ of one engagement (forward mode, float64) with central
    differences (:func:`jaxguide.analysis.tuning.gain_sensitivities`)."""
    t0 = time.perf_counter()
    with jax.enable_x64(True):   # params built inside: float64 leaves, FD meaningful
        row, params, cfg, cell, recommended, key = sensitivity_engagement(run, df,
                                                                          recommended_cells)
        phi = float(np.asarray(params.gains.phi))
        say(f"report: gain sensitivities of engagement {int(row['id'])} (cell {cell}), "
            f"{cfg.tf:g} s")
        # forward mode: the same pathwise derivative as reverse mode, for 7 parameters
        # cheaper to compile (the section's runtime is mostly compilation)
        sens = tuning.gain_sensitivities(params, cfg, temperature=temperature, mode="fwd",
                                         checkpoint=False, key=key)
    notes = [n for n, on in ((SENSITIVITY_CHATTERING_NOTE, phi == 0.0),
                             (SENSITIVITY_KEY_NOTE, bool(cfg.random_inputs))) if on]
    return Sensitivities(
        id=int(row["id"]), cell=None if cell is None else int(cell), recommended_cell=recommended,
        tf=float(cfg.tf), dt=float(cfg.dt), phi=phi, temperature=temperature,
        chattering_note=phi == 0.0, notes=notes,
        table=_sensitivity_table(sens), long=sens, wall_s=round(time.perf_counter() - t0, 3),
        ss_fraction=float(cfg.ss_fraction), axis_values={a: row[a] for a in run.axes if a in row})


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
    design, study = Design.of(run.study, run.meta), parsed_study(run)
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
        ss=ss_verdict(df, window), window=window, k2_threshold=k2_threshold_unmet(df),
        worst=compute_worst(run, df, o.worst, o.rerun, say), recommendation=rec,
        sensitivity_indices=report_sensitivity.indices(run.dir), provenance=provenance_rows(run),
        study_text=study_text(run) if run.study else "",
        tolerance=tolerance.overall_table(df, nonfinite_mask(df), o.confidence, design.sampler),
        failure_regions=run_regions(run, study, df, design.sampler, o.confidence) if len(df) else None,
        correlation=report_correlation.correlation_table(study, df), verdicts=verdict_summary(df),
        requirements=report_requirements.table(run, df, o.confidence, design))
    if before_long_runs is not None:
        before_long_runs(so_far)
    top = rec.recommended_cells
    sens = None
    if o.sensitivities and len(df):
        why = sensitivity_undefined(df, top)
        sens = (NotDefined(why) if why else
                _guarded("gain sensitivities", say, compute_sensitivities, run, df, top, say))
    hold = (_guarded("hold-out", say, compute_holdout, run, o, top, say, cells, design)
            if o.holdout > 0 and top else None)
    if hold is not None:
        rec = holdout_decides(rec, hold, o.holdout_cells)
    rec = with_next_step(run, rec, o.target_p)
    return dataclasses.replace(so_far, sensitivities=sens, holdout=hold, recommendation=rec)
