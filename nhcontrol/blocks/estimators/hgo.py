"""The paper's full-order high-gain observer (Eq. 72).

The nominal normal-form model of :mod:`nhcontrol.systems.wmr` plus output
injection; its velocity estimates carry the bias ε (hi,1/hi,2) σ under an
unknown input σ (see :func:`nhcontrol.analysis.velocity_error_bound`).
"""

from __future__ import annotations

from collections.abc import Sequence

import control as ct
import numpy as np

from ...kernel import kernel
from ...registry import ESTIMATORS, EstimatorEntry, LinearForm, TradeoffForm
from ...systems.model import nominal_of
from ...systems.wmr import WMRParameters, nf_derivative, pose_coordinates
from .common import (
    XHAT0_TRACKING,
    held_terms,
    measured_errors,
    observer_block,
    pose_guess,
    validate_observer_gains,
)
from .discrete import (
    discretize,
    explicit_form,
    explicit_update,
    zeroing,
    zoh_coefficients,  # defined in discrete.py now; still exported here
    zoh_form,
    zoh_set,
)

__all__ = ["HGO_STATES", "HGO_GAIN_NAMES", "HGO_PREFIX", "HGO_TRACKING", "HGO_POSTURE", "hgo_rhs",
           "hgo_injection", "validate_hgo_gains", "hgo_initial_state", "hgo_estimator",
           "hgo_block_rhs", "hgo_block_rhs_tuple", "hgo_gains", "hgo_derivative",
           "injection_terms", "HGO_FORMS", "hgo_discrete", "hgo_zoh_form", "hgo_zoh_update",
           "zoh_coefficients", "HGO_LINEAR", "HGO_TRADEOFF"]

HGO_STATES = ("eta_hat", "xi11_hat", "xi12_hat", "xi21_hat", "xi22_hat")
HGO_GAIN_NAMES = ("h11", "h12", "h21", "h22", "eps1", "eps2", "L_eta")
HGO_PREFIX = "hgo_"

#: The paper's observer gains (Section 8), tracking and posture scenarios.
HGO_TRACKING = dict(h11=2.0, h12=3.0, h21=6.0, h22=11.0, eps1=0.01, eps2=0.01, L_eta=5.0)
HGO_POSTURE = dict(h11=6.0, h12=13.0, h21=2.0, h22=6.0, eps1=0.01, eps2=0.01, L_eta=12.0)


@kernel
def hgo_rhs(zh, meas, tau, gains, p0):
    """Full-order high-gain observer, Eq. 72.

    Parameters
    ----------
    zh : array (5,)
        Normal-form estimate ``[eta_hat, xi11_hat, xi12_hat, xi21_hat, xi22_hat]``.
    meas : array (3,)
        Measured pose ``[x, y, theta]``; ``theta`` must be continuous
        (unwrapped), because y1 = ξ1,1 = θ is integrated by the observer.
    tau : array (2,)
        Applied control torques ``[tau_r, tau_l]``.
    gains : array (7,)
        ``[h11, h12, h21, h22, eps1, eps2, L_eta]``.
    p0 : array (5,)
        Nominal parameters ``[r, m, L, d, I]`` (for Γ̄0, β̄0).

    Returns
    -------
    array (5,)
        d/dt of ``zh``: the nominal normal-form model (τd = 0) plus the
        output-injection terms Lη (ζ − η̂) and (hi,1/εi, hi,2/εi²)(yi − ξ̂i,1).
    """
    return np.array(hgo_derivative(zh, meas, tau[0], tau[1], gains, p0))


@kernel
def hgo_derivative(zh, meas, tau_r, tau_l, gains, p0):
    """Core of :func:`hgo_rhs`: the nominal model plus the injection, as a 5-tuple."""
    m = nf_derivative(zh, tau_r, tau_l, p0)
    i = injection_terms(zh, meas, gains)
    return m[0] + i[0], m[1] + i[1], m[2] + i[2], m[3] + i[3], m[4] + i[4]


