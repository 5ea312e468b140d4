"""The closed loop in error coordinates, whole or broken at a loop point.

:func:`analysis_loop` assembles, with ``control.interconnect``, the project's
reference, sensor, estimator and controller blocks around the error-coordinate
plant of :mod:`nhcontrol.analysis.frames`. The loop can be

* closed (``brk=None``): no inputs, the loop whose eigenvalues are the
  closed-loop poles;
* broken at the plant input (``brk="torque"``): the plant reads the inputs
  ``w_tau_r, w_tau_l``, the controller's ``tau_r, tau_l`` are the outputs.
  The observer is part of the compensator and reads the *commanded* torque,
  so a perturbation at the plant input is invisible to it - the classical
  place where an observer costs robustness (Doyle and Stein, 1979);
* broken at the auxiliary inputs (``brk="aux"``): the BSMC is split into its
  virtual-control law (u1, u2) and the feedback-linearizing layer of Eq. 20;
  the layer reads ``w_u1, w_u2`` and the law's ``u1, u2`` are the outputs.
  Everything after the break (layer, plant, and the torque the observer
  reads) sees the perturbed u.

Closing a broken loop with unit positive feedback (w = output) gives back the
closed loop; :func:`close_loop` does that on a linearization, and the tests
check that its poles equal the closed loop's.

Linearization is ``control.linearize``, twice: with a step +h and −h, and
the mean of the two (a central difference, O(h²) rather than the forward
difference's O(h)). The loop is linearized *inside* the sliding boundary
layers, where sat(s/μ) = s/μ is smooth; :func:`operating_point` reports how
deep inside. An observer whose output injection is nonlinear on a small scale
(the super-twisting observer's smoothing width δ = 1e-4, against the step
h = 1e-6) is linearized with Richardson's extrapolation of two central
differences (steps h and h/2: O(h⁴/δ⁴) instead of O(h²/δ²)), see
:attr:`AnalysisConfig.richardson`.

The estimator comes from :data:`nhcontrol.ESTIMATORS`: any registered
continuous-time estimator that reads the plant state (state feedback) or is
a normal-form observer (:func:`analysis_estimators`). The system comes from
:data:`nhcontrol.SYSTEMS`: any registered one with a ``model`` (its normal
form, numerically), the WMR's closed forms or a derived system's; a system
with blocks of its own (a derived normal form's BSMC and HGO) is analysed
with those blocks.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from functools import cached_property

import control as ct
import numpy as np

from ..blocks.bsmc import (
    ESTIMATE_SIGNALS,
    TERM_NAMES,
    BSMCGains,
    bsmc_controller,
    bsmc_terms,
    estimate_to_normal,
)
from ..blocks.references import REF_SIGNALS, Path, get_path, reference_generator
from ..blocks.sensors import sensor
from ..registry import ESTIMATORS, SYSTEMS
from ..scenarios import get_scenario
from ..systems.wmr import WMRModel
from .frames import error_observer, error_plant

__all__ = ["AnalysisConfig", "analysis_loop", "aux_law", "linearizing_layer",
           "OperatingPointReport", "operating_point", "linearize", "close_loop", "rescaled_loop",
           "analysis_estimators", "analysis_refusal", "equivalent_hgo", "reference_observer",
           "BREAKS", "SCENARIO_REFERENCE", "NORMAL_FORM_STATES"]

#: Loop points: the break's input names (into the plant side) and output names.
BREAKS = {"torque": (("w_tau_r", "w_tau_l"), ("tau_r", "tau_l")),
          "aux": (("w_u1", "w_u2"), ("u1", "u2"))}
#: ``AnalysisConfig.scenario`` to the reference it linearizes on (``--reference``).
SCENARIO_REFERENCE = {"tracking": "circle", "posture": "posture"}
_T = {name: k for k, name in enumerate(TERM_NAMES)}
#: The first five states of a normal-form observer block (the HGO's).
NORMAL_FORM_STATES = ("eta_hat", "xi11_hat", "xi12_hat", "xi21_hat", "xi22_hat")
_REFUSALS: dict = {}  # name -> (entry, reason or None): the check builds a block


def reference_observer() -> str:
    """The observer state feedback is reported beside: the first registered estimator whose
    linear form is exact (:attr:`~nhcontrol.registry.LinearForm.exact`), the paper's HGO."""
    for name, entry in ESTIMATORS.items():
        if entry.measures and entry.linear is not None and entry.linear.exact:
            return name
    raise ValueError("no registered estimator is a high-gain observer (a linear form with "
                     "exact=True): state feedback has no observer to report beside it")


