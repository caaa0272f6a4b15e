#!/usr/bin/env bash
# Throughput benchmark on a machine with one NVIDIA GPU, in under 5 minutes.
#
#   bash benchmarks/gpu.sh            # from the repository root
#
# Installs jax[cuda12] into the active Python (or a fresh .venv-gpu if none is
# active), then measures jaxguide's batch simulator (float32 and float64,
# batch 1 ... 1,000,000, RK4, dt = 0.01 s, the bounded-random-maneuver
# workload) and the NumPy peer on small batches (on the host CPU, for the
# ratio).  Writes benchmarks/results/throughput_gpu.{md,csv,png}.
#
# Dry run on a CPU (tests/test_speed_paths.py runs it, so the script cannot rot):
#   JAXGUIDE_GPU_DRY_RUN=1 PYTHON=.venv/bin/python JAXGUIDE_BENCH_OUT=/tmp/x bash benchmarks/gpu.sh
# installs nothing, needs no GPU, and runs the same driver at tiny sizes.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT="${JAXGUIDE_BENCH_OUT:-benchmarks/results}"
if [ "${JAXGUIDE_GPU_DRY_RUN:-0}" = 1 ]; then
  PY="${PYTHON:-python3}"
  BATCHES=32 MAX_BATCH=32 MAX_STEPS=20 DTYPES=float32 DURATIONS=0.2 NUMPY_MAX=32 LIMIT=400 REPEATS=1  # LIMIT: a loaded shared machine
else
  if [ -z "${VIRTUAL_ENV:-}" ]; then
    python3 -m venv .venv-gpu && . .venv-gpu/bin/activate
  fi
  PY=python
  "$PY" -m pip install -q -e . "jax[cuda12]"
  "$PY" - <<'PY'
import jax
d = jax.devices()
print("devices:", d)
assert d[0].platform == "gpu", "no GPU visible to JAX"
PY
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv || true
  BATCHES=1,100,10000,100000,1000000 MAX_BATCH=1000000 MAX_STEPS=2000 DTYPES=float32,float64
  DURATIONS=1,5,20 NUMPY_MAX=1000 LIMIT=290 REPEATS=3
fi
# Each measurement is its own subprocess (peak memory per run); steps capped so
# the batch-1 run (latency-bound on a GPU) stays short; the whole run is bounded.
timeout "$LIMIT" "$PY" -m benchmarks.throughput \
  --batches "$BATCHES" --max-batch "$MAX_BATCH" --max-steps "$MAX_STEPS" \
  --dtypes "$DTYPES" --peers numpy --numpy-max-batch "$NUMPY_MAX" --quick \
  --durations "$DURATIONS" --tag throughput_gpu --out "$OUT" --repeats "$REPEATS"
cat "$OUT/throughput_gpu.md"
