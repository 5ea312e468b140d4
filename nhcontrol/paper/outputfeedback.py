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
ε = 0.01, and linear in ε. :func:`nhcontrol.analysis.velocity_error_bound` is that formula;
``tests/test_outputfeedback.py`` checks it on trajectories.

The extended HGO (:func:`~nhcontrol.blocks.estimators.ehgo_estimator`)
estimates d itself, so only ḋ is unknown to it and

    |v − v̂| ≈ ε² (a2,1 / a2,3) · ω_d · 2 P4,0 · |τd|

(ω_d = 3 rad/s, the disturbance frequency): 3.8 mm/s for the tracking
gains, 4.5 mm/s for posture, quadratic in ε. With it the output-feedback
loop recovers the state-feedback errors (Freidovich and Khalil's
performance recovery), the paper's Table 2 values included.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..analysis.observer import velocity_error_bound
from ..io import save_figure, write_json, write_text
from ..metrics import metrics
from ..plotting import clip_view, plt, signal
from ..simulate import simulate

__all__ = ["fig4", "fig6", "table2", "posture_table", "eps_scaling",
           "eps_scaling_figure", "output_feedback_figures", "PAPER_TABLE2", "POSTURE_RUNS"]

#: The paper's Table 2 claims for its output-feedback circle run.
PAPER_TABLE2 = {"position_error_m": 0.001, "convergence_time_s": 2.0,
                "velocity_estimation_error": 0.0}


def _runs(reference, **kw):
    """State feedback and the HGO, extended-HGO and super-twisting output feedback runs."""
    return {est: simulate(reference, estimator=est, **kw)
            for est in ("state", "hgo", "ehgo", "sta")}


_STYLE = {"state": ("-", "SFB"), "hgo": ("--", "OFB (HGO)"), "ehgo": (":", "OFB (extended HGO)")}
_COLOR = {"state": "C0", "hgo": "C1", "ehgo": "C2"}


def _layout(title):
    """A 2 × 2 figure whose lower panels (c) and (d) are split in two, one unit each.

    Returns the figure and the axes ``a, b, (c1, c2), (d1, d2)``.
    """
    fig = plt.figure(figsize=(11, 9), layout="constrained")
    gs = fig.add_gridspec(2, 2)
    a, b = fig.add_subplot(gs[0, 0]), fig.add_subplot(gs[0, 1])
    split = []
    for cell in (gs[1, 0], gs[1, 1]):
        sub = cell.subgridspec(2, 1, hspace=0.0)
        top = fig.add_subplot(sub[0])
        bottom = fig.add_subplot(sub[1], sharex=top)
        top.tick_params(labelbottom=False)
        bottom.set_xlabel("t [s]")
        split.append((top, bottom))
    fig.suptitle(title)
    return fig, a, b, split[0], split[1]


def _finish(fig):
    for ax in fig.axes:
        ax.grid(True, alpha=0.3)
    return fig


def _twin(ax, ylabel, curves, color):
    """A right-hand axis for another unit, its label in the colour of its curves; one legend
    for the curves of both axes. ``curves``: (t, samples, label)."""
    twin = ax.twinx()
    for t, y, label in curves:
        twin.plot(t, y, color=color, lw=1.0, label=label)
    twin.set_ylabel(ylabel, color=color)
    twin.tick_params(axis="y", colors=color)
    handles = ax.get_lines() + twin.get_lines()
    ax.legend(handles=handles, labels=[h.get_label() for h in handles], fontsize="x-small",
              loc="lower right", ncol=len(handles), framealpha=0.9)
    return twin


def _velocities(axes, runs):
    """(c): v [m/s] above, ω [rad/s] below, every run."""
    ax_v, ax_w = axes
    for key, resp in runs.items():
        style, lab = _STYLE[key]
        ax_v.plot(resp.time, signal(resp, "v"), style, color=_COLOR[key], label=lab)
        ax_w.plot(resp.time, signal(resp, "omega"), style, color=_COLOR[key], label=lab)
    ax_v.set(ylabel="v [m/s]", title="(c) linear and angular velocity")
    ax_w.set(ylabel=r"$\omega$ [rad/s]")
    ax_v.legend(fontsize="small")


def _as_runs(sfb, ofb, ext):
    return {k: r for k, r in (("state", sfb), ("hgo", ofb), ("ehgo", ext)) if r is not None}


