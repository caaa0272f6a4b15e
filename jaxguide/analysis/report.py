"""Statistical safety report of a sweep run: ``report.html`` (self-contained: figures as
``data:`` URIs, inline CSS, no scripts), ``report.md`` with ``figures/``, and ``summary.json``.
:func:`build_report` computes the summary (:mod:`jaxguide.analysis.report_summary`), renders it
(:mod:`jaxguide.analysis.report_render`) and writes the files.
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

from tqdm import tqdm

from jaxguide.analysis import report_map, report_render, report_sensitivity
from jaxguide.analysis.document import FigureFiles
from jaxguide.analysis.report_summary import compute_summary
from jaxguide.analysis.safemap_run import is_map_dir, load_map
from jaxguide.analysis.sensitivity import INDICES_FILE, is_sensitivity_run, read_indices
from jaxguide.sim import jsonio
from jaxguide.study.rundir import load_run


def build_report(run_dir, out=None, *, fig_format: str = "png", figure_helpers: int | None = 0,
                 progress=print, **options) -> dict:
    """Write ``report.html``, ``report.md`` (+ ``figures/``) and ``summary.json`` of ``run_dir``
    (written by ``jaxguide sweep``) to ``out`` (default ``RUN_DIR/report``).

    ``fig_format``: png (150 dpi), svg or pdf.  ``figure_helpers``: processes that draw the
    figures while the gain sensitivities and the hold-out run
    (:class:`jaxguide.analysis.plots.FigureWriter`; None: one per core beyond the first).
    ``progress``: a callable for progress lines (None: silent; :class:`PhaseBars`: one bar per
    phase); its ``done`` method, if any, takes the last line.  ``options``: the fields of
    :class:`jaxguide.analysis.report_summary.ReportOptions`.  Returns the summary dict
    (DataFrames where ``summary.json`` holds tables) with ``files``, the paths written; raises
    :class:`jaxguide.sim.validation.InputError` if ``run_dir`` is not a finished run directory.
    """
    say = progress or (lambda *_: None)
    t_start = time.perf_counter()
    run = load_run(run_dir)
    check_files(run.dir)
    out = Path(out) if out is not None else run.dir / "report"
    out.mkdir(parents=True, exist_ok=True)
    with FigureFiles(out / "figures", fig_format, helpers=figure_helpers) as figures:

        def draw_meanwhile(so_far) -> None:   # the figures need no gain sensitivity or hold-out
            say("report: figures (drawn while the re-simulations run)")
            report_render.render(so_far, figures)

        summary = compute_summary(run, say=say, **options, before_long_runs=(
            draw_meanwhile if figures.in_background else None))
        doc = report_render.render(summary, figures)
        say("report: writing (the last figures)")
        result = summary.as_dict()
        # sections of run directories written by 'jaxguide map' and 'jaxguide sensitivity'
        for key, extra in (("map", report_map.map_summary(run.dir)),
                           ("sensitivity", report_sensitivity.sensitivity_summary(
                               summary.sensitivity_indices, run.dir))):
            if extra is not None:
                result[key] = extra
    result["report_wall_s"] = round(time.perf_counter() - t_start, 3)
    report_render.footer(doc, result["report_wall_s"])
    md, htm = doc.write(out)
    summary.cells.to_csv(out / report_render.CELLS_CSV, index=False)
    (out / "summary.json").write_text(jsonio.dumps(result, indent=2) + "\n")
    result["files"] = dict(html=str(htm), md=str(md), json=str(out / "summary.json"),
                           cells=str(out / report_render.CELLS_CSV))
    getattr(progress, "done", say)(f"report: {htm}, {md}, {out / 'summary.json'}")
    return result


def check_files(run_dir) -> None:
    """Read the files of a map's or a sensitivity run's directory that the report uses, so a
    damaged one is refused (InputError naming it) before anything is computed or written."""
    if is_map_dir(run_dir):
        load_map(run_dir)
    indices = Path(run_dir) / INDICES_FILE
    if indices.is_file() and is_sensitivity_run(run_dir):
        read_indices(indices)


class PhaseBars:
    """``build_report``'s progress as tqdm bars on stderr: each "report: …" phase gets its own
    bar showing its elapsed time (refreshed every second), closed when the next one starts, and
    a percentage with its ETA once the phase reports its size (:meth:`update`: the hold-out);
    warnings print as plain lines."""

    def __init__(self, stream=None):
        self.stream = stream if stream is not None else sys.stderr
        self.bar = self._stop = None

    def __call__(self, msg: str) -> None:
        if "warning" in msg:
            self.done(msg)
            return
        self.close()
        self.bar = bar = tqdm(total=None, desc=msg, file=self.stream, bar_format="{desc} [{elapsed}]")
        self._stop = stop = threading.Event()

        def tick() -> None:     # tqdm redraws only on an update: show the elapsed time grow
            while not stop.wait(1.0):
                bar.refresh()
        if getattr(self.stream, "isatty", lambda: False)():   # a log file gets no redraws
            threading.Thread(target=tick, daemon=True).start()

    def update(self, done: int, total: int) -> None:
        """The current phase's progress: ``done`` of ``total`` engagements, shown as a
        percentage with its ETA (tqdm's, from the rate so far)."""
        if self.bar is None:
            return
        if self.bar.total != total:
            self.bar.total = total
            self.bar.bar_format = "{desc}: {percentage:3.0f}% {n_fmt}/{total_fmt} [{elapsed}<{remaining}]"
        self.bar.update(done - self.bar.n)

    def done(self, msg: str) -> None:
        """Close the last bar and print ``msg`` as a plain line."""
        self.close()
        tqdm.write(msg, file=self.stream)

    def close(self) -> None:
        if self.bar is not None:
            self._stop.set()
            self.bar.close()
            self.bar = None
