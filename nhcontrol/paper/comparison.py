"""BSMC against the integral backstepping of the paper's [1]: Figures 2, 3, 5 and a table.

Both controllers run with the gains their docs state: the BSMC with the
scenario's (Section 8, δ as in :mod:`nhcontrol.scenarios`), the
backstepping with :meth:`~nhcontrol.blocks.backstepping.BacksteppingGains.from_bsmc`
of the same (k1, k3, k4, δ copied, damping γ/μ, integral gains k²/4). The
paper's convention is kept in the figures: BSMC dashed, backstepping [1] solid.

Runs
----
- Fig. 2: lemniscate, state feedback, +20 % parameters and τd (also −20 %).
- Fig. 3: the Fig. 2 run with white pose noise behind the HGO. The paper's
  caption says circular trajectory, its text lemniscate: both are run. The
  paper gives no noise level; we run σ = 1 mm, 1 mm, 1 mrad and a tenth of it
  (seed 0), a fresh draw every 1 ms, in the sampled-data loop at 1 ms (ZOH +
  RK4, see :mod:`nhcontrol.sampled`); the continuous loop would have to step
  at 1 ms through every noise jump (≈ 700 s for 30 s of circle).
- Fig. 5: posture, state feedback, +20 % and τd (also −20 %). Solved with BDF:
  LSODA takes 80-150 s over the backstepping's spike at t ≈ 1.6 s and
  gives the same trajectory (the excursion to 1e-4 relative, the final error
  to 1e-8 m).
- Table: lemniscate, circle and posture under state feedback, each nominal
  (exact parameters, no τd), +20 % with τd and −20 % with τd, plus the
  Fig. 3 runs. Metrics after the transient (10 s tracking, 5 s posture).

A run that diverges is kept as its part before the divergence (re-run to
just before the reported time; the sampled-data loop reports no time, so
it is found by bisection to 0.1 s) and marked in the table.
"""

from __future__ import annotations

import math
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from matplotlib.ticker import LogFormatterSciNotation

from ..blocks.backstepping import BacksteppingGains
from ..exceptions import SimulationError
from ..io import save_figure, write_json, write_text
from ..metrics import metrics
from ..plotting import finish_figure, moving_average, plt, signal
from ..scenarios import get_scenario
from ..simulate import simulate

__all__ = ["RunSpec", "RunResult", "Comparison", "comparison_runs", "run_one",
           "comparison_data", "comparison_figures", "metrics_rows", "tracking_figure",
           "posture_figure", "table_markdown", "CONTROLLERS", "CONDITIONS", "NOISE_LEVELS",
           "TRANSIENT"]

CONTROLLERS = ("bsmc", "backstepping")
#: White pose-noise standard deviations of Fig. 3 [m, m, rad] (our choice; the paper
#: gives none): 1 mm / 1 mrad, and a tenth of it.
NOISE_LEVELS = (1e-3, 1e-4)
#: Start of the "after the transient" window [s].
TRANSIENT = {"lemniscate": 10.0, "circle": 10.0, "posture": 5.0}
#: Conditions of the table: (label, uncertainty, disturbance).
CONDITIONS = (("nominal", 0.0, False), ("+20%", 0.2, True), ("-20%", -0.2, True))
#: The paper's convention, BSMC dashed and backstepping [1] solid. The two often overlap to
#: the width of a line, so the backstepping is drawn first, wide and light, and the BSMC's
#: thinner dashes lie on top of it.
_STYLE = {"bsmc": dict(ls="--", color="C0", lw=1.3, zorder=3, label="BSMC"),
          "backstepping": dict(ls="-", color="C3", lw=2.6, zorder=2, label="backstepping [1]")}
