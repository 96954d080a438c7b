"""Validation of string options in one place: every choice-valued argument goes through `check_choice`."""

from __future__ import annotations

from typing import Iterable

from .._errors import OptionError

__all__ = [
    "check_choice",
    "PHI_CHOICES",
    "STRUCTURE_CHOICES",
    "COORDINATE_CHOICES",
    "VARIANT_CHOICES",
    "FIELD_CHOICES",
    "SOLVER_CHOICES",
    "FAMILY_KINDS",
]

#: ``Phi`` of the Lyapunov function (2): ``A^T`` (Theorem 1) or ``A^-1`` (Remark 1); or a matrix / callable.
PHI_CHOICES = ("AT", "Ainv")
#: Structure of the optimized ``eps Phi``: a free constant matrix, or ``A^T K`` with ``K`` constant.
STRUCTURE_CHOICES = ("constant", "ATK")
#: Coordinates of states and regions: the closed loop's own ``(q, p)`` or those of the form (1).
COORDINATE_CHOICES = ("original", "canonical")
#: The change of coordinates (36)-(37): as corrected (ERRATA E3-E5) or as printed.
VARIANT_CHOICES = ("corrected", "printed")
#: The vector field simulated: the plant (14) under the law, or the target form (16).
FIELD_CHOICES = ("plant", "target")
#: `simulate`'s solvers by name (pbctune's Rodas4 and Rodas5, and diffrax's classes), for the CLI's choices.
SOLVER_CHOICES = ("dopri5", "dopri8", "kvaerno3", "kvaerno4", "kvaerno5", "rodas4", "rodas5", "tsit5")
#: Parametrizations of a `LyapunovFamily`.
FAMILY_KINDS = ("phi", "constant", "ATK")


def _quoted(choices: Iterable[str]) -> str:
    c = [repr(x) for x in choices]
    return " or ".join(c) if len(c) <= 2 else ", ".join(c[:-1]) + " or " + c[-1]


def check_choice(value: object, choices: Iterable[str], name: str, *, hint: str = "") -> str:
    """Return ``value`` if it is one of ``choices``; otherwise raise `OptionError` naming them.

    Parameters
    ----------
    value : object
        The option as given.
    choices : iterable of str
        The accepted values.
    name : str
        The option's name, as the user wrote it (``"phi"``, ``"--solver"``).
    hint : str, optional
        Appended to the message (e.g. what else the option accepts).
    """
    choices = tuple(choices)
    if isinstance(value, str) and value in choices:
        return value
    msg = f"{name} must be {_quoted(choices)}; got {value!r}."
    raise OptionError(msg + (f" {hint}" if hint else ""))
