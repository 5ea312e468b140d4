"""Levant's super-twisting observer for the two output channels, smoothed.

Davila, Fridman and Levant, "Second-order sliding-mode observer for
mechanical systems", IEEE TAC 50(11), 2005: the nominal normal-form model of
:mod:`nhcontrol.systems.wmr` plus, per channel, the super-twisting injection
k1 |e|^{1/2} sign(e) and k2 sign(e) in place of the HGO's linear one. The
sign is smoothed over a width δ (:func:`sta_smooth`) so that the toolbox's
adaptive stiff solvers can integrate it. Near e = 0 the smoothed observer is
the HGO with ε = √(2δ), h1 = k1, h2 = 2 k2; away from e = 0 its injection is
bounded, so it does not peak. See ``docs/estimators.md``, "Super-twisting
observer (sta)".
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import control as ct
import numpy as np

from ...kernel import kernel
from ...registry import ESTIMATORS, EstimatorEntry, LinearForm, TradeoffForm
from ...systems.model import nominal_of
from ...systems.wmr import WMRParameters, nf_derivative
from .common import XHAT0_TRACKING, finite, held_terms, measured_errors, observer_block
from .discrete import discrete_block, discretize, explicit_form, explicit_update, zeroing
from .hgo import HGO_STATES, hgo_initial_state

__all__ = ["STA_STATES", "STA_GAIN_NAMES", "STA_PREFIX", "STA_BOUNDS", "STA_TRACKING",
           "STA_POSTURE", "sta_smooth", "sta_injection", "sta_rhs", "sta_block_rhs",
           "sta_injection_terms", "sta_derivative", "sta_block_rhs_tuple",
           "levant_gains", "sta_gains", "validate_sta_gains", "sta_estimator", "STA_FORMS",
           "sta_discrete", "sta_implicit_form", "sta_implicit_update", "sta_implicit_error",
           "sta_equivalent_hgo", "STA_LINEAR", "STA_TRADEOFF"]

STA_STATES = HGO_STATES
STA_GAIN_NAMES = ("k11", "k12", "k21", "k22", "delta", "L_eta")
STA_PREFIX = "sta_"

#: Bounds (f1+ [rad/s²], f2+ [m/s²]) on what the nominal model misses in
#: ξ̇1,2 and ξ̇2,2 in the paper's scenarios (±20 % parameters, τd = 5 sin 3t
#: N·m on both wheels), margin included; the default gains are
#: :func:`levant_gains` of these. Channel 2: f2+ = 2 P4 |τd| + 2 |ΔP4| τman
#: at the −20 % corner of r and m (P4 = 1/(r m) = P4,0/0.64, |ΔP4| = 0.5625
#: P4,0): the disturbance, 78.1 (the closed loop's −β̄0 τd is 50: margin 1.56),
#: plus the parameter error on the torque τman the manoeuvre applies beyond
#: cancelling τd, 0 for tracking (→ 80) and the 40 N·m bound for posture
#: (+225 → 300). Channel 1: τd is common-mode and cancels; f1+ = 5 is 1.5 ×
#: the 3.4 rad/s² peak measured in state feedback (``docs/estimators.md``).
STA_BOUNDS = {"tracking": (5.0, 80.0), "posture": (5.0, 300.0)}


def levant_gains(f_plus: float) -> tuple[float, float]:
    """Levant's differentiator gains ``(k1, k2) = (1.5 √f+, 1.1 f+)`` for |unknown input| ≤ f+.

    Levant's choice for the differentiator (Automatica 34(3), 1998; Int. J.
    Control 76(9/10), 2003), which Davila, Fridman and Levant (2005) use too.
    k2 = 1.1 f+ > f+ is needed to hold the sliding error at zero against an
    input of size f+ (and, for the smoothed observer, for the error to have
    an equilibrium at all, see :func:`sta_estimator`). k1 = 1.5 √f+ is the
    value these papers report as working in simulation. It does not meet the
    sufficient, conservative condition of Davila et al.'s theorem as we read
    it, k1 > √(2/(k2 − f+)) (k2 + f+)(1 + p)/(1 − p) with 0 < p < 1, which
    for k2 = 1.1 f+ needs k1 > 9.4 √f+.

    Raises
    ------
    ValueError
        If ``f_plus`` is not a finite number > 0.
    """
    f = finite("STA bound f_plus", f_plus)
    if not f > 0:
        raise ValueError(f"STA bound f_plus must be > 0, got {f_plus!r}")
    return 1.5 * math.sqrt(f), 1.1 * f


def _defaults(bounds, L_eta, delta=1e-4):
    (k11, k12), (k21, k22) = levant_gains(bounds[0]), levant_gains(bounds[1])
    return dict(k11=k11, k12=k12, k21=k21, k22=k22, delta=delta, L_eta=L_eta)


#: Default gains: Levant's rule on :data:`STA_BOUNDS`, δ = 1e-4 (m, rad) and
#: Lη as the paper's HGO (5 tracking, 12 posture): k11 = 3.354, k12 = 5.5
#: (both); k21 = 13.42, k22 = 88 (tracking); k21 = 25.98, k22 = 330 (posture).
STA_TRACKING = _defaults(STA_BOUNDS["tracking"], 5.0)
STA_POSTURE = _defaults(STA_BOUNDS["posture"], 12.0)


def sta_gains(kind: str = "tracking", eps: float | None = None) -> dict[str, float]:
    """Default gains for ``kind`` (``"tracking"`` or ``"posture"``).

    ``eps`` is accepted for the registry's ``gains(kind, eps)`` signature and
    ignored: the observer has no ε (its width is δ).
    """
    if kind not in ("tracking", "posture"):
        raise ValueError(f"kind must be 'tracking' or 'posture', got {kind!r}")
    return dict(STA_POSTURE if kind == "posture" else STA_TRACKING)


@kernel
def sta_smooth(e, delta):
    r"""The smoothed super-twisting pair ``(φ1(e), φ2(e))`` of width δ > 0.

    .. math::

        \varphi_2(e) = \tanh(e/\delta) \approx \operatorname{sign} e, \qquad
        \varphi_1(e) = \operatorname{sign}(e) \sqrt{\delta \ln\cosh(e/\delta)}
        \approx |e|^{1/2} \operatorname{sign} e.

    φ1² = δ ln cosh(e/δ) is the integral of φ2, so φ2 = 2 φ1 φ1' exactly, as
    for the discontinuous pair (|e|^{1/2} sign e, sign e) and in Moreno's
    generalized super-twisting algorithm: ζ = (φ1(e1), e2) then obeys
    ζ̇ = φ1'(e1) [[−k1, 1], [−2 k2, 0]] ζ when no input is unknown, and
    V = ζᵀ P ζ is a strict Lyapunov function for every k1, k2 > 0.

    Both are odd, strictly increasing and analytic, and |φ2| < 1. For
    |e| ≫ δ, φ1² = |e| − δ ln 2 + O(e^{−2|e|/δ}) and 1 − |φ2| ≈ 2 e^{−2|e|/δ};
    at e = 0 the slopes are φ1'(0) = 1/√(2δ) and φ2'(0) = 1/δ.
    ln cosh x is evaluated as log1p(2 sinh²(x/2)) (no cancellation near 0)
    and, for x ≥ 20, as x − ln 2 + log1p(e^{−2x}) (no overflow).
    """
    x = abs(e) / delta
    if x < 20.0:
        sh = math.sinh(0.5 * x)
        lc = math.log1p(2.0 * sh * sh)
    else:
        lc = x - math.log(2.0) + math.log1p(math.exp(-2.0 * x))
    r = math.sqrt(delta * lc)
    return (r if e >= 0.0 else -r), math.tanh(e / delta)


@kernel
def sta_injection_terms(zh, meas, gains):
    """Core of :func:`sta_injection`, as a 5-tuple."""
    k11, k12, k21, k22 = gains[0], gains[1], gains[2], gains[3]
    delta, l_eta = gains[4], gains[5]
    e0, e1, e2 = measured_errors(zh, meas)
    r1, s1 = sta_smooth(e1, delta)
    r2, s2 = sta_smooth(e2, delta)
    return l_eta * e0, k11 * r1, k12 * s1, k21 * r2, k22 * s2


@kernel
def sta_injection(zh, meas, gains):
    """The output-injection terms alone (they read the measured pose only).

    ``Lη (ζ − η̂)``, ``ki1 φ1(ei)`` in ξ̂̇i,1 and ``ki2 φ2(ei)`` in ξ̂̇i,2, with
    ei = yi − ξ̂i,1 and φ1, φ2 of :func:`sta_smooth`;
    ``gains = [k11, k12, k21, k22, delta, L_eta]``.
    """
    return np.array(sta_injection_terms(zh, meas, gains))


@kernel
def sta_derivative(zh, meas, tau_r, tau_l, gains, p0):
    """Core of :func:`sta_rhs`: the nominal model plus the injection, as a 5-tuple."""
    m = nf_derivative(zh, tau_r, tau_l, p0)
    i = sta_injection_terms(zh, meas, gains)
    return m[0] + i[0], m[1] + i[1], m[2] + i[2], m[3] + i[3], m[4] + i[4]


@kernel
def sta_rhs(zh, meas, tau, gains, p0):
    """Super-twisting observer (Davila, Fridman and Levant 2005), smoothed.

    Parameters
    ----------
    zh : array (5,)
        Normal-form estimate ``[eta_hat, xi11_hat, xi12_hat, xi21_hat, xi22_hat]``.
    meas : array (3,)
        Measured pose ``[x, y, theta]``; ``theta`` must be continuous
        (unwrapped), because y1 = ξ1,1 = θ is integrated by the observer.
    tau : array (2,)
        Applied control torques ``[tau_r, tau_l]``.
    gains : array (6,)
        ``[k11, k12, k21, k22, delta, L_eta]``.
    p0 : array (5,)
        Nominal parameters ``[r, m, L, d, I]`` (for Γ̄0, β̄0).

    Returns
    -------
    array (5,)
        d/dt of ``zh``: the nominal normal-form model (τd = 0) plus
        :func:`sta_injection`, i.e. ξ̂̇i,1 = ξ̂i,2 + ki1 φ1(ei),
        ξ̂̇i,2 = [ᾱ + Γ̄0 + β̄0 τ]i + ki2 φ2(ei) and
        η̂̇ = ξ̂1,2 ξ̂2,1 + Lη (ζ − η̂).
    """
    return np.array(sta_derivative(zh, meas, tau[0], tau[1], gains, p0))


@kernel
def sta_block_rhs_tuple(t, x, u, p):
    """Block kernel: u = [x_meas, y_meas, theta_meas, τr, τl], p = [gains (6), nominal (5)]."""
    return sta_derivative(x, u, u[3], u[4], p[:6], p[6:])


@kernel
def sta_block_rhs(t, x, u, p):
    """:func:`sta_block_rhs_tuple` as an array: the continuous block's kernel."""
    return np.array(sta_block_rhs_tuple(t, x, u, p))


