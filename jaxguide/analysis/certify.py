"""Sequential certification of a failure probability: stop as soon as the evidence decides.

**Method** (:data:`METHOD`): an anytime-valid confidence sequence for the
Bernoulli failure rate p, built from two mixtures of likelihood-ratio test
martingales (Ville 1939; Robbins 1970; Howard et al. 2021).  For a tested
value p and k failures in n i.i.d. engagements,

    M⁻_n(p) = Σ_j w_j (c_j)^k ((1 − c_j p) / (1 − p))^(n−k),   c_j < 1
    M⁺_n(p) = Σ_j v_j (c_j)^k ((1 − c_j p) / (1 − p))^(n−k),   c_j > 1 (c_j p < 1)

Each term is the likelihood ratio of rate c_j p against p, so under a true
rate ≥ p, M⁻ is a non-negative supermartingale with M⁻_0 = 1 (≤ p for M⁺),
and Ville's inequality gives P(∃ n: M⁻_n(p) ≥ 2/α) ≤ α/2 whatever the
stopping rule.  The confidence sequence at level C = 1 − α is
``{p : M⁻_n(p) < 2/α and M⁺_n(p) < 2/α}``: ``upper`` is where M⁻ reaches
2/α (M⁻ increases with p), ``lower`` where M⁺ does.  The verdict at the
target P is **certified** when ``upper < P`` (M⁻_n(P) ≥ 2/α), **refuted**
when ``lower > P``, **inconclusive** at the budget.  Why a confidence
sequence and not a fixed look schedule with error spending: the batches are
the engine's chunks, whose size is a throughput choice, not a statistical
one; a confidence sequence may be looked at after every engagement, so the
verdict does not depend on the batch size, and resuming or extending the
budget keeps it valid.

Error rates: a wrong verdict (certified while p ≥ P, refuted while p ≤ P)
has probability ≤ α/2 on each side, ≤ α at p = P, checked by simulation in
``tests/test_certify.py`` (:func:`simulate`).  The price of validity under
continuous monitoring: with no failure at all the certificate needs 4 223
engagements for 10⁻³ at 95 % (at most ``ln(2 / (α w_0)) / −ln(1 − P)`` = 4 382),
against the fixed-size zero-failure rule's ``ln α / ln(1 − P)`` (2 995,
:func:`jaxguide.analysis.stats.samples_to_certify`); in exchange it stops
after a few hundred when p is well above P and certifies with failures
present, where the fixed rule can only say "not certified".
"""

from __future__ import annotations

import datetime as _dt
import functools
import html
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.special import logsumexp, xlog1py, xlogy

from jaxguide import __version__
from jaxguide.analysis.resimulate import CERTIFY_STREAM, fresh_seed, pin_study
from jaxguide.analysis.sizes import check_target_p
from jaxguide.analysis.stats import clopper_pearson, samples_to_certify
from jaxguide.sim.errors import check_engagements
from jaxguide.stl import verdicts as requirement_verdicts
from jaxguide.stl.formula import DEFAULT as DEFAULT_REQUIREMENT
from jaxguide.sim.validation import InputError
from jaxguide.study.parse import load_study
from jaxguide.study.rundir import RunDir, atomic_write_bytes, create_dir, remove_stale, write_json
from jaxguide.study.runner import code_revision, run_plan
from jaxguide.study.spec import Study
from jaxguide.study.table import cell_grid_values, expand

METHOD = "anytime-valid confidence sequence (mixture likelihood-ratio martingales, Ville)"
VERDICTS = ("certified", "refuted", "inconclusive")
#: alternatives c·p below the tested p (certify side) and their weights: most weight on
#: c = 0, which certifies fastest when there is no failure at all
CERTIFY_C = np.array([0.0, 0.25, 0.5, 0.75])
CERTIFY_W = np.array([0.5, 1 / 6, 1 / 6, 1 / 6])
#: alternatives above p (refute side), geometric, equal weights (a term with c·p ≥ 1 is 0)
REFUTE_C = 2.0 ** np.arange(0.5, 12.0, 0.5)
REFUTE_W = np.full(REFUTE_C.size, 1.0 / REFUTE_C.size)


def _check(target_p: float, confidence: float) -> float:
    if not 0.0 < target_p < 1.0:
        raise ValueError(f"target_p: {target_p!r} is out of range; allowed: 0 < target_p < 1")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence: {confidence!r} is out of range; allowed: 0 < confidence < 1")
    return math.log(2.0 / (1.0 - confidence))


