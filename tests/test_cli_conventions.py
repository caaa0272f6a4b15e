"""Command-line conventions: --version, fast help without JAX, every option's help text with
its default, plain-text descriptions, figure formats, and the sweep's progress display."""

from __future__ import annotations

import argparse
import io
import subprocess
import sys
import time

import pytest

from jaxguide import __version__, cli
from jaxguide.cli.progress import SweepBar
from jaxguide.study.runner import Progress


def _subparsers():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return parser, sub.choices


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"jaxguide {__version__}"


def test_help_is_fast_and_does_not_import_jax():
    _, cmds = _subparsers()
    probe = ("import sys, time; t = time.perf_counter(); from jaxguide import cli\n"
             "try:\n    cli.main(sys.argv[1:])\nexcept SystemExit:\n    pass\n"
             "print('JAX' if 'jax' in sys.modules else 'nojax', time.perf_counter() - t)")
    for argv in (["--help"], *[[c, "--help"] for c in cmds], ["simulate"],
                 ["sweep", "--chunk"]):
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, "-c", probe, *argv], capture_output=True, text=True)
        wall = time.perf_counter() - t0
        last = r.stdout.strip().splitlines()[-1]
        assert last.startswith("nojax"), (argv, last)
        assert wall < 1.0, (argv, wall)          # the whole process, interpreter included


def test_every_option_has_help_with_its_default():
    _, cmds = _subparsers()
    for name, p in cmds.items():
        fmt = p._get_formatter()
        for a in p._actions:
            if not a.option_strings or isinstance(a, argparse._HelpAction):
                continue
            text = fmt._get_help_string(a) or ""
            assert a.help, f"{name} {a.option_strings}: no help"
            if not a.required:
                assert "default" in text.lower(), f"{name} {a.option_strings}: no default: {text}"


@pytest.mark.parametrize("cmd,opt,unit", [("simulate", "--phi", "m/s"), ("simulate", "--amax", "m/s^2"),
                                          ("simulate", "--guidance-dt", "s"), ("simulate", "--dt", "s"),
                                          ("simulate", "--tf", "s")])
def test_physical_options_name_their_unit(cmd, opt, unit):
    _, cmds = _subparsers()
    action = next(a for a in cmds[cmd]._actions if opt in a.option_strings)
    assert unit in action.help.replace(",", " ").split() or f"{unit})" in action.help \
        or f" {unit}" in action.help, action.help


def test_descriptions_are_plain_text_and_rerun_is_described():
    parser, cmds = _subparsers()
    for name, p in cmds.items():
        text = p.format_help()
        assert "``" not in text and ":func:" not in text, name
    assert cmds["rerun"].description and "trajectory" in cmds["rerun"].description
    assert "``" not in parser.format_help()


@pytest.mark.parametrize("cmd", ["simulate", "rerun", "report"])
def test_figure_format_option(cmd):
    _, cmds = _subparsers()
    action = next(a for a in cmds[cmd]._actions if "--format" in a.option_strings)
    assert action.default == "png" and set(action.choices) == {"png", "svg", "pdf"}


def test_sweep_bar_plain_lines_when_not_a_terminal():
    out = io.StringIO()
    bar = SweepBar(out, every_s=3600.0)
    bar(Progress(0, 10, 0.0, 0.0, float("inf"), phase="compiling"))
    bar(Progress(4, 10, 1.0, 4.0, 1.5))             # within every_s: no line
    bar(Progress(10, 10, 2.0, 5.0, 0.0))
    lines = out.getvalue().splitlines()
    assert len(lines) == 2 and "\r" not in out.getvalue()
    assert lines[0].startswith("sweep (compiling…): 0/10 engagements (0.0%)")
    assert lines[1].startswith("sweep: 10/10 engagements (100.0%)") and "eng/s, ETA" in lines[1]


