"""The external torque disturbance of the paper, τd = [5 sin 3t, 5 sin 3t] N·m."""

from __future__ import annotations

import math

import control as ct
import numpy as np

from ..kernel import kernel
from .compiled import BlockKernels, compiled_block

__all__ = ["disturbance_source", "disturbance_torque", "disturbance_output",
           "disturbance_output_tuple", "DISTURBANCE_SIGNALS", "PAPER_DISTURBANCE"]

DISTURBANCE_SIGNALS = ("taud_r", "taud_l")
#: ``[amplitude_r, amplitude_l, frequency, phase]`` of the paper's Section 8.
PAPER_DISTURBANCE = np.array([5.0, 5.0, 3.0, 0.0])


@kernel
def disturbance_torque(t, dp):
    """τd(t) = [ar sin(w t + φ), al sin(w t + φ)] with ``dp = [ar, al, w, φ]``."""
    s = math.sin(dp[2] * t + dp[3])
    return np.array([dp[0] * s, dp[1] * s])


@kernel
def disturbance_output_tuple(t, x, u, p):
    """Block kernel: p = [amplitude, frequency, phase], the same sinusoid on both wheels."""
    s = p[0] * math.sin(p[1] * t + p[2])
    return s, s


@kernel
def disturbance_output(t, x, u, p):
    """:func:`disturbance_output_tuple` as an array (the block itself calls the tuple form)."""
    return np.array(disturbance_output_tuple(t, x, u, p))


def _finite_values(p):
    for k, v in zip(("amplitude", "frequency", "phase"), p):
        if not math.isfinite(v):
            raise ValueError(f"disturbance {k} must be finite, got {v!r}")
    return p


def disturbance_source(amplitude: float = 5.0, frequency: float = 3.0, phase: float = 0.0,
                       name: str = "disturbance") -> ct.NonlinearIOSystem:
    r"""A source block with outputs ``taud_r, taud_l`` (the same sinusoid on both wheels).

    .. math::

        \tau_{d,r}(t) = \tau_{d,l}(t) = a \sin(w t + \varphi)

    ``amplitude=0`` switches the disturbance off. The values become the block's
    params ``dist_amplitude, dist_frequency, dist_phase`` (a Monte Carlo draws
    the phase).

    Parameters
    ----------
    amplitude : float
        Amplitude a [N·m], finite (default the paper's 5).
    frequency : float
        Angular frequency w [rad/s], finite (default the paper's 3).
    phase : float
        Phase φ [rad], finite.
    name : str
        Block name.

    Returns
    -------
    control.NonlinearIOSystem
        No inputs and no states; outputs ``taud_r, taud_l``.

    Raises
    ------
    ValueError
        If a value is not finite (also for an override through ``params=``).

    Examples
    --------
    >>> import numpy as np
    >>> from nhcontrol.blocks import disturbance_source
    >>> dist = disturbance_source()
    >>> dist.output_labels, dist.params
    (['taud_r', 'taud_l'], {'dist_amplitude': 5.0, 'dist_frequency': 3.0, 'dist_phase': 0.0})
    >>> t = np.pi / 6  # 3 t = pi / 2: the peak
    >>> print(dist.output(t, [], []))
    [5. 5.]
    """
    _finite_values((amplitude, frequency, phase))
    kernels = BlockKernels(out=disturbance_output_tuple, feedthrough=False,
                           params=("dist_amplitude", "dist_frequency", "dist_phase"))
    return compiled_block(kernels, inputs=(), outputs=DISTURBANCE_SIGNALS,
                          params=dict(dist_amplitude=float(amplitude),
                                      dist_frequency=float(frequency), dist_phase=float(phase)),
                          validate=_finite_values, name=name)
