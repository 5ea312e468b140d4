"""Actuators between the controller's torque command and the wheels.

The paper applies the commanded torque instantly (``"ideal"``: no block, the
loop is the paper's bit for bit). The other actuators are blocks with
compiled kernels, so a loop with one still runs on the fast path:

====================  ======================================================
``lag``               first-order torque lag τ̇ = (τcmd − τ)/T per wheel
``rate_limit``        torque slew limit ρ, smoothed (see :func:`rate_limiter`)
``dc_motor``          armature circuit with back-EMF, gearbox, supply voltage
                      and current limit (see :func:`dc_motor`)
====================  ======================================================

Signals: an actuator reads the command ``tau_r, tau_l`` (the controller's
output, which the observers keep reading, as on a real robot) and the wheel
speeds ``omega_r, omega_l``, and outputs the applied torques
``tau_act_r, tau_act_l``, which the plant then reads instead of the command
(:func:`nhcontrol.simulate.blocks_of`). Its outputs are its states (no
feedthrough), so an actuator never closes an algebraic loop.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import control as ct
import numpy as np

from ..kernel import kernel
from ..registry import ACTUATORS, ActuatorEntry
from .compiled import BlockKernels, compiled_block, finite_positive

__all__ = ["ACTUATOR_INPUTS", "ACTUATOR_OUTPUTS", "APPLIED_TORQUE", "ACT_PREFIX",
           "DCMotorParameters", "XL430_W250", "torque_lag", "rate_limiter", "dc_motor",
           "actuator_block", "check_actuator", "inversion_voltage", "inversion_demand",
           "MOTOR_NAMES"]

ACTUATOR_INPUTS = ("tau_r", "tau_l", "omega_r", "omega_l")
ACTUATOR_OUTPUTS = ("tau_act_r", "tau_act_l")
#: The plant's torque inputs when an actuator is present: command name -> applied name.
APPLIED_TORQUE = {"tau_r": "tau_act_r", "tau_l": "tau_act_l"}
ACT_PREFIX = "act_"


@kernel
def state_torque(t, x, u, p):
    """Output kernel of the lag and the rate limit: the applied torques are the states."""
    out = np.empty(2)
    out[0], out[1] = x[0], x[1]
    return out


@kernel
def lag_rhs(t, x, u, p):
    """τ̇j = (τcmd,j − τj)/T; p = [T]."""
    out = np.empty(2)
    for j in range(2):
        out[j] = (u[j] - x[j]) / p[0]
    return out


@kernel
def rate_limit_rhs(t, x, u, p):
    """τ̇j = ρ tanh((τcmd,j − τj)/(ρ T)); p = [ρ, T]."""
    out = np.empty(2)
    for j in range(2):
        out[j] = p[0] * math.tanh((u[j] - x[j]) / (p[0] * p[1]))
    return out


@kernel
def clip(v, bound):
    """v within ±bound (bound may be inf)."""
    return min(max(v, -bound), bound)

#: Order of a DC motor block's kernel parameters.
MOTOR_NAMES = ("R", "La", "kt", "ke", "N", "eta", "V_max", "i_max", "wc")


@kernel
def motor_current_command(tau_cmd, p):
    """Armature current for a wheel torque, within the current limit: τ/(η N kt)."""
    return clip(tau_cmd / (p[5] * p[4] * p[2]), p[7])


@kernel
def inversion_demand(tau_cmd, wheel_speed, p):
    """Voltage the ``"inversion"`` drive asks for one wheel, before the supply's limit [V]:
    R icmd + ke N ϖ.

    icmd = sat_imax(τcmd / (η N kt)) (:func:`motor_current_command`), ``wheel_speed`` ϖ
    [rad/s], ``p`` the motor's kernel vector (:data:`MOTOR_NAMES`).
    :func:`inversion_voltage` is its clip at ±V_max; the tuner's motor constraint reads
    this demand (:data:`nhcontrol.tuning.cost.MOTOR_COLUMNS`).

    Examples
    --------
    The XL430-W250 at 1 N m and 4 rad/s asks more than its 11.1 V supply:

    >>> import numpy as np
    >>> from nhcontrol.blocks.actuators import MOTOR_NAMES, XL430_W250, inversion_demand
    >>> p = np.array([getattr(XL430_W250, n) for n in MOTOR_NAMES])
    >>> round(inversion_demand(1.0, 0.0, p), 2), round(inversion_demand(1.0, 4.0, p), 2)
    (7.93, 15.37)
    """
    return p[0] * motor_current_command(tau_cmd, p) + p[3] * p[4] * wheel_speed


@kernel
def inversion_voltage(tau_cmd, wheel_speed, p):
    """Supply voltage of the ``"inversion"`` drive for one wheel [V]: sat(R icmd + ke N ϖ).

    The drive law firmware runs (:mod:`nhcontrol.export`): the demand
    :func:`inversion_demand` within ±V_max; ``wheel_speed`` ϖ [rad/s], ``p`` the motor's
    kernel vector (:data:`MOTOR_NAMES`).

    Examples
    --------
    The XL430-W250 at rest: 1 N m needs R / (η N kt) = 7.9 V; at 4 rad/s the back-EMF
    adds ke N ϖ, and the supply caps it at 11.1 V:

    >>> import numpy as np
    >>> from nhcontrol.blocks.actuators import MOTOR_NAMES, XL430_W250, inversion_voltage
    >>> p = np.array([getattr(XL430_W250, n) for n in MOTOR_NAMES])
    >>> round(inversion_voltage(1.0, 0.0, p), 2), round(inversion_voltage(1.0, 4.0, p), 2)
    (7.93, 11.1)
    """
    return clip(inversion_demand(tau_cmd, wheel_speed, p), p[6])


@kernel
def motor_inversion_rhs(t, x, u, p):
    """Armature currents under the static inversion V = R icmd + ke N ω (x = [ir, il])."""
    out = np.empty(2)
    for j in range(2):
        volts = inversion_voltage(u[j], u[2 + j], p)
        out[j] = (volts - p[0] * x[j] - p[3] * p[4] * u[2 + j]) / p[1]
    return out


@kernel
def motor_current_loop_rhs(t, x, u, p):
    """Armature currents under a PI current loop with back-EMF feed-forward.

    x = [ir, il, qr, ql], q the integral term [V]; Kp = La wc, Ki = R wc
    (the PI zero cancels the armature pole), back-calculation anti-windup
    with tracking time 1/wc.
    """
    out = np.empty(4)
    for j in range(2):
        emf = p[3] * p[4] * u[2 + j]
        err = motor_current_command(u[j], p) - x[j]
        wanted = p[1] * p[8] * err + x[2 + j] + emf
        volts = clip(wanted, p[6])
        out[j] = (volts - p[0] * x[j] - emf) / p[1]
        out[2 + j] = p[0] * p[8] * err + p[8] * (volts - wanted)
    return out


@kernel
def motor_torque(t, x, u, p):
    """Wheel torques η N kt i from the armature currents."""
    out = np.empty(2)
    gain = p[5] * p[4] * p[2]
    out[0], out[1] = gain * x[0], gain * x[1]
    return out


@dataclass(frozen=True)
class DCMotorParameters:
    """A geared DC motor per wheel, validated on construction.

    Attributes
    ----------
    R : float
        Armature (winding plus driver) resistance [Ω].
    La : float
        Armature inductance [H]; the electrical time constant is La/R.
    kt, ke : float
        Motor torque constant [N m/A] and back-EMF constant [V s/rad] at the
        motor shaft (equal in SI units for an ideal motor).
    N : float
        Gear ratio (motor turns per wheel turn).
    eta : float
        Gearbox efficiency, 0 < η <= 1 (applied to the torque in both
        directions: a back-driven gearbox is not modelled).
    V_max : float
        Supply voltage [V] (inf: no saturation).
    i_max : float
        Current limit on the commanded current [A] (inf: none).
    wc : float
        Bandwidth of the PI current loop [rad/s] (``drive="current_loop"``).
    """

    R: float
    La: float
    kt: float
    ke: float
    N: float
    eta: float
    V_max: float
    i_max: float
    wc: float = 2000.0

    def __post_init__(self):
        values = []
        for n in MOTOR_NAMES:
            try:
                values.append(float(getattr(self, n)))
            except (TypeError, ValueError):
                raise ValueError(f"dc_motor parameter {n} must be a number, "
                                 f"got {getattr(self, n)!r}") from None
        finite_positive(MOTOR_NAMES, values, "dc_motor", allow_inf=("V_max", "i_max"))
        if self.eta > 1:
            raise ValueError(f"dc_motor parameter eta must be in (0, 1], got {self.eta!r}")
        for n, v in zip(MOTOR_NAMES, values):
            object.__setattr__(self, n, v)

    @classmethod
    def from_datasheet(cls, stall_torque, stall_current, no_load_speed, voltage, gear_ratio,
                       electrical_time_constant, i_max=None, wc=2000.0) -> DCMotorParameters:
        """Motor constants from a geared motor's datasheet (output-shaft figures).

        R = V/i_stall; ke N = V/ω0 (no-load friction neglected); kt = ke (SI);
        η = τ_stall/(i_stall ke N); La = Te R.

        Parameters
        ----------
        stall_torque, stall_current : float
            At the output shaft [N m] and [A], at ``voltage``.
        no_load_speed : float
            At the output shaft [rad/s], at ``voltage``.
        voltage : float
            Supply voltage of those figures [V].
        gear_ratio : float
        electrical_time_constant : float
            La/R [s].
        i_max : float, optional
            Current limit [A]; default the stall current.
        wc : float
            PI current-loop bandwidth [rad/s].
        """
        k = voltage / no_load_speed / gear_ratio
        R = voltage / stall_current
        return cls(R=R, La=electrical_time_constant * R, kt=k, ke=k, N=gear_ratio,
                   eta=stall_torque / (stall_current * k * gear_ratio), V_max=voltage,
                   i_max=stall_current if i_max is None else i_max, wc=wc)

    @property
    def stall_torque(self) -> float:
        """Wheel torque at standstill and full voltage, η N kt V/R, within the current limit
        [N m]."""
        return self.eta * self.N * self.kt * min(self.V_max / self.R, self.i_max)

    @property
    def no_load_speed(self) -> float:
        """Wheel speed at full voltage and zero torque, V/(ke N) [rad/s]."""
        return self.V_max / (self.ke * self.N)

    def to_params(self, prefix: str = ACT_PREFIX) -> dict[str, float]:
        return {prefix + k: v for k, v in asdict(self).items()}


# ROBOTIS DYNAMIXEL XL430-W250 (the TurtleBot3 Burger's wheel motors), from the
# TurtleBot3 e-Manual, Appendix DYNAMIXEL (emanual.robotis.com/docs/en/platform/
# turtlebot3/appendix_dynamixel/): gear ratio 258.5:1; stall torque 1.4 N m at
# 11.1 V, 1.3 A; no-load speed 57 rev/min at 11.1 V. The electrical time
# constant is not published: 1 ms is our assumption (docs/robots.md), and
# benchmarks/actuator_lag.py sweeps it.
XL430_W250 = DCMotorParameters.from_datasheet(
    stall_torque=1.4, stall_current=1.3, no_load_speed=57 * 2 * math.pi / 60, voltage=11.1,
    gear_ratio=258.5, electrical_time_constant=1e-3)


def _block(kernels, states, params, validate, name):
    block = compiled_block(kernels, inputs=ACTUATOR_INPUTS, outputs=ACTUATOR_OUTPUTS,
                           states=states, params=params, validate=validate, name=name)
    block.initial_state = np.zeros(len(states))  # at rest: no torque, no current
    return block


def _positive_params(label, names, allow_inf=()):
    def validate(p):
        finite_positive(names, p, label, allow_inf)
        return p
    return validate


def torque_lag(T: float = 0.01, name: str = "actuator") -> ct.NonlinearIOSystem:
    r"""First-order torque lag per wheel.

    .. math::

        T \dot\tau_j = \tau_{cmd,j} - \tau_j, \qquad j \in \{r, l\}

    Parameters
    ----------
    T : float
        Time constant [s], > 0 (the ideal actuator is ``actuator="ideal"``).
    name : str
        Block name.

    Returns
    -------
    control.NonlinearIOSystem
        Inputs ``tau_r, tau_l, omega_r, omega_l`` (the speeds unused),
        outputs and states ``tau_act_r, tau_act_l``, params ``act_T``.

    Raises
    ------
    ValueError
        If ``T`` is not a finite number > 0.

    Examples
    --------
    >>> from nhcontrol.blocks import torque_lag
    >>> act = torque_lag(T=0.02)
    >>> act.input_labels
    ['tau_r', 'tau_l', 'omega_r', 'omega_l']
    >>> act.state_labels, act.params
    (['tau_act_r', 'tau_act_l'], {'act_T': 0.02})

    From rest, commands of 1 and −2 N·m raise the torques at (τcmd − τ)/T:

    >>> print(act.dynamics(0.0, [0.0, 0.0], [1.0, -2.0, 0.0, 0.0]))
    [  50. -100.]
    """
    validate = _positive_params("lag", ("act_T",))
    validate(np.array([float(T)]))
    kernels = BlockKernels(out=state_torque, rhs=lag_rhs, params=("act_T",), feedthrough=False)
    return _block(kernels, ACTUATOR_OUTPUTS, {"act_T": float(T)}, validate, name)


def rate_limiter(rate: float = 50.0, T: float = 1e-3,
                 name: str = "actuator") -> ct.NonlinearIOSystem:
    r"""Torque slew-rate limit per wheel, smoothed for the integrators.

    .. math::

        \dot\tau_j = \rho \tanh\!\left(\frac{\tau_{cmd,j} - \tau_j}{\rho T}\right)

    A pure rate limiter τ̇ = ρ sign(τcmd − τ) switches at every step of an
    implicit solver once it has caught up. The tanh form slews at ρ when
    the error is large and becomes a first-order lag of time constant T when
    it is small (|τcmd − τ| ≲ ρ T), so it is smooth and never slews faster
    than ρ.

    Parameters
    ----------
    rate : float
        Slew limit ρ [N m/s], > 0.
    T : float
        Small-signal time constant [s], > 0.
    name : str
        Block name.

    Returns
    -------
    control.NonlinearIOSystem
        As :func:`torque_lag`; params ``act_rate, act_T``.

    Raises
    ------
    ValueError
        If ``rate`` or ``T`` is not a finite number > 0.

    Examples
    --------
    >>> from nhcontrol.blocks import rate_limiter
    >>> act = rate_limiter(rate=50.0, T=1e-3)
    >>> act.output_labels, sorted(act.params)
    (['tau_act_r', 'tau_act_l'], ['act_T', 'act_rate'])

    A 10 N·m step slews at ρ; a 1 mN·m step (≪ ρ T) follows the lag
    (τcmd − τ)/T:

    >>> print(act.dynamics(0.0, [0.0, 0.0], [10.0, 1e-3, 0.0, 0.0]).round(3))
    [50.  1.]
    """
    names = ("act_rate", "act_T")
    validate = _positive_params("rate_limit", names)
    values = np.array([float(rate), float(T)])
    validate(values)
    kernels = BlockKernels(out=state_torque, rhs=rate_limit_rhs, params=names, feedthrough=False)
    return _block(kernels, ACTUATOR_OUTPUTS, dict(zip(names, values)), validate, name)


DRIVES = ("inversion", "current_loop")


def dc_motor(motor: DCMotorParameters | None = None, drive: str = "inversion",
             name: str = "actuator", **constants) -> ct.NonlinearIOSystem:
    r"""A geared DC motor per wheel, driven to the commanded torque.

    Armature circuit, back-EMF and gearbox, per wheel j (ϖj the wheel speed):

    .. math::

        L_a \frac{di_j}{dt} = V_j - R i_j - k_e N \varpi_j, \qquad
        \tau_{act,j} = \eta N k_t i_j

    The commanded current is :math:`i_{cmd,j} = \mathrm{sat}_{i_{max}}
    (\tau_{cmd,j} / (\eta N k_t))` and the voltage saturates at the supply,
    :math:`V_j = \mathrm{sat}_{V_{max}}(V^*_j)`. Two drives set :math:`V^*`:

    ``"inversion"`` (default): the static inversion of the steady armature
    equation, the drive of a PWM (voltage-mode) servo without a current
    sensor, as the XL430's PWM mode:

    .. math::

        V^*_j = R\, i_{cmd,j} + k_e N \varpi_j

    The current then follows its command with the electrical time constant
    :math:`L_a/R` (exactly, while the voltage does not saturate).

    ``"current_loop"``: a PI current (torque) loop with back-EMF feed-forward,
    gains :math:`K_p = L_a \omega_c`, :math:`K_i = R \omega_c` (the PI zero
    cancels the armature pole, so :math:`i/i_{cmd} = \omega_c/(s + \omega_c)`
    while unsaturated) and back-calculation anti-windup:

    .. math::

        V^*_j = K_p e_j + q_j + k_e N \varpi_j, \quad e_j = i_{cmd,j} - i_j, \quad
        \dot q_j = K_i e_j + \omega_c (V_j - V^*_j)

    In steady state both give the torque-speed line of the datasheet, once
    the voltage saturates: :math:`\tau = \tau_{stall}(1 - \varpi/\varpi_0)`
    with :math:`\tau_{stall} = \eta N k_t V_{max}/R` and
    :math:`\varpi_0 = V_{max}/(k_e N)`.

    Parameters
    ----------
    motor : DCMotorParameters, optional
        Default :data:`XL430_W250` (the TurtleBot3 Burger's motor); any of
        its fields may be overridden by keyword (``La=5e-3``).
    drive : {"inversion", "current_loop"}
        The voltage drive (see above).
    name : str
        Block name.
    **constants : float
        Overrides of ``motor``'s fields (``R, La, kt, ke, N, eta, V_max,
        i_max, wc``).

    Returns
    -------
    control.NonlinearIOSystem
        Inputs ``tau_r, tau_l, omega_r, omega_l``; outputs ``tau_act_r,
        tau_act_l``; states the armature currents ``i_r, i_l`` (and the PI
        integrators ``q_r, q_l``); params ``act_R, act_La, …, act_wc``.

    Raises
    ------
    ValueError
        For an unknown motor constant or drive, or a bad constant's value.

    Examples
    --------
    >>> import numpy as np
    >>> from nhcontrol.blocks import dc_motor
    >>> motor = dc_motor()
    >>> motor.state_labels, motor.output_labels
    (['i_r', 'i_l'], ['tau_act_r', 'tau_act_l'])
    >>> dc_motor(drive="current_loop", La=5e-3).state_labels
    ['i_r', 'i_l', 'q_r', 'q_l']

    The XL430's wheel torque per armature ampere, η N kt:

    >>> k = motor.params["act_eta"] * motor.params["act_N"] * motor.params["act_kt"]
    >>> round(k, 4)
    1.0769
    >>> print(motor.output(0.0, [0.1, 0.2], np.zeros(4)).round(4))
    [0.1077 0.2154]

    A 1 N·m command at rest: the inversion drive applies R i_cmd, so the
    current starts towards i_cmd = 1/k at the rate i_cmd R/La:

    >>> di = motor.dynamics(0.0, [0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
    >>> bool(np.isclose(di[0], (1 / k) / (motor.params["act_La"] / motor.params["act_R"])))
    True
    """
    motor = motor or XL430_W250
    unknown = sorted(set(constants) - set(MOTOR_NAMES))
    if unknown:
        raise ValueError(f"dc_motor has no parameter(s) {unknown}; its parameters: "
                         f"{', '.join(MOTOR_NAMES)}")
    motor = DCMotorParameters(**{**asdict(motor), **constants})
    if drive not in DRIVES:
        raise ValueError(f"dc_motor drive must be one of {', '.join(DRIVES)}, got {drive!r}")
    names = tuple(ACT_PREFIX + n for n in MOTOR_NAMES)
    validate = _motor_vector
    if drive == "inversion":
        rhs, states = motor_inversion_rhs, ("i_r", "i_l")
    else:
        rhs, states = motor_current_loop_rhs, ("i_r", "i_l", "q_r", "q_l")
    kernels = BlockKernels(out=motor_torque, rhs=rhs, params=names, feedthrough=False)
    return _block(kernels, states, motor.to_params(), validate, name)


def _motor_vector(p):
    return np.array([getattr(DCMotorParameters(*p), n) for n in MOTOR_NAMES])


def check_actuator(entry: ActuatorEntry, params: Mapping[str, Any] | None) -> dict:
    """The actuator's settings, defaults filled in, checked by building its block once.

    Raises
    ------
    ValueError
        For an unknown setting or a bad value, naming it.
    """
    params = dict(params or {})
    if entry.build is None:
        if params:
            raise ValueError(f"the {entry.name!r} actuator takes no parameters, got "
                             f"{sorted(params)}")
        return {}
    unknown = sorted(set(params) - set(entry.defaults))
    if unknown:
        raise ValueError(f"the {entry.name!r} actuator has no parameter(s) {unknown}; its "
                         f"parameters: {', '.join(entry.defaults)}")
    settings = {**entry.defaults, **params}
    entry.build(**settings)  # the factories check every value
    return settings


def actuator_block(entry: ActuatorEntry, params: Mapping[str, Any]):
    """The block of a checked actuator, or None for the ideal one."""
    return None if entry.build is None else entry.build(**params)


ACTUATORS.register(ActuatorEntry("ideal", build=None,
                                 help="the paper's: the commanded torque is applied at once"))
ACTUATORS.register(ActuatorEntry("lag", build=torque_lag, defaults=dict(T=0.01),
                                 help="first-order torque lag, time constant T [s]"))
ACTUATORS.register(ActuatorEntry("rate_limit", build=rate_limiter,
                                 defaults=dict(rate=50.0, T=1e-3),
                                 help="torque slew limit rate [N m/s], smoothed over T [s]"))
ACTUATORS.register(ActuatorEntry(
    "dc_motor", build=dc_motor,
    defaults=dict(drive="inversion", **asdict(XL430_W250)),
    help="geared DC motor per wheel (default the XL430-W250): back-EMF, supply and current "
         "limits; drive inversion or current_loop"))
