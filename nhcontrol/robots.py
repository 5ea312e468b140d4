"""Presets of real, commercially available differential-drive robots.

A :class:`Robot` holds a robot's physical parameters (mapped to the
paper's :class:`~nhcontrol.systems.wmr.WMRParameters`), its wheel motors
(:class:`~nhcontrol.blocks.actuators.DCMotorParameters`), the BSMC and HGO
gains derived for it, its torque bound, controller rate and pose noise, and
scenarios it can drive. Every number's source, and the derivation of those
that must be derived, is in ``docs/robots.md``.

.. code-block:: python

    import nhcontrol
    from nhcontrol.robots import robot

    tb3 = robot("turtlebot3_burger")
    resp = nhcontrol.simulate("circle", robot="turtlebot3_burger", estimator="hgo")

The gains rule (``docs/robots.md``, "Gains"): the BSMC inverts the nominal
decoupling matrix, so its closed loop in normal-form coordinates does not
depend on the robot's mass, inertia or size; only its speed does. The
paper's gains are time-scaled by one factor λ (k1, k3, k4, δ and the
boundary layers μ by λ, the switching gains γ by λ², the HGO's ε by 1/λ, so
the observer stays as much faster than the controller as in the paper),
with λ the largest value of a grid for which the state-feedback run of the
preset's scenario keeps every wheel below 80 % of the motor's no-load speed
(``tests/test_robots.py`` checks it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from .blocks.actuators import XL430_W250, DCMotorParameters
from .blocks.bsmc import POSTURE_GAINS, TRACKING_GAINS, BSMCGains
from .blocks.references import circle
from .exceptions import RegistryError
from .systems.wmr import WMRParameters

__all__ = ["Robot", "ROBOTS", "robot", "robot_settings", "time_scaled_gains",
           "SPEED_MARGIN"]

#: Fraction of the no-load wheel speed a preset's state-feedback run may reach.
SPEED_MARGIN = 0.8
#: The paper's HGO ε (Section 8).
PAPER_EPS = 0.01


def time_scaled_gains(gains: BSMCGains, lam: float, tau_max: float) -> BSMCGains:
    """The BSMC gains of a closed loop ``lam`` times as fast (normal-form units).

    Gains with units 1/s (k1, k3, k4, δ) and the boundary layers μ (units of
    s1, s2: a velocity) scale with λ, the switching gains γ (an
    acceleration) with λ²; a1, a2 are ratios.
    """
    return replace(gains, k1=gains.k1 * lam, k3=gains.k3 * lam, k4=gains.k4 * lam,
                   delta=gains.delta * lam, mu1=gains.mu1 * lam, mu2=gains.mu2 * lam,
                   gamma1=gains.gamma1 * lam ** 2, gamma2=gains.gamma2 * lam ** 2,
                   tau_max=tau_max)


@dataclass(frozen=True)
class Robot:
    """A real robot: parameters, motors, gains and the scenarios it can drive.

    Attributes
    ----------
    name, description : str
    params : WMRParameters
        Mass, inertia about the axle mid-point, wheel radius, half-track,
        centre-of-mass offset behind the axle.
    motor : DCMotorParameters
        One wheel's motor and gearbox.
    drive : {"inversion", "current_loop"}
        How the torque command drives the motor (:func:`~nhcontrol.blocks.actuators.dc_motor`).
    lam_tracking, lam_posture : float
        Time-scale factors of the gains (module docstring).
    tau_max : float
        Per-wheel torque bound of the controller [N m]: the motor's stall torque.
    sample_time : float
        Controller period [s].
    noise : float
        Pose-measurement noise, standard deviation [m, m, rad].
    max_speed, max_turn_rate : float
        The manufacturer's limits [m/s], [rad/s].
    circle_radius, circle_speed : float
        The preset's circle [m], [m/s].
    circle_x0, circle_xhat0, posture_x0, posture_xhat0 : tuple
        Start poses and initial estimates (x [m], y [m], θ [rad]).
    circle_t_final, posture_t_final : float
        Horizons [s].
    sources : dict
        Where each number comes from (short form; ``docs/robots.md`` in full).

    See Also
    --------
    robot : a preset by name.

    Notes
    -----
    The controller's gains are the paper's, slowed by ``lam_tracking`` or
    ``lam_posture`` (:meth:`gains`); the HGO's ε is slowed with them
    (:meth:`eps`). :meth:`settings` gives the arguments of
    :func:`nhcontrol.resolve` (and :func:`nhcontrol.simulate`) of a run.

    Examples
    --------
    >>> import nhcontrol
    >>> burger = nhcontrol.robot("turtlebot3_burger")
    >>> burger.params.r, burger.tau_max
    (0.033, 1.4)
    >>> burger.eps("tracking")
    0.04
    >>> sorted(burger.settings("circle"))[:4]
    ['actuator', 'actuator_params', 'disturbance', 'estimator']
    """

    name: str
    description: str
    params: WMRParameters
    motor: DCMotorParameters
    lam_tracking: float
    lam_posture: float
    tau_max: float
    sample_time: float
    noise: float
    max_speed: float
    max_turn_rate: float
    circle_radius: float
    circle_speed: float
    circle_x0: tuple
    circle_xhat0: tuple
    posture_x0: tuple
    posture_xhat0: tuple
    circle_t_final: float
    posture_t_final: float
    drive: str = "inversion"
    sources: dict = field(default_factory=dict, compare=False)

    def gains(self, kind: str) -> BSMCGains:
        """The preset's BSMC gains for ``"tracking"`` or ``"posture"``."""
        if kind == "posture":
            return time_scaled_gains(POSTURE_GAINS, self.lam_posture, self.tau_max)
        return time_scaled_gains(TRACKING_GAINS, self.lam_tracking, self.tau_max)

    def eps(self, kind: str) -> float:
        """The HGO's ε: the paper's, slowed with the controller (ε / λ)."""
        return PAPER_EPS / (self.lam_posture if kind == "posture" else self.lam_tracking)

    def disturbance(self, kind: str) -> float:
        """Amplitude of τd = a sin 3t per wheel [N m], covered by γ2 as in the paper.

        The paper's γ2 = 100 is twice the disturbance's forward channel
        2 P4 a = 50; the preset keeps that margin: a = γ2 / (4 P4).
        """
        return self.gains(kind).gamma2 / (4.0 * self.params.P4)

    @property
    def actuator_params(self) -> dict:
        """Settings of the ``"dc_motor"`` actuator for this robot's motors."""
        return dict(drive=self.drive, **{k: getattr(self.motor, k) for k in
                                         ("R", "La", "kt", "ke", "N", "eta", "V_max",
                                          "i_max", "wc")})

    def circle_path(self):
        """The preset's circle: radius and speed within the robot's limits."""
        return circle(radius=self.circle_radius, rate=self.circle_speed / self.circle_radius)

    def settings(self, reference="circle", estimator="state") -> dict:
        """The :func:`nhcontrol.spec.resolve` arguments of this robot's run of ``reference``."""
        kind = "posture" if reference == "posture" else "tracking"
        out = dict(nominal=self.params, gains=self.gains(kind), tau_max=self.tau_max,
                   disturbance=self.disturbance(kind), actuator="dc_motor",
                   actuator_params=self.actuator_params, estimator=estimator)
        if reference == "posture":
            out.update(reference="posture", x0=self.posture_x0, t_final=self.posture_t_final)
            hat0 = self.posture_xhat0
        elif reference == "circle":
            out.update(reference=self.circle_path(), x0=self.circle_x0,
                       t_final=self.circle_t_final)
            hat0 = self.circle_xhat0
        else:  # another reference keeps its own path and scenario
            out["reference"] = reference
            hat0 = None
        from .registry import ESTIMATORS
        entry = ESTIMATORS[estimator]
        if entry.measures and hat0 is not None:
            out["xhat0"] = hat0
        if entry.uses_eps:
            out["eps"] = self.eps(kind)
        return out


