"""Figures in the manner of the paper's Figs. 3–5, from a trajectory table.

Each function takes a DataFrame with the columns of
:func:`jaxguide.sim.trajectory.to_frame` (only those it draws are needed), plain
floats for bounds, and returns a :class:`matplotlib.figure.Figure`; with
``path`` it also saves a PNG.  Figures are built without pyplot (no global
state, nothing to close; rendered with the Agg canvas), so they are safe in
scripts, tests and threads, and display inline in Jupyter.  Pass ``ax`` /
``axes`` to draw into an existing figure (e.g. a grid of scenarios).

* :func:`plot_trajectory_3d` — Fig. 3: 3D paths of pursuer and target,
  circles at the initial positions (as in the paper), squares at the final.
* :func:`plot_errors` — Fig. 4: ε(t) with the bounds −a and b (dashed), and
  the speed error V_P − V_d.
* :func:`plot_controls` — Fig. 5: a^r, a^γ, a^χ.  The first command is a
  spike of order 10³ m/s² (α ≈ −830 m/s at ε(0) ≈ 9 m, docs/errata.md, "Numerics"),
  so by default the y-axis is symmetric-log, linear within ±``linthresh``;
  ``yscale="clip"`` instead uses a linear axis clipped to the range after
  the initial transient, with the clipped peak written in the panel.

Rows with NaN/Inf (a diverged run) are skipped where they would break a
line, and the time series mark where the state first became non-finite; an
empty or one-row table still gives a (sparse) figure.
"""

from __future__ import annotations

import functools
import multiprocessing
import os
import pickle
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import matplotlib as mpl
import numpy as np
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d import Axes3D  # noqa: F401  (registers the 3d projection)

from jaxguide.sim.errors import writing

STYLE = {
    "font.size": 11,
    "axes.titlesize": 12,
    "axes.labelsize": 11,
    "legend.fontsize": 10,
    "xtick.labelsize": 10,
    "ytick.labelsize": 10,
    "axes.titley": 1.0,     # titles at a fixed height: placing them measures every axis per draw
}
DPI = 150           # saved PNGs: print quality for a report (110 dpi looked soft)
PURSUER = "tab:blue"
TARGET = "tab:red"
CHANNELS = (("a_r", r"$a_P^r$", "tab:green"), ("a_gamma", r"$a_P^\gamma$", "tab:blue"),
            ("a_chi", r"$a_P^\chi$", "tab:orange"))


