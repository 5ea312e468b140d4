"""The paper's full-order high-gain observer (Eq. 72).

The nominal normal-form model of :mod:`nhcontrol.systems.wmr` plus output
injection; its velocity estimates carry the bias ε (hi,1/hi,2) σ under an
unknown input σ (see :func:`nhcontrol.analysis.velocity_error_bound`).
"""

from __future__ import annotations

from typing import Sequence

import control as ct
import numpy as np

from ...kernel import kernel
from ...registry import ESTIMATORS, EstimatorEntry
from ...systems.wmr import WMRParameters, nf_derivative, normal_form
from .common import (XHAT0_TRACKING, measured_errors, observer_block, pose_guess,
                     validate_observer_gains)

__all__ = ["HGO_STATES", "HGO_GAIN_NAMES", "HGO_PREFIX", "HGO_TRACKING", "HGO_POSTURE", "hgo_rhs",
           "hgo_injection", "validate_hgo_gains", "hgo_initial_state", "hgo_estimator",
           "hgo_block_rhs", "hgo_block_rhs_tuple", "hgo_gains", "hgo_derivative",
           "injection_terms"]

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
    return validate_observer_gains("HGO", HGO_GAIN_NAMES, (h11, h12, h21, h22, eps1, eps2, L_eta), 2)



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
    p0 : WMRParameters, optional
        Nominal parameters (only r, L matter, and cancel for the result).

    Returns
    -------
    ndarray (5,)
        ``[eta_hat, xi11_hat, xi12_hat, xi21_hat, xi22_hat]``.
    """
    p = (p0 or WMRParameters()).array
    x, y, th, v, w = pose_guess(xhat0)
    wr, wl = (v + p[2] * w) / p[0], (v - p[2] * w) / p[0]
    return normal_form(np.array([x, y, th, wr, wl]), p)



def hgo_estimator(h11: float = 2.0, h12: float = 3.0, h21: float = 6.0, h22: float = 11.0,
                  eps1: float = 0.01, eps2: float = 0.01, L_eta: float = 5.0, *,
                  p0: WMRParameters | None = None,
                  xhat0: Sequence[float] = XHAT0_TRACKING,
                  name: str = "estimator") -> ct.NonlinearIOSystem:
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
    """
    gains = validate_hgo_gains(h11, h12, h21, h22, eps1, eps2, L_eta)
    p0 = p0 or WMRParameters()
    return observer_block(hgo_block_rhs_tuple, validate_hgo_gains, HGO_GAIN_NAMES, HGO_PREFIX,
                          HGO_STATES, gains, p0, hgo_initial_state(xhat0, p0), name)


def hgo_gains(kind: str = "tracking", eps: float | None = None) -> dict[str, float]:
    """The paper's HGO gains for ``kind`` (``"tracking"`` or ``"posture"``), ε1 = ε2 = ``eps``."""
    gains = dict(HGO_POSTURE if kind == "posture" else HGO_TRACKING)
    if eps is not None:
        gains.update(eps1=eps, eps2=eps)
    return gains


ESTIMATORS.register(EstimatorEntry(
    "hgo", build=lambda spec: hgo_estimator(**spec.estimator_gains, p0=spec.nominal,
                                            xhat0=spec.xhat0),
    gains=hgo_gains, validate=lambda g: validate_hgo_gains(**g), uses_eps=True,
    help="the paper's high-gain observer (Eq. 72)"))
