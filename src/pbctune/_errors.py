"""Exceptions raised by pbctune. Each message names the problem and the remedy."""

from __future__ import annotations

__all__ = [
    "PbcError",
    "InputError",
    "OptionError",
    "SamplePlanError",
    "ModelError",
    "GainError",
    "EquilibriumError",
    "CertificateError",
    "MatchingError",
    "OutputError",
    "NonFiniteError",
]


class PbcError(ValueError):
    """Base class of pbctune's input and certification errors."""


class InputError(PbcError, TypeError):
    """An argument has the wrong type, shape or value (also a `TypeError`, for code that expects one)."""


class OptionError(InputError):
    """A named option (a string choice such as ``phi``, ``structure``, ``solver``) is not one of its choices."""


class SamplePlanError(InputError):
    """A sample plan too thin for the region's dimension (too few interior, face or verification samples)."""


class ModelError(PbcError):
    """A mechanical model is ill-posed (shapes, M(q) not SPD, NaN, G rank)."""


class GainError(PbcError):
    """Controller gains are invalid (shapes, definiteness, condition (23))."""


class EquilibriumError(PbcError):
    """The desired configuration is not an assignable equilibrium."""


class MatchingError(PbcError):
    """The matching PDEs (18) of IDA-PBC do not vanish."""


class CertificateError(PbcError):
    """No exponential-stability certificate could be established on the region."""


class OutputError(PbcError):
    """An output location cannot be used: not a folder, not writable, or holding a run that would be replaced."""


class NonFiniteError(CertificateError):
    """A model quantity (M, U, their derivatives, S, Sdot) is NaN or infinite at a checked state."""