def test_sweep_bar_in_place_on_a_terminal():
    class Tty(io.StringIO):
        def isatty(self):
            return True
    out = Tty()
    bar = SweepBar(out)
    bar(Progress(0, 10, 0.0, 0.0, float("inf"), phase="compiling"))
    bar(Progress(10, 10, 2.0, 5.0, 0.0))
    text = out.getvalue()
    assert "\r" in text and "compiling" in text and "10/10 engagements" in text


def test_report_phase_bars_one_per_phase():
    """One bar per phase, warnings as plain lines; a stream that is not a terminal (a log
    file) gets no once-a-second redraws."""
    import time

    from jaxguide.analysis.report import PhaseBars

    out = io.StringIO()
    say = PhaseBars(out)
    say("report: convergence time")
    time.sleep(1.3)
    assert out.getvalue().count("report: convergence time [") == 1
    say("report: convergence time")
    say("report: warning: hold-out failed (X)")
    say("report: figures")
    say.done("report: a.html")
    text = out.getvalue()
    assert "report: convergence time [00:00]" in text and "report: figures [00:00]" in text
    assert "report: warning: hold-out failed (X)\n" in text and text.endswith("report: a.html\n")
    assert say.bar is None                                   # every bar closed


def test_report_quiet_and_format_reach_the_library(monkeypatch, tmp_path, capsys):
    """--quiet: no progress callable; --format: the figures' format (no simulation run)."""
    from jaxguide.analysis import report

    seen = {}

    def fake(run_dir, out, **kw):
        seen.update(kw)
        return dict(study="s", overall=dict(k=0, n=1, p_hat=0.0, ci_lo=0.0, ci_hi=0.9, upper=0.9),
                    recommendation=dict(recommended_cells=[], recommended_gains=[],
                                        rule="no recommendation"), files=dict(html="r.html"))

    monkeypatch.setattr(report, "build_report", fake)
    assert cli.main(["report", str(tmp_path), "--quiet", "--format", "svg"]) == 0
    assert seen["progress"] is None and seen["fig_format"] == "svg"
    assert cli.main(["report", str(tmp_path)]) == 0
    assert isinstance(seen["progress"], report.PhaseBars) and seen["fig_format"] == "png"
    assert capsys.readouterr().err == ""


def test_pdf_figures_are_embedded_as_png(tmp_path):
    """--format pdf: PDFs in figures/ (linked by report.md), the HTML embeds a PNG of each."""
    from matplotlib.figure import Figure

    from jaxguide.analysis.document import Doc, FigureFiles

    doc = Doc("t", FigureFiles(tmp_path / "figures", "pdf"))
    doc.h(1, "s")
    fig = Figure(figsize=(2, 2))
    fig.subplots().plot([0, 1])
    doc.figure("f", "cap", fig)
    md, htm = doc.write(tmp_path)
    assert (tmp_path / "figures" / "f.pdf").read_bytes().startswith(b"%PDF")
    assert "![cap](figures/f.pdf)" in md.read_text()
    assert 'src="data:image/png;base64,' in htm.read_text()


def test_pareto_labels_do_not_overlap():
    """Clustered Pareto cells: coincident points share a label, the others are de-overlapped."""
    import numpy as np
    import pandas as pd
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from jaxguide.analysis.report_plots import plot_pareto

    rng = np.random.default_rng(1)
    cells = pd.DataFrame({"cell": range(30), "upper": np.r_[np.full(10, 0.007), rng.uniform(0.007, 0.03, 20)],
                          "margin_worst": np.r_[np.full(10, 1.0), rng.uniform(0.9, 1.1, 20)]})
    fig = plot_pareto(cells, "upper", "margin_worst", mask=np.ones(30, bool), x_label="x", y_label="y")
    renderer = FigureCanvasAgg(fig).get_renderer()
    ax = fig.axes[0]
    boxes = [t.get_window_extent(renderer) for t in ax.texts]
    assert any("0, 1, 2" in t.get_text() for t in ax.texts)          # the 10 coincident cells
    overlaps = sum(a.overlaps(b) for i, a in enumerate(boxes) for b in boxes[i + 1:])
    assert overlaps == 0, f"{overlaps} overlapping labels of {len(boxes)}"   # one fixed offset: 1
