"""Render a :class:`jaxguide.analysis.report_summary.ReportSummary` as the report
:class:`jaxguide.analysis.document.Doc`, section by section (computing no number but the
figures' colour scales); :func:`footer` adds the timing line."""

from __future__ import annotations

import math
import platform

import numpy as np
import pandas as pd

from jaxguide import __version__
from jaxguide.analysis import distribution_plots as dp
from jaxguide.analysis import plots, tolerance
from jaxguide.analysis import report_plots as rp
from jaxguide.analysis import (report_correlation, report_map, report_regions,
                               report_requirements, report_sensitivity, report_tolerance)
from jaxguide.analysis.cells import FAILURE_NOTE, axis_name
from jaxguide.analysis.document import Doc, FigureFiles
from jaxguide.analysis.report_summary import (NONFINITE_TITLE, WORST_TITLE, Failed, NotDefined,
                                              ReportSummary, with_axes)
from jaxguide.model.theory import K2_CONDITION
from jaxguide.study.runner import CHECK_TOLERANCE

SS_REFS = (("ss_bound_printed_med", "printed bound (cell median)"),
           ("ss_bound_corrected_med", "corrected bound (cell median)"))
#: the per-cell columns a reader needs first (the rest: the collapsed full table, cells.csv)
CELL_COLUMNS = ("cell", "n", "k", "upper", "margin_worst", "t_conv_p90", "t_conv_tol")
CELLS_CSV = "cells.csv"


#: the effort metric, named with its integrand and unit wherever the report prints it
EFFORT_TEXT = ("∫ J dt over the run, J = √((a^γ/w1)² + (a^χ/w2)²) the allocation cost of "
               "Section III-C, in m/s")
EFFORT_LABEL = r"median effort $\int J\,dt$ (m/s)"


def fmt_p(v) -> str:
    """A probability: 0, 3 significant digits, or scientific below 1e-3; '—' if not finite."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    v = float(v)
    if v == 0:
        return "0"
    return f"{v:.3g}" if v >= 1e-3 else f"{v:.2e}"


def _p_fmt(*extra) -> dict:
    """A table's formatters: the probability columns (and ``extra``) by :func:`fmt_p`."""
    return {c: fmt_p for c in ("p_hat", "ci_lo", "ci_hi", "upper", *extra)}


def _axes_text(axes, values) -> str:
    """``K1 = 0.004, K2 = 6``: the grid-axis values of a cell or an engagement."""
    return ", ".join(f"{axis_name(a)} = {rp.fmt_value(values[a])}" for a in axes if a in values)


def _failures(k) -> str:
    """``1 failure``, ``3 failures``."""
    return f"{int(k)} failure{'' if int(k) == 1 else 's'}"


def _axes_note(axes, values) -> str:
    """`` (K1 = 0.004, K2 = 6)``, or '' without grid axes."""
    text = _axes_text(axes, values)
    return f" ({text})" if text else ""


# ====================================================================== the verdict

def _rate_item(s: ReportSummary) -> str:
    o, pct = s.overall, rp.fmt_level(s.options.confidence)
    head = (f"**Failure rate {fmt_p(o['p_hat'])}**: {o['k']} of {o['n']} engagements failed "
            f"(failures = violations + non-finite = {o['n_violated']} + {o['n_nonfinite']}); ")
    if o.get("method") == "none":
        return head + f"no interval ({o['interval_note']})."
    return (head + f"two-sided {pct} interval [{fmt_p(o['ci_lo'])}, {fmt_p(o['ci_hi'])}], "
            f"one-sided {pct} upper bound **{fmt_p(o['upper'])}** (method: {o.get('method')}).")


