"""Streaming per-engagement metrics, accumulated in the scan carry.

Memory is O(1) in simulated time.  The names are an interface reused by the
sweep tables and reports:

eps_min, eps_max, eps_final, eps_ss (mean |ε| over the last ``ss_fraction``
of the run; NaN when that window holds no finite sample: undefined, not 0), eps_ss_max
(max |ε| over the same window, NaN likewise), violated (ε left (−a, b) at any sample),
t_violation (the crossing time, interpolated inside the step that crossed, NaN if none),
margin_min (min over time of min(b − ε, ε + a)), r_min,
v_err_final (V_P − V_d at the end), a_r_peak, a_gamma_peak, a_chi_peak
(peak |command| flown), effort (∫ J dt of the allocation cost), nonfinite
(the state became NaN/Inf; accumulators then freeze at their last finite value),
t_settle (settling time: the first sample time after which |ε| ≤ SETTLE_BAND · min(a, b)
for the rest of the run; inf if ε is outside that band at the end or the state became
non-finite, 0 if it never left the band), resolution (the worst step-resolution
indicator before the run stopped, :func:`resolution_indicator`, leaving out the last
approach to a crossing, :func:`in_approach`; > 1: a step did not resolve the dynamics), unresolved (resolution > 1), proximity (max of |ṙ| dt / margin
over the samples inside the set: > 1, the run came within one step of a bound).

**Stop at the crossing.**  The law is undefined outside (−a, b) (the barrier term has
its pole on the bounds), so a run stops at the first sample outside: that sample is
folded in (``margin_min`` ≤ 0), then the accumulators freeze (and the simulator freezes
the state, :func:`jaxguide.sim.stepkit.close_step`).  A violation therefore never
becomes non-finite; ``nonfinite`` is left for genuine numerical failures inside the set.
The crossing time is the first root of the cubic Hermite interpolant of ε over that
step, from ε and ṙ at both ends (:func:`crossing_time`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxguide.model.guidance import Command
from jaxguide.model.params import Bounds

METRIC_NAMES = ("eps_min", "eps_max", "eps_final", "eps_ss", "violated", "t_violation",
                "margin_min", "r_min", "v_err_final", "a_r_peak", "a_gamma_peak",
                "a_chi_peak", "effort", "nonfinite", "t_settle", "eps_ss_max", "resolution",
                "unresolved", "proximity")

#: Settling band of ``t_settle`` as a fraction of min(a, b): the report's default
#: convergence tolerance, streamed so that the report needs no re-simulation for it.
SETTLE_BAND = 0.1

#: A step resolves the range when |Δr| ≤ JUMP_TOL (V_P + V_T) dt: no physical motion moves
#: the range faster than the two speeds (RK4 stages at D_min-floor commands do).
JUMP_TOL = 1.1
#: Explicit stability edge of the sampled fast mode on the decaying side (the command is
#: held over the step, so ε_{k+1} ≈ ε_k + dt α(ε_k): Euler's edge, docs/guidance_rate.md).
DECAY_EDGE = 2.0
#: Largest dt α'(ε) resolved on the growing side ε² > 3c²/5, where α' > 0 amplifies errors.
GROW_EDGE = 1.0
#: Largest turn of the pursuer's velocity per step, rad: |a_lat| dt / V_P beyond it the held
#: command turns the velocity too far for the step to follow the geometry ...
TURN_TOL = 0.5
#: ... which decides a verdict only near a bound: within this fraction of min(a, b) of it
#: (the law's first command turns by radians in one 10 ms step in every paper-like start).
NEAR_FRACTION = 0.5
#: The last approach to a crossing is left out of ``resolution``: where the margin is below
#: what the closing speed covers in this time, s.  There the barrier term's pole drives the
#: commands to the D_min floor at any step; the crossing time it can move is within the
#: refinement's tolerance (jaxguide.study.refine.CROSSING_TOL).
APPROACH_TIME = 0.05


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
    rdot_last: jnp.ndarray      # ṙ of the last folded sample (the crossing's, once stopped)
    cross_eps0: jnp.ndarray     # ε and ṙ at the start of the step that crossed
    cross_rdot0: jnp.ndarray
    ss_abs_max: jnp.ndarray     # max |ε| over the steady-state window
    resolution: jnp.ndarray     # running max of resolution_indicator
    proximity: jnp.ndarray      # running max of proximity_indicator
    stl: tuple = ()             # requirement node states (jaxguide.stl.stream), () without

    @property
    def stopped(self):
        """The run has stopped: ε left (−a, b) or the state became non-finite."""
        return self.nonfinite | ~jnp.isnan(self.t_violation)

    @property
    def violated(self):
        """ε left (−a, b) at a sample: the first such time is recorded."""
        return ~jnp.isnan(self.t_violation)

    def margin_min(self, bounds: Bounds):
        """min over the samples of min(b − ε, ε + a)."""
        return jnp.minimum(bounds.b - self.eps_max, self.eps_min + bounds.a)


def init(r, bounds: Bounds, v_err, rdot=None) -> Accumulator:
    """Accumulator holding the t = 0 sample (``rdot``: its ṙ, default 0)."""
    eps = r - bounds.r_d
    zero = jnp.zeros_like(eps)
    rdot = zero if rdot is None else rdot + zero
    settled = _in_settle_band(eps, bounds)
    return Accumulator(eps, eps, r, jnp.where(_outside(eps, bounds), zero, jnp.nan), zero,
                       jnp.zeros(jnp.shape(eps), jnp.int32), zero, zero, zero, zero,
                       ~jnp.isfinite(eps), eps, v_err, jnp.where(settled, zero, jnp.inf),
                       rdot, eps, rdot, zero, zero, zero)


def _in_settle_band(eps, bounds: Bounds):
    return jnp.abs(eps) <= SETTLE_BAND * jnp.minimum(bounds.a, bounds.b)


def _outside(eps, bounds: Bounds):
    return (eps <= -bounds.a) | (eps >= bounds.b)


def barrier_rate_steps(eps, bounds: Bounds, K1, dt):
    """dt |α'(ε)| of the sliding dynamics ε̇ = α(ε), as a fraction of what the step resolves.

    α'(ε) = −K1 ε² (3c² − 5ε²) (c = b above r_d, a below): on the decaying side
    (ε² < 3c²/5) a sampled step is stable for dt |α'| < :data:`DECAY_EDGE`; on the
    growing side, up to 2 K1 c⁴ at the barrier, it must resolve the growth,
    dt α' ≤ :data:`GROW_EDGE` (:func:`jaxguide.model.theory.barrier_rate`).
    """
    c = jnp.where(eps > 0, bounds.b, bounds.a)
    e2, c2 = eps * eps, c * c
    slope = K1 * e2 * (5.0 * e2 - 3.0 * c2)          # = α'(ε)
    return dt * jnp.where(slope > 0, slope / GROW_EDGE, -slope / DECAY_EDGE)


def resolution_indicator(eps, r_prev, r, speeds, turn, bounds: Bounds, K1, dt):
    """The worst of three step-resolution indicators of a step ending at range r, each
    normalized so that > 1 means the step does not resolve the dynamics:

    * the range jump |Δr| / (JUMP_TOL (V_P + V_T) dt) (``speeds`` = V_P + V_T);
    * the turn per step |a_lat| dt / V_P / TURN_TOL (``turn`` = |a_lat| / V_P, rad/s),
      within NEAR_FRACTION · min(a, b) of a bound;
    * the barrier rate :func:`barrier_rate_steps`.
    """
    jump = jnp.abs(r - r_prev) / (JUMP_TOL * speeds * dt)
    margin = jnp.minimum(bounds.b - eps, eps + bounds.a)
    close = margin < NEAR_FRACTION * jnp.minimum(bounds.a, bounds.b)
    return jnp.maximum(jnp.maximum(jump, jnp.where(close, turn * (dt / TURN_TOL), 0.0)),
                       barrier_rate_steps(eps, bounds, K1, dt))


def in_approach(eps, rdot, bounds: Bounds):
    """The sample is on the last approach to a bound (:data:`APPROACH_TIME`)."""
    margin = jnp.minimum(bounds.b - eps, eps + bounds.a)
    return margin < APPROACH_TIME * jnp.abs(rdot)


def proximity_indicator(eps, rdot, bounds: Bounds, dt):
    """|ṙ| dt / margin: > 1, the next step may cross a bound, so the step decides whether
    the run does (a sample outside the set, margin ≤ 0, is the crossing and scores 0)."""
    margin = jnp.minimum(bounds.b - eps, eps + bounds.a)
    return jnp.where(margin > 0, jnp.abs(rdot) * dt / jnp.where(margin > 0, margin, 1.0), 0.0)


def folds(acc: Accumulator, eps, v_err, cmd: Command, active=True):
    """``(running, go)``: the run had not stopped before this sample (and the step is not
    padding), and the sample is folded in (running and finite)."""
    running = active & ~acc.stopped
    return running, running & jnp.isfinite(eps) & jnp.isfinite(v_err) & jnp.isfinite(cmd.J)


def update(acc: Accumulator, t, r, v_err, cmd: Command, bounds: Bounds, dt,
           in_ss_window, active=True, *, rdot, speeds, turn, K1) -> Accumulator:
    """Fold in the sample at time t (state after a step flown with ``cmd``).

    ``rdot`` is ṙ at the sample, ``speeds`` V_P + V_T, ``turn`` the turn rate
    |a_lat| / V_P the step flew, ``K1`` the gain (for :func:`resolution_indicator`).  ``active`` masks padding steps of a decimated
    scan.  Once the run has stopped (:attr:`Accumulator.stopped`: the previous
    sample was outside the set, or the state became non-finite inside it) the
    accumulators stop changing; ``nonfinite`` is set only by a non-finite sample
    of a running engagement.
    """
    eps = r - bounds.r_d
    running, go = folds(acc, eps, v_err, cmd, active)
    nonfinite = acc.nonfinite | (running & ~go)
    # Every field below is its own loop over the batch (XLA's CPU fusion has one output per
    # loop) and copies cheap producers into each.
    crossing = go & _outside(eps, bounds)

    def upd(old, new):
        return jnp.where(go, new, old)

    return Accumulator(
        eps_min=upd(acc.eps_min, jnp.minimum(acc.eps_min, eps)),
        eps_max=upd(acc.eps_max, jnp.maximum(acc.eps_max, eps)),
        r_min=upd(acc.r_min, jnp.minimum(acc.r_min, r)),
        t_violation=jnp.where(crossing, t, acc.t_violation),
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
        rdot_last=upd(acc.rdot_last, rdot),
        cross_eps0=jnp.where(crossing, acc.eps_last, acc.cross_eps0),
        cross_rdot0=jnp.where(crossing, acc.rdot_last, acc.cross_rdot0),
        ss_abs_max=upd(acc.ss_abs_max, jnp.where(in_ss_window, jnp.maximum(acc.ss_abs_max,
                                                                             jnp.abs(eps)),
                                                 acc.ss_abs_max)),
        resolution=upd(acc.resolution, jnp.where(in_approach(eps, rdot, bounds), acc.resolution,
                                                 jnp.maximum(acc.resolution, resolution_indicator(
            eps, acc.eps_last + bounds.r_d, r, speeds, turn, bounds, K1, dt)))),
        proximity=upd(acc.proximity, jnp.maximum(acc.proximity,
                                                 proximity_indicator(eps, rdot, bounds, dt))),
    )


def crossing_time(acc: Accumulator, bounds: Bounds, dt):
    """The crossing time inside the step that left (−a, b); NaN where none did.

    The step [t₁ − dt, t₁] ends at the first sample outside (ε₁ = ``eps_last``,
    ṙ₁ = ``rdot_last``, frozen there) and starts inside (``cross_eps0``,
    ``cross_rdot0``); ε on it is the cubic Hermite interpolant of those values and
    slopes, and the crossing is its first root of ε = b (or −a): the first of 8
    sub-intervals where it changes side, then bisection to the float's resolution.
    A run outside at t = 0 crossed at 0.
    """
    e0, e1 = acc.cross_eps0, acc.eps_last
    d0, d1 = acc.cross_rdot0 * dt, acc.rdot_last * dt
    level = jnp.where(e1 >= bounds.b, bounds.b, -bounds.a)
    side = jnp.where(e1 >= bounds.b, 1.0, -1.0)

    def outside(tau):     # the interpolant is on the far side of the crossed bound
        t2, t3 = tau * tau, tau * tau * tau
        h = ((2 * t3 - 3 * t2 + 1) * e0 + (t3 - 2 * t2 + tau) * d0
             + (-2 * t3 + 3 * t2) * e1 + (t3 - t2) * d1)
        return side * (h - level) >= 0

    grid = jnp.arange(1, 9, dtype=e0.dtype) / 8                 # sub-interval ends
    first = jnp.argmax(jnp.stack([outside(g) for g in grid]), axis=0)
    lo, hi = first.astype(e0.dtype) / 8, (first + 1).astype(e0.dtype) / 8

    def bisect(_, bracket):
        lo, hi = bracket
        mid = 0.5 * (lo + hi)
        out = outside(mid)
        return jnp.where(out, lo, mid), jnp.where(out, mid, hi)

    _, hi = jax.lax.fori_loop(0, jnp.finfo(e0.dtype).nmant + 1, bisect, (lo, hi))
    at_start = acc.t_violation == 0
    return jnp.where(at_start, acc.t_violation, acc.t_violation - dt + hi * dt)


def finalize(acc: Accumulator, bounds: Bounds, dt) -> dict:
    """The metric dict (names in :data:`METRIC_NAMES`) of the run with these ``bounds``
    and step ``dt``."""
    # an empty window (ss_fraction·n_steps < 1, or stopped before it) is undefined
    in_window = acc.ss_count > 0
    return dict(
        eps_min=acc.eps_min, eps_max=acc.eps_max, eps_final=acc.eps_last,
        eps_ss=jnp.where(in_window,
                         acc.ss_sum / jnp.maximum(acc.ss_count, 1).astype(acc.ss_sum.dtype),
                         jnp.nan),
        violated=acc.violated, t_violation=crossing_time(acc, bounds, dt),
        margin_min=acc.margin_min(bounds),
        r_min=acc.r_min, v_err_final=acc.v_err_last, a_r_peak=acc.a_r_peak,
        a_gamma_peak=acc.a_gamma_peak, a_chi_peak=acc.a_chi_peak, effort=acc.effort,
        nonfinite=acc.nonfinite, t_settle=acc.t_settle,
        eps_ss_max=jnp.where(in_window, acc.ss_abs_max, jnp.nan),
        resolution=acc.resolution, unresolved=acc.resolution > 1.0, proximity=acc.proximity,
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