def _after(t, y, t0):
    return y[t >= t0]


#: Observer peaking ends within this time [s]; the estimation-error panels are scaled to
#: what follows it (the title says so).
PEAKING = 0.5


def fig4(sfb, ofb, ext=None):
    """Figure 4 layout: circle, SFB vs OFB (a) paths (b) x-error (c) v, ω (d) estimation errors.

    ``ext``, optional: the extended-HGO run, drawn dotted beside the paper's two.
    """
    runs = _as_runs(sfb, ofb, ext)
    fig, a, b, c, d = _layout("Fig. 4: circle tracking, state vs output feedback "
                              "(+20 % parameters, disturbance)")
    a.plot(signal(sfb, "x_ref"), signal(sfb, "y_ref"), "k:", lw=0.8, label="reference")
    for key, resp in runs.items():
        style, lab = _STYLE[key]
        a.plot(signal(resp, "x"), signal(resp, "y"), style, color=_COLOR[key], label=lab)
        b.plot(resp.time, signal(resp, "x") - signal(resp, "x_ref"), style, color=_COLOR[key],
               label=lab)
    # datalim: the axes fill their cell, so the legend has room inside them
    a.set(xlabel="x [m]", ylabel="y [m]", title="(a) path")
    a.set_aspect("equal", adjustable="datalim")
    a.legend(fontsize="small", loc="lower left")
    b.set(xlabel="t [s]", ylabel="$x_e$ [m]", title="(b) tracking error $x - x_r$")
    b.legend()
    _velocities(c, runs)
    t = ofb.time
    err = {n: signal(ofb, n) - signal(ofb, f"{n}_hat") for n in ("x", "y", "theta", "v", "omega")}
    d[0].plot(t, err["x"], color="C0", label="$e_x$")
    d[0].plot(t, err["y"], color="C1", label="$e_y$")
    d[0].set(ylabel="$e_x$, $e_y$ [m]",
             title=f"(d) estimation errors, OFB (HGO; peaking before {PEAKING:g} s off scale)")
    clip_view(d[0], [_after(t, err["x"], PEAKING), _after(t, err["y"], PEAKING)])
    right = _twin(d[0], r"$e_\theta$ [rad]", [(t, err["theta"], r"$e_\theta$ (right)")], "C2")
    clip_view(right, [_after(t, err["theta"], PEAKING)])
    d[1].plot(t, err["v"], color="C3", label="$e_v$")
    d[1].set(ylabel="$e_v$ [m/s]")
    clip_view(d[1], [_after(t, err["v"], PEAKING)])
    right = _twin(d[1], r"$e_\omega$ [rad/s]", [(t, err["omega"], r"$e_\omega$ (right)")], "C4")
    clip_view(right, [_after(t, err["omega"], PEAKING)])
    return _finish(fig)


