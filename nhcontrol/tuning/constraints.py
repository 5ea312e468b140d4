"""The constraints a candidate's gains must meet, checked before and after its draws.

Before any draw (each a few milliseconds to a second):

``controller_gains``
    the controller's gains class refuses them (a value out of its range);
``observer_hurwitz``
    the estimator's own validation (its entry's ``validate``: each channel's
    polynomial Hurwitz, εi > 0, Lη > 0);
``C1``, ``C2``, ``C3``
    the controller's conditions (its entry's ``check``; the BSMC's C2, the
    heading loop's real poles over the uncertainty band, and C3 for posture,
    C1 at t = 0 for tracking with the paper's δ = 0);
``closed_loop_hurwitz``, ``gain_margin``, ``disk_margin``, ``delay_margin``, ``sample_time``
    the linear analysis (:mod:`nhcontrol.analysis`) of the circle's loop at
    the nominal parameters: the closed loop Hurwitz, the smallest upper gain
    margin of the two wheel-torque loops (a factor) at least
    ``min_gain_margin``, the MIMO disk margin α at the torque break at least
    ``min_disk_margin``, the smallest delay margin [s] at least
    ``min_delay_margin``, and for a sampled loop the largest stable sample
    time at least ``sample_time_factor`` × its own (default 1.5). These apply
    where the analysis does: the ``circle`` reference, the ``bsmc``
    controller, an estimator the analysis takes, a system with a model, no
    robot preset. Elsewhere they are reported not applicable (``summary.json``);
    a margin asked for where it cannot apply is an error before the study.

After the draws:

``draws_failed``
    a draw diverged or its run failed (the percentile would not be defined);
``peak_torque``
    the largest |τ| command over the draws above ``max_peak_torque`` [N·m];
``chattering``
    the q-th percentile of the torque's total variation above ``max_chattering`` [N·m];
``motor_current``, ``motor_voltage``
    with a DC motor (``actuator="dc_motor"``, or a robot preset's motors): a
    draw whose torque command asks more current than i_max, or whose drive
    asks more voltage than V_max (R i + ke N ϖ), for more than the fraction
    ``motor_saturation`` of its output samples (default 0: at no sample).

A candidate that violates one is rejected: its trial is pruned, with the
constraint's name (user attribute ``rejected_by``) and the numbers
(``reason``); the first violated constraint in the order above names it.
"""

from __future__ import annotations

import math
import re
import warnings
from dataclasses import dataclass, is_dataclass, replace

from ..exceptions import ConditionWarning, ParameterError

__all__ = ["Rejected", "Constraints", "CONSTRAINT_NAMES", "analysis_refusal_of",
           "pre_check", "post_check"]

#: Every constraint's name, in the order they are checked.
CONSTRAINT_NAMES = ("controller_gains", "observer_hurwitz", "invalid_loop", "C1", "C2", "C3",
                    "controller_check", "closed_loop_hurwitz", "gain_margin", "disk_margin",
                    "delay_margin", "sample_time", "draws_failed", "peak_torque", "chattering",
                    "motor_current", "motor_voltage")
_SLACK = 1e-9  # relative slack of the thresholds


class Rejected(Exception):
    """A candidate's violated constraint: ``name`` (:data:`CONSTRAINT_NAMES`) and ``reason``."""

    def __init__(self, name: str, reason: str):
        super().__init__(f"{name}: {reason}")
        self.name, self.reason = name, " ".join(str(reason).split())


