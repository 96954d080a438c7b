"""The reproduction report's section on uncertain inertias: each claim over the box, the rate bands."""

from __future__ import annotations

from ._figures import FIGURES

__all__ = ["_inertia_box_blocks"]


def _inertia_box_blocks(result, fig_paths):
    """The section 'the claims for every inertia in a box' (the paper omits the inertias)."""
    box = getattr(result, "inertia_box", None)
    if box is None:
        return []
    f = box["factor"]
    B: list = [("h", 2, f"The claims for every inertia in [I / {f:g}, {f:g} I]")]
    B.append(
        (
            "p",
            "The paper omits the PERA inertias, so every verdict above rests on an estimate. Here each inertia "
            f"ranges independently over [I_k / {f:g}, {f:g} I_k] around the assumed value; the verdict is decided "
            f"on the same true rates at each inertia. Basis: {box['basis']}.",
        )
    )
    rows = []
    for c in box["claims"]:
        rows.append(
            [
                c["statement"],
                c["nominal_verdict"],
                f"**{c['box_verdict']}** ({100 * c['fraction_of_grid_holding']:.0f} % of the grid)",
                f"{c['min_margin']:+.3g} at {_theta(c['min_margin_at'])}",
                f"{c['max_margin']:+.3g} at {_theta(c['max_margin_at'])}",
                _theta(c["boundary"]) if c["boundary"] else "-",
            ]
        )
    B.append(
        (
            "table",
            ["claim", "assumed inertias", "over the box", "smallest margin", "largest margin", "changes near"],
            rows,
        )
    )
    band_rows = []
    for name, b in box["bands"].items():
        band_rows.append(
            [name, f"{b['overall'][0]:.4g} .. {b['overall'][1]:.4g}", _theta(b["slowest_at"])]
            + [f"{lo:.4g} .. {hi:.4g}" for lo, hi in b["joints"]]
        )
    n = len(result.q_star)
    B.append(("table", ["set", "true rate [1/s]", "slowest at"] + [f"q{i + 1} [1/s]" for i in range(n)], band_rows))
    if "bands" in fig_paths:
        B.append(("img", fig_paths["bands"], FIGURES["bands"][1]))
    return B


def _theta(theta) -> str:
    return ", ".join(f"{k} = {v:.4g}" for k, v in theta.items())