def _turtlebot3_burger() -> Robot:
    # Every number: docs/robots.md, with its source. [e-Manual spec] = ROBOTIS
    # TurtleBot3 e-Manual, Specifications; [OpenCR] = the TurtleBot3 Burger
    # firmware, turtlebot3_burger.h (ROBOTIS-GIT/OpenCR); [Gazebo] = ROBOTIS'
    # turtlebot3_simulations model.sdf of the Burger.
    mass = 1.0               # kg, with SBC, battery and sensors [e-Manual spec]
    length, width = 0.138, 0.178  # m, footprint L x W [e-Manual spec]
    com_behind_axle = 0.032  # m, base_link inertial pose x = -0.032 [Gazebo]
    # Not published: a uniform slab of the footprint about its centre, moved
    # to the axle mid-point (parallel axes): I = m (L² + W²)/12 + m d².
    inertia = mass * (length ** 2 + width ** 2) / 12 + mass * com_behind_axle ** 2
    params = WMRParameters(r=0.033,        # m, WHEEL_RADIUS [OpenCR]
                           m=mass,
                           L=0.160 / 2,    # m, WHEEL_SEPARATION / 2 [OpenCR]
                           d=com_behind_axle, I=inertia)
    return Robot(
        name="turtlebot3_burger",
        description="ROBOTIS TurtleBot3 Burger, two DYNAMIXEL XL430-W250 wheel servos",
        params=params, motor=XL430_W250,
        lam_tracking=0.25, lam_posture=0.25,  # the gains rule, docs/robots.md
        tau_max=XL430_W250.stall_torque,       # 1.4 N m at 11.1 V [e-Manual appendix]
        sample_time=1e-3,                      # our choice, docs/robots.md
        noise=1e-3,                            # 1 mm motion capture, docs/robots.md
        max_speed=0.22, max_turn_rate=2.84,    # [e-Manual spec], [OpenCR]
        circle_radius=0.5, circle_speed=0.1,
        circle_x0=(0.4, 0.1, math.radians(60)), circle_xhat0=(0.35, 0.05, math.radians(65)),
        posture_x0=(0.2, 0.2, math.radians(90)), posture_xhat0=(0.15, 0.15, math.radians(80)),
        circle_t_final=60.0, posture_t_final=40.0,
        sources={"r, L": "OpenCR firmware turtlebot3_burger.h",
                 "m, max_speed, max_turn_rate": "TurtleBot3 e-Manual, Specifications",
                 "d": "turtlebot3_simulations model.sdf (base inertial pose)",
                 "I": "derived: uniform footprint slab + parallel axes",
                 "motor": "TurtleBot3 e-Manual, Appendix DYNAMIXEL (XL430-W250)"})


