"""Estimators: state pass-through, the paper's full-order HGO, an extended HGO, a filterpy EKF.

Every estimator block outputs the same five signals,
``x_hat, y_hat, theta_hat, v_hat, omega_hat`` (:data:`ESTIMATE_SIGNALS`), so
swapping estimators changes one block of the diagram and nothing else.

* :func:`state_estimator` - static pass-through of the plant state (state
  feedback); inputs are the plant states.
* :func:`hgo_estimator` - the full-order high-gain observer of Eq. 72,
  continuous time; inputs ``x_meas, y_meas, theta_meas, tau_r, tau_l``.
* :func:`ehgo_estimator` - an extended high-gain observer (Khalil): the HGO
  plus one state per channel, σ̂i, for what the nominal model misses in
  ξ̇i,2 (the disturbance and the parameter error), same inputs.
* :func:`ekf_estimator` - a discrete-time extended Kalman filter (filterpy)
  at sample time ``Ts``, same inputs; it can only run in a sampled-data loop
  (see :mod:`nhcontrol.sampled`).

The model equations come from :mod:`nhcontrol.systems.wmr`; the kernels here
(:func:`hgo_rhs`, :func:`ehgo_rhs`, :func:`estimate_output`, :func:`plant_step`,
:func:`plant_step_jacobian`, :func:`ekf_process_noise`, :func:`wrap_angle`;
numba, :data:`nhcontrol.kernel.kernel`) only add the observer terms, so the
compiled fast path can call them too.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import control as ct
import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from ..kernel import kernel, wrap_angle
from ..systems.wmr import (
    WMRParameters,
    nf_rhs,
    normal_form,
    normal_form_inverse,
    params_array,
    plant_rhs,
    wheel_to_body,
)
from .plant import PLANT_STATES
from .signals import ESTIMATE_SIGNALS, MEAS_SIGNALS

__all__ = [
    "ESTIMATE_SIGNALS",
    "MEAS_SIGNALS",
    "ESTIMATOR_INPUTS",
    "HGO_STATES",
    "HGO_GAIN_NAMES",
    "HGO_PREFIX",
    "HGO_TRACKING",
    "HGO_POSTURE",
    "XHAT0_TRACKING",
    "XHAT0_POSTURE",
    "EKF_PREFIX",
    "EHGO_STATES",
    "EHGO_GAIN_NAMES",
    "EHGO_PREFIX",
    "EHGO_TRACKING",
    "EHGO_POSTURE",
    "hgo_rhs",
    "hgo_injection",
    "ehgo_rhs",
    "output_errors",
    "extended_gains",
    "extend_hgo_gains",
    "validate_ehgo_gains",
    "ehgo_estimator",
    "is_extended",
    "observer_estimator",
    "estimate_output",
    "plant_step",
    "plant_step_jacobian",
    "ekf_process_noise",
    "validate_hgo_gains",
    "hgo_initial_state",
    "state_estimator",
    "hgo_estimator",
    "ekf_estimator",
    "ekf_initial_state",
    "wrap_angle",
]

ESTIMATOR_INPUTS = MEAS_SIGNALS + ("tau_r", "tau_l")
HGO_STATES = ("eta_hat", "xi11_hat", "xi12_hat", "xi21_hat", "xi22_hat")
HGO_GAIN_NAMES = ("h11", "h12", "h21", "h22", "eps1", "eps2", "L_eta")
HGO_PREFIX = "hgo_"
EHGO_STATES = HGO_STATES + ("sigma1_hat", "sigma2_hat")
EHGO_GAIN_NAMES = ("a11", "a12", "a13", "a21", "a22", "a23", "eps1", "eps2", "L_eta")
EHGO_PREFIX = "ehgo_"
EKF_PREFIX = "ekf_"
STATE_PREFIX = "est_"

#: The paper's observer gains (Section 8), tracking and posture scenarios.
HGO_TRACKING = dict(h11=2.0, h12=3.0, h21=6.0, h22=11.0, eps1=0.01, eps2=0.01, L_eta=5.0)
HGO_POSTURE = dict(h11=6.0, h12=13.0, h21=2.0, h22=6.0, eps1=0.01, eps2=0.01, L_eta=12.0)
#: The paper's initial pose guesses (x̂, ŷ, θ̂) [m, m, rad].
XHAT0_TRACKING = (0.0, 0.0, math.radians(57.0))
XHAT0_POSTURE = (0.0, 0.0, math.radians(45.0))


# --------------------------------------------------------------------------
# kernels
# --------------------------------------------------------------------------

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
    return nf_rhs(zh, tau, np.zeros(2), p0) + hgo_injection(zh, meas, gains)


@kernel
def output_errors(zh, meas):
    """Measured minus estimated ``[ζ − η̂, y1 − ξ̂1,1, y2 − ξ̂2,1]``.

    ζ = η, y1 = θ and y2 = ξ2,1 are functions of the pose only: the
    normal-form map at zero wheel speeds gives them without re-typing the
    formulas (the parameters only scale the wheel speeds, so any positive
    vector serves).
    """
    pose = np.zeros(5)
    pose[0], pose[1], pose[2] = meas[0], meas[1], meas[2]
    zm = normal_form(pose, np.ones(5))
    out = np.empty(3)
    out[0], out[1], out[2] = zm[0] - zh[0], zm[1] - zh[1], zm[3] - zh[3]
    return out


@kernel
def hgo_injection(zh, meas, gains):
    """The output-injection terms of Eq. 72 alone (they read the measured pose only).

    ``Lη (ζ − η̂)`` and ``(hi,1/εi, hi,2/εi²)(yi − ξ̂i,1)``; the HGO of any
    system with the WMR's outputs is its nominal model plus these terms.
    """
    h11, h12, h21, h22 = gains[0], gains[1], gains[2], gains[3]
    eps1, eps2, l_eta = gains[4], gains[5], gains[6]
    e = output_errors(zh, meas)
    e1, e2 = e[1], e[2]
    out = np.empty(5)
    out[0] = l_eta * e[0]
    out[1] = h11 / eps1 * e1
    out[2] = h12 / (eps1 * eps1) * e1
    out[3] = h21 / eps2 * e2
    out[4] = h22 / (eps2 * eps2) * e2
    return out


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
    a11, a12, a13, a21, a22, a23 = gains[0], gains[1], gains[2], gains[3], gains[4], gains[5]
    eps1, eps2, l_eta = gains[6], gains[7], gains[8]
    e = output_errors(zh, meas)
    out = np.empty(7)
    out[:5] = nf_rhs(zh[:5], tau, np.zeros(2), p0)
    out[0] += l_eta * e[0]
    out[1] += a11 / eps1 * e[1]
    out[2] += zh[5] + a12 / (eps1 * eps1) * e[1]
    out[3] += a21 / eps2 * e[2]
    out[4] += zh[6] + a22 / (eps2 * eps2) * e[2]
    out[5] = a13 / (eps1 * eps1 * eps1) * e[1]
    out[6] = a23 / (eps2 * eps2 * eps2) * e[2]
    return out


@kernel
def estimate_output(zh, p0):
    """Normal-form estimate to ``[x_hat, y_hat, theta_hat, v_hat, omega_hat]``.

    The pose comes from T⁻¹ (:func:`normal_form_inverse`); ω̂ = ξ̂1,2 and
    v̂ = ξ̂2,2 + ω̂ η̂ (the inverse of ξ2,2 = v − ω η).
    """
    xs = normal_form_inverse(zh, p0)
    out = np.empty(5)
    out[0], out[1], out[2] = xs[0], xs[1], xs[2]
    out[3] = zh[4] + zh[2] * zh[0]
    out[4] = zh[2]
    return out


@kernel
def plant_step(x, tau, p, dt):
    """One RK4 step of the disturbance-free plant, torque held over ``dt``.

    The EKF's prediction model: :func:`plant_rhs` with τd = 0 (the filter
    does not know the disturbance; its process noise covers it).
    """
    taud = np.zeros(2)
    k1 = plant_rhs(x, tau, taud, p)
    k2 = plant_rhs(x + 0.5 * dt * k1, tau, taud, p)
    k3 = plant_rhs(x + 0.5 * dt * k2, tau, taud, p)
    k4 = plant_rhs(x + dt * k3, tau, taud, p)
    return x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@kernel
def plant_step_jacobian(x, tau, p, dt):
    """F = ∂ plant_step / ∂x by central differences of the same RK4 step.

    Steps hj = 1e-6 (1 + |xj|): truncation O(h²) and round-off O(1e-16/h)
    both stay near 1e-10 relative, far below any filter tolerance.
    """
    n = x.shape[0]
    jac = np.empty((n, n))
    for j in range(n):
        h = 1e-6 * (1.0 + abs(x[j]))
        xp = x.copy()
        xm = x.copy()
        xp[j] += h
        xm[j] -= h
        jac[:, j] = (plant_step(xp, tau, p, dt) - plant_step(xm, tau, p, dt)) / (2.0 * h)
    return jac


@kernel
def ekf_process_noise(F, accel_std, p, dt):
    """Discrete white-noise-acceleration covariance Q = G diag(σa²) Gᵀ.

    The unknown body accelerations a = (v̇, ω̇) (std ``accel_std`` =
    [σv̇ m/s², σω̇ rad/s²]) are held over a step. They change the wheel
    speeds by W a dt, W = (1/r) [[1, L], [1, −L]], and the pose by
    (∂q/∂ϖ) W a dt²/2; over one step ∂q/∂ϖ is F[:3, 3:] (≈ C(q) dt), so
    G = [F[:3, 3:] dt/2; dt I] W (Bar-Shalom's piecewise-constant model).
    Working in (v̇, ω̇) rather than per wheel keeps the two channels apart:
    the paper's disturbance is common-mode (all v̇, no ω̇).
    """
    r, L = p[0], p[2]
    W = np.array([[1.0 / r, L / r], [1.0 / r, -L / r]])
    G = np.zeros((5, 2))
    G[:3, :] = F[:3, 3:] * (0.5 * dt)
    G[3, 0] = dt
    G[4, 1] = dt
    G = G @ W
    S = np.diag(accel_std * accel_std)
    return G @ S @ G.T


# --------------------------------------------------------------------------
# validation and initial states
# --------------------------------------------------------------------------

def _finite(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a finite number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return v


#: Hurwitz test of a monic polynomial by its lower coefficients (Routh), and what it needs.
_HURWITZ = {
    2: (lambda a: a[0] > 0 and a[1] > 0, "{0} > 0 and {1} > 0"),
    3: (lambda a: a[0] > 0 and a[2] > 0 and a[0] * a[1] > a[2], "{0} > 0, {2} > 0 and {0} {1} > {2}"),
}


def _polynomial(keys) -> str:
    n = len(keys)
    powers = [f" s^{n - 1 - j}" if n - 1 - j > 1 else " s" if n - 1 - j == 1 else ""
              for j in range(n)]
    return " + ".join([f"s^{n}"] + [k + p for k, p in zip(keys, powers)])


def _validate_observer(label: str, names, values, degree: int) -> np.ndarray:
    """Finite gains, a Hurwitz polynomial per channel, εi > 0, Lη > 0; the kernel vector."""
    g = {k: _finite(f"{label} gain {k}", v) for k, v in zip(names, values)}
    test, needs = _HURWITZ[degree]
    for i in (1, 2):
        keys = names[(i - 1) * degree:i * degree]
        if not test([g[k] for k in keys]):
            shown = ", ".join(f"{k}={g[k]!r}" for k in keys)
            raise ValueError(f"{label} gains {shown}: {_polynomial(keys)} is not Hurwitz "
                             f"(needs {needs.format(*keys)})")
        if not g[f"eps{i}"] > 0:
            raise ValueError(f"{label} gain eps{i} must be > 0, got {g[f'eps{i}']!r}")
    if not g["L_eta"] > 0:
        raise ValueError(f"{label} gain L_eta must be > 0, got {g['L_eta']!r}")
    return np.array([g[k] for k in names])


def validate_hgo_gains(h11, h12, h21, h22, eps1, eps2, L_eta) -> np.ndarray:
    """Check the observer gains and return the kernel vector.

    Raises
    ------
    ValueError
        If a gain is not finite; if s² + hi,1 s + hi,2 is not Hurwitz (a
        second-order polynomial is Hurwitz iff hi,1 > 0 and hi,2 > 0); if
        εi ≤ 0 or Lη ≤ 0.
    """
    return _validate_observer("HGO", HGO_GAIN_NAMES, (h11, h12, h21, h22, eps1, eps2, L_eta), 2)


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
    return _validate_observer("EHGO", EHGO_GAIN_NAMES,
                              (a11, a12, a13, a21, a22, a23, eps1, eps2, L_eta), 3)


def _pose_guess(xhat0: Sequence[float]) -> np.ndarray:
    """(x, y, θ[, v, ω]) guess as a checked 5-vector [x, y, θ, v, ω]."""
    guess = np.asarray(xhat0, dtype=float).ravel()
    if guess.size not in (3, 5):
        raise ValueError(f"initial estimate must be (x, y, theta[, v, omega]), got {xhat0!r}")
    if not np.all(np.isfinite(guess)):
        raise ValueError(f"initial estimate must be finite, got {xhat0!r}")
    return np.concatenate([guess, np.zeros(5 - guess.size)])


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
    x, y, th, v, w = _pose_guess(xhat0)
    wr, wl = (v + p[2] * w) / p[0], (v - p[2] * w) / p[0]
    return normal_form(np.array([x, y, th, wr, wl]), p)


# --------------------------------------------------------------------------
# blocks
# --------------------------------------------------------------------------

def state_estimator(params: WMRParameters | None = None,
                    name: str = "estimator") -> ct.NonlinearIOSystem:
    """Pass-through estimator for state feedback.

    Parameters
    ----------
    params : WMRParameters, optional
        Parameters used to convert the measured wheel speeds to (v, ω); only
        r and L are used, as params ``est_r, est_L``. Default nominal; pass
        the plant's true values for exact state feedback.
    name : str
        Block name.

    Returns
    -------
    control.NonlinearIOSystem
        Static; inputs the plant states ``x, y, theta, omega_r, omega_l``,
        outputs ``x_hat, y_hat, theta_hat, v_hat, omega_hat``.
    """
    params = params or WMRParameters()
    default = params.array

    def outfcn(t, x, u, prm):
        v, w = wheel_to_body(u[3], u[4], params_array(prm, STATE_PREFIX, default))
        return np.array([u[0], u[1], u[2], v, w])

    return ct.nlsys(None, outfcn, name=name, inputs=list(PLANT_STATES),
                    outputs=list(ESTIMATE_SIGNALS),
                    params={f"{STATE_PREFIX}r": params.r, f"{STATE_PREFIX}L": params.L})


def _gains(prm: Mapping[str, float], default: np.ndarray, prefix: str, names, validate):
    """Gain vector from a params dict; overrides are validated (cheap, per call)."""
    if not prm:
        return default
    g = np.array([prm.get(prefix + k, default[i]) for i, k in enumerate(names)])
    if np.array_equal(g, default):
        return default
    return validate(*g)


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
    return _observer_block(hgo_rhs, validate_hgo_gains, HGO_GAIN_NAMES, HGO_PREFIX, HGO_STATES,
                           gains, p0, hgo_initial_state(xhat0, p0), name)


def _observer_block(rhs, validate, gain_names, prefix, states, gains, p0, z0, name):
    """Block of an observer kernel ``rhs(zh, meas, tau, gains, p0)``.

    Inputs :data:`ESTIMATOR_INPUTS`; the output reads the normal-form
    estimate, the first five states; params ``<prefix><gain>`` (validated
    by ``validate`` when overridden) and the nominal model.
    """
    pdefault = p0.array

    def updfcn(t, zh, u, prm):
        return rhs(zh, u[:3], u[3:5], _gains(prm, gains, prefix, gain_names, validate),
                   params_array(prm, prefix, pdefault))

    def outfcn(t, zh, u, prm):
        return estimate_output(zh[:5], params_array(prm, prefix, pdefault))

    params = {prefix + k: float(v) for k, v in zip(gain_names, gains)}
    params |= p0.to_params(prefix)
    sys = ct.nlsys(updfcn, outfcn, name=name, inputs=list(ESTIMATOR_INPUTS),
                   states=list(states), outputs=list(ESTIMATE_SIGNALS), params=params)
    sys.initial_state = z0
    return sys


# ---- EKF -----------------------------------------------------------------

_H = np.hstack([np.eye(3), np.zeros((3, 2))])  # the pose is measured directly


def _pose_residual(z, hx):
    """Innovation z − h(x̂) with the heading wrapped to (−π, π].

    A sensor that reports θ wrapped (or a 2π jump) then still gives a small
    innovation, and θ̂ stays continuous.
    """
    y = z - hx
    y[2] = wrap_angle(y[2])
    return y


class _WMRFilter(ExtendedKalmanFilter):
    """filterpy EKF whose prediction is the nonlinear RK4 step of the plant."""

    def __init__(self, p, dt):
        super().__init__(dim_x=5, dim_z=3, dim_u=2)
        self._p, self._dt = p, dt

    def predict_x(self, u=0):
        # filterpy's default is the linear x ← F x + B u; the covariance
        # step P ← F P Fᵀ + Q (in predict) uses the F set by the caller.
        self.x = plant_step(self.x, u, self._p, self._dt)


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
    """The HGO or the extended HGO, chosen by the names of ``gains``; ``kwargs`` as theirs."""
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
                   name: str = "estimator") -> ct.NonlinearIOSystem:
    """Extended high-gain observer (Khalil): the HGO plus a disturbance estimate per channel.

    The HGO's model misses σ = −β̄ τd + (parameter error) in ξ̇2, and its
    velocity estimates carry ε (hi,1/hi,2) σ (see
    :mod:`nhcontrol.outputfeedback`). This observer estimates σ as a third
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
    p0, xhat0, name
        As in :func:`hgo_estimator`; σ̂ starts at 0.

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
    """
    gains = validate_ehgo_gains(a11, a12, a13, a21, a22, a23, eps1, eps2, L_eta)
    p0 = p0 or WMRParameters()
    z0 = np.concatenate([hgo_initial_state(xhat0, p0), np.zeros(2)])
    return _observer_block(ehgo_rhs, validate_ehgo_gains, EHGO_GAIN_NAMES, EHGO_PREFIX,
                           EHGO_STATES, gains, p0, z0, name)


def ekf_initial_state(xhat0: Sequence[float] = XHAT0_TRACKING,
                      p0: WMRParameters | None = None,
                      P0: Sequence[float] | np.ndarray = (1.0, 1.0, 0.5, 20.0, 20.0)
                      ) -> np.ndarray:
    """Initial EKF block state ``[x̂ (5), vec(P0) (25)]`` from a pose guess.

    Parameters
    ----------
    xhat0 : sequence
        ``(x, y, theta[, v, omega])`` guess, as for :func:`hgo_initial_state`.
    p0 : WMRParameters, optional
        Nominal r, L (to turn v, ω into wheel speeds).
    P0 : sequence of 5 or array (5, 5)
        Initial standard deviations ``(σx, σy, σθ, σϖr, σϖl)`` [m, m, rad,
        rad/s, rad/s], or a full covariance matrix. The default (1 m, 0.5
        rad, 20 rad/s ≈ 1 m/s) covers the paper's tracking guess (0.76 m,
        12° off); the pose is measured directly (H = [I 0] is linear), so an
        over-large P0 costs nothing: the first update snaps x̂ to the
        measurement.
    """
    p = (p0 or WMRParameters()).array
    x, y, th, v, w = _pose_guess(xhat0)
    P0 = np.asarray(P0, dtype=float)
    if P0.shape == (5,):
        P0 = np.diag(P0 ** 2)
    if P0.shape != (5, 5) or not np.all(np.isfinite(P0)):
        raise ValueError(f"P0 must be 5 standard deviations or a 5x5 matrix, got {P0!r}")
    if not np.allclose(P0, P0.T) or np.linalg.eigvalsh(P0).min() <= 0:
        raise ValueError("P0 must be symmetric positive definite")
    wr, wl = (v + p[2] * w) / p[0], (v - p[2] * w) / p[0]
    return np.concatenate([[x, y, th, wr, wl], P0.ravel()])


def ekf_estimator(Ts: float = 1e-3, *, p0: WMRParameters | None = None,
                  meas_std: float | Sequence[float] = (1e-3, 1e-3, 1e-3),
                  accel_std: Sequence[float] = (50.0, 5.0),
                  xhat0: Sequence[float] = XHAT0_TRACKING,
                  P0: Sequence[float] | np.ndarray = (1.0, 1.0, 0.5, 20.0, 20.0),
                  name: str = "estimator") -> ct.NonlinearIOSystem:
    """Extended Kalman filter (filterpy) as a discrete-time block.

    filterpy's filter keeps its own state; a python-control block must be a
    pure function of (t, x, u, params). So the block's states are the filter's
    x̂ and P, and every update rebuilds an ``ExtendedKalmanFilter`` from them,
    corrects with the measured pose, predicts one step, and returns the new
    (x̂, P).

    Parameters
    ----------
    Ts : float
        Sample time [s]; every block of the loop must share it.
    p0 : WMRParameters, optional
        Nominal model (params ``ekf_r … ekf_I``).
    meas_std : float or sequence of 3
        Pose-measurement noise std (σx, σy, σθ) [m, m, rad]: R = diag(σ²).
        Match the sensor block's ``noise_std``; keep it > 0 even for a
        noise-free sensor (it sets how hard the filter trusts the pose).
    accel_std : sequence of 2
        Std (σv̇ [m/s²], σω̇ [rad/s²]) of the body accelerations the model
        does not know (process noise, see :func:`ekf_process_noise`).
        Default (50, 5): the paper's disturbance τd = 5 sin 3t N·m on *both*
        wheels gives (τdr + τdl)/(r m) = 50 m/s² of forward acceleration and
        no angular acceleration (L (τdr − τdl)/(r I) = 0), and the filter's
        model has τd = 0; the 5 rad/s² covers ±20 % parameter errors on the
        commanded ω̇ (the circle's ω̇ demand is small).
    xhat0, P0 :
        Initial guess and spread (:func:`ekf_initial_state`), stored as
        ``sys.initial_state``.
    name : str
        Block name.

    Returns
    -------
    control.NonlinearIOSystem
        Discrete time (``dt = Ts``); inputs ``x_meas, y_meas, theta_meas,
        tau_r, tau_l``; states ``xhat_x, xhat_y, xhat_theta, xhat_omega_r,
        xhat_omega_l`` and ``P_i_j`` (row-major); outputs ``x_hat, y_hat,
        theta_hat, v_hat, omega_hat``.

    Notes
    -----
    Step k: update with z_k (H = [I₃ 0], heading innovation wrapped), then
    predict with τ_k over Ts (RK4 of :func:`plant_rhs`, τd = 0, Jacobian F by
    central differences of the same step). The state is therefore the
    one-step prediction x̂(k|k−1) and the output reads it: the block has no
    direct feedthrough (no algebraic loop through the controller), at the
    price of one sample (1 ms) of delay.

    Tuning: per axis the filter is a Kalman filter on a double integrator
    (pose ← speed ← unknown acceleration). With per-sample pose noise σ and
    white acceleration σa, its bandwidth is ωn ≈ √(σa / σ) (the continuous
    limit of q/r = σa² Ts / (σ² Ts), valid while ωn Ts ≪ 1), and it lags an
    unknown acceleration a by a/ωn² in pose and √2 a/ωn in speed. The
    defaults give ωn ≈ √(50 / 1e-3) ≈ 224 rad/s: the 3 rad/s disturbance is
    quasi-static for it, so under the full disturbance (a = 50 m/s²) expect
    v̂ errors up to ≈ √2·50/224 ≈ 0.32 m/s. A larger σa buys less lag for
    more noise in v̂. The HGO has the same structure, with ωn ∝ 1/ε.
    """
    Ts = _finite("EKF sample time Ts", Ts)
    if not Ts > 0:
        raise ValueError(f"EKF sample time Ts must be > 0, got {Ts!r}")
    R = np.diag(np.broadcast_to(np.asarray(meas_std, dtype=float), (3,)) ** 2)
    sa = np.asarray(accel_std, dtype=float).copy()
    if not (np.all(np.isfinite(R)) and np.all(np.diag(R) > 0)):
        raise ValueError(f"meas_std must be finite and > 0, got {meas_std!r}")
    if sa.shape != (2,) or not (np.all(np.isfinite(sa)) and np.all(sa >= 0)):
        raise ValueError(f"accel_std must be finite and >= 0, got {accel_std!r}")
    p0 = p0 or WMRParameters()
    pdefault = p0.array
    s0 = ekf_initial_state(xhat0, p0, P0)

    def updfcn(t, s, u, prm):
        p = params_array(prm, EKF_PREFIX, pdefault)
        tau = np.ascontiguousarray(u[3:5], dtype=float)
        kf = _WMRFilter(p, Ts)
        kf.x, kf.P, kf.R = s[:5].copy(), s[5:].reshape(5, 5).copy(), R
        kf.update(np.asarray(u[:3], dtype=float), HJacobian=lambda x: _H,
                  Hx=lambda x: _H @ x, residual=_pose_residual)
        kf.F = plant_step_jacobian(kf.x, tau, p, Ts)
        kf.Q = ekf_process_noise(kf.F, sa, p, Ts)
        kf.predict(u=tau)
        P = 0.5 * (kf.P + kf.P.T)  # keep P symmetric against round-off drift
        return np.concatenate([kf.x, P.ravel()])

    def outfcn(t, s, u, prm):
        v, w = wheel_to_body(s[3], s[4], params_array(prm, EKF_PREFIX, pdefault))
        return np.array([s[0], s[1], s[2], v, w])

    states = [f"xhat_{n}" for n in PLANT_STATES]
    states += [f"P_{i}_{j}" for i in range(5) for j in range(5)]
    sys = ct.nlsys(updfcn, outfcn, dt=Ts, name=name, inputs=list(ESTIMATOR_INPUTS),
                   states=states, outputs=list(ESTIMATE_SIGNALS),
                   params=p0.to_params(EKF_PREFIX))
    sys.initial_state = s0
    return sys
