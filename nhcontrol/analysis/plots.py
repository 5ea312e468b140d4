"""Figures of the analysis: pole maps, Bode and Nyquist plots, margins versus ε."""

from __future__ import annotations

import warnings

# No backend is forced: headless machines fall back to Agg by themselves, and
# a notebook keeps its inline backend.
import control as ct
import matplotlib.pyplot as plt
import numpy as np

from ..registry import ESTIMATORS
from .margins import frequency_grid

__all__ = ["plot_hgo_poles", "plot_closed_loop_poles", "plot_bode", "plot_nyquist",
           "plot_margins_vs_eps", "plot_heading"]


def _complex(pairs) -> np.ndarray:
    a = np.asarray(pairs, float).reshape(-1, 2)
    return a[:, 0] + 1j * a[:, 1]


def _pole_axes(ax, title):
    ax.set_xscale("symlog", linthresh=1.0)
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set(xlabel="Re s [rad/s] (symlog)", ylabel="Im s [rad/s]", title=title)
    ax.grid(True, which="both", alpha=0.3)


def _plot_observer_poles(observer: dict, name: str):
    """One observer's linearized error poles against its equivalent HGO's roots (no ε sweep)."""
    fig, ax = plt.subplots(figsize=(7, 5))
    got = _complex(observer["poles"])
    ax.plot(got.real, got.imag, "x", ms=9, mew=2, label=f"{name}, linearized at e = 0")
    if observer.get("analytic") is not None:
        exp = _complex(observer["analytic"])
        ax.plot(exp.real, exp.imag, "o", mfc="none", ms=12, label="equivalent HGO, analytic")
    _pole_axes(ax, f"{name} error poles")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def plot_hgo_poles(observer: dict, name: str = "HGO"):
    """Observer error poles over the ε sweep, and |λ| · ε (the 1/ε scaling).

    Without a sweep (an observer without ε, the STA): its poles against
    those of its equivalent HGO.
    """
    sweep = observer.get("eps_sweep")
    if not sweep:
        return _plot_observer_poles(observer, name)
    fig, ax = plt.subplots(1, 2, figsize=(12, 5))
    cmap = plt.get_cmap("viridis")
    for k, row in enumerate(sweep):
        c = cmap(k / max(len(sweep) - 1, 1))
        got = _complex(row["poles"])
        ax[0].plot(got.real, got.imag, "x", color=c, ms=8, label=f"ε = {row['eps']:g}")
        if row.get("analytic") is not None:
            exp = _complex(row["analytic"])
            ax[0].plot(exp.real, exp.imag, "o", mfc="none", color=c, ms=11)
    _pole_axes(ax[0], f"{name} error poles (×: linearized, ○: analytic)")
    ax[0].legend(fontsize=8)
    eps = np.array([row["eps"] for row in sweep])
    mags = np.array([np.abs(_complex(row["poles"])[1:]) for row in sweep])
    per_channel = mags.shape[1] // 2  # 2 (HGO pairs) or 3 (extended HGO cubics)
    for i, channel in enumerate(("ξ1 channel", "ξ2 channel")):
        ax[1].loglog(eps, mags[:, per_channel * i], "o-", label=f"|λ| of the {channel}")
    if observer.get("gains"):
        ax[1].loglog(eps, np.full(eps.shape, observer["gains"]["L_eta"]), "s--",
                     label="|λ| of η̂ (Lη)")
    ax[1].loglog(eps, mags[0, 0] * eps[0] / eps, "k:", label="∝ 1/ε")
    ax[1].set(xlabel="ε", ylabel="|λ| [rad/s]", title="pole magnitude versus ε")
    ax[1].grid(True, which="both", alpha=0.3)
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    return fig


def plot_closed_loop_poles(closed_loop: dict, other_poles, other_name: str):
    """Closed-loop poles of the analysed loop and of the other estimator's."""
    fig, ax = plt.subplots(figsize=(7, 5))
    p = _complex(closed_loop["poles"])
    q = _complex(other_poles)
    ax.plot(p.real, p.imag, "x", ms=9, mew=2, label=f"{closed_loop['estimator']} feedback")
    ax.plot(q.real, q.imag, "o", mfc="none", ms=11, label=f"{other_name} feedback")
    verdict = "Hurwitz" if closed_loop["hurwitz"] else "NOT Hurwitz"
    _pole_axes(ax, f"linearized tracking loop on the circle: {verdict}, "
                   f"max Re = {closed_loop['max_real']:.3g}")
    ax.legend()
    fig.tight_layout()
    return fig


