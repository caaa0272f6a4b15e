"""jaxguide: a JAX Monte Carlo robustness analyzer for 3D flexible target-enclosing guidance.

Importing jaxguide changes no process-wide setting (no environment variable, no
JAX option): XLA compiles for the native instruction set.  Results stay bitwise
independent of batching because every batch is padded to a multiple of
:data:`jaxguide.sim.simulate.LANES` rows per device (README, "Reproducibility").
The ``jaxguide`` command enables JAX's persistent compilation cache
(:mod:`jaxguide.cli`); the library does not.
"""

__version__ = "0.1.0"
