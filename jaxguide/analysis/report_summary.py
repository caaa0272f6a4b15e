"""Compute the safety report of a sweep run: every number it prints, without rendering.

:func:`compute_summary` loads nothing itself (it takes a
:class:`jaxguide.study.rundir.Run`), re-simulates what the report needs
(the worst engagements, the sensitivities' engagement, the hold-out samples, and
convergence times only where the streamed ``t_settle`` does not answer) and returns a :class:`ReportSummary`; its :meth:`~ReportSummary.as_dict`
is ``summary.json`` (with DataFrames where the file holds tables).
:mod:`jaxguide.analysis.report_render` turns it into the document.

A section that cannot be computed (re-simulation of a run from an older
schema, XLA failing: :data:`jaxguide.analysis.resimulate.RESIMULATION_ERRORS`)
records why and the rest of the report is still computed.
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
from jaxguide.analysis import stats, tuning
from jaxguide.analysis.cells import (FAILURE_NOTE, IID, OBJECTIVES, Design, aggregate,
                                     attach_axes, cell_table, interval, nonfinite_mask,
                                     ranked_recommendation, recommend, status_counts,
                                     worst_engagements)
from jaxguide.analysis.steady_state import ss_verdict, window_start
from jaxguide.model.metrics import SETTLE_BAND
from jaxguide.study.rundir import Run
from jaxguide.study.table import params_from_table

SENS_TF_MAX = 20.0      # s: the sensitivities use min(tf, this) of flight
CERTIFY_TARGETS = (1e-2, 1e-3, 1e-4)
WORST_COLUMNS = ("id", "cell", "status", "margin_min", "eps_min", "eps_max", "t_violation",
                 "eps_ss", "effort")
RECOMMEND_COLUMNS = ("recommended", "cell", "n", "k", "upper", "margin_worst", "effort_median",
                     "t_conv_settled", "t_conv_median", "t_conv_p90")


def short_error(exc: BaseException) -> str:
    """``Type: first line of the message`` (at most 200 characters of it)."""
    msg = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {msg[0][:200] if msg else ''}"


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

    def as_dict(self) -> dict:
        return dict(groups=[dict(title=g.title, engagements=g.records) for g in self.groups])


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
    ss_fraction: float
    phi: float
    temperature: float
    axis_values: dict           # grid-axis column -> value of the engagement
    notes: list[str]
    table: pd.DataFrame         # one row per parameter: derivatives and the FD check
    long: pd.DataFrame          # tuning.gain_sensitivities' table
    wall_s: float

    def as_dict(self) -> dict:
        return dict(id=self.id, cell=self.cell, recommended_cell=self.recommended_cell,
                    tf=self.tf, dt=self.dt, phi=self.phi, temperature=self.temperature,
                    chattering_note=self.phi == 0.0, notes=self.notes, table=self.table,
                    long=self.long, wall_s=self.wall_s)


@dataclasses.dataclass
class Holdout:
    seed: int
    samples: int
    table: pd.DataFrame

    def as_dict(self) -> dict:
        return dict(seed=self.seed, samples=self.samples, table=self.table)


@dataclasses.dataclass
class ReportSummary:
    """Every number of the report (and the tables and trajectories its figures show)."""

    run: Run
    df: pd.DataFrame            # the results, with t_conv where known (streamed or re-simulated)
    confidence: float
    target_p: float
    conv_note: str
    cells: pd.DataFrame         # cell_table with the grid axes
    overall: dict
    certification: dict
    zero_failure_upper: float | None   # 1 − β^(1/n) when there is no failure
    certify_table: pd.DataFrame
    provenance: pd.DataFrame
    study_text: str
    figure_axes: list[str]
    figure_cells: pd.DataFrame
    pool_note: str
    ss: dict
    window: float | None
    worst: Worst
    recommendation: Recommendation
    sensitivities: Sensitivities | None
    sensitivity_error: str | None      # why they failed
    sensitivities_asked: bool
    holdout: Holdout | None
    holdout_error: str | None          # why it failed
    holdout_samples: int               # per cell; 0: no hold-out section

    @staticmethod
    def _section(value, error: str | None):
        """A section's summary.json entry: its dict, ``{"error": why}``, or None (not asked)."""
        if error is not None:
            return dict(error=error)
        return None if value is None else value.as_dict()

    def as_dict(self) -> dict:
        """``summary.json`` (DataFrames where it holds tables; timing added by the caller)."""
        return dict(study=self.run.name, run_dir=str(self.run.dir), grid_axes=self.run.axes,
                    confidence=self.confidence, failure_definition=FAILURE_NOTE,
                    convergence_time_definition=self.conv_note, overall=self.overall,
                    certification=self.certification, cells=self.cells,
                    sensitivities=self._section(self.sensitivities, self.sensitivity_error),
                    ss_bound=self.ss, worst=self.worst.as_dict(),
                    recommendation=self.recommendation.as_dict(),
                    holdout=self._section(self.holdout, self.holdout_error))


