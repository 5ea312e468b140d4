"""The loop specification: the user's choices, resolved and checked once.

:func:`resolve` turns the arguments of :func:`nhcontrol.simulate` (names
from the registries, gains, uncertainty, disturbance, noise, sampling,
initial state and estimate) into one frozen :class:`LoopSpec`. Everything
downstream reads that object: :func:`nhcontrol.simulate.build` (the
python-control interconnect or the sampled-data loop), the fast path,
:func:`nhcontrol.montecarlo` and the command line. None of them re-derives
a setting from names, closures or dict keys.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, is_dataclass, replace
from typing import Any

import numpy as np

from .checks import number, pose, whole
from .checks import seed as check_seed
from .exceptions import ParameterError
from .registry import ACTUATORS, CONTROLLERS, ESTIMATORS, REFERENCES, SYSTEMS

__all__ = ["LoopSpec", "resolve", "given_settings", "LOOP_DEFAULTS", "DEFAULT_SAMPLE_TIME"]

#: Sample time of a sampled-data loop (EKF, measurement noise) unless given [s].
DEFAULT_SAMPLE_TIME = 1e-3
#: Encoder counts per wheel revolution when the odometry estimator needs encoders and
#: none are given: the 12-bit encoder of the TurtleBot3's XL430-W250 (docs/robots.md).
DEFAULT_ENCODER_COUNTS = 4096


@dataclass(frozen=True)
class LoopSpec:
    """One closed loop, fully specified.

    Attributes
    ----------
    system, reference, controller, estimator : registry entries
        :class:`~nhcontrol.registry.SystemEntry`, ``ReferenceEntry``,
        ``ControllerEntry``, ``EstimatorEntry``.
    path : Path
        What the reference block generates.
    kind : {"tracking", "posture"}
        Which of the paper's gain sets applies.
    gains : object
        The controller's gains (its own type), torque bound included.
    estimator_gains : dict or None
        The estimator's gains (None: it has none).
    true, nominal : parameter objects
        The plant's true parameters and the model the controller and
        estimator believe in.
    uncertainty : float or None
        true = nominal × (1 + uncertainty); None when ``true`` was given.
    disturbance : float
        Amplitude of τd = a sin 3t on both wheels [N·m].
    noise : float
        Standard deviation of the pose-measurement noise [m, m, rad].
    seed : int
        Seed of the measurement noise.
    sample_time : float or None
        The loop runs sampled at this period [s]; None: continuous time.
    x0 : tuple
        Initial pose (x [m], y [m], θ [rad]); the plant starts at rest.
    xhat0 : tuple or None
        Initial pose estimate (None for state feedback).
    t_final : float
        Horizon [s].
    actuator : ActuatorEntry or None
        Between the torque command and the plant (None: ideal, the paper's).
    actuator_params : dict
        The actuator's settings, defaults filled in (empty for the ideal one).
    robot : str or None
        The robot preset the settings came from (:mod:`nhcontrol.robots`).
    delay : int
        Computation delay of the digital controller in samples of
        ``sample_time`` (0: none; :func:`nhcontrol.blocks.delay.computation_delay`).
    pose_period, pose_latency, pose_dropout : float or None
        The pose sensor's own measurement period and latency [s] and the
        probability that a measurement is lost (None: the plain sensor, a
        measurement every sample; :func:`nhcontrol.blocks.sensors.pose_sensor`).
    encoder_counts : int or None
        Wheel encoders with this many counts per revolution (None: none;
        :func:`nhcontrol.blocks.sensors.encoders`).
    discretization : str or None
        The estimator's discrete-time form (``"zoh"``, ``"implicit"``,
        ``"rk4"``, ``"euler"``: :mod:`nhcontrol.blocks.estimators.discrete`);
        None: its continuous block stepped by RK4 (:func:`nhcontrol.sampled.sampled`).

    See Also
    --------
    resolve : the one way to make one from settings.

    Notes
    -----
    Frozen: :meth:`replace` returns a changed copy. Make it with
    :func:`resolve`, which checks every setting; :func:`nhcontrol.build`
    and :func:`nhcontrol.simulate` take one in place of settings.

    Examples
    --------
    >>> import nhcontrol
    >>> spec = nhcontrol.resolve("circle", estimator="hgo", t_final=0.5)
    >>> spec.reference.name, spec.estimator.name, spec.kind
    ('circle', 'hgo', 'tracking')
    >>> spec.gains.tau_max
    40.0
    >>> spec.replace(seed=3).seed
    3
    """

    system: Any
    reference: Any
    controller: Any
    estimator: Any
    path: Any
    kind: str
    gains: Any
    estimator_gains: dict | None
    true: Any
    nominal: Any
    uncertainty: float | None
    disturbance: float
    noise: float
    seed: int
    sample_time: float | None
    x0: tuple
    xhat0: tuple | None
    t_final: float
    actuator: Any = None
    actuator_params: dict = field(default_factory=dict)
    robot: str | None = None
    delay: int = 0
    pose_period: float | None = None
    pose_latency: float | None = None
    pose_dropout: float | None = None
    encoder_counts: int | None = None
    discretization: str | None = None

    @property
    def posture(self) -> bool:
        return self.kind == "posture"

    @property
    def sampled(self) -> bool:
        return self.sample_time is not None

    @property
    def scenario(self):
        """The reference's :class:`~nhcontrol.scenarios.Scenario`."""
        return self.reference.scenario

    def truth_params(self, true) -> dict[str, float]:
        """Block params that follow the true plant ``true`` (a Monte Carlo draw): the
        plant's own, since every other block sees the plant through its outputs."""
        return true.to_params("plant_")

    @property
    def model(self):
        """The system's model (``SystemEntry.model()``), whose normal-form primitive the
        blocks call (:mod:`nhcontrol.systems.model`); None where the system has none."""
        make = self.system.model
        return make() if make is not None else None

    def settings(self, params=None, loop=None) -> dict:
        """A JSON-able record of every setting (what ``summary.json`` stores).

        Parameters
        ----------
        params : dict, optional
            The run's ``params=`` overrides: recorded as ``params``, and, with
            the built ``loop`` (a ``control.InterconnectedSystem``), folded into
            the values they change (``gains``, ``tau_max``,
            ``estimator_gains``, ``true``): the record says what ran.
        """
        params = dict(params or {})
        gains = getattr(self.gains, "to_params", None)
        gains = gains("") if gains else repr(self.gains)
        true = dict(zip(self.true.to_params("").keys(), map(float, self.true.array)))
        est_gains = None if self.estimator_gains is None else dict(self.estimator_gains)
        if params and loop is not None:
            blocks = {b.name: b.params for b in loop.syslist}
            if isinstance(gains, dict):
                gains = _folded(gains, blocks.get("controller", {}), params)
            if est_gains:
                est_gains = _folded(est_gains, blocks.get("estimator", {}), params)
            true = _folded(true, blocks.get("plant", {}), params)
        tau_max = gains.get("tau_max") if isinstance(gains, dict) else None
        return dict(system=self.system.name, reference=self.reference.name, path=self.path.name,
                    controller=self.controller.name, estimator=self.estimator.name,
                    kind=self.kind, uncertainty=self.uncertainty, true=true,
                    nominal=dict(zip(self.nominal.to_params("").keys(),
                                     map(float, self.nominal.array))),
                    gains=gains, tau_max=tau_max, estimator_gains=est_gains, params=params,
                    disturbance=self.disturbance, noise=self.noise, seed=self.seed,
                    sample_time=self.sample_time, x0=list(self.x0),
                    xhat0=None if self.xhat0 is None else list(self.xhat0),
                    t_final=self.t_final,
                    actuator="ideal" if self.actuator is None else self.actuator.name,
                    actuator_params=dict(self.actuator_params), robot=self.robot,
                    delay=self.delay * self.sample_time if self.delay else 0.0,
                    pose_period=self.pose_period, pose_latency=self.pose_latency,
                    pose_dropout=self.pose_dropout, encoder_counts=self.encoder_counts,
                    discretization=self.discretization)

    @property
    def pose_sensor(self) -> bool:
        """The loop's sensor is :func:`~nhcontrol.blocks.sensors.pose_sensor` (its own timing)."""
        return any(v is not None for v in (self.pose_period, self.pose_latency,
                                           self.pose_dropout))

    def replace(self, **changes) -> LoopSpec:
        """A copy with some fields changed (not re-checked: use :func:`resolve` for user input)."""
        return replace(self, **changes)


