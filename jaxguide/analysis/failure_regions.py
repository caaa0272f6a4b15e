"""Where the failures are: a shallow decision tree on the inputs, read as a few rules and
rated on held-out engagements.

A failure rate and Sobol / Morris indices say how often and which inputs matter, not
*where* in input space the failures sit, which is what a designer acts on.  Here:

1. **Features**: the study's dispersed inputs (one column each) and its grid axes;
   **target**: the failure flag (:func:`jaxguide.model.metrics.failed`, the one definition).
2. The engagements are split into two halves by a seeded permutation (for a sensitivity
   design, whole blocks of its rows, which share coordinates): the tree is fitted on one
   half and rated on the other, so a rule's rate is not the optimistic rate of the
   engagements that chose it.
3. A CART tree (scikit-learn, Gini) of depth ≤ :data:`MAX_DEPTH` with at most
   :data:`MAX_LEAVES` leaves of at least :data:`MIN_LEAF_FRACTION` of the half each.  A leaf
   *concentrates failures* when its fit-half failure rate is, at the run's confidence (the
   exact one-sided lower bound), at least :data:`CONCENTRATION` times the half's overall
   rate.  Sibling subtrees of the same kind
   are merged, so each region is one conjunction of thresholds, the rest is "elsewhere".
4. Each region and the rest get their held-out failure count and the exact
   (Clopper–Pearson) interval of :func:`jaxguide.analysis.stats.clopper_pearson`; exact for
   i.i.d. draws, approximate for a space-filling or sensitivity design (its rows are not
   independent), which ``interval_note`` says.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd
from sklearn.tree import DecisionTreeClassifier

from jaxguide.analysis import stats
from jaxguide.model.metrics import failed
from jaxguide.sim.validation import InputError
from jaxguide.study import schema
from jaxguide.study.designs import DESIGNS, block_size
from jaxguide.study.parse import parse_study

MAX_DEPTH = 3
MAX_LEAVES = 6
MIN_LEAF_FRACTION = 0.02
CONCENTRATION = 2.0
#: Fewer failures than this in the fit half: too few to locate.
MIN_FAILURES = 10
SPLIT_SEED = 0
#: The most engagements the tree is fitted on (a seeded subset of a larger fit half: the
#: rules of a shallow tree do not need more, and CART's cost grows as n log n per level).
MAX_FIT_ROWS = 200_000


@dataclasses.dataclass(frozen=True)
class Feature:
    """An input the tree may split on: its results column, the name a reader knows, unit;
    ``finite_max``: set where the column holds +∞ (a grid axis such as ``a_lat_max = inf``),
    which the tree sees as a value above it (a threshold above it reads "= ∞" / "finite")."""

    column: str
    name: str
    unit: str
    finite_max: float | None = None


@dataclasses.dataclass(frozen=True)
class Rule:
    """One region: its conditions ``(feature name, '>' or '≤', threshold, unit)`` and its
    rates on the fit half and on the held-out half (with the exact interval)."""

    conditions: tuple
    fit_n: int
    fit_k: int
    n: int
    k: int
    ci_lo: float
    ci_hi: float

    @property
    def p_hat(self) -> float:
        return self.k / self.n if self.n else math.nan

    @property
    def text(self) -> str:
        """``disturbance.amp_scale > 19.2 and r0 > 22.4 m`` (bounds on one feature merged);
        ``elsewhere`` for the rest (no condition)."""
        return " and ".join(_condition_text(c) for c in self.conditions) or "elsewhere"

    def as_dict(self) -> dict:
        return dict(rule=self.text, conditions=[list(c) for c in self.conditions],
                    fit_n=self.fit_n, fit_k=self.fit_k, n=self.n, k=self.k, p_hat=self.p_hat,
                    ci_lo=self.ci_lo, ci_hi=self.ci_hi)


@dataclasses.dataclass(frozen=True)
class FailureRegions:
    """The regions (worst first), the rest of the input space, and how they were found;
    ``note`` says why there are no rules ('' when there are)."""

    rules: tuple[Rule, ...]
    elsewhere: Rule | None
    features: tuple[str, ...]
    n_fit: int
    n_holdout: int
    confidence: float
    interval_note: str
    note: str = ""

    def as_dict(self) -> dict:
        return dict(rules=[r.as_dict() for r in self.rules],
                    elsewhere=None if self.elsewhere is None else self.elsewhere.as_dict(),
                    features=list(self.features), n_fit=self.n_fit, n_holdout=self.n_holdout,
                    confidence=self.confidence, interval_note=self.interval_note, note=self.note,
                    method=f"CART (depth <= {MAX_DEPTH}, <= {MAX_LEAVES} leaves) fitted on one "
                           "half of the engagements, rated on the other")


def _condition_text(c) -> str:
    name, op, value, unit = c
    if op in ("= ∞", "finite"):
        return f"{name} {op}" if op == "= ∞" else f"{name} finite"
    if op == "in":
        return f"{value[0]:.3g} < {name} ≤ {value[1]:.3g}{unit}"
    return f"{name} {op} {value:.3g}{unit}"


def features_of(study, axes: list[str], df: pd.DataFrame) -> list[Feature]:
    """The dispersed inputs (first column of each; a study's ``[dispersion]`` etc.) and the
    grid axes (``grid.K1`` → ``K1``) present in ``df``, each with its unit."""
    out = []
    for dsp in getattr(study, "dispersions", []):
        out.append(Feature(dsp.source.columns[0], dsp.source.name, _unit(dsp.source.name)))
    for a in axes:
        name = a.removeprefix("grid.")
        out.append(Feature(a, name, _unit(name)))
    return [f for f in out if f.column in df]


def _unit(name: str) -> str:
    """`` m``, `` m/s^2``: the parameter's unit after a space ('' if none or not a parameter)."""
    p = schema.COLUMN_PARAM[schema.ADDRESS[name][0]] if name in schema.ADDRESS else None
    return f" {p.unit}" if p is not None and p.unit else ""


def split_halves(df: pd.DataFrame, sampler: str, n_dispersions: int) -> np.ndarray:
    """True for the rows of the fit half: a seeded permutation of the engagements, or of
    whole blocks of a sensitivity design's rows (``sample // block size`` per cell)."""
    if sampler in DESIGNS and "sample" in df:
        size = block_size(sampler, n_dispersions)
        group = (df.get("cell", 0) * 10**9 + df["sample"] // size).to_numpy()
    else:
        group = np.arange(len(df))
    uniq, inv = np.unique(group, return_inverse=True)
    order = np.random.default_rng(SPLIT_SEED).permutation(uniq.size)
    return (order < (uniq.size + 1) // 2)[inv]


def _kinds(tree, concentrated: np.ndarray) -> dict[int, bool | None]:
    """Per node: True / False if every leaf under it does / does not concentrate failures,
    None if mixed (merging equal siblings makes each region one path)."""
    t, kind = tree.tree_, {}

    def visit(node: int):
        left, right = t.children_left[node], t.children_right[node]
        if left < 0:
            kind[node] = bool(concentrated[node])
        else:
            a, b = visit(left), visit(right)
            kind[node] = a if a == b else None
        return kind[node]

    visit(0)
    return kind


def _regions(tree, kind: dict, features: list[Feature]) -> list[tuple[tuple, list[int]]]:
    """(conditions, leaves) of each maximal subtree that concentrates failures; a feature's
    bounds along the path merged to one condition (``>``, ``≤`` or ``in`` (lo, hi])."""
    t, out = tree.tree_, []

    def leaves(node: int) -> list[int]:
        if t.children_left[node] < 0:
            return [node]
        return leaves(t.children_left[node]) + leaves(t.children_right[node])

    def walk(node: int, lo: dict, hi: dict):
        if kind[node] is True:
            out.append((_conditions(lo, hi, features), leaves(node)))
            return
        if kind[node] is False or t.children_left[node] < 0:
            return
        f, thr = int(t.feature[node]), float(t.threshold[node])
        walk(t.children_left[node], lo, {**hi, f: min(hi.get(f, math.inf), thr)})
        walk(t.children_right[node], {**lo, f: max(lo.get(f, -math.inf), thr)}, hi)

    walk(0, {}, {})
    return out


def _conditions(lo: dict, hi: dict, features: list[Feature]) -> tuple:
    out = []
    for f in sorted(set(lo) | set(hi)):
        ft = features[f]
        top = ft.finite_max
        if top is not None and lo.get(f, -math.inf) >= top:      # above every finite value
            out.append((ft.name, "= ∞", math.inf, ""))
            continue
        if top is not None and hi.get(f, -math.inf) >= top:      # "≤ stand-in": finite
            hi = {k: v for k, v in hi.items() if k != f}
            if f not in lo:
                out.append((ft.name, "finite", math.inf, ""))
                continue
        if f in lo and f in hi:
            out.append((ft.name, "in", (lo[f], hi[f]), ft.unit))
        elif f in lo:
            out.append((ft.name, ">", lo[f], ft.unit))
        else:
            out.append((ft.name, "≤", hi[f], ft.unit))
    return tuple(out)


def _rule(conditions, fit_in: np.ndarray, fit_y: np.ndarray, hold_in: np.ndarray,
          hold_y: np.ndarray, confidence: float) -> Rule:
    n, k = int(hold_in.sum()), int(hold_y[hold_in].sum())
    lo, hi = stats.clopper_pearson(k, n, confidence)
    return Rule(conditions, int(fit_in.sum()), int(fit_y[fit_in].sum()), n, k, lo, hi)


def _empty(features, n_fit, n_hold, confidence, note) -> FailureRegions:
    return FailureRegions((), None, tuple(f.name for f in features), n_fit, n_hold, confidence,
                          "", note)


def _matrix(df: pd.DataFrame, features: list[Feature]) -> tuple[np.ndarray, list[Feature]]:
    """The features as a float matrix, +∞ replaced by a stand-in above the column's finite
    values (the tree needs finite inputs), each such feature marked with its ``finite_max``."""
    X = df[[f.column for f in features]].to_numpy(dtype=float, copy=True)
    out = []
    for j, f in enumerate(features):
        inf = np.isposinf(X[:, j])
        if inf.any():
            finite = X[~inf, j]
            top = float(finite.max()) if finite.size else 0.0
            span = float(finite.max() - finite.min()) if finite.size else 1.0
            X[inf, j] = top + max(span, 1.0)
            f = dataclasses.replace(f, finite_max=top)
        out.append(f)
    return X, out


def failure_regions(df: pd.DataFrame, features: list[Feature], sampler: str = "random",
                    n_dispersions: int = 0,
                    confidence: float = stats.DEFAULT_CONFIDENCE) -> FailureRegions:
    """The regions of input space where failures concentrate (see the module docstring)."""
    y = np.asarray(failed(df), bool)
    fit = split_halves(df, sampler, n_dispersions)
    hold = ~fit
    if fit.sum() > MAX_FIT_ROWS:
        keep = np.random.default_rng(SPLIT_SEED).choice(np.flatnonzero(fit), MAX_FIT_ROWS,
                                                        replace=False)
        fit = np.zeros_like(fit)
        fit[keep] = True
    n_fit, n_hold = int(fit.sum()), int(hold.sum())
    if not features:
        return _empty(features, n_fit, n_hold, confidence, "no dispersed input or grid axis")
    if int(y[fit].sum()) < MIN_FAILURES:
        return _empty(features, n_fit, n_hold, confidence,
                      f"too few failures to locate: {int(y[fit].sum())} in the fit half "
                      f"(needs >= {MIN_FAILURES})")
    X, features = _matrix(df, features)
    tree = DecisionTreeClassifier(max_depth=MAX_DEPTH, max_leaf_nodes=MAX_LEAVES,
                                  min_samples_leaf=max(1, int(MIN_LEAF_FRACTION * n_fit)),
                                  random_state=SPLIT_SEED).fit(X[fit], y[fit])
    t = tree.tree_
    # value holds class fractions (scikit-learn >= 1.4) or counts: normalise either
    rate = t.value[:, 0, list(tree.classes_).index(True)] / t.value[:, 0, :].sum(axis=1)
    n_node = t.n_node_samples
    k_node = np.rint(rate * n_node)
    # a leaf concentrates failures if, at the run's confidence, its rate is CONCENTRATION
    # times the half's: the exact one-sided lower bound (a noise leaf of a few more
    # failures than its share does not pass)
    lower = 1.0 - stats.upper_bound(n_node - k_node, n_node, confidence)
    concentrated = lower >= CONCENTRATION * y[fit].mean()
    leaf_fit, leaf_hold = tree.apply(X[fit]), tree.apply(X[hold])
    rules, covered_fit, covered_hold = [], np.zeros(n_fit, bool), np.zeros(n_hold, bool)
    for conds, leaves in _regions(tree, _kinds(tree, concentrated), features):
        in_fit, in_hold = np.isin(leaf_fit, leaves), np.isin(leaf_hold, leaves)
        rules.append(_rule(conds, in_fit, y[fit], in_hold, y[hold], confidence))
        covered_fit |= in_fit
        covered_hold |= in_hold
    if not rules:
        return _empty(features, n_fit, n_hold, confidence,
                      f"no region concentrates failures (no leaf at {CONCENTRATION:g}x the overall rate "
                      f"at {confidence:g} confidence)")
    rules.sort(key=lambda r: -r.p_hat if r.n else 0.0)
    rest = _rule((), ~covered_fit, y[fit], ~covered_hold, y[hold], confidence)
    note = "" if sampler == "random" else (f"approximate: {sampler} rows are not independent, "
                                           "the interval treats them as i.i.d.")
    return FailureRegions(tuple(rules), rest, tuple(f.name for f in features), n_fit, n_hold,
                          confidence, note or "exact (Clopper-Pearson) on held-out engagements")


def run_regions(run, study, df: pd.DataFrame, sampler: str,
                confidence: float = stats.DEFAULT_CONFIDENCE) -> FailureRegions:
    """:func:`failure_regions` of a run (:class:`jaxguide.study.rundir.Run`) and its parsed
    study (None if unreadable: the grid axes only)."""
    n_disp = len(study.dispersions) if study is not None else 0
    return failure_regions(df, features_of(study, run.axes, df), sampler, n_disp, confidence)


def parsed_study(run):
    """The run's study (``study.toml``) parsed, or None if it has none or it no longer
    parses (a run written by an older jaxguide)."""
    try:
        return parse_study(run.study) if run.study else None
    except InputError:
        return None
