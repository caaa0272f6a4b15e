"""Fixed-shape batches: one compiled program serves every batch of a run.

A batch of rows ``[lo, hi)`` is padded to ``size`` by repeating its last row;
the padded results are computed and discarded.  Sweep chunks, report
re-simulations and falsification evaluations all pad this way.
"""

from __future__ import annotations

import numpy as np


def padded_indices(lo: int, hi: int, size: int) -> np.ndarray:
    """Row indices ``lo … hi−1`` followed by ``hi−1`` repeated up to length ``size``."""
    if not 0 <= lo < hi or hi - lo > size:
        raise ValueError(f"padded_indices: need 0 <= lo < hi and hi - lo <= size, got {lo}, {hi}, {size}")
    idx = np.arange(lo, hi)
    return np.concatenate([idx, np.full(size - len(idx), hi - 1, dtype=idx.dtype)])


def batches(n: int, size: int):
    """``(lo, hi, padded index array)`` for consecutive batches covering rows ``0 … n−1``."""
    for lo in range(0, n, size):
        hi = min(lo + size, n)
        yield lo, hi, padded_indices(lo, hi, size)
