"""The WMR plant as a python-control block."""

from __future__ import annotations

import control as ct
import numpy as np

from ..kernel import kernel
from ..registry import SYSTEMS, SystemEntry
from ..systems.model import BODY_SPEEDS
from ..systems.wmr import PARAMETER_NAMES, WMRModel, WMRParameters, plant_derivative, wheel_to_body
from .compiled import BlockKernels, compiled_block

__all__ = ["wmr_plant", "wmr_plant_rhs", "wmr_plant_rhs_tuple", "state_output",
           "state_output_tuple", "PLANT_STATES", "PLANT_INPUTS", "PLANT_PREFIX", "BODY_SPEEDS"]

PLANT_STATES = ("x", "y", "theta", "omega_r", "omega_l")
PLANT_INPUTS = ("tau_r", "tau_l", "taud_r", "taud_l")
PLANT_PREFIX = "plant_"


@kernel
def wmr_plant_rhs_tuple(t, x, u, p):
    """Block kernel: :func:`~nhcontrol.systems.wmr.plant_rhs` with u = [τr, τl, τd,r, τd,l],
    p = [r, m, L, d, I]."""
    return plant_derivative(x, u[0] - u[2], u[1] - u[3], p)


@kernel
def wmr_plant_rhs(t, x, u, p):
    """:func:`wmr_plant_rhs_tuple` as an array (the block itself calls the tuple form)."""
    return np.array(wmr_plant_rhs_tuple(t, x, u, p))


@kernel
def state_output_tuple(t, x, u, p):
    """Block kernel: the (five) states, then the body speeds ``v, omega`` at the true ``p``."""
    v, w = wheel_to_body(x[3], x[4], p)
    return x[0], x[1], x[2], x[3], x[4], v, w


@kernel
def state_output(t, x, u, p):
    """:func:`state_output_tuple` as an array (the block itself calls the tuple form)."""
    return np.array(state_output_tuple(t, x, u, p))


def _wmr_parameters(p):
    return WMRParameters(*p).array


def wmr_plant(params: WMRParameters | None = None, name: str = "plant") -> ct.NonlinearIOSystem:
    """The differential-drive WMR (Eq. 10) as a ``NonlinearIOSystem``.

    Parameters
    ----------
    params : WMRParameters, optional
        The *true* physical parameters (default: the paper's nominal values).
        They become the block's ``params`` as ``plant_r, plant_m, plant_L,
        plant_d, plant_I``, so they can be overridden per simulation.
    name : str
        Block name.

    Returns
    -------
    control.NonlinearIOSystem
        States ``x, y, theta, omega_r, omega_l``; outputs those and the
        body speeds ``v, omega`` (:data:`BODY_SPEEDS`); inputs
        ``tau_r, tau_l`` (control torques) and ``taud_r, taud_l``
        (disturbance torques, entering as τ − τd).

    Raises
    ------
    ValueError
        If a parameter overridden through ``params=`` is not a finite
        positive number.

    See Also
    --------
    derived_plant : the same plant from its symbolic description.

    Examples
    --------
    >>> import numpy as np
    >>> from nhcontrol.blocks import wmr_plant
    >>> plant = wmr_plant()
    >>> plant.state_labels
    ['x', 'y', 'theta', 'omega_r', 'omega_l']
    >>> plant.input_labels
    ['tau_r', 'tau_l', 'taud_r', 'taud_l']
    >>> plant.output_labels[-2:]
    ['v', 'omega']
    >>> plant.params
    {'plant_r': 0.05, 'plant_m': 4.0, 'plant_L': 0.135, 'plant_d': 0.05, 'plant_I': 2.5}

    Both wheels at 1 rad/s, no torque: the robot rolls straight ahead at
    r ϖ = 0.05 m/s.

    >>> x = [0.0, 0.0, 0.0, 1.0, 1.0]
    >>> print(plant.dynamics(0.0, x, np.zeros(4)))
    [0.05 0.   0.   0.   0.  ]
    >>> print(plant.output(0.0, x, np.zeros(4))[-2:])  # v, omega
    [0.05 0.  ]
    """
    params = params or WMRParameters()
    kernels = BlockKernels(out=state_output_tuple, rhs=wmr_plant_rhs_tuple, feedthrough=False,
                           params=tuple(PLANT_PREFIX + n for n in PARAMETER_NAMES))
    return compiled_block(kernels, inputs=PLANT_INPUTS, outputs=PLANT_STATES + BODY_SPEEDS,
                          states=PLANT_STATES, params=params.to_params(PLANT_PREFIX),
                          validate=_wmr_parameters, name=name)


SYSTEMS.register(SystemEntry(
    "wmr", plant=wmr_plant, nominal=WMRParameters,
    initial_state=lambda pose, true: WMRModel().pose_state(pose),  # at rest
    model=WMRModel, provides=("wheels", "wmr_dynamics"),
    help="the paper's differential-drive (2,0) wheeled mobile robot"))
