"""Linearized estimation-error dynamics of the high-gain observer (Eq. 72).

The composite "plant → sensor → HGO", driven by external torques, is
linearized with ``control.linearize`` at rest (τ = 0, wheels still, exact
estimate ẑ = T(x), nominal plant = observer model). In the coordinates
(δx, ε̃) with ε̃ = DT δx − δẑ - a *linear* change of variables, DT being
the D matrix of ``control.linearize`` applied to a static block around the
normal-form map - the composite matrix is block triangular: the lower-left
block, the coupling from the plant to the estimation error, vanishes (it is
reported as ``decoupling``), and the lower-right block is the
estimation-error matrix, whose eigenvalues are compared with the analytic
ones: −Lη and the roots of s² + hi,1 s + hi,2 divided by εi. The extended
HGO (gains ``a11 … a23``) is checked the same way: its σ̂ states estimate
zero at rest on the nominal plant, and its channel polynomials are cubic.

At rest the error matrix is exactly block triangular (the only coupling,
∂(ξ̂12 ξ̂21)/∂ξ̂12 = ξ21 in the η̂ row, points one way), so the match is to
round-off, not an approximation.

Any other normal-form observer block (``block=``) is linearized the same way;
its error poles are compared with those of the HGO it equals near e = 0
(its registry entry's ``linear`` form): for the super-twisting observer, whose smoothed
injection ki1 φ1(e), ki2 φ2(e) has slopes ki1/√(2δ) and ki2/δ at e = 0, the
HGO with ε = √(2δ), hi1 = ki1, hi2 = 2 ki2 and the same Lη.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import control as ct
import numpy as np
from scipy.optimize import linear_sum_assignment

from ..blocks.estimators import is_extended, observer_estimator
from ..blocks.plant import PLANT_INPUTS, wmr_plant
from ..blocks.sensors import sensor
from ..registry import ESTIMATORS
from ..scenarios import get_scenario
from ..systems.wmr import WMRModel, WMRParameters
from .loops import equivalent_hgo, linearize

__all__ = ["hgo_error_matrix", "analytic_hgo_poles", "hgo_pole_check", "eps_sweep",
           "match_poles", "velocity_error_bound", "equivalent_hgo", "REST_POSE",
           "DEFAULT_EPS_SWEEP", "DISTURBANCE_FREQUENCY"]

#: Where the composite is linearized: a pose with ξ2,1 ≠ 0, so the one
#: triangular coupling is really present. Any pose at rest gives the same poles.
REST_POSE = (0.4, -0.3, 0.7)
DEFAULT_EPS_SWEEP = (0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1)
#: The frequency of the scenarios' disturbance τd = 5 sin 3t [rad/s].
DISTURBANCE_FREQUENCY = 3.0


def _normal_form_block(p0, model) -> ct.NonlinearIOSystem:
    """Static block x ↦ T(x); its linearization's D is the Jacobian DT."""
    p = p0.array
    return ct.nlsys(None, lambda t, x, u, prm: model.normal_from_state(u, p),
                    inputs=list(model.state_labels), outputs=5, name="normal_form")