def _styled(fn):
    """Run a figure function under :data:`STYLE` (rcParams are read at artist creation)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with mpl.rc_context(STYLE):
            return fn(*args, **kwargs)

    return wrapper


def _num(x) -> np.ndarray:
    """Float array with ±Inf → NaN (bools become 0/1)."""
    v = np.asarray(x, dtype=float)
    return np.where(np.isfinite(v), v, np.nan)


def _col(df, name) -> np.ndarray:
    """A column as float64 with ±Inf turned into NaN."""
    return _num(df[name])


#: A figure attribute: its layout is final, saving needs no layout or cropping pass.
FIXED_LAYOUT = "jaxguide_fixed_layout"


def save_figure(fig: Figure, path, dpi: int = DPI, tight: bool | None = None):
    """The one way a figure is written (simulate, rerun, report, sensitivity, map): the format
    from path's suffix (png at ``dpi``, default :data:`DPI`; svg; pdf).  ``tight`` crops the margins
    to the drawn artists, at the cost of a second full draw; by default only a figure with
    neither a layout engine (a constrained layout already fills its figure) nor a fixed layout
    (:func:`fixed_figure`) is cropped."""
    if tight is None:
        tight = fig.get_layout_engine() is None and not getattr(fig, FIXED_LAYOUT, False)
    target = Path(path)
    tmp = target.with_name(f".{target.name}.tmp-{os.getpid()}")     # never a half-written figure
    with writing(target, tmp):
        fig.savefig(tmp, format=target.suffix.lstrip(".") or None, dpi=dpi,
                    bbox_inches="tight" if tight else None)
        os.replace(tmp, target)
    return path


#: Most helper processes a :class:`FigureWriter` starts for ``helpers=None``: a report has about
#: 30 figures of 0.15 s each, and every helper costs about 1 s of CPU to start.
MAX_HELPERS = 3


class FigureWriter:
    """Writes figures as they are asked for, optionally drawn by helper processes meanwhile.

    Making and drawing dominate a report's figures (27 of about 0.15 s each for the main job)
    and hold the GIL, so threads would not help.  With ``helpers`` > 0 (None: one per core
    available to this process beyond the first, at most :data:`MAX_HELPERS`) that many fresh
    processes start at once; :meth:`submit` pickles the figure's recipe (its function and
    arguments: they must not be changed after submitting) and queues it for them, and
    returns, so this process computes on while they make and draw it.  :meth:`close` (the end
    of a ``with`` block) draws here every figure no helper has started, from the back of the
    queue, and waits for the rest.  The helpers are spawned, not forked (the caller may run
    JAX threads), so they import the caller's ``__main__`` again: only a ``__main__`` guarded
    by ``if __name__ == "__main__"`` (the ``jaxguide`` command) should ask for them, which is
    why the default is 0.  With default rcParams the files are the same bytes either way.  A
    recipe that cannot be pickled is drawn here; so is one a helper failed on (it cannot
    start, died, or could not unpickle the recipe): drawn again here, a genuine error raises.
    """

    def __init__(self, dpi: int = DPI, helpers: int | None = 0):
        self.dpi, self.helped = dpi, 0
        self._jobs: list = []           # (recipe, future or None)
        n = _helper_count(helpers)
        self._pool = None
        if n >= 1:
            self._pool = ProcessPoolExecutor(n, mp_context=multiprocessing.get_context("spawn"))
            for _ in range(n):          # start them now: their start-up overlaps our work
                self._queue(_warm_up)

    @property
    def in_background(self) -> bool:
        """Whether helper processes draw (else every figure is drawn here, at :meth:`close`)."""
        return self._pool is not None

    def _queue(self, fn, *args):
        """A helper's future for ``fn(*args)``, or None (no helpers, or they cannot start)."""
        if self._pool is None:
            return None
        try:
            return self._pool.submit(fn, *args)
        except BrokenProcessPool:       # a helper could not start: draw the rest here
            self._stop()
            return None

    def submit(self, make, paths, *args, **kwargs) -> None:
        """Write the figure ``make(*args, **kwargs)`` (or ``make`` itself, a Figure) to each
        of ``paths`` (:func:`save_figure`), now or in a helper."""
        if not (isinstance(make, Figure) or callable(make)):
            raise TypeError(f"make: a Figure or a function that makes one, not {type(make).__name__}")
        recipe = (make, args, kwargs, tuple(paths))
        future = None
        if self._pool is not None:
            try:
                future = self._queue(_draw_pickled, pickle.dumps(recipe), self.dpi)
            except (pickle.PicklingError, AttributeError, TypeError):   # e.g. a lambda
                future = None
        self._jobs.append((recipe, future))

    def close(self) -> int:
        """Write what is left and wait for the helpers; returns how many figures they wrote.
        If drawing fails (or is interrupted) the helpers are stopped and the error raised."""
        try:
            for recipe, future in reversed(self._jobs):
                if future is None or future.cancel():
                    _draw(recipe, self.dpi)
            for recipe, future in self._jobs:
                if future is not None and not future.cancelled():
                    try:
                        future.result()
                        self.helped += 1
                    except Exception:   # the helper failed on it: draw it here (or raise)
                        _draw(recipe, self.dpi)
        finally:
            self._jobs = []
            self._stop()
        return self.helped

    def _stop(self, wait: bool = True) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=wait, cancel_futures=True)
            self._pool = None

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *exc) -> None:
        if exc_type is None:
            self.close()
        else:                           # failing: draw nothing more, wait for nobody
            self._stop(wait=False)


def _helper_count(helpers: int | None) -> int:
    """``helpers``, or for None one per core available to this process beyond the first (at
    most :data:`MAX_HELPERS`)."""
    return min(len(os.sched_getaffinity(0)) - 1, MAX_HELPERS) if helpers is None else int(helpers)


def _warm_up() -> None:
    """A helper's first task: calling it imports this module (matplotlib) before the first
    figure arrives."""


def _draw(recipe, dpi: int) -> None:
    """Make a :class:`FigureWriter` recipe's figure and write it to each of its paths."""
    make, args, kwargs, paths = recipe
    fig = make if isinstance(make, Figure) else make(*args, **kwargs)
    for path in paths:
        save_figure(fig, path, dpi)


def _draw_pickled(blob: bytes, dpi: int) -> None:
    """:class:`FigureWriter`'s task in a helper process."""
    _draw(pickle.loads(blob), dpi)


