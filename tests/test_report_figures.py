"""Figures are written one way (jaxguide.analysis.plots.save_figure): at >= 150 dpi in the
format of the file's suffix, without a needless cropping pass."""

from __future__ import annotations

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


def test_save_figures_with_a_helper_process_writes_the_same_bytes(tmp_path):
    """Figures shared with a spawned helper process are the files this process would write."""
    n = 2 * plots.MIN_FIGURES_PER_HELPER
    plots.save_figures([(f, tmp_path / f"serial_{i}.png") for i, f in enumerate(_line_figures(n))],
                       helpers=0)
    helped = plots.save_figures([(f, tmp_path / f"shared_{i}.png")
                                 for i, f in enumerate(_line_figures(n))], helpers=1)
    assert 0 < helped < n      # the helper drew some, this process the others
    for i in range(n):
        assert (tmp_path / f"serial_{i}.png").read_bytes() == (tmp_path / f"shared_{i}.png").read_bytes()


def test_save_figures_falls_back_when_no_helper_can_start(tmp_path, monkeypatch):
    """A helper that cannot start (BrokenProcessPool) leaves every figure drawn here."""
    def broken(*a, **k):
        raise plots.BrokenProcessPool("no helper")

    monkeypatch.setattr(plots, "_save_shared", broken)
    figs = _line_figures(plots.MIN_FIGURES_PER_HELPER)
    assert plots.save_figures([(f, tmp_path / f"{i}.png") for i, f in enumerate(figs)],
                              helpers=1) == 0
    assert all((tmp_path / f"{i}.png").stat().st_size > 0 for i in range(len(figs)))