def equivalent_hgo(name: str, gains: Mapping[str, float] | None) -> dict[str, float] | None:
    """The HGO gains the observer ``name`` with ``gains`` equals near e = 0 (None: not known).

    Its entry's :attr:`~nhcontrol.registry.EstimatorEntry.linear`
    (:attr:`~nhcontrol.registry.LinearForm.equivalent`).
    """
    linear = ESTIMATORS[name].linear
    return None if linear is None or gains is None else linear.equivalent(gains)


def analysis_refusal(name: str) -> str | None:
    """Why the linear analysis cannot take the registered estimator ``name`` (None: it can).

    It takes a continuous-time estimator that reads the plant state
    (``measures=False``: state feedback) or a normal-form observer, whose
    block's first five states are :data:`NORMAL_FORM_STATES` (checked by
    building the block with the circle's default gains; the verdict is kept
    per registered entry). An unknown name is the registry's error.
    """
    entry = ESTIMATORS[name]
    cached = _REFUSALS.get(name)
    if cached is not None and cached[0] is entry:
        return cached[1]
    reason = None
    if entry.discrete:
        reason = ("it is discrete-time (its loops run sampled-data) and the analysis "
                  "linearizes continuous-time loops")
    elif entry.measures:
        from ..spec import resolve
        try:
            block = entry.build(resolve("circle", estimator=name, uncertainty=0.0,
                                        disturbance=False))
        except Exception as exc:  # noqa: BLE001 - the reason goes into the message
            reason = f"its block could not be built ({type(exc).__name__}: " \
                     f"{' '.join(str(exc).split())})"
        else:
            labels = tuple(getattr(block, "state_labels", ())[:5])
            if not getattr(block, "isctime", lambda: False)():
                reason = "its block is discrete-time"
            elif labels != NORMAL_FORM_STATES:
                reason = (f"its block is not a normal-form observer (its first five states "
                          f"are {list(labels)}, not {', '.join(NORMAL_FORM_STATES)})")
    _REFUSALS[name] = (entry, reason)
    return reason


def analysis_estimators() -> list[str]:
    """The registered estimators the linear analysis takes (see :func:`analysis_refusal`)."""
    return [name for name in ESTIMATORS if analysis_refusal(name) is None]


