"""The synthesis program: LMIs on the linearization for a prescribed rate (ERRATA E10)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ._builders import _build_bb, _build_iwp


def _margins(space, th):
    """Smooth admissibility margins (all >= 0 iff admissible, up to strictness)."""
    if space.kind == "pid":
        M = space.matrices(th)
        G = space._G
        cond = space._H + G @ M["ki"] @ G.T
        return np.array(
            [
                np.linalg.eigvalsh(M["ki"]).min(),
                np.linalg.eigvalsh(M["kp"]).min(),
                np.linalg.eigvalsh(M["kd"]).min(),
                np.linalg.eigvalsh(0.5 * (cond + cond.T)).min(),
            ]
        )
    if space._build is _build_iwp:
        kv, kp, a1, a2, a3 = th
        return np.array([kv, kp, a1, a1 * a3 - a2**2, -(a1 + a2)])
    if space._build is _build_bb:
        return np.asarray(th, dtype=float)
    m = space.system.m
    K = np.zeros((m, m))
    for t, (i, j) in enumerate(space.layout):
        K[i, j] = K[j, i] = th[t]
    return np.array([np.linalg.eigvalsh(K).min()])


def _box_corner_states(space, q_radius=0.1):
    """Corners of the configuration box ``|q - q*|_i = q_radius`` at rest (``+-`` unit vectors if n > 6)."""
    n = space.system.n
    qs = space.q_star
    if n <= 6:
        signs = np.array(np.meshgrid(*[[-1.0, 1.0]] * n, indexing="ij")).reshape(n, -1).T
    else:
        signs = np.vstack([np.eye(n), -np.eye(n)])
    return np.hstack([qs + q_radius * signs, np.zeros((len(signs), n))])


def _free_entries(space, free, structure):
    """Indices of the free parameters (and the reference vector with the structure applied)."""
    th_ref = space.base.copy()
    idx = []
    if space.kind == "pid":
        for t, (mat, i, j) in enumerate(space.layout):
            if mat in free:
                if i == j or structure == "full":
                    idx.append(t)
                else:
                    th_ref[t] = 0.0
    else:
        for t, (name, kind) in enumerate(zip(space.names, space.kinds)):
            if name in free or kind in free:
                idx.append(t)
    return np.array(idx, dtype=int), th_ref


class _PIDProgram:
    """The SDP of `synthesize` for fully actuated PID-PBC (module docstring)."""

    def __init__(self, space, structure, free, bounds, cost, x0, torque_limit):
        import cvxpy as cp

        self.cp = cp
        self.space = space
        sysm = space.system
        n = sysm.n
        q = jnp.asarray(space.q_star)
        self.M0 = np.asarray(sysm.M(q))
        self.H0 = np.asarray(space._H)
        self.D0 = np.asarray(sysm.D(q, jnp.zeros(n)))
        self.G = np.asarray(space._G)
        self.structure, self.free, self.bounds, self.cost = structure, tuple(free), bounds, cost
        self.idx, self.th_ref = _free_entries(space, free, structure)
        self.base = space.matrices(self.th_ref)
        self.lamM = float(np.linalg.eigvalsh(self.M0).max())
        self.x0 = x0
        self.torque_limit = torque_limit
        self.need_u = x0 is not None and (torque_limit is not None or cost == "torque")
        if self.need_u:
            # u(x0) is affine in (K_P, K_I) for a fixed K_D (kappa's K_I^-1 cancels): exact linear model
            self.u_ref = space.controls(self.th_ref, x0)
            self.Ju = space.control_derivative(self.th_ref, x0)[:, :, self.idx]

    def solve(self, alpha, eta, torque_scale=None):
        """Minimum-cost gains with ``rate >= alpha`` by the shifted-energy LMIs; None if infeasible."""
        cp = self.cp
        m = self.space.system.m
        X, cons, ent = {}, [], {}
        for mat in ("kp", "ki", "kd"):
            if mat in self.free:
                lo, hi = self.bounds[mat]
                if self.structure == "diagonal":
                    v = cp.Variable(m)
                    X[mat] = cp.diag(v)
                    cons += [v >= lo, v <= hi]
                    for i in range(m):
                        ent[(mat, i, i)] = v[i]
                else:
                    S = cp.Variable((m, m), symmetric=True)
                    X[mat] = S
                    cons += [S >> lo * np.eye(m), S << hi * np.eye(m)]
                    for i in range(m):
                        for j in range(i, m):
                            ent[(mat, i, j)] = S[i, j]
            else:
                X[mat] = self.base[mat]
        G = self.G
        Mp = self.M0 + G @ X["kd"] @ G.T
        C = self.D0 + G @ X["kp"] @ G.T
        K = self.H0 + G @ X["ki"] @ G.T
        s1 = 1.0 / (alpha * self.lamM)
        s2 = 1.0 / (alpha**2 * self.lamM)
        L1 = s1 * (C - (2.0 + eta) * alpha * Mp)
        L2 = s2 * (K - alpha * C + alpha**2 * Mp)
        n = self.M0.shape[0]
        delta = 1e-9
        cons += [0.5 * (L1 + L1.T) >> delta * np.eye(n), 0.5 * (L2 + L2.T) >> delta * np.eye(n)]
        size = sum(cp.norm(X[mat], "fro") for mat in self.free)
        u = None
        if self.need_u:
            layout = self.space.layout
            th = cp.hstack([cp.reshape(ent[layout[t]], (1,), order="C") for t in self.idx])
            d = th - self.th_ref[self.idx]
            k = self.u_ref.shape[0]
            u = [self.u_ref[r] + self.Ju[r] @ d for r in range(k)]
            if self.torque_limit is not None and torque_scale is not None:
                lim = np.asarray(torque_scale) * np.asarray(self.torque_limit)
                cons += [cp.abs(ur) <= lim for ur in u]
        if self.cost == "size":
            obj = size
        elif self.cost == "trace":
            obj = sum(cp.trace(X[mat]) for mat in self.free)
        elif self.cost == "torque":
            tmax = cp.Variable()
            assert u is not None  # the "torque" cost always comes with x0 (need_u)
            cons += [cp.abs(ur) <= tmax for ur in u]
            obj = tmax + 1e-6 * size
        else:
            obj = self.cost(X)
        prob = cp.Problem(cp.Minimize(obj), cons)
        try:
            prob.solve(solver=cp.CLARABEL)
        except cp.SolverError:
            return None
        if prob.status not in ("optimal", "optimal_inaccurate"):
            return None
        th = self.th_ref.copy()
        for t in self.idx:
            th[t] = float(ent[self.space.layout[t]].value)
        return self._project(th)

    def _project(self, th):
        """Clip the solver's round-off so that the public constructor's checks accept the gains."""
        M = self.space.matrices(th)
        for mat in self.free:
            lo, hi = self.bounds[mat]
            w, V = np.linalg.eigh(0.5 * (M[mat] + M[mat].T))
            M[mat] = (V * np.clip(w, lo, hi)) @ V.T
        out = th.copy()
        for t, (mat, i, j) in enumerate(self.space.layout):
            if mat in self.free and t in set(self.idx.tolist()):
                out[t] = M[mat][i, j]
        return out


def _cost_value(space, th, cost, free, idx, x0):
    M = space.matrices(th)
    if space.kind == "pid":
        if cost == "size":
            return float(sum(np.linalg.norm(M[k], "fro") for k in ("kp", "ki", "kd") if k in free))
        if cost == "trace":
            return float(sum(np.trace(M[k]) for k in ("kp", "ki", "kd") if k in free))
    else:
        groups = {}
        for t in idx:
            groups.setdefault(space.kinds[t], []).append(th[t])
        if cost == "size":
            return float(sum(np.linalg.norm(v) for v in groups.values()))
        if cost == "trace":
            return float(sum(np.sum(v) for v in groups.values()))
    if cost == "torque":
        return float(np.abs(space.controls(th, x0)).max())
    return float(cost(M))
