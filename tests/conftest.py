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


#: Tests of more than ~20 s on 2 cores that repeat what a faster test checks on a smaller
#: case (several device counts, a cluster, a kill-and-resume, a long search): marked slow,
#: so the default run (``-m "not slow"``, the README's and CI's) stays under 12 minutes.
#: Run them with ``pytest -m slow``.  Measured: ``pytest --durations=60``.
SLOW = {
    "test_sweep.py::test_resume_after_kill_equals_uninterrupted",
    "test_sweep.py::test_two_devices_bitwise_equal_one_device",
    "test_map.py::test_holm_over_cells_controls_the_map_wide_error_and_per_cell_verdicts_do_not",
    "test_map_dask.py::test_map_on_dask_equals_local_bitwise_and_resumes",
    "test_map_dask.py::test_sensitivity_on_dask_equals_local",
    "test_dask.py::test_cluster_sweep_equals_local_run_bitwise",
    "test_falsify.py::test_searches_and_rerun",
    "test_falsify.py::test_gain_sensitivities_match_fd",
    "test_falsify.py::test_tune_gains_improves_soft_margin",
    "test_falsify.py::test_tune_gains_effort_penalty",
    "test_falsify.py::test_forward_sensitivities_without_differences_equal_with",
    "test_speed_paths.py::test_four_host_devices_on_two_cores_bitwise",
    "test_speed_paths.py::test_gpu_script_cpu_dry_run",
    "test_speed_paths.py::test_cli_compile_cache_written_and_opt_out",
    "test_cli.py::test_reproduce_both_laws",
}


def pytest_collection_modifyitems(config, items):
    for item in items:
        name = item.nodeid.split("/")[-1].split("[")[0]
        if name in SLOW:
            item.add_marker(pytest.mark.slow)