@dataclass(frozen=True)
class AnalysisConfig:
    """What to linearize: scenario gains, estimator, parameter mismatch.

    Parameters
    ----------
    scenario : {"tracking", "posture"}
        ``tracking`` is the circle of the paper's Fig. 4 (the reference whose
        error dynamics are time-invariant); ``posture`` the zero reference.
    estimator : str
        A registered estimator (:data:`nhcontrol.ESTIMATORS`) the analysis
        takes (:func:`analysis_estimators`): ``state`` (the true state),
        ``hgo``, ``ehgo`` (the HGO or the extended HGO driven by the measured
        pose), ``sta`` (the super-twisting observer) or any other
        continuous-time normal-form observer. A discrete-time one (``ekf``)
        or one that is not a normal-form observer is a ``ValueError`` saying
        why; an unknown name is the registry's error.
    eps : float, optional
        HGO ε1 = ε2 (default: the scenario's 0.01). For ``state`` it is the ε
        of the HGO reported beside it; an observer without ε (its entry's
        ``uses_eps`` is False, e.g. ``sta``) refuses it.
    uncertainty : float
        True parameters = nominal × (1 + uncertainty). The default 0 makes
        the origin the operating point (the paper's nominal design);
        the paper's ±0.2 moves it (found by ``find_operating_point``).
    gains : mapping, optional
        Overrides of the scenario's BSMC gains (``k1``, ``gamma2``,
        ``delta`` ...), validated by :class:`~nhcontrol.blocks.bsmc.BSMCGains`.
    observer : mapping, optional
        Overrides of the observer gains (HGO and state feedback: ``h11`` ...
        ``L_eta``; extended HGO: ``a11`` ... ``L_eta``; ``eps`` wins over
        ``eps1``/``eps2``; another observer: the names of its entry's
        ``gains(kind, eps)``, e.g. ``sta``: ``k11, k12, k21, k22, delta,
        L_eta``), validated by the entry and the observer block.
    richardson : bool, optional
        Linearize with Richardson's extrapolation of two central differences
        (steps h, h/2; four ``control.linearize`` calls instead of two).
        Default (None): off for the HGO family (its injection is linear: the
        central difference is exact to ~1e-11 already), on for any other
        observer (the STA's sign is smoothed over δ = 1e-4 = 100 h).
    system : str
        A registered system (:data:`nhcontrol.SYSTEMS`) with a ``model``
        (default ``"wmr"``); a system with its own blocks takes only the
        estimators it has blocks for (the derived systems: ``state``, ``hgo``).

    Raises
    ------
    ValueError
        An unknown scenario, a system without a model, an estimator the
        analysis cannot take (saying why), an ε or uncertainty out of range,
        or an unknown gain name.

    See Also
    --------
    nhcontrol.analyze : the analysis of a configuration.

    Examples
    --------
    >>> import nhcontrol
    >>> cfg = nhcontrol.AnalysisConfig(estimator="hgo", eps=0.01)
    >>> cfg.scenario, cfg.estimator, cfg.eps
    ('tracking', 'hgo', 0.01)

    The EKF is a discrete-time filter, not a normal-form observer:

    >>> try:
    ...     nhcontrol.AnalysisConfig(estimator="ekf")
    ... except ValueError as exc:
    ...     print(str(exc)[:50])
    the linear analysis cannot take the 'ekf' estimato
    """

    scenario: str = "tracking"
    estimator: str = "state"
    eps: float | None = None
    uncertainty: float = 0.0
    gains: Mapping[str, float] = field(default_factory=dict)
    observer: Mapping[str, float] = field(default_factory=dict)
    richardson: bool | None = None
    system: str = "wmr"

    def __post_init__(self):
        if self.scenario not in SCENARIO_REFERENCE:
            raise ValueError(f"unknown scenario {self.scenario!r}; choose one of "
                             f"{', '.join(SCENARIO_REFERENCE)}")
        entry = SYSTEMS[self.system]  # unknown: the registry's error
        if entry.model is None:
            raise ValueError(f"the linear analysis cannot take the {self.system!r} system: "
                             f"its entry has no model (its normal form); systems it takes: "
                             f"{', '.join(n for n, e in SYSTEMS.items() if e.model)}")
        reason = analysis_refusal(self.estimator)  # unknown: the registry's error
        if reason is not None:
            raise ValueError(f"the linear analysis cannot take the {self.estimator!r} "
                             f"estimator: {reason}; it takes: {', '.join(analysis_estimators())}")
        if not (math.isfinite(self.uncertainty) and self.uncertainty > -1):
            raise ValueError(f"uncertainty must be a finite number > -1, got {self.uncertainty!r}")
        if self.eps is not None and not (math.isfinite(self.eps) and self.eps > 0):
            raise ValueError(f"HGO eps must be a finite number > 0, got {self.eps!r}")
        if self.eps is not None and self.entry.measures and not self.entry.uses_eps:
            raise ValueError(f"eps does not apply to the {self.estimator!r} estimator (it has "
                             f"no high-gain parameter eps; set its own gains with observer= "
                             f"or --observer NAME=V)")
        names = self.observer_gain_names
        unknown = set(self.observer) - set(names)
        if unknown:
            raise ValueError(f"unknown observer gain(s) {sorted(unknown)} for the "
                             f"{self.estimator!r} estimator; known: {', '.join(names) or 'none'}")
        # validate now, with resolve's and the gains classes' own messages
        _ = (self.spec, self.bsmc_gains, self.observer_gains)

    @property
    def entry(self):
        """The estimator's :class:`~nhcontrol.registry.EstimatorEntry`."""
        return ESTIMATORS[self.estimator]

    @property
    def system_entry(self):
        """The system's :class:`~nhcontrol.registry.SystemEntry`."""
        return SYSTEMS[self.system]

    @cached_property
    def model(self):
        """The system's normal form (``SystemEntry.model()``), e.g. :class:`WMRModel`."""
        return self.system_entry.model()

    def own_block(self, kind: str, name: str, **changes):
        """The system's own block ``(kind, name)`` built on :attr:`spec` with ``changes``,
        or None."""
        build = self.system_entry.blocks.get((kind, name))
        return None if build is None else build(self.spec.replace(**changes))

    @property
    def hgo_family(self) -> bool:
        """State feedback or an observer that is a high-gain observer (its linear form is
        exact: the HGO, the extended HGO): the HGO checks and ε sweeps apply."""
        linear = self.entry.linear
        return not self.entry.measures or (linear is not None and linear.exact)

    @property
    def observer_name(self) -> str:
        """The estimator whose observer is analysed: this one, or for state feedback
        (an estimator that reads the plant state) :func:`reference_observer`."""
        return self.estimator if self.entry.measures else reference_observer()

    @property
    def sweeps_eps(self) -> bool:
        """The ε sweeps apply: the HGO family, or an observer whose entry ``uses_eps``."""
        return self.hgo_family or self.entry.uses_eps

    @property
    def linearize_richardson(self) -> bool:
        """:attr:`richardson`, resolved (None: on outside the HGO family)."""
        return (not self.hgo_family) if self.richardson is None else bool(self.richardson)

    @property
    def observer_gain_names(self) -> tuple[str, ...]:
        """The names ``observer`` may override."""
        gains = ESTIMATORS[self.observer_name].gains
        return tuple(gains(self.scenario, None)) if gains is not None else ()

    @property
    def path(self) -> Path:
        return get_path(SCENARIO_REFERENCE[self.scenario])

    @property
    def _scenario(self):
        return get_scenario(SCENARIO_REFERENCE[self.scenario])

    @property
    def bsmc_gains(self) -> BSMCGains:
        """The scenario's gains with the overrides; ``ValueError`` names a bad one."""
        base = self._scenario.gains
        unknown = set(self.gains) - set(base.to_params(prefix=""))
        if unknown:
            raise ValueError(f"unknown BSMC gain(s) {sorted(unknown)}; known: "
                             f"{', '.join(base.to_params(prefix=''))}")
        return replace(base, **self.gains)

    @cached_property
    def spec(self):
        """The loop's :class:`~nhcontrol.spec.LoopSpec` from :func:`nhcontrol.resolve`.

        The analysis' reference, estimator (its default gains), nominal and
        true parameters, no disturbance; the blocks of estimators outside the
        HGO family are built from it by their entry's ``build``.
        """
        from ..spec import resolve
        return resolve(SCENARIO_REFERENCE[self.scenario], estimator=self.estimator,
                       uncertainty=self.uncertainty, disturbance=False, nominal=self.nominal,
                       system=self.system)

    @property
    def hgo_gains(self) -> dict[str, float] | None:
        """The HGO gains of the analytic checks (scenario's, then overrides, then ``eps``).

        The high-gain observer's own gains (its entry's ``gains(kind, None)``,
        e.g. HGO gains ``h11 … L_eta``, the extended HGO's ``a11 … L_eta``),
        the ``observer`` overrides, then what ``eps`` sets (it wins); for
        state feedback those of :func:`reference_observer`. For another
        observer, the HGO its linearization at e = 0 equals (its entry's
        :attr:`~nhcontrol.registry.EstimatorEntry.linear`; the STA:
        ε = √(2δ), hi1 = ki1, hi2 = 2 ki2), or None if none is known.
        """
        if not self.hgo_family:
            return equivalent_hgo(self.estimator, self.observer_gains)
        gains = ESTIMATORS[self.observer_name].gains
        g = dict(gains(self.scenario, None))
        g.update(self.observer)
        if self.eps is not None:
            base = gains(self.scenario, None)
            g.update({k: v for k, v in gains(self.scenario, self.eps).items()
                      if k not in base or base[k] != v})
        self.observer_block(g)  # validates: Hurwitz polynomials, eps > 0, L_eta > 0
        return g

    @property
    def observer_gains(self) -> dict[str, float] | None:
        """The analysed observer's own gains (the HGO family: :attr:`hgo_gains`).

        Another observer: its entry's ``gains(kind, eps)``, then the
        ``observer`` overrides, checked by the entry's ``validate`` and by
        building its block.
        """
        if self.hgo_family:
            return self.hgo_gains
        return self._own_gains

    @cached_property
    def _own_gains(self) -> dict[str, float] | None:
        entry = self.entry
        if entry.gains is None:
            return None
        g = dict(entry.gains(self.scenario, self.eps))
        g.update(self.observer)
        if entry.validate is not None:
            entry.validate(g)
        self.observer_block(g)
        return g

    def observer_block(self, gains: Mapping[str, float] | None = None) -> ct.NonlinearIOSystem:
        """The observer block with ``gains`` (default :attr:`observer_gains`).

        The HGO family: the high-gain observer's block (for state feedback,
        :func:`reference_observer`'s), the system's own block if it has one.
        Another observer: its entry's ``build`` on :attr:`spec` with these
        gains (the analysis' nominal parameters).
        """
        if self.hgo_family:
            gains = self.hgo_gains if gains is None else gains
            name = self.observer_name
            cfg = self if self.estimator == name else replace(self, estimator=name)
            changes = dict(estimator_gains=dict(gains), nominal=self.nominal)
            own = cfg.own_block("estimator", name, **changes)
            return own or cfg.entry.build(cfg.spec.replace(**changes))
        gains = self.observer_gains if gains is None else gains
        return self.entry.build(self.spec.replace(
            estimator_gains=None if gains is None else dict(gains), nominal=self.nominal))

    def state_feedback(self) -> AnalysisConfig:
        """The same loop with state feedback (the comparisons' reference).

        Observer overrides carry over only from the observer state feedback
        reports (:func:`reference_observer`); ``eps`` only from an observer
        that has one.
        """
        return replace(self, estimator="state",
                       observer=self.observer if self.observer_name == reference_observer()
                       else {},
                       eps=self.eps if self.sweeps_eps else None)

    @cached_property
    def nominal(self):
        """The system's nominal parameters (the WMR's: ``WMRParameters()``)."""
        return self.system_entry.nominal()

    @property
    def true_params(self):
        return self.nominal.scaled(1.0 + self.uncertainty)


