"""A discrete-time extended Kalman filter (filterpy) on the WMR plant, for a sampled-data loop."""

from __future__ import annotations

from collections.abc import Sequence

import control as ct
import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from ...kernel import kernel, wrap_angle
from ...registry import ESTIMATORS, EstimatorEntry
from ...systems.wmr import WMRParameters, params_array, plant_rhs, wheel_to_body
from ..plant import PLANT_STATES
from .common import ESTIMATE_SIGNALS, ESTIMATOR_INPUTS, XHAT0_TRACKING, finite, pose_guess

__all__ = ["EKF_PREFIX", "plant_step", "plant_step_jacobian", "ekf_process_noise",
           "ekf_initial_state", "ekf_estimator"]

EKF_PREFIX = "ekf_"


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
    x, y, th, v, w = pose_guess(xhat0)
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
    xhat0 : sequence
        Initial pose guess ``(x, y, theta[, v, omega])``.
    P0 : sequence of 5 or array (5, 5)
        Initial spread: standard deviations of ``(x, y, θ, ϖr, ϖl)`` or the
        covariance itself. With ``xhat0`` the filter's initial state
        (:func:`ekf_initial_state`), stored as ``sys.initial_state``.
    name : str
        Block name.

    Returns
    -------
    control.NonlinearIOSystem
        Discrete time (``dt = Ts``); inputs ``x_meas, y_meas, theta_meas,
        tau_r, tau_l``; states ``xhat_x, xhat_y, xhat_theta, xhat_omega_r,
        xhat_omega_l`` and ``P_i_j`` (row-major); outputs ``x_hat, y_hat,
        theta_hat, v_hat, omega_hat``.

    Raises
    ------
    ValueError
        If ``Ts`` is not finite and > 0, ``meas_std`` not finite and > 0,
        ``accel_std`` not two finite values >= 0, or the initial estimate
        or spread is bad.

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

    Examples
    --------
    >>> import numpy as np
    >>> from nhcontrol.blocks import ekf_estimator
    >>> ekf = ekf_estimator(Ts=1e-3, xhat0=(1.0, 0.0, 0.0))
    >>> ekf.dt, ekf.nstates  # 5 estimates and the 25 entries of P
    (0.001, 30)
    >>> ekf.state_labels[:5]
    ['xhat_x', 'xhat_y', 'xhat_theta', 'xhat_omega_r', 'xhat_omega_l']
    >>> ekf.output_labels
    ['x_hat', 'y_hat', 'theta_hat', 'v_hat', 'omega_hat']
    >>> print(ekf.output(0.0, ekf.initial_state, np.zeros(5)))
    [1. 0. 0. 0. 0.]

    One sample with the measured pose equal to the estimate and no torque
    leaves the robot's estimate at rest where it was:

    >>> print(ekf.dynamics(0.0, ekf.initial_state, [1.0, 0.0, 0.0, 0.0, 0.0])[:5])
    [1. 0. 0. 0. 0.]
    """
    Ts = finite("EKF sample time Ts", Ts)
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


ESTIMATORS.register(EstimatorEntry(
    "ekf", build=lambda spec: ekf_estimator(spec.sample_time, p0=spec.nominal,
                                            xhat0=spec.xhat0, meas_std=max(spec.noise, 1e-3)),
    discrete=True, needs=("wmr_dynamics",),
    help="extended Kalman filter (filterpy), sampled-data loop"))