def _log_mixture(k, n, p, cs, ws):
    """log Σ_j w_j LR(c_j p vs p) for arrays k, n (broadcast), scalar or array p."""
    k = np.asarray(k, dtype=float)[..., None]
    n = np.asarray(n, dtype=float)[..., None]
    p = np.asarray(p, dtype=float)[..., None]
    q = cs * p
    ok = q < 1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        qs = np.where(ok, q, 0.5)
        lr = xlogy(k, qs / p) + xlog1py(n - k, -qs) - xlog1py(n - k, -p)
        lr = np.where(ok, lr, -np.inf)
        return logsumexp(lr + np.log(ws), axis=-1)


def log_m_certify(k, n, p):
    """log M⁻_n(p): evidence that the rate is below ``p``."""
    return _log_mixture(k, n, p, CERTIFY_C, CERTIFY_W)


def log_m_refute(k, n, p):
    """log M⁺_n(p): evidence that the rate is above ``p``."""
    return _log_mixture(k, n, p, REFUTE_C, REFUTE_W)


def _bisect(f, lo: float, hi: float, iters: int = 80) -> float:
    """The crossing of a monotone predicate ``f`` (False at lo, True at hi), in log p."""
    a, b = math.log(lo), math.log(hi)
    for _ in range(iters):
        m = 0.5 * (a + b)
        if f(math.exp(m)):
            b = m
        else:
            a = m
    return math.exp(b)


def bounds(k: int, n: int, confidence: float) -> tuple[float, float]:
    """``(lower, upper)`` of the confidence sequence after k failures in n engagements."""
    thr = _check(0.5, confidence)
    tiny, top = 1e-15, 1.0 - 1e-15
    if log_m_certify(k, n, top) < thr:
        upper = 1.0
    else:
        upper = _bisect(lambda p: log_m_certify(k, n, p) >= thr, tiny, top)
    if log_m_refute(k, n, tiny) < thr:
        lower = 0.0
    else:
        lower = _bisect(lambda p: log_m_refute(k, n, p) < thr, tiny, top)
    return lower, upper


def decide(failed, target_p: float, confidence: float) -> dict:
    """The verdict of the sequence ``failed`` (bool, in draw order), looked at after every engagement.

    Returns:
        ``verdict`` (``certified``/``refuted``, or ``undecided`` if neither
        boundary was crossed), ``n`` and ``k`` at the crossing (else all of ``failed``).
    """
    thr = _check(target_p, confidence)
    f = np.asarray(failed, dtype=bool).ravel()
    n = np.arange(1, f.size + 1)
    k = np.cumsum(f)
    cert = log_m_certify(k, n, target_p) >= thr
    ref = log_m_refute(k, n, target_p) >= thr
    hit = np.nonzero(cert | ref)[0]
    if not hit.size:
        return dict(verdict="undecided", n=int(f.size), k=int(f.sum()))
    i = int(hit[0])
    # both at once (an empty sequence) is as rare as it is contradictory: refutation wins,
    # as in simulate, which checks it at the failure before certifying at the same n
    return dict(verdict="refuted" if ref[i] else "certified", n=i + 1, k=int(k[i]))


# --------------------------------------------------------------------------- simulation


@functools.lru_cache(maxsize=None)
def certify_threshold(target_p: float, confidence: float, k: int) -> float:
    """n*_k: the least n at which k failures certify (M⁻ grows with n at fixed k); inf if none."""
    thr = _check(target_p, confidence)
    hi = max(k, 1)
    while log_m_certify(k, hi, target_p) < thr:
        if hi > 2**52:
            return math.inf
        hi *= 2
    lo = max(k, 1) - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if log_m_certify(k, mid, target_p) >= thr else (mid, hi)
    return float(hi)


def _thresholds(target_p: float, confidence: float, k_max: int, budget: int) -> np.ndarray:
    """n*_0 … n*_k_max (inf beyond the budget: n*_k grows with k)."""
    out = np.full(k_max + 1, np.inf)
    for k in range(k_max + 1):
        out[k] = certify_threshold(target_p, confidence, k)
        if out[k] > budget:
            break
    return out


