"""Figures of the reproduction (Fig. 2, Fig. 3, joints, joint errors, decay)."""

from __future__ import annotations

import os

import numpy as np

from ._results import _num

__all__ = ["write_figures"]


_COLORS = {"S1": "tab:blue", "S2": "tab:orange", "S3": "tab:green"}


# identical curves (e.g. q1 in S1 and S2) stay visible: S1 wide and light underneath, S3 dashed on top
_STYLE = {"S1": dict(lw=3.2, alpha=0.55), "S2": dict(lw=1.6), "S3": dict(lw=1.4, ls=(0, (5, 2)))}


_ENV_COLORS = {"corrected": "tab:green", "sharp": "tab:purple", "optimized": "tab:red"}


FIGURES = {
    "fig2": (
        "fig2_S1_vs_S2.png",
        "In the spirit of the paper's Fig. 2: S1 against S2 (K_I3 = 350 against 200); left "
        "the shoulder yaw q1 that the paper's figure shows, right the elbow yaw q3 where the paper says the effect "
        "shows.",
    ),
    "fig3": (
        "fig3_S1_vs_S3.png",
        "In the spirit of the paper's Fig. 3: S1 against S3 (K_P2 = 15 against 1); the "
        "elbow pitch q2 that the paper's figure shows, and the elbow yaw q3 (the paper: \"particularly for P_E "
        'and Y_E").',
    ),
    "joints": ("joints.png", "All joints, all gain sets, from q0 at rest."),
    "joint_errors": (
        "joint_errors_log.png",
        "|q_i(t) - q*_i| on a log scale; dotted: slopes of the per-joint true "
        "rates, drawn one decade above the trajectory from where it is 1e-4 of its largest error.",
    ),
    "decay": (
        "decay_envelopes.png",
        "||x(t) - x*|| on a log scale against the slope of the true local rate (dashed, one "
        "decade below) and each certified envelope, which applies from the moment the trajectory enters that certificate's sublevel "
        "set {S <= c} (marked).",
    ),
    "bands": (
        "rate_bands.png",
        "True local rates (overall and per joint) of S1-S3 for every inertia of the box (each I_k from I_k / F to F I_k): the bar "
        "spans the smallest to the largest rate found over the box, the dot is the assumed inertias' rate.",
    ),
}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _t_view(result):
    """Horizon for the linear-scale joint plots: long enough to see every joint settle."""
    st = np.concatenate([r.settling_times for r in result.sets.values()])
    st = st[np.isfinite(st)]
    if len(st) == 0:
        return result.t_final
    return float(min(result.t_final, max(0.25, 1.4 * st.max())))