_DRAW_ORDER = ("backstepping", "bsmc")
_LIGHT = {"bsmc": 1.0, "backstepping": 0.55}  # alpha factor
#: Width of the moving average of the noisy runs' torques [s] (Fig. 3 (d)).
TORQUE_AVERAGE = 0.2
#: Width of the windows of the error envelope in the inset of Figs. 2-3 (c) [s].
ENVELOPE_WINDOW = 1.0
_METRIC_KEYS = ("max_position_error", "rms_position_error", "convergence_time", "effort_abs",
                "effort_sq", "chattering", "peak_torque")


@dataclass(frozen=True)
class RunSpec:
    """One simulation of the comparison, as :func:`nhcontrol.simulate` arguments."""

    reference: str
    controller: str
    condition: str
    uncertainty: float
    disturbance: bool
    estimator: str = "state"
    noise: float = 0.0
    sample_time: float | None = None
    method: str = "auto"
    t_final: float | None = None

    @property
    def key(self) -> str:
        fb = "sfb" if self.estimator == "state" else f"{self.estimator}+noise{self.noise:g}"
        return f"{self.reference}/{fb}/{self.condition}/{self.controller}"

    def kwargs(self) -> dict:
        kw = asdict(self)
        kw.pop("condition")
        return kw


@dataclass
class RunResult:
    """A run's response (or its part before a divergence) and metrics."""

    spec: RunSpec
    resp: object | None
    error: str | None = None
    t_fail: float | None = None
    metrics: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.error is None


@dataclass
class Comparison:
    """What :func:`comparison_data` returns."""

    results: dict[str, RunResult]
    rows: list[dict]
    figures: dict[str, object]


def comparison_runs(horizons: dict[str, float] | None = None) -> list[RunSpec]:
    """Every run of the comparison; ``horizons`` overrides t_final per reference."""
    horizons = horizons or {}
    specs = []
    for ref in ("lemniscate", "circle", "posture"):
        for cond, unc, dist in CONDITIONS:  # compiled: the BDF port, SciPy's steps
            specs += [RunSpec(ref, c, cond, unc, dist, t_final=horizons.get(ref))
                      for c in CONTROLLERS]
    for ref in ("lemniscate", "circle"):
        specs += [RunSpec(ref, c, "+20%", 0.2, True, estimator="hgo", noise=sigma,
                          sample_time=1e-3, t_final=horizons.get(ref))
                  for sigma in NOISE_LEVELS for c in CONTROLLERS]
    return specs


def run_one(spec: RunSpec) -> RunResult:
    """Simulate ``spec``; on divergence keep the run up to just before it."""
    try:
        resp = _simulate(spec)
    except _Diverged as exc:
        return _diverged(spec, *exc.args)
    ref = spec.reference
    return RunResult(spec, resp, metrics=metrics(resp, transient=TRANSIENT[ref], tol=0.01))


class _Diverged(Exception):
    """``(message, t)``: the error's words and when the run failed [s] (None: not known)."""


def _simulate(spec, t_final=None):
    """:func:`simulate`, with every kind of blow-up raised as :class:`_Diverged`."""
    kw = spec.kwargs() if t_final is None else {**spec.kwargs(), "t_final": t_final}
    try:
        return simulate(**kw)
    except SimulationError as exc:
        raise _Diverged(str(exc), exc.t) from None
    except ValueError as exc:
        # the sampled-data loop does not watch the state while it steps: a
        # blow-up surfaces as the decoupling matrix going singular in floats
        if "singular" not in str(exc):
            raise
        raise _Diverged(str(exc), None) from None


def _diverged(spec, message, t=None):
    if t is not None:
        t_fail = float(f"{t:.4g}")  # the time as the error reports it
        t_ok = math.floor(99 * t_fail) / 100  # the same run, stopped 1 % before
        partial = _try(spec, t_ok) if t_ok > 0.05 else None
    else:
        t_ok, t_fail, partial = _bisect(spec)
    return RunResult(spec, partial, error=message, t_fail=t_fail)


def _try(spec, t_final):
    try:
        return _simulate(spec, t_final)
    except _Diverged:
        return None


