"""Requirements as Signal Temporal Logic formulas: :mod:`.formula` parses and checks them
(no JAX), :mod:`.stream` evaluates their robustness inside the simulator's scan."""