def _recommend_item(s: ReportSummary) -> str:
    rec = s.recommendation
    cells = rec.recommended_cells
    if not cells:
        text = f"**No recommended gains**: {rec.rule}."
        return text + (f" {rec.holdout_note}." if rec.holdout_note else "")
    top = rec.ranked.loc[rec.ranked["cell"] == cells[0]].iloc[0]
    text = (f"**Recommended gains**: {_gains(rec, cells[0])}, {_failures(top['k'])} in "
            f"{int(top['n'])}, upper bound {fmt_p(top['upper'])} (chosen on the same samples: "
            "optimistic)")
    if isinstance(s.holdout, Failed):
        text += f"; the hold-out run failed ({s.holdout.error})"
    elif pd.notna(top.get("holdout n", math.nan)):
        text += (f"; **hold-out** ({int(top['holdout n'])} fresh samples): "
                 f"{_failures(top['holdout k'])}, upper bound {fmt_p(top['holdout upper'])}")
    else:
        text += "; no hold-out check (`--holdout N`)"
    if len(cells) > 1:
        text += ". Also recommended: " + "; ".join(_gains(rec, c) for c in cells[1:])
    if rec.holdout_note:
        text += f". {rec.holdout_note[0].upper()}{rec.holdout_note[1:]}"
    if rec.next_command:
        text += (f". The bound {fmt_p(rec.bound)} does not reach the target "
                 f"{s.options.target_p:g}: certify it with the command below")
    return text + "."


def _gains(rec, cell) -> str:
    """``K1 = 0.006, K2 = 40 (cell 23)``: a recommended cell by its gains."""
    g = ", ".join(f"{k} = {rp.fmt_value(v)}" for k, v in rec.gains(cell).items())
    return f"{g} (cell {int(cell)})" if g else f"cell {int(cell)}"


def _ss_item(s: ReportSummary) -> str:
    f, ne = s.ss.get("fractions") or {}, s.ss.get("not_evaluated", 0)
    apart = (f" ({ne} finite engagement(s) not evaluated: empty ε_ss window, "
             "ss_fraction × n_steps < 1)") if ne else ""
    if not f.get("printed_defined"):
        return f"**Steady-state bound**: not evaluated (no defined bound or no ε_ss){apart}."
    text = "**Steady-state bound**: "
    if f["both_defined"]:
        text += (f"of the {f['both_defined']} finite engagements where both bounds are defined, "
                 f"the printed bound holds in {f['printed_holds_both']:.1%} and the corrected "
                 f"bound in {f['corrected_holds_both']:.1%}; ")
    return text + (f"the printed bound alone holds in {f['printed_holds']:.1%} of the "
                   f"{f['printed_defined']} where it is defined{apart}.")


def _verdicts_item(s: ReportSummary) -> str | None:
    """How the verdicts were decided: converged (with the convergence subsample's bound)
    or not (``--no-refine``), from :func:`jaxguide.study.runner.verdict_summary`."""
    v = s.verdicts
    if not v:
        return None
    src, n = v["verdict_sources"], len(s.df)
    if src.get("unrefined"):
        return (f"**Verdicts unconverged**: the sweep ran with `--no-refine`; {src['unrefined']} of "
                f"{n} engagements were decided by one step that does not resolve their dynamics, "
                "so their verdicts may be the integrator's, not the guidance law's.")
    refined = sum(c for k, c in src.items() if k not in ("step", "unrefined"))
    text = (f"**Verdicts converged**: {refined} of {n} engagements re-simulated at finer steps "
            f"until their verdicts agreed ({src.get('unconverged', 0)} did not by dt/256)")
    if v["check_n"]:
        text += (f"; {v['check_changed']} of {v['check_n']} randomly sampled verdicts changed at "
                 f"dt/10 in float64, ≤ {fmt_p(v['check_upper'])} at "
                 f"{rp.fmt_level(v['check_confidence'])}")
    return text + "."


def _worst_item(s: ReportSummary) -> tuple[str | None, list[str]]:
    groups = [g for g in s.worst.groups if g.records]
    if not groups or groups[0].title != WORST_TITLE:
        return None, []
    rec = groups[0].records[0]
    kind = "violation" if rec["status"] == "violated" else "closest call, no violation"
    return (f"**Worst engagement** (the worst {kind} by margin among finite engagements): id "
            f"{rec['id']} (cell {rec['cell']}, margin_min {rp.fmt_value(rec['margin_min'])} m); "
            "re-run it with the command below."), [rec["command"]]


def _nonfinite_item(s: ReportSummary) -> str | None:
    """The numerical failures, apart from the worst engagement, with the first one's cause."""
    groups = [g for g in s.worst.groups if g.title == NONFINITE_TITLE and g.records]
    nf = s.overall.get("n_nonfinite", 0)
    if not nf:
        return None
    first = groups[0].records[0] if groups else None
    cause = f"; the first (id {first['id']}): {first['cause']}" if first else ""
    return (f"**Numerical failures**: {nf} of {s.overall['n']} engagements became non-finite "
            f"(counted as failures above; their metrics stop at the flag and rank nothing){cause}.")