def _bisect(spec, resolution=0.1):
    """Last horizon that runs, first that fails (to ``resolution``), and that run."""
    lo, hi, best = 0.0, spec.t_final or get_scenario(spec.reference).t_final, None
    while hi - lo > resolution:
        mid = 0.5 * (lo + hi)
        resp = _try(spec, mid)
        if resp is None:
            hi = mid
        else:
            lo, best = mid, resp
    return lo, hi, best


def comparison_data(processes: int = 1, horizons: dict[str, float] | None = None) -> Comparison:
    """Run everything, tabulate, draw.

    Parameters
    ----------
    processes : int
        Worker processes (1: in this process).
    horizons : dict, optional
        t_final per reference (shorter runs for smoke tests).
    """
    from tqdm.auto import tqdm
    specs = comparison_runs(horizons)
    bar = dict(total=len(specs), desc="comparison runs", unit="run")
    if processes > 1:
        with ProcessPoolExecutor(max_workers=processes) as pool:
            results = list(tqdm(pool.map(run_one, specs), **bar))
    else:
        results = [run_one(s) for s in tqdm(specs, **bar)]
    by_key = {r.spec.key: r for r in results}
    return Comparison(by_key, metrics_rows(by_key), _figures(by_key))


def _pair(results, prefix):
    return {c: results[f"{prefix}/{c}"] for c in CONTROLLERS}


def _figures(results) -> dict:
    figs = {
        "fig2": tracking_figure(_pair(results, "lemniscate/sfb/+20%"),
                                "Fig. 2: lemniscate, state feedback, +20 % parameters, τd"),
        "fig2_minus20": tracking_figure(_pair(results, "lemniscate/sfb/-20%"),
                                        "Fig. 2 at −20 % parameters, τd"),
        "fig5": posture_figure(_pair(results, "posture/sfb/+20%"),
                               "Fig. 5: posture, state feedback, +20 % parameters, τd"),
        "fig5_minus20": posture_figure(_pair(results, "posture/sfb/-20%"),
                                       "Fig. 5 at −20 % parameters, τd"),
    }
    for sigma in NOISE_LEVELS:
        tag = "" if sigma == NOISE_LEVELS[0] else f"_sigma{sigma:g}"
        for ref, where in (("lemniscate", "text"), ("circle", "caption")):
            figs[f"fig3_{ref}{tag}"] = tracking_figure(
                _pair(results, f"{ref}/hgo+noise{sigma:g}/+20%"),
                f"Fig. 3 (paper's {where}): {ref}, HGO, white pose noise σ = {sigma:g}, "
                "+20 %, τd")
    return figs


# --- figures -------------------------------------------------------------------

def _label(run: RunResult) -> str:
    lab = _STYLE[run.spec.controller]["label"]
    return lab if run.ok else f"{lab} (diverged at t = {run.t_fail:.3g} s)"


def _line(ax, run, x, y, **kw):
    style = {**_STYLE[run.spec.controller], "label": _label(run), **kw}
    style["alpha"] = style.get("alpha", 1.0) * _LIGHT[run.spec.controller]
    ax.plot(x, y, **style)


def _ordered(runs):
    """The runs in drawing order (:data:`_DRAW_ORDER`): the BSMC's curves end on top."""
    return sorted(runs.values(), key=lambda run: _DRAW_ORDER.index(run.spec.controller))


def _envelope(t, e, window=ENVELOPE_WINDOW):
    """Largest ``e`` in consecutive windows of ``window`` seconds: (window centres, maxima)."""
    edges = np.arange(t[0], t[-1] + window, window)
    k = np.searchsorted(t, edges)
    pairs = [(a, b) for a, b in zip(k[:-1], k[1:]) if b > a]
    return (np.array([0.5 * (t[a] + t[b - 1]) for a, b in pairs]),
            np.array([e[a:b].max() for a, b in pairs]))


def _errors(resp):
    th = signal(resp, "theta") - signal(resp, "theta_ref")
    return (signal(resp, "x") - signal(resp, "x_ref"), signal(resp, "y") - signal(resp, "y_ref"),
            (th + np.pi) % (2 * np.pi) - np.pi)