def verdicts_from_times(times: np.ndarray, target_p: float, confidence: float, budget: int):
    """Verdict and stopping n of streams given by their failure times (rows increasing, inf-padded).

    Between failures M⁻ only grows and M⁺ only shrinks, so with k failures a
    certificate comes at ``max(T_k, n*_k)`` if that is before ``T_{k+1}``, and a
    refutation only at a failure time ``T_k`` (checked first: :func:`decide`).
    """
    thr = _check(target_p, confidence)
    t = np.asarray(times, dtype=float)
    reps, K = t.shape
    nstar = _thresholds(target_p, confidence, K, budget)
    prev = np.concatenate([np.zeros((reps, 1)), t], axis=1)            # T_0 = 0, T_1 …
    nxt = np.concatenate([t, np.full((reps, 1), np.inf)], axis=1)       # T_{k+1}
    cert_at = np.maximum(np.maximum(prev, nstar[None, :]), 1.0)
    cert_time = np.where((cert_at < nxt) & (cert_at <= budget), cert_at, np.inf).min(axis=1)
    k = np.arange(1, K + 1)[None, :]
    with np.errstate(invalid="ignore"):
        ref = (t <= budget) & (log_m_refute(k, np.where(np.isfinite(t), t, 1.0), target_p) >= thr)
    ref_time = np.where(ref, t, np.inf).min(axis=1)
    verdict = np.where(ref_time <= cert_time, "refuted", "certified").astype(object)
    verdict[np.isinf(np.minimum(ref_time, cert_time))] = "inconclusive"
    n = np.minimum(np.minimum(ref_time, cert_time), float(budget))
    return verdict, n


def simulate(p: float, target_p: float, confidence: float, max_samples: int, reps: int,
             seed=0) -> dict:
    """The procedure on ``reps`` Bernoulli(p) streams (exactly, from their failure times).

    Returns:
        ``verdicts`` and ``n`` per replication, ``error`` (rate of wrong verdicts:
        certified with p ≥ P, refuted with p ≤ P), ``mean_n``, ``fraction`` per verdict.
    """
    _check(target_p, confidence)
    rng = np.random.default_rng(seed)
    if p <= 0:
        verdicts, n = verdicts_from_times(np.full((reps, 1), np.inf), target_p, confidence, max_samples)
    else:
        verdicts, n = _simulate_streams(rng, p, target_p, confidence, max_samples, reps)
    wrong = ((verdicts == "certified") & (p >= target_p)) | ((verdicts == "refuted") & (p <= target_p))
    return dict(verdicts=verdicts, n=n, error=float(wrong.mean()), mean_n=float(n.mean()),
                fraction={v: float((verdicts == v).mean()) for v in VERDICTS})


def _simulate_streams(rng, p, target_p, confidence, budget, reps):
    """Failure times drawn 32 at a time, only for the streams still open (most stop early)."""
    times = np.cumsum(rng.geometric(p, size=(reps, 32)), axis=1).astype(float)
    verdicts = np.full(reps, "inconclusive", dtype=object)
    n = np.full(reps, float(budget))
    open_ = np.arange(reps)
    while open_.size:
        t = np.where(times[open_] <= budget, times[open_], np.inf)
        v, m = verdicts_from_times(t, target_p, confidence, budget)
        verdicts[open_], n[open_] = v, m
        # a stream whose last drawn failure is inside the budget is only settled by a verdict
        # before that failure (after it, the failures not drawn yet would count)
        last = t[:, -1]
        more = np.isfinite(last) & ~((m < last) | ((v == "refuted") & (m <= last)))
        open_ = open_[more]
        if open_.size:
            extra = times[:, -1:] + np.cumsum(rng.geometric(p, size=(reps, times.shape[1])), axis=1)
            times = np.concatenate([times, extra], axis=1)
    return verdicts, n


def fixed_rule(target_p: float, confidence: float) -> int:
    """The fixed-size zero-failure rule's sample size (certified iff no failure in it)."""
    return int(samples_to_certify(target_p, confidence))