def _warnings(s: ReportSummary) -> list[str]:
    out, df = [], s.df
    if not s.certification.get("certifiable", True):
        out.append(f"Warning: {s.certification['note']}.")
    if "k2_condition_met" in df and len(df):
        bad = ~df["k2_condition_met"].astype(bool)
        if bad.any():
            n_cells = df.loc[bad, "cell"].nunique() if "cell" in df else 1
            out.append(f"Warning: {K2_CONDITION} is not met in {int(bad.sum())} of {len(df)} "
                       f"engagements ({n_cells} cell(s); Δ̄ up to {s.k2_threshold:.3g} m/s²): "
                       "the barrier guarantee is not proven there.")
    if s.verdicts.get("check_warning"):
        out.append(f"Warning: the convergence check's bound on changed verdicts, "
                   f"{fmt_p(s.verdicts['check_upper'])}, exceeds the "
                   f"{fmt_p(CHECK_TOLERANCE)} tolerance: refine the step (sim.dt) and re-run.")
    errors = [("re-simulation", s.worst.rerun_error)]
    errors += [(what, sec.error) for what, sec in (("hold-out", s.holdout),
                                                    ("gain sensitivities", s.sensitivities))
               if isinstance(sec, Failed)]
    out += [f"Warning: the {what} failed ({err})." for what, err in errors if err is not None]
    return out


def _per_cell(cells: pd.DataFrame) -> str:
    """``400`` when every cell has 400 engagements, else ``380 to 400``."""
    n = pd.to_numeric(cells["n"], errors="coerce") if len(cells) else pd.Series([0])
    lo, hi = int(n.min()), int(n.max())
    return f"{lo}" if lo == hi else f"{lo} to {hi}"


def _verdict(doc: Doc, s: ReportSummary) -> None:
    """The box at the top: what a reader can act on in ten seconds."""
    run = s.run
    desc = run.study.get("description") if isinstance(run.study, dict) else None
    axes = ", ".join(f"`{a}`" for a in run.axes) or "no grid axis"
    study = (f"**Study** `{run.name}`{f' ({desc})' if desc else ''}: {len(s.df)} engagements in "
             f"{len(s.cells)} grid cell(s) over {axes}, {_per_cell(s.cells)} per cell.")
    worst, code = _worst_item(s)
    items = [study, _rate_item(s), _verdicts_item(s), report_regions.summary_item(s),
             _recommend_item(s), report_tolerance.summary_item(s), _ss_item(s), worst,
             _nonfinite_item(s)]
    if s.recommendation.next_command:
        code = [s.recommendation.next_command, *code]
    doc.summary([i for i in items if i], _warnings(s), code)


# ====================================================================== study, overall, cells

def _study_section(doc: Doc, s: ReportSummary) -> None:
    run = s.run
    doc.h(1, "Study and provenance", collapsed=True)
    doc.p(f"Run directory: `{run.dir}`. Engagements: **{len(s.df)}** in **{len(s.cells)}** grid "
          f"cell(s); grid axes: {', '.join(f'`{a}`' for a in run.axes) or 'none'}.")
    doc.table(s.provenance)
    if run.study:
        doc.p("Study file (`study.toml`):")
        doc.code(s.study_text, lang="toml")


