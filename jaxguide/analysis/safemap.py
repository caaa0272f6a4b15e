"""The adaptive safe-region map of two gain axes: geometry, verdicts, refinement, comparison.

``jaxguide map STUDY.toml --axes K1,K2 --target-p P`` (:mod:`jaxguide.analysis.safemap_run`
runs it) asks, for every point of a K1 × K2 rectangle, whether the failure probability
``p`` (:func:`jaxguide.model.metrics.failed`: violated or non-finite) of an engagement with
those gains and the study's dispersions is below ``P``.

* **Cells.** A coarse ``coarse × coarse`` grid of cells over ``[min, max]`` of each axis's
  study values, spaced in log or linear coordinates as the study's axis is
  (:func:`axis_scale`).  A cell of depth ``d`` is one of ``coarse·2^d`` per axis; it stands
  for its centre (geometric centre on a log axis): all its engagements use the centre's
  gains, with i.i.d. draws of the study's dispersions.  A cell is split into four children
  (quadtree) that start with fresh samples, so every cell's samples are its own.
* **Looks.** A cell receives engagements in looks of ``per_look``; after look ``j``
  (``n = j·per_look``, a fixed schedule) its verdict is computed from
  :func:`jaxguide.analysis.intervals.failure_interval` (Clopper–Pearson, i.i.d. draws).
* **Verdict and its error.** ``safe`` (p < P) when the upper limit is below P, ``unsafe``
  (p ≥ P) when the lower limit is at least P, else ``undecided``.  A cell is looked at
  at most ``looks`` times, so each look uses one-sided limits at level ``1 − α/looks``
  (α = 1 − confidence; a two-sided interval at ``1 − 2α/looks``): for any true p exactly
  one of the two decided verdicts is wrong, and by Bonferroni over the looks of the fixed
  schedule, P(a cell ever gets the wrong decided verdict) ≤ Σ_j α/looks = α, whatever the
  data-dependent decisions to stop or split (``tests/test_map.py`` checks it against
  sequences of Bernoulli draws, and that a per-look level without the correction fails).
  The error is per cell, not simultaneous over the map: :func:`map_error` states the
  expected number of wrongly decided cells, and :func:`holm_safe` the cells safe
  family-wise (Holm over every possible cell), for a claim about the safe region.
* **Refinement** (:func:`plan_round`): a cell with no look yet gets one; a cell below the
  final depth is split when it is undecided after :data:`SPLIT_AFTER_LOOKS` looks, or when
  an edge-adjacent cell has a different verdict (the boundary runs between them); a cell at
  the final depth that is undecided gets more looks (up to ``looks``).  It stops at the
  resolution (nothing left to do) or at the budget.
* **Dense baseline** (``dense=True``): every cell of the final resolution with
  ``looks·per_look`` engagements, one look at the plain level; :func:`compare` counts the
  final-resolution cells whose verdicts differ.

The dispersion draws of a look are a function of (seed, cell, look) only (:func:`block_key`),
so the map and its dense baseline draw the same inputs for the cells both evaluate.
Engagement ids run 0 … N−1 in the order of the rounds (a run directory's convention; the
in-simulation random inputs follow the id), a deterministic function of the study and
the settings, so the results do not depend on the chunk size.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd

from jaxguide.analysis.intervals import failure_interval
from jaxguide.analysis.sizes import SPLIT_AFTER_LOOKS

VERDICTS = ("safe", "unsafe", "undecided")
ERROR_CONTROL = "bonferroni-over-looks"
#: offset of the draw keys, so a map's draws never coincide with a sweep's per-cell draws
BLOCK_KEY0 = 2**40
CELL_COLUMNS = ("cell", "depth", "i", "j", "lo_1", "hi_1", "lo_2", "hi_2", "n", "k", "looks",
                "p_hat", "ci_lo", "ci_hi", "look_confidence", "method", "error_control",
                "verdict")


@dataclasses.dataclass(frozen=True)
class MapAxis:
    """One mapped axis: the study's parameter name, its range and spacing."""

    name: str
    lo: float
    hi: float
    log: bool

    def to_unit(self, x):
        """Value(s) → [0, 1] along the axis (in log coordinates on a log axis)."""
        x = np.asarray(x, dtype=float)
        if self.log:
            return (np.log(x) - math.log(self.lo)) / (math.log(self.hi) - math.log(self.lo))
        return (x - self.lo) / (self.hi - self.lo)

    def from_unit(self, u):
        u = np.asarray(u, dtype=float)
        if self.log:
            return np.exp(math.log(self.lo) + u * (math.log(self.hi) - math.log(self.lo)))
        return self.lo + u * (self.hi - self.lo)