def fig6(sfb, ofb, ext=None):
    """Figure 6 layout: posture, SFB vs OFB (a) path (b) pose (c) v, ω (d) estimation errors.

    ``ext``, optional: the extended-HGO run, drawn dotted beside the paper's two.
    (d) is scaled to the errors after :data:`PEAKING` s; the observers' peaking
    before it leaves the view.
    """
    runs = _as_runs(sfb, ofb, ext)
    fig, a, b, c, d = _layout("Fig. 6: posture stabilization, state vs output feedback "
                              "(+20 % parameters, disturbance, torque bound 40 N m under OFB)")
    for key, resp in runs.items():
        style, lab = _STYLE[key]
        a.plot(signal(resp, "x"), signal(resp, "y"), style, color=_COLOR[key], label=lab)
    a.plot(0, 0, "k+", ms=12)
    a.set(xlabel="x [m]", ylabel="y [m]", title="(a) path to the origin")
    a.set_aspect("equal", adjustable="datalim")
    a.legend(fontsize="small")
    for n, color in (("x", "C0"), ("y", "C1")):
        b.plot(sfb.time, signal(sfb, n), color=color, label=f"{n} SFB")
        b.plot(ofb.time, signal(ofb, n), "--", color=color, label=f"{n} OFB")
    b.set(xlabel="t [s]", ylabel="x, y [m]", title=r"(b) pose (θ: right axis)")
    right = b.twinx()
    right.plot(sfb.time, signal(sfb, "theta"), color="C4", label=r"$\theta$ SFB")
    right.plot(ofb.time, signal(ofb, "theta"), "--", color="C4", label=r"$\theta$ OFB")
    right.set_ylabel(r"$\theta$ [rad]", color="C4")
    handles = b.get_lines() + right.get_lines()
    b.legend(handles=handles, labels=[h.get_label() for h in handles], ncol=3,
             fontsize="small", loc="upper right")
    if ext is not None:  # the 1 cm scale where the two output-feedback runs differ
        inset = b.inset_axes([0.3, 0.15, 0.6, 0.38])
        k = ofb.time >= 5
        for key in ("hgo", "ehgo"):
            style, lab = _STYLE[key]
            inset.plot(runs[key].time[k], signal(runs[key], "x")[k], style, color=_COLOR[key],
                       label=f"x {lab}")
        inset.axhspan(-0.01, 0.01, color="0.9")
        inset.set_title("x [m] after 5 s (band: ±1 cm)", fontsize="small")
        inset.tick_params(labelsize="small")
        inset.legend(fontsize="x-small")
    _velocities(c, runs)
    t = ofb.time
    err = {n: signal(ofb, n) - signal(ofb, f"{n}_hat") for n in ("x", "y", "theta", "v", "omega")}
    d[0].plot(t, err["x"], color="C0", label="$e_x$")
    d[0].plot(t, err["y"], color="C1", label="$e_y$")
    d[0].set(ylabel="$e_x$, $e_y$ [m]",
             title=f"(d) estimation errors, OFB (peaking before {PEAKING:g} s off scale)")
    clip_view(d[0], [_after(t, err["x"], PEAKING), _after(t, err["y"], PEAKING)])
    right = _twin(d[0], r"$e_\theta$ [rad]", [(t, err["theta"], r"$e_\theta$ (right)")], "C2")
    clip_view(right, [_after(t, err["theta"], PEAKING)])
    d[1].plot(t, err["v"], color="C3", label="$e_v$ (HGO)")
    views = [_after(t, err["v"], PEAKING)]
    if ext is not None:
        e_ext = signal(ext, "v") - signal(ext, "v_hat")
        d[1].plot(ext.time, e_ext, "k:", label="$e_v$ (extended HGO)")
        views.append(_after(ext.time, e_ext, PEAKING))
    d[1].set(ylabel="$e_v$ [m/s]")
    clip_view(d[1], views)
    right = _twin(d[1], r"$e_\omega$ [rad/s]", [(t, err["omega"], r"$e_\omega$ (right)")],
                  "C4")
    clip_view(right, [_after(t, err["omega"], PEAKING)])
    return _finish(fig)


def _table_row(resp) -> dict:
    m = metrics(resp, transient=5.0, tol=0.01)
    return {"max_position_error_m": m["max_position_error"],
            "rms_position_error_m": m["rms_position_error"],
            "convergence_time_s": m["convergence_time"],
            "convergence_time_5cm_s": metrics(resp, 5.0, tol=0.05)["convergence_time"],
            "max_v_error": m["max_v_error"], "max_omega_error": m["max_omega_error"],
            "peak_torque": m["peak_torque"]}


def table2(ofb, ofb_nodist, ext=None, sta=None) -> dict:
    """Our Table 2 beside the paper's claims (output feedback, circle).

    ``ofb``/``ofb_nodist``: the HGO with and without τd; ``ext``, ``sta``,
    optional: the extended HGO and the super-twisting observer with τd.
    """
    rows = {"with_disturbance": _table_row(ofb), "without_disturbance": _table_row(ofb_nodist),
            "predicted_v_error": velocity_error_bound("circle")}
    if ext is not None:
        rows["extended_with_disturbance"] = _table_row(ext)
        rows["predicted_v_error_extended"] = velocity_error_bound("circle", estimator="ehgo")
    if sta is not None:
        rows["super_twisting_with_disturbance"] = _table_row(sta)
    rows["paper"] = PAPER_TABLE2
    return rows