def _overall_section(doc: Doc, s: ReportSummary) -> None:
    pct, o, cert = rp.fmt_level(s.options.confidence), s.overall, s.certification
    doc.h(1, "Violation probability")
    how = ("exact (Clopper–Pearson)" if o.get("method") == "clopper-pearson"
           else f"`{o.get('method')}` ({o.get('interval_note')})")
    doc.p(f"Definition: {FAILURE_NOTE}. Intervals are {how}: two-sided "
          f"{pct}, and the one-sided {pct} upper bound. The overall figure pools all cells "
          "(an engagement drawn uniformly from the grid), so it describes the study, not one gain.")
    orow = dict(scope="overall", n=o["n"], failures=o["k"], violated=o["n_violated"],
                nonfinite=o["n_nonfinite"], rate=o["p_hat"],
                **{f"two-sided {pct} CI": f"[{fmt_p(o['ci_lo'])}, {fmt_p(o['ci_hi'])}]",
                   f"one-sided {pct} upper": o["upper"]})
    if s.zero_failure_upper is not None:
        orow["1 − β^(1/n)"] = s.zero_failure_upper
        orow["rule of three 3/n"] = o["rule_of_three"]
    doc.table(pd.DataFrame([orow]), fmt=_p_fmt("rate", f"one-sided {pct} upper", "1 − β^(1/n)",
                                               "rule of three 3/n"))
    if not cert.get("certifiable", True):
        doc.p(f"**No certification claim**: {cert['note']}.")
        return
    doc.p(f"To certify a violation probability below **{cert['target_p']:g}** at {pct} confidence with "
          f"zero failures needs n = ⌈ln β / ln(1 − ε_p)⌉ = **{cert['zero_failure_samples']}** "
          f"engagements per configuration (β = {1 - s.options.confidence:.3g}). This run has "
          f"{cert['samples_per_cell']} per cell (fewest); {cert['cells_meeting']} cell(s) meet it.")
    doc.table(s.certify_table)


def _cells_section(doc: Doc, s: ReportSummary) -> None:
    pct, cells = rp.fmt_level(s.options.confidence), s.cells
    doc.h(2, "Per grid cell")
    doc.p(f"k = failures, p_hat = k/n, [ci_lo, ci_hi] two-sided {pct}, upper = one-sided "
          f"{pct}, both by the `method` column (clopper-pearson: exact, for k = 0 upper = "
          f"1 − β^(1/n); replicate-t / clopper-pearson-pooled / none: non-i.i.d. design, see "
          f"the interval_note in summary.json), rule_of_three = 3/n (i.i.d., k = 0 only); margins, "
          "ε_ss in m; ε_ss over finite engagements; margin_worst = −∞ if a cell has a non-finite "
          "engagement (a numerical failure: its metrics stop updating at the flag); `*_tol`: "
          "the tolerance bounds (their section), `tol_note` says where one is undefined.")
    doc.table(with_axes(cells, CELL_COLUMNS, s.run.axes), fmt=_p_fmt("rule_of_three"))
    doc.p(f"Every column of every cell: the full table below (collapsed) and `{CELLS_CSV}` "
          "beside this report.")
    doc.table(cells, fmt=_p_fmt("rule_of_three"), collapsed=f"Full per-cell table "
              f"({len(cells.columns)} columns; also `{CELLS_CSV}`)")


# ====================================================================== grid maps

def conv_caption(conv_note: str) -> str:
    """The convergence-time map's caption, from the definition the report prints
    (``conv_note``: streamed for every engagement, or re-simulated per cell) and the colours
    :func:`jaxguide.analysis.report_plots.plot_grid_metric` gives ∞ and NaN."""
    scope = conv_note.split(",", 1)[0].removeprefix("for ")
    return (f"Median convergence time per cell, over {scope}; ∞ (the darkest colour, the "
            "scale's top end): the cell's median engagement never settles; grey: not computed.")


def _grid_specs(cells: pd.DataFrame, conv_note: str = "") -> list:
    """(figure name, column, label, plot keywords, caption) of the per-cell maps (drawn where
    the column has a value)."""
    margins = pd.to_numeric(cells.get("margin_worst", pd.Series(dtype=float)),
                            errors="coerce").to_numpy(float)
    span = float(np.max(margins[np.isfinite(margins)], initial=1.0))   # of the colour scale (m)
    return [
        ("grid_margin", "margin_worst", "worst margin min(b − ε, ε + a) (m)",
         dict(cmap="RdYlGn", center=0.0, vmin=-span, vmax=span, hline=0.0, hline_label="boundary"),
         "Worst margin in each cell (≤ 0: some engagement violated the safe set; the colour "
         "scale is clipped, the text gives the value; −∞: a non-finite engagement)."),
        ("grid_eps_ss_median", "eps_ss_median", r"median $\epsilon_{ss}$ (m)",
         dict(cmap="viridis", text="{eps_ss_median:.2g}\nvs {ss_bound_printed_med:.2g}",
              refs=SS_REFS),
         "Median steady-state error per cell; the text gives it beside the printed bound "
         "(median over the cell)."),
        ("grid_eps_ss_p95", "eps_ss_p95", r"95th-percentile $\epsilon_{ss}$ (m)",
         dict(cmap="viridis", text="{eps_ss_p95:.2g}\nvs {ss_bound_printed_med:.2g}",
              refs=SS_REFS),
         "95th percentile of the steady-state error per cell, beside the printed bound."),
        ("grid_ss_ratio", "ss_ratio_log10", r"log$_{10}$(p95 $\epsilon_{ss}$ / printed bound)",
         dict(cmap="coolwarm", center=0.0),
         "Ratio of the 95th-percentile ε_ss to the printed bound (log10; > 0: "
         "the bound is exceeded by at least 5 % of the cell). Grey: bound 0 or ε_ss 0."),
        ("grid_effort", "effort_median", EFFORT_LABEL, dict(cmap="magma_r"),
         f"Median control effort per cell: {EFFORT_TEXT}."),
        ("grid_t_conv", "t_conv_median", "median convergence time (s)", dict(cmap="viridis_r"),
         conv_caption(conv_note)),
    ]