def aux_law(gains: BSMCGains, name: str = "aux_law") -> ct.NonlinearIOSystem:
    """The BSMC's virtual-control law alone: estimate and reference to ``u1, u2``.

    The first half of :func:`~nhcontrol.blocks.bsmc.bsmc_law` (its
    ``bsmc_terms`` kernel); with :func:`linearizing_layer` it is the BSMC
    split at the auxiliary inputs.
    """
    g = gains.array
    n = len(ESTIMATE_SIGNALS)

    def outfcn(t, x, u, prm):
        terms = bsmc_terms(np.ascontiguousarray(u[:n]), np.ascontiguousarray(u[n:]), g)
        return terms[[_T["u1"], _T["u2"], _T["s1"], _T["s2"]]]

    return ct.nlsys(None, outfcn, name=name, inputs=list(ESTIMATE_SIGNALS + REF_SIGNALS),
                    outputs=["u1", "u2", "s1", "s2"])


def linearizing_layer(gains: BSMCGains, nominal, aux_inputs=("u1", "u2"),
                      name: str = "layer", model=None) -> ct.NonlinearIOSystem:
    """τ = β̄0⁻¹(u − ᾱ − Γ̄0) (Eq. 20) at the estimate, clipped at ``tau_max``.

    The second half of :func:`~nhcontrol.blocks.bsmc.bsmc_law`; ``model``
    (default the WMR's closed forms) gives ᾱ, Γ̄0, β̄0 at the ``nominal``
    parameters.
    """
    model = model or WMRModel()
    p0, tmax = nominal.array, gains.tau_max
    n = len(ESTIMATE_SIGNALS)

    def outfcn(t, x, u, prm):
        tau = model.linearizing_torque(u[n:n + 2], estimate_to_normal(
            np.ascontiguousarray(u[:n])), p0)
        return np.clip(tau, -tmax, tmax)

    return ct.nlsys(None, outfcn, name=name, inputs=[*ESTIMATE_SIGNALS, *aux_inputs],
                    outputs=["tau_r", "tau_l"])


