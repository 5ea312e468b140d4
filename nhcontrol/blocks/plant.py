"""The WMR plant as a python-control block."""

from __future__ import annotations

import control as ct
import numpy as np

from ..systems.wmr import WMRParameters, params_array, plant_rhs

__all__ = ["wmr_plant", "PLANT_STATES", "PLANT_INPUTS", "PLANT_PREFIX"]

PLANT_STATES = ("x", "y", "theta", "omega_r", "omega_l")
PLANT_INPUTS = ("tau_r", "tau_l", "taud_r", "taud_l")
PLANT_PREFIX = "plant_"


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
        States and outputs ``x, y, theta, omega_r, omega_l``; inputs
        ``tau_r, tau_l`` (control torques) and ``taud_r, taud_l``
        (disturbance torques, entering as τ − τd).
    """
    params = params or WMRParameters()
    default = params.array

    def updfcn(t, x, u, prm):
        return plant_rhs(x, u[:2], u[2:], params_array(prm, PLANT_PREFIX, default))

    return ct.nlsys(
        updfcn, lambda t, x, u, prm: x, name=name,
        states=list(PLANT_STATES), inputs=list(PLANT_INPUTS), outputs=list(PLANT_STATES),
        params=params.to_params(PLANT_PREFIX))
