"""jaxguide: a JAX Monte Carlo robustness analyzer for 3D flexible target-enclosing guidance."""

__version__ = "0.1.0"