def _torques(ax, runs, title):
    """Both wheels' torques on a symmetric-log axis: the unsaturated backstepping
    peaks are 10-10⁴ times the BSMC's, and a linear axis would hide one of them.

    Under pose noise the torques chatter between the bounds every sample, which
    draws a solid block: those runs show the :data:`TORQUE_AVERAGE` moving average on
    a linear axis instead, and the title says so (the chattering itself is the
    table's column)."""
    noisy = any(run.spec.noise > 0 for run in runs.values())
    for run in _ordered(runs):
        if run.resp is None:
            continue
        t = run.resp.time
        for wheel, alpha in (("tau_r", 1.0), ("tau_l", 0.5)):
            tau = signal(run.resp, wheel)
            if noisy:
                tau = moving_average(t, tau, TORQUE_AVERAGE)
            _line(ax, run, t, tau, alpha=alpha, label=f"{_label(run)} {wheel}")
    if noisy:
        ax.set(xlabel="t [s]", ylabel="N m",
               title=f"{title}, {TORQUE_AVERAGE * 1e3:g} ms moving average\n"
                     "(raw: chattering at the ±40 N m bound, see the table)")
    else:
        ax.set_yscale("symlog", linthresh=10.0)
        ax.set(xlabel="t [s]", ylabel="N m (symlog)", title=title)
    ax.legend(fontsize=7)


def tracking_figure(runs: dict[str, RunResult], title: str):
    """Figs. 2-3 layout: (a) path (b) x, y over time (c) errors x_e, y_e, θ_e (d) torques.

    (c) has an inset: the position error after the transient on a log axis,
    where the two controllers differ by millimetres.
    """
    fig, ax = plt.subplots(2, 2, figsize=(12, 8.5))
    any_resp = next((r.resp for r in runs.values() if r.resp is not None), None)
    if any_resp is not None:
        ax[0, 0].plot(signal(any_resp, "x_ref"), signal(any_resp, "y_ref"), "k:", label="reference")
        for n in ("x", "y"):
            ax[0, 1].plot(any_resp.time, signal(any_resp, f"{n}_ref"), "k:", lw=1)
        _frame(ax, any_resp)
    inset = ax[1, 0].inset_axes([0.45, 0.45, 0.52, 0.5])
    for run in _ordered(runs):
        resp = run.resp
        if resp is None:
            continue
        t = resp.time
        worst = np.hypot(*_errors(resp)[:2]).max()
        _line(ax[0, 0], run, signal(resp, "x"), signal(resp, "y"),
              label=f"{_label(run)}, max ‖e‖ = {worst:.3g} m")
        for n, alpha in (("x", 1.0), ("y", 0.6)):
            _line(ax[0, 1], run, t, signal(resp, n), alpha=alpha, label=f"{n}: {_label(run)}")
        for err, comp, alpha in zip(_errors(resp), ("$x_e$", "$y_e$", r"$\theta_e$"), (1, .7, .4)):
            _line(ax[1, 0], run, t, err, alpha=alpha, label=f"{comp} {_label(run)}")
        late = t >= TRANSIENT[run.spec.reference]
        _line(inset, run, *_envelope(t[late], np.hypot(*_errors(resp)[:2])[late]),
              lw=_STYLE[run.spec.controller]["lw"] * 0.8)
    inset.set_yscale("log")
    # the envelopes span less than a decade: label a few minor ticks, not all of them
    inset.yaxis.set_minor_formatter(LogFormatterSciNotation(labelOnlyBase=False,
                                                            minor_thresholds=(1, 0.1)))
    inset.set_title(f"max ‖position error‖ per {ENVELOPE_WINDOW:g} s after the transient [m]",
                    fontsize=8)
    inset.tick_params(labelsize=7)
    inset.xaxis.set_major_locator(plt.MaxNLocator(5))
    ax[0, 0].set(xlabel="x [m]", ylabel="y [m]", aspect="equal", title="(a) path")
    ax[0, 1].set(xlabel="t [s]", ylabel="m", title="(b) x(t), y(t) and references (dotted)")
    ax[1, 0].set(xlabel="t [s]", ylabel="m, rad", title="(c) tracking errors (frame ±2)")
    for a in (ax[0, 0], ax[0, 1], ax[1, 0]):
        a.legend(fontsize=7, loc="lower left")
    _torques(ax[1, 1], runs, "(d) wheel torques")
    return finish_figure(fig, ax.flat, title)


