"""Streaming per-engagement metrics, accumulated in the scan carry.

Memory is O(1) in simulated time.  The names are an interface reused by the
sweep tables and reports:

eps_min, eps_max, eps_final, eps_ss (mean |ε| over the last ``ss_fraction``
of the run; NaN when that window holds no finite sample: undefined, not 0), violated (ε left (−a, b) at any sample), t_violation (first such
time, NaN if none), margin_min (min over time of min(b − ε, ε + a)), r_min,
v_err_final (V_P − V_d at the end), a_r_peak, a_gamma_peak, a_chi_peak
(peak |command| flown), effort (∫ J dt of the allocation cost), nonfinite
(the state became NaN/Inf; accumulators then freeze at their last finite value),
t_settle (settling time: the first sample time after which |ε| ≤ SETTLE_BAND · min(a, b)
for the rest of the run; inf if ε is outside that band at the end or the state became
non-finite, 0 if it never left the band).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from jaxguide.model.guidance import Command
from jaxguide.model.params import Bounds

METRIC_NAMES = ("eps_min", "eps_max", "eps_final", "eps_ss", "violated", "t_violation",
                "margin_min", "r_min", "v_err_final", "a_r_peak", "a_gamma_peak",
                "a_chi_peak", "effort", "nonfinite", "t_settle")

#: Settling band of ``t_settle`` as a fraction of min(a, b): the report's default
#: convergence tolerance, streamed so that the report needs no re-simulation for it.
SETTLE_BAND = 0.1


class Accumulator(NamedTuple):
    """The scan carry of the metrics: one (batch,) array per field, each updated by its own
    loop over the batch every step, so a metric that follows from others is derived in
    :func:`finalize` instead of carried: ``violated`` is ``t_violation`` not NaN, and
    ``margin_min`` is ``min(b − eps_max, eps_min + a)`` (bit for bit: x ↦ b − x and
    x ↦ x + a round monotonically, so the minimum over time commutes with them)."""

    eps_min: jnp.ndarray
    eps_max: jnp.ndarray
    r_min: jnp.ndarray
    t_violation: jnp.ndarray
    ss_sum: jnp.ndarray
    ss_count: jnp.ndarray
    a_r_peak: jnp.ndarray
    a_gamma_peak: jnp.ndarray
    a_chi_peak: jnp.ndarray
    effort: jnp.ndarray
    nonfinite: jnp.ndarray
    eps_last: jnp.ndarray
    v_err_last: jnp.ndarray
    t_settle: jnp.ndarray

    @property
    def violated(self):
        """ε left (−a, b) at a sample: the first such time is recorded."""
        return ~jnp.isnan(self.t_violation)

    def margin_min(self, bounds: Bounds):
        """min over the samples of min(b − ε, ε + a)."""
        return jnp.minimum(bounds.b - self.eps_max, self.eps_min + bounds.a)


def init(r, bounds: Bounds, v_err) -> Accumulator:
    """Accumulator holding the t = 0 sample."""
    eps = r - bounds.r_d
    zero = jnp.zeros_like(eps)
    settled = _in_settle_band(eps, bounds)
    return Accumulator(eps, eps, r, jnp.where(_outside(eps, bounds), zero, jnp.nan), zero,
                       jnp.zeros(jnp.shape(eps), jnp.int32), zero, zero, zero, zero,
                       ~jnp.isfinite(eps), eps, v_err, jnp.where(settled, zero, jnp.inf))


def _in_settle_band(eps, bounds: Bounds):
    return jnp.abs(eps) <= SETTLE_BAND * jnp.minimum(bounds.a, bounds.b)


def _outside(eps, bounds: Bounds):
    return (eps <= -bounds.a) | (eps >= bounds.b)


def update(acc: Accumulator, t, r, v_err, cmd: Command, bounds: Bounds, dt,
           in_ss_window, active=True) -> Accumulator:
    """Fold in the sample at time t (state after a step flown with ``cmd``).

    ``active`` masks padding steps of a decimated scan.  Once the state is
    non-finite the accumulators stop changing (they keep the last finite
    values) and ``nonfinite`` is set.
    """
    eps = r - bounds.r_d
    finite = jnp.isfinite(eps) & jnp.isfinite(v_err) & jnp.isfinite(cmd.J)
    nonfinite = acc.nonfinite | (active & ~finite)
    # Every field below is its own loop over the batch (XLA's CPU fusion has one output per
    # loop) and copies cheap producers into each; written with the new ``nonfinite`` (itself
    # a field, so stored once) they read it instead of redoing the finiteness test of the state.
    go = active & ~nonfinite            # = active & finite & ~acc.nonfinite

    def upd(old, new):
        return jnp.where(go, new, old)

    return Accumulator(
        eps_min=upd(acc.eps_min, jnp.minimum(acc.eps_min, eps)),
        eps_max=upd(acc.eps_max, jnp.maximum(acc.eps_max, eps)),
        r_min=upd(acc.r_min, jnp.minimum(acc.r_min, r)),
        t_violation=jnp.where(go & _outside(eps, bounds) & jnp.isnan(acc.t_violation), t,
                              acc.t_violation),
        ss_sum=upd(acc.ss_sum, acc.ss_sum + jnp.where(in_ss_window, jnp.abs(eps), 0.0)),
        ss_count=acc.ss_count + (go & in_ss_window).astype(jnp.int32),
        a_r_peak=upd(acc.a_r_peak, jnp.maximum(acc.a_r_peak, jnp.abs(cmd.a_r))),
        a_gamma_peak=upd(acc.a_gamma_peak, jnp.maximum(acc.a_gamma_peak, jnp.abs(cmd.a_gamma))),
        a_chi_peak=upd(acc.a_chi_peak, jnp.maximum(acc.a_chi_peak, jnp.abs(cmd.a_chi))),
        effort=upd(acc.effort, acc.effort + cmd.J * dt),
        nonfinite=nonfinite,
        eps_last=upd(acc.eps_last, eps),
        v_err_last=upd(acc.v_err_last, v_err),
        # outside the band: not settled (yet); first sample back inside: the candidate time;
        # a non-finite state never settles
        t_settle=jnp.where(nonfinite, jnp.inf, upd(acc.t_settle, jnp.where(
            _in_settle_band(eps, bounds), jnp.minimum(acc.t_settle, t), jnp.inf))),
    )


def finalize(acc: Accumulator, bounds: Bounds) -> dict:
    """The metric dict (names in :data:`METRIC_NAMES`) of the run with these ``bounds``."""
    return dict(
        eps_min=acc.eps_min, eps_max=acc.eps_max, eps_final=acc.eps_last,
        # an empty window (ss_fraction·n_steps < 1, or non-finite before it) is undefined
        eps_ss=jnp.where(acc.ss_count > 0,
                         acc.ss_sum / jnp.maximum(acc.ss_count, 1).astype(acc.ss_sum.dtype),
                         jnp.nan),
        violated=acc.violated, t_violation=acc.t_violation, margin_min=acc.margin_min(bounds),
        r_min=acc.r_min, v_err_final=acc.v_err_last, a_r_peak=acc.a_r_peak,
        a_gamma_peak=acc.a_gamma_peak, a_chi_peak=acc.a_chi_peak, effort=acc.effort,
        nonfinite=acc.nonfinite, t_settle=acc.t_settle,
    )


def _flag(m, name) -> np.ndarray:
    """A boolean metric as a bool array; a missing value (NaN) reads as True (no verdict)."""
    v = np.asarray(m[name])
    if v.dtype.kind == "f" or v.dtype == object:
        return np.where(np.isnan(v.astype(float)), True, v.astype(bool))
    return v.astype(bool)


def failed(m):
    """The one failure definition: ε left (−a, b) (``violated``) or the state became non-finite.

    ``m`` is anything indexable by metric name: a metric dict of arrays, a
    results table (missing values count as failed: an engagement with no
    verdict is not a success).  Every count of failures in jaxguide is a sum
    of this mask.
    """
    return _flag(m, "violated") | _flag(m, "nonfinite")


def ss_evaluated(m) -> np.ndarray:
    """True where the steady-state bound test was evaluated: the state stayed finite and the
    ε_ss window held samples (``eps_ss`` is NaN, "not evaluated", when it was empty, e.g.
    ``ss_fraction · n_steps < 1``).  Such an engagement neither holds nor fails a bound.
    Without an ``eps_ss`` entry: every finite engagement."""
    finite = ~_flag(m, "nonfinite")
    return finite & ~np.isnan(np.asarray(m["eps_ss"], dtype=float)) if "eps_ss" in m else finite


def worst_order(m) -> np.ndarray:
    """Positions of the engagements whose state stayed finite, smallest ``margin_min`` first
    (a missing margin last): the worst engagement is the worst *violation* by margin (or, with
    no violation, the closest call).  A non-finite engagement is a numerical failure whose
    frozen metrics rank nothing; it is listed apart (:func:`nonfinite_positions`).  The sweep's
    closing lines, ``meta.json``'s summary and the report all take the worst from here."""
    mm = np.asarray(m["margin_min"], dtype=float)
    finite = np.flatnonzero(~_flag(m, "nonfinite"))
    key = np.where(np.isnan(mm[finite]), np.inf, mm[finite])
    return finite[np.argsort(key, kind="stable")]


