"""Statistical safety report of a sweep run: ``report.html``, ``report.md``, ``summary.json``.

Input: a run directory written by ``jaxguide sweep`` (:func:`jaxguide.study.rundir.load_run`).
Output (``--out``, default ``RUN_DIR/report``): ``report.html``, self-contained (figures
embedded as ``data:`` URIs, inline CSS, no scripts: opens offline); ``report.md`` with the
figures beside it in ``figures/``; ``summary.json``, the report's numbers.

:func:`build_report` computes the summary
(:func:`jaxguide.analysis.report_summary.compute_summary`: failure = violated or non-finite,
:func:`jaxguide.model.metrics.failed`; intervals valid for the sampling design,
:mod:`jaxguide.analysis.intervals`; per-cell aggregation, :mod:`jaxguide.analysis.cells`;
steady-state verdict, :mod:`jaxguide.analysis.steady_state`; worst engagements, hold-out and
gain sensitivities re-simulated, :mod:`jaxguide.analysis.resimulate`), renders it
(:func:`jaxguide.analysis.report_render.render`, which also states every definition in the
report's own text) and writes the files.  The figures are drawn while the gain sensitivities
and the hold-out run (:class:`jaxguide.analysis.document.FigureFiles`).
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

from tqdm import tqdm

from jaxguide.analysis import report_map, report_render, report_sensitivity, stats
from jaxguide.analysis.document import FigureFiles
from jaxguide.analysis.report_summary import compute_summary
from jaxguide.model.metrics import SETTLE_BAND
from jaxguide.sim import jsonio
from jaxguide.study.rundir import load_run


def build_report(run_dir, out=None, worst: int = 5, holdout: int = 0, *,
                 confidence: float = stats.DEFAULT_CONFIDENCE, target_p: float = 1e-3,
                 conv_samples: int = 8, conv_tol: float = SETTLE_BAND, holdout_cells: int = 3,
                 holdout_seed: int | None = None, rerun: bool = True,
                 sensitivities: bool = True, fig_format: str = "png",
                 figure_helpers: int | None = 0, progress=print) -> dict:
    """Write ``report.html``, ``report.md`` (+ ``figures/``) and ``summary.json``.

    Args:
        run_dir: a directory written by ``jaxguide sweep``.
        out: output directory (default ``RUN_DIR/report``).
        worst: number of worst engagements to tabulate and re-simulate.
        holdout: fresh samples per recommended cell (0 = none).
        confidence: level of all intervals.
        target_p: violation probability to certify with zero failures.
        conv_samples: engagements per cell re-simulated for the convergence
            time when it is not streamed (0 = leave convergence time out of the
            recommendation).
        conv_tol: settling band as a fraction of min(a, b).
        holdout_cells: how many of the ranked Pareto cells the hold-out re-runs.
        holdout_seed: seed of the hold-out (default: the run's seed + 1).
        rerun: re-simulate at all (False: no trajectories, no convergence time).
        sensitivities: add the gain sensitivities (forward mode and finite
            differences) of one engagement of the top recommended cell, over
            min(tf, 20 s); a failure there leaves a note, the report is still written.
        fig_format: format of the figures in ``figures/``: png (150 dpi), svg or pdf.
        figure_helpers: processes that draw the figures while the gain sensitivities and
            the hold-out run (:class:`jaxguide.analysis.plots.FigureWriter`; None: one per core beyond the
            first; the ``jaxguide`` command's choice, default 0 for library callers).
        progress: a callable for progress lines (None: silent; :func:`phase_progress`:
            one tqdm bar per phase).

    Returns:
        The summary dict (also written to ``summary.json``; DataFrames where the
        file holds tables) and ``files``, the paths written.

    Raises:
        jaxguide.sim.validation.InputError: ``run_dir`` is not a finished run directory.
    """
    say = progress or (lambda *_: None)
    t_start = time.perf_counter()
    run = load_run(run_dir)
    out = Path(out) if out is not None else run.dir / "report"
    out.mkdir(parents=True, exist_ok=True)
    with FigureFiles(out / "figures", fig_format, helpers=figure_helpers) as figures:

        def draw_meanwhile(so_far) -> None:   # the figures need no gain sensitivity or hold-out
            say("report: figures")
            report_render.render(so_far, figures)

        summary = compute_summary(run, worst, holdout, confidence=confidence, target_p=target_p,
                                  conv_samples=conv_samples, conv_tol=conv_tol,
                                  holdout_cells=holdout_cells, holdout_seed=holdout_seed,
                                  rerun=rerun, sensitivities=sensitivities, say=say,
                                  before_long_runs=draw_meanwhile)
        doc = report_render.render(summary, figures)
        say("report: writing (the last figures)")
        result = summary.as_dict()
        # sections of run directories written by 'jaxguide map' and 'jaxguide sensitivity'
        for key, extra in (("map", report_map.map_summary(run.dir)),
                           ("sensitivity", report_sensitivity.sensitivity_summary(run.dir))):
            if extra is not None:
                result[key] = extra
    result["report_wall_s"] = round(time.perf_counter() - t_start, 3)
    report_render.footer(doc, result["report_wall_s"])
    md, htm = doc.write(out)
    (out / "summary.json").write_text(jsonio.dumps(result, indent=2) + "\n")
    result["files"] = dict(html=str(htm), md=str(md), json=str(out / "summary.json"))
    (progress.done if isinstance(progress, PhaseBars) else say)(
        f"report: {htm}, {md}, {out / 'summary.json'}")
    return result


class PhaseBars:
    """``build_report``'s progress as tqdm bars on stderr: each "report: …" phase gets its own
    bar showing its elapsed time (refreshed every second), closed when the next one starts."""

    def __init__(self, stream=None):
        self.stream = stream if stream is not None else sys.stderr
        self.bar, self._stop = None, threading.Event()

    def __call__(self, msg: str) -> None:
        self.close()
        if "warning" in msg:
            tqdm.write(msg, file=self.stream)
            return
        self.bar = tqdm(total=None, desc=msg, file=self.stream, bar_format="{desc} [{elapsed}]")
        self._stop = threading.Event()
        threading.Thread(target=self._tick, args=(self.bar, self._stop), daemon=True).start()

    @staticmethod
    def _tick(bar, stop) -> None:
        while not stop.wait(1.0):
            bar.refresh()

    def done(self, msg: str) -> None:
        """Close the last bar and print ``msg`` as a plain line."""
        self.close()
        tqdm.write(msg, file=self.stream)

    def close(self) -> None:
        if self.bar is not None:
            self._stop.set()
            self.bar.close()
            self.bar = None


def phase_progress(stream=None) -> PhaseBars:
    """A ``progress`` for :func:`build_report`: one bar per re-simulation phase."""
    return PhaseBars(stream)
