"""Pointwise quantities of the certificate, evaluated in jitted, vmapped chunks.

Every function here takes the object that carries the closed loop (a
`CanonicalForm` or a `LyapunovFamily`) as its first argument, so one compiled
program serves every closed loop of the same structure (e.g. a whole grid of
gains: the gains are array leaves of the pytree, not constants baked in).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import InputError
from .._util._batch import chunks, pad_rows
from .._util._checks import real_array
from .._util._linalg import mm, sym, sym_eig_min
from .._util._options import COORDINATE_CHOICES, check_choice
from .._util._parse import parse_count, parse_number
from .._util._program_cache import cached_jit
from ._lyapunov import Lyapunov

__all__ = ["pointwise", "region_terms", "upsilon_parts", "rates_at", "pointwise_rates", "hessians_at_origin"]

_CHUNK = 4096


@cached_jit
def _vmapped(fn, obj, X, extra):
    return jax.vmap(lambda x: fn(obj, x, extra))(X)


def _workers(n_chunks: int) -> int:
    """Threads for `pointwise`: the cores this process may use, at most one a chunk."""
    try:
        ncpu = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        ncpu = os.cpu_count() or 1
    return max(1, min(ncpu, n_chunks))


def pointwise(fn, obj, X, extra=None, *, chunk=_CHUNK, progress=None):
    """Evaluate ``fn(obj, x, extra)`` over the rows of ``X`` in padded chunks.

    One compiled program per (``fn``, structure of ``obj``, chunk size): the
    last chunk is padded rather than compiled anew. The first chunk runs alone
    (it compiles); the others run on one thread per core: each execution of the
    program is single-threaded on a CPU, and the results, point by point, do not
    depend on the thread (measured on PERA S1, 2 cores: 0.73 -> 1.28 M points/s).

    Returns numpy arrays with the structure of ``fn``'s output.
    """
    X = np.asarray(X, dtype=np.float64)
    k = len(X)
    if k == 0:
        raise InputError("X holds no points to evaluate; give an array of shape (k, 2n) with k >= 1.")
    if progress is not None:
        progress(0, k)  # starts the clock (the first chunk includes the compilation)

    def run(item):
        start, xb, keep = item
        ob = _vmapped(fn, obj, jnp.asarray(xb), extra)
        return start, jax.tree_util.tree_map(lambda a, keep=keep: np.asarray(a)[:keep], ob)

    items = chunks(X, chunk)
    outs = [run(next(items))]
    if progress is not None:
        progress(min(chunk, k), k)
    n_rest = -(-k // chunk) - 1
    if n_rest:
        with ThreadPoolExecutor(_workers(n_rest)) as pool:
            for start, ob in pool.map(run, items):  # in order
                outs.append((start, ob))
                if progress is not None:
                    progress(min(start + chunk, k), k)
    return jax.tree_util.tree_map(lambda *a: np.concatenate(a, axis=0), *(o for _, o in outs))


def _phi(fam):
    return fam.phi_const if fam.phi_spec is None else fam.phi_spec


def _norm2(A):
    return jnp.sqrt(jnp.max(jnp.linalg.eigvalsh(A @ A.T)))


def region_terms(fams, x, extra=None):
    """Everything the certificate needs at one canonical state ``x``.

    ``fams = (fam, fam_opt)``: the family of the given Phi and the family of
    the optimized structure (or None). Returns a dict: ``H, C, Hdot, Cdot, r2`` (see `LyapunovFamily.terms`),
    ``lamU`` (eigenvalues of grad^2 U), ``lamD`` (eigenvalues of the
    symmetric part of D), ``normA``, ``normPhi`` (2-norms; ``normPhi`` only
    for a family with a given Phi), ``c2`` (``||M^-1 M_d||``, condition C2) and, with a given Phi, ``P0, P1``
    of `upsilon_parts`, and ``C_opt, Cdot_opt`` of ``fam_opt``.
    """
    fam, fam_opt = fams
    cf = fam.cf
    n = cf.n
    q, p = x[:n], x[n:]
    H, C, Hdot, Cdot, r2 = fam.terms(x)
    A = cf.A(q)
    out = {
        "H": H,
        "C": C,
        "Hdot": Hdot,
        "Cdot": Cdot,
        "r2": r2,
        "lamU": jnp.linalg.eigvalsh(sym(cf.hess_U(q))),
        "lamD": jnp.linalg.eigvalsh(sym(cf.D(q, p))),
        "normA": _norm2(A),
    }
    qq = q + cf.q_star
    cl = cf.closed_loop
    out["c2"] = _norm2(cl.system.Minv(qq) @ cl.Md(qq))
    if fam.phi_fn is not None:
        out["normPhi"] = _norm2(fam.phi_fn(q))
        out["P0"], out["P1"] = upsilon_parts(fam, x)
    if fam_opt is not None:
        _, out["C_opt"], _, out["Cdot_opt"], _ = fam_opt.terms(x)
    return out


def upsilon_parts(fam, x, extra=None):
    """``(P0, P1)`` with ``Upsilon_sym(x; eps) = P0 + eps P1`` (9)-(10) for the family's Phi."""
    L0 = Lyapunov(fam.cf, 0.0, _phi(fam))
    L1 = Lyapunov(fam.cf, 1.0, _phi(fam))
    P0 = L0.Upsilon_sym(x)
    return P0, L1.Upsilon_sym(x) - P0