def _estimator_blocks(cfg: AnalysisConfig):
    """Sensor and estimator; an observer in reference-relative coordinates ê."""
    if not cfg.entry.measures:  # it reads the plant's outputs (state feedback)
        return [cfg.entry.build(cfg.spec)]
    return [sensor(), error_observer(cfg.observer_block(), name="estimator")]


def analysis_loop(cfg: AnalysisConfig, brk: str | None = None,
                  channels: tuple[int, ...] = (0, 1)) -> ct.InterconnectedSystem:
    """The error-coordinate loop of ``cfg``, closed or broken at ``brk``.

    Parameters
    ----------
    cfg : AnalysisConfig
    brk : {None, "torque", "aux"}
        Loop point (see the module docstring).
    channels : tuple of int
        Which channels of the loop point to break (0: right wheel / u1,
        1: left wheel / u2); the others stay closed inside the loop. Breaking
        one channel this way keeps the other channel's gain out of the
        linearization's B and C (it can be huge: the posture law's damped
        inverse has slope 1/δ²).

    Returns
    -------
    control.InterconnectedSystem
        States: the plant errors ``plant_eta_e … plant_e22`` then, with an
        observer, its errors ``estimator_eta_hat_e … estimator_xi22_hat_e``
        (and the extended HGO's ``estimator_sigma1_hat_e, …_sigma2_hat_e``).
        Closed: no inputs, outputs ``tau_r, tau_l, s1, s2``. Broken: the
        inputs and outputs of :data:`BREAKS` of the broken channels.
    """
    if brk not in (None, *BREAKS):
        raise ValueError(f"unknown loop break {brk!r}; choose one of {', '.join(BREAKS)}")
    channels = tuple(channels) if brk else ()
    gains = cfg.bsmc_gains
    w_names, y_names = BREAKS[brk or "torque"]
    point_in = tuple(w if k in channels else y for k, (w, y) in enumerate(zip(w_names, y_names)))
    blocks = [error_plant(cfg.true_params, model=cfg.model,
                          torque_inputs=point_in if brk == "torque" else ("tau_r", "tau_l")),
              reference_generator(cfg.path), *_estimator_blocks(cfg)]
    if brk == "aux":
        blocks += [aux_law(gains),
                   linearizing_layer(gains, cfg.nominal, point_in, model=cfg.model)]
    else:
        own = cfg.own_block("controller", "bsmc", gains=gains, nominal=cfg.nominal)
        blocks.append(own or bsmc_controller(gains, cfg.nominal, model=cfg.model))
    if brk:
        inputs, outputs = [w_names[k] for k in channels], [y_names[k] for k in channels]
    else:
        inputs, outputs = [], ["tau_r", "tau_l", "s1", "s2"]
    suffix = "" if channels in ((), (0, 1)) else "_" + "".join(map(str, channels))
    return ct.interconnect(blocks, inplist=inputs, outlist=outputs, inputs=inputs,
                           outputs=outputs, check_unused=False,
                           name=f"{cfg.scenario}_{cfg.estimator}_{brk or 'closed'}{suffix}")


