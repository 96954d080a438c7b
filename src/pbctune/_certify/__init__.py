"""Layer 5: exponential-stability certificates (Theorem 1, Proposition 3).

Data flow: closed loop -> canonical form (1) (`_canonical`) -> Lyapunov family
S = H + eps p^T Phi grad U (2), (8)-(10) (`_lyapunov`) -> region and samples
(`_region`, `_sampling`) -> pointwise kernels (`_pointwise`) -> scalar rates
(`_rates`), LP-optimized rate (`_optimize`), empirical check (`_empirical`) ->
`certify` (`_certify`) -> `Certificate` (`_result`); over a parameter box,
`robust_certify` (`_robust`) -> `RobustCertificate` (`_robust_result`).
"""

from ._canonical import CanonicalForm, canonical_form
from ._certify import certify
from ._lyapunov import Lyapunov, LyapunovFamily
from ._pointwise import pointwise_rates
from ._region import Ball, Box, default_region
from ._result import Certificate, RateCertificate
from ._robust import robust_certify
from ._robust_result import ParameterPoint, RobustCertificate
from ._sampling import SampleSet

__all__ = [
    "CanonicalForm",
    "canonical_form",
    "Lyapunov",
    "LyapunovFamily",
    "Box",
    "Ball",
    "default_region",
    "SampleSet",
    "pointwise_rates",
    "certify",
    "Certificate",
    "RateCertificate",
    "robust_certify",
    "RobustCertificate",
    "ParameterPoint",
]
