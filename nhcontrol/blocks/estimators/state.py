"""State feedback's estimator: the plant's pose and body speeds passed through."""

from __future__ import annotations

import control as ct
import numpy as np

from ...kernel import kernel
from ...registry import ESTIMATORS, EstimatorEntry
from ..compiled import BlockKernels, compiled_block
from .common import ESTIMATE_SIGNALS

__all__ = ["STATE_INPUTS", "state_estimator", "state_output", "state_output_tuple"]

#: What it reads: the pose and the body speeds every plant of the class outputs.
STATE_INPUTS = ("x", "y", "theta", "v", "omega")


@kernel
def state_output_tuple(t, x, u, p):
    """Block kernel: ``u = [x, y, θ, v, ω]`` passed through."""
    return u[0], u[1], u[2], u[3], u[4]


@kernel
def state_output(t, x, u, p):
    """:func:`state_output_tuple` as an array (the block itself calls the tuple form)."""
    return np.array(state_output_tuple(t, x, u, p))


def state_estimator(*, name: str = "estimator") -> ct.NonlinearIOSystem:
    """Pass-through estimator for state feedback, for any system of the class.

    Parameters
    ----------
    name : str
        Block name.

    Returns
    -------
    control.NonlinearIOSystem
        Static; inputs the plant's pose and body speeds ``x, y, theta, v,
        omega`` (every plant block outputs them, from its true parameters),
        outputs ``x_hat, y_hat, theta_hat, v_hat, omega_hat``.

    Examples
    --------
    >>> import nhcontrol
    >>> nhcontrol.state_estimator().input_labels
    ['x', 'y', 'theta', 'v', 'omega']
    """
    return compiled_block(BlockKernels(out=state_output_tuple), inputs=STATE_INPUTS,
                          outputs=ESTIMATE_SIGNALS, params={}, name=name)


ESTIMATORS.register(EstimatorEntry(
    "state", build=lambda spec: state_estimator(), measures=False,
    help="state feedback: the true state passed through"))