def hgo_error_matrix(gains: Mapping[str, float] | None, p0: WMRParameters | None = None,
                     pose: Sequence[float] = REST_POSE, block: ct.NonlinearIOSystem | None = None,
                     richardson: bool = False, model=None,
                     plant: ct.NonlinearIOSystem | None = None) -> tuple[np.ndarray, float]:
    """Linearized estimation-error matrix of the HGO at rest, and the decoupling residual.

    Parameters
    ----------
    gains : mapping or None
        ``h11, h12, h21, h22, eps1, eps2, L_eta`` (validated by the HGO
        block), or the extended HGO's ``a11 … a23, eps1, eps2, L_eta``.
        Unused when ``block`` is given.
    p0 : WMRParameters, optional
        Nominal model, used for both the plant and the observer.
    pose : (x, y, theta)
        Rest pose of the linearization.
    block : control.NonlinearIOSystem, optional
        Linearize this observer block instead of the HGO of ``gains``: any
        normal-form observer (first five states the estimate ẑ, further
        states estimating zero at rest; inputs the measured pose and the
        torques) whose nominal model is ``p0``, e.g. the STA.
    richardson : bool
        Richardson-extrapolated central differences
        (:func:`~nhcontrol.analysis.loops.linearize`); needed for an
        injection that is nonlinear on a scale near the step (the STA's δ).
    model, plant : optional
        Another system of the class: its normal form (``SystemEntry.model()``)
        and its plant block at ``p0``, with ``block`` its observer (default
        the WMR: :class:`~nhcontrol.systems.wmr.WMRModel` and ``wmr_plant``).

    Returns
    -------
    A_err : ndarray (n, n)
        d ε̃/dt = A_err ε̃, ε̃ = T(x) − ẑ (then 0 − σ̂ for the extended HGO).
    decoupling : float
        max |∂ε̃̇/∂δx| relative to max |A_err| (0: the error is autonomous).
    """
    p0 = p0 or WMRParameters()
    model = model or WMRModel()
    hgo = block if block is not None else observer_estimator(gains, p0=p0)
    plant = plant if plant is not None else wmr_plant(p0)
    composite = ct.interconnect([plant, sensor(), hgo], inplist=list(PLANT_INPUTS),
                                outlist=list(hgo.output_labels), check_unused=False)
    x_rest = model.pose_state(pose)
    extra = hgo.nstates - 5  # σ̂: the nominal plant at rest has σ = 0
    x0 = np.concatenate([x_rest, model.normal_from_state(x_rest, p0.array), np.zeros(extra)])
    A = linearize(composite, x0, np.zeros(len(PLANT_INPUTS)), richardson=richardson).A
    DT = np.vstack([linearize(_normal_form_block(p0, model), [], x_rest,
                              richardson=richardson).D, np.zeros((extra, x_rest.size))])
    n, nx = hgo.nstates, plant.nstates
    M = np.block([[np.eye(nx), np.zeros((nx, n))], [DT, -np.eye(n)]])  # M⁻¹ = M
    At = M @ A @ M
    return At[nx:, nx:], float(np.max(np.abs(At[nx:, :nx])) / np.max(np.abs(At[nx:, nx:])))


def analytic_hgo_poles(gains: Mapping[str, float]) -> np.ndarray:
    """−Lη and the roots of s² + hi,1 s + hi,2, divided by εi (i = 1, 2).

    For extended-HGO gains, the roots of s³ + ai,1 s² + ai,2 s + ai,3.
    """
    poles = [-float(gains["L_eta"])]
    for i in (1, 2):
        coeffs = ([gains[f"a{i}{j}"] for j in (1, 2, 3)] if is_extended(gains)
                  else [gains[f"h{i}1"], gains[f"h{i}2"]])
        poles += list(np.roots([1.0, *coeffs]) / gains[f"eps{i}"])
    return np.array(poles, dtype=complex)


def match_poles(got: np.ndarray, expected: np.ndarray) -> tuple[np.ndarray, float]:
    """Pair ``got`` with ``expected`` (min total distance); max relative error."""
    got, expected = np.asarray(got, complex), np.asarray(expected, complex)
    cost = np.abs(got[:, None] - expected[None, :])
    rows, cols = linear_sum_assignment(cost)
    order = np.empty_like(got)
    order[cols] = got[rows]
    rel = np.abs(order - expected) / np.maximum(np.abs(expected), 1e-300)
    return order, float(rel.max())


def hgo_pole_check(gains: Mapping[str, float] | None, p0: WMRParameters | None = None,
                   pose: Sequence[float] = REST_POSE, block: ct.NonlinearIOSystem | None = None,
                   richardson: bool | None = None, model=None,
                   plant: ct.NonlinearIOSystem | None = None) -> dict:
    """Linearized HGO error poles vs the analytic ones, and the Hurwitz verdict.

    Parameters
    ----------
    gains : mapping or None
        HGO (or extended-HGO) gains: the analytic poles, and the block
        linearized unless ``block`` is given. With ``block``, the gains of
        the HGO the block is equivalent to near e = 0 (its entry's
        ``linear.equivalent``; the STA's: ``sta_equivalent_hgo``), or None to
        report the computed poles
        alone (``analytic`` and ``max_relative_error`` then None).
    p0, pose
        As :func:`hgo_error_matrix`.
    block : control.NonlinearIOSystem, optional
        The observer block to linearize (default: the HGO of ``gains``).
    richardson : bool, optional
        Default: on with ``block`` (its injection may be nonlinear on the
        scale of the step), off for the HGO itself.
    model, plant : optional
        Another system of the class (see :func:`hgo_error_matrix`).

    Returns
    -------
    dict
        ``poles`` (computed, in the order of ``analytic``), ``analytic``,
        ``max_relative_error``, ``hurwitz``, ``margin_to_axis`` (−max Re,
        rad/s: > 0 iff Hurwitz), ``decoupling``, ``gains``, ``pose``,
        ``richardson``.
    """
    rich = (block is not None) if richardson is None else bool(richardson)
    A_err, decoupling = hgo_error_matrix(gains, p0, pose, block, rich, model, plant)
    ev = np.linalg.eigvals(A_err).astype(complex)
    if gains is None:
        expected, rel = None, None
        got = ev[np.lexsort((ev.imag, -ev.real))]
    else:
        expected = analytic_hgo_poles(gains)
        got, rel = match_poles(ev, expected)
    top = float(np.max(got.real))
    return {"poles": got, "analytic": expected, "max_relative_error": rel,
            "hurwitz": bool(top < 0), "margin_to_axis": -top, "decoupling": decoupling,
            "gains": None if gains is None else dict(gains), "pose": list(pose),
            "richardson": rich}