def validate_sta_gains(k11, k12, k21, k22, delta, L_eta) -> np.ndarray:
    """Check the observer gains and return the kernel vector.

    The condition checked is the one that does not depend on the unknown
    input's bound: every gain a finite number > 0. With ki1, ki2 > 0 the
    error converges to zero from everywhere when no input is unknown (Moreno
    and Osorio for the super-twisting algorithm; for the smoothed pair, the
    Lyapunov function of :func:`sta_smooth`, whose matrix is Hurwitz iff
    s² + ki1 s + 2 ki2 is, i.e. iff ki1, ki2 > 0). Against an unknown input
    |Fi| ≤ fi+ the observer needs ki2 > fi+ as well (and ki1 large enough):
    the validator cannot know fi+, so that condition belongs to the gain
    rule (:func:`levant_gains`, :data:`STA_BOUNDS`).

    Raises
    ------
    ValueError
        Naming the first gain that is not a finite number > 0.
    """
    values = dict(zip(STA_GAIN_NAMES, (k11, k12, k21, k22, delta, L_eta)))
    g = {k: finite(f"STA gain {k}", v) for k, v in values.items()}
    for k, v in g.items():
        if not v > 0:
            raise ValueError(f"STA gain {k} must be > 0, got {values[k]!r}")
    return np.array([g[k] for k in STA_GAIN_NAMES])


