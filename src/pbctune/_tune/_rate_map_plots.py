"""Figures of a `RateMap`: the curve of one gain and the heat map of two (Section 4's guideline marked)."""

from __future__ import annotations

import numpy as np

__all__ = ["plot_curve", "plot_heat_map"]


def plot_curve(rm, ax, joints, paper):
    """One gain: true local rate, joints' slowest modes, certified rates, (13), the guideline and its misses."""
    name = rm.gains[0]
    v, r = rm.values[0], rm.true_rate
    s = rm.guideline[0]
    miss = rm.guideline_misses()
    first = True
    for a, b in _runs(miss):
        ax.axvspan(
            v[a],
            v[b + 1],
            color="tab:red",
            alpha=0.12,
            lw=0,
            label="guideline misses: rate falls as " + name + (" rises" if s > 0 else " falls") if first else None,
        )
        first = False
    if joints:
        jv = _joint_of(rm.space, name)
        for j in range(rm.joint_rates.shape[-1]):
            jr = rm.joint_rates[:, j]
            if np.any(np.isfinite(jr)):
                ax.plot(v, jr, lw=1.4 if j == jv else 0.8, ls="--", color=f"C{j}", label=f"joint {j + 1} slowest mode")
        if jv is not None and np.any(np.isfinite(rm.joint_rates[:, jv])):
            real = rm.joint_real[:, jv]
            if real.any() and not real.all() and not real[0]:
                c = int(np.argmax(real))
                ax.axvline(v[c], color=f"C{jv}", lw=0.8, ls="-.")
                ax.annotate(
                    f"joint {jv + 1}: overdamped beyond",
                    (v[c], 0.97),
                    xycoords=("data", "axes fraction"),
                    fontsize=7,
                    color=f"C{jv}",
                    ha="left",
                    va="top",
                    xytext=(3, 0),
                    textcoords="offset points",
                )
    ax.plot(v, r, color="k", lw=2.0, label="true local rate (-max Re lambda)")
    c = rm.cert["certified"]
    if np.any(rm.cert_mask & np.isfinite(c)):
        ax.plot(
            v[rm.cert_mask],
            c[rm.cert_mask],
            "o",
            color="tab:red",
            ms=6,
            mfc="none",
            mew=1.6,
            label="certified rate (optimized S)",
        )
    base = rm.base.get(name)
    if base is not None and v.min() <= base <= v.max():
        ax.axvline(base, color="0.4", lw=0.8, ls=":", label=f"design point {name} = {base:.4g}")
    ax.set_xlabel(name)
    ax.set_ylabel("rate [1/s]")
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    if paper and np.any(rm.cert_mask & np.isfinite(rm.cert["paper"])):
        ax2 = ax.twinx()
        pm = rm.cert_mask & np.isfinite(rm.cert["paper"])
        ax2.plot(v[pm], rm.cert["paper"][pm], "x", color="0.45", ms=6, label="paper (13) as printed (not a bound)")
        ax2.set_ylabel("paper (13) as printed [1/s]", color="0.45")
        ax2.tick_params(axis="y", colors="0.45")
        ax2.ticklabel_format(axis="y", useOffset=False)
        ax2.set_ylim(0, 1.25 * float(np.nanmax(rm.cert["paper"][pm])) or 1.0)
        h2, l2 = ax2.get_legend_handles_labels()
    else:
        h2, l2 = [], []
    h1, l1 = ax.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=3, frameon=False)
    word = {1: f"raise {name} => faster", -1: f"lower {name} => faster", 0: "no direction stated"}[s]
    ax.annotate(
        "",
        xy=(0.97 if s >= 0 else 0.03, 1.03),
        xytext=(0.03 if s >= 0 else 0.97, 1.03),
        xycoords="axes fraction",
        arrowprops=dict(arrowstyle="->", color="tab:blue", lw=1.5) if s else dict(arrowstyle="-", color="0.6", lw=1.0),
    )
    ax.set_title(f"{rm.space.system.name}: rate vs {name}   (guideline, Sec. 4: {word})", fontsize=9, pad=14)


def plot_heat_map(rm, ax):
    """Two gains: heat map of the true local rate, certified points, design point, guideline misses hatched."""
    import matplotlib.pyplot as plt

    (n0, n1), (v0, v1) = rm.gains, rm.values
    r = rm.true_rate
    pc = ax.pcolormesh(v1, v0, r, shading="auto", cmap="viridis")
    cb = plt.colorbar(pc, ax=ax)
    cb.set_label("true local rate [1/s]")
    if np.all(np.isfinite(r)) and np.nanmax(r) > np.nanmin(r):
        cs = ax.contour(v1, v0, r, levels=8, colors="w", linewidths=0.6)
        ax.clabel(cs, fontsize=6, fmt="%.3g")
    miss = rm.guideline_misses()
    if miss.any() and not miss.all():
        ax.contourf(v1, v0, miss.astype(float), levels=[0.5, 1.5], colors="none", hatches=["//"])
        ax.contour(v1, v0, miss.astype(float), levels=[0.5], colors="tab:red", linewidths=1.2)
    elif miss.all():
        ax.text(
            0.5,
            0.02,
            "guideline misses everywhere on this grid",
            transform=ax.transAxes,
            ha="center",
            color="tab:red",
            fontsize=8,
        )
    cm = rm.cert_mask & np.isfinite(rm.cert["certified"])
    if cm.any():
        I, J = np.nonzero(cm)
        ax.plot(v1[J], v0[I], "o", ms=3, color="w")
        for i, j in zip(I, J):
            ax.annotate(
                f"{rm.cert['certified'][i, j]:.3g}",
                (v1[j], v0[i]),
                fontsize=6,
                color="w",
                xytext=(2, 2),
                textcoords="offset points",
            )
    b0, b1 = rm.base.get(n0), rm.base.get(n1)
    if b0 is not None and b1 is not None:
        ax.plot([b1], [b0], "*", color="tab:orange", ms=11, label="design point")
    g = rm.guideline
    if any(g):
        dx, dy = 0.14 * g[1], 0.14 * g[0]
        cx, cy = 0.14, 0.84
        ax.annotate(
            "",
            xy=(cx + dx / 2, cy + dy / 2),
            xytext=(cx - dx / 2, cy - dy / 2),
            xycoords="axes fraction",
            textcoords="axes fraction",
            arrowprops=dict(arrowstyle="-|>", color="w", lw=2.2),
        )
        ax.text(
            cx,
            cy - 0.13,
            f"guideline (Sec. 4):\n{_dir_text(rm.gains, g)} => faster",
            transform=ax.transAxes,
            ha="center",
            va="top",
            fontsize=7,
            color="k",
            bbox=dict(boxstyle="round", fc="w", ec="tab:red", alpha=0.85),
        )
    ax.set_xlabel(n1)
    ax.set_ylabel(n0)
    ax.set_title(f"{rm.space.system.name}: true local rate (hatched: the guideline's direction lowers it)", fontsize=9)


def _runs(mask):
    """Contiguous runs ``(start, end)`` of True in a 1-D mask."""
    out, start = [], None
    for i, m in enumerate(list(mask) + [False]):
        if m and start is None:
            start = i
        elif not m and start is not None:
            out.append((start, i - 1))
            start = None
    return out


def _joint_of(space, name):
    if space.kind != "pid":
        return None
    i = space.index(name)
    mat, a, b = space.layout[i]
    return a if a == b else None


def _dir_text(gains, signs):
    return ", ".join(f"{'+' if s > 0 else '-' if s < 0 else '0'}{g}" for g, s in zip(gains, signs))
