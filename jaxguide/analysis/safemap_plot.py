"""The safe-region map's figure: cells coloured by verdict, the estimated boundary p̂ = P."""

from __future__ import annotations

import numpy as np
import pandas as pd
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

from jaxguide.analysis import safemap as sm
from jaxguide.analysis.plots import _styled, fixed_figure, save_figure
from jaxguide.analysis.report_plots import axis_label

COLOURS = {"safe": "#4caf50", "unsafe": "#e53935", "undecided": "#bdbdbd"}


def _p_raster(spec: sm.MapSpec, frame: pd.DataFrame) -> np.ndarray:
    """p̂ of each final-resolution pixel (its cell's; NaN where a cell has no engagement)."""
    vals = sm.raster(spec, sm.cells_from_frame(frame), frame["p_hat"].to_numpy(float))
    return np.asarray(vals, dtype=float)


def _boundary(ax, spec: sm.MapSpec, frame: pd.DataFrame) -> None:
    """The contour p̂ = P over the final-resolution cell centres."""
    p = _p_raster(spec, frame)
    R = spec.resolution
    u = (np.arange(R) + 0.5) / R
    x, y = spec.axes[0].from_unit(u), spec.axes[1].from_unit(u)
    if np.isfinite(p).sum() >= 4 and np.nanmin(p) < spec.target_p <= np.nanmax(p):
        ax.contour(x, y, np.ma.masked_invalid(p).T, levels=[spec.target_p], colors="k",
                   linewidths=1.8)


def readable_log_ticks(axis) -> None:
    """Ticks of a log axis at 1, 2 and 5 per decade, labelled as plain numbers (2, 5, 10, 20,
    not 10⁰ and 10¹ alone on a short range), no minor labels."""
    axis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
    axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    axis.set_minor_formatter(NullFormatter())


@_styled
def map_figure(spec: sm.MapSpec, frame: pd.DataFrame, engagements: int) -> Figure:
    """Cells coloured by verdict (outlined: the quadtree), the estimated boundary p̂ = P
    drawn, log axes where the study's axes are logarithmic; ``engagements``: the run's
    total (split cells' included)."""
    fig, ((ax,),) = fixed_figure(9.2, 5.6, right=2.5)      # the legend in the right margin
    lo1, hi1, lo2, hi2 = (frame[c].to_numpy(float) for c in ("lo_1", "hi_1", "lo_2", "hi_2"))
    corners = np.stack([np.c_[lo1, lo2], np.c_[hi1, lo2], np.c_[hi1, hi2], np.c_[lo1, hi2]], axis=1)
    ax.add_collection(PolyCollection(corners, facecolors=[COLOURS[v] for v in frame["verdict"]],
                                     edgecolors="white", linewidths=0.6), autolim=False)
    a1, a2 = spec.axes
    ax.set_xscale("log" if a1.log else "linear")
    ax.set_yscale("log" if a2.log else "linear")
    ax.set_xlim(a1.lo, a1.hi)
    ax.set_ylim(a2.lo, a2.hi)
    for axis, log in ((ax.xaxis, a1.log), (ax.yaxis, a2.log)):
        if log:
            readable_log_ticks(axis)
    _boundary(ax, spec, frame)
    ax.set_xlabel(axis_label(a1.name))
    ax.set_ylabel(axis_label(a2.name))
    counts = {v: int((frame["verdict"] == v).sum()) for v in sm.VERDICTS}
    handles = [Patch(color=COLOURS[v], label=f"{v} ({counts[v]})") for v in sm.VERDICTS]
    handles.append(Line2D([], [], color="k", linewidth=1.8,
                          label=f"estimated boundary p̂ = {spec.target_p:g}"))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    what = "dense grid" if spec.dense else "adaptive map"
    ax.set_title(f"{what}: P(failure) < {spec.target_p:g}?  {engagements} "
                 f"engagements, confidence {spec.confidence:g}", fontsize=9)
    return fig


def save(fig: Figure, path) -> None:
    save_figure(fig, path)