@dataclass(frozen=True)
class Constraints:
    """The thresholds of the constraints (None: not checked).

    Parameters
    ----------
    min_gain_margin : float, optional
        Smallest upper gain margin of the wheel-torque loops, a factor > 1.
    min_disk_margin : float, optional
        Smallest MIMO disk margin α at the torque break, > 0.
    min_delay_margin : float, optional
        Smallest delay margin [s], > 0.
    sample_time_factor : float or None
        A sampled loop's largest stable sample time must be at least this
        many times its own (default 1.5; None: not checked).
    max_peak_torque : float or "baseline", optional
        Largest |τ| command over the draws [N·m]; ``"baseline"``: the
        baseline gains' on the tuning draws.
    max_chattering : float or "baseline", optional
        Largest q-th percentile of the torque's total variation [N·m].
    motor : bool
        Check the DC motor's current and voltage limits (when the loop has one).
    motor_saturation : float
        The largest fraction of a draw's output samples at which a wheel's
        demand may exceed a limit, in [0, 1) (default 0: never).
    """

    min_gain_margin: float | None = None
    min_disk_margin: float | None = None
    min_delay_margin: float | None = None
    sample_time_factor: float | None = 1.5
    max_peak_torque: float | str | None = None
    max_chattering: float | str | None = None
    motor: bool = True
    motor_saturation: float = 0.0

    def __post_init__(self):
        v = self.motor_saturation
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v < 1:
            raise ParameterError(f"constraint motor_saturation must be a fraction in [0, 1), "
                                 f"got {v!r}")
        for name, ok, what in (("min_gain_margin", lambda v: v > 1, "a factor > 1"),
                               ("min_disk_margin", lambda v: v > 0, "> 0"),
                               ("min_delay_margin", lambda v: v > 0, "> 0 [s]"),
                               ("sample_time_factor", lambda v: v > 0, "> 0"),
                               ("max_peak_torque", lambda v: v > 0, "> 0 [N m] or 'baseline'"),
                               ("max_chattering", lambda v: v > 0, "> 0 [N m] or 'baseline'")):
            v = getattr(self, name)
            if v is None or v == "baseline" and name.startswith("max_"):
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                    math.isfinite(v) and ok(v)):
                raise ParameterError(f"constraint {name} must be {what}, got {v!r}")

    @property
    def margins(self) -> dict:
        """The analysis thresholds given (the sample-time factor apart)."""
        return {k: v for k, v in (("gain_margin", self.min_gain_margin),
                                  ("disk_margin", self.min_disk_margin),
                                  ("delay_margin", self.min_delay_margin)) if v is not None}

    def record(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def analysis_refusal_of(spec) -> str | None:
    """Why the linear analysis does not apply to the loop ``spec`` (None: it does)."""
    from ..analysis.loops import analysis_refusal
    if spec.reference.name != "circle" or spec.path.name != "circle":
        return (f"the analysis linearizes the circle's time-invariant error loop, not the "
                f"{spec.reference.name!r} reference")
    if spec.controller.name != "bsmc":
        return f"the analysis takes the bsmc controller, not {spec.controller.name!r}"
    if spec.robot is not None:
        return "the analysis models the system's nominal parameters, not a robot preset's"
    if spec.system.model is None:
        return f"the {spec.system.name!r} system has no model (its normal form)"
    reason = analysis_refusal(spec.estimator.name)
    if reason is not None:
        return f"the {spec.estimator.name!r} estimator: {reason}"
    if spec.actuator is not None:
        return "the analysis has no actuator model (the ideal actuator only)"
    if spec.delay:
        return "the analysis has no computation delay"
    return None


def _condition_name(message: str) -> str:
    m = re.search(r"condition (C[123])", message)
    return m.group(1) if m else "controller_check"


def pre_check(spec_of, base, space, params, constraints: Constraints, analysable: bool,
              figures: dict | None = None):
    """The loop of a candidate, checked before its draws; raises :class:`Rejected`.

    Parameters
    ----------
    spec_of : callable
        ``spec_of(gains, estimator_gains) -> LoopSpec`` (:func:`nhcontrol.resolve`).
    base : LoopSpec
        The baseline loop (``spec_of(None, None)``).
    space : SearchSpace
    params : dict
        The candidate, by study name.
    constraints : Constraints
    analysable : bool
        The analysis applies to this loop (:func:`analysis_refusal_of`).
    figures : dict, optional
        Receives the analysis' figures as they are computed (``gain_margin``,
        ``disk_margin``, ``delay_margin``, ``max_sample_time``), a rejected
        candidate's too.

    Returns
    -------
    spec : LoopSpec
    checks : dict
        The analysis' figures computed.
    """
    figures = {} if figures is None else figures
    ctrl, est = space.gains(params)
    try:
        base.controller.coerce(replace(base.gains, **ctrl) if _is_dataclass(base.gains)
                               else base.gains)
    except (TypeError, ValueError) as exc:
        raise Rejected("controller_gains", str(exc)) from None
    if est is not None and base.estimator.validate is not None:
        try:
            base.estimator.validate(est)
        except ValueError as exc:
            raise Rejected("observer_hurwitz", str(exc)) from None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", ConditionWarning)
            spec = spec_of(ctrl, est)
            if spec.controller.check is not None:
                spec.controller.check(spec)
    except ConditionWarning as w:
        raise Rejected(_condition_name(str(w)), str(w)) from None
    except ValueError as exc:
        msg = str(exc)
        if "condition C" in msg:
            raise Rejected(_condition_name(msg), msg) from None
        raise Rejected("invalid_loop", msg) from None
    want_ts = spec.sampled and constraints.sample_time_factor is not None
    if analysable and (constraints.margins or want_ts):
        _analysis_checks(spec, ctrl, est, constraints, want_ts, figures)
    return spec, figures


def _is_dataclass(obj) -> bool:
    return is_dataclass(obj) and not isinstance(obj, type)


def _analysis_checks(spec, ctrl, est, c: Constraints, want_ts: bool, out: dict) -> dict:
    import numpy as np

    from ..analysis import AnalysisConfig
    from ..analysis.digital import delay_margin, max_sample_time, split_loop
    from ..analysis.loops import analysis_loop, linearize
    from ..analysis.margins import frequency_grid, mimo_disk_margin, siso_margins
    from ..analysis.report import closed_loop_poles

    observer = {} if not spec.estimator.measures or est is None else dict(est)
    try:
        cfg = AnalysisConfig("tracking", spec.estimator.name, gains=dict(ctrl),
                             observer=observer, system=spec.system.name)
        section, x_op = closed_loop_poles(cfg)
    except ValueError as exc:
        raise Rejected("closed_loop_hurwitz", f"the analysis refused the loop: {exc}") from None
    if not section["hurwitz"]:
        raise Rejected("closed_loop_hurwitz", f"the linearized closed loop is not Hurwitz "
                       f"(max Re = {section['max_real']:.4g})")
    omega = frequency_grid(400)
    rich = cfg.linearize_richardson
    if "gain_margin" in c.margins or "delay_margin" in c.margins:
        gms, dms = [], []
        for j in (0, 1):
            bl = analysis_loop(cfg, "torque", (j,))
            G = linearize(bl, x_op, bl.output(0.0, x_op, np.zeros(1)), richardson=rich)
            gms.append(siso_margins(-G, omega)["gain_margin_upper"])
            dms.append(delay_margin(-G, omega)["delay_margin"])
        out["gain_margin"] = float(min(gms))
        if "delay_margin" in c.margins:
            bl = analysis_loop(cfg, "torque")
            G = linearize(bl, x_op, bl.output(0.0, x_op, np.zeros(2)), richardson=rich)
            out["delay_margin"] = float(min(*dms, delay_margin(-G, omega)["delay_margin"]))
    if "disk_margin" in c.margins:
        bl = analysis_loop(cfg, "torque")
        G = linearize(bl, x_op, bl.output(0.0, x_op, np.zeros(2)), richardson=rich)
        out["disk_margin"] = float(mimo_disk_margin(-G, omega)["alpha"])
    for name in ("gain_margin", "disk_margin", "delay_margin"):
        need = c.margins.get(name)
        if need is not None and not out[name] >= need:
            unit = " s" if name == "delay_margin" else ""
            raise Rejected(name, f"{name.replace('_', ' ')} {out[name]:.4g}{unit} < {need:g}"
                           f"{unit}")
    if want_ts:
        form = spec.discretization if spec.discretization in ("zoh", "euler") else "rk4"
        ts = max_sample_time(split_loop(cfg, x_op), form, plant="rk4")["max_sample_time"]
        out["max_sample_time"] = float(ts)
        need = c.sample_time_factor * spec.sample_time
        if not ts >= need:
            raise Rejected("sample_time", f"largest stable sample time {ts:.4g} s < "
                           f"{c.sample_time_factor:g} x {spec.sample_time:g} s")
    return out


def post_check(ev, terms: dict, spec, limits: dict, motor: bool,
               motor_saturation: float = 0.0) -> None:
    """The constraints after the draws; raises :class:`Rejected`.

    ``limits``: ``max_peak_torque`` and ``max_chattering`` as numbers (None:
    not checked), the baselines already put in; ``motor_saturation``: the fraction
    of the samples a motor's demand may exceed its limits.
    """
    if ev.failed:
        raise Rejected("draws_failed", f"{ev.failed} of {len(ev.table['draw'])} draws failed; "
                       f"first: {ev.causes[0] if ev.causes else 'unknown'}")
    peak = limits.get("max_peak_torque")
    if peak is not None and terms["max_peak_torque"] > peak * (1 + _SLACK):
        raise Rejected("peak_torque", f"peak torque {terms['max_peak_torque']:.4g} N m > "
                       f"{peak:.4g} N m")
    chat = limits.get("max_chattering")
    if chat is not None and terms["chattering"] > chat * (1 + _SLACK):
        raise Rejected("chattering", f"chattering {terms['chattering']:.4g} N m > "
                       f"{chat:.4g} N m")
    if motor and "max_current_demand" in ev.table:
        p, allowed = spec.actuator_params, motor_saturation
        for name, col, peak, unit, limit, what in (
                ("motor_current", "current_saturation", "max_current_demand", "A", "i_max",
                 "the torque command asks"),
                ("motor_voltage", "voltage_saturation", "max_voltage_demand", "V", "V_max",
                 "the drive asks")):
            frac = ev.max(col)
            if frac > allowed:
                raise Rejected(name, f"{what} up to {ev.max(peak):.4g} {unit} > {limit} = "
                                     f"{p[limit]:g} {unit} at {100 * frac:.3g} % of the "
                                     f"samples (allowed {100 * allowed:g} %)")
