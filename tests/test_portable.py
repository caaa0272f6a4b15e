"""A study file gives the same values on every machine (jaxguide.study.portable).

NumPy dispatches ``log``/``exp``/``power`` to SIMD kernels chosen by the CPU
(AVX-512 on Intel, AVX2 on AMD) that differ in the last bit; the study path
must not depend on them.  The subprocess test restricts that dispatch with
``NPY_DISABLE_CPU_FEATURES`` and compares every shipped study's fingerprint and
engagement-table inputs bit for bit.
"""

from __future__ import annotations

import decimal
import json
import os
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from scipy.special import ndtr
from scipy.stats import norm, truncnorm

from jaxguide.study import parse, portable

ROOT = Path(__file__).resolve().parents[1]


def correctly_rounded(value: float, exact: decimal.Decimal) -> bool:
    """``value`` is the float64 nearest to ``exact`` (ties aside)."""
    err = abs(decimal.Decimal(value) - exact)
    return all(err <= abs(decimal.Decimal(np.nextafter(value, d)) - exact)
               for d in (-np.inf, np.inf))


@pytest.mark.parametrize("lo, hi, n", [(1e-3, 3e-2, 12), (0.5, 60.0, 12), (1e-6, 1e3, 37),
                                       (3.0, 0.2, 9), (0.1, 0.1000001, 5)])
def test_logspace_values_are_correctly_rounded(lo, hi, n):
    """Each value of {logspace = [lo, hi, n]} is lo (hi/lo)^(k/(n-1)) rounded once
    (np.geomspace is off by up to 5 ulp and differs between CPUs)."""
    vals = parse.axis_values("K1", {"logspace": [lo, hi, n]})
    with decimal.localcontext(decimal.Context(prec=80)):
        ratio = decimal.Decimal(hi) / decimal.Decimal(lo)
        for k, v in enumerate(vals):
            exact = decimal.Decimal(lo) * ratio ** (decimal.Decimal(k) / (n - 1))
            assert correctly_rounded(float(v), exact), (k, float(v).hex())
    assert vals[0] == lo and vals[-1] == hi


def test_linspace_values_are_correctly_rounded():
    vals = parse.axis_values("K2", {"linspace": [0.1, 0.7, 7]})
    exact = [Fraction(0.1) + k * (Fraction(0.7) - Fraction(0.1)) / 6 for k in range(7)]
    assert vals.tolist() == [float(x) for x in exact]
    assert parse.axis_values("K2", {"linspace": [2.0, 5.0, 1]}).tolist() == [2.0]


def test_log_is_within_two_ulp():
    x = np.exp(np.random.default_rng(0).uniform(-700.0, 700.0, 20_000))
    x = np.concatenate([x, [5e-324, 1e-310, 0.5, 1.0, 2.0, np.nextafter(1.0, 0), 1.7e308]])
    ref = np.log(x)
    ulp = np.abs(portable.log(x) - ref) / np.spacing(np.maximum(np.abs(ref), 1e-300))
    assert np.max(ulp) <= 2.0
    assert portable.log(np.array([1.0]))[0] == 0.0


def test_normal_cdf_and_ppf_match_scipy():
    for x in [-37.0, -30.0, -8.0, -1.5, 0.0, 0.3, 2.0, 5.0, 8.9, 12.0]:
        assert portable.normal_cdf(x) == pytest.approx(float(ndtr(x)), rel=1e-12, abs=0.0)  # scipy: ~1e-13 in the tail
    # deeper than scipy, which flushes Φ(-38) = 2.8854e-316 (subnormal) to 0
    assert portable.normal_cdf(-38.0) == pytest.approx(2.885428351e-316, rel=1e-6)
    assert portable.normal_cdf(-41.0) == 0.0 and np.isnan(portable.normal_cdf(np.nan))
    u = np.concatenate([np.random.default_rng(1).uniform(0.0, 1.0, 50_000),
                        10.0 ** -np.linspace(1, 300, 300), 1.0 - 10.0 ** -np.linspace(1, 16, 50)])
    z = portable.normal_ppf(u)
    np.testing.assert_allclose(z, norm.ppf(u), rtol=4e-15, atol=1e-15)