def sta_estimator(k11: float = STA_TRACKING["k11"], k12: float = STA_TRACKING["k12"],
                  k21: float = STA_TRACKING["k21"], k22: float = STA_TRACKING["k22"],
                  delta: float = STA_TRACKING["delta"], L_eta: float = STA_TRACKING["L_eta"],
                  *, p0: WMRParameters | None = None,
                  xhat0: Sequence[float] = XHAT0_TRACKING,
                  name: str = "estimator", model=None) -> ct.NonlinearIOSystem:
    r"""Levant's super-twisting observer (Davila, Fridman and Levant 2005) as a block.

    The HGO's nominal model with, per channel, super-twisting output
    injection whose sign is smoothed over a width δ. Same inputs, states and
    outputs as :func:`~nhcontrol.blocks.estimators.hgo.hgo_estimator`: it
    swaps in for the HGO.

    Parameters
    ----------
    k11, k12, k21, k22 : float
        Gains of channel 1 (heading, y1 = θ) and channel 2 (y2 = ξ2,1), > 0;
        channel i holds its error against an unknown input |Fi| < ki2 in
        ξ̇i,2. Defaults :data:`STA_TRACKING`, Levant's (1.5 √f+, 1.1 f+)
        (:func:`levant_gains`) for f1+ = 5 rad/s², f2+ = 80 m/s²
        (:data:`STA_BOUNDS`): k11 = 3.354, k12 = 5.5, k21 = 13.42, k22 = 88;
        ``sta_estimator(**STA_POSTURE)`` for posture (f2+ = 300 m/s²:
        k21 = 25.98, k22 = 330, and Lη = 12).
    delta : float
        Smoothing width δ > 0, in the outputs' units (rad, m): sign e becomes
        tanh(e/δ) (:func:`sta_smooth`). Under a slow unknown input the error
        settles at ei,1 ∝ δ, ei,2 ∝ √δ. Default 1e-4.
    L_eta : float
        Internal-observer gain Lη > 0 (the η̂ error pole is −Lη).
    p0 : WMRParameters, optional
        Nominal model (default: the paper's nominal values), as params
        ``sta_r, sta_m, sta_L, sta_d, sta_I``.
    xhat0 : sequence
        Initial pose guess ``(x, y, theta[, v, omega])``; its normal-form
        image (:func:`~nhcontrol.blocks.estimators.hgo.hgo_initial_state`)
        is stored as ``sys.initial_state`` (python-control blocks carry no
        initial state of their own).
    name : str
        Block name.
    model : WMRModel or DerivedModel, optional
        The system the kernels run on (``SystemEntry.model()``; default the
        WMR), ``p0`` its parameters: see :doc:`/generic`.

    Returns
    -------
    control.NonlinearIOSystem
        Continuous time; inputs ``x_meas, y_meas, theta_meas, tau_r, tau_l``;
        states ``eta_hat, xi11_hat, xi12_hat, xi21_hat, xi22_hat``; outputs
        ``x_hat, y_hat, theta_hat, v_hat, omega_hat``; params
        ``sta_k11 … sta_L_eta`` (``sta_delta`` included) and the nominal
        model ``sta_r … sta_I``.

    Raises
    ------
    ValueError
        A gain (δ included) that is not a finite number > 0, or a non-finite
        or mis-sized initial estimate.

    Notes
    -----
    With ei = yi − ξ̂i,1,

    .. math::

        \dot{\hat\eta} &= \hat\xi_{12} \hat\xi_{21} + L_\eta (\zeta - \hat\eta) \\
        \dot{\hat\xi}_{i1} &= \hat\xi_{i2} + k_{i1} \varphi_1(e_i), \qquad
        \varphi_1(e) = \operatorname{sign}(e) \sqrt{\delta \ln\cosh(e/\delta)}
        \to |e|^{1/2} \operatorname{sign} e \\
        \dot{\hat\xi}_{i2} &= [\bar\alpha + \bar\Gamma_0 + \bar\beta_0 \tau]_i
        + k_{i2} \varphi_2(e_i), \qquad
        \varphi_2(e) = \tanh(e/\delta) \to \operatorname{sign} e.

    Channel i's error under the unknown input Fi = ξ̇i,2 − [nominal model]i
    obeys ėi,1 = ei,2 − ki1 φ1(ei,1), ėi,2 = Fi − ki2 φ2(ei,1). As δ → 0
    this is the super-twisting algorithm, exact (e = 0 in finite time) when
    ki2 > |Fi| and ki1 is large enough. For δ > 0 and a slow Fi with
    |Fi| < ki2 it settles where φ2(ei,1) = Fi/ki2:

    .. math::

        e_{i1} = \delta \operatorname{artanh}(F_i/k_{i2}), \qquad
        e_{i2} = k_{i1} \operatorname{sign}(F_i)
        \sqrt{\tfrac{\delta}{2} \ln \frac{1}{1 - F_i^2/k_{i2}^2}};

    for |Fi| ≥ ki2 there is no equilibrium. Linearized at e = 0 the error
    poles are the roots of s² + (ki1/√(2δ)) s + ki2/δ, those of the HGO
    with ε = √(2δ), h1 = ki1, h2 = 2 ki2; with the tracking defaults about
    −474 ± 809j (channel 2) and −119 ± 202j rad/s (channel 1), posture
    −919 ± 1567j for channel 2, so a loop containing it is stiff. Unlike the
    HGO's, the injection is bounded (|ki2 φ2| < ki2, |ki1 φ1| < ki1
    |e|^{1/2}), so the estimates do not peak from a large initial error.

    Examples
    --------
    >>> import numpy as np
    >>> from nhcontrol.blocks import sta_estimator
    >>> sta = sta_estimator(xhat0=(1.0, 0.0, 0.0))  # at rest at x = 1 m
    >>> sta.state_labels
    ['eta_hat', 'xi11_hat', 'xi12_hat', 'xi21_hat', 'xi22_hat']
    >>> sta.params["sta_k12"], sta.params["sta_delta"]
    (5.5, 0.0001)

    A heading error far beyond δ saturates the injection of ξ̂1,2 at k12:

    >>> dz = sta.dynamics(0.0, sta.initial_state, [1.0, 0.0, 0.01, 0.0, 0.0])
    >>> print(np.round(dz[2], 6))
    5.5
    """
    gains = validate_sta_gains(k11, k12, k21, k22, delta, L_eta)
    p0 = p0 or nominal_of(model)
    return observer_block(sta_block_rhs, validate_sta_gains, STA_GAIN_NAMES, STA_PREFIX,
                          STA_STATES, gains, p0, hgo_initial_state(xhat0, p0), name, model)


