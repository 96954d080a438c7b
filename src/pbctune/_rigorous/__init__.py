"""Rigorous arithmetic over boxes: interval and ball backends, a jaxpr interpreter, PSD tests.

No domain knowledge: this subpackage imports nothing from pbctune but
`pbctune._errors`. The prover of certificates (`pbctune._certify._proof`)
builds on it.

* `Interval`, `IntervalBackend`: vectorized numpy intervals, outward rounding (fast path);
  `SoundIntervalBackend`: the same with proven elementary functions (the evaluations that decide a proof);
* `ArbBackend` (python-flint arb balls), `MpmathIVBackend` (mpmath ``iv``): rigorous
  re-confirmation and cross-checks;
* `evaluate`: a closed jaxpr over enclosures; `UnsupportedPrimitiveError`; `_lapack` adds the rules of
  ``cholesky`` and ``triangular_solve``, `_control` those of ``cond`` and ``platform_index`` (``jnp.diagonal``)
  (registered on import of this package);
* `psd_interval`, `psd_arb`, `eig_lower_arb`: positive semidefiniteness of symmetric interval matrices.
"""

from ._arb import ArbBackend, MpmathIVBackend, arb_bounds, arb_precision, to_arb
from ._control import __all__ as _control_rules  # noqa: F401  (registers cond and platform_index)
from ._interval import LIBM_ULPS, Interval, IntervalBackend, decimal_enclosure
from ._interval_sound import SoundIntervalBackend
from ._jaxpr import UnsupportedPrimitiveError, evaluate, make_closed_jaxpr, register, supported_primitives
from ._lapack import _cholesky as _cholesky_rule  # noqa: F401  (registers cholesky and triangular_solve)
from ._psd import eig_lower_arb, eig_lower_interval, psd_arb, psd_interval

__all__ = [
    "Interval",
    "IntervalBackend",
    "SoundIntervalBackend",
    "decimal_enclosure",
    "LIBM_ULPS",
    "ArbBackend",
    "MpmathIVBackend",
    "arb_bounds",
    "arb_precision",
    "to_arb",
    "evaluate",
    "make_closed_jaxpr",
    "register",
    "supported_primitives",
    "UnsupportedPrimitiveError",
    "psd_interval",
    "psd_arb",
    "eig_lower_arb",
    "eig_lower_interval",
]