def _frame(ax, resp, margin=1.0):
    """Frame the panels on the reference (a diverging run would squash it);
    the path legend reports how far each run went."""
    xr, yr = signal(resp, "x_ref"), signal(resp, "y_ref")
    xlim = (xr.min() - margin, xr.max() + margin)
    ylim = (yr.min() - margin, yr.max() + margin)
    ax[0, 0].set(xlim=xlim, ylim=ylim)
    ax[0, 1].set(ylim=(min(xlim[0], ylim[0]), max(xlim[1], ylim[1])))
    ax[1, 0].set(ylim=(-2.0, 2.0))


def posture_figure(runs: dict[str, RunResult], title: str):
    """Fig. 5 layout, (a) path (b) x, y, θ over time, plus (c) torques.

    The path panel is framed on the start and the goal; an excursion beyond
    it is reported in the legend (the backstepping's is tens of metres).
    """
    fig, ax = plt.subplots(1, 3, figsize=(16, 5))
    for run in _ordered(runs):
        resp = run.resp
        if resp is None:
            continue
        x, y = signal(resp, "x"), signal(resp, "y")
        reach = max(np.abs(x).max(), np.abs(y).max())
        _line(ax[0], run, x, y, label=f"{_label(run)}, max |x|,|y| = {reach:.3g} m")
        for n, alpha in (("x", 1.0), ("y", 0.7), ("theta", 0.4)):
            _line(ax[1], run, resp.time, signal(resp, n), alpha=alpha, label=f"{n}: {_label(run)}")
    ax[0].plot(0, 0, "k+", ms=12)
    ax[0].set(xlabel="x [m]", ylabel="y [m]", title="(a) path to the origin", xlim=(-2, 7),
              ylim=(-2, 7), aspect="equal")
    ax[0].legend(fontsize=7)
    ax[1].set_yscale("symlog", linthresh=1.0)
    ax[1].set(xlabel="t [s]", ylabel="m, m, rad (symlog)", title="(b) pose")
    ax[1].legend(fontsize=7)
    _torques(ax[2], runs, "(c) wheel torques")
    return finish_figure(fig, ax.flat, title)


# --- table ---------------------------------------------------------------------

def metrics_rows(results: dict[str, RunResult]) -> list[dict]:
    """One row per run: the spec, the status and the metrics of the issue."""
    rows = []
    for key, run in results.items():
        s = run.spec
        row = dict(key=key, reference=s.reference, feedback=s.estimator, noise=s.noise,
                   condition=s.condition, controller=s.controller,
                   status="ok" if run.ok else f"diverged at t = {run.t_fail:.4g} s",
                   transient=TRANSIENT[s.reference])
        row.update({k: run.metrics.get(k) for k in _METRIC_KEYS})
        if not run.ok and run.resp is not None:  # what happened before the divergence
            tau = np.vstack([signal(run.resp, "tau_r"), signal(run.resp, "tau_l")])
            row["peak_torque"] = float(np.abs(tau).max())
        rows.append(row)
    return rows


def _fmt(v, spec):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return format(v, spec)


