"""Peer implementations of jaxguide's step, for the throughput benchmark.

Every peer integrates the same model with the same formulation as
:mod:`jaxguide.sim.simulate`: inertial state (p_P, v_P, p_T, v_T), frames built
from vectors, guidance evaluated at the start of each step and held (zero-order
hold) through the RK4 stages, held actuations re-projected normal to the
velocity at each stage, the target maneuver and random disturbance drawn by the
same counter-based hash of (key, stream, segment) (:mod:`.common`), and the
same streaming metrics.  The exception is the SciPy peer (adaptive RK45, the
law evaluated continuously at every right-hand-side call), see its docstring.
"""
