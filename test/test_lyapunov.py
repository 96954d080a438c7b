"""The Lyapunov function S (2), its derivative (8), Upsilon (9)-(10), and the affine family.

* (8) ``Sdot = -grad H^T Upsilon grad H`` equals ``grad S . f`` by autodiff (for ``Phi = A^T``,
  ``A^-1`` and a constant ``Phi``) and the finite-difference derivative of ``S`` along a
  simulated trajectory.
* (10) written out equals the symmetric part of (9) for ``Phi = A^T`` (symmetric ``D``).
* `LyapunovFamily` reproduces `Lyapunov` for ``Phi = A^T`` (``theta = eps``), a constant ``Phi``
  (``theta = vec(eps Phi)``) and ``Phi = A^T K`` (``theta = vec(eps K)``); ``Hdot = -p^T D p``;
  Remark 6: ``C = eps Udot`` for ``Phi = A^T``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pbctune
from conftest import N_POINTS, batch, rel_rows
from pbctune import Lyapunov, LyapunovFamily, canonical_form

EPS = 0.02
PHI_CONST = np.array([[0.9, 0.2, -0.1], [0.1, 1.1, 0.3], [-0.2, 0.0, 0.8]])
K_ATK = np.array([[1.0, 0.1, 0.0], [0.3, 0.7, 0.2], [0.0, -0.1, 1.2]])


def _lyap(cl, x):
    cf = canonical_form(cl)
    z = cf.to_canonical(x)
    n = cf.n
    q, p = z[:n], z[n:]
    out = {"z": z}
    for name, phi in (("AT", "AT"), ("Ainv", "Ainv"), ("const", PHI_CONST)):
        L = Lyapunov(cf, EPS, phi)
        out[f"S_{name}"] = L.S(z)
        out[f"Sdot_{name}"] = L.Sdot(z)
        out[f"Sdot_ad_{name}"] = L.Sdot_autodiff(z)
    L = Lyapunov(cf, EPS, "AT")
    out["Ups_sym"] = L.Upsilon_sym(z)
    out["Ups_paper"] = L.Upsilon_sym_paper(z)
    out["C_AT"] = L.C(z)
    out["eps_Udot"] = EPS * (cf.A(q) @ p) @ cf.grad_U(q)
    fam = LyapunovFamily(cf, "phi", "AT")
    out["fam_S_AT"] = fam.S(z, jnp.array([EPS]))
    out["fam_Sdot_AT"] = fam.Sdot(z, jnp.array([EPS]))
    fam_c = LyapunovFamily(cf, "constant")
    theta = jnp.asarray(EPS * PHI_CONST).reshape(-1)
    out["fam_S_const"] = fam_c.S(z, theta)
    out["fam_Sdot_const"] = fam_c.Sdot(z, theta)
    fam_k = LyapunovFamily(cf, "ATK")
    theta_k = jnp.asarray(EPS * K_ATK).reshape(-1)
    L_k = Lyapunov(cf, EPS, lambda qq: cf.A(qq).T @ jnp.asarray(K_ATK))
    out["fam_S_ATK"], out["S_ATK"] = fam_k.S(z, theta_k), L_k.S(z)
    out["fam_Sdot_ATK"], out["Sdot_ATK"] = fam_k.Sdot(z, theta_k), L_k.Sdot(z)
    H, C, Hdot, Cdot, xx = fam.terms(z)
    out["Hdot"] = Hdot
    out["Hdot_ad"] = jax.jvp(cf.H, (z,), (cf.field(z),))[1]
    out["minus_pDp"] = -p @ cf.D(q, p) @ p
    return out


_batch_lyap = batch(_lyap)


@pytest.fixture(scope="module")
def lyap(pera_sims):
    """The identities at states of a simulated PERA S1 trajectory (the full K_D case: test_lyapunov_kd.py)."""
    cl, sim = pera_sims["S1"]
    X = sim.x[:, 1:40:3].reshape(-1, 6)
    X = X[np.linalg.norm(X - sim.x_star, axis=1) > 1e-3][:32]
    return _batch_lyap(cl, X)


def _close(a, b, rtol):
    a, b = np.asarray(a), np.asarray(b)
    scale = np.abs(b).max()
    assert scale > 0
    err = np.abs(a - b).max() / scale
    assert err <= rtol, err


def check_Sdot_8_equals_autodiff(r, phi):
    _close(r[f"Sdot_{phi}"], r[f"Sdot_ad_{phi}"], 1e-10)
    assert np.abs(r[f"Sdot_{phi}"]).max() > 1e-3


def check_Upsilon_10_is_the_symmetric_part_of_9(r):
    U, Up = r["Ups_sym"], r["Ups_paper"]
    assert rel_rows(Up, U).max() <= 1e-10
    assert np.abs(Up - np.swapaxes(Up, 1, 2)).max() <= 1e-12 * np.abs(Up).max()


def check_family_reproduces_Lyapunov(r):
    for fam, ref in (
        ("fam_S_AT", "S_AT"),
        ("fam_Sdot_AT", "Sdot_AT"),
        ("fam_S_const", "S_const"),
        ("fam_Sdot_const", "Sdot_const"),
        ("fam_S_ATK", "S_ATK"),
        ("fam_Sdot_ATK", "Sdot_ATK"),
    ):
        _close(r[fam], r[ref], 1e-12)
    # the cross terms matter at these states (the comparison is not between two copies of H)
    assert np.abs(r["S_AT"] - r["S_const"]).max() > 1e-6
    # Hdot = -p^T D p (Theorem 1's proof) and Remark 6: C = eps Udot for Phi = A^T
    _close(r["Hdot"], r["Hdot_ad"], 1e-10)
    _close(r["Hdot"], r["minus_pDp"], 1e-12)
    assert np.all(r["Hdot"] <= 1e-12 * np.abs(r["Hdot"]).max())
    _close(r["C_AT"], r["eps_Udot"], 1e-12)


@pytest.mark.parametrize("phi", ["AT", "Ainv", "const"])
def test_Sdot_8_equals_autodiff(lyap, phi):
    check_Sdot_8_equals_autodiff(lyap, phi)


def test_Upsilon_10_is_the_symmetric_part_of_9(lyap):
    check_Upsilon_10_is_the_symmetric_part_of_9(lyap)


def test_family_reproduces_Lyapunov(lyap):
    check_family_reproduces_Lyapunov(lyap)


def test_Sdot_equals_finite_difference_along_a_trajectory(pera_sims):
    cl, sim = pera_sims["S1"]
    # start after the fast transient (mode near -3300 1/s): a smooth stretch of 0.2 s, step 1e-3 s
    x_mid = sim.x[:, 10]  # t = 0.15 s
    ts = np.linspace(0.0, 0.2, N_POINTS)
    fine = pbctune.simulate(cl, x_mid[:2], t_eval=ts, rtol=1e-12, atol=1e-14)
    h = ts[1] - ts[0]
    for traj in fine.x:
        r = _batch_lyap(cl, traj)
        for phi in ("AT", "const"):
            S, Sdot = r[f"S_{phi}"], r[f"Sdot_{phi}"]
            # fourth-order central differences
            fd = (S[:-4] - 8 * S[1:-3] + 8 * S[3:-1] - S[4:]) / (12 * h)
            ref = Sdot[2:-2]
            err = np.abs(fd - ref).max() / np.abs(ref).max()
            assert err <= 1e-6, (phi, err)
            assert np.abs(ref).max() > 1e-3