#: The presets by name (functions: a preset is built when first asked for).
ROBOTS = {"turtlebot3_burger": _turtlebot3_burger}


def robot(name: str) -> Robot:
    """The robot preset ``name``.

    Parameters
    ----------
    name : str
        A key of :data:`ROBOTS`: ``"turtlebot3_burger"``.

    Returns
    -------
    Robot
        Its parameters, motors, gains and scenarios, built when asked for.

    Raises
    ------
    RegistryError
        An unknown name; the message lists the presets.

    See Also
    --------
    Robot.settings : the settings of a run of the preset.

    Examples
    --------
    >>> import nhcontrol
    >>> burger = nhcontrol.robot("turtlebot3_burger")
    >>> burger.name, burger.max_speed
    ('turtlebot3_burger', 0.22)

    A run of the preset takes its name (``nhcontrol.simulate(robot=...)``);
    its settings:

    >>> spec = nhcontrol.resolve(robot="turtlebot3_burger", t_final=0.5)
    >>> spec.actuator.name, spec.t_final
    ('dc_motor', 0.5)
    """
    try:
        return ROBOTS[name]()
    except (KeyError, TypeError):
        raise RegistryError(f"unknown robot {name!r}; presets: {', '.join(ROBOTS)}") from None


def robot_settings(name, reference="circle", estimator="state") -> dict:
    """:meth:`Robot.settings` of a preset given by name or as a :class:`Robot`."""
    preset = name if isinstance(name, Robot) else robot(name)
    return preset.settings(reference, estimator)