def _grid_section(doc: Doc, s: ReportSummary) -> None:
    doc.h(1, "Grid maps")
    if s.pool_note:
        doc.p(s.pool_note)
    axes, cells = s.figure_axes, s.figure_cells.copy()
    if axes:
        doc.p("Main grid axes: " + ", ".join(f"`{a}`" for a in axes[:2])
              + (f"; one panel per value of `{axes[2]}`" if len(axes) > 2 else "") + ".")
    doc.figure("grid_violation", f"Violation probability per cell: observed k/n and the exact "
               f"one-sided {rp.fmt_level(s.options.confidence)} upper bound (Clopper–Pearson).",
               rp.plot_violation_grid, s.figure_cells, axes, confidence=s.options.confidence)
    if {"eps_ss_p95", "ss_bound_printed_med"} <= set(cells):
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = cells["eps_ss_p95"] / cells["ss_bound_printed_med"]
        cells["ss_ratio_log10"] = np.log10(ratio.where(ratio > 0))
    for name, col, label, kw, caption in _grid_specs(cells, s.conv_note):
        if col in cells and cells[col].notna().any():
            doc.figure(name, caption, rp.plot_grid_metric, cells, axes, col, label=label, **kw)


# ====================================================================== sensitivities

def _sensitivity_section(doc: Doc, s: ReportSummary) -> None:
    doc.h(1, "Gain sensitivities")
    sens = s.sensitivities
    if isinstance(sens, NotDefined):
        doc.p(f"Not computed: {sens.reason}.")
        return
    if isinstance(sens, Failed):
        doc.p(f"**Gain sensitivities failed** ({sens.error}); the rest of the report "
              "is unaffected.")
        return
    which = "top recommended" if sens.recommended_cell else "no recommended cell: the first"
    where = f"cell {sens.cell} ({which})" if sens.cell is not None else "the run's only cell"
    doc.p(f"Derivatives of the worst margin `margin_min`, the soft margin (soft-min, "
          f"T = {sens.temperature:g} m) and `eps_ss` with respect to the gains and bounds, by "
          "automatic differentiation through the simulator (forward mode, `jax.jacfwd`; "
          f"float64), for engagement {sens.id} of {where}{_axes_note(s.run.axes, sens.axis_values)}, "
          f"over the first {sens.tf:g} s of flight (the run's dt = {sens.dt:g} s; `eps_ss` is the "
          f"mean |ε| over the last {sens.ss_fraction:.0%} of that shortened run). `FD check`: "
          "central finite differences (relative step 1e-5); `FD rel. error` is the larger relative "
          "error of the two derivatives, `ok` if each agrees within 1 % (or 1e-6 absolute). "
          "`margin_min` is a minimum over time: its derivative is that of the argmin sample.")
    for n in sens.notes:
        doc.p(n)
    # With the exact sign (phi = 0) the law is discontinuous: a finite difference across a
    # switch measures a jump, not a derivative, so disagreement is "not defined", not an alarm.
    undefined = "not defined (φ = 0)" if sens.phi == 0.0 else "differs"
    doc.table(sens.table[["parameter", "value", "d margin_min/dθ", "d eps_ss/dθ",
                          "d soft margin/dθ", "FD rel. error", "FD check"]],
              fmt={"FD check": lambda v: undefined if v == "differs" else v})


