"""Figures are written one way (jaxguide.analysis.plots.save_figure): at >= 150 dpi in the
format of the file's suffix, without a needless cropping pass."""

from __future__ import annotations

import concurrent.futures
import functools
import pathlib
import re

import numpy as np
import pandas as pd
import pytest
from matplotlib.figure import Figure
from PIL import Image

from jaxguide.analysis import plots, sensitivity

ROOT = pathlib.Path(__file__).resolve().parents[1] / "jaxguide"


def test_every_savefig_goes_through_save_figure():
    """One call of Figure.savefig in the package: the body of plots.save_figure."""
    calls = [(p.relative_to(ROOT.parent), i + 1) for p in sorted(ROOT.rglob("*.py"))
             for i, line in enumerate(p.read_text().splitlines()) if re.search(r"\.savefig\(", line)]
    assert len(calls) == 1 and calls[0][0].as_posix() == "jaxguide/analysis/plots.py", calls


def test_sensitivity_bar_charts_are_150_dpi(tmp_path):
    table = pd.DataFrame(dict(output="margin", input=["K1", "K2"], S1=[0.2, 0.5],
                              S1_conf=[0.05, 0.05], ST=[0.3, 0.6], ST_conf=[0.05, 0.05], note=""))
    paths = sensitivity.write_indices(tmp_path, table)
    png = [p for p in paths if p.suffix == ".png"]
    assert [p.name for p in png] == ["indices_margin.png"]
    dpi = Image.open(png[0]).info["dpi"]
    assert min(dpi) >= 149.5, dpi        # PNG stores dots per metre: 150 dpi reads 149.99


@pytest.mark.parametrize("fmt,magic", [("png", b"\x89PNG"), ("svg", b"<?xml"), ("pdf", b"%PDF")])
def test_save_figure_format_follows_the_suffix(tmp_path, fmt, magic):
    fig = Figure(figsize=(2, 1.5), layout="constrained")
    fig.subplots().plot([0, 1], [0, 1])
    path = plots.save_figure(fig, tmp_path / f"f.{fmt}")
    assert path.read_bytes().startswith(magic)


def test_constrained_figure_is_saved_without_a_cropping_pass(tmp_path, monkeypatch):
    """A constrained layout fills its figure: no bbox_inches='tight' (a second full draw);
    the PNG is the figure's size at 150 dpi.  A figure without a layout engine is cropped."""
    fig = Figure(figsize=(4, 3), layout="constrained")
    fig.subplots().plot([0, 1], [0, 1])
    monkeypatch.setattr(fig, "get_tightbbox", lambda *a, **k: pytest.fail("cropping pass"))
    plots.save_figure(fig, tmp_path / "c.png")
    assert Image.open(tmp_path / "c.png").size == (600, 450)
    bare = Figure(figsize=(4, 3))
    bare.subplots().plot([0, 1], [0, 1])
    plots.save_figure(bare, tmp_path / "t.png")
    assert Image.open(tmp_path / "t.png").size != (600, 450)    # cropped to its artists


def _line_figures(n: int) -> list:
    figs = []
    for i in range(n):
        fig = Figure(figsize=(3, 2), layout="constrained")
        ax = fig.add_subplot()
        ax.plot(np.arange(50), np.sin(np.arange(50) / (i + 1)))
        ax.set_xlabel("t (s)")
        figs.append(fig)
    return figs


N_FIGURES = 12


def _write(figures, helpers: int, paths) -> int:
    """Write finished figures with a FigureWriter; how many its helpers wrote."""
    with plots.FigureWriter(helpers=helpers) as writer:
        for fig, path in zip(figures, paths):
            writer.submit(fig, [path])
    return writer.helped


def test_finished_figures_drawn_by_a_helper_write_the_same_bytes(tmp_path):
    """Figures shared with a spawned helper process are the files this process would write."""
    assert _write(_line_figures(N_FIGURES), 0, [tmp_path / f"serial_{i}.png" for i in range(N_FIGURES)]) == 0
    helped = _write(_line_figures(N_FIGURES), 1, [tmp_path / f"shared_{i}.png" for i in range(N_FIGURES)])
    assert 0 < helped < N_FIGURES      # the helper drew some, this process the others
    for i in range(N_FIGURES):
        assert (tmp_path / f"serial_{i}.png").read_bytes() == (tmp_path / f"shared_{i}.png").read_bytes()


