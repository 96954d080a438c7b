"""Built-in models and model builders.

Classic fully actuated arms (`pera`, `pendulum`, `pelican`), underactuated
benchmarks with their IDA-PBC designs (`inertia_wheel_pendulum`,
`ball_and_beam`), and real robots from URDF (`from_urdf`, `robot`; `urdf_builder` for
uncertain payloads and link inertials).
"""

from ._classic import PERA_INERTIA_ASSUMPTION, pelican, pendulum, pera
from ._robots import pinocchio_model, robot, robot_urdf_path
from ._underactuated import (
    ball_and_beam,
    ball_and_beam_ida_pbc,
    inertia_wheel_pendulum,
    iwp_ida_pbc,
)
from ._urdf import from_urdf
from ._urdf_builder import UrdfBuilder, urdf_builder

__all__ = [
    "pera",
    "pendulum",
    "pelican",
    "PERA_INERTIA_ASSUMPTION",
    "inertia_wheel_pendulum",
    "iwp_ida_pbc",
    "ball_and_beam",
    "ball_and_beam_ida_pbc",
    "from_urdf",
    "urdf_builder",
    "UrdfBuilder",
    "robot",
    "robot_urdf_path",
    "pinocchio_model",
]