@kernel
def hgo_block_rhs_tuple(t, x, u, p):
    """Block kernel: u = [x_meas, y_meas, theta_meas, τr, τl], p = [gains (7), nominal (5)]."""
    return hgo_derivative(x, u, u[3], u[4], p[:7], p[7:])


@kernel
def hgo_block_rhs(t, x, u, p):
    """:func:`hgo_block_rhs_tuple` as an array (the block itself calls the tuple form)."""
    return np.array(hgo_block_rhs_tuple(t, x, u, p))


@kernel
def injection_terms(zh, meas, gains):
    """Core of :func:`hgo_injection`, as a 5-tuple."""
    h11, h12, h21, h22 = gains[0], gains[1], gains[2], gains[3]
    eps1, eps2, l_eta = gains[4], gains[5], gains[6]
    e0, e1, e2 = measured_errors(zh, meas)
    return (l_eta * e0, h11 / eps1 * e1, h12 / (eps1 * eps1) * e1, h21 / eps2 * e2,
            h22 / (eps2 * eps2) * e2)


@kernel
def hgo_injection(zh, meas, gains):
    """The output-injection terms of Eq. 72 alone (they read the measured pose only).

    ``Lη (ζ − η̂)`` and ``(hi,1/εi, hi,2/εi²)(yi − ξ̂i,1)``; the HGO of any
    system with the WMR's outputs is its nominal model plus these terms.
    """
    return np.array(injection_terms(zh, meas, gains))



def validate_hgo_gains(h11, h12, h21, h22, eps1, eps2, L_eta) -> np.ndarray:
    """Check the observer gains and return the kernel vector.

    Raises
    ------
    ValueError
        If a gain is not finite; if s² + hi,1 s + hi,2 is not Hurwitz (a
        second-order polynomial is Hurwitz iff hi,1 > 0 and hi,2 > 0); if
        εi ≤ 0 or Lη ≤ 0.
    """
    return validate_observer_gains("HGO", HGO_GAIN_NAMES,
                                   (h11, h12, h21, h22, eps1, eps2, L_eta), 2)



def hgo_initial_state(xhat0: Sequence[float] = XHAT0_TRACKING,
                      p0: WMRParameters | None = None) -> np.ndarray:
    """Initial HGO state (normal-form estimate) from a pose guess.

    Parameters
    ----------
    xhat0 : sequence
        ``(x, y, theta)`` [m, m, rad], optionally followed by ``(v, omega)``
        (default 0: the velocities are unknown). The paper uses
        x̂ = ŷ = 0 with θ̂ = 57° (tracking, :data:`XHAT0_TRACKING`) or 45°
        (posture, :data:`XHAT0_POSTURE`).
    p0 : optional
        Unused: the image depends on the pose and body speeds only (kept for
        the callers that pass it).

    Returns
    -------
    ndarray (5,)
        ``[eta_hat, xi11_hat, xi12_hat, xi21_hat, xi22_hat]``.
    """
    x, y, th, v, w = pose_guess(xhat0)
    eta, xi21 = pose_coordinates(x, y, th)
    # T of Eq. 58 from the pose and body speeds: the same for every system of the class
    return np.array((eta, th, w, xi21, v - w * eta))