def _folded(values: dict, block_params: Mapping, params: Mapping) -> dict:
    """``values`` (by bare name) with the overrides of the block whose params are
    ``block_params`` and hold them under one prefix (``bsmc_k1`` for ``k1``)."""
    prefix = _prefix(values, block_params)
    if prefix is None:
        return values
    return {n: float(params.get(prefix + n, v)) for n, v in values.items()}


def _prefix(names, block_params):
    """The prefix under which every one of ``names`` is in ``block_params`` (None: none)."""
    first = next(iter(names), None)
    if first is None:
        return None
    for key in block_params:
        if key.endswith(first):
            p = key[:-len(first)]
            if all(p + n in block_params for n in names):
                return p
    return None


def _number(name, value, ok, what):
    return number(name, value, ok, what)


def _nominal(system, nominal):
    """The model the controller and estimator believe in: the system's nominal parameters,
    an object of their kind, or a mapping that changes some of them by name."""
    base = system.nominal()
    if nominal is None:
        return base
    if isinstance(nominal, Mapping):
        return base.with_values(nominal)
    if type(nominal) is not type(base):
        raise ParameterError(f"nominal must be a {type(base).__name__} of the {system.name!r} "
                             f"system or a dict of its parameters "
                             f"({', '.join(base.to_params(''))}), got {type(nominal).__name__}")
    return nominal


