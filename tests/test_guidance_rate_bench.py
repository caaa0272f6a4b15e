"""The named commands behind docs/guidance_rate.md (benchmarks/guidance_rate.py): the orbit
period from mean crossings (not FFT bins) and the 20 Hz verdict / spread of a conventions table."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks import guidance_rate as gr  # noqa: E402


def test_crossing_period_is_not_bin_limited():
    # 50 s window, 0.02 Hz FFT bins: a 13.3 s period is between the bins 12.5 s and 16.7 s.
    t = np.arange(0.0, 50.0, 0.02)
    assert gr.crossing_period(t, np.sin(2 * np.pi * t / 13.3 + 0.3)) == pytest.approx(13.3, rel=1e-3)
    assert np.isnan(gr.crossing_period(t[:100], np.sin(2 * np.pi * t[:100] / 13.3)))


def _table():
    rows = []
    for sc in ("ST", "MT"):
        for hold in ("inertial", "turning"):
            for att_p in (12.5, 6.5):
                for dt in (0.01, 0.05):
                    eps = 0.1 + (0.5 if att_p == 12.5 else 0.0) + (0.1 if hold == "turning" else 0.0)
                    rows.append(dict(scenario=sc, hold=hold, guidance_dt=dt, phi=2.0, att_p=att_p,
                                     att_rate_max=np.inf, n=10, k=int(sc == "MT" and att_p == 12.5),
                                     eps_ss_median=eps))
    return pd.DataFrame(rows)


def test_verdict_counts_failures_and_ranks_the_conventions():
    per_value, spread = gr.verdict_at(_table())
    fast = per_value[(per_value.convention == "att") & (per_value.value == "fast")].iloc[0]
    assert (fast.engagements, fast.failures, fast.cells_failing) == (40, 2, 2)
    px4 = per_value[(per_value.convention == "att") & (per_value.value == "PX4")].iloc[0]
    assert px4.failures == 0 and px4.upper_95 == pytest.approx(1 - 0.05 ** (1 / 40))
    sp = spread.set_index("convention")
    assert set(sp.index) == {"hold", "att"}          # φ is not swept here
    assert sp.loc["att", "mean_spread"] == pytest.approx(0.5)
    assert sp.loc["hold", "max_spread"] == pytest.approx(0.1)
    assert sp.loc["att", "max_fail_spread"] == pytest.approx(0.1)   # MT: 1/10 vs 0/10
    assert sp.loc["hold", "max_fail_spread"] == 0.0


def test_orbit_rows_find_inclination_and_the_deviating_end():
    """A circle of radius r_d inclined 30°, with the range deviating only near the bottom."""
    from types import SimpleNamespace

    t = np.arange(0.0, 100.0, 0.02)
    w, r_d, inc = 0.5, 8.0, np.deg2rad(30.0)
    ph = w * t
    u = np.stack([np.cos(ph), np.sin(ph) * np.cos(inc), np.sin(ph) * np.sin(inc)], -1)
    r = r_d + 0.2 * np.clip(-np.sin(ph) - 0.7, 0.0, None)        # bulges at the bottom only
    p_P = (r[:, None] * u)[None]
    v_P = np.gradient(p_P, t, axis=1)
    traj = dict(t=t[None], p_P=p_P, v_P=v_P, p_T=np.zeros_like(p_P), v_T=np.zeros_like(p_P))
    plist = [SimpleNamespace(bounds=SimpleNamespace(r_d=r_d))]
    incl, span, period, _, per_run = gr._orbit_rows({}, traj, plist, t_late=50.0)
    assert incl[0] == pytest.approx(30.0, abs=0.5)
    assert span[0] == pytest.approx(2 * r_d * np.sin(inc), rel=0.02)
    assert period[0] == pytest.approx(2 * np.pi / w, rel=1e-2)
    # |ε − ε̄| about the run's mean: top and mid-height see only the mean's shift
    assert per_run["top"][0] == pytest.approx(per_run["mid"][0], rel=1e-3)
    assert per_run["bottom"][0] > 2 * per_run["top"][0]