# ====================================================================== distributions, ε_ss

#: The results columns the distribution figures read (a figure's recipe is pickled for a
#: helper process: the whole results table would be copied once per figure).
DISTRIBUTION_COLUMNS = ("eps_min", "eps_max", "a", "b", "nonfinite", "margin_min", "eps_ss",
                        "ss_bound_printed", "ss_bound_corrected")


def _distribution_columns(df: pd.DataFrame) -> pd.DataFrame:
    return df[[c for c in DISTRIBUTION_COLUMNS if c in df]]


def _distribution_section(doc: Doc, s: ReportSummary) -> None:
    doc.h(1, "Distributions over all engagements")
    doc.figure("ecdf_eps", "Empirical CDFs of ε_min and ε_max over each engagement; dashed "
               "lines at −a and b (the safe set).", dp.plot_eps_ecdf, _distribution_columns(s.df))
    doc.figure("margin_hist", "Histogram of the worst margin min over time of "
               "min(b − ε, ε + a); ≤ 0 m is a violation (log counts).", dp.plot_margin_hist,
               _distribution_columns(s.df))


def _cell_list(cell_ids, cells: pd.DataFrame, axes, frac_col: str | None = None) -> str:
    sub = cells[cells["cell"].isin(cell_ids)]
    if frac_col in sub:
        sub = sub.sort_values(frac_col)
    parts = []
    for _, r in sub.head(40).iterrows():
        vals = _axes_text(axes, r)
        if frac_col in r and pd.notna(r[frac_col]):
            vals += f"{': ' if vals else ''}holds in {r[frac_col]:.0%}"
        parts.append(f"cell {int(r['cell'])}" + (f" ({vals})" if vals else ""))
    more = len(sub) - 40
    return "; ".join(parts) + (f"; … and {more} more" if more > 0 else "") + "."


def _ss_section(doc: Doc, s: ReportSummary) -> None:
    ss, window, cells, axes = s.ss, s.window, s.cells, s.run.axes
    doc.h(1, "Steady-state bound verdict")
    doc.p("The paper's bound (|Δ| / (max(a, b)² K1 K2))^(1/3) (printed) and the corrected bound "
          "(`jaxguide.model.theory.ss_bound_corrected`: sliding residual of the sampled sign or the "
          "boundary layer, min(a, b) instead of max(a, b); undefined where |Δ| ≥ K2 or no "
          "equilibrium exists), checked against ε_ss = mean |ε| over the final window, among "
          "finite engagements where the bound is defined (violated engagements included: the "
          "claim is about the steady state).")
    pctf = lambda v: f"{v:.1%}" if v == v else "—"  # noqa: E731
    doc.table(pd.DataFrame(ss["table"]), fmt={"fraction holds": pctf, "fraction holds there": pctf})
    if window is not None:
        doc.p(f"`reached before window`: engagements whose estimated reaching phase "
              f"|α(ε(0))| / (K2 − sup|Δ|) ends before the ε_ss window starts (t = {window:g} s); "
              f"{ss['not_reached']} finite engagement(s) are still reaching the sliding surface "
              "then (large K1 and ε(0) give |α(ε(0))| of 10²–10³ m/s, closed at only K2 − |Δ| "
              "m/s²), so their ε_ss is not a steady-state error.")
    for label in ("printed", "corrected"):
        bad = ss[f"{label}_fail_cells"]
        if bad:
            doc.p(f"Cells where the **{label}** bound fails in some engagement ({len(bad)} of "
                  f"{len(cells)}, worst first): " + _cell_list(bad, cells, axes, f"ss_{label}_holds"))
        elif ss["table"]:
            doc.p(f"The {label} bound holds in every engagement of every cell (where defined).")
    if ss.get("zero_bound"):
        doc.p(f"{ss['zero_bound']} engagement(s) have a printed bound of 0 (|Δ| = 0: no target "
              "acceleration and no disturbance); any nonzero ε_ss (e.g. from chattering of the "
              "exact sign at a fixed step) then counts as a failure of that bound.")
    if ss.get("corrected_undefined"):
        doc.p(f"The corrected bound is undefined (no sliding mode, |Δ| ≥ K2, or no quasi-static "
              f"equilibrium inside the safe set) for {ss['corrected_undefined']} finite "
              "engagement(s); they are left out of its fraction.")
    doc.figure("ss_scatter", "Measured ε_ss against the predicted bound (log–log). Points "
               "above y = x break the bound.", dp.plot_ss_scatter, _distribution_columns(s.df))


