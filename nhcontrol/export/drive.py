"""The DC motor's voltage drive law as a kernel of its own, for the export.

:func:`nhcontrol.blocks.actuators.motor_inversion_rhs` computes the supply voltage of the
``"inversion"`` drive inside the armature's derivative, V = sat_Vmax(R i_cmd + ke N ϖ)
with i_cmd = :func:`~nhcontrol.blocks.actuators.motor_current_command`. Firmware needs
that voltage on its own, so :func:`inversion_voltage` states it once more, calling the
same current command and clip kernels; ``tests/test_export_c.py`` holds it equal to the
actuator's (bit for bit: the armature derivative of the one is that of the other), and
the processor-in-the-loop run of the Burger preset drives its motors with the exported
voltage.
"""

from __future__ import annotations

from ..blocks.actuators import clip, motor_current_command
from ..kernel import kernel

__all__ = ["inversion_voltage", "drive_voltages"]


@kernel
def inversion_voltage(tau_cmd, wheel_speed, p):
    """Supply voltage of one wheel's motor for the torque command ``tau_cmd`` [V].

    ``p``: the motor's kernel vector (:data:`~nhcontrol.blocks.actuators.MOTOR_NAMES`:
    R, La, kt, ke, N, eta, V_max, i_max, wc); ``wheel_speed`` [rad/s].

    Examples
    --------
    The XL430-W250 at rest: 1 N m needs R / (η N kt) = 7.9 V; at 4 rad/s the back-EMF
    adds ke N ϖ, and the supply caps it at 11.1 V:

    >>> import numpy as np
    >>> from nhcontrol.blocks.actuators import MOTOR_NAMES, XL430_W250
    >>> from nhcontrol.export.drive import inversion_voltage
    >>> p = np.array([getattr(XL430_W250, n) for n in MOTOR_NAMES])
    >>> round(inversion_voltage(1.0, 0.0, p), 2), round(inversion_voltage(1.0, 4.0, p), 2)
    (7.93, 11.1)
    """
    emf = p[3] * p[4] * wheel_speed
    return clip(p[0] * motor_current_command(tau_cmd, p) + emf, p[6])


@kernel
def drive_voltages(tau, wheel_speed, p):
    """Both wheels' voltages ``(V_r, V_l)`` for the torque commands ``tau``."""
    return (inversion_voltage(tau[0], wheel_speed[0], p),
            inversion_voltage(tau[1], wheel_speed[1], p))
