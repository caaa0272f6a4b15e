"""Shared fixtures of the core test suite.

Precision: JAX defaults to float32, and :mod:`jaxguide.model.params` fixes each
leaf's dtype when it is *constructed* (``jnp.result_type(float)``), so a test
that wants float64 must build its params inside the x64 context.  The
``x64`` fixture enters ``jax.enable_x64(True)`` for the whole test.

Dtype promotion: ``jax.numpy_dtype_promotion('strict')`` is *not* enabled
globally.  The pure modules (frames, kinematics, guidance, engagement) run
clean under it and their tests use the ``strict_x64`` fixture, but
``integrate.simulate`` does not: it multiplies an int32 step counter by the
Python float ``dt`` (``t = k * dt`` and the trajectory's ``t_end``), which
strict promotion rejects (TypePromotionError: int32 and float have no
implicit promotion path).  Under the default ("standard") promotion that
product is the default float dtype, which is what is intended.
"""

from __future__ import annotations

import os

# The CLI's persistent compilation cache stays out of the user's ~/.cache during tests
# (tests/test_speed_paths.py turns it on in a temporary directory).
os.environ.setdefault("JAXGUIDE_COMPILE_CACHE", "0")

import jax  # noqa: E402
import numpy as np
import pytest


@pytest.fixture
def x64():
    """Run the test in float64 (build params *inside* the test)."""
    with jax.enable_x64(True):
        yield


@pytest.fixture
def strict_x64():
    """float64 and strict dtype promotion (for the pure, non-scan modules)."""
    with jax.enable_x64(True), jax.numpy_dtype_promotion("strict"):
        yield


@pytest.fixture
def rng():
    """A seeded NumPy generator (each test gets the same stream)."""
    return np.random.default_rng(20240607)