def _reference_entry(reference):
    if isinstance(reference, str):
        return REFERENCES[reference], None
    if hasattr(reference, "pp"):  # a Path: a one-off reference with the circle's scenario
        return REFERENCES["posture" if reference.is_posture else "circle"], reference
    raise ValueError(f"reference must be a registered name ({', '.join(REFERENCES)}) or a "
                     f"Path, got {reference!r}")


def _not_applicable(estimator, **given):
    for name, value in given.items():
        if value is not None:
            why = "reads the plant state" if not estimator.measures else "has no " + name
            raise ValueError(f"{name} does not apply to the {estimator.name!r} estimator "
                             f"(it {why})")


#: The loop settings' defaults, stated once: :func:`resolve` fills in these for the
#: settings not given (None: not given), after a robot preset's; :func:`nhcontrol.simulate`,
#: :func:`nhcontrol.montecarlo` and the command line read them from here. A None here is
#: decided by the loop: the scenario's horizon, start and gains, the output-feedback
#: torque bound, no sampling, no sensor timing, the ideal actuator.
LOOP_DEFAULTS = dict(
    reference="circle", system="wmr", controller="bsmc", estimator="state",
    uncertainty=0.2,         # true = nominal x (1 + uncertainty)
    disturbance=True,        # tau_d = 5 sin 3t N m on both wheels
    noise=0.0, seed=0,       # pose-measurement noise std and its seed
    t_final=None, x0=None, xhat0=None,
    gains=None, estimator_gains=None, nominal=None, tau_max=None, eps=None,
    sample_time=None, delay=None, actuator=None, actuator_params=None, robot=None,
    pose_rate=None, pose_latency=None, pose_dropout=None, encoder_counts=None,
    discretization=None)


