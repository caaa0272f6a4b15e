"""Figures of per-cell results for the report and the notebooks: grid heatmaps, line and bar plots,
violation maps, Pareto, from a cell table (:func:`jaxguide.analysis.cells.cell_table`).  Like
:mod:`jaxguide.analysis.plots`, each builds a figure without pyplot, returns it and saves it when
given ``path``.  A single grid axis or none, NaN rows and an empty table are drawn, not raised."""

from __future__ import annotations

import math
import string
from collections.abc import Sequence

import matplotlib as mpl
import numpy as np
import pandas as pd
from matplotlib.colors import LogNorm, Normalize, TwoSlopeNorm
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from jaxguide.analysis.plots import _empty, _finish, _num, _styled, fixed_figure

# -------------------------------------------------------------- labels and units

#: symbol and unit of the quantities that appear as grid axes or metrics (keyed by the last dotted
#: component of a column name), in this order: gains, safe set, limits, initial conditions, target
#: and disturbance, timing, metrics.
QUANTITIES = {
    "K1": (r"$K_1$", r"m$^{-2}$ s$^{-1}$"), "K2": (r"$K_2$", r"m/s$^2$"), "K_v": (r"$K_v$", r"s$^{-1}$"),
    "w1": (r"$w_1$", ""), "w2": (r"$w_2$", ""), "phi": (r"$\phi$ (boundary layer)", "m/s"),
    "a": (r"$a$", "m"), "b": (r"$b$", "m"), "r_d": (r"$r_d$", "m"), "V_d": (r"$V_d$", "m/s"),
    "a_lat_max": (r"$a_{lat,max}$", r"m/s$^2$"), "a_r_max": (r"$a_{r,max}$", r"m/s$^2$"),
    "D_min": (r"$D_{min}$", ""),
    "r0": (r"$r_0$", "m"), "theta0": (r"$\theta_0$", "rad"), "psi0": (r"$\psi_0$", "rad"),
    "V_P0": (r"$V_P(0)$", "m/s"), "gamma_P0": (r"$\gamma_P(0)$", "rad"), "chi_P0": (r"$\chi_P(0)$", "rad"),
    "V_T0": (r"$V_T(0)$", "m/s"),
    "body_amax": (r"target $a_{max}$", r"m/s$^2$"), "rand_amp": (r"disturbance amplitude", r"m/s$^2$"),
    "amp": (r"disturbance amplitude", r"m/s$^2$"), "body_amax_scale": ("target maneuver scale", "×"),
    "sin_amp_scale": ("target sinusoid scale", "×"), "amp_scale": ("disturbance scale", "×"),
    "rand_amp_scale": ("random disturbance scale", "×"), "body_hold": ("maneuver hold time", "s"),
    "rand_hold": ("disturbance hold time", "s"), "omega": (r"disturbance $\omega$", "rad/s"),
    "guidance_period_steps": ("guidance period", "steps"), "guidance_dt": ("guidance period", "s"),
    "dt": (r"$\Delta t$", "s"),
    "eps_min": (r"$\epsilon_{min}$", "m"), "eps_max": (r"$\epsilon_{max}$", "m"),
    "eps_ss": (r"$\epsilon_{ss}$", "m"), "margin_min": ("worst margin", "m"),
    "effort": (r"effort $\int J\,dt$", r"m$^2$/s$^3$"), "t_conv": ("convergence time", "s"),
}


#: suffixes of a per-channel column (``disturbance.amp_gamma``) and how its label names the channel
_CHANNELS = {"_x": " [x]", "_y": " [y]", "_z": " [z]", "_r": " [r]", "_gamma": r", $\gamma$ channel",
             "_chi": r", $\chi$ channel"}


def axis_label(name: str) -> str:
    """'symbol (unit)' for a column name such as ``K1``, ``grid.K1``,
    ``grid.disturbance.amp_scale`` or ``disturbance.amp_gamma``; unknown names unchanged."""
    key = str(name).split(".")[-1]
    for suffix, channel in (("", ""), *_CHANNELS.items()):
        quantity = key[:len(key) - len(suffix)]
        if key.endswith(suffix) and quantity in QUANTITIES:
            sym, unit = QUANTITIES[quantity]
            return f"{sym}{channel} ({unit})" if unit else sym + channel
    return str(name).removeprefix("grid.")


