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
deep inside.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Mapping

import control as ct
import numpy as np

from ..blocks.bsmc import (ESTIMATE_SIGNALS, BSMCGains, bsmc_controller, bsmc_terms,
                           estimate_to_normal, TERM_NAMES)
from ..blocks.estimators import (EHGO_GAIN_NAMES, HGO_GAIN_NAMES, extend_hgo_gains,
                                 observer_estimator, state_estimator)
from ..blocks.references import REF_SIGNALS, Path, get_path, reference_generator
from ..blocks.sensors import sensor
from ..scenarios import get_scenario
from ..systems.wmr import WMRParameters, linearizing_torque
from .frames import error_observer, error_plant

__all__ = ["AnalysisConfig", "analysis_loop", "aux_law", "linearizing_layer",
           "OperatingPointReport", "operating_point", "linearize", "close_loop", "rescaled_loop",
           "BREAKS", "SCENARIO_REFERENCE"]

#: Loop points: the break's input names (into the plant side) and output names.
BREAKS = {"torque": (("w_tau_r", "w_tau_l"), ("tau_r", "tau_l")),
          "aux": (("w_u1", "w_u2"), ("u1", "u2"))}
#: ``nhcontrol analyze --scenario`` to the reference it linearizes on.
SCENARIO_REFERENCE = {"tracking": "circle", "posture": "posture"}
_T = {name: k for k, name in enumerate(TERM_NAMES)}


@dataclass(frozen=True)
class AnalysisConfig:
    """What to linearize: scenario gains, estimator, parameter mismatch.

    Parameters
    ----------
    scenario : {"tracking", "posture"}
        ``tracking`` is the circle of the paper's Fig. 4 (the reference whose
        error dynamics are time-invariant); ``posture`` the zero reference.
    estimator : {"state", "hgo", "ehgo"}
        State feedback (true state), the HGO or the extended HGO driven by
        the measured pose.
    eps : float, optional
        HGO ε1 = ε2 (default: the scenario's 0.01).
    uncertainty : float
        True parameters = nominal × (1 + uncertainty). The default 0 makes
        the origin the operating point (the paper's nominal design);
        the paper's ±0.2 moves it (found by ``find_operating_point``).
    gains : mapping, optional
        Overrides of the scenario's BSMC gains (``k1``, ``gamma2``,
        ``delta`` ...), validated by :class:`~nhcontrol.blocks.bsmc.BSMCGains`.
    observer : mapping, optional
        Overrides of the observer gains (HGO: ``h11`` ... ``L_eta``; extended
        HGO: ``a11`` ... ``L_eta``; ``eps`` wins over ``eps1``/``eps2``),
        validated by the observer block.
    """

    scenario: str = "tracking"
    estimator: str = "state"
    eps: float | None = None
    uncertainty: float = 0.0
    gains: Mapping[str, float] = field(default_factory=dict)
    observer: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self):
        if self.scenario not in SCENARIO_REFERENCE:
            raise ValueError(f"unknown scenario {self.scenario!r}; choose one of "
                             f"{', '.join(SCENARIO_REFERENCE)}")
        if self.estimator not in ("state", "hgo", "ehgo"):
            raise ValueError(f"estimator must be 'state', 'hgo' or 'ehgo' for the analysis, "
                             f"got {self.estimator!r}")
        if not (math.isfinite(self.uncertainty) and self.uncertainty > -1):
            raise ValueError(f"uncertainty must be a finite number > -1, got {self.uncertainty!r}")
        if self.eps is not None and not (math.isfinite(self.eps) and self.eps > 0):
            raise ValueError(f"HGO eps must be a finite number > 0, got {self.eps!r}")
        names = EHGO_GAIN_NAMES if self.estimator == "ehgo" else HGO_GAIN_NAMES
        unknown = set(self.observer) - set(names)
        if unknown:
            raise ValueError(f"unknown observer gain(s) {sorted(unknown)}; "
                             f"known: {', '.join(names)}")
        self.bsmc_gains  # validate now, with BSMCGains' own messages
        self.hgo_gains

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

    @property
    def hgo_gains(self) -> dict[str, float]:
        """The observer's gains (scenario's, then overrides, then ``eps``).

        HGO gains ``h11 … L_eta``; for ``estimator="ehgo"`` the extended
        HGO's ``a11 … L_eta``, made from the scenario's pairs by
        :func:`~nhcontrol.blocks.estimators.extend_hgo_gains`.
        """
        g = self._scenario.hgo_gains()
        if self.estimator == "ehgo":
            g = extend_hgo_gains(g)
        g.update(self.observer)
        if self.eps is not None:
            g.update(eps1=self.eps, eps2=self.eps)
        self.observer_block(g)  # validates: Hurwitz polynomials, eps > 0, L_eta > 0
        return g

    def observer_block(self, gains: Mapping[str, float] | None = None) -> ct.NonlinearIOSystem:
        """The HGO or extended-HGO block with ``gains`` (default :attr:`hgo_gains`)."""
        return observer_estimator(self.hgo_gains if gains is None else gains, p0=self.nominal)

    @property
    def nominal(self) -> WMRParameters:
        return WMRParameters()

    @property
    def true_params(self) -> WMRParameters:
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


