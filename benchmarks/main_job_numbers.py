"""The README's main-job numbers, regenerated: one command runs the main job (``jaxguide sweep
studies/default.toml`` then ``jaxguide report --worst 5 --holdout 400``) cold (an empty
compilation cache, a new run directory) and warm (the cache filled, a second run directory),
then the README one-liner a second time (``--resume``: nothing recomputed), and writes
``benchmarks/results/main_job_numbers.json`` (every number with its command, machine and load)
and the README block between the ``main-job-numbers`` markers (:func:`readme_block`).

    python -m benchmarks.main_job_numbers            # about 6 min on 2 busy cores
    python -m benchmarks.main_job_numbers --readme   # only rewrite the README block from the JSON

``tests/test_claims.py`` fails when the README block is not the rendering of the JSON; the
counts are deterministic (bitwise-reproducible runs), the timings carry their machine and load.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "main_job_numbers.json"
README = ROOT / "README.md"
STUDY = "studies/default.toml"
BEGIN, END = "<!-- main-job-numbers: begin -->", "<!-- main-job-numbers: end -->"


def _machine() -> str:
    model = next((line.split(":", 1)[1].strip() for line in
                  Path("/proc/cpuinfo").read_text().splitlines() if line.startswith("model name")),
                 platform.processor() or "unknown CPU")
    return f"{model}, {os.cpu_count()} cores"


def _timed(argv: list[str], env: dict) -> tuple[float, float]:
    """(wall seconds, 1-min load average at the start) of one CLI command in a fresh process."""
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "jaxguide.cli", *argv], cwd=ROOT, env=env, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return round(time.perf_counter() - t0, 1), round(load, 2)


def _numbers(summary: dict) -> dict:
    """The main job's claims from its ``summary.json``."""
    o, rec = summary["overall"], summary["recommendation"]
    hold = {int(r["cell"]): (int(r["k"]), int(r["n"])) for r in (summary["holdout"] or {}).get("table", [])}
    worst = summary["worst"]["groups"][0]["engagements"][0]
    p90 = {int(c["cell"]): c["t_conv_p90"] for c in summary["cells"]}
    return dict(engagements=o["n"], failures=o["k"], violations=o["n_violated"],
                nonfinite=o["n_nonfinite"], rate=o["p_hat"], ci=[o["ci_lo"], o["ci_hi"]],
                upper=o["upper"], recommended=[dict(g, holdout=hold.get(int(g["cell"])),
                                                    t_conv_p90=p90.get(int(g["cell"])))
                                               for g in rec["recommended_gains"]],
                rule=rec["rule"], holdout_note=rec["holdout_note"],
                worst=dict(id=worst["id"], margin_min=worst["margin_min"]),
                ss=summary["ss_bound"]["fractions"])


def run(work: Path) -> dict:
    """Run the main job cold, warm and again; the numbers and timings."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAXGUIDE_COMPILE_CACHE=str(work / "cache"))
    out, times = {}, {}
    for label in ("cold", "warm"):
        rd = work / f"run_{label}"
        times[f"sweep_{label}"] = _timed(["sweep", STUDY, "--out", str(rd), "--quiet"], env)
        times[f"report_{label}"] = _timed(["report", str(rd), "--worst", "5", "--holdout", "400",
                                           "--quiet"], env)
        out[label] = json.loads((rd / "report" / "summary.json").read_text())
    rd = work / "run_warm"
    times["sweep_again"] = _timed(["sweep", STUDY, "--out", str(rd), "--resume", "--quiet"], env)
    if _numbers(out["cold"]) != _numbers(out["warm"]):
        raise RuntimeError("the cold and warm runs of the main job differ")
    return dict(command=f"jaxguide sweep {STUDY} --out DIR --resume && jaxguide report DIR "
                        "--worst 5 --holdout 400",
                machine=_machine(), timings_s=times,
                timing_note="wall time of each whole command in a fresh process, with the 1-min "
                            "load average at its start; cold: empty compilation cache; warm: the "
                            "cache filled; again: the one-liner's sweep on the finished run",
                numbers=_numbers(out["cold"]))


def _fmt_p(v: float) -> str:
    return "0" if v == 0 else f"{v:.3g}"


def readme_block(d: dict) -> str:
    """The README's main-job block rendered from the JSON (the only place the numbers live)."""
    n, t = d["numbers"], d["timings_s"]
    gains = "; ".join(
        ", ".join(f"{k} = {v:g}" for k, v in g.items() if k not in ("cell", "holdout", "t_conv_p90"))
        + f" (cell {g['cell']}" + (f", hold-out {g['holdout'][0]}/{g['holdout'][1]}" if g["holdout"] else "")
        + (f", p90 settling {g['t_conv_p90']:.3g} s" if g.get("t_conv_p90") is not None else "")
        + ")" for g in n["recommended"]) or f"none ({n['rule']})"
    ss = n["ss"]
    lines = [
        BEGIN,
        f"Main job (`{d['command']}`), {d['machine']}; generated by "
        "`python -m benchmarks.main_job_numbers` into `benchmarks/results/main_job_numbers.json`:",
        "",
        "| claim | value |",
        "|---|---|",
        f"| failures | {n['failures']} of {n['engagements']} (violations + non-finite = "
        f"{n['violations']} + {n['nonfinite']}), rate {_fmt_p(n['rate'])}, exact 95 % interval "
        f"[{_fmt_p(n['ci'][0])}, {_fmt_p(n['ci'][1])}], one-sided upper {_fmt_p(n['upper'])} |",
        f"| recommended gains | {gains} |",
        f"| worst engagement (worst violation by margin) | id {n['worst']['id']}, margin_min "
        f"{n['worst']['margin_min']:.4g} m |",
        f"| steady state, both bounds defined | printed holds {ss['printed_holds_both']:.1%}, "
        f"corrected {ss['corrected_holds_both']:.1%} of {ss['both_defined']} |",
    ]
    for phase in ("cold", "warm"):
        s, ls = t[f"sweep_{phase}"]
        r, lr = t[f"report_{phase}"]
        lines.append(f"| time, {phase} | sweep {s:g} s (load {ls:g}), report {r:g} s (load {lr:g}) |")
    a, la = t["sweep_again"]
    lines += [f"| time, the one-liner's sweep again (`--resume`, nothing recomputed) | {a:g} s "
              f"(load {la:g}) |", END]
    return "\n".join(lines)


def write_readme(d: dict, readme: Path = README) -> None:
    text = readme.read_text()
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    readme.write_text(head + readme_block(d) + tail)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--readme", action="store_true", help="only rewrite the README block")
    ap.add_argument("--work", default=None, metavar="DIR",
                    help="keep the run directories here (default: a temporary directory)")
    args = ap.parse_args(argv)
    if not args.readme:
        if args.work:
            Path(args.work).mkdir(parents=True, exist_ok=False)
            d = run(Path(args.work))
        else:
            with tempfile.TemporaryDirectory() as work:
                d = run(Path(work))
        RESULTS.write_text(json.dumps(d, indent=2) + "\n")
    write_readme(json.loads(RESULTS.read_text()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