def plot_bode(loops: dict, brk: str, channels, omega=None):
    """Bode plots of the loop-at-a-time L of ``brk``, state vs observer, both channels.

    From 1e-3 rad/s: below it the curves are set by the open-loop poles at
    the origin, which the linearization resolves only to round-off.
    """
    omega = np.logspace(-3, 5, 1500) if omega is None else omega
    systems, labels = [], []
    present = dict.fromkeys(k[0] for k in loops)
    order = list(ESTIMATORS)  # the registry's order: state feedback, then the observers
    for est in sorted(present, key=lambda e: order.index(e) if e in order else len(order)):
        for ch in channels:
            if (est, brk, ch) in loops:
                systems.append(loops[(est, brk, ch)])
                labels.append(f"{ch} ({est})")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cplt = ct.bode_plot(systems, omega, label=labels, display_margins=False, dB=True,
                            title=f"loop broken at {brk}: L = −G")
    cplt.figure.set_size_inches(9, 7)
    return cplt.figure


def plot_nyquist(loops: dict, brk: str, channels, estimator: str, omega=None):
    """Nyquist plots of the loop-at-a-time L of ``brk`` for ``estimator``."""
    omega = frequency_grid(3000) if omega is None else omega
    systems = [loops[(estimator, brk, ch)] for ch in channels]
    fig, ax = plt.subplots(figsize=(7, 6))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ct.nyquist_plot(systems, omega, ax=ax, label=[f"{ch} ({estimator})" for ch in channels],
                        unit_circle=True, title=f"Nyquist, loop broken at {brk}")
    ax.set_title(f"Nyquist, loop broken at {brk}: L = −G ({estimator})")
    return fig


def plot_margins_vs_eps(rows: list, state_summary: dict, observer: str = "hgo"):
    """Torque-break margins of the observer loop versus ε, state feedback as reference lines."""
    ok = [r for r in rows if r.get("hurwitz")]
    eps = np.array([r["eps"] for r in ok])
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.5))
    for k, ch in enumerate(("tau_r", "tau_l")):
        gm = [r[ch]["gain_margin_upper_db"] for r in ok]
        label = f"{ch} ({observer})"
        ax[0].semilogx(eps, [np.nan if g is None else g for g in gm], "o-", label=label)
        ax[1].semilogx(eps, [r[ch]["phase_margin"] for r in ok], "o-", label=label)
        ax[2].semilogx(eps, [r[ch]["disk_alpha"] for r in ok], "o-", label=label)
        sf = state_summary[f"torque.{ch}"]
        ax[1].axhline(sf["phase_margin"], ls="--", color=f"C{k}", label=f"{ch} (state)")
        ax[2].axhline(sf["disk_alpha"], ls="--", color=f"C{k}", label=f"{ch} (state)")
    ax[2].semilogx(eps, [r["mimo_disk_alpha"] for r in ok], "ks-", label=f"MIMO ({observer})")
    ax[2].axhline(state_summary["torque.mimo_disk_alpha"], ls=":", color="k", label="MIMO (state)")
    ax[0].set(xlabel="ε", ylabel="dB", title="upper gain margin at the wheel torque "
                                                "(state feedback: ∞)")
    ax[1].set(xlabel="ε", ylabel="deg", title="phase margin")
    ax[2].set(xlabel="ε", ylabel="α", title="disk margin (skew 0)")
    for a in ax:
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    return fig


def plot_heading(heading: dict):
    """Posture: heading poles across the C2 band, analytic and linearized."""
    fig, ax = plt.subplots(figsize=(7, 5))
    p, a = _complex(heading["poles"]), _complex(heading["analytic"])
    ax.plot(p.real, p.imag, "x", ms=10, mew=2, label="linearized closed loop")
    ax.plot(a.real, a.imag, "o", mfc="none", ms=12, label="roots of s² + K2 s + K1")
    for end, row in zip(("(1 − a1)", "(1 + a1)"), heading["c2"]["band"]):
        b = _complex(row["poles"])
        ax.plot(b.real, b.imag, "d", label=f"band end γ1/μ1 × {end}")
    c2 = heading["c2"]
    _pole_axes(ax, f"heading subsystem Σ1; C2 {'holds' if c2['holds'] else 'FAILS'}: "
                   f"min K2² − 4K1 = {c2['margin_linearized']:.4g}")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig
