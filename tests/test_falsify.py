"""Worst-case search, gradients through the simulator, sensitivities, rare events.

All runs are short (tf = 2 s, dt = 0.01 s, K = 4 control points) and in
float64 so finite differences are meaningful; one configuration is shared so
the compiled functions are reused across tests.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import optax

from jaxguide.analysis import rare_events as RE
from jaxguide.analysis import rerun as R
from jaxguide.analysis import tuning as T
from jaxguide.analysis import worst_case as W
from jaxguide.sim import draws
from jaxguide.sim import simulate as integrate

TF, DT, K = 2.0, 0.01, 4
B = 8            # every forward batch in this file (one compilation)


@pytest.fixture(autouse=True)
def _chunk8(monkeypatch):
    monkeypatch.setattr(W, "DEFAULT_CHUNK", B)


@functools.partial(jax.jit, static_argnums=1)
def _single(params, config):
    return W.rollout(params, config, checkpoint=False)


def _setup(phi=1.0, **kw):
    return W.scenario_setup("MT", "kinematic", a_max=(1.0, 3.0, 3.0), K=K, tf=TF, dt=DT,
                            phi=phi, **kw)


def test_profile_hook_constant_equals_bias(x64):
    """A constant profile flies exactly the body_bias maneuver (bit-identical metrics)."""
    p, c = _setup(phi=0.0)
    u0 = jnp.asarray([0.3, -0.7, 0.9])
    prof = W.with_profile(p, jnp.broadcast_to(u0, (K, 3)))
    m1, _ = integrate.simulate(jax.random.PRNGKey(0), prof, c)
    bias = dataclasses.replace(p.target, body_bias=p.target.body_amax * u0, profile=None)
    c0 = dataclasses.replace(c, target_profile_points=0, random_inputs=False)
    m0, _ = integrate.simulate(jax.random.PRNGKey(0), p.replace(target=bias), c0)
    for k in ("margin_min", "eps_ss", "effort", "r_min"):
        assert np.asarray(m1[k]) == np.asarray(m0[k]), k


def test_profile_segments_and_batch(x64):
    """Segment index floor(K t / tf); SoA batch equals single runs."""
    k = jnp.arange(int(round(TF / DT)))
    prof = jnp.arange(K, dtype=float)[:, None] * jnp.ones(3)
    seg = jax.vmap(lambda kk: draws.profile_draw(prof, kk, len(k), K)[0])(k)
    assert np.array_equal(np.asarray(seg), np.repeat(np.arange(K), len(k) // K))
    p, c = _setup()
    units = np.random.default_rng(0).uniform(-1, 1, (B, K, 3))
    soft, m = W.evaluate(jnp.asarray(units), p, c)
    for i in range(2):
        soft_i, m_i = _single(W.with_profile(p, jnp.asarray(units[i])), c)
        np.testing.assert_allclose(np.asarray(m["margin_min"][i]), np.asarray(m_i["margin_min"]),
                                   rtol=1e-12)
        np.testing.assert_allclose(np.asarray(soft[i]), np.asarray(soft_i), rtol=1e-12)
    # soft-min is a lower bound within T log(2(N+1))
    T, N = 0.05, int(round(TF / DT))
    exact = np.asarray(m["margin_min"])
    assert np.all(np.asarray(soft) <= exact + 1e-12)
    assert np.all(np.asarray(soft) >= exact - T * np.log(2 * (N + 1)) - 1e-12)


@pytest.mark.parametrize("phi", [0.0, 1.0])
def test_profile_gradients_finite(x64, phi):
    """Gradients are finite with the exact sign (phi = 0) and the boundary layer."""
    p, c = _setup(phi=phi)
    th = jnp.asarray(np.random.default_rng(1).normal(size=(2, K, 3)))
    soft, exact, _, g = W.soft_margin_and_grad(th, p, c)
    assert np.all(np.isfinite(np.asarray(g)))
    assert np.all(np.isfinite(np.asarray(soft))) and np.all(np.isfinite(np.asarray(exact)))
    assert np.abs(np.asarray(g)).max() > 0


def test_profile_gradient_matches_fd(x64):
    """∂ρ_T/∂θ agrees with central differences where the law is smooth (phi > 0, float64)."""
    p, c = _setup(phi=1.0)
    th = jnp.asarray(np.random.default_rng(2).normal(size=(2, K, 3)) * 0.5)
    _, _, _, g = W.soft_margin_and_grad(th, p, c)
    h = 1e-5
    idx = [(0, 0, 0), (0, 1, 1), (0, 2, 2), (0, 3, 1)]
    pert = np.zeros((2 * len(idx), K, 3))
    for j, (_, a, b) in enumerate(idx):
        pert[2 * j, a, b], pert[2 * j + 1, a, b] = h, -h
    soft, _ = W.evaluate(jnp.tanh(th[0] + jnp.asarray(pert)), p, c)
    soft = np.asarray(soft)
    for j, ix in enumerate(idx):
        fd = (soft[2 * j] - soft[2 * j + 1]) / (2 * h)
        np.testing.assert_allclose(float(g[ix]), fd, rtol=1e-4, atol=1e-7)


def test_gain_sensitivities_match_fd(x64):
    """Reverse mode and forward mode (one vmapped jvp that also evaluates the differences)
    give the same pathwise derivatives, and both match central differences."""
    p, c = _setup(phi=1.0)
    p = W.with_profile(p, jnp.full((K, 3), 0.5))
    by_mode = {mode: T.gain_sensitivities(p, c, mode=mode) for mode in ("rev", "fwd")}
    for df in by_mode.values():
        assert set(df["param"]) == set(T.GAIN_NAMES)
        assert np.all(np.isfinite(df["grad"]))
        bad = df[(df["abs_err"] > 1e-6) & (df["rel_err"] > 1e-3)]
        assert bad.empty, bad
    np.testing.assert_allclose(by_mode["fwd"]["grad"], by_mode["rev"]["grad"], rtol=1e-9, atol=1e-12)


def test_searches_and_rerun(x64, tmp_path):
    p, c = _setup(phi=0.0)
    table, res = W.compare(p, c, starts=2, iters=2, generations=2)
    assert list(table["method"]) == list(W.METHODS)
    assert table["sims"].nunique() == 1 or (table["sims"] >= table["sims"].iloc[0]).all()
    for r in res:
        assert np.isfinite(r.best_margin) and r.best_unit.shape == (K, 3)
        assert np.all(np.abs(r.best_unit) <= 1)
    g = res[0]
    assert g.history == sorted(g.history, reverse=True)   # best-so-far is monotone
    path = tmp_path / "w.npz"
    R.save_engagement(path, W.with_profile(p, jnp.asarray(g.best_unit)), c, {"method": "gradient"})
    p2, c2, meta = R.load_engagement(path)
    assert c2 == c and meta["method"] == "gradient"
    m = R.rerun_saved(path, tmp_path / "rerun")
    assert abs(m["margin_min"] - g.best_margin) < 1e-9
    for f in ("trajectory.parquet", "metrics.json", "errors.png", "controls.png", "trajectory_3d.png"):
        assert (tmp_path / "rerun" / f).exists()


def test_importance_weights_unbiased(x64):
    """With b below ε(0) every engagement violates: the IS estimate must be ≈ 1 (E_q[w] = 1)."""
    p, c = _setup(phi=0.0)
    p = p.replace(bounds=dataclasses.replace(p.bounds, b=p.bounds.b * 0 + 1.0))
    center = np.full((K, 3), 0.8)
    r = RE.importance_sampling(p, c, center, n=256, lam=0.5, sigma=0.3)
    assert r["n_hits"] == 256
    assert abs(r["p_hat"] - 1.0) < 4 * r["std_err"] + 0.02
    mc = RE.plain_mc_probability(p, c, n=256)
    assert mc["p_hat"] == 1.0
    ce = RE.cross_entropy_is(p, c, n_level=16, n_final=128)
    assert ce["levels"] == 1 and abs(ce["p_hat"] - 1.0) < 4 * ce["std_err"] + 0.05


def _hand_written_adam(x, grads, lr, steps, b1=0.9, b2=0.999, eps=1e-8, sign=-1.0, clip=None):
    """The Adam loop gradient_search (sign −1: descent, θ clipped to ±4) and tune_gains
    (sign +1: ascent) wrote out before they used optax; returns the iterates."""
    m, v, out = jnp.zeros_like(x), jnp.zeros_like(x), []
    for i in range(steps):
        g = grads(x)
        g = jnp.where(jnp.isfinite(g), g, 0.0)
        m = b1 * m + (1 - b1) * g
        v = b2 * v + (1 - b2) * g * g
        mh, vh = m / (1 - b1 ** (i + 1)), v / (1 - b2 ** (i + 1))
        x = x + sign * lr * mh / (jnp.sqrt(vh) + eps)
        x = jnp.clip(x, -clip, clip) if clip else x
        out.append(np.asarray(x))
    return np.array(out)


def test_optax_adam_is_the_hand_written_update(x64):
    """optax.adam with the searches' settings (W.ADAM: b1 0.9, b2 0.999, eps 1e-8) takes the
    steps of the former hand-written loop: in float64 over 50 steps of a nonlinear
    gradient field the iterates agree to 4.4e-16 (abs) — rounding order only (optax
    divides, then scales by lr); in float32 they agree to ~1e-5."""
    x0 = jnp.asarray(np.random.default_rng(0).normal(size=(4, 3)))
    grads = lambda x: jnp.sin(3.0 * x) + 0.1 * x           # noqa: E731
    want = _hand_written_adam(x0, grads, 0.3, 50, clip=4.0)
    opt, x, got = optax.adam(0.3, **W.ADAM), x0, []
    state = opt.init(x)
    for _ in range(50):
        step, state = opt.update(grads(x), state)
        x = jnp.clip(optax.apply_updates(x, step), -4.0, 4.0)
        got.append(np.asarray(x))
    np.testing.assert_allclose(np.array(got), want, rtol=0, atol=1e-14)
    assert W.ADAM == dict(b1=0.9, b2=0.999, eps=1e-8)


TUNE_TF, TUNE_STEPS = 5.0, 3


def test_tune_gains_improves_soft_margin(x64, tmp_path):
    """Adam over log-gains: the batch soft-min margin does not decrease, gains stay positive;
    the CLI (same config, so the same compiled objective) writes tuning.csv."""
    import pandas as pd

    from jaxguide import cli

    p, c = W.scenario_setup("MT", "kinematic", a_max=(1.0, 3.0, 3.0), K=K, tf=TUNE_TF, dt=DT,
                            phi=1.0)
    rng = np.random.default_rng(0)
    units = np.concatenate([np.zeros((1, K, 3)), rng.choice([-1.0, 1.0], (1, K, 3))])
    hist, gains = T.tune_gains(p, c, steps=TUNE_STEPS, lr=0.1, units=units)
    assert list(hist.columns) == ["step", "K1", "K2", "soft_margin", "effort", "objective",
                                  "margin_min", "grad_norm"]
    assert list(hist["step"]) == list(range(TUNE_STEPS + 1))
    assert np.all(np.isfinite(hist.to_numpy(float)))
    assert (hist[["K1", "K2"]] > 0).all().all()
    assert hist["soft_margin"].iloc[-1] >= hist["soft_margin"].iloc[0] - 1e-9
    assert hist["objective"].iloc[-1] > hist["objective"].iloc[0]     # it moved uphill
    assert gains == {k: hist[k].iloc[-1] for k in ("K1", "K2")}
    assert (hist[["K1", "K2"]].iloc[0] != hist[["K1", "K2"]].iloc[-1]).all()
    # soft-min over the batch is a lower bound of the exact worst margin
    assert (hist["soft_margin"] <= hist["margin_min"] + 1e-9).all()
    # optax's ascent equals the former hand-written Adam on the same objective (float64;
    # measured: log-gains within ~1e-16, the history within rtol 1e-12)
    batch = T._tune_batch(p, units)
    args = (batch, c, ("K1", "K2"), 0.05, 0.05, None, 10.0)
    x0 = jnp.log(jnp.asarray([float(p.gains.K1), float(p.gains.K2)]))
    ref = _hand_written_adam(x0, lambda x: T._tune_objective(x, *args)[2], 0.1, TUNE_STEPS,
                             sign=+1.0)
    np.testing.assert_allclose(hist[["K1", "K2"]].to_numpy()[1:], np.exp(ref), rtol=1e-12)
    with pytest.raises(ValueError):
        T.tune_gains(p, c, steps=1, names=("K1", "nope"))
    with pytest.raises(ValueError):
        T.tune_gains(p, c, steps=1, effort_budget=0.0)

    out = tmp_path / "tune"
    rc = cli.main(["falsify", "--tune-gains", "--scenario", "MT", "--points", str(K),
                   "--tf", str(TUNE_TF), "--dt", str(DT), "--phi", "1.0", "--tune-steps",
                   str(TUNE_STEPS), "--tune-lr", "0.1", "--tune-batch", "2", "--out", str(out)])
    assert rc == 0
    csv = pd.read_csv(out / "tuning.csv")
    pd.testing.assert_frame_equal(csv, hist, check_exact=False, rtol=1e-9)
    assert cli.main(["falsify", "--tune-gains", "--tune-names", "K9", "--out", str(out)]) == 2


def test_tune_gains_effort_penalty(x64):
    """With a budget below the effort flown the penalty is active: objective < soft margin."""
    p, c = _setup(phi=1.0)
    hist, _ = T.tune_gains(p, c, steps=1, lr=0.05, effort_budget=1e-3)
    assert (hist["objective"] < hist["soft_margin"]).all()
    assert (hist[["K1", "K2"]] > 0).all().all()


def test_forward_sensitivities_without_differences_equal_with():
    """Without the finite-difference check the forward pass drops its 2n extra rows; the
    derivatives are the same."""
    with jax.enable_x64(True):
        p, c = _setup(phi=1.0)
        full = T.gain_sensitivities(p, c, mode="fwd")
        bare = T.gain_sensitivities(p, c, mode="fwd", check_fd=False)
    assert bare["fd"].isna().all()
    np.testing.assert_allclose(bare["grad"], full["grad"], rtol=1e-9, atol=1e-12)
