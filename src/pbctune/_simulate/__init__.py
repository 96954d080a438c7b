"""Layer 4: simulation of closed loops (diffrax) and decay rates measured on trajectories."""

from ._decay import empirical_rate, joint_empirical_rates
from ._field import PIDPlantField, closed_loop_field
from ._simulate import SimulationResult, simulate

__all__ = [
    "SimulationResult",
    "simulate",
    "empirical_rate",
    "joint_empirical_rates",
    "PIDPlantField",
    "closed_loop_field",
]