def operating_characteristics(target_p: float, confidence: float = 0.95,
                              ratios=(0.0, 0.25, 0.5, 1.0, 2.0, 10.0), budget_factor: int = 20,
                              reps: int = 2000, seed=0) -> pd.DataFrame:
    """Verdict rates and mean samples of the procedure at p = ratio · P (budget ``budget_factor``
    × the fixed rule), beside the fixed-size zero-failure rule (certified iff no failure in
    its n, else not certified; P(certified) = (1 − p)^n)."""
    n_fixed = fixed_rule(target_p, confidence)
    rows = []
    for r in ratios:
        p = r * target_p
        res = simulate(p, target_p, confidence, budget_factor * n_fixed, reps, seed)
        fixed_cert = (1.0 - p) ** n_fixed
        rows.append({"p": p, "p/P": r, **{v: res["fraction"][v] for v in VERDICTS},
                     "wrong": res["error"], "mean_n": res["mean_n"],
                     "fixed_n": n_fixed, "fixed_certified": fixed_cert,
                     "fixed_wrong": fixed_cert if p >= target_p else 0.0})
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------- a study's cell


def pinned_raw(study: Study, cell: int | None = None, values: dict | None = None) -> dict:
    """The study dict with its grid pinned to one cell (``cell``) or to given ``values``.

    ``values`` (``--set K1=…,K2=…``) may name grid axes (pinned) and any other
    fixed parameter (set in ``[base]``); every grid axis must end up pinned.
    """
    if (cell is None) == (values is None):
        raise InputError("--cell / --set: give exactly one of them")
    axes = {ax.source.name: ax for ax in study.axes}
    if cell is not None:
        if not 0 <= cell < study.n_cells:
            raise InputError(f"--cell: {cell} is out of range; allowed: 0 <= cell < {study.n_cells}")
        pins = {n: float(v[cell]) for n, v in zip(study.grid_names, cell_grid_values(study))}
        return pin_study(study.raw, pins, study.samples, study.seed)
    pins = {k: v for k, v in values.items() if k in axes}
    missing = [n for n in axes if n not in pins]
    if missing:
        raise InputError(f"--set: grid axis {missing[0]} is not pinned; allowed: --set naming every "
                         f"grid axis ({', '.join(axes)}), or --cell N")
    raw = pin_study(study.raw, pins, study.samples, study.seed)
    base = raw.setdefault("base", {})
    for k, v in values.items():
        if k not in axes:
            base[k] = float(v)
    return raw


#: the sampler certify draws from, whatever the study's: the confidence sequence needs i.i.d.
#: engagements (a Saltelli or LHS design's rows are not independent draws)
CERTIFY_SAMPLER = "random"


def iid_raw(raw: dict) -> dict:
    """The study dict drawing i.i.d. random engagements (:data:`CERTIFY_SAMPLER`): its
    ``sampler`` replaced and its ``replicates`` dropped (they structure a non-i.i.d. design)."""
    out = {k: v for k, v in raw.items() if k != "replicates"}
    out["sampler"] = CERTIFY_SAMPLER
    return out


def batch_seed(seed: int, b: int) -> int:
    """The seed of batch ``b``: a hash of (seed, b), so batches are independent of each other and
    of the sweep that used ``seed`` itself (fresh samples)."""
    return fresh_seed(seed, CERTIFY_STREAM, b)


# --------------------------------------------------------------------------- the run


GAIN_COLUMNS = ("K1", "K2", "K_v", "w1", "w2", "phi")
REQUEST_FILE = "certify.json"
CERTIFICATE_FILE = "certificate.json"
HTML_FILE = "certificate.html"


def _request(raw: dict, target_p, confidence, max_samples, batch, seed) -> dict:
    study = load_study(raw)
    return {"study_fingerprint": study.fingerprint(), "target_p": float(target_p),
            "confidence": float(confidence), "max_samples": int(max_samples),
            "batch": int(batch), "seed": int(seed)}


def _read_request(path: Path) -> dict:
    try:
        stored = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        stored = exc
    if not isinstance(stored, dict):
        raise InputError(f"--resume: {path} is damaged ({stored}); the certification cannot be "
                         f"continued: remove {str(path.parent)!r} and certify again") from None
    return stored


def _check_request(out: Path, request: dict, resume: bool) -> None:
    """Refuse ``out`` if it holds a certification and ``resume`` is off, or one that asked
    something else (nothing is written)."""
    path = out / REQUEST_FILE
    if not path.exists():
        if out.exists() and any(out.iterdir()):
            raise InputError(f"--out: {str(out)!r} exists and is not a certification directory; "
                             "choose a new or empty directory")
        return
    if not resume:
        raise InputError(f"--out: {str(out)!r} already holds a certification; pass --resume "
                         "to continue it, or choose another directory")
    stored = _read_request(path)
    diff = [k for k in request if k != "max_samples" and stored.get(k) != request[k]]
    if diff:
        raise InputError(f"--resume: {', '.join(diff)} differ from the certification in "
                         f"{str(out)!r}; use a new --out directory")


