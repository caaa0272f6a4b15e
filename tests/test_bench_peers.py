"""The throughput benchmark's peers compute what jaxguide computes (issue 5).

Fast: short runs (≤ 2 s simulated, a few engagements), float64.  The Numba
test is skipped where numba is not installed (it is the optional ``[bench]``
extra); nothing here needs a GPU.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxguide.model import fastmath
from jaxguide.model import scenarios
from jaxguide.sim import draws
from jaxguide.sim import simulate as integrate
from jaxguide.sim import workload as bench
from jaxguide.model.params import SimConfig, TargetSpec

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.peers import common, numba_peer, numpy_peer, scipy_peer  # noqa: E402

METRICS = ("eps_min", "eps_max", "margin_min", "r_min", "effort")


def _deterministic_batch():
    """Sinusoidal (MT), constant-velocity and stationary targets on both plants, plus a biased
    body-frame maneuver, and a guidance hold of 3 steps (last): no random input."""
    ps = [scenarios.paper_scenario(n, pl) for n in ("ST", "CVT", "MT") for pl in ("kinematic", "uncertain")]
    ps.append(scenarios.paper_scenario("CVT").replace(
        target=TargetSpec.make(V_T0=2.0, sin_amp=(0.5, 0.3, 0.2), sin_omega=(0.3, 0.5, 0.7),
                               body_bias=(0.1, 0.3, -0.2), body_amax=(0.5, 1.0, 1.0))))
    # a guidance hold of 3 steps: compared over 20 steps only, because this sampled-data loop
    # (K2 = 30 held for 0.03 s) amplifies rounding differences (XLA contracts a*b+c into FMAs,
    # NumPy does not) exponentially: 3e-13 after 10 steps, 4e-6 after 50, O(1) after 200
    ps.append(scenarios.paper_scenario("CVT", guidance_period_steps=3))
    params = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *ps)
    return jax.random.split(jax.random.PRNGKey(3), len(ps)), params


def _jaxguide(keys, params, n_steps, random_inputs):
    # The peers re-express a held body-frame command in each step's axes: jaxguide's
    # hold="body".  With the workload's one-step guidance period every hold coincides.
    m, _ = integrate.simulate_batch(keys, params, SimConfig(dt=0.01, n_steps=n_steps, hold="body",
                                                            random_inputs=random_inputs))
    return {k: np.asarray(v) for k, v in m.items()}


def _assert_metrics_close(got, want, rtol, sl=slice(None)):
    for k in METRICS:
        np.testing.assert_allclose(got[k][sl], want[k][sl], rtol=rtol, atol=rtol, err_msg=k)


def _check_deterministic(peer):
    keys, params = _deterministic_batch()
    _assert_metrics_close(peer.simulate(keys, params, 200, random_inputs=False),
                          _jaxguide(keys, params, 200, False), 1e-9, slice(0, -1))
    _assert_metrics_close(peer.simulate(keys, params, 20, random_inputs=False),
                          _jaxguide(keys, params, 20, False), 1e-9)


def test_numpy_draw_is_bit_identical_to_jaxguide():
    keys = jax.random.split(jax.random.PRNGKey(0), 64)
    k0, k1 = draws.key_words(keys)
    seg = jnp.arange(64, dtype=jnp.int32) * 37
    for stream in (0, 1):
        want = np.asarray(draws.uniform_draw(draws.stream_key(k0, k1, stream), seg))
        nk0, nk1 = common.key_words(keys)
        got = common.uniform_draw(common.stream_key(nk0, nk1, stream), np.asarray(seg), np.float32)
        np.testing.assert_array_equal(got, want)


def test_draw_is_uniform_and_bounded():
    k = draws.stream_key(jnp.uint32(1), jnp.uint32(2), 0)
    u = np.asarray(draws.uniform_draw(k, jnp.arange(20_000, dtype=jnp.int32)))
    assert u.shape == (3, 20_000) and np.all(np.abs(u) < 1.0)
    assert np.all(np.abs(u.mean(axis=1)) < 0.02) and np.all(np.abs(u.var(axis=1) - 1 / 3) < 0.01)
    assert abs(np.corrcoef(u)[0, 1]) < 0.03 and abs(np.corrcoef(u[0, 1:], u[0, :-1])[0, 1]) < 0.03


def test_typed_and_raw_keys_give_the_same_run():
    p = bench.workload_params()
    cfg = SimConfig(dt=0.01, n_steps=50, random_inputs=True)
    a, _ = integrate.simulate_jit(jax.random.PRNGKey(5), p, cfg)
    b, _ = integrate.simulate_jit(jax.random.key(5), p, cfg)
    assert float(a["eps_min"]) == float(b["eps_min"])


def test_fastmath_matches_numpy():
    assert fastmath.reference_error(np.float32) < 2.5e-7
    with jax.enable_x64(True):
        assert fastmath.reference_error(np.float64, span=1e6) < 1e-15


def test_numpy_peer_matches_jaxguide_deterministic(x64):
    _check_deterministic(numpy_peer)


def test_numpy_peer_matches_jaxguide_random_maneuver(x64):
    keys, params = bench.workload(4)
    _assert_metrics_close(numpy_peer.simulate(keys, params, 200, random_inputs=True),
                          _jaxguide(keys, params, 200, True), 1e-9)


@pytest.mark.skipif(not numba_peer.AVAILABLE, reason="numba not installed (optional [bench] extra)")
def test_numba_peer_matches_jaxguide(x64):
    _check_deterministic(numba_peer)
    keys, params = bench.workload(4)
    _assert_metrics_close(numba_peer.simulate(keys, params, 200, random_inputs=True),
                          _jaxguide(keys, params, 200, True), 1e-9)


def test_scipy_peer_agrees_loosely(x64):
    """Continuous guidance (no hold) under adaptive RK45: the range metrics agree to a few cm.

    Effort is *not* compared: the held first command (large, the pursuer starts 10° off the LOS)
    is flown for a full dt by jaxguide but decays within the step under continuous evaluation.
    """
    keys, params = bench.workload(2)
    got, nfev = scipy_peer.simulate(keys, params, 100, random_inputs=True)
    want = _jaxguide(keys, params, 100, True)
    assert nfev > 0
    for k in ("eps_min", "eps_max", "margin_min", "r_min"):
        np.testing.assert_allclose(got[k], want[k], atol=0.1, err_msg=k)


def test_soa_batch_matches_vmap_of_simulate(x64):
    """simulate_batch (structure-of-arrays) equals vmap(simulate) up to float64 rounding."""
    keys, params = bench.workload(3)
    cfg = SimConfig(dt=0.01, n_steps=150, random_inputs=True, save_stride=50)
    m1, t1 = integrate.simulate_batch(keys, params, cfg)
    m2, t2 = jax.jit(jax.vmap(integrate.simulate, in_axes=(0, 0, None)), static_argnums=2)(keys, params, cfg)
    for k in METRICS:
        np.testing.assert_allclose(m1[k], m2[k], rtol=1e-10, atol=1e-10, err_msg=k)
    for k in t1:
        assert t1[k].shape == t2[k].shape, k
        np.testing.assert_allclose(t1[k], t2[k], rtol=1e-10, atol=1e-10, err_msg=k)


def test_step_cost_counts_one_step():
    c = bench.step_cost(64)
    assert 500 < c["flops"] < 20_000 and c["transcendentals"] > 0
    assert 10 <= c["kernels"] < 1000            # loop fusions of one step (the profile's count)


def test_bench_cli_prints_one_json_object():
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    res = subprocess.run([sys.executable, "-m", "jaxguide.cli", "bench", "--batch", "8", "--tf", "0.05",
                          "--repeats", "1", "--json"], capture_output=True, text=True, env=env, timeout=300)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    for k in ("engagement_steps_per_s", "compile_s", "batch", "steps", "dtype", "device", "peak_rss_mb"):
        assert k in out, k
    assert out["batch"] == 8 and out["steps"] == 5 and out["dtype"] == "float32" and out["finite"]


def test_bench_cli_rejects_bad_input(capsys):
    from jaxguide.cli import main

    assert main(["bench", "--batch", "0"]) == 2
    assert "batch" in capsys.readouterr().err
