"""Correlated dispersions ([correlation], jaxguide.study.copula): the achieved rank
correlations, unchanged marginals and uncorrelated draws, and the checks before tracing."""

from __future__ import annotations

import copy
import hashlib
import math
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy import stats as sps

from jaxguide.analysis.sensitivity import sensitivity_raw
from jaxguide.sim.validation import InputError
from jaxguide.study import copula, parse, schema, table, toml_io

ROOT = Path(__file__).resolve().parents[1]
NAMES = ["r0", "theta0", "target.V_T0"]
RHO = [[1.0, 0.7, -0.4], [0.7, 1.0, -0.2], [-0.4, -0.2, 1.0]]
RAW = {"seed": 5, "samples": 3000, "sampler": "random", "sim": {"tf": 1.0, "dt": 0.01},
       "base": {"scenario": "MT", "plant": "kinematic"},
       "target": {"family": "random_accel", "body_amax": [0.0, 1.0, 1.0],
                  "V_T0": {"dist": "normal", "mean": 2.0, "std": 0.5, "low": 1.0, "high": 3.0}},
       "dispersion": {"r0": {"dist": "uniform", "low": 10.0, "high": 20.0},
                      "theta0": {"dist": "normal", "mean": 0.0, "std": 0.2, "low": -0.5,
                                 "high": 0.5},
                      "psi0": {"dist": "uniform", "low": -1.0, "high": 1.0}},
       "correlation": {"inputs": NAMES, "spearman": RHO}}