@dataclass
class OperatingPointReport:
    """The equilibrium of the closed error loop and how it was found.

    ``newton_step`` is max |A⁻¹ f(x_op)|, the distance to the exact root to
    first order: a scale-free accuracy (|f| alone is not, with observer
    gains of order 1/ε²).
    """

    states: np.ndarray
    residual: float          # max |f(x_op)|
    newton_step: float       # max |A^-1 f(x_op)|
    distance: float          # max |x_op| (0: the origin)
    found_by: str            # "origin" or "control.find_operating_point"
    boundary_layer: dict     # |s_i| / mu_i at x_op (< 1: inside)
    time_invariance: float   # see frames.time_invariance_residual


def _newton_step(loop, x, richardson=False):
    f = loop.dynamics(0.0, x, [])
    A = linearize(loop, x, [], richardson=richardson).A
    try:
        return float(np.max(np.abs(np.linalg.solve(A, f)))) if f.size else 0.0
    except np.linalg.LinAlgError:
        return math.inf


def operating_point(loop: ct.InterconnectedSystem, cfg: AnalysisConfig,
                    tol: float = 1e-9) -> OperatingPointReport:
    """Equilibrium of the closed error loop: the origin if it is one, else solved.

    With the nominal plant the origin is an equilibrium (every error and every
    observer error zero: the residual is exactly 0); with a parameter mismatch
    it is not, and ``control.find_operating_point`` solves f(x) = 0 from there.

    Raises
    ------
    ValueError
        If no equilibrium is found within ``tol`` (Newton-step size).
    """
    from .frames import time_invariance_residual
    x = np.zeros(loop.nstates)
    found = "origin"
    rich = cfg.linearize_richardson
    step = _newton_step(loop, x, rich)
    if not step < tol:
        op = ct.find_operating_point(loop, x, [], return_result=True)
        x, found = np.asarray(op.result.x, float), "control.find_operating_point"
        step = _newton_step(loop, x, rich)
    if not step < tol:
        raise ValueError(f"no operating point of the {cfg.scenario} error loop near the "
                         f"origin (Newton step {step:.3g}); the loop may be unstable for "
                         "these gains")
    s = dict(zip(loop.output_labels, loop.output(0.0, x, [])))
    g = cfg.bsmc_gains
    layer = {"s1_over_mu1": abs(s["s1"]) / g.mu1, "s2_over_mu2": abs(s["s2"]) / g.mu2}
    return OperatingPointReport(x, float(np.max(np.abs(loop.dynamics(0.0, x, [])))), step,
                                float(np.max(np.abs(x))), found, layer,
                                time_invariance_residual(loop, x, []))


