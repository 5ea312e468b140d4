"""Performance metrics of a closed-loop response."""

from __future__ import annotations

import numpy as np

__all__ = ["metrics", "position_error", "convergence_time"]


def position_error(resp) -> np.ndarray:
    """‖(x, y) − (x_ref, y_ref)‖ over time (the pose's distance from 0 for posture)."""
    o = resp.outputs
    i = {k: n for n, k in enumerate(resp.output_labels)}
    return np.hypot(o[i["x"]] - o[i["x_ref"]], o[i["y"]] - o[i["y_ref"]])


def convergence_time(t: np.ndarray, err: np.ndarray, tol: float) -> float:
    """First time after which ``err`` stays below ``tol`` (NaN if it never does)."""
    above = np.flatnonzero(err >= tol)
    if above.size == 0:
        return float(t[0])
    if above[-1] == len(t) - 1:
        return float("nan")
    return float(t[above[-1] + 1])


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def metrics(resp, transient: float = 5.0, tol: float = 0.01) -> dict[str, float]:
    """Tracking / stabilization metrics of a response from :func:`nhcontrol.simulate`.

    Parameters
    ----------
    resp : control.TimeResponseData
        With outputs ``x, y, theta, x_ref, y_ref, theta_ref, tau_r, tau_l``
        (and ``v, omega, v_hat, omega_hat`` when an estimator ran).
    transient : float
        Start of the window for the "after transient" metrics [s].
    tol : float
        Position-error tolerance for the convergence time [m].

    Returns
    -------
    dict
        ``final_position_error``, ``max_position_error``, ``rms_position_error``
        (after ``transient``), ``max_heading_error``, ``convergence_time``,
        ``effort_abs`` (∫ |τr| + |τl| dt), ``effort_sq`` (∫ τr² + τl² dt),
        ``chattering`` (total variation of τ), ``peak_torque`` and, with an
        estimator, ``max_v_error``, ``max_omega_error`` (after ``transient``).
    """
    t = resp.time
    if t[-1] <= transient:
        raise ValueError(f"transient window {transient} s covers the whole run ({t[-1]} s)")
    sig = {k: resp.outputs[n] for n, k in enumerate(resp.output_labels)}
    err = position_error(resp)
    after = t >= transient
    tau = np.vstack([sig["tau_r"], sig["tau_l"]])
    out = {
        "final_position_error": float(err[-1]),
        "max_position_error": float(err[after].max()),
        "rms_position_error": float(np.sqrt(np.mean(err[after] ** 2))),
        "max_heading_error": float(np.abs(_wrap(sig["theta"] - sig["theta_ref"]))[after].max()),
        "final_heading_error": float(abs(_wrap(sig["theta"][-1] - sig["theta_ref"][-1]))),
        "convergence_time": convergence_time(t, err, tol),
        "effort_abs": float(np.trapezoid(np.abs(tau).sum(axis=0), t)),
        "effort_sq": float(np.trapezoid((tau ** 2).sum(axis=0), t)),
        "chattering": float(np.abs(np.diff(tau, axis=1)).sum()),
        "peak_torque": float(np.abs(tau).max()),
    }
    if "v_hat" in sig and "v" in sig:
        out["max_v_error"] = float(np.abs(sig["v"] - sig["v_hat"])[after].max())
        out["max_omega_error"] = float(np.abs(sig["omega"] - sig["omega_hat"])[after].max())
    return out
