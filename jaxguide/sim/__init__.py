"""Simulation: counter-based draws, the step kit, higher-fidelity plants, simulators, trajectories, input validation, the benchmark workload."""