def table2_markdown(rows: dict) -> str:
    cols = [("with_disturbance", "HGO, with τd", "predicted_v_error"),
            ("without_disturbance", "HGO, without τd", None),
            ("extended_with_disturbance", "extended HGO, with τd", "predicted_v_error_extended"),
            ("super_twisting_with_disturbance", "super-twisting, with τd", None)]
    cols = [c for c in cols if c[0] in rows]

    def line(label, paper, cell):
        cells = " | ".join(cell(rows[k], pred) for k, _, pred in cols)
        return f"| {label} | {paper} | {cells} |"

    def v_cell(r, pred):
        text = f"{r['max_v_error']:.2e} / {r['max_omega_error']:.1e}"
        return text + (f" (predicted {rows[pred]:.2e})" if pred else "")

    return "\n".join([
        "| Table 2 (OFB, circle, +20 %) | paper | " + " | ".join(c[1] for c in cols) + " |",
        "|---|---|" + "---|" * len(cols),
        line("position error after 5 s [m] (max / RMS)", "≈ 0.001",
             lambda r, _: f"{r['max_position_error_m']:.2e} / {r['rms_position_error_m']:.2e}"),
        line("convergence time to 1 cm / 5 cm [s]", "≈ 2",
             lambda r, _: f"{r['convergence_time_s']:.2f} / {r['convergence_time_5cm_s']:.2f}"),
        line("max velocity estimation error after 5 s, v [m/s] / ω [rad/s]", "→ 0", v_cell),
        line("peak torque [N m]", "–", lambda r, _: f"{r['peak_torque']:.1f}"),
        "",
        "With the disturbance the paper's HGO does not bring the velocity estimation errors to "
        "zero: they settle at ε (h2,1/h2,2) 2 P4,0 |τd| "
        "(`nhcontrol.analysis.velocity_error_bound`), and "
        "the position error at about 1 cm rather than the paper's 1 mm. Without the disturbance "
        "both vanish. The extended HGO (one disturbance-estimate state per channel, the same "
        "pairs times (s + √hi,2), the same ε) leaves only ε² (a2,1/a2,3) ω_d 2 P4,0 |τd| and "
        "recovers the state-feedback errors: the paper's Table 2 values. The super-twisting "
        "observer (Levant's gains on a bound of what the model misses, smoothed over δ = 1e-4) "
        "holds the velocity error at its smoothed equilibrium, ≈ 0.06 m/s, and never reaches the "
        "torque bound (`docs/estimators.md`).",
    ])


#: Output-feedback posture runs of :func:`posture_table`: label -> simulate() keywords.
POSTURE_RUNS = {"state feedback": dict(estimator="state"),
                "HGO, ε = 0.01 (paper)": dict(estimator="hgo"),
                "HGO, ε = 0.0025": dict(estimator="hgo", eps=0.0025),
                "extended HGO, ε = 0.01": dict(estimator="ehgo"),
                "super-twisting, δ = 1e-4": dict(estimator="sta")}


def posture_table(runs: dict | None = None) -> dict:
    """Posture from (5 m, 5 m, 90°), +20 %, τd: pose at t = 10 s and after 5 s, per estimator.

    ``runs``: label -> response (default: :data:`POSTURE_RUNS`, simulated).
    """
    runs = runs or {lab: simulate("posture", t_final=10.0, **kw)
                    for lab, kw in POSTURE_RUNS.items()}
    out = {}
    for lab, resp in runs.items():
        late = resp.time >= 5.0
        out[lab] = {"pose_at_10s": [float(signal(resp, n)[-1]) for n in ("x", "y", "theta")],
                    "max_abs_after_5s": [float(np.abs(signal(resp, n)[late]).max())
                                         for n in ("x", "y", "theta")],
                    "max_v_error": metrics(resp, 5.0)["max_v_error"],
                    "peak_torque": metrics(resp, 5.0)["peak_torque"]}
    return out


def posture_markdown(table: dict) -> str:
    lines = ["| Posture (5 m, 5 m, 90°) → 0, +20 %, τd | x, y, θ at 10 s [m, m, rad] | "
             r"max \|x\|, \|y\|, \|θ\| after 5 s | max \|v − v̂\| after 5 s [m/s] | peak τ [N m] |",
             "|---|---|---|---|---|"]
    for lab, r in table.items():
        pose = ", ".join(f"{v:.1e}" for v in r["pose_at_10s"])
        late = ", ".join(f"{v:.1e}" for v in r["max_abs_after_5s"])
        lines.append(f"| {lab} | {pose} | {late} | {r['max_v_error']:.1e} | "
                     f"{r['peak_torque']:.1f} |")
    lines += ["", "Output feedback starts from the paper's estimate (0, 0, 45°), 7 m off, with the "
              "40 N m torque bound. The paper's HGO leaves x oscillating by its velocity bias "
              "(≈ 2.6 cm at ε = 0.01, linear in ε): ε = 0.0025 brings it just under 1 cm; the "
              "extended HGO at the paper's ε = 0.01 matches state feedback; the super-twisting "
              "observer, whose injection is bounded, does not peak (28 N m at most)."]
    return "\n".join(lines)