# ====================================================================== convergence time

def with_convergence(run: Run, df: pd.DataFrame, conv_samples: int, conv_tol: float,
                     rerun: bool, say) -> tuple[pd.DataFrame, str]:
    """``df`` with a ``t_conv`` column (NaN where not computed), and the definition the report
    prints.

    At the streamed band (``conv_tol`` = :data:`jaxguide.model.metrics.SETTLE_BAND`) every
    engagement's ``t_settle`` is the convergence time, at the step's resolution: nothing is
    re-simulated.  Otherwise (another band, or a run directory written before ``t_settle``
    existed) ``conv_samples`` engagements per cell are re-simulated with their trajectories.
    """
    definition = (f"the first time after which |ε| ≤ {conv_tol:g}·min(a, b) until the end of "
                  "the run (∞ if it never settles, e.g. a non-finite run); a cell is rated by "
                  "the 90th percentile over")
    if conv_tol == SETTLE_BAND and "t_settle" in df:
        return (df.assign(t_conv=pd.to_numeric(df["t_settle"], errors="coerce")),
                f"for every engagement (the streamed metric t_settle), {definition} its engagements")
    if not rerun:
        return df, "not computed (needs re-simulation, and re-simulation is off)"
    say(f"report: convergence time from {conv_samples} re-simulated engagement(s) per cell")
    picks = (df.groupby("cell", group_keys=False).head(conv_samples)
             if "cell" in df else df.head(conv_samples))
    try:
        tconv = rs.convergence_times(run, picks, conv_tol)
    except rs.RESIMULATION_ERRORS as exc:
        note = f"not computed: re-simulation failed ({short_error(exc)})"
        say(f"report: warning: {note}")
        return df, note
    df = df.assign(t_conv=np.nan)
    df.loc[tconv.index, "t_conv"] = tconv
    return df, (f"for {conv_samples} re-simulated engagement(s) per cell (its first samples), "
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
    rows = []
    for k, v in items.items():
        if isinstance(v, (list, tuple)):
            v = ", ".join(str(x) for x in v) if len(v) <= 12 else f"{len(v)} items"
        rows.append(dict(field=k, value=v))
    return pd.DataFrame(rows)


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
    overall = dict(interval(df, confidence, design), confidence=float(confidence),
                   sampler=design.sampler)
    nv, nf = status_counts(df)
    overall.update(n_violated=nv, n_nonfinite=nf)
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


def figure_cells(run: Run, df: pd.DataFrame, confidence,
                 design: Design = IID) -> tuple[list[str], pd.DataFrame, str]:
    """(axes used, cell table for figures, note): at most three axes; more are pooled."""
    axes = run.axes
    if len(axes) <= 3:
        return axes, attach_axes(cell_table(df, confidence=confidence, design=design), df,
                                 axes), ""
    used = axes[:3]
    cells = cell_table(df, by=used, confidence=confidence, design=design)
    note = (f"The study has {len(axes)} grid axes; the grid figures show {', '.join(used)} "
            f"and pool the engagements over {', '.join(axes[3:])} (the marginal).")
    return used, cells, note


# ====================================================================== worst engagements

def _worst_group(run: Run, title: str, wdf: pd.DataFrame, mdf: pd.DataFrame | None) -> WorstGroup:
    cols = [*WORST_COLUMNS[:2], *run.axes, *WORST_COLUMNS[2:]]
    table = wdf[[c for c in cols if c in wdf]].copy()
    records = [dict(id=int(r["id"]), cell=int(r["cell"]) if "cell" in r else None,
                    status=r.get("status"), margin_min=float(r["margin_min"]),
                    command=rs.rerun_command(run.dir, int(r["id"]))) for _, r in wdf.iterrows()]
    n_bad = 0
    if mdf is not None:
        rm = mdf.loc[wdf.index, "margin_min"].to_numpy(float)
        table["rerun margin_min"] = rm
        stored = table["margin_min"].to_numpy(float)
        diff = np.abs(rm - stored)
        tol = 1e-3 * np.maximum(1.0, np.abs(stored))
        for rec, v, d, t_ in zip(records, rm, diff, tol):
            rec["rerun_margin_min"] = float(v)
            rec["rerun_matches"] = bool(d <= t_) if np.isfinite(d) else bool(np.isnan(v) == np.isnan(d))
        n_bad = sum(1 for rec in records if rec["rerun_matches"] is False)
    return WorstGroup(title, wdf, table, records, n_bad)


def compute_worst(run: Run, df: pd.DataFrame, n: int, rerun: bool, say) -> Worst:
    """The worst ``n`` engagements by ``margin_min`` (non-finite first), re-simulated.

    If some of those are non-finite (a numerical blow-up, typically K1 too large
    for dt), the worst ``n`` *finite* engagements follow too: those are the
    safety failures of the law itself.
    """
    groups = [("smallest margin_min (non-finite first)", worst_engagements(df, n))]
    nonf = nonfinite_mask(df)
    if groups[0][1].get("nonfinite", pd.Series(dtype=bool)).astype(bool).any() and (~nonf).any():
        groups.append(("finite engagements with the smallest margin_min",
                       worst_engagements(df[~nonf], n)))
    if not len(groups[0][1]):
        return Worst([], False, None, {})
    union = pd.concat([g for _, g in groups])
    union = union[~union.index.duplicated()]
    trajs, mdf, error = {}, None, None
    if rerun:
        say(f"report: re-simulating the {len(union)} worst engagement(s)")
        try:
            mdf, tr = rs.simulate_rows(run, union)
            trajs = dict(zip(union.index, tr))
        except rs.RESIMULATION_ERRORS as exc:
            error = short_error(exc)
            say(f"report: warning: re-simulation failed ({error})")
    return Worst([_worst_group(run, t, w, mdf) for t, w in groups], mdf is not None, error, trajs)


# ====================================================================== recommendation

def compute_recommendation(run: Run, cells: pd.DataFrame) -> Recommendation:
    """The Pareto set over the objectives present, ranked, with the recommended cells."""
    mask = recommend(cells)
    used = [c for c in OBJECTIVES if c in cells and cells[c].notna().any()]
    ranked, rule = ranked_recommendation(cells, mask)
    show = [*RECOMMEND_COLUMNS[:2], *run.axes, *RECOMMEND_COLUMNS[2:]]
    return Recommendation(mask, used, ranked, rule, ranked[[c for c in show if c in ranked]])


# ====================================================================== sensitivities

def sensitivity_engagement(run: Run, df: pd.DataFrame, cells: pd.DataFrame,
                           tf_max: float = SENS_TF_MAX):
    """(row, params, config, cell, recommended) of the engagement whose gain sensitivities the
    report shows: the first engagement (lowest id) of the top recommended cell (else of
    the first cell), one engagement's parameters (scalar leaves, the current float dtype)
    and the run's config shortened to min(tf, tf_max), without trajectory recording."""
    recommended = False
    cell = None
    if "cell" in df and len(cells):
        ranked, _ = ranked_recommendation(cells)
        rec = ranked.loc[ranked["recommended"], "cell"].tolist() if len(ranked) else []
        if rec:
            cell, recommended = rec[0], True
        else:
            cell = sorted(df["cell"].unique())[0]
        sub = df[df["cell"] == cell]
    else:
        sub = df
    row = sub.sort_values("id").iloc[[0]] if "id" in sub else sub.iloc[[0]]
    params = jax.tree_util.tree_map(lambda x: x[0], params_from_table(row))
    cfg = rs.run_config(run)
    n = max(1, int(round(min(cfg.tf, float(tf_max)) / cfg.dt)))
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


def _sensitivity_notes(phi: float, random_inputs: bool) -> list[str]:
    notes = []
    if phi == 0.0:
        notes.append("**phi = 0 (exact sign, no boundary layer)**: the sliding law switches "
                     "discontinuously (grad of sign(z) is 0), and the derivative describes the *chattering "
                     "sequence* (the fixed sequence of sign values of this run); it is not the derivative of "
                     "the averaged sliding motion, and finite differences across a sign switch "
                     "disagree with it (see docs/differentiation.md). A boundary layer phi > 0 "
                     "gives a smooth, meaningful derivative.")
    if random_inputs:
        notes.append("The run has random target / disturbance inputs: the sensitivities use "
                     "the draw of key 0, not this engagement's own key.")
    return notes


def compute_sensitivities(run: Run, df: pd.DataFrame, cells: pd.DataFrame, say,
                          tf_max: float = SENS_TF_MAX, temperature: float = 0.05) -> Sensitivities:
    """∂(margin_min, eps_ss)/∂θ of one engagement (forward mode, float64) with central
    differences (:func:`jaxguide.analysis.tuning.gain_sensitivities`)."""
    t0 = time.perf_counter()
    with jax.enable_x64(True):   # params built inside: float64 leaves, FD meaningful
        row, params, cfg, cell, recommended = sensitivity_engagement(run, df, cells, tf_max)
        phi = float(np.asarray(params.gains.phi))
        say(f"report: gain sensitivities of engagement {int(row['id'])} (cell {cell}), "
            f"{cfg.tf:g} s")
        # forward mode: the same pathwise derivative as reverse mode, for 7 parameters
        # cheaper to compile (the section's runtime is mostly compilation)
        sens = tuning.gain_sensitivities(params, cfg, temperature=temperature, mode="fwd",
                                         checkpoint=False)
    return Sensitivities(
        id=int(row["id"]), cell=None if cell is None else int(cell), recommended_cell=recommended,
        tf=float(cfg.tf), dt=float(cfg.dt), ss_fraction=float(cfg.ss_fraction), phi=phi,
        temperature=temperature, axis_values={a: row[a] for a in run.axes if a in row},
        notes=_sensitivity_notes(phi, bool(cfg.random_inputs)), table=_sensitivity_table(sens),
        long=sens, wall_s=round(time.perf_counter() - t0, 3))


# ====================================================================== hold-out

def compute_holdout(run: Run, recommended_cells: list, n: int, n_cells: int, seed,
                    confidence: float, say, run_cells: pd.DataFrame,
                    design: Design = IID) -> Holdout:
    """``n`` fresh samples (seed: the run's + 1 unless given) of the top ``n_cells``
    recommended cells, with exact intervals beside the selection run's bound."""
    cells = recommended_cells[:n_cells]
    seed = seed if seed is not None else rs.run_seed(run) + 1
    say(f"report: hold-out, {n} fresh samples (seed {seed}) for cell(s) {cells}")
    values = [run.df.loc[run.df["cell"] == cell, run.axes].iloc[0].to_dict() if run.axes else {}
              for cell in cells]
    rows = []
    for cell, vals, res in zip(cells, values, rs.holdout_runs(run, values, n, seed)):
        a = aggregate(res, confidence, design)
        same = run_cells.loc[run_cells["cell"] == cell]
        rows.append(dict(cell=cell, **vals, n=a["n"], k=a["k"], n_nonfinite=a["n_nonfinite"],
                         method=a["method"], p_hat=a["p_hat"], ci_lo=a["ci_lo"], ci_hi=a["ci_hi"], upper=a["upper"],
                         margin_worst=a["margin_worst"],
                         **{"upper (selection run)": float(same["upper"].iloc[0]) if len(same) else math.nan}))
    return Holdout(seed, n, pd.DataFrame(rows))


# ====================================================================== the summary

def _guarded(what: str, say, fn, *args):
    """``(fn(*args), None)``, or ``(None, why)`` when re-simulating fails (the report goes on)."""
    try:
        return fn(*args), None
    except rs.RESIMULATION_ERRORS as exc:
        why = short_error(exc)
        say(f"report: warning: {what} failed ({why})")
        return None, why


def compute_summary(run: Run, worst: int = 5, holdout: int = 0, *,
                    confidence: float = stats.DEFAULT_CONFIDENCE, target_p: float = 1e-3,
                    conv_samples: int = 8, conv_tol: float = SETTLE_BAND, holdout_cells: int = 3,
                    holdout_seed: int | None = None, rerun: bool = True,
                    sensitivities: bool = True,
                    say: Callable[[str], None] = lambda *_: None,
                    before_long_runs: Callable[[ReportSummary], None] | None = None) -> ReportSummary:
    """Every number of the report of ``run`` (arguments: :func:`jaxguide.analysis.report.build_report`).

    ``before_long_runs`` is called with the summary so far (everything but the gain
    sensitivities and the hold-out, whose sections it leaves out) before those two are
    computed: the report draws its figures meanwhile."""
    df, conv_note = run.df.copy(), "not computed"
    if conv_samples > 0 and len(df):
        df, conv_note = with_convergence(run, df, conv_samples, conv_tol, rerun, say)
    design = Design.of(run.study, run.meta)
    cells = attach_axes(cell_table(df, confidence=confidence, design=design), df, run.axes)
    overall, cert = overall_summary(df, cells, confidence, target_p, design)
    fig_axes, fcells, pool_note = figure_cells(run, df, confidence, design)
    window = window_start(run)
    rec = compute_recommendation(run, cells)
    so_far = ReportSummary(
        run=run, df=df, confidence=confidence, target_p=target_p, conv_note=conv_note,
        cells=cells, overall=overall, certification=cert,
        zero_failure_upper=(stats.upper_bound_zero(overall["n"], confidence)
                            if overall["k"] == 0 and overall["certifiable"] else None),
        certify_table=pd.DataFrame([{"target": f"{p:g}", "zero-failure n": stats.samples_to_certify(p, confidence)}
                                    for p in CERTIFY_TARGETS]),
        provenance=provenance_rows(run), study_text=study_text(run) if run.study else "",
        figure_axes=fig_axes, figure_cells=fcells, pool_note=pool_note,
        ss=ss_verdict(df, window), window=window, worst=compute_worst(run, df, worst, rerun, say),
        recommendation=rec, sensitivities=None, sensitivity_error=None, sensitivities_asked=False,
        holdout=None, holdout_error=None, holdout_samples=0)
    if before_long_runs is not None:
        before_long_runs(so_far)
    sens_asked = bool(sensitivities and len(df))
    sens, sens_err = (_guarded("gain sensitivities", say, compute_sensitivities, run, df, cells, say)
                      if sens_asked else (None, None))
    hold_asked = holdout > 0 and bool(rec.recommended_cells)
    hold, hold_err = (_guarded("hold-out", say, compute_holdout, run, rec.recommended_cells,
                               holdout, holdout_cells, holdout_seed, confidence, say, cells,
                               design)
                      if hold_asked else (None, None))
    return dataclasses.replace(
        so_far, sensitivities=sens, sensitivity_error=sens_err, sensitivities_asked=sens_asked,
        holdout=hold, holdout_error=hold_err, holdout_samples=int(holdout) if hold_asked else 0)
