"""The change of coordinates (36) and the form (1) with (37) as corrected in ERRATA E3-E5.

* Chain rule: along closed-loop trajectories (and at random states with K_D != 0), the field
  of (1) at ``z = phi(x)`` equals ``dphi/dx(x) F_d grad H_d(x)`` to ~1e-10 (corrected variant);
  the printed (37) does not (E3: ``D``, and ``J`` when K_D != 0), nor does dropping ``J3`` (E4).
* ``T_d T_d^T = M_d^-1`` with ``T_d`` the reversed ("upper") Cholesky factor
  ``P chol(P N P) P``; ``A = Mbar^-1 Tbar^-T``; ``J`` skew; ``D`` symmetric PSD (corrected),
  the printed ``D`` is not symmetric.
* E5: ``U(0) = 0`` (the printed ``U(0) = U_d(q*)``, 1.57 J on PERA S1), ``U`` accurate without
  cancellation near 0; ``H(phi(x)) = H_d(x) - U_d(q*)``; (36) inverts.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import KD_FULL, PERA_Q_STAR, batch, pera_loop, random_states, rel_rows
from pbctune import canonical_form


def _canon(cl, x):
    n = cl.n
    cf = canonical_form(cl)
    cfp = canonical_form(cl, variant="printed")
    z = cf.to_canonical(x)
    q, p = z[:n], z[n:]
    chain = jax.jvp(cf.to_canonical, (x,), (cl.field(x),))[1]
    A = cf.A(q)
    T = cf.T(q)
    Tinv_T = cf.T_inv_T(q)
    pp = x[n:]
    Jbar = cl.J(x[:n], pp)
    D = cf.D(q, p)
    J3 = cf.J3(q, p)
    gU = cf.grad_U(q)
    qdot = A @ p
    # the corrected field without J3 (E4), and with the printed J term but the corrected D (E3)
    no_J3 = jnp.concatenate([qdot, -A.T @ gU + (T.T @ Jbar @ T - D) @ p])
    printed_J = jnp.concatenate([qdot, -A.T @ gU + (J3 + Tinv_T @ Jbar @ T - D) @ p])
    # U close to 0 (E5): q of norm 1e-7 along x's configuration error, against the quadratic form
    d = x[:n] - cl.q_star
    q_small = 1e-7 * d / jnp.linalg.norm(d)
    H0 = cf.hess_U(jnp.zeros(n))
    return {
        "z": z,
        "chain": chain,
        "field": cf.field(z),
        "field_printed": cfp.field(z),
        "no_J3": no_J3,
        "printed_J": printed_J,
        "back": cf.from_canonical(z),
        "T": T,
        "Md_inv": cl.Md_inv(x[:n]),
        "A": A,
        "A_formula": cl.system.Minv(x[:n]) @ Tinv_T,
        "D": D,
        "D_printed": cfp.D(q, p),
        "J": cf.J(q, p),
        "J3": J3,
        "H": cf.H(z),
        "Hd": cl.Hd_x(x),
        "Ud_star": cl.Ud(cl.q_star),
        "U0": cf.U(jnp.zeros(n)),
        "U0_printed": cfp.U(jnp.zeros(n)),
        "U_small": cf.U(q_small),
        "U_small_quadratic": 0.5 * q_small @ H0 @ q_small,
        "U_small_naive": cl.Ud(cl.q_star + q_small) - cl.Ud(cl.q_star),
    }


_batch_canon = batch(_canon)


@pytest.fixture(scope="module")
def canon(pera_sims):
    """Results along PERA S1 trajectories (K_D = 0) and at random states with a non-diagonal K_D."""
    cl, sim = pera_sims["S1"]
    # states along the trajectories in their first 0.5 s, away from x* (where the field is tiny and
    # relative comparisons meaningless)
    X = sim.x[:, :34:2].reshape(-1, 6)
    X_traj = X[np.linalg.norm(X - sim.x_star, axis=1) > 1e-3][:32]
    cl_kd = pera_loop("S1", kd=KD_FULL)
    return {"traj": _batch_canon(cl, X_traj), "kd": _batch_canon(cl_kd, random_states(cl_kd, k=32, seed=9))}


def _sw(A):
    return np.swapaxes(A, 1, 2)


@pytest.mark.parametrize("where", ["traj", "kd"])
def test_field_of_form_1_is_the_chain_rule_of_36(canon, where):
    r = canon[where]
    assert rel_rows(r["field"], r["chain"]).max() <= 1e-10
    assert np.abs(r["chain"]).max() > 1e-2
    # E3: the printed D (and, with K_D != 0, the printed J) gives a different field, off by O(1)
    assert rel_rows(r["field_printed"], r["chain"]).max() > 1e-2
    # E4: dropping J3 is wrong too (by more than 1e4 times the error of the corrected form)
    err = np.abs(r["field"] - r["chain"]).max()
    err_no_J3 = np.abs(r["no_J3"] - r["chain"]).max()
    assert err_no_J3 > 1e-2 and err_no_J3 > 1e4 * err
    err_J = rel_rows(r["printed_J"], r["chain"]).max()
    if where == "kd":
        assert err_J > 1e-4
    else:
        assert err_J <= 1e-10  # J = 0 when K_D = 0: the printed J term does not show (E3)


@pytest.mark.parametrize("where", ["traj", "kd"])
def test_factor_T_and_the_matrices_of_37(canon, where):
    r = canon[where]
    T = r["T"]
    # T T^T = M_d^-1, upper triangular with a positive diagonal
    assert np.abs(T @ _sw(T) - r["Md_inv"]).max() <= 1e-12 * np.abs(r["Md_inv"]).max()
    assert np.all(np.tril(T, -1) == 0) and np.all(np.diagonal(T, axis1=1, axis2=2) > 0)
    # it is the reversed Cholesky factor P chol(P N P) P, not numpy's lower factor
    P = np.eye(3)[::-1]
    for Ti, N in zip(T[:4], r["Md_inv"][:4]):
        np.testing.assert_allclose(Ti, P @ np.linalg.cholesky(P @ N @ P) @ P, rtol=1e-12, atol=1e-14)
        L = np.linalg.cholesky(N)
        assert np.abs(np.tril(L, -1)).max() > 0 and not np.allclose(Ti, L, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(r["A"], r["A_formula"], rtol=1e-12, atol=1e-14)
    assert np.abs(np.linalg.det(r["A"])).min() > 0
    J, J3, D, Dp = r["J"], r["J3"], r["D"], r["D_printed"]
    assert np.abs(J + _sw(J)).max() <= 1e-12 * np.abs(J).max()
    assert np.abs(J3 + _sw(J3)).max() <= 1e-12 * np.abs(J3).max()
    assert np.abs(D - _sw(D)).max() <= 1e-12 * np.abs(D).max()
    assert np.linalg.eigvalsh(0.5 * (D + _sw(D))).min() >= -1e-12 * np.abs(D).max()
    # E3: the printed D = T^-T D_d T is not symmetric
    assert np.abs(Dp - _sw(Dp)).max() > 1e-2 * np.abs(Dp).max()


def test_potential_shift_E5_and_energy(canon):
    for r in canon.values():
        assert np.all(r["U0"] == 0.0)
        np.testing.assert_allclose(r["U0_printed"], r["Ud_star"], rtol=1e-14)
        # H(phi(x)) = H_d(x) - U_d(q*): (36) preserves the energy up to the shift
        np.testing.assert_allclose(r["H"], r["Hd"] - r["Ud_star"], rtol=1e-10, atol=1e-12)
    # U_d(q*) = 1.57 J on PERA S1 (ERRATA E5)
    assert canon["traj"]["Ud_star"][0] == pytest.approx(1.57, abs=0.01)


def test_U_near_zero_without_cancellation(canon):
    r = canon["traj"]
    quad = r["U_small_quadratic"]
    assert np.all(quad > 0)
    # |q| = 1e-7: the cubic term is ~1e-7 relative; the computed U must match the quadratic form
    assert np.max(np.abs(r["U_small"] - quad) / quad) <= 1e-5
    # while naive differencing of U_d loses ~1e-3 of it (why E5 says to avoid cancellation)
    assert np.max(np.abs(r["U_small_naive"] - quad) / quad) > 1e-5


def test_inverse_map_and_variant_check(pera_sims):
    cl, sim = pera_sims["S1"]
    with pytest.raises(ValueError, match="variant must be 'corrected' or 'printed'"):
        canonical_form(cl, variant="paper")
    r = _batch_canon(cl, sim.x[0, :8])
    np.testing.assert_allclose(r["back"], sim.x[0, :8], rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(r["z"][:, :3], sim.x[0, :8, :3] - PERA_Q_STAR, rtol=0, atol=1e-15)
