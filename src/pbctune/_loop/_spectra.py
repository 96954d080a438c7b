"""Spectra of the closed loop: linearization, local rate, modes, joint rates and slow-mode derivatives."""

from __future__ import annotations

import numpy as np

from .._errors import InputError, ModelError, PbcError
from .._util._program_cache import cached_jit

__all__ = ["modal_participation", "joint_true_rates", "linearization", "local_rate"]


def _modes(A):
    """Eigenvalues, right eigenvectors and the dominant coordinate of each mode (its joint)."""
    lam, V = np.linalg.eig(A)
    n = A.shape[-1] // 2
    joint = np.argmax(np.abs(V[..., :n, :]), axis=-2)
    return lam, V, joint


def _joint_rates(lam, joint, n):
    """Per joint: the rate of its slowest mode (``-Re lambda``) and whether that mode is real (overdamped)."""
    k = lam.shape[0]
    rates = np.full((k, n), np.nan)
    real = np.zeros((k, n), dtype=bool)
    for i in range(n):
        mask = joint == i
        re = np.where(mask, -np.real(lam), np.inf)
        j = np.argmin(re, axis=1)
        has = mask.any(axis=1)
        rates[has, i] = re[has, j[has]]
        im = np.abs(np.imag(lam[np.arange(k), j]))
        real[:, i] = has & (im <= 1e-9 * np.maximum(1.0, np.abs(lam[np.arange(k), j])))
    return rates, real


def _slow_mode_derivative(A, dA, *, rtol=1e-6, kappa_max=1e4):
    """Derivative of the true local rate ``-max Re lambda(A)`` along each parameter.

    ``d lambda_k = w_k^H dA v_k`` with ``w_k^H`` the rows of ``V^-1`` (left
    eigenvectors scaled so that ``w_k^H v_k = 1``). Eigenvalues whose real part
    ties with the largest one (within ``rtol``) all count: a multiple eigenvalue
    (semisimple) contributes the eigenvalues of the reduced matrix
    ``W_c^H dA V_c`` over its cluster; the rate's one-sided derivatives are then
    the extreme real parts over the tie.

    Returns
    -------
    dict
        ``status`` ("simple real", "complex pair", "tied" (distinct modes share the slowest real part: a
        kink), "repeated" (a multiple eigenvalue), "near-defective"), ``d`` (p,) the derivative (NaN where
        the one-sided ones differ), ``d_right``, ``d_left``, ``eigenvalue``, ``kappa`` (condition number of
        the slow eigenvalues), ``gap`` (relative distance to the next mode), ``multiplicity`` (modes in the
        tie, a conjugate pair counted once).
    """
    lam, V = np.linalg.eig(A)
    re = np.real(lam)
    top = re.max()
    tol = rtol * max(abs(top), 1.0)
    grp = np.nonzero(re >= top - tol)[0]
    W = np.linalg.inv(V)
    kappa = float(np.max(np.linalg.norm(W[grp], axis=1)))
    others = re[re < top - tol]
    gap = float((top - others.max()) / max(abs(top), 1e-300)) if len(others) else float("inf")
    # clusters of (numerically) equal eigenvalues inside the tie
    clusters = []
    for k in grp:
        for c in clusters:
            if abs(lam[k] - lam[c[0]]) <= tol * 10:
                c.append(k)
                break
        else:
            clusters.append([k])
    modes = [c for c in clusters if np.imag(lam[c[0]]) >= -tol]  # a conjugate pair counts once
    p = dA.shape[-1]
    out = {
        "eigenvalue": complex(lam[grp[np.argmax(np.imag(lam[grp]))]]),
        "kappa": kappa,
        "gap": gap,
        "multiplicity": len(modes),
    }
    if kappa > kappa_max:
        out.update(status="near-defective", d=np.full(p, np.nan), d_right=np.full(p, np.nan), d_left=np.full(p, np.nan))
        return out
    per = []  # per parameter: the first-order changes of the real parts of all tied eigenvalues
    for c in clusters:
        if len(c) == 1:
            k = c[0]
            per.append(np.einsum("i,ijp,j->p", W[k], dA, V[:, k]).real[None, :])
        else:
            Wc, Vc = W[c], V[:, c]
            per.append(np.stack([np.linalg.eigvals(Wc @ dA[:, :, j] @ Vc).real for j in range(p)], axis=1))
    dre = np.vstack(per)  # (eigenvalues in the tie, p)
    d_r, d_l = -dre.max(axis=0), -dre.min(axis=0)
    d = np.where(np.isclose(d_r, d_l, rtol=1e-6, atol=1e-12), d_r, np.nan)
    if len(modes) == 1 and len(modes[0]) == 1:
        status = "simple real" if abs(np.imag(lam[modes[0][0]])) <= tol else "complex pair"
    elif any(len(c) > 1 for c in modes):
        status = "repeated"
    else:
        status = "tied"
    out.update(status=status, d=d, d_right=d_r, d_left=d_l)
    return out