# ------------------------------------------------------- discrete-time forms
#
# The kernel vector of the discrete forms: the continuous block's (6 gains, the
# nominal model), the same with the injection gains zeroed (the prediction), Ts.

_NP = len(STA_GAIN_NAMES) + 5
#: The injection gains (k11 … k22, L_eta), zeroed in the predicting params; δ is kept.
_PREDICT = zeroing([0, 1, 2, 3, 5])


@kernel
def sta_implicit_error(target, a, b, delta):
    """The e with e + a φ1(e) + b φ2(e) = target (a, b ≥ 0; φ of :func:`sta_smooth`).

    The left side is odd and strictly increasing, so the root is unique and
    lies between 0 and ``target``: Newton's method from the root of the
    linearization at 0, kept inside that bracket by bisection. φ1' = φ2 / (2 φ1)
    (φ1² is the integral of φ2), 1/√(2δ) at 0; φ2' = (1 − φ2²)/δ.
    """
    if target == 0.0 or (a == 0.0 and b == 0.0):
        return target
    lo, hi = min(0.0, target), max(0.0, target)
    e = target / (1.0 + a / math.sqrt(2.0 * delta) + b / delta)
    for _ in range(200):
        r, s = sta_smooth(e, delta)
        g = e + a * r + b * s - target
        if g == 0.0:
            return e
        if g > 0.0:
            hi = e
        else:
            lo = e
        d1 = 1.0 / math.sqrt(2.0 * delta) if r == 0.0 else s / (2.0 * r)
        nxt = e - g / (1.0 + a * d1 + b * (1.0 - s * s) / delta)
        if not lo < nxt < hi:
            nxt = 0.5 * (lo + hi)
        if abs(nxt - e) <= 1e-15 * abs(nxt) or hi - lo <= 1e-15 * abs(nxt):
            return nxt
        e = nxt
    return e