def resolve(reference=None, **settings) -> LoopSpec:
    """Resolve and check a loop's settings, the one path every run's settings take.

    Every setting is a keyword; None (or leaving it out) means "not given":
    a robot preset's value, else :data:`LOOP_DEFAULTS`'s, is used.

    Parameters
    ----------
    reference : str or Path, optional
        A registered reference or a Path (default ``"circle"``).
    system, controller, estimator : str, optional
        Registered names (defaults ``"wmr"``, ``"bsmc"``, ``"state"``).
    uncertainty : float or parameters, optional
        true = nominal x (1 + uncertainty) (default 0.2), or the true
        parameters themselves.
    disturbance : bool or float, optional
        tau_d = a sin 3t on both wheels: True (a = 5 N m, the default),
        False, or the amplitude a [N m].
    noise, seed : optional
        Pose-measurement noise std [m, m, rad] (default 0) and its seed (0).
    t_final, x0, xhat0 : optional
        Horizon [s], initial pose and pose estimate [m, m, rad] (default the
        scenario's).
    gains : gains object or dict, optional
        The controller's gains, or a dict of some of them by name
        (``{"k1": 2.0}``: the others the scenario's); the names are those of
        ``settings()["gains"]`` (``summary.json``).
    estimator_gains : dict, optional
        Some of the estimator's gains by name (``{"h11": 3.0}``), over its
        defaults for the scenario and ``eps``.
    nominal : parameters or dict, optional
        The model the controller and estimator believe in.
    tau_max : float, optional
        Per-wheel torque bound [N m] (``inf``: none); default none under
        state feedback and the system's or scenario's ``ofb_tau_max`` (40)
        under output feedback.
    eps : float, optional
        The HGOs' epsilon.
    sample_time : float, optional
        Run the loop sampled at this period [s].
    actuator : str, optional
        A registered actuator (:data:`nhcontrol.registry.ACTUATORS`):
        ``"ideal"`` (the default, the paper's: no block), ``"lag"``,
        ``"rate_limit"``, ``"dc_motor"``.
    actuator_params : dict, optional
        Its settings (``{"T": 0.02}`` for the lag; the fields of
        :class:`~nhcontrol.blocks.actuators.DCMotorParameters` and ``drive``
        for the DC motor); the others keep their defaults.
    robot : str, optional
        A robot preset (:func:`nhcontrol.robots.robot`): its parameters,
        gains, torque bound, actuator and (for ``"circle"`` and
        ``"posture"``) its own reference and start replace the defaults;
        every setting given here overrides them (the preset is a mapping merged
        under the settings given; None is not given).
    delay : float, optional
        Computation delay of the digital controller [s]: its torques reach
        the wheels this much later. A whole number of samples of
        ``sample_time``, which it needs.
    pose_rate, pose_latency, pose_dropout : float, optional
        The pose sensor's own rate [Hz] (its period a whole number of
        samples), latency [s] (whole samples) and the probability that a
        measurement is lost [0, 1); any of them makes the loop sampled
        (1 ms unless ``sample_time``) with
        :func:`~nhcontrol.blocks.sensors.pose_sensor`.
    encoder_counts : int, optional
        Wheel encoders with this many counts per revolution; an estimator
        that needs them (its entry's ``needs`` has ``"wheels"``, e.g.
        ``"odometry"``) reads them (default then :data:`DEFAULT_ENCODER_COUNTS`).
    discretization : str, optional
        The observer's discrete-time form in a sampled loop: ``"auto"`` (the
        recommended, the first of its entry's ``forms``: ``"zoh"`` for the
        HGOs, ``"implicit"`` for the STA) or one of its forms (``"zoh"``,
        ``"implicit"``, ``"rk4"``, ``"euler"``;
        :mod:`nhcontrol.blocks.estimators.discrete`). Default: the
        continuous block stepped by RK4, which ``"rk4"`` equals.

    Returns
    -------
    LoopSpec

    Raises
    ------
    ValueError
        For an unknown name (listing the registered ones), a value out of
        range (naming it), an unknown setting, or an option that does not
        apply to the run.

    See Also
    --------
    LoopSpec : what it returns.
    nhcontrol.simulate : runs the loop of these settings.

    Notes
    -----
    Every setting is one of the ``**settings`` keywords above; an unknown
    keyword is an error naming the known ones (:data:`LOOP_DEFAULTS`'
    keys).

    Examples
    --------
    >>> import nhcontrol
    >>> spec = nhcontrol.resolve()
    >>> spec.reference.name, spec.controller.name, spec.estimator.name
    ('circle', 'bsmc', 'state')
    >>> spec.uncertainty, spec.disturbance, spec.t_final
    (0.2, 5.0, 30.0)

    Output feedback bounds the torque; a gain is given by name:

    >>> spec = nhcontrol.resolve("posture", estimator="hgo", gains={"k1": 2.0})
    >>> spec.kind, spec.gains.k1, spec.gains.tau_max
    ('posture', 2.0, 40.0)

    A wrong name is one line that lists the registered ones:

    >>> nhcontrol.resolve(estimator="nope")
    Traceback (most recent call last):
    ...
    nhcontrol.exceptions.RegistryError: unknown estimator 'nope'; registered: ...
    """
    given = given_settings(reference=reference, **settings)
    robot = given.pop("robot", None)
    if robot is not None:
        from .robots import robot_settings  # the presets build on this module
        preset = robot_settings(robot, given.pop("reference", LOOP_DEFAULTS["reference"]),
                                given.get("estimator", LOOP_DEFAULTS["estimator"]))
        if "actuator" in given:  # the preset's motor settings belong to its own actuator
            preset.pop("actuator_params", None)
        if isinstance(given.get("gains"), Mapping) and is_dataclass(preset.get("gains")):
            given["gains"] = _with_gains(preset["gains"], given["gains"], "the robot's gains")
        given = {**preset, **given}
    spec = _resolve(**{**LOOP_DEFAULTS, **given, "robot": None})
    return spec if robot is None else spec.replace(robot=getattr(robot, "name", robot))


