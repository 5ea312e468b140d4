"""The extended high-gain observer (Freidovich and Khalil): the HGO plus σ̂ per channel."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import control as ct
import numpy as np

from ...kernel import kernel
from ...registry import ESTIMATORS, EstimatorEntry, LinearForm, TradeoffForm
from ...systems.model import nominal_of
from ...systems.wmr import WMRParameters, nf_derivative
from .common import (
    XHAT0_TRACKING,
    held_terms,
    measured_errors,
    observer_block,
    validate_observer_gains,
)
from .discrete import discretize, explicit_form, explicit_update, zeroing, zoh_form, zoh_set
from .hgo import (
    HGO_POSTURE,
    HGO_STATES,
    HGO_TRACKING,
    hgo_estimator,
    hgo_gains,
    hgo_initial_state,
)

__all__ = ["EHGO_STATES", "EHGO_GAIN_NAMES", "EHGO_PREFIX", "EHGO_TRACKING", "EHGO_POSTURE",
           "ehgo_rhs", "extended_gains", "extend_hgo_gains", "validate_ehgo_gains",
           "ehgo_estimator", "is_extended", "observer_estimator", "ehgo_block_rhs",
           "ehgo_block_rhs_tuple", "ehgo_derivative", "EHGO_FORMS", "ehgo_discrete",
           "ehgo_zoh_form", "ehgo_zoh_update", "EHGO_LINEAR", "EHGO_TRADEOFF"]

EHGO_STATES = HGO_STATES + ("sigma1_hat", "sigma2_hat")
EHGO_GAIN_NAMES = ("a11", "a12", "a13", "a21", "a22", "a23", "eps1", "eps2", "L_eta")
EHGO_PREFIX = "ehgo_"


@kernel
def ehgo_rhs(zh, meas, tau, gains, p0):
    """Extended high-gain observer: the HGO plus σ̂i, the unmodelled part of ξ̇i,2.

    Parameters
    ----------
    zh : array (7,)
        ``[eta_hat, xi11_hat, xi12_hat, xi21_hat, xi22_hat, sigma1_hat,
        sigma2_hat]``: the normal-form estimate, then the estimates of
        σ = ξ̇·,2 − (ᾱ + Γ̄0 + β̄0 τ), all that the nominal model does not
        know (−β̄ τd and the parameter error).
    meas, tau, p0
        As in :func:`hgo_rhs`.
    gains : array (9,)
        ``[a11, a12, a13, a21, a22, a23, eps1, eps2, L_eta]``.

    Returns
    -------
    array (7,)
        ξ̂̇i,1 = ξ̂i,2 + (ai,1/εi) ei, ξ̂̇i,2 = [nominal model]i + σ̂i +
        (ai,2/εi²) ei, σ̂̇i = (ai,3/εi³) ei with ei = yi − ξ̂i,1, and η̂̇ as
        in Eq. 72. The error of channel i has the characteristic polynomial
        s³ + ai,1 s²/εi + ai,2 s/εi² + ai,3/εi³; what is left unknown is only
        σ̇i, so the velocity error is ε² (ai,1/ai,3) |σ̇i| instead of the
        HGO's ε (hi,1/hi,2) |σi|.
    """
    return np.array(ehgo_derivative(zh, meas, tau[0], tau[1], gains, p0))


@kernel
def ehgo_derivative(zh, meas, tau_r, tau_l, gains, p0):
    """Core of :func:`ehgo_rhs`, as a 7-tuple."""
    a11, a12, a13, a21, a22, a23 = gains[0], gains[1], gains[2], gains[3], gains[4], gains[5]
    eps1, eps2, l_eta = gains[6], gains[7], gains[8]
    e0, e1, e2 = measured_errors(zh, meas)
    m = nf_derivative(zh, tau_r, tau_l, p0)
    return (m[0] + l_eta * e0, m[1] + a11 / eps1 * e1, m[2] + (zh[5] + a12 / (eps1 * eps1) * e1),
            m[3] + a21 / eps2 * e2, m[4] + (zh[6] + a22 / (eps2 * eps2) * e2),
            a13 / (eps1 * eps1 * eps1) * e1, a23 / (eps2 * eps2 * eps2) * e2)


@kernel
def ehgo_block_rhs_tuple(t, x, u, p):
    """Block kernel: u = [x_meas, y_meas, theta_meas, τr, τl], p = [gains (9), nominal (5)]."""
    return ehgo_derivative(x, u, u[3], u[4], p[:9], p[9:])


@kernel
def ehgo_block_rhs(t, x, u, p):
    """:func:`ehgo_block_rhs_tuple` as an array (the block itself calls the tuple form)."""
    return np.array(ehgo_block_rhs_tuple(t, x, u, p))


def extended_gains(h1: float, h2: float, rho: float | None = None) -> tuple[float, float, float]:
    """Coefficients of (s² + h1 s + h2)(s + ρ): a pair's roots plus one real root.

    The default ρ = √h2 (the pair's natural frequency) keeps the pair's
    bandwidth, so an extended observer built from the paper's gains differs
    from the paper's HGO by its extra state only, not by a retuning.
    """
    rho = math.sqrt(h2) if rho is None else rho
    return (h1 + rho, h2 + h1 * rho, h2 * rho)



def validate_ehgo_gains(a11, a12, a13, a21, a22, a23, eps1, eps2, L_eta) -> np.ndarray:
    """Check the extended observer's gains and return the kernel vector.

    Raises
    ------
    ValueError
        If a gain is not finite; if s³ + ai,1 s² + ai,2 s + ai,3 is not
        Hurwitz (Routh: ai,1 > 0, ai,3 > 0 and ai,1 ai,2 > ai,3); if εi ≤ 0
        or Lη ≤ 0.
    """
    return validate_observer_gains("EHGO", EHGO_GAIN_NAMES,
                              (a11, a12, a13, a21, a22, a23, eps1, eps2, L_eta), 3)



def extend_hgo_gains(hgo: Mapping[str, float]) -> dict[str, float]:
    """Extended-observer gains ``a11 … L_eta`` from HGO gains ``h11 … L_eta``.

    Each channel's pair becomes a cubic by :func:`extended_gains`; ε1, ε2
    and Lη are kept.
    """
    out = {}
    for i in (1, 2):
        out |= dict(zip((f"a{i}1", f"a{i}2", f"a{i}3"),
                        extended_gains(hgo[f"h{i}1"], hgo[f"h{i}2"])))
    return out | {k: hgo[k] for k in ("eps1", "eps2", "L_eta")}


def is_extended(gains: Mapping[str, float]) -> bool:
    """Whether ``gains`` are the extended HGO's (``a11 … L_eta``) rather than the HGO's."""
    return set(gains) == set(EHGO_GAIN_NAMES)


def observer_estimator(gains: Mapping[str, float], **kwargs) -> ct.NonlinearIOSystem:
    """The HGO or the extended HGO, chosen by the names of ``gains``; ``kwargs`` as theirs.

    Parameters
    ----------
    gains : mapping of str to float
        The observer's gains by name: those of :func:`hgo_estimator`
        (``h11, h12, h21, h22, eps1, eps2, L_eta``) or of
        :func:`ehgo_estimator` (``a11 … a23, eps1, eps2, L_eta``). Names
        ``a13`` and ``a23`` select the extended HGO.
    **kwargs
        Further arguments of the chosen factory (``p0``, ``xhat0``,
        ``name``, ``model``).

    Returns
    -------
    control.NonlinearIOSystem
        The block of :func:`hgo_estimator` or :func:`ehgo_estimator`.

    Raises
    ------
    TypeError
        If ``gains`` has a name the chosen factory does not take.
    ValueError
        As the chosen factory, for a bad gain.

    Examples
    --------
    >>> from nhcontrol.blocks import observer_estimator
    >>> from nhcontrol.blocks.estimators import EHGO_TRACKING, HGO_TRACKING
    >>> observer_estimator(HGO_TRACKING).nstates
    5
    >>> ehgo = observer_estimator(EHGO_TRACKING, name="ehgo")
    >>> ehgo.name, ehgo.state_labels[-2:]
    ('ehgo', ['sigma1_hat', 'sigma2_hat'])
    """
    return (ehgo_estimator if is_extended(gains) else hgo_estimator)(**gains, **kwargs)


#: Extended-observer gains from the paper's HGO gains (:func:`extended_gains`).
EHGO_TRACKING = extend_hgo_gains(HGO_TRACKING)
EHGO_POSTURE = extend_hgo_gains(HGO_POSTURE)


def ehgo_estimator(a11: float = EHGO_TRACKING["a11"], a12: float = EHGO_TRACKING["a12"],
                   a13: float = EHGO_TRACKING["a13"], a21: float = EHGO_TRACKING["a21"],
                   a22: float = EHGO_TRACKING["a22"], a23: float = EHGO_TRACKING["a23"],
                   eps1: float = 0.01, eps2: float = 0.01, L_eta: float = 5.0, *,
                   p0: WMRParameters | None = None,
                   xhat0: Sequence[float] = XHAT0_TRACKING,
                   name: str = "estimator", model=None) -> ct.NonlinearIOSystem:
    """Extended high-gain observer (Khalil): the HGO plus a disturbance estimate per channel.

    The HGO's model misses σ = −β̄ τd + (parameter error) in ξ̇2, and its
    velocity estimates carry ε (hi,1/hi,2) σ (see
    :func:`nhcontrol.analysis.velocity_error_bound`). This observer estimates σ as a third
    state of each chain, so only σ̇ is unknown to it and the velocity error
    drops to ε² (ai,1/ai,3) |σ̇|: at the paper's ε, 3 rad/s disturbance
    and gains from :func:`extended_gains`, 37× (posture) to 71× (tracking)
    smaller. Same inputs
    and outputs as :func:`hgo_estimator`: it swaps in for the HGO.

    Parameters
    ----------
    a11, a12, a13, a21, a22, a23 : float
        Channel polynomials s³ + ai,1 s² + ai,2 s + ai,3, Hurwitz. Defaults
        :data:`EHGO_TRACKING`, the paper's tracking pairs times (s + √hi,2);
        ``ehgo_estimator(**EHGO_POSTURE)`` for posture.
    eps1, eps2 : float
        High-gain parameters εi > 0 (channel i's error poles are the roots
        of its polynomial divided by εi).
    L_eta : float
        Internal-observer gain Lη > 0.
    p0 : WMRParameters, optional
        Nominal model, as in :func:`hgo_estimator`.
    xhat0 : sequence of float
        Initial pose guess, as in :func:`hgo_estimator`; σ̂ starts at 0.
    name : str
        Block name.
    model : WMRModel or DerivedModel, optional
        The system the kernels run on (``SystemEntry.model()``; default the
        WMR), ``p0`` its parameters: see :doc:`/generic`.

    Returns
    -------
    control.NonlinearIOSystem
        Continuous time; inputs ``x_meas, y_meas, theta_meas, tau_r, tau_l``;
        states ``eta_hat … xi22_hat, sigma1_hat, sigma2_hat``; outputs
        ``x_hat, y_hat, theta_hat, v_hat, omega_hat``; params
        ``ehgo_a11 … ehgo_L_eta`` and the nominal model ``ehgo_r … ehgo_I``.

    Raises
    ------
    ValueError
        Non-Hurwitz polynomial, εi ≤ 0, Lη ≤ 0, non-finite gains or a
        non-finite initial estimate.

    Notes
    -----
    The estimates peak harder than the HGO's (σ̂ by ≈ 1/ε² times the
    initial error): keep the controller's torque bound on where the HGO
    needs it. The σ̂ states are not fed to the controller; the BSMC rejects
    the disturbance itself once its velocity estimates are right.

    Examples
    --------
    >>> import numpy as np
    >>> from nhcontrol.blocks import ehgo_estimator
    >>> ehgo = ehgo_estimator(xhat0=(1.0, 0.0, 0.0))  # at rest at x = 1 m
    >>> ehgo.state_labels
    ['eta_hat', 'xi11_hat', 'xi12_hat', 'xi21_hat', 'xi22_hat', 'sigma1_hat', 'sigma2_hat']
    >>> ehgo.output_labels
    ['x_hat', 'y_hat', 'theta_hat', 'v_hat', 'omega_hat']
    >>> print(ehgo.initial_state)
    [0. 0. 0. 1. 0. 0. 0.]

    A heading error e = 0.01 rad enters channel 1's chain with the gains
    a11/ε1, a12/ε1² and a13/ε1³:

    >>> dz = ehgo.dynamics(0.0, ehgo.initial_state, [1.0, 0.0, 0.01, 0.0, 0.0])
    >>> [round(float(v), 1) for v in dz[[1, 2, 5]]]  # xi11_hat, xi12_hat, sigma1_hat
    [3.7, 646.4, 51961.5]
    """
    gains = validate_ehgo_gains(a11, a12, a13, a21, a22, a23, eps1, eps2, L_eta)
    p0 = p0 or nominal_of(model)
    z0 = np.concatenate([hgo_initial_state(xhat0, p0), np.zeros(2)])
    return observer_block(ehgo_block_rhs_tuple, validate_ehgo_gains, EHGO_GAIN_NAMES, EHGO_PREFIX,
                           EHGO_STATES, gains, p0, z0, name, model)


# ------------------------------------------------------- discrete-time forms
#
# The kernel vector as the HGO's (hgo.py): the continuous block's (9 gains, the
# nominal model), the predicting copy, Ts, then for "zoh" per set the η map and
# each channel's Φ (3 × 3) then Γ (3 × 2): 3 + 2 × 15 coefficients a set.

_NP = len(EHGO_GAIN_NAMES) + 5
_ZOH_SET = zoh_set(3)
#: The injection gains (a11 … a23, L_eta), zeroed in the predicting params.
_PREDICT = zeroing([0, 1, 2, 3, 4, 5, 8])


@kernel
def zoh_chain3(c, o, x1, x2, x3, y, f):
    """Φ (x1, x2, x3) + Γ (y, f): one extended-HGO channel, at ``c[o:o + 15]``."""
    return (c[o] * x1 + c[o + 1] * x2 + c[o + 2] * x3 + c[o + 9] * y + c[o + 10] * f,
            c[o + 3] * x1 + c[o + 4] * x2 + c[o + 5] * x3 + c[o + 11] * y + c[o + 12] * f,
            c[o + 6] * x1 + c[o + 7] * x2 + c[o + 8] * x3 + c[o + 13] * y + c[o + 14] * f)


@kernel
def ehgo_zoh_update(t, x, u, p):
    """Block kernel of the "zoh" extended HGO (σ̂i the third state of channel i): the
    HGO's exponential Euler step (:func:`~nhcontrol.blocks.estimators.hgo.hgo_zoh_update`)."""
    zeta, y2, q, f1, f2 = held_terms(x, u, p[9:_NP])
    o = 2 * _NP + 1 if u[5] > 0.5 else 2 * _NP + 1 + _ZOH_SET
    a1, b1, c1 = zoh_chain3(p, o + 3, x[1], x[2], x[5], u[2], f1)
    a2, b2, c2 = zoh_chain3(p, o + 18, x[3], x[4], x[6], y2, f2)
    return p[o] * x[0] + p[o + 1] * zeta + p[o + 2] * q, a1, b1, a2, b2, c1, c2


