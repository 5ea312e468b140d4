"""The DC motor's voltage drive law for the export: both wheels.

The law itself is the actuator's, :func:`nhcontrol.blocks.actuators.inversion_voltage`,
which the motor block's armature derivative calls, so firmware and simulation share one
equation; the processor-in-the-loop run of the Burger preset drives its motors with the
exported voltage.
"""

from __future__ import annotations

from ..blocks.actuators import inversion_voltage
from ..kernel import kernel

__all__ = ["drive_voltages"]


@kernel
def drive_voltages(tau, wheel_speed, p):
    """Both wheels' voltages ``(V_r, V_l)`` for the torque commands ``tau`` [V].

    Examples
    --------
    >>> import numpy as np
    >>> from nhcontrol.blocks.actuators import MOTOR_NAMES, XL430_W250
    >>> from nhcontrol.export.drive import drive_voltages
    >>> p = np.array([getattr(XL430_W250, n) for n in MOTOR_NAMES])
    >>> [round(v, 2) for v in drive_voltages(np.array([1.0, -1.0]), np.zeros(2), p)]
    [7.93, -7.93]
    """
    return (inversion_voltage(tau[0], wheel_speed[0], p),
            inversion_voltage(tau[1], wheel_speed[1], p))