def _table(raw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return table.expand(parse.load_study(copy.deepcopy(raw)), validate=False).table


@pytest.mark.parametrize("sampler, replicates", [("random", 1), ("lhs", 1), ("sobol", 4)])
def test_achieved_spearman_is_the_requested_within_sampling_error(sampler, replicates):
    """n = 3000: the standard error of a rank correlation is below 1/sqrt(n) = 0.018; 4 of them."""
    t = _table(dict(RAW, sampler=sampler, replicates=replicates))
    got = sps.spearmanr(t[NAMES + ["psi0"]].to_numpy()).statistic
    tol = 4.0 / math.sqrt(len(t))
    np.testing.assert_allclose(got[:3, :3], RHO, atol=tol)
    np.testing.assert_allclose(got[3, :3], 0.0, atol=tol)      # psi0 is not in the copula


def test_marginals_are_unchanged():
    t = _table(RAW)
    assert sps.kstest(t["r0"], "uniform", args=(10.0, 10.0)).pvalue > 1e-3
    ref = sps.truncnorm((1.0 - 2.0) / 0.5, (3.0 - 2.0) / 0.5, loc=2.0, scale=0.5)
    assert sps.kstest(t["target.V_T0"], ref.cdf).pvalue > 1e-3
    assert t["theta0"].between(-0.5, 0.5).all()


def test_uncorrelated_draws_are_bitwise_those_of_the_inverse_cdf():
    """Without [correlation] no copula runs: the default study's inputs are pinned (the hash
    of the table before correlation existed), and the draws are the plain inverse CDFs."""
    t = _table(tomllib.loads((ROOT / "studies" / "default.toml").read_text()))
    cols = sorted(c for c in t.columns if c in schema.INPUT_COLUMNS or c.startswith("grid."))
    blob = np.ascontiguousarray(t[cols].to_numpy(dtype=np.float64)).tobytes()
    assert hashlib.sha256(blob).hexdigest() == ("5397dbc1c4d69e9e472107974c8df5b8"
                                                "f01348c466706bf3e223c4be9b312564")
    raw = {k: v for k, v in RAW.items() if k != "correlation"}
    study = parse.load_study(copy.deepcopy(raw))
    u = table.unit_samples(study, 0, len(study.dispersions))
    for dsp, x in zip(study.dispersions, table.dispersion_draws(study, u)):
        assert np.array_equal(x, dsp.dist.ppf(u[:, study.dispersions.index(dsp)]))


def test_copula_is_the_normal_scores_mixed_by_cholesky():
    """u' = Φ(L Φ⁻¹(u)) with L the Cholesky factor of 2 sin(π ρ_S / 6) (scipy/numpy reference)."""
    study = parse.load_study(copy.deepcopy(RAW))
    corr = study.correlation
    u = np.random.default_rng(0).uniform(1e-9, 1.0 - 1e-9, (500, 4))
    pearson = 2.0 * np.sin(np.pi * np.asarray(RHO) / 6.0)
    low = np.linalg.cholesky(pearson)
    np.testing.assert_allclose(np.asarray(corr.cholesky), low, atol=1e-15)
    z = sps.norm.ppf(u[:, list(corr.columns)]) @ low.T
    out = copula.correlate(u, corr)
    np.testing.assert_allclose(out[:, list(corr.columns)], sps.norm.cdf(z), atol=1e-13)
    np.testing.assert_array_equal(out[:, 3], u[:, 3])
    assert corr.columns == (1, 2, 0)      # study order: target.V_T0, r0, theta0, psi0


def test_correlation_changes_the_fingerprint_and_round_trips():
    with_c, without = parse.load_study(copy.deepcopy(RAW)), parse.load_study(
        {k: v for k, v in copy.deepcopy(RAW).items() if k != "correlation"})
    assert with_c.fingerprint() != without.fingerprint()
    back = parse.load_study(tomllib.loads(toml_io.dumps_toml(copy.deepcopy(RAW))))
    assert back.fingerprint() == with_c.fingerprint()


@pytest.mark.parametrize("corr, match", [
    ({"inputs": NAMES, "spearman": [[1.0, 0.7, -0.4], [0.6, 1.0, -0.2], [-0.4, -0.2, 1.0]]},
     r"spearman\[1\]\[0\].*symmetric"),
    ({"inputs": NAMES, "spearman": [[1.0, 0.7, -0.4], [0.7, 0.9, -0.2], [-0.4, -0.2, 1.0]]},
     r"spearman\[1\]\[1\].*unit diagonal"),
    ({"inputs": NAMES, "spearman": [[1.0, 0.9, 0.9], [0.9, 1.0, -0.9], [0.9, -0.9, 1.0]]},
     r"correlation.spearman: not positive definite \(leading 3 x 3"),
    ({"inputs": NAMES[:2], "spearman": [[1.0, 1.0], [1.0, 1.0]]}, "not positive definite"),
    ({"inputs": NAMES, "spearman": [[1.0, 1.5, 0.0], [1.5, 1.0, 0.0], [0.0, 0.0, 1.0]]},
     r"spearman\[0\]\[1\]: 1.5 is out of range; allowed: a number in \[-1, 1\]"),
    ({"inputs": NAMES, "spearman": [[1.0, 0.5], [0.5, 1.0]]}, "expected a 3 x 3 matrix"),
    ({"inputs": ["r0", "K2"], "spearman": [[1.0, 0.5], [0.5, 1.0]]},
     "'K2' is not a dispersion of this study; allowed: target.V_T0, r0, theta0, psi0"),
    ({"inputs": ["r0", "r0"], "spearman": [[1.0, 0.5], [0.5, 1.0]]}, "twice"),
    ({"inputs": ["r0"], "spearman": [[1.0]]}, "at least 2 dispersion names"),
    ({"inputs": NAMES, "spearman": RHO, "pearson": RHO}, "correlation.pearson: unknown key"),
])
def test_bad_correlation_is_refused_naming_the_key(corr, match):
    with pytest.raises(InputError, match=match):
        parse.load_study(dict(copy.deepcopy(RAW), correlation=corr))


def test_sensitivity_designs_refuse_correlated_inputs():
    """Sobol / Morris indices assume independent inputs: the design and the sensitivity
    command's study are refused before anything runs."""
    raw = copy.deepcopy(RAW)
    with pytest.raises(InputError, match="sensitivity design.*assume independent inputs"):
        parse.load_study(dict(raw, sampler="saltelli", samples=30))
    with pytest.raises(InputError, match="correlation: sampler = 'morris'"):
        parse.load_study(sensitivity_raw(parse.load_study(raw), "morris", samples=4))


def test_shipped_correlated_example():
    """studies/correlated_maneuver.toml gets its requested rank correlations."""
    study = parse.load_study(ROOT / "studies" / "correlated_maneuver.toml")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t = table.expand(study, validate=False).table
    got = sps.spearmanr(t[list(study.correlation.inputs)].to_numpy()).statistic
    np.testing.assert_allclose(got, study.correlation.spearman, atol=4.0 / math.sqrt(len(t)))


def test_sweep_refuses_a_bad_matrix_in_one_line(tmp_path, capsys):
    """The CLI: exit status 2, one line naming the entry, nothing written, nothing traced."""
    from jaxguide import cli

    raw = dict(copy.deepcopy(RAW), correlation={"inputs": NAMES[:2], "spearman": [[1.0, 0.5],
                                                                                [0.4, 1.0]]})
    path = tmp_path / "bad.toml"
    path.write_text(toml_io.dumps_toml(raw))
    assert cli.main(["sweep", str(path), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "correlation.spearman[0][1]: 0.5 differs from spearman[1][0]" in err[0]
    assert not (tmp_path / "run").exists()


def test_report_table_of_requested_and_achieved_correlations():
    from jaxguide.analysis.report_correlation import correlation_table

    study = parse.load_study(copy.deepcopy(RAW))
    t = _table(RAW)
    got = correlation_table(study, t)
    assert got["inputs"].tolist() == ["r0, theta0", "r0, target.V_T0", "theta0, target.V_T0"]
    assert got["requested"].tolist() == [0.7, -0.4, -0.2]
    ref = sps.spearmanr(t[NAMES].to_numpy()).statistic
    np.testing.assert_allclose(got["achieved"], [ref[0, 1], ref[0, 2], ref[1, 2]], rtol=1e-12)
    uncorrelated = parse.load_study({k: v for k, v in copy.deepcopy(RAW).items()
                                     if k != "correlation"})
    assert correlation_table(uncorrelated, t) is None