# ====================================================================== worst engagements

def _worst_figures(doc: Doc, s: ReportSummary, group, number: int, plotted: set) -> None:
    """Per engagement the range error and the 3D paths (once each), then an overlay."""
    overlay = []
    for rec, (idx, row) in zip(group.records, group.rows.iterrows()):
        traj = s.worst.trajectories[idx]
        margin = rp.fmt_value(rec["margin_min"])
        overlay.append((f"id {rec['id']} ({rec['status']}, margin {margin} m)", traj))
        if rec["id"] in plotted:
            continue
        plotted.add(rec["id"])
        label = f"id {rec['id']}{_axes_note(s.run.axes, row)}"
        doc.h(3, f"Engagement {rec['id']} (cell {rec['cell']}, {rec['status']})")
        doc.figure(f"worst_{rec['id']}_errors", f"Engagement {rec['id']}: range error with "
                   "−a and b, and speed error.", plots.plot_errors, traj,
                   (float(row["a"]), float(row["b"])), title=label)
        doc.figure(f"worst_{rec['id']}_traj3d", f"Engagement {rec['id']}: 3D trajectories of "
                   "pursuer and target.", plots.plot_trajectory_3d, traj, title=label)
    a, b = (float(u[0]) if len(u := group.rows[c].unique()) == 1 else None for c in ("a", "b"))
    doc.figure(f"worst_overlay_{number}", f"Range error of the worst engagements "
               f"({group.title}), overlaid.", dp.plot_error_overlay, overlay, a, b)


def _worst_section(doc: Doc, s: ReportSummary) -> None:
    worst = s.worst
    doc.h(1, "Worst engagements")
    if not worst.groups:
        doc.p("No engagements.")
        return
    if worst.rerun_error is not None:
        doc.p(f"**Re-simulation failed** ({worst.rerun_error}): no trajectories. A run "
              "written by an older jaxguide may lack input columns the current code needs.")
    plotted: set = set()
    for number, group in enumerate(worst.groups, start=1):
        doc.h(2, f"Worst {len(group.rows)}: {group.title}")
        doc.table(group.table)
        resimulated = worst.resimulated and group.title == WORST_TITLE
        if group.title == NONFINITE_TITLE:
            doc.p("Numerical failures: the state was flagged non-finite and the streamed metrics "
                  "stopped updating there, so their margins rank nothing and no figure is drawn "
                  "(a blow-up's scale hides the law); `cause` says why where the step explains it.")
        if resimulated:
            n_bad = group.n_differ
            doc.p("`rerun margin_min`: the engagement re-simulated for this report (same "
                  "parameters and key, trajectory recorded); it should equal `margin_min`."
                  + (f" **{n_bad} of {len(group.table)} differ by more than 0.1 %**: the code, "
                     "precision or CPU code generation differs from the run's, and the sliding "
                     "mode amplifies rounding; the plots show the re-simulation." if n_bad else ""))
        doc.p("Re-run one exactly (same parameters, same key; full trajectory, figures and a "
              "comparison with the stored metrics) with:")
        doc.code("\n".join(rec["command"] for rec in group.records))
        if resimulated:
            _worst_figures(doc, s, group, number, plotted)


# ====================================================================== recommendation, hold-out

def objective_labels(confidence: float) -> dict:
    """The recommendation's objectives (:data:`jaxguide.analysis.cells.OBJECTIVES`) as the report
    names them, the upper bound at the run's confidence."""
    pct, share = rp.fmt_level(confidence), f"{tolerance.PROPORTION:.0%}"
    return {"upper": f"violation probability, one-sided {pct} upper bound (↓)",
            "margin_tol": f"margin min(b − ε, ε + a) that {share} of engagements keep, {pct} "
                          "lower tolerance bound (m, ↑)",
            "effort_tol": f"effort ∫J dt of {share} of engagements, {pct} upper tolerance bound (↓)",
            "t_conv_tol": f"time by which {share} of engagements settle, {pct} upper tolerance "
                          "bound (s; ∞ if too many never settle; ↓)",
            "margin_worst": "worst margin min(b − ε, ε + a) over the cell (m, ↑)",
            "effort_median": f"median effort ({EFFORT_TEXT}; ↓)",
            "t_conv_p90": "90th-percentile convergence time (s; ∞ if > 10 % never settle; ↓)"}


