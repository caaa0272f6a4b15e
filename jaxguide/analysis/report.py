"""Statistical safety report of a sweep run: ``report.html``, ``report.md``, ``summary.json``.

Input: a run directory written by ``jaxguide sweep`` (``study.toml``,
``meta.json``, ``results.parquet``; :func:`jaxguide.study.rundir.load_run`).
Output (``--out``, default ``RUN_DIR/report``):

* ``report.html`` — self-contained (PNGs embedded as base64 ``data:`` URIs,
  inline CSS, no scripts): opens offline;
* ``report.md`` with the PNGs beside it in ``figures/``;
* ``summary.json`` — the numbers of the report, machine-readable.

:func:`build_report` computes the summary
(:func:`jaxguide.analysis.report_summary.compute_summary`), renders it
(:func:`jaxguide.analysis.report_render.render`) and writes the files.  What it
computes:

* **Failure** of an engagement: :func:`jaxguide.model.metrics.failed`, i.e. the
  range error left the safe set (``violated``) *or* the state became non-finite
  (``nonfinite``; safety unknown, counted as a failure — conservative).
  The count of each is reported separately.
* **Violation probability**, overall and per grid cell
  (:func:`jaxguide.analysis.cells.cell_table`), with the exact two-sided
  Clopper–Pearson 95 % interval and the exact one-sided 95 % upper bound; for
  zero failures also the closed form 1 − 0.05^(1/n) and the rule of three 3/n
  (:mod:`jaxguide.analysis.stats`).  The overall figure pools engagements of
  different cells: it is the probability for an engagement drawn uniformly
  from the study's grid, not a property of any one gain.
* **Zero-failure sample size** to certify a target probability (default
  1e-3 at 95 %).
* **Grid figures** over the two main grid axes (the first two of the study;
  a third gives one panel per value; more are pooled — the marginal over the
  rest; one axis gives line plots).
* **Steady-state bound verdict** (:mod:`jaxguide.analysis.steady_state`):
  fraction of finite engagements (where the bound is defined; the corrected
  one is not where |Δ| ≥ K2) in which the printed and the corrected bound
  hold, and the cells where either fails in some engagement.
* **Worst engagements** (smallest ``margin_min``; non-finite first), each
  re-simulated with its trajectory (:mod:`jaxguide.analysis.resimulate`) and
  plotted, with the exact ``jaxguide rerun`` command.
* **Gain recommendation**: Pareto set of grid cells over (violation upper
  bound ↓, worst margin ↑, median effort ↓, convergence time ↓).
  *Convergence time*: the first time after which |ε| stays below
  ``conv_tol`` · min(a, b) to the end of the run (∞ if it never settles); a
  cell is rated by the 90th percentile over its engagements.  At the default
  ``conv_tol`` (:data:`jaxguide.model.metrics.SETTLE_BAND`) it is the streamed
  metric ``t_settle`` of every engagement; at another, or for a run written
  before ``t_settle`` existed, ``conv_samples`` engagements per cell are
  re-simulated with their trajectory.  *Recommended*: the Pareto
  cells without any observed failure (else those with the smallest upper
  bound), ranked by upper bound, convergence time, worst margin, effort.
  They are chosen on the same samples that rate them (optimistic);
  ``--holdout N`` re-runs the top recommended cells with N fresh samples (a
  new seed) and reports those intervals separately.
* **Gain sensitivities** of one engagement of the top recommended cell
  (:func:`jaxguide.analysis.tuning.gain_sensitivities`).
* **What drives failures**, when the run directory holds a sensitivity study
  (``jaxguide sensitivity``): Sobol indices or Morris effects per output
  (:mod:`jaxguide.analysis.report_sensitivity`).
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

from tqdm import tqdm

from jaxguide.analysis import report_map, report_render, report_sensitivity, stats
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
        figure_helpers: processes that share the drawing of the figures
            (:func:`jaxguide.analysis.plots.save_figures`; None: one per core beyond the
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
    summary = compute_summary(run, worst, holdout, confidence=confidence, target_p=target_p,
                              conv_samples=conv_samples, conv_tol=conv_tol,
                              holdout_cells=holdout_cells, holdout_seed=holdout_seed,
                              rerun=rerun, sensitivities=sensitivities, say=say)
    doc = report_render.render(summary, say)
    result = summary.as_dict()
    # sections of run directories written by 'jaxguide map' and 'jaxguide sensitivity'
    for key, extra in (("map", report_map.map_summary(run.dir)),
                       ("sensitivity", report_sensitivity.sensitivity_summary(run.dir))):
        if extra is not None:
            result[key] = extra
    result["report_wall_s"] = round(time.perf_counter() - t_start, 3)
    report_render.footer(doc, result["report_wall_s"])
    md, htm = doc.write(out, out / "figures", fig_format, figure_helpers=figure_helpers)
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