def axis_scale(values, spec=None) -> bool:
    """Whether a study axis is logarithmic: ``{logspace = ...}`` yes, ``{linspace = ...}``
    no; a list is log when its values are positive and their ratios are more even than
    their differences (``[1, 2.5, 6, 15, 40]`` yes, ``[0.002, 0.004, 0.006]`` no)."""
    if isinstance(spec, dict):
        return "logspace" in spec
    v = np.sort(np.asarray(values, dtype=float))
    if v.size < 3 or v[0] <= 0:
        return bool(v.size == 2 and v[0] > 0 and v[1] / v[0] >= 10)

    def spread(d):
        return float(np.std(d) / np.mean(d)) if np.mean(d) > 0 else math.inf

    return spread(np.diff(np.log(v))) < spread(np.diff(v))


@dataclasses.dataclass(frozen=True)
class MapSpec:
    """The map's settings (what, besides the study, determines its results)."""

    axes: tuple[MapAxis, MapAxis]
    target_p: float
    confidence: float = 0.95
    coarse: int = 4
    depth: int = 2
    per_look: int = 100
    looks: int = 4
    budget: int | None = None
    dense: bool = False
    requirement: str | None = None    # the STL requirement whose failures count (None: barrier)

    @property
    def resolution(self) -> int:
        """Cells per axis at the final depth."""
        return self.coarse * 2**self.depth

    def canonical(self) -> dict:
        d = dataclasses.asdict(self)
        d["axes"] = [dataclasses.asdict(a) for a in self.axes]
        if d["requirement"] is None:      # maps of the barrier verdict keep their settings
            del d["requirement"]
        return d


# --------------------------------------------------------------------------- geometry and ids


def side(spec: MapSpec, depth: int) -> int:
    return spec.coarse * 2**depth


def cell_uid(spec: MapSpec, depth: int, i: int, j: int) -> int:
    """A unique integer per quadtree cell: the cells of shallower depths first, then C order."""
    offset = sum(side(spec, e) ** 2 for e in range(depth))
    return offset + i * side(spec, depth) + j


def block_key(spec: MapSpec, uid: int, look: int) -> int:
    """The draw key of look ``look`` (0-based) of cell ``uid``: its dispersion draws are a
    function of (seed, key) only, so a cell's looks draw the same inputs whenever they run."""
    return BLOCK_KEY0 + uid * spec.looks + look


def cell_bounds(spec: MapSpec, depth: int, i: int, j: int) -> tuple[float, float, float, float]:
    """(lo_1, hi_1, lo_2, hi_2) in axis values (i indexes axis 1, j axis 2)."""
    s = side(spec, depth)
    a1, a2 = spec.axes
    return (float(a1.from_unit(i / s)), float(a1.from_unit((i + 1) / s)),
            float(a2.from_unit(j / s)), float(a2.from_unit((j + 1) / s)))


def cell_centre(spec: MapSpec, depth: int, i: int, j: int) -> tuple[float, float]:
    """The cell's centre in axis values (the geometric mean of its bounds on a log axis)."""
    s = side(spec, depth)
    return (float(spec.axes[0].from_unit((i + 0.5) / s)),
            float(spec.axes[1].from_unit((j + 0.5) / s)))


# --------------------------------------------------------------------------- verdicts


