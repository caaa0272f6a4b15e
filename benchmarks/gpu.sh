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
set -euo pipefail
cd "$(dirname "$0")/.."
if [ -z "${VIRTUAL_ENV:-}" ]; then
  python3 -m venv .venv-gpu && . .venv-gpu/bin/activate
fi
pip install -q -e . "jax[cuda12]"
python - <<'PY'
import jax
d = jax.devices()
print("devices:", d)
assert d[0].platform == "gpu", "no GPU visible to JAX"
PY
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv || true
# Each measurement is its own subprocess (peak memory per run); steps capped so
# the batch-1 run (latency-bound on a GPU) stays short; the whole run is bounded.
timeout 290 python -m benchmarks.throughput \
  --batches 1,100,10000,100000,1000000 --max-batch 1000000 --max-steps 2000 \
  --dtypes float32,float64 --peers numpy --numpy-max-batch 1000 --quick \
  --durations 1,5,20 --tag throughput_gpu
cat benchmarks/results/throughput_gpu.md