def _joint_axes(ax, result, names, joint, tmax):
    for s in names:
        r = result.sets[s]
        sim = r.simulation
        k = sim.t <= tmax
        ax.plot(
            sim.t[k],
            sim.q[0, k, joint],
            color=_COLORS.get(s),
            **_STYLE.get(s, {}),
            label=f"{s}: kp = {r.gains['kp'][joint]:g}, ki = {r.gains['ki'][joint]:g}",
        )
    ax.axhline(result.q_star[joint], color="k", ls="--", lw=0.9, label=f"q*{joint + 1} = {result.q_star[joint]:g}")
    ax.set_ylabel(f"q{joint + 1} [rad]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="best")


def write_figures(result, out_dir) -> dict:
    """Write the figures of the report into ``out_dir``; returns ``name -> path``.

    Parameters
    ----------
    result : ReproduceResult
    out_dir : str

    Returns
    -------
    dict
        Keys ``fig2``, ``fig3``, ``joints``, ``joint_errors``, ``decay``.
    """
    from .._util._io import atomic_savefig
    from ._section5 import JOINT_NAMES

    plt = _plt()
    paths = {}
    tmax = _t_view(result)
    names = list(result.sets)

    def save(fig, key):
        p = os.path.join(out_dir, FIGURES[key][0])
        atomic_savefig(fig, p, dpi=120, bbox_inches="tight")
        plt.close(fig)
        paths[key] = p

    for key, pair, joints in (("fig2", ("S1", "S2"), (0, 2)), ("fig3", ("S1", "S3"), (1, 2))):
        if not all(s in result.sets for s in pair):
            continue
        fig, axs = plt.subplots(1, len(joints), figsize=(5.2 * len(joints), 3.6))
        for ax, joint in zip(np.atleast_1d(axs), joints):
            _joint_axes(ax, result, pair, joint, tmax)
            ax.set_xlabel("t [s]")
            rates = ", ".join(f"{s} {result.sets[s].joint_true_rates[joint]:.4g}/s" for s in pair)
            ax.set_title(f"{JOINT_NAMES[joint]} (q{joint + 1}): true joint rates {rates}", fontsize=9)
        save(fig, key)

    n = len(result.q_star)
    fig, axs = plt.subplots(n, 1, figsize=(7, 2.4 * n), sharex=True)
    for j in range(n):
        _joint_axes(axs[j], result, names, j, tmax)
        axs[j].set_title(JOINT_NAMES[j], fontsize=9)
    axs[-1].set_xlabel("t [s]")
    save(fig, "joints")

    fig, axs = plt.subplots(n, 1, figsize=(7, 2.6 * n), sharex=True)
    for j in range(n):
        ax = axs[j]
        floor, top = np.inf, 0.0
        for s in names:
            r = result.sets[s]
            sim = r.simulation
            e = np.abs(sim.joint_errors()[0, :, j])
            ax.semilogy(
                sim.t,
                np.maximum(e, 1e-300),
                color=_COLORS.get(s),
                **_STYLE.get(s, {}),
                label=f"{s}: true {r.joint_true_rates[j]:.4g}/s, empirical {_num(r.joint_empirical_rates[j], 4)}/s",
            )
            e0 = max(e[0], e.max())
            floor = min(floor, 1e-10 * e0)
            idx = np.nonzero(e > 1e-4 * e0)[0]
            if len(idx) and idx[-1] + 1 < len(sim.t):
                ta = sim.t[idx[-1] + 1]
                tt = sim.t[sim.t >= ta - 0.05 * sim.t[-1]]
                ax.semilogy(
                    tt, 1e-3 * e0 * np.exp(-r.joint_true_rates[j] * (tt - ta)), color=_COLORS.get(s), ls=":", lw=1.2
                )
            top = max(top, 3 * e0)
        ax.set_ylim(max(floor, 1e-14), top)
        ax.set_ylabel(f"|q{j + 1} - q*{j + 1}| [rad]")
        ax.set_title(JOINT_NAMES[j], fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    axs[-1].set_xlabel("t [s]")
    save(fig, "joint_errors")

    fig, axs = plt.subplots(1, len(names), figsize=(4.6 * len(names), 4))
    axs = np.atleast_1d(axs)
    for ax, s in zip(axs, names):
        r = result.sets[s]
        cert, sim = r.certificate, r.simulation
        en = sim.error_norm()[0]
        top = 3 * en.max()
        ax.semilogy(sim.t, en, color="k", lw=1.3, label="||x(t) - x*|| from q0")
        ents = [e for e in r.entry.values() if e is not None]
        if ents:
            j0 = min(e["index"] for e in ents)
            tt = sim.t[j0:]
            ax.semilogy(
                tt,
                0.1 * en[j0] * np.exp(-cert.true_local_rate * (tt - sim.t[j0])),
                "k--",
                lw=0.9,
                label=f"slope of the true local rate {cert.true_local_rate:.4g}/s",
            )
        for w, e in r.entry.items():
            if e is None:
                continue
            j = e["index"]
            tt = sim.t[j:]
            env = cert.envelope(tt - sim.t[j], sim.x[0, j], w)
            ax.semilogy(
                tt, env, color=_ENV_COLORS.get(w), lw=1.4, label=f"{w} envelope, alpha = {_num(e['rate'], 4)}/s"
            )
            ax.plot([sim.t[j]], [en[j]], "o", color=_ENV_COLORS.get(w), ms=5)
            ax.axvline(sim.t[j], color=_ENV_COLORS.get(w), lw=0.6, ls=":")
            top = max(top, 3 * env[0])
        ax.set_ylim(max(en.min(), en.max() * 1e-12), top)
        ax.set_xlabel("t [s]")
        ax.set_title(f"{s}: decay and certified envelopes", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=6.5, loc="upper center", bbox_to_anchor=(0.5, -0.14), frameon=False)
    axs[0].set_ylabel("||x - x*||  (x = (q, p))")
    save(fig, "decay")
    if getattr(result, "inertia_box", None) is not None:
        save(_bands_figure(plt, result), "bands")
    return paths


def _bands_figure(plt, result):
    """The true rates' bands over the inertia box: per quantity (overall, q1..qn) one bar per gain set."""
    box = result.inertia_box
    names = list(result.sets)
    n = len(result.q_star)
    labels = ["overall"] + [f"q{i + 1}" for i in range(n)]
    fig, ax = plt.subplots(figsize=(7.5, 3.8))
    width = 0.8 / len(names)
    for j, name in enumerate(names):
        band = box["bands"][name]
        lo = [band["overall"][0]] + [b[0] for b in band["joints"]]
        hi = [band["overall"][1]] + [b[1] for b in band["joints"]]
        r = result.sets[name]
        nominal = [r.certificate.true_local_rate] + [float(v) for v in r.joint_true_rates]
        x = np.arange(len(labels)) - 0.4 + width * (j + 0.5)
        ax.bar(x, np.subtract(hi, lo), width * 0.8, bottom=lo, alpha=0.45, label=name, color=f"C{j}")
        ax.plot(x, nominal, "o", color=f"C{j}", ms=4)
    ax.set_xticks(np.arange(len(labels)), labels)
    ax.set_ylabel("true local rate [1/s]")
    f = box["factor"]
    ax.set_title(f"true rates for every inertia I_k in [I_k / {f:g}, {f:g} I_k] (dot: assumed inertias)", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(True, axis="y", alpha=0.3)
    return fig
