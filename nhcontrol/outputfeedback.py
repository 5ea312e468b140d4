"""Output feedback: the paper's Figures 4 and 6, Table 2, and the ε scaling.

Why the velocity estimation errors do not go to zero under the disturbance:
the HGO integrates the nominal model ξ̂̇2,2 = ᾱ + Γ̄0 + β̄0 τ. In closed loop
the controller cancels the disturbance, τ ≈ τd, so what the observer's model
misses in ξ̇2,2 is ≈ −β̄0 τd = −2 P4,0 τd(t) (equal torques on both wheels:
the P3 η terms cancel), 50 sin 3t m/s² for the paper's τd. A high-gain
observer turns an unknown input d into the estimation error
ε (h2,1/h2,2) d at frequencies well below its bandwidth, so

    |v − v̂| ≈ ε (h2,1 / h2,2) · 2 P4,0 · |τd|

0.27 m/s for the tracking gains, 0.17 m/s for the posture gains at
ε = 0.01, and linear in ε. :func:`velocity_error_bound` is that formula;
``tests/test_outputfeedback.py`` checks it on trajectories.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .io import save_figure, write_json, write_text
from .metrics import metrics
from .plotting import finish_figure, plt, signal
from .scenarios import get_scenario
from .simulate import simulate
from .systems.wmr import WMRParameters

__all__ = ["velocity_error_bound", "fig4", "fig6", "table2", "eps_scaling",
           "output_feedback_figures", "PAPER_TABLE2"]

#: The paper's Table 2 claims for its output-feedback circle run.
PAPER_TABLE2 = {"position_error_m": 0.001, "convergence_time_s": 2.0,
                "velocity_estimation_error": 0.0}


def velocity_error_bound(scenario: str = "circle", eps: float | None = None,
                         amplitude: float = 5.0, nominal: WMRParameters | None = None) -> float:
    """Predicted steady amplitude of |v − v̂| of the HGO under τd (module docstring)."""
    sc = get_scenario(scenario)
    eps = sc.eps if eps is None else eps
    _, _, h21, h22 = sc.observer
    return eps * h21 / h22 * 2 * (nominal or WMRParameters()).P4 * amplitude


def _pair(reference, **kw):
    """State feedback and HGO output feedback runs of one scenario."""
    return simulate(reference, **kw), simulate(reference, estimator="hgo", **kw)


def _estimation_errors(ax, resp, names=("x", "y", "theta")):
    t = resp.time
    for n in names:
        ax.plot(t, signal(resp, n) - signal(resp, f"{n}_hat"), label=rf"$e_{{{n}}}$")
    ax.set(xlabel="t [s]", title="(d) estimation errors (OFB)")
    ax.legend()


def _velocities(ax, sfb, ofb):
    for resp, style, lab in ((sfb, "-", "SFB"), (ofb, "--", "OFB")):
        ax.plot(resp.time, signal(resp, "v"), style, label=f"v {lab}")
        ax.plot(resp.time, signal(resp, "omega"), style, label=rf"$\omega$ {lab}")
    ax.set(xlabel="t [s]", title="(c) linear [m/s] and angular [rad/s] velocity")
    ax.legend(ncol=2)


def fig4(sfb, ofb):
    """Figure 4 layout: circle, SFB vs OFB (a) paths (b) x-error (c) v, ω (d) estimation errors."""
    fig, ax = plt.subplots(2, 2, figsize=(11, 8))
    ax[0, 0].plot(signal(sfb, "x_ref"), signal(sfb, "y_ref"), "k:", label="reference")
    ax[0, 0].plot(signal(sfb, "x"), signal(sfb, "y"), label="SFB")
    ax[0, 0].plot(signal(ofb, "x"), signal(ofb, "y"), "--", label="OFB (HGO)")
    ax[0, 0].set(xlabel="x [m]", ylabel="y [m]", aspect="equal", title="(a) path")
    ax[0, 0].legend()
    for resp, style, lab in ((sfb, "-", "SFB"), (ofb, "--", "OFB")):
        ax[0, 1].plot(resp.time, signal(resp, "x") - signal(resp, "x_ref"), style, label=lab)
    ax[0, 1].set(xlabel="t [s]", ylabel="$x_e$ [m]", title="(b) tracking error $x - x_r$")
    ax[0, 1].legend()
    _velocities(ax[1, 0], sfb, ofb)
    _estimation_errors(ax[1, 1], ofb)
    return finish_figure(fig, ax.flat, "Fig. 4: circle tracking, state vs output feedback "
                   "(+20 % parameters, disturbance)")


def fig6(sfb, ofb):
    """Figure 6 layout: posture, SFB vs OFB (a) path (b) pose (c) v, ω (d) estimation errors."""
    fig, ax = plt.subplots(2, 2, figsize=(11, 8))
    ax[0, 0].plot(signal(sfb, "x"), signal(sfb, "y"), label="SFB")
    ax[0, 0].plot(signal(ofb, "x"), signal(ofb, "y"), "--", label="OFB (HGO)")
    ax[0, 0].plot(0, 0, "k+", ms=12)
    ax[0, 0].set(xlabel="x [m]", ylabel="y [m]", aspect="equal", title="(a) path to the origin")
    ax[0, 0].legend()
    for n in ("x", "y", "theta"):
        ax[0, 1].plot(sfb.time, signal(sfb, n), label=f"{n} SFB")
        ax[0, 1].plot(ofb.time, signal(ofb, n), "--", label=f"{n} OFB")
    ax[0, 1].set(xlabel="t [s]", title="(b) pose [m, m, rad]")
    ax[0, 1].legend(ncol=2)
    _velocities(ax[1, 0], sfb, ofb)
    t = ofb.time
    for n, lab in (("x", "$e_x$"), ("y", "$e_y$"), ("theta", r"$e_\theta$")):
        ax[1, 1].plot(t, signal(ofb, n) - signal(ofb, f"{n}_hat"), label=lab)
    ax[1, 1].plot(t, signal(ofb, "v") - signal(ofb, "v_hat"), label="$e_v$")
    ax[1, 1].plot(t, signal(ofb, "omega") - signal(ofb, "omega_hat"), label=r"$e_\omega$")
    ax[1, 1].set(xlabel="t [s]", title="(d) estimation errors (OFB)", ylim=(-1, 1))
    ax[1, 1].legend(ncol=2)
    return finish_figure(fig, ax.flat, "Fig. 6: posture stabilization, state vs output feedback "
                   "(+20 % parameters, disturbance, torque bound 40 N m under OFB)")


def table2(ofb, ofb_nodist) -> dict:
    """Our Table 2 beside the paper's claims (output feedback, circle)."""
    rows = {}
    for key, resp in (("with_disturbance", ofb), ("without_disturbance", ofb_nodist)):
        m = metrics(resp, transient=5.0, tol=0.01)
        rows[key] = {"max_position_error_m": m["max_position_error"],
                     "rms_position_error_m": m["rms_position_error"],
                     "convergence_time_s": m["convergence_time"],
                     "convergence_time_5cm_s": metrics(resp, 5.0, tol=0.05)["convergence_time"],
                     "max_v_error": m["max_v_error"], "max_omega_error": m["max_omega_error"],
                     "peak_torque": m["peak_torque"]}
    rows["predicted_v_error"] = velocity_error_bound("circle")
    rows["paper"] = PAPER_TABLE2
    return rows


