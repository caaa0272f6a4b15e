"""Throughput benchmark: jaxguide's batch simulator against NumPy, Numba and SciPy peers.

    python -m benchmarks.throughput            # full table (about 10 min on 2 cores)
    python -m benchmarks.throughput --quick    # smaller runs (about 3 min)
    python -m benchmarks.throughput --max-batch 10000 --peers numpy,numba

Every measurement runs in its own subprocess, so the peak resident memory
(VmHWM) is that measurement's own.  Same machine, same law (corrected, exact
sign), same scenario family (bounded random body-frame target maneuvers,
:mod:`jaxguide.sim.workload`), dt = 0.01 s, fixed-step RK4 (SciPy: adaptive RK45).
The number of steps is chosen per batch so each timed run does about the same
work; engagement-steps/s does not depend on it.  Results go to
``benchmarks/results/throughput.{md,csv}`` and PNG plots beside them.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
BATCHES = (1, 100, 1000, 10_000, 100_000)


# ----------------------------------------------------------------------------- workers

def _peer_worker(impl, batch, steps, dtype, repeats, dt):
    """Run one peer measurement in this process and print a JSON line."""
    import jax

    jax.config.update("jax_enable_x64", True)          # peers take float64 parameters
    from jaxguide.sim import workload as bench
    from jaxguide.sim.workload import peak_rss_mb

    keys, params = bench.workload(batch)
    npdt = np.float32 if dtype == "float32" else np.float64
    if impl == "numpy":
        from benchmarks.peers import numpy_peer as mod
        run = lambda: mod.simulate(keys, params, steps, dt, True, dtype=npdt)  # noqa: E731
    elif impl == "numba":
        from benchmarks.peers import numba_peer as mod
        if not mod.AVAILABLE:
            print(json.dumps(dict(impl=impl, skipped="numba not installed")))
            return
        run = lambda: mod.simulate(keys, params, steps, dt, True, dtype=npdt)  # noqa: E731
    elif impl == "scipy":
        from benchmarks.peers import scipy_peer as mod
        run = lambda: mod.simulate(keys, params, steps, dt, True)  # noqa: E731
    else:
        raise SystemExit(f"unknown peer {impl}")
    t0 = time.perf_counter()
    out = run()                                          # warm-up / JIT compile (numba)
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = run()
        times.append(time.perf_counter() - t0)
    med = statistics.median(times)
    extra = {}
    if impl == "scipy":
        out, nfev = out
        extra["nfev_per_engagement_step"] = nfev / (batch * steps)
    print(json.dumps(dict(impl=impl, batch=batch, steps=steps, dt=dt, dtype=dtype,
                          compile_s=max(first - med, 0.0), run_s=times, median_s=med,
                          engagement_steps_per_s=batch * steps / med, peak_rss_mb=peak_rss_mb(),
                          device="cpu", n_devices=os.cpu_count() if impl == "numba" else 1, **extra)))


def _call(cmd, timeout=900):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env, timeout=timeout)
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
    if res.returncode or not lines:
        sys.stderr.write(res.stderr[-2000:])
        return dict(error=f"exit {res.returncode}", cmd=" ".join(cmd))
    return json.loads(lines[-1])


def jaxguide_run(batch, steps, dtype, repeats, dt, devices=None, flops=False, chunk="batch"):
    """``jaxguide bench`` in its own process; ``chunk``: its tile (``"batch"``: the whole batch
    in one tile, split over the devices, which is what a sweep with ``--chunk`` = batch runs)."""
    tile = batch if chunk == "batch" else int(chunk)
    cmd = [sys.executable, "-m", "jaxguide.cli", "bench", "--batch", str(batch), "--tf", repr(steps * dt),
           "--dt", repr(dt), "--repeats", str(repeats), "--chunk", str(tile), "--json"]
    if dtype == "float64":
        cmd.append("--x64")
    if devices:
        cmd += ["--devices", str(devices)]
    if flops:
        cmd.append("--flops")
    return _call(cmd)


def peer_run(impl, batch, steps, dtype, repeats, dt):
    return _call([sys.executable, "-m", "benchmarks.throughput", "--worker", impl, "--batch", str(batch),
                  "--steps", str(steps), "--dtype", dtype, "--repeats", str(repeats), "--dt", repr(dt)])


# ----------------------------------------------------------------------------- machine

def cpu_info():
    info = dict(cores=os.cpu_count() or 1, model=platform.processor() or platform.machine(), mhz=None,
                avx512=False, avx2=False)
    try:
        txt = Path("/proc/cpuinfo").read_text()
        for line in txt.splitlines():
            if line.startswith("model name") and info["model"] in ("", "x86_64"):
                info["model"] = line.split(":", 1)[1].strip()
            if line.startswith("cpu MHz") and info["mhz"] is None:
                info["mhz"] = float(line.split(":", 1)[1])
            if line.startswith("flags"):
                info["avx512"] = " avx512f " in line + " "
                info["avx2"] = " avx2 " in line + " "
    except OSError:
        pass
    return info


def peak_gflops(info, dtype):
    """Arithmetic peak: cores x clock x (SIMD lanes x 2 FLOP/FMA x 2 FMA ports)."""
    lanes = 16 if info["avx512"] else (8 if info["avx2"] else 4)
    if dtype == "float64":
        lanes //= 2
    ghz = (info["mhz"] or 2000.0) / 1000.0
    return info["cores"] * ghz * lanes * 2 * 2


# ----------------------------------------------------------------------------- driver

def steps_for(batch, work, lo, hi):
    return int(min(max(round(work / batch), lo), hi))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="less work per measurement")
    ap.add_argument("--max-batch", type=int, default=100_000)
    ap.add_argument("--batches", default=None, help="comma list of batch sizes (default 1,100,1000,10000,100000)")
    ap.add_argument("--max-steps", type=int, default=None, help="cap on steps per jaxguide run (e.g. on a GPU)")
    ap.add_argument("--peers", default="numpy,numba,scipy", help="comma list (or 'none')")
    ap.add_argument("--dtypes", default="float32,float64")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--dt", type=float, default=0.01)
    ap.add_argument("--numpy-max-batch", type=int, default=100_000)
    ap.add_argument("--durations", default=None, help="comma list of tf (s) for the memory-vs-duration runs")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    ap.add_argument("--tag", default="throughput", help="basename of the output files")
    ap.add_argument("--chunk", default="batch",
                    help="jaxguide's tile (a sweep's --chunk): an integer, or 'batch' (default: one tile "
                         "per batch; benchmarks/results/interleaved_tile.md: larger tiles are faster)")
    # worker mode
    ap.add_argument("--worker", default=None)
    ap.add_argument("--batch", type=int)
    ap.add_argument("--steps", type=int)
    ap.add_argument("--dtype", default="float64")
    args = ap.parse_args(argv)
    if args.worker:
        _peer_worker(args.worker, args.batch, args.steps, args.dtype, args.repeats, args.dt)
        return 0

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    q = args.quick
    all_b = [int(x) for x in args.batches.split(",")] if args.batches else BATCHES
    batches = [b for b in all_b if b <= args.max_batch]
    dtypes = [d for d in args.dtypes.split(",") if d]
    peers = [p for p in args.peers.split(",") if p and p != "none"]
    work_j = 3e6 if q else 3e7        # engagement-steps per timed run, jaxguide
    work_p = 3e5 if q else 3e6        # ... peers
    rows = []

    def add(r, **kw):
        r.update(kw)
        rows.append(r)
        print(json.dumps({k: r.get(k) for k in ("impl", "dtype", "batch", "steps", "engagement_steps_per_s",
                                                 "compile_s", "peak_rss_mb", "error", "skipped")}), flush=True)

    for dtype in dtypes:
        for b in batches:
            steps = steps_for(b, work_j, 200, args.max_steps or (20_000 if q else 100_000))
            add(jaxguide_run(b, steps, dtype, args.repeats, args.dt, flops=(b == 1000 and dtype == "float32"),
                             chunk=args.chunk), kind="batch")
        if dtype == "float32" and 10_000 in batches:   # single device, to show what sharding gives
            add(jaxguide_run(10_000, steps_for(10_000, work_j, 200, 10**5), dtype, args.repeats, args.dt,
                             devices=1, chunk=args.chunk), kind="one_device")
        for impl in peers:
            if impl == "scipy":
                if dtype != "float64":
                    continue
                for b in (1, 4):
                    add(peer_run("scipy", b, 100 if q else 500, "float64", args.repeats, args.dt), kind="batch")
                continue
            for b in batches:
                if impl == "numpy" and b > args.numpy_max_batch:
                    continue
                hi = (500 if q else 2_000) if impl == "numpy" else (5_000 if q else 50_000)
                steps = steps_for(b, work_p, 20, hi)
                add(peer_run(impl, b, steps, dtype, args.repeats, args.dt), kind="batch")

    # time and memory against simulated duration (metrics only: memory must be flat)
    b_dur = max(b for b in batches if b <= 100_000) if any(b <= 100_000 for b in batches) else batches[0]
    b_dur = min(b_dur, 10_000) if args.max_steps is None else b_dur
    durs = [float(x) for x in (args.durations or ("1,10,50" if q else "1,10,100")).split(",")]
    for tf in durs:
        add(jaxguide_run(b_dur, int(round(tf / args.dt)), "float32", args.repeats, args.dt, chunk=args.chunk),
            kind="duration")

    info = cpu_info()
    write(rows, out, args.tag, info, args)
    return 0


# ----------------------------------------------------------------------------- output

def _fmt(x, f="{:.3g}"):
    return "" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f.format(x)


def write(rows, out, tag, info, args):
    ok = [r for r in rows if "engagement_steps_per_s" in r]
    jg = {(r["dtype"], r["batch"]): r for r in ok if r["impl"] == "jaxguide" and r["kind"] == "batch"}
    flop_row = next((r for r in ok if r.get("step_cost")), None)
    flops_step = flop_row["step_cost"]["flops"] if flop_row else None
    for r in ok:
        ref = jg.get((r["dtype"], r["batch"])) or jg.get(("float64", r["batch"]))
        r["jaxguide_over_this"] = (ref["engagement_steps_per_s"] / r["engagement_steps_per_s"]) if ref else None
        if r["impl"] == "jaxguide" and flops_step:
            r["gflops"] = flops_step * r["engagement_steps_per_s"] / 1e9
            r["peak_fraction"] = r["gflops"] / peak_gflops(info, r["dtype"])
    keys = ["impl", "kind", "dtype", "batch", "steps", "engagement_steps_per_s", "median_s", "compile_s",
            "peak_rss_mb", "jaxguide_over_this", "gflops", "peak_fraction", "n_devices", "device",
            "nfev_per_engagement_step", "load_avg", "error", "skipped"]
    with open(out / f"{tag}.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow(r)
    notes = {
        "jaxguide": "the sweep's chunk program (SoA scan), tiles split over host devices, ZOH guidance",
        "numpy": "batch-vectorized NumPy, same step formulation",
        "numba": "@njit(parallel=True), prange over engagements, same formulation",
        "scipy": "solve_ivp RK45 per engagement, guidance continuous (no ZOH)",
    }
    L = [f"# Throughput ({tag})", "",
         f"Machine: {info['model']}, {info['cores']} cores, {_fmt(info['mhz'], '{:.0f}')} MHz, "
         f"AVX-512: {info['avx512']}; Python {platform.python_version()}; generated "
         f"{time.strftime('%Y-%m-%d %H:%M')} by `python -m benchmarks.throughput"
         f"{' --quick' if args.quick else ''} --max-batch {args.max_batch}`.", "",
         "Workload: paper CVT geometry, bounded random body-frame target maneuvers "
         "(body_amax = (0.2, 1, 1) m/s², redrawn each 1 s), corrected law, exact sign, dt = 0.01 s, RK4. "
         "Rate = engagement-steps/s, median of the timed runs; compile / JIT time excluded and shown apart. "
         "Peak RSS = VmHWM of the measuring subprocess (includes the Python + JAX runtime, ~0.35 GiB).", "",
         "| impl | dtype | batch | steps | eng-steps/s | compile s | peak RSS MiB | jaxguide ÷ this | "
         "% of FP peak | notes |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r.get("kind") == "duration":
            continue
        if "engagement_steps_per_s" not in r:
            L.append(f"| {r.get('impl', '?')} | | | | {r.get('error') or r.get('skipped')} | | | | | |")
            continue
        note = notes.get(r["impl"], "")
        if r.get("kind") == "one_device":
            note = "1 device (no sharding)"
        if r["impl"] == "scipy":
            note += f"; {r.get('nfev_per_engagement_step', 0):.1f} RHS calls per dt"
        pf = r.get("peak_fraction")
        L.append(f"| {r['impl']} | {r['dtype']} | {r['batch']} | {r['steps']} | "
                 f"{r['engagement_steps_per_s']:.3g} | {_fmt(r.get('compile_s'), '{:.2f}')} | "
                 f"{_fmt(r.get('peak_rss_mb'), '{:.0f}')} | {_fmt(r.get('jaxguide_over_this'), '{:.3g}')} | "
                 f"{_fmt(None if pf is None else 100 * pf, '{:.2f}')} | {note} |")
    dur = [r for r in ok if r.get("kind") == "duration"]
    if dur:
        L += ["", "Time and memory against simulated duration (jaxguide, float32, batch "
              f"{dur[0]['batch']}):", "", "| tf s | steps | run s | s per step | eng-steps/s | peak RSS MiB |",
              "|---|---|---|---|---|---|"]
        for r in dur:
            L.append(f"| {r['tf']:g} | {r['steps']} | {r['median_s']:.3f} | {r['median_s'] / r['steps']:.2e} | "
                     f"{r['engagement_steps_per_s']:.3g} | {r['peak_rss_mb']:.0f} |")
    if flop_row:
        sc = flop_row["step_cost"]
        L += ["", f"FLOPs per engagement-step: {sc['flops']:.0f} (+ {sc['transcendentals']:.0f} transcendental "
              f"sqrt), {sc['bytes accessed']:.0f} bytes accessed — XLA `cost_analysis()` of the compiled HLO of "
              "exactly one scan step (`jaxguide.sim.workload.step_cost`: one step minus the initial-state computation, "
              "divided by the batch). Peak = cores × clock × SIMD lanes × 2 (FMA) × 2 FMA ports = "
              f"{peak_gflops(info, 'float32'):.0f} GFLOP/s float32, {peak_gflops(info, 'float64'):.0f} float64 "
              "(XLA's CPU backend emits 256-bit vectors, so half of that is its practical ceiling)."]
    (out / f"{tag}.md").write_text("\n".join(L) + "\n")
    plots(rows, out, tag)


def plots(rows, out, tag):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in rows if "engagement_steps_per_s" in r and r.get("kind") == "batch"]
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    for impl in ("jaxguide", "numba", "numpy", "scipy"):
        for dtype, ls in (("float32", "-"), ("float64", "--")):
            rr = sorted((r for r in ok if r["impl"] == impl and r["dtype"] == dtype), key=lambda r: r["batch"])
            if not rr:
                continue
            lab = f"{impl} {dtype}"
            ax[0].plot([r["batch"] for r in rr], [r["engagement_steps_per_s"] for r in rr], ls, marker="o", label=lab)
            ax[1].plot([r["batch"] for r in rr], [r["peak_rss_mb"] for r in rr], ls, marker="o", label=lab)
    for a, yl in zip(ax, ("engagement-steps / s (median)", "peak RSS of the run, MiB")):
        a.set_xscale("log"), a.set_yscale("log"), a.set_xlabel("batch size"), a.set_ylabel(yl), a.grid(alpha=.3)
    ax[0].legend(fontsize=7)
    fig.suptitle("Throughput and memory against batch size (RK4, dt = 0.01 s)")
    fig.tight_layout()
    fig.savefig(out / f"{tag}_vs_batch.png", dpi=110)
    plt.close(fig)
    dur = [r for r in rows if r.get("kind") == "duration" and "median_s" in r]
    if dur:
        fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
        ax[0].plot([r["tf"] for r in dur], [r["median_s"] for r in dur], "o-")
        ax[0].set_xscale("log"), ax[0].set_yscale("log"), ax[0].set_xlabel("simulated duration tf, s")
        ax[0].set_ylabel("run time, s"), ax[0].grid(alpha=.3)
        ax[1].plot([r["tf"] for r in dur], [r["peak_rss_mb"] for r in dur], "o-")
        ax[1].set_xscale("log"), ax[1].set_xlabel("simulated duration tf, s"), ax[1].set_ylabel("peak RSS, MiB")
        ax[1].set_ylim(0, max(r["peak_rss_mb"] for r in dur) * 1.3), ax[1].grid(alpha=.3)
        fig.suptitle(f"jaxguide float32, batch {dur[0]['batch']}: time ∝ tf, memory flat")
        fig.tight_layout()
        fig.savefig(out / f"{tag}_vs_duration.png", dpi=110)
        plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
