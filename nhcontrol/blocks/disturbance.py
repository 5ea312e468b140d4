"""The external torque disturbance of the paper, τd = [5 sin 3t, 5 sin 3t] N·m."""

from __future__ import annotations

import math

import control as ct
import numpy as np
from ..kernel import kernel

__all__ = ["disturbance_source", "disturbance_torque", "DISTURBANCE_SIGNALS", "PAPER_DISTURBANCE"]

DISTURBANCE_SIGNALS = ("taud_r", "taud_l")
#: ``[amplitude_r, amplitude_l, frequency, phase]`` of the paper's Section 8.
PAPER_DISTURBANCE = np.array([5.0, 5.0, 3.0, 0.0])


@kernel
def disturbance_torque(t, dp):
    """τd(t) = [ar sin(w t + φ), al sin(w t + φ)] with ``dp = [ar, al, w, φ]``."""
    s = math.sin(dp[2] * t + dp[3])
    return np.array([dp[0] * s, dp[1] * s])


def disturbance_source(amplitude: float = 5.0, frequency: float = 3.0, phase: float = 0.0,
                       name: str = "disturbance") -> ct.NonlinearIOSystem:
    """A source block with outputs ``taud_r, taud_l`` (the same sinusoid on both wheels).

    ``amplitude=0`` switches the disturbance off. The values become the block's
    params ``dist_amplitude, dist_frequency, dist_phase`` (a Monte Carlo draws
    the phase).
    """
    for k, v in dict(amplitude=amplitude, frequency=frequency, phase=phase).items():
        if not math.isfinite(v):
            raise ValueError(f"disturbance {k} must be finite, got {v!r}")

    def outfcn(t, x, u, params):
        a = params.get("dist_amplitude", amplitude)
        return disturbance_torque(t, np.array([a, a, params.get("dist_frequency", frequency),
                                               params.get("dist_phase", phase)]))

    return ct.nlsys(None, outfcn, name=name, inputs=0, outputs=list(DISTURBANCE_SIGNALS),
                    params=dict(dist_amplitude=amplitude, dist_frequency=frequency,
                                dist_phase=phase))