def given_settings(**settings) -> dict:
    """The loop settings given (not None), every name one of :data:`LOOP_DEFAULTS`'."""
    unknown = sorted(set(settings) - set(LOOP_DEFAULTS))
    if unknown:
        raise ValueError(f"unknown loop setting(s) {', '.join(map(repr, unknown))}; the "
                         f"settings: {', '.join(LOOP_DEFAULTS)}")
    return {k: v for k, v in settings.items() if v is not None}


def _resolve(*, reference, system, controller, estimator, uncertainty, disturbance, noise,
             seed, t_final, x0, xhat0, gains, estimator_gains, nominal, tau_max, eps,
             sample_time, delay, actuator, actuator_params, robot, pose_rate, pose_latency,
             pose_dropout, encoder_counts, discretization) -> LoopSpec:
    """:func:`resolve` with every setting filled in (:data:`LOOP_DEFAULTS`)."""
    sys_entry = SYSTEMS[system]
    ref_entry, path = _reference_entry(reference)
    path = path if path is not None else ref_entry.path()
    ctrl = CONTROLLERS[controller]
    est = ESTIMATORS[estimator]
    sc = ref_entry.scenario
    kind = "posture" if path.is_posture else "tracking"
    for what, entry in (("controller", ctrl), ("estimator", est)):
        own = [n for k, n in sys_entry.blocks if k == what]
        if own and entry.name not in own:  # the system replaces the registered blocks
            raise ValueError(f"the {sys_entry.name!r} system has no {entry.name!r} {what}; "
                             f"it has: {', '.join(own)}")
        missing = [n for n in getattr(entry, "needs", ()) if n not in sys_entry.provides]
        if missing:
            raise ValueError(f"the {entry.name!r} {what} needs {' and '.join(missing)}, which "
                             f"the {sys_entry.name!r} system does not provide (it provides: "
                             f"{', '.join(sys_entry.provides) or 'only its normal form'})")

    nominal = _nominal(sys_entry, nominal)
    if hasattr(uncertainty, "array"):  # the true parameters themselves
        true, unc = uncertainty, None
    else:
        unc = _number("uncertainty", uncertainty, lambda v: v > -1,
                      "a finite number > -1")
        true = nominal.scaled(1 + unc)
    noise = _number("noise", noise, lambda v: v >= 0,
                    "a finite standard deviation >= 0")
    if t_final is None:
        t_final = sc.t_final
    t_final = _number("t_final", t_final, lambda v: v > 0,
                      "a finite positive time [s]")
    if sample_time is not None:
        sample_time = _number("sample_time", sample_time, lambda v: v > 0,
                              "a finite positive time [s]")
        if sample_time > t_final:
            raise ValueError(f"sample_time = {sample_time:g} s is longer than the run, t_final = "
                             f"{t_final:g} s")
    if not est.measures:
        _not_applicable(est, xhat0=xhat0, eps=eps)
        if noise:
            raise ValueError(f"measurement noise needs an estimator that reads the measured "
                             f"pose; the {est.name!r} estimator passes the true state through")
    elif not est.uses_eps:
        _not_applicable(est, eps=eps)
    if eps is not None:
        eps = _number("eps", eps, lambda v: v > 0, "a finite number > 0")

    if gains is None or isinstance(gains, Mapping):
        gains = _with_gains(ctrl.gains(kind), gains or {}, f"the {ctrl.name!r} controller")
    gains = ctrl.coerce(gains)
    bounded = hasattr(gains, "tau_max")  # a gains dataclass with a torque bound
    if tau_max is None and est.measures and bounded and math.isinf(gains.tau_max):
        # bounded control under output feedback (Khalil), sized for the robot
        tau_max = sys_entry.ofb_tau_max or sc.ofb_tau_max
    if tau_max is not None:
        if not bounded:
            raise ValueError(f"tau_max does not apply to the {ctrl.name!r} controller: its "
                             f"gains have no tau_max")
        tau_max = number("tau_max", tau_max, lambda v: v > 0, "> 0 (inf: no bound) [N m]",
                         finite=False)
        gains = replace(gains, tau_max=tau_max)

    est_gains = est.gains(kind, eps) if est.gains is not None else None
    if estimator_gains is not None:
        est_gains = _with_estimator_gains(est, est_gains, estimator_gains)
    if est_gains is not None and est.validate is not None:
        est.validate(est_gains)
    pose0 = pose(sc.x0 if x0 is None else x0, "x0")
    hat0 = pose(sc.xhat0 if xhat0 is None else xhat0, "xhat0") if est.measures else None
    sensing = _sensing(est, pose_rate, pose_latency, pose_dropout, encoder_counts,
                       discretization)
    if est.discrete or noise or any(v is not None for v in sensing.values()):
        # the EKF is discrete time; noise is a sampled signal (constant over
        # cells), which a continuous solver would have to step through anyway;
        # the sensors and the observers' discrete forms live at the samples
        sample_time = DEFAULT_SAMPLE_TIME if sample_time is None else sample_time
    if sensing["pose_period"] and not _is_whole(sensing["pose_period"] / sample_time):
        raise ValueError(f"pose_rate = {pose_rate:g} Hz is not a whole number of samples of "
                         f"sample_time = {sample_time:g} s per measurement "
                         f"({sensing['pose_period'] / sample_time:.6g} samples)")
    if sensing["pose_latency"]:
        _whole_samples("pose_latency", sensing["pose_latency"], sample_time)
    samples = _delay_samples(delay, sample_time, t_final)
    if sample_time is not None:
        _whole_samples("t_final", t_final, sample_time)
    if sensing["pose_latency"] and sensing["pose_latency"] >= t_final:
        raise ValueError(f"pose_latency = {sensing['pose_latency']:g} s is not shorter than the "
                         f"run, t_final = {t_final:g} s: no measurement would arrive")
    amplitude = 5.0 if disturbance is True else 0.0 if disturbance is False else _number(
        "disturbance", disturbance, lambda v: v >= 0,
        "True, False or an amplitude >= 0 [N m]")
    act = ACTUATORS["ideal" if actuator is None else actuator]
    from .blocks.actuators import check_actuator  # blocks import this module
    act_params = check_actuator(act, actuator_params)
    return LoopSpec(system=sys_entry, reference=ref_entry, controller=ctrl, estimator=est,
                    path=path, kind=kind, gains=gains, estimator_gains=est_gains, true=true,
                    nominal=nominal, uncertainty=unc, disturbance=amplitude, noise=noise,
                    seed=check_seed(seed), sample_time=sample_time, x0=pose0, xhat0=hat0,
                    t_final=t_final, actuator=None if act.build is None else act,
                    actuator_params=act_params, delay=samples, **sensing)