def test_exp_is_within_one_ulp():
    x = np.concatenate([np.random.default_rng(3).uniform(-700.0, 709.0, 50_000),
                        [0.0, -1e-300, 1e-20, 0.5 * np.log(2.0), -745.0]])
    np.testing.assert_allclose(portable.exp(x), np.exp(x), rtol=2.3e-16, atol=0.0)
    assert portable.exp(np.array([0.0]))[0] == 1.0


def test_normal_cdf_array_matches_scipy_and_the_decimal_phi():
    """Φ on arrays (the copula's u' = Φ(z')): within 1e-15 of scipy everywhere and within
    2e-16 of the correctly rounded Φ (decimal), and within 1e-14 relative of it in the tails
    (|z| > 2.5, the continued fraction; below, 1/2 − φ S cancels to an absolute error)."""
    z = np.concatenate([np.linspace(-40.0, 40.0, 160_001),
                        np.random.default_rng(4).normal(0.0, 3.0, 100_000), [np.nextafter(2.5, 0)]])
    np.testing.assert_allclose(portable.normal_cdf_array(z), ndtr(z), rtol=0.0, atol=1e-15)
    x = np.array([-37.5, -20.0, -8.0, -3.7, -2.5, np.nextafter(-2.5, 0), -1.0, -1e-3, 0.0, 0.7,
                  2.4, 2.6, 6.0])
    ref = np.array([portable.normal_cdf(v) for v in x])
    np.testing.assert_allclose(portable.normal_cdf_array(x), ref, rtol=1e-14, atol=2e-16)
    tails = np.abs(x) > 2.5
    np.testing.assert_allclose(portable.normal_cdf_array(x[tails]), ref[tails], rtol=1e-15)
    assert np.isnan(portable.normal_cdf_array(np.array([np.nan])))[0]
    assert np.all(np.diff(portable.normal_cdf_array(np.linspace(-8.0, 8.0, 100_001))) >= 0)


@pytest.mark.parametrize("mean, std, low, high", [
    (0.0, 1.0, -np.inf, np.inf), (16.97, 2.0, 10.0, 24.0), (0.17, 0.2, -1.0, 1.0),
    (0.0, 1.0, 3.0, 8.0), (0.0, 1.0, -8.0, -3.0), (0.0, 1.0, 10.0, 11.0), (5.0, 3.0, -np.inf, 4.0)])
def test_truncated_normal_ppf_matches_scipy(mean, std, low, high):
    u = np.random.default_rng(2).uniform(1e-12, 1.0 - 1e-12, 20_000)
    x = portable.truncated_normal_ppf(u, mean, std, low, high)
    ref = truncnorm.ppf(u, (low - mean) / std, (high - mean) / std, loc=mean, scale=std)
    np.testing.assert_allclose(x, ref, rtol=0.0, atol=1e-12 * std)
    assert np.all(np.diff(x[np.argsort(u)]) >= 0)          # a CDF inverse is monotone


_FINGERPRINTS = """
import glob, hashlib, json
import numpy as np
from jaxguide.study import parse, portable, schema, table
z = np.linspace(-40.0, 40.0, 100_001)
out = {"normal_cdf_array": hashlib.sha256(portable.normal_cdf_array(z).tobytes()).hexdigest()}
for path in sorted(glob.glob("studies/*.toml")):
    study = parse.load_study(path)
    t = table.expand(study, validate=False).table
    cols = sorted(c for c in t.columns if c in schema.INPUT_COLUMNS or c.startswith("grid."))
    blob = np.ascontiguousarray(t[cols].to_numpy(dtype=np.float64)).tobytes()
    out[path] = [study.fingerprint(), hashlib.sha256(blob).hexdigest()]
print(json.dumps(out))
"""


def _study_values(env: dict) -> dict:
    res = subprocess.run([sys.executable, "-c", _FINGERPRINTS], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    return json.loads(res.stdout)


def test_study_values_do_not_depend_on_numpy_simd_dispatch():
    """Fingerprints and table inputs of every shipped study (a correlated one among them)
    and Φ on arrays are identical with NumPy's SIMD dispatch (the features this CPU has
    beyond the baseline) disabled."""
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    present = [f for f in __cpu_dispatch__ if __cpu_features__.get(f)]
    env = {k: v for k, v in os.environ.items() if k != "NPY_DISABLE_CPU_FEATURES"}
    full = _study_values(env)
    restricted = _study_values({**env, "NPY_DISABLE_CPU_FEATURES": " ".join(present)})
    assert len(full) >= 12 and "studies/correlated_maneuver.toml" in full
    assert full == restricted, present