def _sine_figure(i: int) -> Figure:
    return _line_figures(i + 1)[i]


def test_figure_recipes_made_by_a_helper_write_the_same_bytes(tmp_path):
    """A recipe (function and arguments) made and drawn in a helper process writes the bytes
    this process would; one that cannot be pickled (a lambda) is drawn here."""
    with plots.FigureWriter(helpers=0) as here:
        for i in range(N_FIGURES):
            here.submit(_sine_figure, [tmp_path / f"here_{i}.png"], i)
    with plots.FigureWriter(helpers=1) as shared:
        assert shared.in_background and not here.in_background
        for i in range(N_FIGURES):
            shared.submit(_sine_figure, [tmp_path / f"shared_{i}.png", tmp_path / f"twice_{i}.png"], i)
        shared.submit(lambda: _sine_figure(0), [tmp_path / "lambda.png"])
    assert here.helped == 0 and 0 < shared.helped <= N_FIGURES
    for i in range(N_FIGURES):
        assert (tmp_path / f"here_{i}.png").read_bytes() == (tmp_path / f"shared_{i}.png").read_bytes()
        assert (tmp_path / f"twice_{i}.png").read_bytes() == (tmp_path / f"shared_{i}.png").read_bytes()
    assert (tmp_path / "lambda.png").read_bytes() == (tmp_path / "here_0.png").read_bytes()


def _broken_figure(i: int) -> Figure:
    raise ValueError(f"bad recipe {i}")


def test_a_failing_recipe_raises_and_stops_the_helpers(tmp_path):
    """A recipe that raises (in the helper, then again here) ends close() with its error, and
    no helper process is left running; something that is no figure is refused at once."""
    writer = plots.FigureWriter(helpers=1)
    for i in range(3):
        writer.submit(_sine_figure, [tmp_path / f"{i}.png"], i)
    writer.submit(_broken_figure, [tmp_path / "bad.png"], 7)
    with pytest.raises(ValueError, match="bad recipe 7"):
        writer.close()
    assert not writer.in_background
    with pytest.raises(TypeError, match="make: a Figure or a function"):
        writer.submit("caption", [tmp_path / "x.png"])


class _DeadHelpers:
    """A process pool whose helpers cannot start (submit raises) or die (every task's
    result raises), as a spawned helper does when the caller's __main__ cannot be re-imported."""

    def __init__(self, *args, at_submit: bool = False, **kwargs):
        self.at_submit = at_submit

    def submit(self, fn, *args):
        if self.at_submit:
            raise plots.BrokenProcessPool("no helper")
        future = concurrent.futures.Future()
        future.set_running_or_notify_cancel()
        future.set_exception(plots.BrokenProcessPool("the helper died"))
        return future

    def shutdown(self, wait=True, cancel_futures=False):
        pass


@pytest.mark.parametrize("at_submit", [True, False])
def test_figures_are_drawn_here_when_no_helper_can_start(tmp_path, monkeypatch, at_submit):
    """A helper that cannot start or dies (BrokenProcessPool) leaves every figure drawn here."""
    monkeypatch.setattr(plots, "ProcessPoolExecutor",
                        functools.partial(_DeadHelpers, at_submit=at_submit))
    paths = [tmp_path / f"{i}.png" for i in range(6)]
    assert _write(_line_figures(6), 1, paths) == 0
    assert all(p.stat().st_size > 0 for p in paths)