def _finish(fig: Figure, path) -> Figure:
    if path is not None:
        save_figure(fig, path)
    return fig


def _empty(ax, msg: str, path=None) -> Figure:
    """Write msg in an empty panel; returns its figure (saved if ``path``)."""
    ax.text(0.5, 0.5, msg, transform=ax.transAxes, ha="center", va="center", fontsize=11,
            color="0.3", bbox=dict(fc="0.95", ec="0.7"))
    ax.set_xticks([])
    ax.set_yticks([])
    return _finish(ax.figure, path)


def fixed_figure(w: float, h: float, nrows: int = 1, ncols: int = 1, *, left: float = 0.85,
                 right: float = 0.25, bottom: float = 0.6, top: float = 0.4, wgap: float = 0.9,
                 hgap: float = 0.75, **subplot_kw) -> tuple[Figure, np.ndarray]:
    """A ``w`` × ``h`` in figure and its ``nrows`` × ``ncols`` axes (a 2D array), placed by
    margins and gaps in inches that fit the labels these modules draw.

    A constrained layout measures every label again at each draw (about 40 % of the time to
    draw a report figure); here the geometry is known.  The figure has no layout engine (with
    one, matplotlib draws it once more before saving) and is marked :data:`FIXED_LAYOUT`:
    :func:`save_figure` does not crop it.
    """
    fig = Figure(figsize=(w, h))
    setattr(fig, FIXED_LAYOUT, True)
    aw = (w - left - right - (ncols - 1) * wgap) / ncols
    ah = (h - bottom - top - (nrows - 1) * hgap) / nrows
    fig.subplots_adjust(left / w, bottom / h, 1 - right / w, 1 - top / h, wgap / aw, hgap / ah)
    return fig, fig.subplots(nrows, ncols, squeeze=False, **subplot_kw)


def _bound_lines(ax, a: float | None, b: float | None) -> None:
    """Dashed lines at b and −a (the safe set, m) and a dotted zero."""
    if b is not None:
        ax.axhline(b, color="k", ls="--", lw=1.2, label=f"b = {b:g} m")
    if a is not None:
        ax.axhline(-a, color="tab:red", ls="--", lw=1.2, label=f"−a = −{a:g} m")
    ax.axhline(0.0, color="0.6", ls=":", lw=0.8)


def _mark_nonfinite(ax, t: np.ndarray, y: np.ndarray) -> None:
    """A vertical line and a note where y first turns NaN/Inf after finite samples (a diverged run)."""
    fin = np.isfinite(y) & np.isfinite(t)
    if not fin.any():
        return
    after = np.nonzero(~np.isfinite(y) & np.isfinite(t) & (np.arange(y.size) > np.argmax(fin)))[0]
    if after.size:
        t_bad = float(t[after[0]])
        ax.axvline(t_bad, color="tab:purple", ls="-.", lw=1.0)
        ax.text(0.01, 0.04, f"non-finite from t = {t_bad:.4g} s", transform=ax.transAxes,
                ha="left", va="bottom", fontsize=9, color="tab:purple",
                bbox=dict(fc="white", ec="tab:purple", alpha=0.9))


def _bounds(bounds) -> tuple[float, float]:
    """(a, b) from a Bounds-like object, a mapping with a and b, or a pair."""
    if isinstance(bounds, Mapping):
        a, b = bounds["a"], bounds["b"]
    elif hasattr(bounds, "a") and hasattr(bounds, "b"):
        a, b = bounds.a, bounds.b
    elif isinstance(bounds, Sequence) and len(bounds) == 2:
        a, b = bounds
    else:
        raise TypeError("bounds: expected (a, b), a mapping with 'a' and 'b', or a Bounds")
    return float(np.asarray(a).reshape(())), float(np.asarray(b).reshape(()))


def _title(base: str, title: str | None) -> str:
    return f"{title}: {base}" if title else base


