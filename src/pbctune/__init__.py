"""pbctune: exponential-stability certificates and tuning for passivity-based control.

The subpackages follow the data flow, each importing only from those before it:

``_util`` (helpers) -> ``_loop`` (`MechanicalSystem` (14), `pid_pbc` (21)/(35),
`ida_pbc` (19), `ClosedLoop` (16)-(17), spectra) -> ``models`` -> ``_simulate``
-> ``_certify`` (`canonical_form` (1), `Lyapunov` (2), `certify`) -> ``_tune``
(Section 4) and ``_interop`` -> ``_paper`` (Section 5, `reproduce`) -> ``cli``.
"""

from . import (
    _config,  # noqa: F401  (enables float64 before anything else)
    models,
)
from ._certify import (
    Ball,
    Box,
    CanonicalForm,
    Certificate,
    Lyapunov,
    LyapunovFamily,
    ParameterPoint,
    RateCertificate,
    RobustCertificate,
    SampleSet,
    canonical_form,
    certify,
    default_region,
    pointwise_rates,
    robust_certify,
)
from ._errors import (
    CertificateError,
    EquilibriumError,
    GainError,
    InputError,
    MatchingError,
    ModelError,
    NonFiniteError,
    OptionError,
    OutputError,
    PbcError,
    SamplePlanError,
)
from ._interop import to_control
from ._loop import (
    IDAPBC,
    PIDPBC,
    ClosedLoop,
    MechanicalSystem,
    ParameterBox,
    ida_pbc,
    joint_true_rates,
    linearization,
    local_rate,
    matching_residuals,
    mismatched_loop,
    modal_participation,
    pid_pbc,
)
from ._paper import GainSetResult, ReproduceResult, check_claims, reproduce
from ._simulate import SimulationResult, empirical_rate, joint_empirical_rates, simulate
from ._sweep import sweep
from ._tune import (
    GainSpace,
    RateMap,
    RobustSynthesis,
    Sensitivities,
    Synthesis,
    default_gains,
    default_pose,
    gain_space,
    rate_map,
    robust_synthesize,
    sensitivities,
    synthesize,
)
from ._version import __version__ as __version__

__all__ = [
    "MechanicalSystem",
    "ClosedLoop",
    "PIDPBC",
    "pid_pbc",
    "IDAPBC",
    "ida_pbc",
    "matching_residuals",
    "CanonicalForm",
    "canonical_form",
    "Lyapunov",
    "LyapunovFamily",
    "Box",
    "Ball",
    "SampleSet",
    "default_region",
    "SimulationResult",
    "simulate",
    "Certificate",
    "RateCertificate",
    "certify",
    "robust_certify",
    "RobustCertificate",
    "ParameterPoint",
    "ParameterBox",
    "mismatched_loop",
    "pointwise_rates",
    "to_control",
    "local_rate",
    "linearization",
    "empirical_rate",
    "reproduce",
    "ReproduceResult",
    "GainSetResult",
    "check_claims",
    "joint_true_rates",
    "joint_empirical_rates",
    "modal_participation",
    "gain_space",
    "default_gains",
    "default_pose",
    "GainSpace",
    "rate_map",
    "RateMap",
    "sensitivities",
    "Sensitivities",
    "synthesize",
    "Synthesis",
    "robust_synthesize",
    "RobustSynthesis",
    "PbcError",
    "InputError",
    "OptionError",
    "OutputError",
    "NonFiniteError",
    "SamplePlanError",
    "ModelError",
    "GainError",
    "EquilibriumError",
    "MatchingError",
    "CertificateError",
    "models",
    "sweep",
]
