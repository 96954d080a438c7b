"""The optimized certificate: eps Phi free, bisection on the rate over an active-set LP with the local LMIs."""

from __future__ import annotations

import warnings

import numpy as np

from ._pointwise import hessians_at_origin, pointwise, region_terms
from ._rates import _k_constants, _local_rate_of, _sublevel_rate
from ._result import RateCertificate
from ._sampling import SampleSet, _refine, draw_samples


class _RateLP:
    """Feasibility of ``Sdot <= -2 alpha S`` on samples and at ``x*`` for ``S = H + C theta``.

    Maximizes the margin ``tau`` of the sampled rows
    ``(-Sdot - 2 alpha S) / ||x||^2 >= tau`` subject to ``S / ||x||^2 >= pos_margin``
    and the two exact local LMIs at the equilibrium
    (``-Hess Sdot - 2 alpha Hess S >= 2 tau I``, ``Hess S >= 2 pos_margin I``).
    Solved by an active set (cutting planes): the LP holds ``k_active`` rows
    as cvxpy parameters; after each solve every row is checked and the most
    violated rows replace the slackest ones. The answer is certain both ways:
    a relaxation with ``tau <= 0`` proves infeasibility, and a ``theta`` whose
    margin on *all* rows is positive proves feasibility.
    """

    def __init__(
        self,
        H: np.ndarray,
        C: np.ndarray,
        Hd: np.ndarray,
        Cd: np.ndarray,
        r2: np.ndarray,
        HH: np.ndarray,
        HC: np.ndarray,
        HHd: np.ndarray,
        HCd: np.ndarray,
        theta_bound: float,
        pos_margin: float,
        k_active: int = 1024,
    ):
        import cvxpy as cp

        self.cp = cp
        w = 1.0 / r2
        npar = C.shape[1]
        d = HH.shape[0]
        self.a0, self.a1 = -Hd * w, -2 * H * w
        self.B0, self.B1 = -Cd * w[:, None], -2 * C * w[:, None]
        self.p0, self.P = H * w, C * w[:, None]
        self.pos_margin = pos_margin
        k = len(H)
        self.k_active = K = int(min(k_active, k))
        self.theta = cp.Variable(npar)
        self.tau = cp.Variable()
        self.alpha = cp.Parameter(nonneg=True)
        self.a = cp.Parameter(K)
        self.B = cp.Parameter((K, npar))
        self.pa = cp.Parameter(K)
        self.PB = cp.Parameter((K, npar))
        HSd = HHd + sum(self.theta[j] * HCd[j] for j in range(npar))
        HS = HH + sum(self.theta[j] * HC[j] for j in range(npar))
        Mdec = -HSd - 2 * self.alpha * HS
        I = np.eye(d)
        cons = [
            self.a + self.B @ self.theta >= self.tau,
            self.pa + self.PB @ self.theta >= pos_margin,
            0.5 * (Mdec + Mdec.T) >> 2 * self.tau * I,
            # HS is a cvxpy expression at runtime (ndarray + Expression defers to cvxpy); numpy's stubs say ndarray
            0.5 * (HS + HS.T) >> 2 * pos_margin * I,  # pyright: ignore[reportOperatorIssue]
            cp.abs(self.theta) <= theta_bound,
            self.tau <= 1e6,
        ]
        self.prob = cp.Problem(cp.Maximize(self.tau), cons)
        self.idx = None
        self.solves = 0

    def _margins(self, alpha, theta):
        dec = self.a0 + alpha * self.a1 + (self.B0 + alpha * self.B1) @ theta
        pos = self.p0 + self.P @ theta - self.pos_margin
        return dec, pos

    def _solve_active(self, alpha, idx):
        self.alpha.value = float(alpha)
        self.a.value = self.a0[idx] + alpha * self.a1[idx]
        self.B.value = self.B0[idx] + alpha * self.B1[idx]
        self.pa.value = self.p0[idx]
        self.PB.value = self.P[idx]
        self.solves += 1
        try:
            with warnings.catch_warnings():  # "optimal_inaccurate" is accepted: every answer is re-checked
                warnings.simplefilter("ignore", UserWarning)
                self.prob.solve(solver=self.cp.CLARABEL)
        except self.cp.SolverError:
            return -np.inf, None
        if self.prob.status not in ("optimal", "optimal_inaccurate") or self.tau.value is None:
            return -np.inf, None
        return float(self.tau.value), np.asarray(self.theta.value)

    def solve(self, alpha, max_rounds=12):
        """``(tau, theta)``: ``tau > 0`` iff a feasible ``theta`` was found (``tau`` is its margin on all rows)."""
        K = self.k_active
        if self.idx is None:  # start from the rows that are tightest without the cross term
            self.idx = np.argsort(self.a0 + alpha * self.a1)[:K]
        idx = self.idx
        for _ in range(max_rounds):
            tau_sub, theta = self._solve_active(alpha, idx)
            if theta is None or tau_sub <= 0:
                return -np.inf if theta is None else tau_sub, theta
            dec, pos = self._margins(alpha, theta)
            worst = np.minimum(dec / max(tau_sub, 1e-300), 2.0 * pos / max(self.pos_margin, 1e-300) + 1.0)
            # feasible for S: Sdot + 2 alpha S < 0 on every row and S / |x|^2 >= pos_margin / 2 > 0 (the
            # solver meets the active rows' pos_margin only to its tolerance)
            if dec.min() > 0 and pos.min() >= -0.5 * self.pos_margin:
                self.idx = idx
                return float(dec.min()), theta
            # swap the slackest active rows for the most violated inactive ones
            act = np.zeros(len(dec), dtype=bool)
            act[idx] = True
            cand = np.nonzero(~act & (worst < 1.0))[0]
            cand = cand[np.argsort(worst[cand])][: K // 2]
            if len(cand) == 0:
                return -np.inf, None
            keep = idx[np.argsort(worst[idx])][: K - len(cand)]
            idx = np.concatenate([keep, cand])
        return -np.inf, None


def _optimize(cf, fams, region, d, samples, Jc, truth, seed, n_verify, tol, say):
    """Bisection on alpha over the LP; re-verification on fresh samples refined near the worst points."""
    fam = fams[1]
    structure = fam.kind
    H, C, Hd, Cd, r2 = d["H"], d["C_opt"], d["Hdot"], d["Cdot_opt"], d["r2"]
    HH, HC, HHd, HCd = (np.asarray(h) for h in hessians_at_origin(fam))
    lamH = np.linalg.eigvalsh(HH)
    pos_margin = 1e-4 * 0.5 * lamH[0]
    theta_bound = 1e3 * max(1.0, lamH[-1])
    keep = r2 > 1e-30
    lp = _RateLP(H[keep], C[keep], Hd[keep], Cd[keep], r2[keep], HH, HC, HHd, HCd, theta_bound, pos_margin)
    lo, hi = 0.0, float(truth)
    tau, theta = lp.solve(0.0)
    if theta is None or tau <= 0:
        return (
            RateCertificate(
                "optimized",
                float("nan"),
                True,
                structure=structure,
                note="the LP found no S with Sdot < 0 on the samples",
            ),
            None,
            {},
        )
    best = theta
    it = 0
    steps = min(60, max(1, int(np.ceil(np.log2(1.0 / tol))))) if tol > 0 else 60  # halvings to reach tol
    bar = say.counter("LP bisection")
    while hi - lo > tol * truth and it < 60:
        mid = 0.5 * (lo + hi)
        tau, th = lp.solve(mid)
        if th is not None and tau > 0:
            lo, best = mid, th
        else:
            hi = mid
        it += 1
        bar(it, max(steps, it))
    bar(max(steps, it), max(steps, it))
    say(
        f"optimized (LP, {it} bisection steps, {lp.solves} active-set solves): {lo:.6g} 1/s on the design "
        "samples; verifying"
    )
    # fresh, denser verification set + refinement around the worst design points
    ver = draw_samples(cf, region, n_verify, max(n_verify // 4, 1), seed + 1000)
    S_d = H + C @ best
    ratio = -(Hd + Cd @ best) / (2 * S_d)
    _, level_d, inside_d = _sublevel_rate(H, C, Hd, Cd, samples.on_boundary, best)
    worst_idx = np.argsort(np.where(np.asarray(inside_d, dtype=bool), ratio, np.inf))[:64]
    ref = _refine(cf, region, samples.x_original[worst_idx], 16, seed + 2000)
    Xv = np.vstack([ver.x, ref.x])
    Xo = np.vstack([ver.x_original, ref.x_original])
    onb_v = np.concatenate([ver.on_boundary, np.zeros(len(ref.x), dtype=bool)])
    dv = pointwise(region_terms, fams, Xv, progress=say.counter("verification samples"))
    Hv, Cv, Hdv, Cdv = dv["H"], dv["C_opt"], dv["Hdot"], dv["Cdot_opt"]
    # the sublevel set must lie in the region: the level is the min over both boundary sets
    Sv = Hv + Cv @ best
    level = min(level_d, float(Sv[onb_v].min()))
    if np.any(Sv <= 0) or np.any(S_d <= 0):
        return (
            RateCertificate(
                "optimized", float("nan"), True, structure=structure, note="S not positive on the verification samples"
            ),
            ver,
            {},
        )
    all_S = np.concatenate([S_d, Sv])
    all_Sd = np.concatenate([Hd + Cd @ best, Hdv + Cdv @ best])
    all_onb = np.concatenate([samples.on_boundary, onb_v])
    inside = (all_S < level) & ~all_onb
    r_all = -all_Sd[inside] / (2 * all_S[inside])
    r_loc = _local_rate_of(HH, HC, HHd, HCd, best)
    rate = float(min(r_loc, r_all.min() if len(r_all) else np.inf))
    allX = np.vstack([samples.x_original, Xo])
    dx2_all = np.sum((allX - np.asarray(cf.closed_loop.x_star)) ** 2, axis=1)
    HS = HH + np.tensordot(best, HC, axes=1)
    k1, k2 = _k_constants(all_S, dx2_all, inside, Jc.T @ HS @ Jc)
    iw = np.argsort(r_all)[:10]
    worst = {"states": allX[inside][iw].tolist(), "rates": r_all[iw].tolist(), "local_rate_of_S": float(r_loc)}
    mat = fam.theta_matrix(best)
    verify = SampleSet(
        x_original=Xo,
        x=Xv,
        on_boundary=onb_v,
        method=ver.method + f"; plus {len(ref.x)} refined around the 64 worst design points",
        seed=seed + 1000,
        info={"refined": int(len(ref.x))},
    )
    note = (
        f"Phi structure {structure}; LP bound {lo:.6g} on {int(keep.sum())} design samples, verified "
        f"{rate:.6g} on {len(Xv)} fresh samples and at x* (exact)"
    )
    rc = RateCertificate(
        "optimized",
        rate if rate > 0 else float("nan"),
        True,
        theta=np.asarray(mat),
        level=level,
        k1=k1,
        k2=k2,
        structure=structure,
        note=note,
    )
    return rc, verify, worst