ehgo_zoh_form = zoh_form(ehgo_zoh_update, 3, _PREDICT, name="ehgo_zoh_form",
                         doc='The "zoh" form (:func:`ehgo_zoh_update`) of an '
                             ':func:`ehgo_estimator` block (:func:`~nhcontrol.blocks.'
                             'estimators.discrete.zoh_form`, degree 3).')


ehgo_euler_update = explicit_update(ehgo_block_rhs_tuple, len(EHGO_STATES), _NP, 5, "euler",
                                    module=__name__, name="ehgo_euler_update")
ehgo_rk4_update = explicit_update(ehgo_block_rhs_tuple, len(EHGO_STATES), _NP, 5, "rk4",
                                  module=__name__, name="ehgo_rk4_update")

#: The extended HGO's discrete-time forms, the recommended first.
EHGO_FORMS = {"zoh": ehgo_zoh_form, "rk4": explicit_form("rk4", _PREDICT),
              "euler": explicit_form("euler", _PREDICT)}


def ehgo_discrete(Ts: float, method: str = "zoh", **settings) -> ct.NonlinearIOSystem:
    """The discrete form ``method`` (:data:`EHGO_FORMS`) of ``ehgo_estimator(**settings)``."""
    return discretize(ehgo_estimator(**settings), Ts, method, forms=EHGO_FORMS, label="ehgo")


