"""Sequential certification: error rates by simulation (p below, at and above the target),
sample sizes against the fixed zero-failure rule, the confidence sequence, and `jaxguide certify`."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from jaxguide.analysis import certify as cf
from jaxguide.analysis.stats import samples_to_certify
from jaxguide.sim.validation import InputError
from jaxguide.study.parse import load_study


@pytest.mark.parametrize("confidence", [0.95, 0.8])
@pytest.mark.parametrize("ratio", [0.5, 1.0, 2.0])
def test_wrong_verdict_at_most_one_minus_confidence(ratio, confidence):
    target = 0.01
    # at p = P the streams run to the budget (slow to simulate); a wrong verdict comes early
    budget = 20_000 if ratio != 1.0 else 4_000
    res = cf.simulate(ratio * target, target, confidence, max_samples=budget, reps=3000, seed=7)
    alpha = 1 - confidence
    # Ville: <= alpha/2 per side, so <= alpha at p = P (where both verdicts are wrong)
    assert res["error"] <= (alpha if ratio == 1.0 else alpha / 2)
    if ratio != 1.0:   # and the right verdict is reached most of the time
        right = "certified" if ratio < 1 else "refuted"
        assert res["fraction"][right] > 0.5


def test_simulation_equals_the_procedure_on_explicit_streams():
    rng = np.random.default_rng(0)
    for p in (0.0, 0.003, 0.01, 0.04):
        for _ in range(15):
            f = rng.random(3000) < p
            d = cf.decide(f, 0.01, 0.9)
            t = np.r_[np.nonzero(f)[0] + 1.0, np.inf][None]
            v, n = cf.verdicts_from_times(t, 0.01, 0.9, f.size)
            if d["verdict"] == "undecided":
                assert (v[0], n[0]) == ("inconclusive", f.size)
            else:
                assert (v[0], n[0]) == (d["verdict"], d["n"])


def test_sample_sizes_against_the_fixed_rule():
    P, C = 1e-3, 0.95
    fixed = cf.fixed_rule(P, C)
    assert fixed == samples_to_certify(P, C) == 2995
    # no failure at all: between the fixed rule and the alpha/2, w0 = 1/2 worst case
    n0 = cf.certify_threshold(P, C, 0)
    assert n0 == 4223                                    # the README's figure
    assert fixed < n0 <= math.ceil(math.log(2 / ((1 - C) * cf.CERTIFY_W[0])) / -math.log1p(-P))
    assert cf.simulate(0.0, P, C, 50_000, 10)["mean_n"] == n0
    # a rate 10x the target is refuted after a small fraction of the fixed rule's samples
    assert cf.simulate(10 * P, P, C, 50_000, 500, seed=1)["mean_n"] < fixed / 4
    # the fixed rule's own error at p = P is exactly its 1 - C
    oc = cf.operating_characteristics(0.01, C, ratios=(1.0,), reps=200)
    assert abs(oc["fixed_wrong"].iloc[0] - (1 - C)) < 0.002 and oc["fixed_n"].iloc[0] == 299


def test_bounds_agree_with_the_verdict():
    P, C = 0.01, 0.95
    for k, n in [(0, 300), (0, 500), (2, 900), (8, 400), (30, 1000), (10, 1000)]:
        lo, hi = cf.bounds(k, n, C)
        assert 0 <= lo <= k / n <= hi <= 1
        thr = math.log(2 / (1 - C))
        assert (hi < P) == bool(cf.log_m_certify(k, n, P) >= thr)
        assert (lo > P) == bool(cf.log_m_refute(k, n, P) >= thr)
    # the sequence is wider than the fixed-n exact interval: the price of looking every time
    from jaxguide.analysis.stats import clopper_pearson

    lo, hi = cf.bounds(5, 1000, C)
    cp = clopper_pearson(5, 1000, C)
    assert lo < cp[0] and hi > cp[1]


def test_decide_rejects_bad_levels():
    with pytest.raises(ValueError, match="target_p"):
        cf.decide([False], 0.0, 0.9)
    with pytest.raises(ValueError, match="confidence"):
        cf.decide([False], 0.1, 1.0)


_GRID = {"name": "tiny_cert", "seed": 1, "samples": 2, "sim": {"tf": 1.0, "dt": 0.01},
         "base": {"scenario": "MT"}, "grid": {"K2": [20.0, 40.0]},
         "dispersion": {"r0": {"dist": "uniform", "low": 16.0, "high": 18.0}}}


def test_pinned_cell_and_set():
    st = load_study(_GRID)
    assert cf.pinned_raw(st, cell=1)["grid"] == {"K2": [40.0]}
    raw = cf.pinned_raw(st, values={"K2": 30.0, "K1": 0.003})
    assert raw["grid"] == {"K2": [30.0]} and raw["base"]["K1"] == 0.003
    with pytest.raises(InputError, match="--cell: 2 is out of range"):
        cf.pinned_raw(st, cell=2)
    with pytest.raises(InputError, match="--set: grid axis K2"):
        cf.pinned_raw(st, values={"K1": 0.003})
    assert cf.batch_seed(1, 0) != cf.batch_seed(1, 1) and cf.batch_seed(1, 0) != 1


def test_cli_certify_end_to_end_and_resume(tmp_path):
    from jaxguide.cli import main
    from jaxguide.study.toml_io import dumps_toml

    study = tmp_path / "s.toml"
    study.write_text(dumps_toml(_GRID))
    out = tmp_path / "cert"
    common = ["certify", str(study), "--cell", "1", "--target-p", "0.3", "--confidence", "0.9",
              "--batch", "8", "--out", str(out)]
    # a budget of 8 cannot decide p < 0.3 (zero failures need 13 engagements at 90 %)
    assert cf.certify_threshold(0.3, 0.9, 0) > 8
    assert main(common + ["--max-samples", "8"]) == 0
    cert = json.loads((out / "certificate.json").read_text())
    assert cert["verdict"] == "inconclusive" and cert["n"] == 8
    assert main(common + ["--max-samples", "8"]) == 2          # exists: needs --resume
    assert main(common + ["--max-samples", "40", "--resume"]) == 0
    cert = json.loads((out / "certificate.json").read_text())
    for key in ("verdict", "n", "k", "p_hat", "lower", "upper", "method", "target_p",
                "confidence", "study_fingerprint", "code_revision"):
        assert key in cert
    assert cert["verdict"] == "certified" and cert["k"] == 0 and cert["upper"] < 0.3
    assert cert["n"] == cf.certify_threshold(0.3, 0.9, 0) and cert["gains"]["K2"] == 40.0
    assert "CERTIFIED" in (out / "certificate.html").read_text()
    assert cert["study_fingerprint"] == load_study(str(study)).fingerprint()
    assert (out / "batches" / "batch_0000" / "results.parquet").is_file()   # a run directory
    assert main(common + ["--max-samples", "40", "--resume", "--confidence", "0.8"]) == 2


@pytest.mark.parametrize("kw,match", [
    (dict(values={"K2": -5.0}), "K2"),                    # a gain the batches' check refuses
    (dict(cell=0, batch=10**9), "--batch"),
    (dict(cell=0, target_p=1e-320), "--target-p"),
])
def test_a_refused_certification_leaves_no_directory(tmp_path, kw, match):
    """Every value, the first batch's study included, is checked before the directory is
    created (a leftover certify.json would refuse the corrected command)."""
    args = {"target_p": 0.3, "confidence": 0.9, "max_samples": 8, **kw}
    with pytest.raises(InputError, match=match):
        cf.run_certification(_GRID, tmp_path / "cert", args.pop("target_p"),
                             args.pop("confidence"), args.pop("max_samples"), **args)
    assert not (tmp_path / "cert").exists()


def test_certify_draws_iid_whatever_the_studys_sampler(tmp_path):
    """A Saltelli study's rows are one base point with one coordinate changed each: certify
    replaces the sampler by i.i.d. random draws and records both in certificate.json."""
    saltelli = dict(_GRID, sampler="saltelli", samples=3)    # D = 1: N (D + 2) = 3 per cell
    raw = cf.iid_raw(cf.pinned_raw(load_study(saltelli), cell=0))
    assert raw["sampler"] == "random" and "replicates" not in cf.iid_raw(dict(raw, replicates=2))
    cert = cf.run_certification(saltelli, tmp_path / "c", 0.5, 0.9, 6, cell=0, batch=6)
    assert cert["sampler"] == "random" and cert["study_sampler"] == "saltelli"
    rows = pd.read_parquet(tmp_path / "c" / "batches" / "batch_0000" / "results.parquet")
    assert rows["r0"].nunique() == len(rows) == 6          # independent draws, not a design
    assert "sampler random" in (tmp_path / "c" / "certificate.html").read_text()
