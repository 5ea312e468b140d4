"""Sampled-data versions of continuous blocks (zero-order hold + RK4).

python-control refuses to interconnect continuous- and discrete-time blocks,
so a loop that contains a discrete block (the EKF) needs every block at the
same sample time. :func:`sampled` converts a continuous ``NonlinearIOSystem``
into a discrete one that integrates the block's *own* update function with
fixed RK4 substeps while its inputs are held, so no model is copied.

Timing of the result: ``x[k+1] = Φ(t_k, x[k], u[k])`` with u held over
[t_k, t_k + dt), and ``y[k] = outfcn(t_k, x[k], u[k])`` (python-control's
discrete convention).
"""

from __future__ import annotations

from collections.abc import Iterable

import control as ct
import numpy as np

__all__ = ["sampled", "sampled_all", "sample_grid"]


def sample_grid(timepts, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """The sample instants 0, Ts, … through ``timepts[-1]``, and the sample kept at each time."""
    steps = np.arange(0.0, timepts[-1] + 0.5 * Ts, Ts)
    return steps, np.searchsorted(steps, np.asarray(timepts, float) - 0.5 * Ts)


def _as_nlsys(sys) -> ct.NonlinearIOSystem:
    if isinstance(sys, ct.NonlinearIOSystem):
        return sys
    if isinstance(sys, ct.StateSpace):
        return ct.nlsys(sys)
    raise TypeError(f"expected a NonlinearIOSystem or StateSpace, got {type(sys).__name__}")


def sampled(sys, dt: float, substeps: int = 1, name: str | None = None) -> ct.NonlinearIOSystem:
    """Zero-order-hold discretization of a continuous block by RK4 substeps.

    Parameters
    ----------
    sys : control.NonlinearIOSystem or control.StateSpace
        A continuous-time block (plant, observer, static controller, or a
        whole interconnection). A block already discrete with sample time
        ``dt`` is returned unchanged, so a list of mixed blocks can be mapped
        through this function.
    dt : float
        Sample time [s].
    substeps : int
        RK4 steps per sample (h = dt / substeps). RK4 is stable for
        |λ| h ≲ 2.8; at dt = 1 ms one substep covers the plant (time scales
        of seconds) and the HGO with ε = 0.01 (|λ| ≤ 335 rad/s, |λ| h = 0.34,
        local error ≈ (|λ| h)⁵/120 ≈ 4e-5 relative per step).
    name : str, optional
        Block name (default: the same as ``sys``, so the interconnection's
        names and signal names are unchanged).

    Returns
    -------
    control.NonlinearIOSystem
        Discrete time with ``dt``; same inputs, outputs, states and
        ``params``; a static block (no states) just becomes discrete. An
        ``initial_state`` attribute is carried over.

    Raises
    ------
    ValueError
        ``dt`` or ``substeps`` not positive, or ``sys`` discrete with another
        sample time.
    """
    sys = _as_nlsys(sys)
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"sample time dt must be > 0, got {dt!r}")
    if int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
    substeps = int(substeps)
    if sys.isdtime(strict=True):
        if sys.dt is not True and np.isclose(sys.dt, dt, rtol=1e-12, atol=0):
            return sys
        raise ValueError(f"block {sys.name!r} is discrete with dt={sys.dt!r}, not {dt!r}")

    updfcn = _rk4_update(sys.updfcn, dt, substeps) if sys.nstates else None
    outfcn = _output(sys)
    out = ct.nlsys(
        updfcn, outfcn, dt=dt, name=name or sys.name, params=sys.params,
        inputs=sys.input_labels, outputs=sys.output_labels,
        states=sys.state_labels if sys.nstates else None)
    if hasattr(sys, "initial_state"):
        out.initial_state = sys.initial_state
    if getattr(sys, "kernels", None) is not None:  # the fast path steps the same kernels
        out.kernels, out.substeps = sys.kernels, substeps
        out.kernel_params = getattr(sys, "kernel_params", None)
        out.has_table = getattr(sys, "has_table", False)
        out.table_for_seed = getattr(sys, "table_for_seed", None)
    return out


def sampled_all(blocks: Iterable, dt: float, substeps: int = 1) -> list[ct.NonlinearIOSystem]:
    """:func:`sampled` applied to every block (discrete ones at ``dt`` pass through)."""
    return [sampled(b, dt, substeps) for b in blocks]


def _rk4_update(f, dt, substeps):
    """x[k+1] from the continuous rhs ``f(t, x, u, params)`` with u held."""
    h = dt / substeps

    def rhs(t, x, u, params):
        return np.asarray(f(t, x, u, params), dtype=float).reshape(-1)

    def updfcn(t, x, u, params):
        x = np.asarray(x, dtype=float)
        for i in range(substeps):
            ti = t + i * h
            k1 = rhs(ti, x, u, params)
            k2 = rhs(ti + 0.5 * h, x + 0.5 * h * k1, u, params)
            k3 = rhs(ti + 0.5 * h, x + 0.5 * h * k2, u, params)
            k4 = rhs(ti + h, x + h * k3, u, params)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return x

    return updfcn


def _output(sys):
    """The block's output function; python-control leaves it None for y = x."""
    if sys.outfcn is None:
        n = sys.noutputs
        return lambda t, x, u, params: np.asarray(x)[:n]
    return sys.outfcn