#: The extended HGO is its own linear equivalent (cubic channel polynomials).
EHGO_LINEAR = LinearForm(equivalent=dict, exact=True)

#: The trade-off's view: ε is ε1 = ε2; the velocity bias ε² (a21/a23) ω_d d.
EHGO_TRADEOFF = TradeoffForm(
    settings=lambda eps: {"eps": eps},
    gains=lambda g, eps: {**g, "eps1": eps, "eps2": eps},
    chains=lambda g: [(g["a11"], g["a12"], g["a13"]), (g["a21"], g["a22"], g["a23"])],
    bias=lambda g, eps, d, frequency: eps**2 * g["a21"] / g["a23"] * frequency * d,
    label="extended HGO")


ESTIMATORS.register(EstimatorEntry(
    "ehgo", build=lambda spec: ehgo_estimator(**spec.estimator_gains, p0=spec.nominal,
                                              xhat0=spec.xhat0, model=spec.model),
    gains=lambda kind, eps: extend_hgo_gains(hgo_gains(kind, eps)),
    validate=lambda g: validate_ehgo_gains(**g), uses_eps=True,
    forms=EHGO_FORMS, linear=EHGO_LINEAR, tradeoff=EHGO_TRADEOFF,
    help="extended high-gain observer: the HGO plus a disturbance estimate per channel"))
