"""Odometry: the pose from the pose sensor, dead reckoning on the wheel encoders between fixes.

Reads :func:`~nhcontrol.blocks.sensors.pose_sensor` (``x_meas, y_meas,
theta_meas, meas_fresh``) and :func:`~nhcontrol.blocks.sensors.encoders`
(``omega_r_enc, omega_l_enc``); no model of the dynamics, no gains.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import control as ct
import numpy as np

from ...kernel import kernel
from ...registry import ESTIMATORS, EstimatorEntry
from ...systems.wmr import WMRParameters, wheel_to_body
from ..compiled import BlockKernels, compiled_block
from .common import ESTIMATE_SIGNALS, MEAS_SIGNALS, XHAT0_TRACKING, finite, pose_guess

__all__ = ["ODOMETRY_INPUTS", "ODOMETRY_STATES", "ODOMETRY_PREFIX", "odometry_estimator",
           "odometry_output_tuple", "odometry_update_tuple"]

ODOMETRY_INPUTS = MEAS_SIGNALS + ("meas_fresh", "omega_r_enc", "omega_l_enc")
ODOMETRY_STATES = ("odo_x", "odo_y", "odo_theta")
ODOMETRY_PREFIX = "odo_"


@kernel
def _estimate(x, u, p):
    """(x̂, ŷ, θ̂, v̂, ω̂) at this sample; p = [r, L, Ts], x = the previous sample's pose.

    A fresh measurement is the pose; otherwise the previous pose moves by the
    encoders' speeds, which are the mean speeds over the last sample
    (midpoint heading: on an arc the step errs by v Ts (ω Ts)² / 24).
    """
    v, w = wheel_to_body(u[4], u[5], (p[0], 0.0, p[1]))  # it reads r = p[0], L = p[2]
    if u[3] > 0.5:
        return u[0], u[1], u[2], v, w
    ts = p[2]
    mid = x[2] + 0.5 * ts * w
    return x[0] + ts * v * math.cos(mid), x[1] + ts * v * math.sin(mid), x[2] + ts * w, v, w


@kernel
def odometry_output_tuple(t, x, u, p):
    """Block kernel: the estimate contract's five signals."""
    return _estimate(x, u, p)


@kernel
def odometry_update_tuple(t, x, u, p):
    """Next state: the pose estimate of this sample."""
    e = _estimate(x, u, p)
    return e[0], e[1], e[2]


def _check(p):
    WMRParameters(r=p[0], L=p[1])  # the plant's checks of the radius and the half axle
    return p


def odometry_estimator(Ts: float, p0: WMRParameters | None = None,
                       xhat0: Sequence[float] = XHAT0_TRACKING,
                       name: str = "estimator") -> ct.NonlinearIOSystem:
    """Pose from the pose sensor, (v̂, ω̂) from the wheel encoders (discrete time).

    Parameters
    ----------
    Ts : float
        Sample time [s] (the block's ``dt``; the encoders' and the pose
        sensor's).
    p0 : WMRParameters, optional
        Nominal model: only the wheel radius r and the half axle L are used,
        as params ``odo_r, odo_L`` (v = r (ϖr + ϖl) / 2, ω = r (ϖr − ϖl) / (2L)).
    xhat0 : sequence
        Initial pose guess ``(x, y, theta[, v, omega])`` (the velocities are
        not states); dead reckoning starts from it until the first fix.
    name : str
        Block name.

    Returns
    -------
    control.NonlinearIOSystem
        Discrete time with ``dt = Ts``; inputs ``x_meas, y_meas, theta_meas,
        meas_fresh, omega_r_enc, omega_l_enc``; states ``odo_x, odo_y,
        odo_theta`` (the previous sample's pose estimate); outputs ``x_hat,
        y_hat, theta_hat, v_hat, omega_hat``.

    Notes
    -----
    At sample k, with (v_k, ω_k) from the encoder speeds (their mean over
    the last sample): if ``meas_fresh`` the pose estimate is the
    measurement, else p̂_k = p̂_{k−1} + Ts v_k (cos, sin)(θ̂_{k−1} + Ts ω_k / 2)
    and θ̂_k = θ̂_{k−1} + Ts ω_k. A fix delivered with latency is taken as the
    pose now: the estimate jumps back by the distance covered during the
    latency. v̂ and ω̂ follow the encoders with no filtering: one count per
    sample of velocity noise (r Δ / Ts) and half a sample of lag.
    """
    Ts = finite("odometry sample time Ts", Ts)
    if not Ts > 0:
        raise ValueError(f"odometry sample time Ts must be > 0, got {Ts!r}")
    p0 = p0 or WMRParameters()
    names = (ODOMETRY_PREFIX + "r", ODOMETRY_PREFIX + "L")
    params = dict(zip(names, (p0.r, p0.L)))
    kernels = BlockKernels(out=odometry_output_tuple, update=odometry_update_tuple,
                           params=names)
    sys = compiled_block(kernels, inputs=ODOMETRY_INPUTS, outputs=ESTIMATE_SIGNALS,
                         states=ODOMETRY_STATES, params=params, validate=_check, name=name,
                         dt=Ts, table=np.array([Ts]))
    sys.initial_state = pose_guess(xhat0)[:3]
    return sys


ESTIMATORS.register(EstimatorEntry(
    "odometry", build=lambda spec: odometry_estimator(spec.sample_time, p0=spec.nominal,
                                                      xhat0=spec.xhat0),
    discrete=True, needs=("wheels",),
    help="pose sensor fixes, wheel-encoder dead reckoning between them"))