def look_confidence(spec: MapSpec, looks: int | None = None) -> float:
    """Two-sided level of each look's interval: one-sided limits at 1 − α/looks each."""
    L = spec.looks if looks is None else looks
    return 1.0 - 2.0 * (1.0 - spec.confidence) / L


def verdict(k: int, n: int, target_p: float, confidence_two_sided: float) -> dict:
    """Interval (Clopper–Pearson via :func:`failure_interval`) and verdict of k failures in n."""
    if n == 0:
        return dict(p_hat=math.nan, ci_lo=math.nan, ci_hi=math.nan, method="none",
                    verdict="undecided")
    fails = np.zeros(n, bool)
    fails[:k] = True
    iv = failure_interval(fails, "random", confidence=confidence_two_sided)
    v = ("safe" if iv["ci_hi"] < target_p else
         "unsafe" if iv["ci_lo"] >= target_p else "undecided")
    return dict(p_hat=iv["p_hat"], ci_lo=iv["ci_lo"], ci_hi=iv["ci_hi"], method=iv["method"],
                verdict=v)


@dataclasses.dataclass
class Cell:
    """One quadtree cell: position, data so far, verdict."""

    depth: int
    i: int
    j: int
    uid: int
    looks: int = 0
    n: int = 0
    k: int = 0
    result: dict = dataclasses.field(default_factory=lambda: verdict(0, 0, 0.0, 0.5))

    @property
    def verdict(self) -> str:
        return self.result["verdict"]

    def add_look(self, k: int, n: int, spec: MapSpec) -> None:
        self.looks, self.n, self.k = self.looks + 1, self.n + n, self.k + k
        L = 1 if spec.dense else spec.looks
        self.result = verdict(self.k, self.n, spec.target_p, look_confidence(spec, L))


def initial_cells(spec: MapSpec) -> list[Cell]:
    """The coarse grid (or, dense, every cell of the final resolution)."""
    d = spec.depth if spec.dense else 0
    s = side(spec, d)
    return [Cell(d, i, j, cell_uid(spec, d, i, j)) for i in range(s) for j in range(s)]


def children(spec: MapSpec, c: Cell) -> list[Cell]:
    d = c.depth + 1
    return [Cell(d, 2 * c.i + a, 2 * c.j + b, cell_uid(spec, d, 2 * c.i + a, 2 * c.j + b))
            for a in (0, 1) for b in (0, 1)]


def raster(spec: MapSpec, cells: list[Cell], values) -> np.ndarray:
    """``values`` (one per cell) painted on the final-resolution grid (axis 1 = rows)."""
    R = spec.resolution
    out = np.empty((R, R), dtype=object)
    for c, v in zip(cells, values):
        f = 2 ** (spec.depth - c.depth)
        out[c.i * f:(c.i + 1) * f, c.j * f:(c.j + 1) * f] = v
    return out


def disagreeing(spec: MapSpec, cells: list[Cell]) -> set[int]:
    """Indices of the cells with an edge-adjacent cell of a different verdict (cells not
    looked at yet have no verdict and disagree with nobody)."""
    idx = raster(spec, cells, range(len(cells))).astype(np.int64)
    verd = np.array([c.verdict for c in cells])
    seen = np.array([c.looks > 0 for c in cells])
    out: set[int] = set()
    for a, b in ((idx[1:, :], idx[:-1, :]), (idx[:, 1:], idx[:, :-1])):
        diff = (verd[a] != verd[b]) & seen[a] & seen[b]
        out.update(a[diff].tolist())
        out.update(b[diff].tolist())
    return out


