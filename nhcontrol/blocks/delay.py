"""The digital controller's computation delay: its torques reach the wheels n samples late.

A controller sampled at Ts reads the measurement at t_k and needs time to
compute; the usual implementation sends the torque it computed at t_k at
t_{k+1} (one sample of computation delay), and the zero-order hold keeps it
over [t_{k+1}, t_{k+2}). :func:`computation_delay` is that delay line, a
discrete-time block between the controller and whatever reads its torques
(the actuator or the plant, and the observers, which know what was sent).
"""

from __future__ import annotations

import numpy as np

from ..kernel import kernel
from .compiled import BlockKernels, compiled_block

__all__ = ["computation_delay", "COMPUTED_TORQUE", "delay_line_out", "delay_line_update"]

#: The controller's outputs when a delay follows it: loop name -> computed name.
COMPUTED_TORQUE = {"tau_r": "tau_comp_r", "tau_l": "tau_comp_l"}


@kernel
def delay_line_out(t, x, u, p):
    """The oldest entry of each channel's line; x = [r_1 … r_n, l_1 … l_n]."""
    n = x.shape[0] // 2
    return x[n - 1], x[2 * n - 1]


@kernel
def delay_line_update(t, x, u, p):
    """Shift each line by one sample; the new command enters at its head."""
    n = x.shape[0] // 2
    nxt = np.empty(2 * n)
    for c in range(2):
        nxt[c * n] = u[c]
        for j in range(1, n):
            nxt[c * n + j] = x[c * n + j - 1]
    return nxt


def computation_delay(samples: int, Ts: float, name: str = "delay"):
    """Delay line of ``samples`` samples on the torque commands.

    .. math::

        \\tau[k] = \\tau_c[k - n], \\qquad \\tau[k] = 0 \\text{ for } k < n

    Parameters
    ----------
    samples : int
        n ≥ 1, the computation delay in samples (1: the torque computed at
        t_k is applied from t_{k+1}).
    Ts : float
        Sample time of the loop [s].
    name : str
        Block name.

    Returns
    -------
    control.NonlinearIOSystem
        Discrete time at ``Ts``; inputs ``tau_comp_r, tau_comp_l`` (the
        controller's outputs, renamed: :data:`COMPUTED_TORQUE`), outputs
        ``tau_r, tau_l``; 2n states, zero at the start (no torque before the
        first command arrives). No feedthrough.

    Notes
    -----
    :func:`nhcontrol.simulate.build` places it when ``delay`` is given
    (``nhcontrol simulate --delay SECONDS``, a whole number of samples of
    ``--sample-time``). Its delay is exact at the samples; in the
    continuous-time analysis a delay of n Ts is the linear check
    (:func:`nhcontrol.analysis.digital.delay_margins`), and the one-sample
    computation delay costs about Ts/2 more than the hold already does.
    """
    if int(samples) != samples or samples < 1:
        raise ValueError(f"the computation delay must be a whole number of samples >= 1, "
                         f"got {samples!r}")
    n = int(samples)
    states = [f"{c}_{j}" for c in ("tau_r", "tau_l") for j in range(1, n + 1)]
    return compiled_block(BlockKernels(out=delay_line_out, update=delay_line_update,
                                       feedthrough=False),
                          inputs=tuple(COMPUTED_TORQUE.values()), outputs=("tau_r", "tau_l"),
                          states=states, params={}, name=name, dt=Ts)