def _recommend_section(doc: Doc, s: ReportSummary) -> None:
    rec, cells, labels = s.recommendation, s.cells, objective_labels(s.options.confidence)
    doc.h(1, "Gain recommendation")
    doc.p("Pareto set of grid cells over: " + "; ".join(labels[c] for c in rec.used)
          + f". Convergence time: {s.conv_note}.")
    doc.p("**Chosen on the same samples that rate it**: the intervals of these cells are "
          "optimistic (selection bias). Use `--holdout N` for an independent check.")
    doc.p(f"**Recommended**: {rec.rule}, ranked by upper bound, then convergence time, margin "
          "and effort, each by its tolerance bound and then (ties, or the bound undefined in "
          "every cell) its point estimate (the order of the table); a cell with a failure in "
          "its hold-out is not recommended. The rest of the Pareto set trades safety for "
          "effort or speed.")
    if rec.holdout_note:
        doc.p(f"**Hold-out**: {rec.holdout_note}.")
    doc.table(rec.table, fmt={"upper": fmt_p})
    if len(cells) > 1 and {"upper", "margin_worst"} <= set(cells):
        doc.figure("pareto", "Grid cells in the (upper bound, worst margin) plane; red: the "
                   "Pareto set over all objectives (so a red point may look dominated in this "
                   "projection).", rp.plot_pareto, cells, "upper", "margin_worst", mask=rec.mask,
                   x_label=labels["upper"], y_label=labels["margin_worst"])


def _holdout_section(doc: Doc, s: ReportSummary) -> None:
    doc.h(1, f"Hold-out check ({s.options.holdout} fresh samples per recommended cell)")
    if isinstance(s.holdout, Failed):
        doc.p(f"**Hold-out run failed** ({s.holdout.error}).")
        return
    doc.p(f"Independent samples (seed {s.holdout.seed}, not used to choose the cells; the same fresh "
          f"initial conditions for every cell, i.e. common random numbers). Exact intervals at "
          f"{rp.fmt_level(s.options.confidence)}; `upper (selection run)` is the bound the cell had "
          "in the run that chose it.")
    doc.table(s.holdout.table, fmt=_p_fmt("upper (selection run)"))


# ====================================================================== the document

def render(s: ReportSummary, figures: FigureFiles) -> Doc:
    """The report document of a summary (without the timing line: :func:`footer`): the
    verdict first, then the numbers and maps, provenance and the study file last (collapsed).
    Its figures go to ``figures`` (each drawn once: rendering again, e.g. once the
    re-simulations are in, draws only the new ones)."""
    doc = Doc(f"Safety report: {s.run.name}", figures)
    _verdict(doc, s)
    _overall_section(doc, s)
    _cells_section(doc, s)
    report_requirements.section(doc, s.requirements, rp.fmt_level(s.options.confidence),
                                _p_fmt())
    report_regions.section(doc, s)
    report_tolerance.section(doc, s)
    report_correlation.section(doc, s.correlation)   # only for a study with [correlation]
    _grid_section(doc, s)
    report_map.section(doc, s.run.dir)     # only when the run directory holds a map
    report_sensitivity.section(doc, s.sensitivity_indices)   # only for a sensitivity study
    _recommend_section(doc, s)
    if s.holdout is not None:
        _holdout_section(doc, s)
    _ss_section(doc, s)
    _worst_section(doc, s)
    if s.sensitivities is not None:
        _sensitivity_section(doc, s)
    _distribution_section(doc, s)
    _study_section(doc, s)
    return doc


def footer(doc: Doc, wall_s: float) -> None:
    """The last line: how long the report took, and the versions."""
    doc.footer = (f"Report generated in {wall_s:.1f} s by jaxguide "
                  f"{__version__} (Python {platform.python_version()}).")

