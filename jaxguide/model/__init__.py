"""The pure JAX model: parameters, frames, the paper's kinematics and guidance law, targets, disturbances, the inertial engagement model, streaming metrics, theory, scenarios."""