def plan_round(spec: MapSpec, cells: list[Cell]) -> tuple[list[Cell], list[Cell]]:
    """One refinement step: ``(cells after splitting, the cells that get a look now)``.

    Looks are requested in priority order: new cells first (coarsest first), then
    undecided cells whose interval is narrowest around P (closest to a decision).
    """
    L = 1 if spec.dense else spec.looks
    split_after = 1 if spec.dense else SPLIT_AFTER_LOOKS
    disagree = disagreeing(spec, cells) if not spec.dense else set()
    out: list[Cell] = []
    for idx, c in enumerate(cells):
        splittable = c.depth < spec.depth and c.looks >= 1
        if splittable and (idx in disagree or (c.verdict == "undecided"
                                               and c.looks >= split_after)):
            out.extend(children(spec, c))
        else:
            out.append(c)
    wanted = [c for c in out if c.looks == 0 or (c.verdict == "undecided" and c.looks < L
                                                 and (c.depth == spec.depth or spec.dense
                                                      or c.looks < split_after))]
    wanted.sort(key=lambda c: (c.looks > 0, c.depth,
                               c.result["ci_hi"] - c.result["ci_lo"] if c.looks else 0.0, c.uid))
    return out, wanted


def refine(spec: MapSpec, look, progress=None) -> tuple[list[Cell], dict]:
    """Run the refinement to the final depth or the budget.

    ``look(wanted)`` gives the wanted cells their next look (dense: all looks at once)
    and returns ``{uid: (k, n)}``.  Returns the final cells and ``rounds``, ``stop``
    (``"resolution"`` or ``"budget"``), ``engagements`` (every engagement, those of
    split cells included).
    """
    cells, used, rounds, stop = initial_cells(spec), 0, 0, "resolution"
    cost = spec.per_look * (spec.looks if spec.dense else 1)
    while True:
        cells, wanted = plan_round(spec, cells)
        if spec.budget is not None and len(wanted) * cost > spec.budget - used:
            wanted, stop = wanted[:max(spec.budget - used, 0) // cost], "budget"
        if not wanted:
            break
        counts = look(wanted)
        for c in wanted:
            k, n = counts[c.uid]
            c.add_look(int(k), int(n), spec)
            used += int(n)
        rounds += 1
        if progress is not None:
            progress(rounds, used)
        if stop == "budget":
            break
    return cells, dict(rounds=rounds, stop=stop, engagements=used)


# --------------------------------------------------------------------------- map-wide error


def possible_cells(spec: MapSpec) -> int:
    """Every cell the refinement could ever look at (each depth's full grid; dense: the final
    one): a number fixed before any data, the family a map-wide claim is corrected over."""
    depths = [spec.depth] if spec.dense else range(spec.depth + 1)
    return int(sum(side(spec, d) ** 2 for d in depths))


def safe_p_value(k, n, spec: MapSpec):
    """The p-value of "p ≥ P" (the cell is not safe) after k failures in n: the binomial
    P(K ≤ k | n, P), times the looks a cell can have (Bonferroni over looks, as the per-cell
    verdict): valid whatever look the cell stopped at; 1 where n = 0."""
    from scipy.stats import binom   # local: the map's only use of scipy.stats

    L = 1 if spec.dense else spec.looks
    k, n = np.asarray(k, float), np.asarray(n, float)
    with np.errstate(invalid="ignore"):
        pv = np.minimum(1.0, L * binom.cdf(k, n, spec.target_p))
    return np.where(n > 0, pv, 1.0)


def holm_safe(spec: MapSpec, frame: pd.DataFrame) -> np.ndarray:
    """Cells of ``frame`` (``cells.parquet``) safe by Holm's step-down over the
    :func:`possible_cells` hypotheses "p ≥ P" at level α = 1 − confidence (cells never looked
    at count with p-value 1): P(any cell called safe has p ≥ P) ≤ α, a claim about the
    whole safe region, unlike the per-cell verdicts."""
    alpha, m = 1.0 - spec.confidence, possible_cells(spec)
    pv = safe_p_value(frame["k"].to_numpy(), frame["n"].to_numpy(), spec)
    out = np.zeros(len(pv), bool)
    for rank, i in enumerate(np.argsort(pv, kind="stable")):
        if pv[i] > alpha / (m - rank):
            break
        out[i] = True
    return out


def map_error(spec: MapSpec, frame: pd.DataFrame) -> dict:
    """What the map's verdicts claim together: ``expected_wrong_max`` (each decided cell is
    wrong with probability ≤ α, so the expected number of wrongly decided cells is at most α
    times the decided cells), ``decided``, and the family-wise safe region
    (:func:`holm_safe`): ``holm_safe`` cells over ``holm_hypotheses`` at level ``alpha``."""
    alpha = 1.0 - spec.confidence
    decided = int((frame["verdict"] != "undecided").sum())
    return dict(alpha=alpha, decided=decided, expected_wrong_max=alpha * decided,
                per_cell_note="each cell's verdict is wrong with probability at most alpha; "
                              "the map as a whole is not: expected_wrong_max bounds the "
                              "expected number of wrong cells",
                holm_safe=int(holm_safe(spec, frame).sum()), holm_hypotheses=possible_cells(spec),
                holm_method="holm step-down over every possible cell, p-values Bonferroni "
                            "over looks")


# --------------------------------------------------------------------------- tables


def cell_frame(spec: MapSpec, cells: list[Cell]) -> pd.DataFrame:
    """``cells.parquet``: one row per final cell (columns :data:`CELL_COLUMNS` and the axes)."""
    a1, a2 = (a.name for a in spec.axes)
    L = 1 if spec.dense else spec.looks
    rows = []
    for c in sorted(cells, key=lambda c: (c.depth, c.i, c.j)):
        lo1, hi1, lo2, hi2 = cell_bounds(spec, c.depth, c.i, c.j)
        x1, x2 = cell_centre(spec, c.depth, c.i, c.j)
        rows.append({a1: x1, a2: x2, "cell": c.uid, "depth": c.depth, "i": c.i, "j": c.j,
                     "lo_1": lo1, "hi_1": hi1, "lo_2": lo2, "hi_2": hi2, "n": c.n, "k": c.k,
                     "looks": c.looks, "p_hat": c.result["p_hat"], "ci_lo": c.result["ci_lo"],
                     "ci_hi": c.result["ci_hi"], "look_confidence": look_confidence(spec, L),
                     "method": c.result["method"],
                     "error_control": "single-look" if spec.dense else ERROR_CONTROL,
                     "verdict": c.verdict})
    return pd.DataFrame(rows, columns=[a1, a2, *CELL_COLUMNS])


def cells_from_frame(frame: pd.DataFrame) -> list[Cell]:
    """Final cells back from ``cells.parquet`` (for the raster and the comparison)."""
    return [Cell(int(r.depth), int(r.i), int(r.j), int(r.cell), int(r.looks), int(r.n), int(r.k),
                 dict(p_hat=r.p_hat, ci_lo=r.ci_lo, ci_hi=r.ci_hi, method=r.method,
                      verdict=r.verdict)) for r in frame.itertuples()]


def compare(spec: MapSpec, map_cells: pd.DataFrame, dense_cells: pd.DataFrame,
            map_engagements: int, dense_engagements: int) -> dict:
    """Final-resolution cells whose verdicts differ between a map and its dense grid.

    ``contradictions``: safe in one, unsafe in the other; ``differ``: any difference
    (a decided verdict against undecided included); ``engagements_fraction``: the map's
    engagements (all of them, those of split cells included) over the dense grid's.
    """
    vm = raster(spec, cells_from_frame(map_cells), map_cells["verdict"])
    vd = raster(spec, cells_from_frame(dense_cells), dense_cells["verdict"])
    if any(v is None for v in np.concatenate([vm.ravel(), vd.ravel()])):
        raise ValueError("compare: a table does not cover the final-resolution grid")
    differ = vm != vd
    contra = ((vm == "safe") & (vd == "unsafe")) | ((vm == "unsafe") & (vd == "safe"))
    n_map, n_dense = int(map_engagements), int(dense_engagements)
    return dict(cells=int(vm.size), differ=int(differ.sum()), contradictions=int(contra.sum()),
                map_engagements=n_map, dense_engagements=n_dense,
                engagements_fraction=n_map / n_dense if n_dense else math.nan,
                counts_map={v: int((vm == v).sum()) for v in VERDICTS},
                counts_dense={v: int((vd == v).sum()) for v in VERDICTS})