@kernel
def _sta_implicit_channel(x1, x2, y, f, k1, k2, delta, h):
    """One channel: the injection at the new error e⁺, the model term f held."""
    target = y - x1 - h * x2 - h * h * f  # the error the model alone would leave
    r, s = sta_smooth(sta_implicit_error(target, h * k1, h * h * k2, delta), delta)
    x2n = x2 + h * (f + k2 * s)
    return x1 + h * (x2n + k1 * r), x2n


@kernel
def sta_implicit_update(t, x, u, p):
    """Block kernel of the "implicit" super-twisting observer.

    The injection taken at the end of the sample (backward Euler in the new
    error, as in the implicit discretizations of the super-twisting algorithm
    of Brogliato, Polyakov and Efimov, IEEE TAC 65(8), 2020), the model term
    explicit: per channel e⁺ + Ts k1 φ1(e⁺) + Ts² k2 φ2(e⁺) = e_pred, whose
    left side is odd and increasing, so e⁺ is unique (:func:`sta_implicit_error`).
    Linearized it is backward Euler, z = 1/(1 − Ts λ): stable at every Ts.
    """
    g = p[:_NP] if u[5] > 0.5 else p[_NP:2 * _NP]
    h = p[2 * _NP]
    zeta, y2, q, f1, f2 = held_terms(x, u, p[6:_NP])
    eta = (x[0] + h * (q + g[5] * zeta)) / (1.0 + h * g[5])  # backward Euler, Lη at the end
    a1, b1 = _sta_implicit_channel(x[1], x[2], u[2], f1, g[0], g[1], g[4], h)
    a2, b2 = _sta_implicit_channel(x[3], x[4], y2, f2, g[2], g[3], g[4], h)
    return eta, a1, b1, a2, b2


