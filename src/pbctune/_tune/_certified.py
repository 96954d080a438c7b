"""Reduced certificates used inside tuning loops (rate maps, certified sensitivities)."""

from __future__ import annotations

_REDUCED_CERTIFY = {"n_samples": 1024, "n_boundary": 512, "n_verify": 2048, "empirical": False}


def _certify_point(cl, certify_kw, seed):
    from .._certify._certify import certify

    kw = dict(_REDUCED_CERTIFY)
    kw.update(certify_kw or {})
    kw.setdefault("seed", seed)
    return certify(cl, **kw)


def _cert_row(cert):
    return {
        "certified": float(cert.rate),
        "optimized": float(cert.optimized.rate),
        "sharp": float(cert.sharp.rate),
        "corrected": float(cert.corrected.rate),
        "paper": float(cert.paper.rate),
    }


_CERT_KEYS = ("certified", "optimized", "sharp", "corrected", "paper")