def _layout_problems(fig) -> list[str]:
    """What a fixed layout got wrong: drawn artists outside the figure, or two axes (with their
    ticks, labels, titles and legends) or a figure title overlapping."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    renderer = FigureCanvasAgg(fig).get_renderer()
    fig.draw(renderer)
    problems = []
    box, inside = fig.bbox, fig.get_tightbbox(renderer).transformed(fig.dpi_scale_trans)
    if not (inside.x0 >= box.x0 - 1 and inside.y0 >= box.y0 - 1 and inside.x1 <= box.x1 + 1
            and inside.y1 <= box.y1 + 1):
        problems.append(f"drawn outside the figure: {inside} not in {box}")
    parts = [(f"axes {i}", ax.get_tightbbox(renderer)) for i, ax in enumerate(fig.axes)
             if ax.get_visible() and ax.has_data() or ax.get_label() == "<colorbar>"]
    parts += [(t.get_text(), t.get_window_extent(renderer)) for t in fig.texts   # suptitle too
              if t.get_visible() and t.get_text()]
    problems += [f"{p} overlaps {q}" for i, (p, a) in enumerate(parts) for q, b in parts[i + 1:]
                 if a.overlaps(b)]
    return problems


def _cells(nx: int, nz: int = 1) -> pd.DataFrame:
    """A cell table over K1 (``nx`` values) × K2 (× phi, ``nz`` values) with long tick values."""
    K1, K2, phi = np.meshgrid(np.geomspace(1.5e-5, 0.0125, nx), [1.0, 2.5, 6.0, 15.0, 40.0],
                              np.linspace(0, 0.5, nz), indexing="ij")
    k = np.arange(K1.size) % 7
    return pd.DataFrame({"cell": range(K1.size), "grid.K1": K1.ravel(), "grid.K2": K2.ravel(),
                         "grid.phi": phi.ravel(), "k": k, "n": 400, "p_hat": k / 400,
                         "ci_lo": 0.0, "ci_hi": (k + 3) / 400, "upper": (k + 3) / 400,
                         "margin_worst": np.linspace(-6.97, 12.5, K1.size),
                         "eps_ss_p95": np.geomspace(1e-3, 40, K1.size),
                         "ss_bound_printed_med": 0.3})


def _runs(n: int = 2001):
    t = np.linspace(0.0, 100.0, n)
    eps = -10.5 * np.exp(-t) * np.sin(3 * t) + 0.1 * np.sin(40 * t)
    return pd.DataFrame(dict(t=t, eps=eps, v_err=0.7 * np.sin(t), a_r=1e3 * np.exp(-5 * t),
                             a_gamma=np.sin(50 * t), a_chi=np.cos(50 * t)))


def _engagements(n: int = 500) -> pd.DataFrame:
    rng = np.random.default_rng(0)
    eps_ss = rng.lognormal(-2, 1, n)
    return pd.DataFrame(dict(eps_min=rng.uniform(-12, 10, n), eps_max=rng.uniform(-0.5, 12, n),
                             margin_min=rng.uniform(-7, 5, n), eps_ss=eps_ss, a=5.0, b=15.0,
                             ss_bound_printed=rng.uniform(0.3, 2, n), nonfinite=np.arange(n) < 2,
                             ss_bound_corrected=np.where(rng.random(n) < 0.4, np.nan, 1.0)))


def _map_figure():
    """The safe-region map of a 4 × 4 grid of cells over two log axes."""
    from jaxguide.analysis import safemap as sm
    from jaxguide.analysis.safemap_plot import map_figure

    spec = sm.MapSpec((sm.MapAxis("K1", 1e-3, 1.2e-2, True), sm.MapAxis("K2", 1.0, 40.0, True)),
                      target_p=0.01, coarse=4, depth=0)
    u = np.arange(5) / 4
    x, y = spec.axes[0].from_unit(u), spec.axes[1].from_unit(u)
    rows = [dict(depth=0, i=i, j=j, cell=4 * i + j, looks=1, n=100, k=k, p_hat=k / 100,
                 ci_lo=0.0, ci_hi=1.0, method="exact", lo_1=x[i], hi_1=x[i + 1], lo_2=y[j],
                 hi_2=y[j + 1], verdict=("safe", "undecided", "unsafe")[min(k // 2, 2)])
            for i in range(4) for j in range(4) for k in [max(0, 6 - i - 2 * j)]]
    return map_figure(spec, pd.DataFrame(rows), 1600)


def _fixed_layout_figures():
    from jaxguide.analysis import distribution_plots as dp
    from jaxguide.analysis import report_plots as rp

    two, three = ["grid.K1", "grid.K2"], ["grid.K1", "grid.K2", "grid.phi"]
    title = "id 4208 (K1 = 0.00015, K2 = 2.5, phi = 0.5)"
    runs = [(f"id {i} (violated, margin -6.97e+06 m)", _runs()) for i in range(5)]
    return {
        "violation_2": lambda: rp.plot_violation_grid(_cells(5), two),
        "violation_3": lambda: rp.plot_violation_grid(_cells(8, 2), three),
        "violation_1": lambda: rp.plot_violation_grid(_cells(5).query('`grid.K2` == 1'), ["grid.K1"]),
        "violation_0": lambda: rp.plot_violation_grid(_cells(1).iloc[:3], []),
        "heatmap_text": lambda: rp.plot_grid_metric(
            _cells(5), two, "eps_ss_p95", label=r"95th-percentile $\epsilon_{ss}$ (m)",
            text="{eps_ss_p95:.2g}\nvs {ss_bound_printed_med:.2g}", title="a title"),
        "heatmap_log_slices": lambda: rp.plot_grid_metric(
            _cells(8, 4), three, "eps_ss_p95", label="p95 (m)", scale="log"),
        "lines": lambda: rp.plot_grid_metric(_cells(5).query('`grid.K2` == 1'), ["grid.K1"], "margin_worst",
                                             label="worst margin (m)", hline=0.0, hline_label="boundary"),
        "pareto": lambda: rp.plot_pareto(_cells(5), "upper", "margin_worst", mask=np.arange(25) % 2 == 0,
                                         x_label="violation probability, one-sided 95 % upper bound (↓)",
                                         y_label="worst margin min(b − ε, ε + a) over the cell (m, ↑)"),
        "ecdf": lambda: dp.plot_eps_ecdf(_engagements()),
        "margin_hist": lambda: dp.plot_margin_hist(_engagements()),
        "ss_scatter": lambda: dp.plot_ss_scatter(_engagements()),
        "overlay": lambda: dp.plot_error_overlay(runs, 5.0, 15.0),
        "errors": lambda: plots.plot_errors(_runs(), (5.0, 15.0), title=title),
        "controls": lambda: plots.plot_controls(_runs(), title=title),
        "controls_clip": lambda: plots.plot_controls(_runs(), title=title, yscale="clip"),
        "safe_region_map": _map_figure,
    }


@pytest.mark.parametrize("name", list(_fixed_layout_figures()))
def test_fixed_layouts_keep_labels_inside_and_apart(name):
    """The figures placed by fixed margins (no constrained-layout pass) still fit: nothing is
    drawn outside the figure and no panel's labels run into another panel or the title."""
    fig = _fixed_layout_figures()[name]()
    assert getattr(fig, plots.FIXED_LAYOUT) and fig.get_layout_engine() is None   # one draw, no crop
    assert _layout_problems(fig) == []


def test_trajectory_3d_marks_the_initial_positions_below_its_title():
    """Circles at the initial positions, squares at the final ones (paper Fig. 3), in the
    legend; the title above the legend."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    df = _runs(201).assign(x_P=np.linspace(0, 10, 201), y_P=0.0, z_P=1.0, x_T=5.0, y_T=2.0,
                           z_T=np.linspace(0, 3, 201))
    fig = plots.plot_trajectory_3d(df, title="id 4208 (K1 = 0.002, K2 = 1)")
    ax = fig.axes[0]
    marks = {ln.get_label(): (ln.get_marker(), ln.get_data_3d()) for ln in ax.lines}
    assert marks["pursuer start"][0] == "o" and marks["target end"][0] == "s"
    assert np.allclose(np.ravel(marks["pursuer start"][1]), [0, 0, 1])
    assert np.allclose(np.ravel(marks["target end"][1]), [5, 2, 3])
    renderer = FigureCanvasAgg(fig).get_renderer()
    fig.draw(renderer)
    legend = ax.get_legend()
    assert {t.get_text() for t in legend.get_texts()} >= {"pursuer start", "target start"}
    assert not ax.title.get_window_extent(renderer).overlaps(legend.get_window_extent(renderer))
