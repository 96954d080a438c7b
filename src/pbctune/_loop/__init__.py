"""Layer 2: the mechanical system, its controllers and the closed loop.

Data flow: `MechanicalSystem` (14) -> a `Controller` (`PIDPBC` (21)/(35) or
`IDAPBC` (19)) -> `ClosedLoop` in the target form (16)-(17) -> its spectra
(linearization, local rate, modes, joint rates); for an uncertain plant,
`mismatched_loop` (`_uncertain`): the true loop under the nominal design and its equilibrium.
"""

from ._closed_loop import ClosedLoop
from ._controller import Controller
from ._ida import IDAPBC, ida_pbc, matching_residuals
from ._pid import PIDPBC, pid_pbc
from ._spectra import joint_true_rates, linearization, local_rate, modal_participation
from ._system import MechanicalSystem
from ._uncertain import ParameterBox, closed_loop_equilibrium, mismatched_loop

__all__ = [
    "MechanicalSystem",
    "Controller",
    "PIDPBC",
    "pid_pbc",
    "IDAPBC",
    "ida_pbc",
    "matching_residuals",
    "ClosedLoop",
    "linearization",
    "local_rate",
    "modal_participation",
    "joint_true_rates",
    "ParameterBox",
    "mismatched_loop",
    "closed_loop_equilibrium",
]
