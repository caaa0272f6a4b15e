"""Interleaved A/B throughput of variants of ``jaxguide bench``.

    python -m benchmarks.interleaved --set isa  --batch 10000 --tf 5 --reps 3   # native ISA vs AVX cap
    python -m benchmarks.interleaved --set tile --batch 10000 --tf 5 --reps 3   # tile (chunk) size sweep
    python -m benchmarks.interleaved --set step --batch 10000 --tf 5 --reps 3   # unroll, XLA CPU options
    python -m benchmarks.interleaved --set peers --batch 10000 --tf 30 --reps 2 [--x64]  # vs numba, NumPy
    BASE=DIR python -m benchmarks.interleaved --set fusion --batch 10000 --tf 30 --reps 3  # vs a tree

Each repetition runs every variant of the set once, in turn, each in its own
process (``jaxguide bench --json``), so a shared, loaded machine slows all
variants alike and the per-repetition ratio to the set's first variant (the
reference) stays meaningful.  A variant is extra ``XLA_FLAGS``, extra bench
arguments, and optionally a prelude run before the CLI (an experiment only:
``unroll*`` patches ``jax.lax.scan`` to unroll the time scan, so a knob is added
to the package only if it gains).  Writes
``benchmarks/results/interleaved_<set>.{md,jsonl}`` with the CPU model and
the load average of every run.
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

_UNROLL = ("import jax\n_scan = jax.lax.scan\n"
           "def scan(f, init, xs=None, length=None, **kw):\n"
           "    if getattr(f, '__name__', '') == 'step':\n"
           "        kw.setdefault('unroll', {n})\n"
           "    return _scan(f, init, xs, length, **kw)\n"
           "jax.lax.scan = scan\n")


def _v(flags: str = "", args=(), prelude: str = "", peer: str = "", peer_steps: int = 0,
       base: bool = False) -> dict:
    """A variant; ``peer``: a peer of benchmarks/peers/ instead of jaxguide (its worker in
    benchmarks.throughput), for at most ``peer_steps`` steps (the rate does not depend on it);
    ``base``: jaxguide of the tree in ``$BASE`` (e.g. ``git archive REV | tar -x -C DIR``)."""
    return dict(flags=flags, args=list(args), prelude=prelude, peer=peer, peer_steps=peer_steps,
                base=base)


#: set -> {variant name: variant}; the first variant of a set is its reference.
SETS = {
    "isa": {"native": _v(), "avx_cap": _v("--xla_cpu_max_isa=AVX")},
    "tile": {f"tile_{c}": _v(args=("--chunk", str(c)))
             for c in (1024, 128, 256, 512, 2048, 5000, 10000)},
    "step": {"tile_1024": _v(), "vec512": _v("--xla_cpu_prefer_vector_width=512"),
             "unroll2": _v(prelude=_UNROLL.format(n=2)), "unroll4": _v(prelude=_UNROLL.format(n=4)),
             "no_thunks": _v("--xla_cpu_use_thunk_runtime=false"),
             "concurrency_sched": _v("--xla_cpu_enable_concurrency_optimized_scheduler=true")},
    # the one option of "step" that looked like a gain, again at the best tile (the whole batch)
    "sched": {"tile_batch": _v(args=("--chunk", "1000000")),
              "tile_batch_sched": _v("--xla_cpu_enable_concurrency_optimized_scheduler=true",
                                     ("--chunk", "1000000"))},
    # the step's formulation (fewer loops per step) against the tree in $BASE, both tiles
    "fusion": {"before": _v(base=True), "after": _v(),
               "before_tile_batch": _v(args=("--chunk", "1000000"), base=True),
               "after_tile_batch": _v(args=("--chunk", "1000000"))},
    # the release targets: jaxguide (as shipped: the CLI's defaults) against the peers
    "peers": {"jaxguide": _v(), "jaxguide_tile_batch": _v(args=("--chunk", "1000000")),
              "numba": _v(peer="numba", peer_steps=3000),
              "numpy": _v(peer="numpy", peer_steps=100)},
}


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


def bench(batch: int, tf: float, variant: dict, repeats: int, x64: bool = False) -> dict:
    """One ``jaxguide bench --json`` (or peer worker) in its own process (compilation cache
    off: compile times stay comparable)."""
    env = dict(os.environ, XLA_FLAGS=variant["flags"], JAXGUIDE_COMPILE_CACHE="0")
    load0 = os.getloadavg()[0]
    if variant["peer"]:
        steps = min(int(round(tf / 0.01)), variant["peer_steps"])
        cmd = ["-m", "benchmarks.throughput", "--worker", variant["peer"], "--batch", str(batch),
               "--steps", str(steps), "--dtype", "float64" if x64 else "float32",
               "--repeats", str(repeats)]
    else:
        code = variant["prelude"] + "import sys\nfrom jaxguide import cli\nsys.exit(cli.main(sys.argv[1:]))\n"
        cmd = ["-c", code, "bench", "--batch", str(batch), "--tf", repr(tf), "--repeats", str(repeats),
               "--json", *variant["args"], *(["--x64"] if x64 else [])]
    root = ROOT
    if variant.get("base"):
        root = Path(os.environ["BASE"]).resolve()
        env["PYTHONPATH"] = str(root)
    r = subprocess.run([sys.executable, *cmd], env=env, cwd=root, capture_output=True, text=True,
                       timeout=1800)
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
    res = json.loads(line[-1]) if line else {"error": r.stderr[-500:]}
    res.setdefault("load_avg", load0)
    res["loadavg_after"] = Path("/proc/loadavg").read_text().split()[:3] if Path("/proc/loadavg").exists() else None
    return res


def table(name: str, variants: dict, rows: list, args) -> list[str]:
    ref = next(iter(variants))
    lines = [f"# Interleaved: {name} (batch {args.batch}, tf {args.tf:g} s, "
             f"{'float64' if args.x64 else 'float32'} RK4 dt 0.01 s)", "",
             f"Machine: {cpu_model()}, {os.cpu_count()} cores. Each repetition runs every variant once, "
             "in turn, in its own process; the ratio is to the same repetition's "
             f"`{ref}`. Load average (1 min) at the start of each run in brackets.", "",
             "| rep | " + " | ".join(variants) + " |", "|---|" + "---|" * len(variants)]
    ratios = {v: [] for v in variants}
    for rep in range(args.reps):
        rr = {r["variant"]: r for r in rows if r["rep"] == rep}
        base = rr.get(ref, {}).get("engagement_steps_per_s")
        cells = []
        for v in variants:
            x = rr.get(v, {})
            rate = x.get("engagement_steps_per_s")
            if rate is None:
                cells.append("error")
                continue
            if base:
                ratios[v].append(rate / base)
            cells.append(f"{rate:.3g}" + (f" ({rate / base:.2f}×)" if base else "")
                         + f" [{x.get('load_avg') or 0:.1f}]")
        lines.append(f"| {rep} | " + " | ".join(cells) + " |")
    lines += ["", "Median ratio to the reference over the repetitions:", "",
              "| variant | median ratio | median eng-steps/s | median compile s |", "|---|---|---|---|"]
    for v in variants:
        xs = [r for r in rows if r["variant"] == v and "engagement_steps_per_s" in r]
        if xs:
            lines.append(f"| {v} | {statistics.median(ratios[v]) if ratios[v] else float('nan'):.2f} | "
                         f"{statistics.median(r['engagement_steps_per_s'] for r in xs):.3g} | "
                         f"{statistics.median(r['compile_s'] for r in xs):.1f} |")
    lines += ["", "Variants: " + "; ".join(f"`{v}`: XLA_FLAGS=`{d['flags']}` args=`{' '.join(d['args'])}`"
                                          + (" (prelude: time scan unrolled)" if d["prelude"] else "")
                                          + (f" (tree {os.environ.get('BASE')})" if d.get("base") else "")
                                          for v, d in variants.items())]
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", default="isa", choices=sorted(SETS))
    ap.add_argument("--only", default=None, help="comma-separated variants of the set (default all)")
    ap.add_argument("--batch", type=int, default=10_000)
    ap.add_argument("--tf", type=float, default=5.0)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=3, help="timed runs inside each bench")
    ap.add_argument("--x64", action="store_true")
    ap.add_argument("--tag", default=None, help="file stem (default interleaved_<set>)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = ap.parse_args(argv)
    variants = SETS[args.set]
    if any(v["base"] for v in variants.values()) and not os.path.isdir(os.environ.get("BASE", "")):
        ap.error(f"--set {args.set} compares with the tree in $BASE: set BASE to a directory "
                 "holding it (e.g. git archive REV | tar -x -C DIR)")
    if args.only:
        variants = {k: variants[k] for k in args.only.split(",")}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for rep in range(args.reps):
        for name, var in variants.items():
            res = bench(args.batch, args.tf, var, args.repeats, args.x64)
            res.update(variant=name, rep=rep)
            rows.append(res)
            print(json.dumps({k: res.get(k) for k in ("variant", "rep", "engagement_steps_per_s",
                                                     "compile_s", "load_avg", "error")}), flush=True)
    stem = args.tag or f"interleaved_{args.set}"
    with open(out / f"{stem}.jsonl", "w") as fh:
        for r in rows:
            fh.write(json.dumps(r) + "\n")
    lines = table(args.set, variants, rows, args)
    (out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