def table_markdown(rows: list[dict]) -> str:
    """The metrics table, BSMC and backstepping side by side per scenario."""
    lines = [
        "## BSMC vs backstepping [1] (reconstruction)", "",
        "Max / RMS position error after the transient (10 s tracking, 5 s posture), "
        "convergence time to 1 cm, effort ∫(|τr| + |τl|) dt and ∫(τr² + τl²) dt, "
        "chattering Σ|Δτ| (total variation, 10 ms samples), peak torque. Nominal: exact "
        "parameters, no disturbance; ±20 %: all parameters scaled, τd = 5 sin 3t N m. "
        "Fig. 3 runs: HGO, white pose noise σ (m, m, rad), sampled-data loop at 1 ms.", "",
        "| scenario | condition | controller | status | max err [m] | RMS err [m] | "
        "t_conv [s] | ∫\\|τ\\| [N m s] | ∫τ² [N² m² s] | chattering [N m] | peak τ [N m] |",
        "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        scen = r["reference"] + ("" if r["feedback"] == "state"
                                 else f" ({r['feedback']}, σ = {r['noise']:g})")
        lines.append(
            f"| {scen} | {r['condition']} | {r['controller']} | {r['status']} | "
            f"{_fmt(r['max_position_error'], '.3g')} | {_fmt(r['rms_position_error'], '.3g')} | "
            f"{_fmt(r['convergence_time'], '.3g')} | {_fmt(r['effort_abs'], '.4g')} | "
            f"{_fmt(r['effort_sq'], '.4g')} | {_fmt(r['chattering'], '.4g')} | "
            f"{_fmt(r['peak_torque'], '.4g')} |")
    lines += ["", _ratios(rows)]
    return "\n".join(lines)


def _ratios(rows):
    """One computed line per scenario: which controller has the smaller errors."""
    out = ["Backstepping / BSMC ratios (> 1: the BSMC is better):", ""]
    by = {(r["reference"], r["feedback"], r["noise"], r["condition"], r["controller"]): r
          for r in rows}
    for (ref, fb, sigma, cond, ctrl), b in by.items():
        if ctrl != "backstepping":
            continue
        a = by.get((ref, fb, sigma, cond, "bsmc"))
        if a is None:
            continue
        parts = []
        if a["status"] != "ok" or b["status"] != "ok":
            a = {}  # no ratios of a run cut short: only the statuses
        for k, name in (("max_position_error", "max err"), ("rms_position_error", "RMS err"),
                        ("effort_sq", "∫τ²"), ("peak_torque", "peak τ")):
            if a.get(k) and b.get(k) is not None:
                parts.append(f"{name} {b[k] / a[k]:.3g}")
        status = "".join(f" ({r['controller']} {r['status']})"
                         for r in (by[(ref, fb, sigma, cond, "bsmc")], b) if r["status"] != "ok")
        scen = ref if fb == "state" else f"{ref} {fb} σ = {sigma:g}"
        out.append(f"- {scen}, {cond}: {', '.join(parts) or 'no metrics'}{status}")
    return "\n".join(out)


def comparison_figures(out_dir, processes: int = 1) -> list[Path]:
    """Write fig2*.png, fig3*.png, fig5*.png, comparison.json and comparison.md.

    Parameters
    ----------
    out_dir : path
    processes : int
        Worker processes for the runs (1: in this process).

    Returns
    -------
    list of Path
        The files written.
    """
    out_dir = Path(out_dir)
    data = comparison_data(processes)
    written = [save_figure(fig, out_dir / f"{name}.png") for name, fig in data.figures.items()]
    info = dict(rows=data.rows, gain_rule=BacksteppingGains.from_bsmc.__doc__.strip(),
                backstepping_gains={"tracking": asdict(BacksteppingGains.from_bsmc(
                    get_scenario("circle").gains)), "posture": asdict(BacksteppingGains.posture())},
                noise_levels=NOISE_LEVELS, transient=TRANSIENT,
                notes="Fig. 3: the paper's caption says circle, its text lemniscate; both run.")
    written.append(write_json(info, out_dir / "comparison.json"))
    written.append(write_text(table_markdown(data.rows) + "\n", out_dir / "comparison.md"))
    return written