def hgo_estimator(h11: float = 2.0, h12: float = 3.0, h21: float = 6.0, h22: float = 11.0,
                  eps1: float = 0.01, eps2: float = 0.01, L_eta: float = 5.0, *,
                  p0: WMRParameters | None = None,
                  xhat0: Sequence[float] = XHAT0_TRACKING,
                  name: str = "estimator", model=None) -> ct.NonlinearIOSystem:
    """The paper's full-order high-gain observer (Eq. 72) as a block.

    Parameters
    ----------
    h11, h12, h21, h22 : float
        Observer polynomial coefficients: s² + hi,1 s + hi,2 must be Hurwitz.
        Defaults are the paper's tracking gains (:data:`HGO_TRACKING`; use
        ``hgo_estimator(**HGO_POSTURE)`` for posture).
    eps1, eps2 : float
        High-gain parameters εi > 0: channel i's linearized error poles are
        the roots of s² + hi,1 s + hi,2 divided by εi.
    L_eta : float
        Internal-observer gain Lη > 0 (the η̂ error pole is −Lη).
    p0 : WMRParameters, optional
        Nominal model (default: the paper's nominal values), as params
        ``hgo_r, hgo_m, hgo_L, hgo_d, hgo_I``.
    xhat0 : sequence
        Initial pose guess ``(x, y, theta[, v, omega])``; its normal-form image
        (:func:`hgo_initial_state`) is stored as ``sys.initial_state``
        (python-control blocks carry no initial state of their own).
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
        ``hgo_h11 … hgo_L_eta`` and the nominal model ``hgo_r … hgo_I``.

    Raises
    ------
    ValueError
        Non-Hurwitz gain pair, εi ≤ 0, Lη ≤ 0, non-finite gains, or a
        non-finite initial estimate.

    Notes
    -----
    With ε = 0.01 the observer poles sit near −100 ± 141j (tracking channel 1)
    and −300 ± 141j rad/s: a loop containing it is stiff for explicit
    solvers, and the estimates peak during the transient (≈ 1/ε times the
    initial error).

    Examples
    --------
    >>> import numpy as np
    >>> from nhcontrol.blocks import hgo_estimator
    >>> hgo = hgo_estimator(xhat0=(1.0, 0.0, 0.0))  # at rest at x = 1 m
    >>> hgo.input_labels
    ['x_meas', 'y_meas', 'theta_meas', 'tau_r', 'tau_l']
    >>> hgo.output_labels
    ['x_hat', 'y_hat', 'theta_hat', 'v_hat', 'omega_hat']
    >>> hgo.params["hgo_h11"], hgo.params["hgo_eps1"]
    (2.0, 0.01)
    >>> print(hgo.initial_state)  # eta, xi11 (theta), xi12, xi21, xi22
    [0. 0. 0. 1. 0.]
    >>> print(hgo.output(0.0, hgo.initial_state, np.zeros(5)))
    [1. 0. 0. 0. 0.]

    The estimate agrees with the measured pose at rest, so it stays; a
    heading error e = 0.01 rad is injected into channel 1 with the gains
    h11/ε1 and h12/ε1² (2 rad/s and 300 rad/s² here):

    >>> z = hgo.initial_state
    >>> print(hgo.dynamics(0.0, z, [1.0, 0.0, 0.0, 0.0, 0.0]))
    [0. 0. 0. 0. 0.]
    >>> print(np.round(hgo.dynamics(0.0, z, [1.0, 0.0, 0.01, 0.0, 0.0])[1:3], 6))
    [  2. 300.]
    """
    gains = validate_hgo_gains(h11, h12, h21, h22, eps1, eps2, L_eta)
    p0 = p0 or nominal_of(model)
    return observer_block(hgo_block_rhs_tuple, validate_hgo_gains, HGO_GAIN_NAMES, HGO_PREFIX,
                          HGO_STATES, gains, p0, hgo_initial_state(xhat0, p0), name, model)


def hgo_gains(kind: str = "tracking", eps: float | None = None) -> dict[str, float]:
    """The paper's HGO gains for ``kind`` (``"tracking"`` or ``"posture"``), ε1 = ε2 = ``eps``."""
    gains = dict(HGO_POSTURE if kind == "posture" else HGO_TRACKING)
    if eps is not None:
        gains.update(eps1=eps, eps2=eps)
    return gains


# ------------------------------------------------------- discrete-time forms
#
# The kernel vector of the discrete forms: the continuous block's (7 gains, then
# the nominal model), the same with the injection gains zeroed (the prediction,
# for a sample without a fresh measurement), Ts, then for "zoh" per set,
# correcting then predicting, the η map (φ, γζ, γq) and each channel's Φ then Γ
# (row-major): 3 + 2 × 8 coefficients a set (discrete.zoh_coefficients, zoh_form).

_NP = len(HGO_GAIN_NAMES) + 5
_ZOH_SET = zoh_set(2)
#: The injection gains (h11 … h22, L_eta), zeroed in the predicting params.
_PREDICT = zeroing([0, 1, 2, 3, 6])