def eps_sweep(gains: Mapping[str, float], eps_values: Sequence[float] = DEFAULT_EPS_SWEEP,
              p0: WMRParameters | None = None) -> list[dict]:
    """:func:`hgo_pole_check` for ε1 = ε2 = ε over ``eps_values``.

    Each entry adds ``eps`` and ``scaled_poles``: ε times the four ξ̂ poles,
    which stay at the roots of s² + hi,1 s + hi,2 (the 1/ε scaling); the
    η̂ pole −Lη does not scale.
    """
    out = []
    for eps in eps_values:
        if not (math.isfinite(eps) and eps > 0):
            raise ValueError(f"HGO eps must be a finite number > 0, got {eps!r}")
        check = hgo_pole_check({**gains, "eps1": eps, "eps2": eps}, p0)
        out.append({"eps": float(eps), **check, "scaled_poles": eps * check["poles"][1:]})
    return out


def velocity_error_bound(scenario: str = "circle", eps: float | None = None,
                         amplitude: float = 5.0, nominal: WMRParameters | None = None,
                         estimator: str = "hgo",
                         frequency: float = DISTURBANCE_FREQUENCY) -> float:
    r"""Predicted steady amplitude of |v − v̂| under τd.

    The HGO integrates the nominal model ξ̂̇2,2 = ᾱ + Γ̄0 + β̄0 τ. In closed
    loop the controller cancels the disturbance, τ ≈ τd, so its model misses
    ≈ −β̄0 τd = −2 P4,0 τd(t) in ξ̇2,2, and a high-gain observer turns an
    unknown input d into the velocity error ε (h2,1/h2,2) d below its
    bandwidth. The extended HGO estimates d itself and misses only ḋ:

    .. math::

        |v - \hat v|_{HGO} \approx \varepsilon \frac{h_{21}}{h_{22}} 2 P_{4,0} |\tau_d|,
        \qquad
        |v - \hat v|_{EHGO} \approx \varepsilon^2 \frac{a_{21}}{a_{23}} \omega_d
        2 P_{4,0} |\tau_d|.

    Each observer's formula is its registry entry's
    (:attr:`~nhcontrol.registry.TradeoffForm.bias`), with its default
    gains for the scenario at ``eps``.

    Parameters
    ----------
    scenario : str
        Whose observer gains (``circle``/``lemniscate``: tracking, ``posture``).
    eps : float, optional
        Default the scenario's ε.
    amplitude, frequency : float
        Of τd = amplitude · sin(frequency · t) on both wheels [N m, rad/s].
    nominal : WMRParameters, optional
    estimator : str
        A registered estimator with a trade-off form: the paper's HGO
        (linear in ε), the extended HGO (quadratic in ε), …
    """
    from ..spec import resolve
    sc = get_scenario(scenario)
    eps = sc.eps if eps is None else eps
    entry = ESTIMATORS[estimator]
    if entry.tradeoff is None or entry.gains is None:
        raise ValueError(f"estimator must be one with a velocity-bias formula (a trade-off "
                         f"form): {', '.join(n for n, e in ESTIMATORS.items() if e.tradeoff)}; "
                         f"got {estimator!r}")
    d = 2 * (nominal or WMRParameters()).P4 * amplitude
    gains = entry.tradeoff.gains(entry.gains(resolve(scenario).kind, None), eps)
    return entry.tradeoff.bias(gains, eps, d, frequency)