def linearizing_layer(gains: BSMCGains, nominal: WMRParameters,
                      aux_inputs=("u1", "u2"), name: str = "layer") -> ct.NonlinearIOSystem:
    """τ = β̄0⁻¹(u − ᾱ − Γ̄0) (Eq. 20) at the estimate, clipped at ``tau_max``.

    The second half of :func:`~nhcontrol.blocks.bsmc.bsmc_law`.
    """
    p0, tmax = nominal.array, gains.tau_max
    n = len(ESTIMATE_SIGNALS)

    def outfcn(t, x, u, prm):
        tau = linearizing_torque(np.ascontiguousarray(u[n:n + 2]),
                                 estimate_to_normal(np.ascontiguousarray(u[:n])), p0)
        return np.clip(tau, -tmax, tmax)

    return ct.nlsys(None, outfcn, name=name, inputs=[*ESTIMATE_SIGNALS, *aux_inputs],
                    outputs=["tau_r", "tau_l"])


def _estimator_blocks(cfg: AnalysisConfig):
    """Sensor and estimator; an observer in reference-relative coordinates ê."""
    if cfg.estimator == "state":
        return [state_estimator(cfg.true_params)]  # exact (v, ω): true r, L
    return [sensor(), error_observer(cfg.observer_block())]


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
    blocks = [error_plant(cfg.true_params,
                          torque_inputs=point_in if brk == "torque" else ("tau_r", "tau_l")),
              reference_generator(cfg.path), *_estimator_blocks(cfg)]
    if brk == "aux":
        blocks += [aux_law(gains), linearizing_layer(gains, cfg.nominal, point_in)]
    else:
        blocks.append(bsmc_controller(gains, cfg.nominal))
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


def _newton_step(loop, x):
    f = loop.dynamics(0.0, x, [])
    A = linearize(loop, x, []).A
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
    step = _newton_step(loop, x)
    if not step < tol:
        op = ct.find_operating_point(loop, x, [], return_result=True)
        x, found = np.asarray(op.result.x, float), "control.find_operating_point"
        step = _newton_step(loop, x)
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


def linearize(sys: ct.NonlinearIOSystem, x0, u0=0.0, h: float = 1e-6) -> ct.StateSpace:
    """Central-difference linearization from two ``control.linearize`` calls (steps ±h)."""
    fwd = ct.linearize(sys, x0, u0, eps=h)
    bwd = ct.linearize(sys, x0, u0, eps=-h)
    mean = [(a + b) / 2 for a, b in zip((fwd.A, fwd.B, fwd.C, fwd.D), (bwd.A, bwd.B, bwd.C, bwd.D))]
    return ct.ss(*mean, inputs=sys.input_labels, outputs=sys.output_labels,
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
    return linearize(loop, x_op, [])
