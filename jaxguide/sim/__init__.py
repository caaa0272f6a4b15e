"""Simulation: counter-based draws, the step kit, higher-fidelity plants, sensors, the P-SITL-like case, simulators, trajectories, input validation, the benchmark workload."""