def sta_implicit_form(block, Ts: float, name: str | None = None) -> ct.NonlinearIOSystem:
    """The "implicit" form (:func:`sta_implicit_update`) of an :func:`sta_estimator` block."""
    return discrete_block(block, Ts, sta_implicit_update,
                          lambda q: np.concatenate([_PREDICT(q), [Ts]]), "implicit", name)


sta_euler_update = explicit_update(sta_block_rhs, len(STA_STATES), _NP, 5, "euler",
                                   call=sta_block_rhs_tuple, module=__name__,
                                   name="sta_euler_update")
sta_rk4_update = explicit_update(sta_block_rhs, len(STA_STATES), _NP, 5, "rk4",
                                 call=sta_block_rhs_tuple, module=__name__,
                                 name="sta_rk4_update")

#: The super-twisting observer's discrete-time forms, the recommended first.
STA_FORMS = {"implicit": sta_implicit_form, "rk4": explicit_form("rk4", _PREDICT),
             "euler": explicit_form("euler", _PREDICT)}


def sta_discrete(Ts: float, method: str = "implicit", **settings) -> ct.NonlinearIOSystem:
    """The discrete form ``method`` (:data:`STA_FORMS`) of ``sta_estimator(**settings)``."""
    return discretize(sta_estimator(**settings), Ts, method, forms=STA_FORMS, label="sta")


def sta_equivalent_hgo(gains) -> dict[str, float]:
    """The HGO the smoothed super-twisting observer linearizes to at e = 0.

    ε1 = ε2 = √(2δ), hi1 = ki1, hi2 = 2 ki2, Lη the same: φ1'(0) = 1/√(2δ)
    and φ2'(0) = 1/δ (:func:`sta_smooth`), so ki1 φ1(e) ≈ (hi1/ε) e and
    ki2 φ2(e) ≈ (hi2/ε²) e.
    """
    eps = math.sqrt(2.0 * float(gains["delta"]))
    return {"h11": float(gains["k11"]), "h12": 2.0 * float(gains["k12"]),
            "h21": float(gains["k21"]), "h22": 2.0 * float(gains["k22"]),
            "eps1": eps, "eps2": eps, "L_eta": float(gains["L_eta"])}


#: Its linearization at e = 0: an HGO (:func:`sta_equivalent_hgo`).
STA_LINEAR = LinearForm(
    equivalent=sta_equivalent_hgo,
    rule=("eps1 = eps2 = sqrt(2 delta), h_i1 = k_i1, h_i2 = 2 k_i2, L_eta the same "
          "(the smoothed injection's slopes at e = 0: k_i1/sqrt(2 delta), k_i2/delta)"))


def _sta_bias(g, eps, d, frequency) -> float:
    """Its smoothed injection holds k22 tanh(e/δ) = d at e = δ atanh(d/k22), where the
    velocity error is k21 φ1(e) = k21 √(−½ δ ln(1 − (d/k22)²)); inf when d ≥ k22."""
    ratio = d / g["k22"]
    if ratio >= 1.0:
        return math.inf
    return g["k21"] * math.sqrt(-0.5 * g["delta"] * math.log1p(-ratio**2))


#: The trade-off's view: its ε is √(2δ) (the equivalent HGO's), so it sets δ = ε²/2.
STA_TRADEOFF = TradeoffForm(
    settings=lambda eps: {"params": {STA_PREFIX + "delta": 0.5 * eps**2}},
    gains=lambda g, eps: {**g, "delta": 0.5 * eps**2},
    chains=lambda g: [(g["k11"], 2 * g["k12"]), (g["k21"], 2 * g["k22"])],
    bias=_sta_bias, label="super-twisting (ε = √(2δ))")


ESTIMATORS.register(EstimatorEntry(
    "sta", build=lambda spec: sta_estimator(**spec.estimator_gains, p0=spec.nominal,
                                            xhat0=spec.xhat0, model=spec.model),
    gains=sta_gains, validate=lambda g: validate_sta_gains(**g),
    forms=STA_FORMS, linear=STA_LINEAR, tradeoff=STA_TRADEOFF,
    help="super-twisting sliding-mode observer (Davila, Fridman and Levant 2005)"))