@kernel
def zoh_chain2(c, o, x1, x2, y, f):
    """Φ (x1, x2) + Γ (y, f): one HGO channel, Φ then Γ row-major at ``c[o:o + 8]``."""
    return (c[o] * x1 + c[o + 1] * x2 + c[o + 4] * y + c[o + 5] * f,
            c[o + 2] * x1 + c[o + 3] * x2 + c[o + 6] * y + c[o + 7] * f)


@kernel
def hgo_zoh_update(t, x, u, p):
    """Block kernel of the "zoh" HGO: the exact channel maps of the kernel vector.

    The observer's linear part, the output injection and each channel's
    integrator chain stepped exactly (zero-order hold), with the nominal
    model's nonlinear terms (ξ̇i,2's ᾱ + Γ̄0 + β̄0 τ and η̇'s ξ1,2 ξ2,1) held
    over the sample: an exponential Euler step. The error poles map to
    e^{λ Ts}, inside the unit circle at every Ts.
    """
    zeta, y2, q, f1, f2 = held_terms(x, u, p[7:_NP])
    o = 2 * _NP + 1 if u[5] > 0.5 else 2 * _NP + 1 + _ZOH_SET
    a1, b1 = zoh_chain2(p, o + 3, x[1], x[2], u[2], f1)
    a2, b2 = zoh_chain2(p, o + 11, x[3], x[4], y2, f2)
    return p[o] * x[0] + p[o + 1] * zeta + p[o + 2] * q, a1, b1, a2, b2


hgo_zoh_form = zoh_form(hgo_zoh_update, 2, _PREDICT, name="hgo_zoh_form",
                        doc='The "zoh" form (:func:`hgo_zoh_update`) of an '
                            ':func:`hgo_estimator` block (:func:`~nhcontrol.blocks.'
                            'estimators.discrete.zoh_form`, degree 2).')


hgo_euler_update = explicit_update(hgo_block_rhs_tuple, len(HGO_STATES), _NP, 5, "euler",
                                   module=__name__, name="hgo_euler_update")
hgo_rk4_update = explicit_update(hgo_block_rhs_tuple, len(HGO_STATES), _NP, 5, "rk4",
                                 module=__name__, name="hgo_rk4_update")

#: The HGO's discrete-time forms, the recommended first (``docs/estimators.md``).
HGO_FORMS = {"zoh": hgo_zoh_form, "rk4": explicit_form("rk4", _PREDICT),
             "euler": explicit_form("euler", _PREDICT)}


def hgo_discrete(Ts: float, method: str = "zoh", **settings) -> ct.NonlinearIOSystem:
    """The discrete form ``method`` (:data:`HGO_FORMS`) of ``hgo_estimator(**settings)``."""
    return discretize(hgo_estimator(**settings), Ts, method, forms=HGO_FORMS, label="hgo")


#: The HGO is its own linear equivalent (its injection is linear).
HGO_LINEAR = LinearForm(equivalent=dict, exact=True)

#: The trade-off's view: ε is ε1 = ε2; the velocity bias ε (h21/h22) d.
HGO_TRADEOFF = TradeoffForm(
    settings=lambda eps: {"eps": eps},
    gains=lambda g, eps: {**g, "eps1": eps, "eps2": eps},
    chains=lambda g: [(g["h11"], g["h12"]), (g["h21"], g["h22"])],
    bias=lambda g, eps, d, frequency: eps * g["h21"] / g["h22"] * d,
    label="HGO")


ESTIMATORS.register(EstimatorEntry(
    "hgo", build=lambda spec: hgo_estimator(**spec.estimator_gains, p0=spec.nominal,
                                            xhat0=spec.xhat0, model=spec.model),
    gains=hgo_gains, validate=lambda g: validate_hgo_gains(**g), uses_eps=True,
    forms=HGO_FORMS, linear=HGO_LINEAR, tradeoff=HGO_TRADEOFF,
    help="the paper's high-gain observer (Eq. 72)"))