def table2_markdown(rows: dict) -> str:
    w, n = rows["with_disturbance"], rows["without_disturbance"]
    return "\n".join([
        "| Table 2 (OFB, circle, +20 %) | paper | ours, with τd | ours, without τd |",
        "|---|---|---|---|",
        f"| position error after 5 s [m] (max / RMS) | ≈ 0.001 | {w['max_position_error_m']:.4f} / "
        f"{w['rms_position_error_m']:.4f} | {n['max_position_error_m']:.2e} / "
        f"{n['rms_position_error_m']:.2e} |",
        f"| convergence time to 1 cm / 5 cm [s] | ≈ 2 | {w['convergence_time_s']:.2f} / "
        f"{w['convergence_time_5cm_s']:.2f} | {n['convergence_time_s']:.2f} / "
        f"{n['convergence_time_5cm_s']:.2f} |",
        f"| max velocity estimation error after 5 s, v [m/s] / ω [rad/s] | → 0 | "
        f"{w['max_v_error']:.3f} / {w['max_omega_error']:.1e} (predicted "
        f"{rows['predicted_v_error']:.3f}) | {n['max_v_error']:.1e} / {n['max_omega_error']:.1e} |",
        f"| peak torque [N m] | – | {w['peak_torque']:.1f} | {n['peak_torque']:.1f} |",
        "",
        "With the disturbance the velocity estimation errors do not go to zero: they settle "
        "at ε (h2,1/h2,2) 2 P4,0 |τd| (see `nhcontrol/outputfeedback.py`), and the position "
        "error at about 1 cm rather than the paper's 1 mm. Without the disturbance both vanish.",
    ])


def eps_scaling(eps_values=(0.02, 0.01, 0.005, 0.0025), t_final=15.0) -> dict:
    """Max |v − v̂| after the transient against ε (circle, +20 %, τd), with the prediction."""
    out = {"eps": list(eps_values), "max_v_error": [], "predicted": [], "max_position_error": []}
    for eps in eps_values:
        m = metrics(simulate("circle", estimator="hgo", eps=eps, t_final=t_final), transient=5.0)
        out["max_v_error"].append(m["max_v_error"])
        out["max_position_error"].append(m["max_position_error"])
        out["predicted"].append(velocity_error_bound("circle", eps))
    return out


def output_feedback_figures(out_dir: Path) -> list[Path]:
    """Write fig4.png, fig6.png, table2.{json,md} and eps_scaling.{json,png}."""
    out_dir = Path(out_dir)
    sfb, ofb = _pair("circle")
    ofb_nodist = simulate("circle", estimator="hgo", disturbance=False)
    written = [save_figure(fig4(sfb, ofb), out_dir / "fig4.png")]
    psfb, pofb = _pair("posture")
    written.append(save_figure(fig6(psfb, pofb), out_dir / "fig6.png"))
    rows = table2(ofb, ofb_nodist)
    rows["posture_ofb"] = metrics(pofb, transient=5.0)
    rows["posture_ofb"]["pose_at_10s"] = [float(signal(pofb, n)[-1]) for n in ("x", "y", "theta")]
    written.append(write_json(rows, out_dir / "table2.json"))
    written.append(write_text(table2_markdown(rows) + "\n", out_dir / "table2.md"))
    scaling = eps_scaling()
    written.append(write_json(scaling, out_dir / "eps_scaling.json"))
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.loglog(scaling["eps"], scaling["max_v_error"], "o-", label="measured")
    ax.loglog(scaling["eps"], scaling["predicted"], "k--", label=r"$\epsilon (h_{21}/h_{22}) 2P_4|\tau_d|$")
    ax.set(xlabel=r"$\epsilon$", ylabel=r"max $|v-\hat v|$ after 5 s [m/s]",
           title="HGO velocity error under the disturbance")
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    written.append(save_figure(fig, out_dir / "eps_scaling.png"))
    return written