def _open(out: Path, request: dict, resume: bool) -> RunDir:
    """Create ``out`` holding the request (:func:`jaxguide.study.rundir.create_dir`: in one
    step) or check that a resumed one asked the same; returns it locked (the caller unlocks
    it), its dead writers' temporary files removed."""
    _check_request(out, request, resume)
    if not (out / REQUEST_FILE).exists():
        create_dir(out, lambda tmp: write_json(tmp / REQUEST_FILE, request))
    rd = RunDir(out)
    rd.lock()
    try:
        _check_request(out, request, True)     # again under the lock
    except InputError:
        rd.unlock()
        raise
    remove_stale(out)
    remove_stale(out / "batches")
    return rd


def run_certification(study_path, out, target_p: float, confidence: float, max_samples: int,
                      cell: int | None = None, values: dict | None = None, batch: int = 500,
                      seed: int | None = None, resume: bool = False, progress=None,
                      requirement: str | None = None, **run_kw) -> dict:
    """Draw i.i.d. engagements of one gain set in batches until the verdict (or the budget).

    Batch b is the study pinned to the cell, with ``batch`` samples and seed
    :func:`batch_seed` — an ordinary run directory ``out/batches/batch_000b`` of
    the sweep engine (one compile for all batches; resumable).  The sequence is
    looked at after every engagement (:func:`decide`); the engagements of the
    last batch after the verdict are computed but not counted.  ``requirement``: the
    requirement whose failures are counted (``satisfied.<name>`` false; default: the
    barrier verdict, :func:`jaxguide.model.metrics.failed`).  Writes
    ``certificate.json`` and ``certificate.html``; returns the certificate.
    Every input is checked (the first batch's study and parameters included) before
    ``out`` is created, so a refusal leaves nothing.
    """
    _check(target_p, confidence)
    check_target_p("--target-p", target_p)
    check_engagements("--batch", batch, "a batch")
    check_engagements("--max-samples", max_samples, "the budget")
    out = Path(out)
    study = load_study(study_path)
    raw = iid_raw(pinned_raw(study, cell, values))
    seed = study.seed if seed is None else int(seed)
    request = _request(raw, target_p, confidence, max_samples, batch, seed)
    if requirement is not None:       # only then: earlier certifications resume unchanged
        request["requirement"] = requirement_verdicts.check_requirement(study, requirement)

    def batch_raw(b: int) -> dict:
        return {**raw, "samples": int(batch), "seed": batch_seed(seed, b)}

    _check_request(out, request, resume)      # the cheap refusals first
    expand(load_study(batch_raw(0)))          # the batches' values checked, nothing written
    rd = _open(out, request, resume)
    try:
        return _certify_locked(out, study, raw, request, batch_raw, target_p, confidence,
                               max_samples, progress, run_kw, requirement)
    finally:
        rd.unlock()


def _certify_locked(out: Path, study: Study, raw: dict, request: dict, batch_raw, target_p,
                    confidence, max_samples, progress, run_kw, requirement) -> dict:
    """:func:`run_certification` once ``out`` is open and locked."""
    flags, state = [], dict(verdict="undecided", n=0, k=0)
    b = 0
    while state["verdict"] == "undecided" and len(flags) < max_samples:
        bdir = out / "batches" / f"batch_{b:04d}"
        df = run_plan(expand(load_study(batch_raw(b))), out=bdir, resume=bdir.exists(), **run_kw)
        flags.extend(requirement_verdicts.failures(df, requirement).tolist())
        state = decide(np.array(flags[:max_samples]), target_p, confidence)
        b += 1
        if progress is not None:
            progress(state, b)
    gains = {g: float(df[g].iloc[0]) for g in GAIN_COLUMNS if g in df}
    cert = certificate(state, target_p, confidence, max_samples, request, load_study(raw), b, gains)
    # the study file's fingerprint (which study); the request holds the pinned one (which gains)
    cert.update(study_fingerprint=study.fingerprint(), pinned_fingerprint=request["study_fingerprint"],
                sampler=CERTIFY_SAMPLER, study_sampler=study.sampler,
                requirement=requirement or DEFAULT_REQUIREMENT[0])
    write_json(out / CERTIFICATE_FILE, cert)
    atomic_write_bytes(out / HTML_FILE, certificate_html(cert).encode())
    return cert


def certificate(state: dict, target_p, confidence, max_samples, request, study, batches,
                gains: dict) -> dict:
    """The certificate's fields (the command's documented names first, then the provenance)."""
    n, k = int(state["n"]), int(state["k"])
    verdict = state["verdict"] if state["verdict"] != "undecided" else "inconclusive"
    lower, upper = bounds(k, n, confidence)
    cp_lo, cp_hi = clopper_pearson(k, n, confidence)
    return {
        "verdict": verdict, "n": n, "k": k, "p_hat": k / n if n else math.nan,
        "lower": lower, "upper": upper, "method": METHOD, "target_p": float(target_p),
        "confidence": float(confidence), "study_fingerprint": request["study_fingerprint"],
        "code_revision": code_revision(), "study": study.name, "max_samples": int(max_samples),
        "batch": request["batch"], "batches": int(batches), "seed": request["seed"],
        "gains": gains,
        "fixed_rule_n": fixed_rule(target_p, confidence),
        # for comparison only: a fixed-n interval, not valid after looking at the data
        "clopper_pearson_fixed_n": [cp_lo, cp_hi],
        "jaxguide_version": __version__,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }


_VERDICT_TEXT = {"certified": "p < {P:g} at confidence {C:g}",
                 "refuted": "p > {P:g} at confidence {C:g}",
                 "inconclusive": "neither p < {P:g} nor p > {P:g} shown within {M} engagements"}


def certificate_html(cert: dict) -> str:
    """One self-contained HTML page stating the verdict, the evidence and the provenance."""
    e = html.escape
    colour = {"certified": "#1b7837", "refuted": "#b2182b"}.get(cert["verdict"], "#8c6d1f")
    claim = _VERDICT_TEXT[cert["verdict"]].format(P=cert["target_p"], C=cert["confidence"],
                                                   M=cert["max_samples"])
    rows = [("failures / engagements", f"{cert['k']} / {cert['n']}"),
            ("p̂", f"{cert['p_hat']:.4g}"),
            (f"{100 * cert['confidence']:g} % confidence sequence",
             f"[{cert['lower']:.4g}, {cert['upper']:.4g}]"),
            ("gains", ", ".join(f"{k} = {v:g}" for k, v in cert["gains"].items()) or "—"),
            ("fixed-size zero-failure rule", f"{cert['fixed_rule_n']} engagements, no failure"),
            ("method", cert["method"]), ("study", f"{cert['study']} ({cert['study_fingerprint']})"),
            ("seed, batches", f"{cert['seed']}, {cert['batches']} × {cert['batch']}"),
            ("sampler", f"{cert['sampler']} (i.i.d.; study's: {cert['study_sampler']})"),
            ("code revision", cert["code_revision"] or "unknown"),
            ("jaxguide", cert["jaxguide_version"]), ("created", cert["created"])]
    body = "".join(f"<tr><th>{e(str(a))}</th><td>{e(str(b))}</td></tr>" for a, b in rows)
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>jaxguide certificate: {e(cert['verdict'])}</title>
<style>body{{font-family:sans-serif;max-width:46em;margin:2em auto;color:#222}}
h1{{color:{colour}}}th{{text-align:left;padding-right:1em;vertical-align:top}}td,th{{padding:.2em}}
p.small{{font-size:.85em;color:#555}}</style></head><body>
<h1>{e(cert['verdict'].upper())}</h1>
<p><strong>Failure probability {e(claim)}</strong> (failure: ε left (−a, b) or the state became
non-finite).</p>
<table>{body}</table>
<p class="small">The engagements are i.i.d. draws (sampler {e(cert['sampler'])}; the study's
own sampler, {e(cert['study_sampler'])}, is not used) of the study's dispersions for these gains,
looked at after every engagement; the confidence sequence holds at every sample size at once
(Ville's inequality), so stopping as soon as it excludes the target keeps the error of a
wrong verdict below {1 - cert['confidence']:.3g}.  The fixed-n Clopper–Pearson interval
[{cert['clopper_pearson_fixed_n'][0]:.4g}, {cert['clopper_pearson_fixed_n'][1]:.4g}] is shown in
certificate.json for comparison only: it is not valid after a data-dependent stop.</p>
</body></html>
"""