def modal_participation(closed_loop):
    """Eigenvalues of the linearization and the participation of each mode in each joint position.

    Parameters
    ----------
    closed_loop : ClosedLoop

    Returns
    -------
    eigenvalues : ndarray (2n,), complex
        Sorted from the slowest (largest real part) to the fastest.
    participation : ndarray (n, 2n)
        ``a_ik = |V_ik| ||w_k|| / sum_l |V_il| ||w_l||`` with ``V`` the right
        eigenvectors and ``w_k`` the left ones (rows of ``V^-1``); each row sums to 1.
        See the module docstring.
    """

    J = linearization(closed_loop)
    lam, V = np.linalg.eig(J)
    W = np.linalg.inv(V)
    order = np.lexsort((np.imag(lam), -np.real(lam)))
    lam, V, W = lam[order], V[:, order], W[order]
    n = closed_loop.n
    a = np.abs(V[:n]) * np.linalg.norm(W, axis=1)[None, :]
    a = a / np.maximum(a.sum(axis=1, keepdims=True), 1e-300)
    return lam, a


def joint_true_rates(closed_loop, threshold=1e-3):
    """Per-joint true local rate: the slowest mode that participates in the joint by at least ``threshold``.

    Parameters
    ----------
    closed_loop : ClosedLoop
    threshold : float
        Smallest modal participation ``a_ik`` (see `modal_participation`) that counts.

    Returns
    -------
    rates : ndarray (n,)
        ``-Re lambda`` in 1/s.
    modes : list of dict
        Per joint: ``"rate"``, the ``"eigenvalue"`` (re, im) of the rate-setting
        mode and its ``"participation"``, the slowest mode with any
        participation above 1e-12 (``"slowest_coupled"``), and every mode's
        participation (``"modes"``).
    """
    if not 0 < threshold < 1:
        raise PbcError(f"the participation threshold must lie in (0, 1); got {threshold}.")
    lam, a = modal_participation(closed_loop)
    rates, info = [], []
    for i in range(a.shape[0]):
        k = int(np.nonzero(a[i] >= threshold)[0][0])  # lam sorted slowest first; a row sums to 1
        kc = int(np.nonzero(a[i] > 1e-12)[0][0])
        rates.append(float(-lam[k].real))
        info.append(
            {
                "rate": float(-lam[k].real),
                "eigenvalue": [float(lam[k].real), float(np.imag(lam[k]))],
                "participation": float(a[i, k]),
                "slowest_coupled": {"rate": float(-lam[kc].real), "participation": float(a[i, kc])},
                "modes": [
                    {"eigenvalue": [float(l.real), float(l.imag)], "participation": float(v)} for l, v in zip(lam, a[i])
                ],
            }
        )
    return np.array(rates), info


def linearization(closed_loop):
    """Jacobian of the closed-loop field at the equilibrium ``(q*, 0)`` (autodiff).

    Parameters
    ----------
    closed_loop : ClosedLoop

    Returns
    -------
    ndarray, shape (2n, 2n)
        ``d F_d grad H_d / d(q, p)`` at ``(q*, 0)``; one compiled program serves all gains of a model.
    """
    if not callable(getattr(closed_loop, "jacobian", None)) or not hasattr(closed_loop, "controller"):  # a ClosedLoop
        raise InputError(
            f"closed_loop must be a ClosedLoop (from pbctune.pid_pbc or pbctune.ida_pbc); got {type(closed_loop).__name__}."
        )
    J = np.asarray(_jacobian(closed_loop))
    if not np.all(np.isfinite(J)):
        raise ModelError(
            "the closed loop's Jacobian at the equilibrium (q*, 0) is not finite: M(q*), U, its derivatives or the "
            "damping D of the model are NaN or inf there. Check the model's parameters and functions at q*."
        )
    return J


@cached_jit
def _jacobian(closed_loop):
    # jitted with the closed loop as an argument: one compiled program serves all gains of a structure
    return closed_loop.jacobian()


def local_rate(closed_loop) -> float:
    """True local exponential rate ``-max Re(lambda)`` of the linearization at ``(q*, 0)``.

    No valid certificate for ``||x||`` can exceed it (ERRATA E7). It is
    invariant under the change of coordinates (36).

    Parameters
    ----------
    closed_loop : ClosedLoop

    Returns
    -------
    float
        In 1/s; negative if the equilibrium is unstable.
    """
    lam = np.linalg.eigvals(linearization(closed_loop))
    return float(-np.real(lam).max())
