"""The claims of Section 5, checked against the computed rates."""

from __future__ import annotations

import numpy as np

from .._util._json import finite_or_none
from ._results import _g
from ._section5 import JOINT_NAMES, PAPER_CLAIMS

__all__ = ["check_claims"]


def _compare(a, b, rel_tol):
    """``"holds"`` if ``a > (1 + rel_tol) b``, else ``"fails"``; with the reason."""
    if not (np.isfinite(a) and np.isfinite(b)):
        return "fails", "not computed"
    if a > (1 + rel_tol) * b:
        return "holds", f"faster by {100 * (a / b - 1):.1f} %"
    if a >= (1 - rel_tol) * b:
        return "fails", f"equal within {100 * rel_tol:g} % ({100 * (a / b - 1):+.2f} %)"
    return "fails", f"slower by {100 * (1 - a / b):.1f} %"


def check_claims(sets, rel_tol=0.02):
    """The claims of Section 5 as they come out in the model.

    The verdict uses the true rates (overall: ``-max Re lambda``; per joint: `joint_true_rates`).
    The empirical rates and settling times from ``q0`` and the paper's (13) are reported with each
    claim, with whether they point the same way.

    Parameters
    ----------
    sets : dict
        ``name -> GainSetResult``.
    rel_tol : float
        Relative margin for "faster".

    Returns
    -------
    list of dict
    """
    out = []
    for cid, a, b, joint, quote in PAPER_CLAIMS:
        if a not in sets or b not in sets:
            continue
        A, B = sets[a], sets[b]
        if joint is None:
            where = "overall (||x - x*||)"
            ta, tb = A.certificate.true_local_rate, B.certificate.true_local_rate
            ea, eb = A.empirical_rate, B.empirical_rate
            sa = float(np.nanmax(A.settling_times)) if np.any(np.isfinite(A.settling_times)) else float("nan")
            sb = float(np.nanmax(B.settling_times)) if np.any(np.isfinite(B.settling_times)) else float("nan")
        else:
            where = f"in q{joint + 1} ({JOINT_NAMES[joint]})"
            ta, tb = A.joint_true_rates[joint], B.joint_true_rates[joint]
            ea, eb = A.joint_empirical_rates[joint], B.joint_empirical_rates[joint]
            sa, sb = A.settling_times[joint], B.settling_times[joint]
        verdict, reason = _compare(ta, tb, rel_tol)
        emp_verdict, _ = _compare(ea, eb, rel_tol)
        settle = "holds" if np.isfinite(sa) and np.isfinite(sb) and sa < (1 - rel_tol) * sb else "fails"
        pa, pb = A.certificate.paper.rate, B.certificate.paper.rate
        paper_verdict, _ = _compare(pa, pb, rel_tol)
        oa, ob = A.certificate.optimized.rate, B.certificate.optimized.rate
        statement = f"{a} converges faster than {b} {where}"
        numbers = (
            f"true {ta:.4g} vs {tb:.4g} 1/s ({reason}); empirical {_g(ea, 4)} vs {_g(eb, 4)} 1/s; "
            f"2 % settling {_g(sa, 3)} vs {_g(sb, 3)} s"
        )
        out.append(
            {
                "id": cid,
                "statement": statement,
                "paper": quote,
                "faster": a,
                "slower": b,
                "joint": None if joint is None else f"q{joint + 1}",
                "verdict": verdict,
                "reason": reason,
                "rel_tol": rel_tol,
                "true_rate": {a: finite_or_none(ta), b: finite_or_none(tb)},
                "empirical_rate": {a: finite_or_none(ea), b: finite_or_none(eb)},
                "empirical_verdict": emp_verdict,
                "settling_time_2pct": {a: finite_or_none(sa), b: finite_or_none(sb)},
                "settling_verdict": settle,
                "paper_13": {a: finite_or_none(pa), b: finite_or_none(pb)},
                "paper_13_predicts": paper_verdict,
                "optimized_certified_rate": {a: finite_or_none(oa), b: finite_or_none(ob)} if joint is None else None,
                "numbers": numbers,
            }
        )
    return out