@_styled
def plot_trajectory_3d(df, title: str | None = None, path=None, ax=None,
                       min_aspect: float = 0.3) -> Figure:
    """3D paths of pursuer and target (paper Fig. 3).

    Circles mark the initial positions, squares the final ones.  The box
    aspect follows the data extents (equal scale on all axes) except that no
    axis is drawn shorter than ``min_aspect`` times the longest, so a target
    that travels far along one axis does not flatten the orbit to a line.
    """
    if ax is None:
        fig = Figure(figsize=(7.5, 6.5))
        ax = fig.add_subplot(projection="3d")
    else:
        fig = ax.figure
    P = np.stack([_col(df, c) for c in ("x_P", "y_P", "z_P")], axis=1)
    T = np.stack([_col(df, c) for c in ("x_T", "y_T", "z_T")], axis=1)
    for X, colour, who in ((P, PURSUER, "pursuer"), (T, TARGET, "target")):
        ok = np.all(np.isfinite(X), axis=1)
        Xf = X[ok]
        lw = 1.0 if who == "pursuer" else 1.8
        ax.plot(Xf[:, 0], Xf[:, 1], Xf[:, 2], color=colour, lw=lw, label=who)
        if len(Xf):     # one-point lines: cheaper to draw and to show in the legend than scatter
            for i, marker, ms, where in ((0, "o", 7.7, "start"), (-1, "s", 6.3, "end")):
                ax.plot(*Xf[i, :, None], color=colour, marker=marker, ms=ms, mec="k", ls="none",
                        label=f"{who} {where}")
    allX = np.concatenate([P, T])
    allX = allX[np.all(np.isfinite(allX), axis=1)]
    if len(allX):
        lo, hi = allX.min(axis=0), allX.max(axis=0)
        span = np.maximum(hi - lo, 1.0)
        span = np.maximum(span, min_aspect * span.max()) * 1.06  # 3 % margin each side
        mid = 0.5 * (lo + hi)
        ax.set_xlim(mid[0] - span[0] / 2, mid[0] + span[0] / 2)
        ax.set_ylim(mid[1] - span[1] / 2, mid[1] + span[1] / 2)
        ax.set_zlim(mid[2] - span[2] / 2, mid[2] + span[2] / 2)
        ax.set_box_aspect(tuple(span / span.max()), zoom=1.08)   # less empty margin (more clips the box)
    ax.set_xlabel("x (m)", labelpad=10)
    ax.set_ylabel("y (m)", labelpad=10)
    ax.set_zlabel("z (m)", labelpad=8)
    # at the top of the axes, above the legend (Axes3D.set_title scales y by 0.92)
    ax.set_title(_title("pursuer and target trajectories", title), y=1 / 0.92)
    ax.legend(loc="upper left", ncols=2, fontsize=9)
    return _finish(fig, path)


@_styled
def plot_errors(df, bounds, title: str | None = None, path=None, axes=None) -> Figure:
    """Range error ε(t) with its bounds −a, b (dashed) and speed error V_P − V_d (paper Fig. 4).

    Args:
        df: table with columns ``t, eps, v_err``.
        bounds: ``(a, b)`` in m, a mapping with ``a`` and ``b``, or a
            :class:`~jaxguide.model.params.Bounds`.
    """
    a, b = _bounds(bounds)
    if axes is None:
        axes = fixed_figure(8.0, 5.6, 2, 1, hgap=0.45, sharex=True)[1][:, 0]
    t, eps, verr = _col(df, "t"), _col(df, "eps"), _col(df, "v_err")
    ax = axes[0]
    ax.plot(t, eps, color=PURSUER, lw=1.2, label=r"$\epsilon = r - r_d$")
    _bound_lines(ax, a, b)
    fin = eps[np.isfinite(eps)]
    lo = min(-a, fin.min()) if fin.size else -a
    hi = max(b, fin.max()) if fin.size else b
    span = hi - lo
    ax.set_ylim(lo - 0.08 * span, hi + 0.25 * span)  # headroom above b for the legend
    ax.set_ylabel("ε (m)")
    ax.set_title(_title("range error and its bounds", title))
    ax.legend(loc="upper center", ncols=3)
    _mark_nonfinite(ax, t, eps)
    ax.grid(alpha=0.3)
    ax = axes[1]
    ax.plot(t, verr, color="tab:green", lw=1.2)    # one line: the y label names it
    ax.axhline(0.0, color="0.6", ls=":", lw=0.8)
    ax.set_ylabel(r"$V_P - V_d$ (m/s)")
    ax.set_xlabel("t (s)")
    _mark_nonfinite(ax, t, verr)
    ax.set_title("speed error")
    ax.grid(alpha=0.3)
    return _finish(ax.figure, path)


def _transient_end(t: np.ndarray, skip: float) -> float:
    """Time after which the 'clip' range is computed: ``skip`` s, or 5 % of a short run."""
    ft = t[np.isfinite(t)]
    if not ft.size:
        return 0.0
    return min(float(ft[0]) + skip, float(ft[0]) + 0.05 * float(ft[-1] - ft[0]))