def _sensing(est, pose_rate, pose_latency, pose_dropout, encoder_counts, discretization) -> dict:
    """The sensor and discretization settings of :func:`resolve`, checked."""
    out = dict(pose_period=None, pose_latency=None, pose_dropout=None,
               encoder_counts=None, discretization=None)
    given = {k: v for k, v in dict(pose_rate=pose_rate, pose_latency=pose_latency,
                                   pose_dropout=pose_dropout).items() if v is not None}
    if given and not est.measures:
        raise ValueError(f"{', '.join(given)} {'needs' if len(given) == 1 else 'need'} an "
                         f"estimator that reads the measured pose; "
                         f"the {est.name!r} estimator passes the true state through")
    if pose_rate is not None:
        out["pose_period"] = 1.0 / _number("pose_rate", pose_rate,
                                           lambda v: v > 0, "> 0 [Hz]")
    if pose_latency is not None:
        out["pose_latency"] = _number("pose_latency", pose_latency,
                                      lambda v: v >= 0, ">= 0 [s]")
    if pose_dropout is not None:
        out["pose_dropout"] = _number("pose_dropout", pose_dropout, lambda v: 0 <= v < 1,
                                      "a probability in [0, 1)")
    if encoder_counts is None and "wheels" in est.needs:
        encoder_counts = DEFAULT_ENCODER_COUNTS
    if encoder_counts is not None:
        out["encoder_counts"] = whole("encoder_counts", encoder_counts, 1, 2**31 - 1,
                                      "a whole number of counts per revolution >= 1")
    if discretization is not None:
        methods = tuple(est.forms)
        if not methods:
            with_forms = [n for n, e in ESTIMATORS.items() if e.forms]
            raise ValueError(f"the {est.name!r} estimator has no discrete-time forms "
                             f"(discretization applies to {', '.join(with_forms)})")
        if discretization not in ("auto", *methods):
            raise ValueError(f"discretization {discretization!r} does not apply to the "
                             f"{est.name!r} estimator; it has: auto, {', '.join(methods)}")
        out["discretization"] = methods[0] if discretization == "auto" else discretization
    return out


