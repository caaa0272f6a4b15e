"""Figures over the engagements of a run (the columns of the sweep's ``results.parquet``): ε CDFs,
the margin histogram, ε_ss against its bounds, the range errors of the worst engagements.  Built
like :mod:`jaxguide.analysis.report_plots`; non-finite engagements are left out of the
distributions and counted in the title."""

from __future__ import annotations

import math
from collections.abc import Sequence

import matplotlib as mpl
import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from jaxguide.analysis.cells import nonfinite_mask
from jaxguide.analysis.plots import _bound_lines, _empty, _finish, _num, _styled, fixed_figure
from jaxguide.analysis.stats import ecdf


def finite_rows(df: pd.DataFrame) -> tuple[pd.DataFrame, int]:
    """Rows whose state stayed finite (``nonfinite`` False), and how many were dropped: a
    non-finite engagement's streamed metrics stop updating where its state is flagged (often
    astronomically large by then), so distributions leave it out."""
    bad = nonfinite_mask(df)
    return df[~bad], int(bad.sum())


def _dropped_note(n: int) -> str:
    return f" ({n} non-finite engagement{'s' if n != 1 else ''} left out)" if n else ""


def _constant(df: pd.DataFrame, col: str) -> float | None:
    """The one finite value of a column (a bound that is not swept), else None."""
    values = np.unique(_num(df[col])) if col in df else np.array([])
    values = values[np.isfinite(values)]
    return float(values[0]) if values.size == 1 else None


@_styled
def plot_eps_ecdf(df: pd.DataFrame, a: float | None = None, b: float | None = None,
                  title: str | None = None, path=None) -> Figure:
    """Empirical CDFs of ``eps_min`` and ``eps_max`` with −a and b marked; if the bounds differ
    between engagements (a swept bound), of ε_min/a and ε_max/b with the bounds at −1 and +1."""
    fig, ((ax1, ax2),) = fixed_figure(10.5, 4.4, 1, 2, top=0.75, wgap=0.6)   # same y: one label
    a = _constant(df, "a") if a is None else a
    b = _constant(df, "b") if b is None else b
    normalized = (a is None or b is None) and "a" in df and "b" in df
    df, dropped = finite_rows(df)
    if not len(df):
        _empty(ax1, "no engagements")
        return _empty(ax2, "no engagements", path)
    lo, hi = _num(df["eps_min"]), _num(df["eps_max"])
    if normalized:
        lo, hi, a, b = lo / _num(df["a"]), hi / _num(df["b"]), 1.0, 1.0
    per_a, per_b, unit = ("/a", "/b", "") if normalized else ("", "", " m")
    for ax, vals, name, mark, mark_name, colour in (
            (ax1, lo, r"$\epsilon_{min}$" + per_a, None if a is None else -a, "−a", "tab:red"),
            (ax2, hi, r"$\epsilon_{max}$" + per_b, b, "b", "k")):
        x, F = ecdf(vals)
        if x.size:
            ax.step(np.concatenate([[x[0]], x]), np.concatenate([[0.0], F]), where="post",
                    color="tab:blue", lw=1.5, label=f"ECDF (n = {x.size})")
        else:
            _empty(ax, "no finite values")
        if mark is not None:
            ax.axvline(mark, color=colour, ls="--", lw=1.3, label=f"{mark_name} = {mark:g}{unit}")
        ax.set_xlabel(name + ("" if normalized else " (m)"))
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(loc="best")
        nbad = int(np.sum(~np.isfinite(vals)))
        ax.set_title(name + (f" ({nbad} non-finite left out)" if nbad else ""))
    ax1.set_ylabel("fraction of engagements ≤ x")
    fig.suptitle((title or "extremes of the range error ε over each engagement") + _dropped_note(dropped))
    return _finish(fig, path)


@_styled
def plot_margin_hist(df: pd.DataFrame, bins: int = 40, title: str | None = None,
                     path=None) -> Figure:
    """Histogram of ``margin_min`` = min over time of min(b − ε, ε + a); ≤ 0 is a violation."""
    ax = fixed_figure(7.5, 4.4, bottom=0.65)[1][0, 0]
    df, dropped = finite_rows(df)
    v = _num(df["margin_min"]) if len(df) else np.array([])
    fin = v[np.isfinite(v)]
    if not fin.size:
        return _empty(ax, "no finite margin_min", path)
    lo, hi = float(fin.min()), float(fin.max())
    if hi - lo < 1e-9:
        lo, hi = lo - 0.5, hi + 0.5
    edges = np.linspace(lo, hi, bins + 1)
    ok, bad = fin[fin > 0], fin[fin <= 0]
    ax.hist(ok, bins=edges, color="tab:blue", alpha=0.85, label=f"safe ({ok.size})")
    if bad.size:
        ax.hist(bad, bins=edges, color="tab:red", alpha=0.85, label=f"violated ({bad.size})")
    if lo <= 0 <= hi or bad.size:
        ax.axvline(0.0, color="tab:red", ls="--", lw=1.2, label="boundary (margin 0)")
    ax.set_yscale("log")
    ax.set_xlabel("worst margin to the safe-set boundary, min(b − ε, ε + a) (m)")
    ax.set_ylabel("engagements")
    ax.set_title((title or "distribution of the worst margin")
                 + _dropped_note(dropped + int(v.size - fin.size)))
    ax.grid(alpha=0.3)
    ax.legend(loc="best")
    return _finish(ax.figure, path)


