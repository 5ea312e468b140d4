"""``analyze()``: every check of the analysis in one JSON-ready report.

Keys are documented in ``docs/analysis.md``. Complex numbers are written as
``[re, im]`` pairs; infinite margins as ``null`` (strict JSON, see
:func:`nhcontrol.io.write_json`) with the ``*_db`` companions saying which
way they are infinite.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace

import control as ct
import numpy as np

from .digital import delay_margins, sample_time_margins
from .loops import (
    BREAKS,
    AnalysisConfig,
    analysis_loop,
    close_loop,
    linearize,
    operating_point,
    reference_observer,
    rescaled_loop,
)
from .margins import (
    frequency_grid,
    gain_margin_check,
    is_hurwitz,
    mimo_disk_margin,
    nyquist_count,
    siso_margins,
    stable_gain_interval,
)
from .observer import DEFAULT_EPS_SWEEP, hgo_pole_check
from .posture import heading_analysis, heading_loop
from .tradeoff import TradeoffResult, plot_tradeoff, tradeoff_csv, tradeoff_sweep

__all__ = ["Analysis", "analyze", "write_analysis", "closed_loop_poles", "break_margins",
           "observer_section", "CHANNEL_NAMES"]

#: Human names of the channels of each loop point.
CHANNEL_NAMES = {"torque": ("tau_r", "tau_l"), "aux": ("u1", "u2")}


@dataclass
class Analysis:
    """A finished analysis: the JSON report and the linear loops behind the figures."""

    config: AnalysisConfig
    report: dict
    loops: dict = field(default_factory=dict)  # (estimator, brk, channel) -> SISO L
    tradeoff: TradeoffResult | None = None


def pairs(z) -> list:
    """Complex array → ``[[re, im], …]``."""
    return [[float(np.real(v)), float(np.imag(v))] for v in np.atleast_1d(z)]


def _jsonable(obj):
    """Complex arrays to [re, im] pairs, recursively; everything else unchanged."""
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray) and np.iscomplexobj(obj):
        return pairs(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (complex, np.complexfloating)):
        return [float(obj.real), float(obj.imag)]
    return obj


def closed_loop_poles(cfg: AnalysisConfig) -> tuple[dict, np.ndarray]:
    """Operating point, poles and Hurwitz verdict of the closed error loop.

    Returns the report section and the operating-point state.
    """
    loop = analysis_loop(cfg)
    op = operating_point(loop, cfg)
    A = linearize(loop, op.states, [], richardson=cfg.linearize_richardson).A
    ev = np.linalg.eigvals(A).astype(complex)  # complex always: [re, im] pairs in JSON
    ev = ev[np.argsort(-ev.real)]
    ok, top = is_hurwitz(A)
    section = {
        "estimator": cfg.estimator,
        "operating_point": {
            "found_by": op.found_by, "states": dict(zip(loop.state_labels, op.states)),
            "distance_from_origin": op.distance, "residual": op.residual,
            "newton_step": op.newton_step, "boundary_layer": op.boundary_layer,
            "inside_boundary_layers": bool(max(op.boundary_layer.values()) < 1),
            "time_invariance_residual": op.time_invariance},
        "poles": ev, "hurwitz": ok, "max_real": top, "margin_to_axis": -top,
    }
    return section, op.states


def _separation(cfg: AnalysisConfig, hgo_poles: np.ndarray) -> float:
    """Distance of the observer loop's poles from state-feedback ∪ observer poles.

    Zero (to round-off) with the nominal plant: the linearized HGO is an
    exact copy of the linearized plant plus output injection, so the
    separation principle holds for the linearization. The same holds for
    the STA's linearization at e = 0 (an HGO), and for any observer that
    runs the nominal model plus an injection of the output error.
    """
    from .observer import match_poles
    sf, _ = closed_loop_poles(cfg.state_feedback())
    loop = analysis_loop(cfg)
    A = linearize(loop, np.zeros(loop.nstates), [], richardson=cfg.linearize_richardson).A
    n, m = 5, loop.nstates - 5  # plant errors; observer errors (σ̂ of the extended HGO too)
    lift = np.vstack([np.eye(n), np.zeros((m - n, n))])
    M = np.block([[np.eye(n), np.zeros((n, m))], [lift, -np.eye(m)]])  # ê → e − ê, σ̂ → −σ̂
    obs = np.linalg.eigvals((M @ A @ M)[n:, n:])
    union = np.concatenate([sf["poles"], obs])
    _, rel = match_poles(hgo_poles, union)
    return rel


def break_margins(cfg: AnalysisConfig, brk: str, x_op: np.ndarray,
                  omega: np.ndarray | None = None, rel: float = 0.02,
                  loops: dict | None = None) -> dict:
    """Margins of the loop broken at ``brk``: each channel, then the MIMO loop.

    Each channel is broken alone (the other closed inside the nonlinear loop);
    its margins are checked in the time domain twice: the stable gain
    interval from the eigenvalues of the re-closed linearization, and the
    nonlinear loop re-closed with the gain scaled by the margin × (1 ∓ rel).
    """
    omega = frequency_grid() if omega is None else omega
    channels = []
    for j, name in enumerate(CHANNEL_NAMES[brk]):
        bl = analysis_loop(cfg, brk, (j,))
        G = linearize(bl, x_op, bl.output(0.0, x_op, np.zeros(1)),
                      richardson=cfg.linearize_richardson)
        L = -G
        if loops is not None:
            loops[(cfg.estimator, brk, name)] = L
        m = siso_margins(L, omega)
        checks = {}
        for side in ("upper", "lower"):
            gm = m[f"gain_margin_{side}"]
            checks[side] = gain_margin_check(
                lambda k, j=j: rescaled_loop(cfg, brk, (j,), k, x_op).A, gm, rel)
        m["time_domain"] = {"stable_gain_interval": list(stable_gain_interval(G)), **checks}
        m["nyquist"] = nyquist_count(L, omega)
        channels.append({"channel": name, "break_input": BREAKS[brk][0][j], **m})
    bl = analysis_loop(cfg, brk)
    G = linearize(bl, x_op, bl.output(0.0, x_op, np.zeros(2)), richardson=cfg.linearize_richardson)
    mimo = {"disk": mimo_disk_margin(-G, omega),
            "simultaneous_gain_interval": list(stable_gain_interval(G)),
            "open_loop_poles": np.linalg.eigvals(G.A).astype(complex),
            "closed_loop_poles": np.linalg.eigvals(close_loop(G)).astype(complex)}
    return {"channels": channels, "mimo": mimo}


def _summary(margins: dict) -> dict:
    """The headline numbers of :func:`break_margins`, per channel."""
    out = {}
    for brk, sec in margins.items():
        for ch in sec["channels"]:
            out[f"{brk}.{ch['channel']}"] = {
                k: ch[k] for k in ("gain_margin_upper", "gain_margin_upper_db",
                                   "gain_margin_lower", "phase_margin", "stability_margin")}
            out[f"{brk}.{ch['channel']}"]["disk_alpha"] = ch["disk"]["alpha"]
        out[f"{brk}.mimo_disk_alpha"] = sec["mimo"]["disk"]["alpha"]
    return out


def _eps_margin_sweep(cfg: AnalysisConfig, eps_values, omega) -> list[dict]:
    """Closed-loop Hurwitz and torque-break margins of the observer loop versus ε.

    The observer is ``cfg``'s (:func:`~nhcontrol.analysis.loops.reference_observer`
    when ``cfg`` is state feedback).
    """
    rows = []
    observer = cfg.observer_name
    for eps in eps_values:
        c = replace(cfg, estimator=observer, eps=float(eps))
        sec, x_op = closed_loop_poles(c)
        row = {"eps": float(eps), "hurwitz": sec["hurwitz"], "max_real": sec["max_real"]}
        if sec["hurwitz"]:
            for j, name in enumerate(CHANNEL_NAMES["torque"]):
                bl = analysis_loop(c, "torque", (j,))
                m = siso_margins(-linearize(bl, x_op, bl.output(0.0, x_op, np.zeros(1)),
                                            richardson=c.linearize_richardson), omega)
                row[name] = {k: m[k] for k in ("gain_margin_upper", "gain_margin_upper_db",
                                               "phase_margin", "stability_margin")}
                row[name]["disk_alpha"] = m["disk"]["alpha"]
            bl = analysis_loop(c, "torque")
            G = linearize(bl, x_op, bl.output(0.0, x_op, np.zeros(2)),
                          richardson=c.linearize_richardson)
            row["mimo_disk_alpha"] = mimo_disk_margin(-G, omega)["alpha"]
        rows.append(row)
    return rows


def _settings(cfg: AnalysisConfig) -> dict:
    if cfg.hgo_family:
        eps = cfg.hgo_gains["eps1"] if cfg.eps is None else cfg.eps
    else:
        eps = cfg.eps  # None for an observer without eps (the STA)
    return {"system": cfg.system, "scenario": cfg.scenario, "reference": cfg.path.name,
            "estimator": cfg.estimator, "eps": eps, "uncertainty": cfg.uncertainty,
            "disturbance": False, "gains": asdict(cfg.bsmc_gains),
            "observer": cfg.observer_gains,
            "linearization": "richardson" if cfg.linearize_richardson else "central",
            "true_params": cfg.true_params.to_params(""),
            "nominal_params": cfg.nominal.to_params(""), "python_control": ct.__version__}


def _eps_skipped(cfg: AnalysisConfig) -> str:
    return (f"the {cfg.estimator!r} estimator has no high-gain parameter eps (its entry's "
            f"uses_eps is False): the eps sweeps of the HGO family do not apply")


def observer_section(cfg: AnalysisConfig, eps_values: Sequence[float]) -> dict:
    """The ``observer`` section: linearized error poles against the analytic ones.

    The HGO family (and state feedback, which reports the HGO): the HGO's
    block against −Lη and its polynomials' roots over εi, with the ε sweep.
    Another observer: *its own* block, linearized the same way (Richardson
    by default), against the analytic roots of the HGO it equals near e = 0
    (``equivalence``; none known: the computed poles alone). The ε sweep
    runs only when its entry ``uses_eps`` (``eps_sweep_skipped`` says why not).
    """
    def check(c):
        return hgo_pole_check(c.hgo_gains, c.nominal, block=c.observer_block(),
                              richardson=c.linearize_richardson, model=c.model,
                              plant=c.system_entry.plant(c.nominal))

    if cfg.hgo_family:
        sweep = [(float(e), check(replace(cfg, eps=float(e)))) for e in eps_values]
        return {**check(cfg), "eps_sweep": [{"eps": e, **c, "scaled_poles": e * c["poles"][1:]}
                                            for e, c in sweep]}

    linear = cfg.entry.linear
    section = {**check(cfg), "observer_gains": cfg.observer_gains,
               "equivalence": None if linear is None else
               {"hgo": cfg.hgo_gains, "rule": linear.rule,
                "linearized": f"the {cfg.estimator!r} block itself (analytic poles: the "
                              f"equivalent HGO's)"}}
    if linear is None:
        section["analytic_skipped"] = (f"no HGO equivalent of the {cfg.estimator!r} observer "
                                       f"is known (its registry entry has no linear form)")
    if cfg.sweeps_eps:
        section["eps_sweep"] = [{"eps": float(e), **check(replace(cfg, eps=float(e)))}
                                for e in eps_values]
    else:
        section["eps_sweep"] = None
        section["eps_sweep_skipped"] = _eps_skipped(cfg)
    return section


def analyze(cfg: AnalysisConfig, eps_values: Sequence[float] = DEFAULT_EPS_SWEEP,
            omega: np.ndarray | None = None, tradeoff: dict | None = None) -> Analysis:
    """Run the whole analysis of ``cfg``, and the ε trade-off sweep if asked.

    Parameters
    ----------
    cfg : AnalysisConfig
        What to linearize: scenario, estimator, system and gains.
    eps_values : sequence of float
        ε grid of the HGO sweeps (observer poles; HGO-loop margins). Unused
        for an observer without ε (the STA).
    omega : array, optional
        Frequency grid [rad/s] (default :func:`~nhcontrol.analysis.margins.frequency_grid`).
    tradeoff : dict, optional
        Keyword arguments of :func:`~nhcontrol.analysis.tradeoff.tradeoff_sweep`
        (``{}``: its default grid). Default None: no sweep (it runs hundreds
        of closed loops).

    Returns
    -------
    Analysis
        ``report`` has ``settings``, ``observer`` (:func:`observer_section`)
        and, for ``tracking``, ``closed_loop``, ``eps_sweep``, ``margins``
        ``comparison``, ``delay_margin`` (:func:`~nhcontrol.analysis.digital.delay_margins`)
        and ``max_sample_time`` (:func:`~nhcontrol.analysis.digital.sample_time_margins`)
        (``margins`` is None, with ``margins_skipped`` saying why, and the
        last three are absent, when the loop is not Hurwitz; ``eps_sweep`` is None,
        with ``eps_sweep_skipped``, for an observer without ε); for
        ``posture``, ``heading``; with ``tradeoff``, a ``tradeoff`` section
        (:meth:`~nhcontrol.analysis.tradeoff.TradeoffResult.table`) and
        ``Analysis.tradeoff``.

    Raises
    ------
    ValueError
        An ε of the grid that is not a finite number > 0, or a bad
        ``tradeoff`` setting (:func:`~nhcontrol.analysis.tradeoff.tradeoff_sweep`).

    See Also
    --------
    AnalysisConfig : what to analyse.

    Notes
    -----
    The analysis linearizes the loop of ``cfg`` about its operating point
    (python-control's ``linearize``) and reports poles and margins; it runs
    no simulation unless ``tradeoff`` is given. ``nhcontrol analyze`` writes
    its report and figures.

    Examples
    --------
    The posture loop's heading subsystem, nominal parameters:

    >>> import nhcontrol
    >>> result = nhcontrol.analyze(nhcontrol.AnalysisConfig(scenario="posture"))
    >>> list(result.report)
    ['settings', 'observer', 'heading']
    >>> heading = result.report["heading"]
    >>> heading["hurwitz"], heading["c2"]["holds"]
    (True, True)
    >>> print(f"slowest pole {heading['margin_to_axis']:.2f} 1/s from the axis")
    slowest pole 2.5... 1/s from the axis
    """
    analysis = _linear_analysis(cfg, eps_values, omega)
    if tradeoff is not None:
        analysis.tradeoff = tradeoff_sweep(**tradeoff)
        analysis.report["tradeoff"] = analysis.tradeoff.table()
    return analysis


def _linear_analysis(cfg: AnalysisConfig, eps_values: Sequence[float],
                     omega: np.ndarray | None) -> Analysis:
    """:func:`analyze` without the trade-off sweep."""
    omega = frequency_grid() if omega is None else omega
    if cfg.sweeps_eps:
        own = cfg.hgo_gains["eps1"] if cfg.hgo_family else cfg.eps
        eps_values = sorted({*map(float, eps_values), *([float(own)] if own else [])})
    report = {"settings": _settings(cfg), "observer": observer_section(cfg, eps_values)}
    loops: dict = {}
    if cfg.scenario == "posture":
        report["heading"] = heading_analysis(cfg)
        loops[(cfg.estimator, "aux", "u1")] = heading_loop(cfg)
        return Analysis(cfg, _jsonable(report), loops)

    section, x_op = closed_loop_poles(cfg)
    if cfg.entry.measures and cfg.uncertainty == 0:
        section["separation_residual"] = _separation(cfg, section["poles"])
    report["closed_loop"] = section
    if cfg.sweeps_eps:
        report["eps_sweep"] = _eps_margin_sweep(cfg, eps_values, omega)
    else:
        report["eps_sweep"] = None
        report["eps_sweep_skipped"] = _eps_skipped(cfg)
    if not section["hurwitz"]:
        # margins of an unstable loop mean nothing; say so rather than fail
        report["margins"] = None
        report["margins_skipped"] = (f"the linearized loop is not Hurwitz (max Re = "
                                     f"{section['max_real']:.4g})")
        return Analysis(cfg, _jsonable(report), loops)
    report["margins"] = {brk: break_margins(cfg, brk, x_op, omega, loops=loops)
                         for brk in BREAKS}
    report["delay_margin"] = delay_margins(cfg, x_op, omega)
    report["max_sample_time"] = sample_time_margins(cfg, x_op)
    other = (replace(cfg, estimator=reference_observer()) if cfg.estimator == "state"
             else cfg.state_feedback())
    o_section, o_x = closed_loop_poles(other)
    report["comparison"] = {cfg.estimator: _summary(report["margins"]),
                            f"{other.estimator}_closed_loop_poles": o_section["poles"],
                            f"{other.estimator}_hurwitz": o_section["hurwitz"]}
    if o_section["hurwitz"]:
        o_margins = {brk: break_margins(other, brk, o_x, omega, loops=loops) for brk in BREAKS}
        report["comparison"][other.estimator] = _summary(o_margins)
    return Analysis(cfg, _jsonable(report), loops)


def other_ok(report: dict, est: str) -> bool:
    """Both loops Hurwitz, so both have margins to plot side by side."""
    other = reference_observer() if est == "state" else "state"
    return bool(report.get("comparison", {}).get(f"{other}_hurwitz"))


def write_analysis(analysis: Analysis, out, rs=None) -> list:
    """Write ``out/analysis.json`` and the figures as one result set; return their paths.

    ``rs``: an open :class:`~nhcontrol.io.ResultSet` to write into instead
    (opened with :func:`analysis_files` before the analysis).

    Figures: ``hgo_poles.png`` always; for tracking ``closed_loop_poles.png``
    and, when both loops are Hurwitz, ``bode_torque.png``, ``bode_aux.png``,
    ``nyquist_torque.png``, ``nyquist_aux.png``, ``margins_vs_eps.png``; for
    posture ``heading_poles.png``, ``bode_heading.png``, ``nyquist_heading.png``; with
    the trade-off sweep ``tradeoff_circle.png``, ``tradeoff_posture.png`` (its
    references) and ``tradeoff.csv``.
    """
    from pathlib import Path

    from ..io import result_set
    from . import plots
    out = Path(out)
    r, est = analysis.report, analysis.config.estimator
    name = "HGO" if analysis.config.hgo_family else est
    figs = {"hgo_poles.png": lambda n=name: plots.plot_hgo_poles(r["observer"], n)}
    if "heading" in r:
        figs["heading_poles.png"] = lambda: plots.plot_heading(r["heading"])
        figs["bode_heading.png"] = lambda: plots.plot_bode(analysis.loops, "aux", ["u1"])
        figs["nyquist_heading.png"] = lambda: plots.plot_nyquist(analysis.loops, "aux", ["u1"], est)
    else:
        other = reference_observer() if est == "state" else "state"
        figs["closed_loop_poles.png"] = lambda: plots.plot_closed_loop_poles(
            r["closed_loop"], r.get("comparison", {}).get(f"{other}_closed_loop_poles", []),
            other)
    if r.get("margins") and other_ok(r, est):  # tracking, both loops Hurwitz
        for brk, chans in CHANNEL_NAMES.items():
            figs[f"bode_{brk}.png"] = lambda b=brk, c=chans: plots.plot_bode(analysis.loops, b, c)
            figs[f"nyquist_{brk}.png"] = lambda b=brk, c=chans: plots.plot_nyquist(
                analysis.loops, b, c, est)
        if r.get("eps_sweep"):
            figs["margins_vs_eps.png"] = lambda: plots.plot_margins_vs_eps(
                r["eps_sweep"], r["comparison"]["state"],
                est if est != "state" else reference_observer())
    if analysis.tradeoff is not None:
        for ref in analysis.tradeoff.settings["references"]:
            figs[f"tradeoff_{ref}.png"] = lambda ref=ref: plot_tradeoff(analysis.tradeoff, ref)
    names = ["analysis.json", *(["tradeoff.csv"] if analysis.tradeoff is not None else []),
             *figs]
    if rs is not None:  # a set opened before the analysis (the command line's)
        _write(analysis, figs, rs)
        return [rs.out / n for n in names]
    with result_set(out, command="analyze", names=names) as opened:
        _write(analysis, figs, opened)
    return opened.paths


def _write(analysis, figs, rs) -> None:
    from ..io import save_figure, write_json, write_text
    write_json(analysis.report, rs.file("analysis.json"))
    if analysis.tradeoff is not None:
        write_text(tradeoff_csv(analysis.tradeoff), rs.file("tradeoff.csv"))
    for name, make in figs.items():
        save_figure(make(), rs.file(name))


def analysis_files() -> list[str]:
    """Every file :func:`write_analysis` may write (checked in ``DIR`` before an analysis)."""
    brk = [f"{kind}_{b}.png" for b in CHANNEL_NAMES for kind in ("bode", "nyquist")]
    return ["analysis.json", "tradeoff.csv", "hgo_poles.png", "heading_poles.png",
            "bode_heading.png", "nyquist_heading.png", "closed_loop_poles.png", *brk,
            "margins_vs_eps.png", "tradeoff_circle.png", "tradeoff_posture.png"]
