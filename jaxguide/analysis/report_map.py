"""The report's "Safe-region map" section (:func:`section`) and the ``map`` entry of
``summary.json`` (:func:`map_summary`), when the run directory was written by ``jaxguide map``.
"""

from __future__ import annotations

from pathlib import Path

from jaxguide.analysis import safemap as sm
from jaxguide.analysis import safemap_plot
from jaxguide.analysis.document import Doc
from jaxguide.analysis.safemap_run import CELLS, FIGURE, is_map_dir, load_map

#: undecided cells listed at most
MAX_LISTED = 30


def map_summary(run_dir) -> dict | None:
    """``map.json`` of the run directory plus the paths of its files (None: no map)."""
    if not is_map_dir(run_dir):
        return None
    _, _, info = load_map(run_dir)
    return {**info, "cells_file": str(Path(run_dir) / CELLS),
            "figure": str(Path(run_dir) / FIGURE)}


def _error_text(spec: sm.MapSpec, info: dict) -> str:
    if spec.dense:
        return (f"Dense grid: every cell has {spec.looks * spec.per_look} engagements and one "
                f"look; one-sided Clopper–Pearson limits at {spec.confidence:g}.")
    alpha = 1.0 - spec.confidence
    return (f"Each cell is looked at after every {spec.per_look} engagements, at most "
            f"{spec.looks} times; every look uses one-sided Clopper–Pearson limits at "
            f"1 − α/{spec.looks} = {1 - alpha / spec.looks:.4g} (two-sided "
            f"{info['look_confidence']:.4g}), so by Bonferroni over the looks a cell's "
            f"verdict is wrong with probability at most α = {alpha:g}, whatever the "
            "decisions to stop or split.  The error is per cell, not simultaneous over the map.")


def _map_wide_text(info: dict) -> str:
    """The map-wide claim: expected wrong cells and the family-wise safe region."""
    e = info.get("map_error")
    if not e:
        return ""
    return (f"**Map-wide**: with {e['decided']} decided cells, the expected number of wrongly "
            f"decided cells is at most {e['expected_wrong_max']:.3g} (α per cell); the cells "
            "are not a safe region at that level.  Family-wise (Holm's step-down over the "
            f"{e['holm_hypotheses']} possible cells, level α = {e['alpha']:g}): "
            f"**{e['holm_safe']} cell(s) safe**, the region a \"safe for every gain in it\" "
            "claim may use (column `safe_family_wise` of cells.parquet).")


def section(doc: Doc, run_dir) -> None:
    """Add the map section to ``doc`` if ``run_dir`` holds a map (else nothing)."""
    if not is_map_dir(run_dir):
        return
    spec, cells, info = load_map(run_dir)
    a1, a2 = spec.axes
    v = info["verdicts"]
    doc.h(1, "Safe-region map")
    doc.p(f"Is P(failure) < {spec.target_p:g}?  {a1.name} × {a2.name} over "
          f"[{a1.lo:g}, {a1.hi:g}] ({'log' if a1.log else 'linear'}) × [{a2.lo:g}, {a2.hi:g}] "
          f"({'log' if a2.log else 'linear'}); coarse {spec.coarse} × {spec.coarse}, final "
          f"resolution {spec.resolution} × {spec.resolution}.  **{v['safe']} safe, "
          f"{v['unsafe']} unsafe, {v['undecided']} undecided** of {info['cells']} cells, "
          f"{info['engagements']} engagements in {info['rounds']} rounds (stopped at the "
          f"{info['stop']}).  A cell's engagements all use its centre's gains.")
    doc.p(_error_text(spec, info))
    if _map_wide_text(info):
        doc.p(_map_wide_text(info))
    doc.figure("safe_region_map", f"Cells coloured by verdict against P = {spec.target_p:g}; "
               "black: the estimated boundary p̂ = P.", safemap_plot.map_figure, spec, cells,
               info["engagements"])
    doc.table(cells.groupby(["depth", "verdict"]).size().unstack(fill_value=0).reset_index())
    und = cells[cells["verdict"] == "undecided"]
    if len(und):
        first = f"; first {MAX_LISTED}" if len(und) > MAX_LISTED else ""
        doc.p(f"Undecided cells ({len(und)}{first}):")
        doc.table(und[[a1.name, a2.name, "depth", "n", "k", "p_hat", "ci_lo", "ci_hi"]].head(MAX_LISTED))