def _whole_samples(name, value, sample_time) -> int:
    """``value`` [s] in samples of ``sample_time``; a one-line error if not a whole number."""
    n = value / sample_time
    if not _is_whole(n):
        raise ValueError(f"{name} = {value:g} s is not a whole number of samples of "
                         f"sample_time = {sample_time:g} s ({n:.6g} samples)")
    return int(round(n))


def _is_whole(n: float) -> bool:
    return abs(n - round(n)) <= 1e-9 * max(1.0, abs(n))


def _delay_samples(delay, sample_time, t_final) -> int:
    """The computation delay in samples (0 for none); shorter than the run."""
    if delay is None:
        return 0
    delay = _number("delay", delay, lambda v: v >= 0, "a finite time >= 0 [s]")
    if delay == 0:
        return 0
    if delay >= t_final:
        raise ValueError(f"delay = {delay:g} s is not shorter than the run, t_final = "
                         f"{t_final:g} s: no torque would reach the wheels")
    if sample_time is None:
        raise ValueError("a computation delay needs a sampled-data loop: give sample_time "
                         "(the delay is a whole number of its samples)")
    return _whole_samples("delay", delay, sample_time)


def _real(what, name, value) -> float:
    """A gain's value: a real number (not a bool, a string or NaN)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ParameterError(f"{what} gain {name} must be a number, got {value!r}")
    if math.isnan(value):
        raise ParameterError(f"{what} gain {name} is NaN")
    return float(value)


def _with_gains(base, given: Mapping, what: str):
    """The gains ``base`` (a dataclass) with some replaced by name; None is not given."""
    if not given:
        return base
    if not is_dataclass(base):
        raise ParameterError(f"{what} takes no gains by name; give its gains object")
    names = [f.name for f in fields(base)]
    unknown = sorted(set(given) - set(names))
    if unknown:
        raise ParameterError(f"{what} has no gain(s) {', '.join(map(repr, unknown))}; its "
                             f"gains: {', '.join(names)}")
    return replace(base, **{k: _real(what, k, v) for k, v in given.items() if v is not None})


def _with_estimator_gains(est, base, given):
    what = f"the {est.name!r} estimator"
    if not isinstance(given, Mapping):
        raise ParameterError(f"estimator_gains must be a dict of {what}'s gains by name, got "
                             f"{type(given).__name__}")
    if base is None:
        if given:
            raise ParameterError(f"{what} has no gains; estimator_gains does not apply")
        return None
    unknown = sorted(set(given) - set(base))
    if unknown:
        raise ParameterError(f"{what} has no gain(s) {', '.join(map(repr, unknown))}; its "
                             f"gains: {', '.join(base)}")
    return {**base, **{k: _real(what, k, v) for k, v in given.items() if v is not None}}


def initial_state(loop, **given) -> np.ndarray:
    """A hand-wired loop's initial state from its blocks.

    Every block contributes its ``initial_state`` attribute (the estimators
    and the backstepping controller set one), or zeros; ``given`` overrides
    a block's by name, e.g. ``plant=[x, y, theta, 0, 0]``.

    Parameters
    ----------
    loop : control.InterconnectedSystem
        A closed loop whose blocks may carry an ``initial_state``.
    **given : array_like
        Initial states by block name.

    Returns
    -------
    ndarray
        In the order of ``loop.state_labels``.

    Raises
    ------
    ValueError
        A given state of the wrong size, or a name that is not a block of
        ``loop``.

    Examples
    --------
    >>> import nhcontrol
    >>> loop = nhcontrol.build("circle").loop
    >>> x0 = nhcontrol.initial_state(loop, plant=[0.3, 0.7, 0.0, 0.0, 0.0])
    >>> x0.shape == (loop.nstates,), x0[:3].tolist()
    (True, [0.3, 0.7, 0.0])
    """
    parts = []
    for block in loop.syslist:
        x = given.pop(block.name, None)
        if x is None:
            x = getattr(block, "initial_state", None)
        x = np.zeros(block.nstates) if x is None else np.asarray(x, float).ravel()
        if x.shape != (block.nstates,):
            raise ValueError(f"block {block.name!r} has {block.nstates} states, got an "
                             f"initial state of {x.size}")
        parts.append(x)
    if given:
        raise ValueError(f"no block named {sorted(given)} in the loop; blocks: "
                         f"{', '.join(b.name for b in loop.syslist)}")
    return np.concatenate(parts) if parts else np.zeros(0)
