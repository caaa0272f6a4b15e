"""Interleaved A/B throughput of XLA CPU settings (issue 12): native ISA vs the old AVX cap.

    python -m benchmarks.interleaved --batch 10000 --tf 5 --reps 3

Each repetition runs every variant once, in turn, each in its own process
(``jaxguide bench --json``), so a shared, loaded machine slows all variants
alike and the per-repetition ratio stays meaningful.  Writes
``benchmarks/results/interleaved_isa.{md,jsonl}``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: name -> extra XLA_FLAGS (the compilation cache is off: compile times stay comparable)
VARIANTS = {"native": "", "avx_cap": "--xla_cpu_max_isa=AVX"}


def bench(batch: int, tf: float, xla_flags: str, repeats: int) -> dict:
    env = dict(os.environ, XLA_FLAGS=xla_flags, JAXGUIDE_COMPILE_CACHE="0")
    r = subprocess.run([sys.executable, "-m", "jaxguide.cli", "bench", "--batch", str(batch),
                        "--tf", repr(tf), "--repeats", str(repeats), "--json"],
                       env=env, cwd=ROOT, capture_output=True, text=True, timeout=1800)
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
    return json.loads(line[-1]) if line else {"error": r.stderr[-500:]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=10_000)
    ap.add_argument("--tf", type=float, default=5.0)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=3, help="timed runs inside each bench")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for rep in range(args.reps):
        for name, flags in VARIANTS.items():
            res = bench(args.batch, args.tf, flags, args.repeats)
            res.update(variant=name, rep=rep)
            rows.append(res)
            print(json.dumps({k: res.get(k) for k in ("variant", "rep", "engagement_steps_per_s",
                                                     "compile_s", "load_avg", "error")}), flush=True)
    with open(out / "interleaved_isa.jsonl", "w") as fh:
        for r in rows:
            fh.write(json.dumps(r) + "\n")
    lines = [f"# Interleaved A/B: native ISA vs AVX cap (batch {args.batch}, tf {args.tf:g} s, "
             "float32 RK4 dt 0.01 s)", "",
             "| rep | native (eng-steps/s) | AVX cap (eng-steps/s) | native / cap | load avg |",
             "|---|---|---|---|---|"]
    ratios = []
    for rep in range(args.reps):
        n, c = (next(r for r in rows if r["rep"] == rep and r["variant"] == v) for v in VARIANTS)
        if "error" in n or "error" in c:
            continue
        ratio = n["engagement_steps_per_s"] / c["engagement_steps_per_s"]
        ratios.append(ratio)
        lines.append(f"| {rep} | {n['engagement_steps_per_s']:.3g} | {c['engagement_steps_per_s']:.3g} "
                     f"| {ratio:.2f} | {n.get('load_avg') or 0:.1f} |")
    if ratios:
        lines += ["", f"median ratio native / cap: {statistics.median(ratios):.2f} over {len(ratios)} "
                  "repetitions (the machine was shared: see the load average)"]
    (out / "interleaved_isa.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
