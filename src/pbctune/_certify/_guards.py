"""Guards of `certify`: its arguments, and finite values of every quantity at every checked state.

A NaN or inf in ``M``, ``U``, their derivatives, ``S`` or ``Sdot`` at a sampled state would be
skipped by the minima and maxima behind the rates and leave a plausible certificate: instead
the certificate stops, naming the state. The checks are array reductions over the whole batch.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from .._errors import InputError, NonFiniteError
from .._util._checks import check_flag
from .._util._parse import parse_count, parse_seed

__all__ = ["check_certify_arguments", "check_finite_terms", "check_region_limits", "finite_rows"]

#: What each key of `region_terms` is made of (for the message naming the failing quantity).
_MEANING = {
    "H": "S (from U, M and Phi)",
    "C": "S (its eps-dependent part)",
    "Hdot": "Sdot (from grad U, M and their derivatives)",
    "Cdot": "Sdot (its eps-dependent part)",
    "r2": "the norm of the state in canonical coordinates",
    "lamU": "the Hessian of U_d",
    "lamD": "the damping D_d",
    "normA": "A(q) (from M and its derivatives)",
    "normPhi": "Phi(q)",
    "c2": "M^-1 M_d",
    "P0": "Upsilon (9)-(10)",
    "P1": "Upsilon (9)-(10)",
    "C_opt": "S of the optimized structure",
    "Cdot_opt": "Sdot of the optimized structure",
}


def check_certify_arguments(n_samples, n_boundary, n_verify, n_traj, seed, optimize, empirical, bisection_tol):
    """Sample counts, seed and tolerance of `certify`: whole numbers >= 1 (>= 0 where not used), finite tolerance.

    Returns
    -------
    tuple of int
        ``(n_samples, n_boundary, n_verify, n_traj, seed)`` as Python ints (``64.0`` or ``"64"``
        given by a caller would otherwise reach numpy's slicing and random generators).
    """
    optimize, empirical = check_flag(optimize, "optimize"), check_flag(empirical, "empirical")
    counts = (
        parse_count(n_samples, "n_samples", minimum=1),
        parse_count(n_boundary, "n_boundary", minimum=1),
        parse_count(n_verify, "n_verify", minimum=1 if optimize else 0),
        parse_count(n_traj, "n_traj", minimum=1 if empirical else 0),
        parse_seed(seed, "seed"),
    )
    tol = bisection_tol
    if isinstance(tol, bool) or not isinstance(tol, (int, float, np.floating)) or not (0 < float(tol) < 1):
        raise InputError(f"bisection_tol must be a number in (0, 1), e.g. 1e-3; got {bisection_tol!r}.")
    return counts


def finite_rows(d: Mapping[str, object], count: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """``(ok, bad_keys)``: per row whether every array of ``d`` is finite; the keys that are not, per row.

    Arrays whose first axis is not ``count`` long are skipped.
    """
    ok = np.ones(count, dtype=bool)
    per_key = {}
    for key, v in d.items():
        a = np.asarray(v)
        if a.ndim == 0 or a.shape[0] != count or not np.issubdtype(a.dtype, np.number):
            continue
        fin = np.isfinite(a.reshape(count, -1)).all(axis=1)
        if not fin.all():
            per_key[key] = fin
            ok &= fin
    return ok, per_key


def check_finite_terms(d: Mapping[str, object], states: np.ndarray, n: int, what: str = "design samples") -> None:
    """Raise `NonFiniteError` when a quantity of ``d`` (from `region_terms`) is not finite at a state.

    Parameters
    ----------
    d : dict of arrays (k, ...)
        The pointwise terms at ``k`` states.
    states : ndarray (k, 2n)
        The same states in the closed loop's coordinates ``(q, p)`` (named in the message).
    n : int
    what : str
        Which sample set (named in the message).
    """
    states = np.asarray(states)
    k = len(states)
    ok, per_key = finite_rows(d, k)
    fin_states = np.isfinite(states.reshape(k, -1)).all(axis=1) if k else np.ones(0, bool)
    if ok.all() and fin_states.all():
        return
    if not fin_states.all():
        i = int(np.argmin(fin_states))
        raise NonFiniteError(
            f"the certificate stops: a {what} state is NaN or inf ({np.asarray(states[i]).tolist()}): the change "
            "of coordinates (36) or M(q) is not finite there. Check the model's M(q) in the region."
        )
    bad = np.nonzero(~ok)[0]
    i = int(bad[0])
    keys = [key for key, fin in per_key.items() if not fin[i]]
    what_q = sorted({_MEANING.get(key, key) for key in keys})
    x = np.asarray(states[i], dtype=float)
    raise NonFiniteError(
        f"the certificate stops: the model gives NaN or inf at {len(bad)} of {k} {what} (first at q = "
        f"{np.round(x[:n], 6).tolist()}, p = {np.round(x[n:], 6).tolist()}), in {', '.join(what_q)}. No rate "
        "holds where the model is undefined: fix M(q) / U(q) there (e.g. a division by zero, sqrt or log of a "
        "negative number), or shrink the region to exclude that state."
    )


def check_region_limits(closed_loop, region) -> None:
    """Before any computation: the region's shape (`Box.half_widths`) and the joint limits.

    Refuses ``q*`` outside the joint limits (`EquilibriumError`) and warns (`UserWarning`) where the
    region (the default one if ``region`` is None) crosses them. Regions of other types are left to
    `certify`'s own check.
    """
    import warnings

    from ._region import Ball, Box, check_joint_limits, default_region

    if region is None:
        region = default_region(closed_loop)
    if isinstance(region, (Box, Ball)):
        region.describe(closed_loop.n)  # wrong length for the model: InputError naming the radius
    for msg in check_joint_limits(closed_loop, region if isinstance(region, Box) else None):
        warnings.warn(msg, UserWarning, stacklevel=3)