def fmt_level(confidence: float) -> str:
    """A confidence level as the report writes it: 95%, 97.5%, 99.9% (``:.0%`` would round 0.999
    to 100%)."""
    return f"{100 * float(confidence):g}%"


def fmt_value(v) -> str:
    """Compact tick / cell text: 3 significant digits, NaN as '—'."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        return str(v)
    if not math.isfinite(f):
        return "—" if math.isnan(f) else ("∞" if f > 0 else "−∞")
    return f"{f:.3g}"


def _yerr(yv, lo, hi) -> np.ndarray:
    """Error bars (2, n) from interval limits: never negative, NaN as 0."""
    return np.nan_to_num(np.vstack([np.clip(yv - _num(lo), 0, None), np.clip(_num(hi) - yv, 0, None)]))


# -------------------------------------------------------------- grid views

def _norm(values, kind: str, vmin=None, vmax=None, center=None):
    """A colour scale from ``vmin`` to ``vmax``, by default over the finite values (the positive
    ones for ``kind`` "log"), diverging from ``center`` if given."""
    fin = values[np.isfinite(values)]
    if kind == "log":
        fin = fin[fin > 0]
    lo_default, hi_default = (float(fin.min()), float(fin.max())) if fin.size else (
        1e-3 if kind == "log" else 0.0, 1.0)
    lo = vmin if vmin is not None else lo_default
    hi = vmax if vmax is not None else hi_default
    if kind == "log":
        return LogNorm(lo, hi if hi > lo else lo * 10.0)
    if center is not None:
        return TwoSlopeNorm(vcenter=center, vmin=min(lo, center - 1e-9), vmax=max(hi, center + 1e-9))
    return Normalize(lo, hi) if hi > lo else Normalize(lo - 0.5, hi + 0.5)


class _CellText(string.Formatter):
    """A cell's annotation from a format string over its columns: ``{col}`` prints
    :func:`fmt_value`, a format spec formats the number (NaN as '—')."""

    def format_field(self, value, spec):
        try:
            f = float(value)
        except (TypeError, ValueError):
            return format(str(value), spec)
        return format(f, spec) if spec and not math.isnan(f) else fmt_value(f)


def _heatmap_axes(ax, cells: pd.DataFrame, x: str, y: str, value: str, norm, cmap, text: str | None):
    """Draw one heatmap panel of ``value`` over ``x`` × ``y``, each cell annotated with ``text``
    (a format string over the row's columns, else the value); returns the image (for a colorbar)."""
    cells = cells.dropna(subset=[x, y])
    xs, ys = np.sort(cells[x].unique()), np.sort(cells[y].unique())
    rows, cols = np.searchsorted(ys, cells[y]), np.searchsorted(xs, cells[x])
    Z = np.full((len(ys), len(xs)), np.nan)
    Z[rows, cols] = pd.to_numeric(cells[value], errors="coerce")
    cm = mpl.colormaps[cmap].with_extremes(bad="0.85")
    lo_c, hi_c = float(norm.vmin), float(norm.vmax)
    Z = np.where(np.isneginf(Z), lo_c - abs(lo_c) - 1.0, Z)   # −∞ → the "under" colour
    Z = np.where(np.isposinf(Z), hi_c + abs(hi_c) + 1.0, Z)
    Z = np.ma.masked_where(~(Z > 0) if isinstance(norm, LogNorm) else ~np.isfinite(Z), Z)
    im = ax.imshow(Z, origin="lower", aspect="auto", cmap=cm, norm=norm, interpolation="nearest")
    ax.set_xticks(range(len(xs)), [fmt_value(v) for v in xs], rotation=45 if len(xs) > 6 else 0)
    ax.set_yticks(range(len(ys)), [fmt_value(v) for v in ys])
    ax.set_xlabel(axis_label(x))
    ax.set_ylabel(axis_label(y))
    if text is not None and len(xs) * len(ys) <= 144:
        for i, j, rec in zip(rows, cols, cells.to_dict("records")):
            try:
                label = _CellText().format(text, **{str(k): v for k, v in rec.items()})
            except (KeyError, ValueError, IndexError):
                label = fmt_value(rec[value])
            # black text on light cells (the grey of a masked cell is light), white on dark ones
            red, green, blue, _ = cm(np.ma.masked if Z[i, j] is np.ma.masked else norm(Z[i, j]))
            dark = 0.299 * red + 0.587 * green + 0.114 * blue < 0.5     # luminance
            ax.text(j, i, label, ha="center", va="center", fontsize=9 if len(xs) <= 6 else 7,
                    color="white" if dark else "black")
    return im


def _slices(cells: pd.DataFrame, slice_by: str | None) -> list:
    """(cells, title) of each panel: one per value of the grid axis ``slice_by``, or all cells
    (also when there is no value: an empty table still gets its one panel)."""
    values = [] if slice_by is None else np.sort(cells[slice_by].dropna().unique())
    if not len(values):
        return [(cells, None)]
    return [(cells[cells[slice_by] == s], f"{axis_label(slice_by)} = {fmt_value(s)}") for s in values]


def _heatmaps(fig, rows, slices, x: str, y: str, panels, norm, cmap: str, label: str,
              extend: str = "neither", ax=None) -> None:
    """A row of heatmap panels per slice (:func:`_slices`), one per ``(value, text, title)`` of
    ``panels``, and their colorbar: in the right margin of a :func:`fixed_figure`, as tall as its
    axes, or, with ``ax`` (a caller's axes), taking its room from them."""
    for row, (sub, where) in zip(rows, slices):
        for panel, (value, text, title) in zip(row, panels):
            im = _heatmap_axes(panel, sub, x, y, value, norm, cmap, text)
            if title or where:
                panel.set_title("\n".join(t for t in (title, where) if t), fontsize=11)
    cax = None
    if ax is None:
        sp, w = fig.subplotpars, fig.get_figwidth()
        cax = fig.add_axes((sp.right + 0.2 / w, sp.bottom, 0.2 / w, sp.top - sp.bottom))
    fig.colorbar(im, cax=cax, ax=ax, shrink=0.9, extend=extend).set_label(label)


def _heatmap_figure(cells, x: str, w: float, h: float, nrow: int, ncol: int, title: bool,
                    panel_lines: int):
    """A :func:`fixed_figure` for heatmap panels over ``x``: a colorbar margin, room for a figure
    title, ``panel_lines`` lines of title above each panel and 45° tick labels (over 6 x values)."""
    rotated = 0.5 if x in cells and cells[x].nunique() > 6 else 0.0
    return fixed_figure(w, h, nrow, ncol, right=1.35, top=0.2 + 0.25 * title + 0.22 * panel_lines,
                        bottom=0.6 + rotated, hgap=0.5 + 0.22 * panel_lines + rotated)


@_styled
def plot_cell_heatmap(cells: pd.DataFrame, x: str, y: str, value: str, *, label: str,
                      title: str | None = None, cmap: str = "viridis", scale: str = "linear",
                      vmin=None, vmax=None, center=None, text: str | None = "{%s}",
                      slice_by: str | None = None, ax=None, path=None, figsize=None) -> Figure:
    """A per-cell value over two grid axes; a third, ``slice_by``, gives one panel per value.

    ``label``: the colorbar's, with units; ``scale``: "linear" or "log" (non-positive cells grey);
    ``center``: the centre of a diverging colour scale (e.g. 0 for margins); ``text``: each cell's
    annotation, a format string over its columns (``{col}``: 3 significant digits; default: the
    value; None: none); ``ax``: draw the first panel into this axes of the caller's figure.
    """
    slices = _slices(cells, slice_by)
    if ax is not None:
        fig, rows = ax.figure, [[ax]]
    else:
        ncol = min(len(slices), 3)
        nrow = math.ceil(len(slices) / ncol)
        fig, grid = _heatmap_figure(cells, x, *(figsize or (5.6 * ncol + 1.2, 4.6 * nrow)),
                                    nrow, ncol, bool(title), int(slice_by is not None))
        rows = grid.reshape(-1, 1)          # one panel per slice
        for extra in grid.ravel()[len(slices):]:
            extra.set_visible(False)
    if not len(cells) or value not in cells:
        return _empty(rows[0][0], f"no data for {value}", path)
    vals = np.asarray(cells[value], dtype=float)
    norm = _norm(vals, scale, vmin, vmax, center)
    text = "{" + value + "}" if text == "{%s}" else text
    under, over = bool(np.any(vals < norm.vmin)), bool(np.any(vals > norm.vmax))    # ±∞ included
    _heatmaps(fig, rows, slices, x, y, [(value, text, None)], norm, cmap, label,
              ("neither", "min", "max", "both")[under + 2 * over], ax)
    if title:
        fig.suptitle(title)
    return _finish(fig, path)


@_styled
def plot_cell_lines(cells: pd.DataFrame, x: str, value: str, *, label: str,
                    lo: str | None = None, hi: str | None = None,
                    title: str | None = None, logx: bool | None = None, logy: bool = False,
                    hline: float | None = None, hline_label: str | None = None,
                    refs: Sequence[tuple[str, str]] = (), ax=None, path=None,
                    line_label: str | None = None) -> Figure:
    """A per-cell value against one grid axis: ``lo``/``hi`` name interval columns (error bars),
    ``refs`` are ``(column, label)`` reference curves drawn dashed (e.g. a predicted bound);
    ``logx`` defaults to log when the axis is positive and spans over a factor 20.  ``label``
    names the y axis, ``line_label`` the line in the legend (default ``label``; say the interval's
    level there)."""
    if ax is None:
        ax = fixed_figure(7.5, 4.6)[1][0, 0]
    if not len(cells) or value not in cells:
        return _empty(ax, f"no data for {value}", path)
    srt = cells.sort_values(x)
    xv, yv = _num(srt[x]), _num(srt[value])
    if lo is not None and hi is not None:
        ax.errorbar(xv, yv, yerr=_yerr(yv, srt[lo], srt[hi]), marker="o", capsize=3, lw=1.4,
                    label=line_label or label)
    else:
        ax.plot(xv, yv, marker="o", lw=1.4, label=line_label or label)
    for (col, lab), colour in zip(refs, ("k", "tab:purple", "tab:brown")):
        if col in srt and srt[col].notna().any():
            ax.plot(_num(srt[x]), _num(srt[col]), ls="--", marker="x", color=colour, lw=1.1, label=lab)
    xs = _num(cells[x])
    if logx is None:
        lo_x, hi_x = (np.nanmin(xs), np.nanmax(xs)) if np.isfinite(xs).any() else (0.0, 0.0)
        logx = bool(lo_x > 0 and hi_x / lo_x > 20)
    if logx:
        ax.set_xscale("log")
    if logy:
        ax.set_yscale("symlog", linthresh=1e-4)
    if hline is not None:
        ax.axhline(hline, color="k", ls="--", lw=1.0, label=hline_label)
    ax.set_xlabel(axis_label(x))
    ax.set_ylabel(label)
    ax.grid(alpha=0.3)
    ax.legend(loc="best")
    if title:
        ax.set_title(title)
    return _finish(ax.figure, path)


@_styled
def plot_cell_bars(cells: pd.DataFrame, value: str, *, label: str, lo: str | None = None,
                   hi: str | None = None, title: str | None = None, bar_label: str | None = None,
                   ax=None, path=None) -> Figure:
    """A per-cell value as bars (a study without grid axes, or cells listed by id), with
    ``lo``/``hi`` interval columns as error bars; ``bar_label`` labels the bars in a legend."""
    if ax is None:
        ax = fixed_figure(max(4.0, 0.5 * len(cells) + 2.5), 4.2)[1][0, 0]
    if not len(cells) or value not in cells:
        return _empty(ax, f"no data for {value}", path)
    yv, xs = _num(cells[value]), np.arange(len(cells))
    yerr = _yerr(yv, cells[lo], cells[hi]) if lo is not None and hi is not None else None
    ax.bar(xs, np.nan_to_num(yv), yerr=yerr, capsize=4, color="tab:blue", alpha=0.8, label=bar_label)
    names = cells["cell"] if "cell" in cells else xs
    ax.set_xticks(xs, [str(c) for c in names])
    ax.set_xlabel("cell")
    ax.set_ylabel(label)
    ax.grid(alpha=0.3, axis="y")
    if title:
        ax.set_title(title)
    return _finish(ax.figure, path)


def plot_grid_metric(cells: pd.DataFrame, axes: Sequence[str], value: str, *, label: str,
                     lo: str | None = None, hi: str | None = None, title: str | None = None,
                     path=None, refs: Sequence[tuple[str, str]] = (), hline: float | None = None,
                     hline_label: str | None = None, line_label: str | None = None,
                     **heatmap_kw) -> Figure:
    """Dispatch on the number of grid axes: 0 → bars, 1 → line (``refs``: dashed reference
    curves; ``hline``: a horizontal line; ``line_label``: the bars' or line's legend entry, e.g.
    the level of the ``lo``/``hi`` interval), 2 → heatmap, 3 → one heatmap panel per value of
    the third axis.  (For more axes pass the marginal cell table over the first three;
    :func:`jaxguide.analysis.cells.cell_table` computes it.)"""
    axes = list(axes)
    if len(axes) == 0:
        return plot_cell_bars(cells, value, label=label, lo=lo, hi=hi, title=title, path=path,
                              bar_label=line_label)
    if len(axes) == 1:
        return plot_cell_lines(cells, axes[0], value, label=label, lo=lo, hi=hi, title=title, path=path,
                               hline=hline, hline_label=hline_label, logy=heatmap_kw.get("scale") == "log",
                               refs=refs, line_label=line_label)
    return plot_cell_heatmap(cells, axes[0], axes[1], value, label=label, title=title, path=path,
                             slice_by=axes[2] if len(axes) > 2 else None, **heatmap_kw)


@_styled
def plot_violation_grid(cells: pd.DataFrame, axes: Sequence[str], *, confidence: float = 0.95,
                        title: str | None = None, path=None) -> Figure:
    """Violation probability per grid cell: the observed rate k/n beside its exact
    (Clopper–Pearson) one-sided upper bound as heatmaps (2 axes; a row per value of a third),
    else against the one axis or per cell, with the two-sided interval as error bars.  Needs the
    cell columns ``k, n, p_hat, ci_lo, ci_hi, upper``."""
    axes = list(axes)
    pct = fmt_level(confidence)
    if len(axes) <= 1 or not len(cells):
        fig, ((ax,),) = fixed_figure(8.0, 4.8)
        if not len(cells):
            _empty(ax, "no engagements")
        elif axes:
            plot_cell_lines(cells, axes[0], "p_hat", label="violation probability", lo="ci_lo",
                            hi="ci_hi", refs=[("upper", f"one-sided {pct} upper bound")], ax=ax,
                            line_label=f"observed (two-sided {pct} CI)")
            ax.set_ylim(-0.02, min(1.02, max(0.05, 1.15 * float(np.nanmax(_num(cells["ci_hi"]))))))
        else:
            plot_cell_bars(cells, "p_hat", label="violation probability", lo="ci_lo", hi="ci_hi",
                           bar_label=f"observed (two-sided {pct} CI)", ax=ax)
            ax.plot(np.arange(len(cells)), _num(cells["upper"]), "v", color="tab:red", ms=9,
                    label=f"one-sided {pct} upper bound")
            ax.legend(loc="best")
        ax.set_title(title or "violation probability per cell")
        return _finish(fig, path)
    slice_by = axes[2] if len(axes) > 2 else None
    slices = _slices(cells, slice_by)
    fig, grid = _heatmap_figure(cells, axes[0], 11.5, 4.6 * len(slices), len(slices), 2, True,
                                1 + (slice_by is not None))
    fin = np.concatenate([_num(cells["p_hat"]), _num(cells["upper"])])
    norm = Normalize(0.0, max(float(fin[np.isfinite(fin)].max(initial=0.0)), 1e-3))
    _heatmaps(fig, grid, slices, axes[0], axes[1], [
        ("p_hat", "{k:.0f}/{n:.0f}", "observed violation rate k/n"),
        ("upper", "≤{upper:.2g}", f"exact one-sided {pct} upper bound")], norm, "Reds",
        "violation probability")
    fig.suptitle(title or "violation probability per grid cell")
    return _finish(fig, path)


# -------------------------------------------------------------- Pareto

@_styled
def plot_pareto(cells: pd.DataFrame, x: str, y: str, *, mask, x_label: str, y_label: str,
                label_col: str = "cell", logx: bool = False, title: str | None = None,
                path=None) -> Figure:
    """Cells in a two-objective plane with the Pareto set (over all objectives) highlighted."""
    fig, ((ax,),) = fixed_figure(7.5, 5.4)
    if not len(cells):
        return _empty(ax, "no cells", path)
    mask = np.asarray(mask, bool)
    xv, yv = _num(cells[x]), _num(cells[y])
    ax.scatter(xv[~mask], yv[~mask], s=30, color="0.6", label="dominated cells")
    ax.scatter(xv[mask], yv[mask], s=70, color="tab:red", edgecolor="k", zorder=3,
               label="Pareto set (all objectives)")
    if logx and np.nanmin(xv) > 0:
        ax.set_xscale("log")
    ax.set_xlabel(x_label)
    ax.set_ylabel(y_label)
    ax.grid(alpha=0.3)
    ax.legend(loc="best")
    ax.set_title(title or "gain recommendation: Pareto set of grid cells")
    FigureCanvasAgg(fig)          # a renderer, for the label boxes in pixels
    ax.autoscale_view()           # the final limits (the layout is fixed): no draw needed
    _label_points(ax, xv[mask], yv[mask], cells[label_col].to_numpy()[mask])
    return _finish(fig, path)


# label offsets (points) tried in turn: the first whose box overlaps no placed label wins; the
# near ring first, then rings further out (a leader line links a far label to its point)
_LABEL_OFFSETS = ((5, 5), (5, -13), (-8, 7), (-8, -13), (10, 16), (-14, 18), (12, -24), (-16, -26),
                  *((int(r * dx), int(r * dy)) for r in (30, 45, 60)
                    for dx, dy in ((1, 0), (0.7, 0.7), (0, 1), (-0.7, 0.7), (-1, 0), (-0.7, -0.7),
                                   (0, -1), (0.7, -0.7))))


def _label_points(ax, xs, ys, labels) -> None:
    """Annotate points without overlapping labels: points within 4 px share one label
    ("0, 1, 2"), then a greedy search over offsets (near first, then rings further out with a
    leader line) places each label; one with no free place is named below the axes."""
    groups: dict = {}
    for xi, yi, lab in zip(xs, ys, labels):
        if np.isfinite(xi) and np.isfinite(yi):
            px = ax.transData.transform((xi, yi))
            key = next((k for k in groups if np.hypot(*(np.asarray(k) - px)) < 4), tuple(px))
            groups.setdefault(key, [xi, yi, []])[2].append(str(lab))
    placed, crowded = [], []
    for xi, yi, labs in groups.values():
        lab = ", ".join(labs) if len(labs) <= 6 else f"{', '.join(labs[:5])}, … ({len(labs)})"
        for dx, dy in _LABEL_OFFSETS:
            far = abs(dx) + abs(dy) > 40
            ann = ax.annotate(lab, (xi, yi), textcoords="offset points", xytext=(dx, dy), fontsize=9,
                              arrowprops=dict(arrowstyle="-", color="0.5", lw=0.6) if far else None)
            box = ann.get_window_extent(ax.figure.canvas.get_renderer()).expanded(1.1, 1.2)
            if not any(box.overlaps(o) for o in placed):
                placed.append(box)
                break
            ann.remove()
        else:
            crowded.append(lab)
    if crowded:     # no free place left: named below the axes instead of over another label
        ax.text(0.0, -0.16, "not labelled (crowded): " + "; ".join(crowded), fontsize=7,
                transform=ax.transAxes, va="top")
