"""jaxguide: a JAX Monte Carlo robustness analyzer for 3D flexible target-enclosing guidance."""

import os as _os
import platform as _platform

__version__ = "0.1.0"

# Reproducible CPU numerics: cap XLA's CPU code generation at AVX (no FMA).
# With FMA available (AVX2/AVX-512), LLVM contracts a*b+c differently in the
# vectorized loop body, its scalar remainder and the batch-1 program, so the
# same engagement differed by a few ULPs between chunk sizes, between a sweep
# and its single-engagement rerun, and with/without a recorded trajectory
# (then grew through the chattering sliding mode).  Without FMA every
# operation rounds once, the same way in every code path: sweep results are
# bitwise independent of batching (tests/test_sweep.py), at equal speed on
# the 2-core development machine.  Must run before JAX creates its CPU
# backend; opt out with JAXGUIDE_NATIVE_ISA=1, or set --xla_cpu_max_isa
# yourself in XLA_FLAGS.  No effect on GPU/TPU computations.
if (_os.environ.get("JAXGUIDE_NATIVE_ISA", "") in ("", "0")
        and _platform.machine().lower() in ("x86_64", "amd64")
        and "xla_cpu_max_isa" not in _os.environ.get("XLA_FLAGS", "")):
    _os.environ["XLA_FLAGS"] = (_os.environ.get("XLA_FLAGS", "") + " --xla_cpu_max_isa=AVX").strip()