def eps_scaling(eps_values=(0.02, 0.01, 0.005, 0.0025), t_final=15.0, tau_max=40.0) -> dict:
    """Max |v − v̂| after the transient against ε (circle, +20 %, τd), with the predictions.

    The peaking grows as ε shrinks (the extended HGO's faster: σ̂ ∝ 1/ε²):
    without a torque bound the extended-HGO circle run diverges within
    0.34 s at ε = 0.0025, so the sweep runs both observers with the
    posture scenario's ``tau_max`` = 40 N m (inactive after the transient:
    the state-feedback peak is 17.5 N m).

    Returns ``{"eps": [...], "tau_max": ..., "hgo": {...}, "ehgo": {...}}``,
    each estimator with ``max_v_error``, ``predicted`` and
    ``max_position_error`` per ε.
    """
    out = {"eps": list(eps_values), "tau_max": tau_max}
    for est in ("hgo", "ehgo"):
        rows = {"max_v_error": [], "predicted": [], "max_position_error": []}
        for eps in eps_values:
            m = metrics(simulate("circle", estimator=est, eps=eps, t_final=t_final,
                                 tau_max=tau_max), transient=5.0)
            rows["max_v_error"].append(m["max_v_error"])
            rows["max_position_error"].append(m["max_position_error"])
            rows["predicted"].append(velocity_error_bound("circle", eps, estimator=est))
        out[est] = rows
    return out


def eps_scaling_figure(scaling: dict):
    """Measured and predicted max |v − v̂| against ε, both observers (log-log)."""
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    formulas = {"hgo": r"HGO: $\epsilon (h_{21}/h_{22}) 2P_4|\tau_d|$",
                "ehgo": r"extended: $\epsilon^2 (a_{21}/a_{23}) \omega_d 2P_4|\tau_d|$"}
    for est, marker in (("hgo", "o-"), ("ehgo", "s-")):
        ax.loglog(scaling["eps"], scaling[est]["max_v_error"], marker, label=f"{est} measured")
        ax.loglog(scaling["eps"], scaling[est]["predicted"], "k--", lw=0.8, label=formulas[est])
    ax.set(xlabel=r"$\epsilon$", ylabel=r"max $|v-\hat v|$ after 5 s [m/s]",
           title="Velocity estimation error under the disturbance (circle, +20 %)")
    ax.legend(fontsize="small")
    ax.grid(True, which="both", alpha=0.3)
    return fig


def output_feedback_figures(out_dir: Path) -> list[Path]:
    """Write fig4.png, fig6.png, table2.{json,md} and eps_scaling.{json,png}."""
    out_dir = Path(out_dir)
    circle = _runs("circle")
    ofb_nodist = simulate("circle", estimator="hgo", disturbance=False)
    written = [save_figure(fig4(circle["state"], circle["hgo"], circle["ehgo"]),
                           out_dir / "fig4.png")]
    posture = _runs("posture")
    written.append(save_figure(fig6(posture["state"], posture["hgo"], posture["ehgo"]),
                               out_dir / "fig6.png"))
    rows = table2(circle["hgo"], ofb_nodist, circle["ehgo"], circle["sta"])
    labels = list(POSTURE_RUNS)
    rows["posture"] = posture_table({
        labels[0]: posture["state"], labels[1]: posture["hgo"],
        labels[2]: simulate("posture", t_final=10.0, **POSTURE_RUNS[labels[2]]),
        labels[3]: posture["ehgo"], labels[4]: posture["sta"]})
    written.append(write_json(rows, out_dir / "table2.json"))
    written.append(write_text(table2_markdown(rows) + "\n\n" + posture_markdown(rows["posture"])
                              + "\n", out_dir / "table2.md"))
    scaling = eps_scaling()
    written.append(write_json(scaling, out_dir / "eps_scaling.json"))
    written.append(save_figure(eps_scaling_figure(scaling), out_dir / "eps_scaling.png"))
    return written
