"""Assemble a closed loop from blocks with ``control.interconnect``.

Blocks meet only through signal names (``docs/design.md``), so any
estimator or controller with the contract's signals drops in.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import control as ct

__all__ = ["closed_loop", "LOOP_OUTPUTS"]

#: Signals a closed loop exposes when some block provides them, in this order.
LOOP_OUTPUTS = ("x", "y", "theta", "omega_r", "omega_l", "x_ref", "y_ref", "theta_ref",
                "tau_r", "tau_l", "taud_r", "taud_l", "x_meas", "y_meas", "theta_meas",
                "x_hat", "y_hat", "theta_hat", "v_hat", "omega_hat",
                "s1", "z", "s2", "D", "c1_margin", "tau_act_r", "tau_act_l",
                "meas_fresh", "omega_r_enc", "omega_l_enc", "v", "omega")


def closed_loop(plant: ct.NonlinearIOSystem, reference: ct.NonlinearIOSystem,
                controller: ct.NonlinearIOSystem, estimator: ct.NonlinearIOSystem,
                disturbance: ct.NonlinearIOSystem, sensor: ct.NonlinearIOSystem | None = None,
                actuator: ct.NonlinearIOSystem | None = None,
                delay: ct.NonlinearIOSystem | None = None,
                others: Sequence[ct.NonlinearIOSystem] = (),
                name: str = "closed_loop") -> ct.InterconnectedSystem:
    """Connect plant, reference, disturbance, (sensor,) estimator and controller.

    Parameters
    ----------
    plant, reference, controller, estimator, disturbance : NonlinearIOSystem
        Blocks with the signal names of the contract; every input of every
        block must be some other block's output.
    sensor : NonlinearIOSystem, optional
        Maps ``x, y, theta`` to ``x_meas, y_meas, theta_meas``; required when
        the estimator reads measurements.
    actuator : NonlinearIOSystem, optional
        Maps the command ``tau_r, tau_l`` (and ``omega_r, omega_l``) to the
        applied ``tau_act_r, tau_act_l``, which the plant then reads.
    delay : NonlinearIOSystem, optional
        The digital controller's computation delay: maps the controller's
        ``tau_comp_r, tau_comp_l`` to ``tau_r, tau_l``
        (:func:`nhcontrol.blocks.delay.computation_delay`).
    others : sequence of NonlinearIOSystem
        Further blocks (the wheel encoders of :mod:`nhcontrol.blocks.sensors`),
        connected by their signal names like the rest.

    Returns
    -------
    control.InterconnectedSystem
        No external inputs; outputs: the names of :data:`LOOP_OUTPUTS` that
        some block provides.
    """
    blocks = [b for b in (plant, disturbance, reference, *others, sensor, estimator,
                          controller, delay, actuator) if b is not None]
    provided = {s for b in blocks for s in b.output_labels}
    missing = sorted({s for b in blocks for s in b.input_labels} - provided)
    if missing:
        raise ValueError(f"no block provides the signal(s) {missing}; "
                         "an estimator that reads x_meas needs a sensor block")
    outlist = [s for s in LOOP_OUTPUTS if s in provided]
    with warnings.catch_warnings():
        # coordinates no block reads (a derived plant's wheel angles) are fine
        warnings.filterwarnings("ignore", "Unused output", UserWarning)
        return ct.interconnect(blocks, inplist=[], outlist=outlist, outputs=outlist, name=name)