def _running_mean(t: np.ndarray, y: np.ndarray, window: float) -> np.ndarray | None:
    """Centred running mean of y over ``window`` s (NaN-aware); None if too few samples."""
    ft = t[np.isfinite(t)]
    if window <= 0 or ft.size < 3:
        return None
    step = float(np.median(np.diff(ft)))
    n = int(round(window / step)) if step > 0 else 0
    if n < 3 or n >= y.size:
        return None
    ok = np.isfinite(y)
    kernel = np.ones(n)
    num = np.convolve(np.where(ok, y, 0.0), kernel, mode="same")
    den = np.convolve(ok.astype(float), kernel, mode="same")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > n - 0.5, num / den, np.nan)  # full windows only


@_styled
def plot_controls(df, title: str | None = None, path=None, axes=None, yscale: str = "symlog",
                  linthresh: float = 10.0, skip: float = 1.0, mean_window: float = 1.0) -> Figure:
    """Guidance commands a^r, a^γ, a^χ vs time (paper Fig. 5), one panel each.

    With the exact ``sign(z)`` a fixed-step run chatters by about ±K2/√D
    every step, which at full resolution is a solid band; a black line shows
    the running mean over ``mean_window`` s (0 = none).

    Args:
        df: table with columns ``t, a_r, a_gamma, a_chi``.
        yscale: ``"symlog"`` (default; panels whose peak exceeds
            ``linthresh`` get a symmetric-log axis, linear within
            ±``linthresh`` m/s² (shaded), so the initial ~10³ m/s² spike and
            the steady state are both visible; the others stay linear),
            ``"linear"`` (full range), or ``"clip"`` (linear, y-range of the
            samples after the first ``skip`` s; the clipped peak is written
            in the panel).
        linthresh: linear half-width of the symlog axis, m/s².
        skip: length of the initial transient left out of the ``clip`` range, s.
        mean_window: running-mean window, s.
    """
    if yscale not in ("symlog", "linear", "clip"):
        raise ValueError(f"yscale: unknown {yscale!r}; allowed: symlog, linear, clip")
    if axes is None:
        axes = fixed_figure(8.0, 7.5, 3, 1, left=1.0, top=0.65, hgap=0.2, sharex=True)[1][:, 0]
    t = _col(df, "t")
    t_clip = _transient_end(t, skip)
    for ax, (name, label, colour) in zip(axes, CHANNELS):
        y = _col(df, name)
        ax.plot(t, y, color=colour, lw=0.7, label=label)
        mean = _running_mean(t, y, mean_window)
        if mean is not None:
            ax.plot(t, mean, color="k", lw=1.0, label=f"{mean_window:g} s mean")
        ax.axhline(0.0, color="0.6", ls=":", lw=0.8)
        fin = np.isfinite(y)
        peak = float(np.max(np.abs(y[fin]))) if fin.any() else float("nan")
        if yscale == "symlog" and peak > linthresh:
            ax.set_yscale("symlog", linthresh=linthresh)
            ax.axhspan(-linthresh, linthresh, color="0.93", zorder=0)
        elif yscale == "clip":
            late = fin & (t >= t_clip)
            if late.any():
                lo, hi = float(y[late].min()), float(y[late].max())
                pad = max(0.08 * (hi - lo), 0.05)
                ax.set_ylim(lo - pad, hi + pad)
                if peak > max(abs(lo), abs(hi)) + pad:
                    ax.text(0.01, 0.95, f"clipped: peak |{label}| = {peak:.4g} m/s²",
                            transform=ax.transAxes, ha="left", va="top", fontsize=9,
                            bbox=dict(fc="white", ec="0.7", alpha=0.9))
        _mark_nonfinite(ax, t, y)
        ax.set_ylabel(f"{label} (m/s²)")
        ax.legend(loc="upper right", ncols=2,
                  title=f"peak |{label}| = {peak:.4g} m/s²" if np.isfinite(peak) else None)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t (s)")
    scale_note = {"symlog": f"symlog y-axis on panels exceeding ±{linthresh:g} m/s², linear in the shaded band",
                  "linear": "linear y-axis",
                  "clip": f"linear y-axis clipped to the range for t ≥ {t_clip:.3g} s"}[yscale]
    axes[0].set_title(_title("guidance commands", title) + f"\n({scale_note})")
    return _finish(axes[0].figure, path)