@_styled
def plot_ss_scatter(df: pd.DataFrame, bound_cols: Sequence[tuple[str, str]] = (
        ("ss_bound_printed", "printed bound"), ("ss_bound_corrected", "corrected bound")),
        title: str | None = None, floor: float | None = None, path=None) -> Figure:
    """Measured ``eps_ss`` against the predicted steady-state bound (log–log) with y = x.

    Points above the diagonal break the bound.  Zero or negative values (e.g. a bound of 0 when
    Δ = 0) cannot sit on a log axis: they are drawn at ``floor`` (default: half the smallest
    positive value) with a hollow marker and counted in the legend.  Non-finite engagements are
    left out; an undefined (NaN) bound leaves the point out of that series.
    """
    ax = fixed_figure(6.8, 6.0, left=0.95, top=0.65)[1][0, 0]
    df, dropped = finite_rows(df)
    bounds = [(_num(df[col]), lab) for col, lab in bound_cols if col in df]
    if not len(df) or "eps_ss" not in df or not bounds:
        return _empty(ax, "no eps_ss / bound columns", path)
    y = _num(df["eps_ss"])
    if floor is None:
        pos = np.concatenate([v[v > 0] for v in (y, *(x for x, _ in bounds))])
        floor = float(pos.min()) / 2 if pos.size else 1e-4
    shown = [np.maximum(y[np.isfinite(y)], floor)]
    for (x, lab), marker, colour in zip(bounds, "os^", ("tab:blue", "tab:orange", "tab:green")):
        ok = np.isfinite(x) & np.isfinite(y)
        xo, yo = x[ok], y[ok]
        at_floor = (xo <= floor) | (yo <= floor)
        frac = np.mean(yo <= xo) if ok.any() else math.nan
        xo, yo = np.maximum(xo, floor), np.maximum(yo, floor)
        ax.scatter(xo[~at_floor], yo[~at_floor], s=10, marker=marker, color=colour, alpha=0.5,
                   label=f"{lab}: holds in {frac:.1%} of {ok.sum()}")
        if at_floor.any():
            ax.scatter(xo[at_floor], yo[at_floor], s=22, marker=marker, facecolor="none", edgecolor=colour,
                       label=f"{lab}: {at_floor.sum()} at floor {floor:.2g} m (value ≤ 0)")
        shown.append(xo)
    shown = np.concatenate(shown)
    lo, hi = (float(shown.min()) / 2, float(shown.max()) * 2) if shown.size else (floor / 2, 2.0)
    ax.plot([lo, hi], [lo, hi], "k--", lw=1.0, label="y = x (bound met with equality)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(lo, hi)
    ax.set_ylim(lo, hi)
    ax.set_xlabel("predicted steady-state bound (m)")
    ax.set_ylabel(r"measured $\epsilon_{ss}$ = mean $|\epsilon|$ over the last window (m)")
    ax.set_title((title or "steady-state error vs the predicted bound") + ("\n" if dropped else "")
                 + _dropped_note(dropped).strip())
    ax.grid(alpha=0.3, which="both")
    ax.legend(loc="upper left", fontsize=9)
    return _finish(ax.figure, path)


@_styled
def plot_error_overlay(runs: Sequence[tuple[str, pd.DataFrame]], a: float | None, b: float | None,
                       title: str | None = None, path=None) -> Figure:
    """ε(t) of several engagements in one panel, with −a and b (the worst cases); ``runs``:
    ``(label, trajectory table)`` pairs (columns ``t, eps``; :func:`jaxguide.sim.trajectory.to_frame`)."""
    ax = fixed_figure(9.0, 5.0)[1][0, 0]
    if not runs:
        return _empty(ax, "no engagements", path)
    colours = mpl.colormaps["tab10"]
    eps = [_num(tr["eps"]) for _, tr in runs]
    for i, ((lab, tr), e) in enumerate(zip(runs, eps)):
        ax.plot(_num(tr["t"]), e, lw=1.1, color=colours(i % 10), label=lab)
    _bound_lines(ax, a, b)
    eps = [e for e in eps if np.isfinite(e).any()]
    if eps:
        low, high = min(np.nanmin(e) for e in eps), max(np.nanmax(e) for e in eps)
        span = 3.0 * max(a or 0.0, b or 0.0, 1.0)
        lo, hi = max(min(low, -(a or 0.0)), -span), min(max(high, b or 0.0), span)
        pad = 0.08 * (hi - lo if hi > lo else 1.0)
        ax.set_ylim(lo - pad, hi + pad)
        if low < -span or high > span:
            ax.text(0.01, 0.02, f"y clipped to ±{span:g} m (diverging runs)", transform=ax.transAxes,
                    fontsize=9, color="0.3")
    ax.set_xlabel("t (s)")
    ax.set_ylabel(r"$\epsilon = r - r_d$ (m)")
    ax.set_title(title or "range error of the worst engagements")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=9, ncols=2)
    return _finish(ax.figure, path)