def rates_at(fam, x, eps):
    """``(lambda_min(Upsilon_sym), -Sdot / (2 S))`` at canonical state ``x`` for ``S`` of (2) with ``eps``.

    The pointwise quantities of the certificate: (10)'s smallest eigenvalue
    and the rate that ``S`` certifies at ``x``.
    """
    lyap = Lyapunov(fam.cf, eps, _phi(fam))
    geo = fam.cf.geometry(x[: fam.cf.n])
    ups = lyap.Upsilon(x, geo=geo)
    lam = sym_eig_min(ups)
    g = lyap.grad_H(x)
    Sdot = -g @ mm(ups, g)  # (8)
    return lam, -Sdot / (2.0 * lyap.S(x, geo=geo))


#: Blocks of `_mu_block`: matrices per call and values of eps per call. Every stack is cut into blocks of
#: 1024 matrices and its remainder into blocks of 128 (the last one padded), every eps vector into blocks of
#: 16: two compiled programs per n serve the grid, the searches on the active set (a few hundred matrices:
#: a 1024 block would be mostly padding, 2.7x the work on a UR5) and the exact evaluations alike.
_MU_MATRICES, _MU_SMALL, _MU_EPS = 1024, 128, 16


def _matrix_blocks(k: int):
    """``(start, size)`` of the blocks of a stack of ``k`` matrices: 1024 each, then 128 each (padded)."""
    start = 0
    while k - start >= _MU_MATRICES:
        yield start, _MU_MATRICES
        start += _MU_MATRICES
    while start < k:
        yield start, _MU_SMALL
        start += _MU_SMALL


@cached_jit
def _mu_block(P0, P1, eps):
    """``lambda_min(P0_k + eps_j P1_k)`` for a block of matrices and of eps values: shape (len(eps), k)."""
    return jax.vmap(lambda e: jax.vmap(sym_eig_min)(P0 + e * P1))(eps)


def min_eig_values(P0, P1, eps):
    """``lambda_min(P0_k + eps_j P1_k)`` for all ``j, k``: shape (len(eps), k), in fixed-shape blocks."""
    P0, P1 = np.asarray(P0, dtype=np.float64), np.asarray(P1, dtype=np.float64)
    eps = np.atleast_1d(np.asarray(eps, dtype=np.float64))
    out = np.empty((len(eps), len(P0)))
    for j0, eb, ne in chunks(eps, _MU_EPS):
        ej = jnp.asarray(eb)
        for k0, size in _matrix_blocks(len(P0)):
            b0, nk = pad_rows(P0[k0 : k0 + size], size)
            b1, _ = pad_rows(P1[k0 : k0 + size], size)
            out[j0 : j0 + ne, k0 : k0 + nk] = np.asarray(_mu_block(jnp.asarray(b0), jnp.asarray(b1), ej))[:ne, :nk]
    return out


def min_eig_over(P0, P1, eps):
    """``min_k lambda_min(P0_k + eps_j P1_k)`` for each ``eps_j`` (jitted, fixed-shape blocks; numpy in and out)."""
    return min_eig_values(P0, P1, eps).min(axis=1)


@cached_jit
def _local_data(fam):
    cf = fam.cf
    z = jnp.zeros(cf.n)
    Phi0 = fam.phi_fn(z) if fam.phi_fn is not None else jnp.eye(cf.n)
    return cf.hess_U(z), jax.jacfwd(cf.field)(jnp.zeros(2 * cf.n)), cf.A(z), Phi0