def linearize(sys: ct.NonlinearIOSystem, x0, u0=0.0, h: float = 1e-6,
              richardson: bool = False) -> ct.StateSpace:
    """Central-difference linearization from two ``control.linearize`` calls (steps ±h).

    With ``richardson``, Richardson's extrapolation (4 D(h/2) − D(h)) / 3 of
    the central differences D at steps h and h/2 (four calls): the h² error
    term cancels, leaving O(h⁴). For a smooth nonlinearity of scale δ the
    central difference errs by ~(h/δ)²/3 (the STA's δ = 1e-4, h = 1e-6:
    3e-5), the extrapolation by ~(h/δ)⁴/30 (3e-10).
    """
    def central(step):
        fwd = ct.linearize(sys, x0, u0, eps=step)
        bwd = ct.linearize(sys, x0, u0, eps=-step)
        return [(a + b) / 2 for a, b in zip((fwd.A, fwd.B, fwd.C, fwd.D),
                                            (bwd.A, bwd.B, bwd.C, bwd.D))]

    mats = central(h)
    if richardson:
        mats = [(4 * b - a) / 3 for a, b in zip(mats, central(h / 2))]
    return ct.ss(*mats, inputs=sys.input_labels, outputs=sys.output_labels,
                 states=sys.state_labels, name=f"{sys.name}_lin")


def close_loop(G: ct.StateSpace, gain=1.0) -> np.ndarray:
    """A of the broken loop ``G`` closed by w = K y, K = diag(``gain``).

    ``gain`` may be one number or one per channel (1: the nominal loop; a
    scaled entry scales that channel's loop gain, the others stay closed).
    """
    K = np.diag(np.broadcast_to(np.asarray(gain, float), (G.ninputs,)))
    M = np.linalg.solve(np.eye(G.noutputs) - G.D @ K, G.C)  # y = (I − D K)⁻¹ C x
    return G.A + G.B @ K @ M


def rescaled_loop(cfg: AnalysisConfig, brk: str, channels: tuple[int, ...], gain: float,
                  x_op: np.ndarray) -> ct.StateSpace:
    """The *nonlinear* loop re-closed with the broken channels' gain times ``gain``, linearized.

    A static block closes the break with w = y0 + k (y − y0), y0 the returned
    signal at the operating point: k scales the loop gain of deviations and
    leaves the operating point where it was. An independent route to the
    closed-loop poles at gain k: no frequency response, no linear algebra on
    a broken-loop linearization.
    """
    broken = analysis_loop(cfg, brk, channels)
    n = broken.ninputs
    y0 = broken.output(0.0, x_op, np.zeros(n))  # the returned signal has no feedthrough from w
    w_names = list(broken.input_labels)
    y_names = list(broken.output_labels)
    k = float(gain)
    closer = ct.nlsys(None, lambda t, x, u, prm: y0 + k * (u - y0), name="gain",
                      inputs=[f"{y}_ret" for y in y_names], outputs=[f"{w}_cmd" for w in w_names])
    conns = [[f"{broken.name}.{w}", f"gain.{w}_cmd"] for w in w_names]
    conns += [[f"gain.{y}_ret", f"{broken.name}.{y}"] for y in y_names]
    loop = ct.interconnect([broken, closer], connections=conns, inplist=[], outlist=[],
                           check_unused=False, name=f"{broken.name}_k")
    return linearize(loop, x_op, [], richardson=cfg.linearize_richardson)
