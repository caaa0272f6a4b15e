"""Size limits of the analysis commands (map, certify, sensitivity, report), free of JAX.

A size is the number of engagements a setting makes a command hold at once, checked with
:func:`jaxguide.sim.errors.check_engagements` (the limit and memory estimate of a sweep's
study; a bootstrap's arrays against the same available memory), so the command line
refuses an input that would exhaust memory, or run for hours before failing, in
milliseconds and before JAX is imported; the library functions call the same checks.
"""

from __future__ import annotations

from jaxguide.sim.errors import InputError, check_engagements, check_memory

#: looks an undecided map cell gets before it is split (below the final depth)
SPLIT_AFTER_LOOKS = 2
#: smallest target failure probability: the zero-failure rule needs ln(1/α)/P engagements,
#: over 10^12 below it (no study that fits in memory comes near)
MIN_TARGET_P = 1e-12


def check_target_p(field: str, p: float) -> float:
    """A target failure probability in [MIN_TARGET_P, 1)."""
    if not MIN_TARGET_P <= p < 1.0:     # NaN too
        raise InputError(f"{field}: {p:g} is out of range; allowed: {MIN_TARGET_P:g} <= "
                         f"{field.lstrip('-')} < 1 (a smaller one needs more than 10^12 "
                         "engagements to certify)")
    return float(p)


def map_engagements(coarse: int, depth: int, per_look: int, looks: int,
                    dense: bool) -> tuple[int, int]:
    """``(first round, most in all)``: the engagements of a map's first round and an upper
    bound of all its engagements (every cell of every level looked at as often as it can
    be: :data:`SPLIT_AFTER_LOOKS` looks below the final depth, ``looks`` at it)."""
    final = (coarse * 2**depth) ** 2
    if dense:
        return final * looks * per_look, final * looks * per_look
    coarser = sum((coarse * 2**d) ** 2 for d in range(depth))
    most = (coarser * min(SPLIT_AFTER_LOOKS, looks) + final * looks) * per_look
    return coarse**2 * per_look, most


def check_map_sizes(coarse: int, depth: int, per_look: int, looks: int, dense: bool,
                    confidence: float, budget: int | None, chunk: int | None) -> None:
    """Every size of a map, each refused naming its option (``--per-look`` …)."""
    check_engagements("--per-look", per_look, "one look of a cell")
    check_engagements("--looks", looks * per_look, f"a cell's {looks} looks x {per_look}")
    if not 1.0 - 2.0 * (1.0 - confidence) / looks < 1.0:
        raise InputError(f"--looks: {looks} looks at confidence {confidence:g} leave each look a "
                         "level that rounds to 1; allowed: fewer looks or a lower --confidence")
    first, most = map_engagements(coarse, depth, per_look, looks, dense)
    side = coarse * 2**depth if dense else coarse
    check_engagements("--coarse", first, f"the first round's {side} x {side} cells x "
                      f"{per_look * (looks if dense else 1)}")
    if budget is not None:
        check_engagements("--budget", min(budget, most), "the budget")
    else:
        check_engagements("--depth", most, f"the most a map of depth {depth} can run",
                          "; or give --budget N")
    if chunk is not None:     # a map pads every chunk to this size
        check_engagements("--chunk", chunk, "a chunk")


#: bytes a bootstrap replicate holds per output row: the resampled index and values (8 bytes
#: each) and the products of the estimators, about twice over
BOOTSTRAP_BYTES_PER_ROW = 16


def check_bootstrap(field: str, n_boot: int, rows: int) -> int:
    """``n_boot`` bootstrap replicates of a cell's ``rows`` outputs, all held at once (the
    command line bounds ``n_boot`` by MAX_ENGAGEMENTS before it knows ``rows``)."""
    check_memory(field, n_boot * rows * BOOTSTRAP_BYTES_PER_ROW,
                 f"{n_boot} replicates of {rows} outputs", "fewer replicates")
    return int(n_boot)