def hessians_at_origin(fam):
    """Hessians at ``x* = 0`` of ``H``, ``C_j``, ``Hdot``, ``Cdot_j`` of a `LyapunovFamily`, exactly.

    With ``K = grad^2 U(0)`` and ``L`` the Jacobian of the field of (1) at 0
    (``grad S(0) = 0`` and ``f(0) = 0``):

    * ``Hess H = blockdiag(K, I)``;
    * ``C = p^T Theta grad U`` has ``Hess C = [[0, (Theta K)^T], [Theta K, 0]]``
      with ``Theta = Phi(0)`` (given Phi), the unit matrix ``E_j`` (constant
      structure, ``theta = vec(eps Phi)`` row-major) or ``A(0)^T E_j`` (``A^T K``);
    * ``Hess Sdot = Hess S L + L^T Hess S`` for every ``S``.

    Same result as `LyapunovFamily.hessians_at_origin` (which differentiates
    four times through the Cholesky factor) at a fraction of the compile time.
    """
    K, L, A0, Phi0 = (np.asarray(a) for a in _local_data(fam))
    n = K.shape[0]

    def hc(Theta):
        B = Theta @ K
        return np.block([[np.zeros((n, n)), B.T], [B, np.zeros((n, n))]])

    if fam.kind == "phi":
        thetas = [Phi0]
    else:
        E = np.eye(n * n).reshape(n * n, n, n)
        thetas = list(E) if fam.kind == "constant" else [A0.T @ e for e in E]
    HH = np.block([[K, np.zeros((n, n))], [np.zeros((n, n)), np.eye(n)]])
    HC = np.stack([hc(T) for T in thetas])

    def dot(Hs):
        return Hs @ L + L.T @ Hs

    return HH, HC, dot(HH), np.stack([dot(h) for h in HC])


def _to_can(cf, x, extra=None):
    return cf.to_canonical(x)


def _from_can(cf, x, extra=None):
    return cf.from_canonical(x)


def to_canonical_batch(cf, X):
    """(36) over the rows of ``X`` (fixed-size padded chunks: no recompilation per batch size)."""
    return pointwise(_to_can, cf, np.atleast_2d(np.asarray(X, dtype=np.float64)))


def from_canonical_batch(cf, X):
    """Inverse of (36) over the rows of ``X``."""
    return pointwise(_from_can, cf, np.atleast_2d(np.asarray(X, dtype=np.float64)))


@cached_jit
def jacobian_to_canonical(cf, x):
    """Jacobian of (36) at ``x`` (original coordinates)."""
    return jax.jacfwd(cf.to_canonical)(x)


def pointwise_rates(closed_loop, X, eps, *, phi="AT", coordinates="original", chunk=_CHUNK, progress=None):
    r"""``lambda_min(Upsilon_sym)`` (10) and ``-Sdot / (2 S)`` at many states (jit + vmap, chunked).

    Parameters
    ----------
    closed_loop : ClosedLoop
    X : array_like (k, 2n)
        States, in the coordinates of (16)-(17) (``coordinates="original"``,
        absolute, not errors) or of (1) (``"canonical"``).
    eps : float
        ``eps`` of (2).
    phi : Phi specification (see `Lyapunov`).
    coordinates : {"original", "canonical"}
    chunk : int
        Points per compiled call.
    progress : callable, optional
        ``progress(done, total)``.

    Returns
    -------
    lam_min, rate : ndarray (k,)
    """
    from ._canonical import canonical_form
    from ._lyapunov import LyapunovFamily

    check_choice(coordinates, COORDINATE_CHOICES, "coordinates")
    cf = canonical_form(closed_loop)
    n2 = 2 * cf.n
    remedy = f"give states as an array (k, 2n) = (k, {n2})"
    X = real_array(X, "X", remedy)
    if X.ndim != 2 or X.shape[1] != n2:
        raise InputError(f"X must have shape (k, 2n) = (k, {n2}); got {X.shape}. Pass one state per row.")
    if not np.all(np.isfinite(X)):
        raise InputError("X contains NaN or inf; give finite states.")
    eps = parse_number(eps, "eps (the cross term's weight in (2))")
    chunk = parse_count(chunk, "chunk (states per compiled batch)", minimum=1)
    fam = LyapunovFamily(cf, "phi", phi)
    fn = _rates_at_original if coordinates == "original" else rates_at
    return pointwise(fn, fam, X, jnp.float64(eps), chunk=chunk, progress=progress)


def _rates_at_original(fam, x, eps):
    """`rates_at` of a state in the coordinates of (16)-(17): (36) and the rates in one compiled program."""
    return rates_at(fam, fam.cf.to_canonical(x), eps)