def nonfinite_positions(m) -> np.ndarray:
    """Positions of the engagements whose state became non-finite, in table order."""
    return np.flatnonzero(_flag(m, "nonfinite"))


def ss_fractions(m) -> dict:
    """The steady-state claims on one denominator: among the finite engagements whose ε_ss was
    evaluated (:func:`ss_evaluated`, ``evaluated``) those where the printed bound is defined
    (``printed_defined``) and where both bounds are (``both_defined``); ``printed_holds``
    (of ``printed_defined``), ``printed_holds_both`` and ``corrected_holds_both`` (both of
    ``both_defined``, so the pair compares the two bounds on the same engagements).  NaN
    where a denominator is 0.  The sweep's closing lines and the report print these."""
    ev = ss_evaluated(m)

    def defined(col):
        return ~np.isnan(np.asarray(m[col], dtype=float)) if col in m else np.ones_like(ev)

    printed = ev & defined("ss_bound_printed")
    both = printed & defined("ss_bound_corrected")

    def frac(mask, col):
        return float(_flag(m, col)[mask].mean()) if mask.any() and col in m else float("nan")

    return dict(evaluated=int(ev.sum()), printed_defined=int(printed.sum()),
                both_defined=int(both.sum()), printed_holds=frac(printed, "ss_bound_holds"),
                printed_holds_both=frac(both, "ss_bound_holds"),
                corrected_holds_both=frac(both, "ss_bound_corrected_holds"))


def compared_margin(m) -> np.ndarray:
    """``margin_min`` as every comparison must see it: −inf where the state became non-finite
    (or the margin is missing), so ``compared_margin(m) <= 0`` is exactly :func:`failed`
    (or no margin at all).

    The streaming metrics freeze at the last finite sample, so the stored
    ``margin_min`` of a diverged run is the margin *before* it diverged: a
    search or estimator comparing it would count the run as safe.
    """
    mm = np.asarray(m["margin_min"], dtype=float)
    return np.where(_flag(m, "nonfinite") | np.isnan(mm), -np.inf, mm)
