"""Run a closed loop: the scenario's blocks, python-control's solver, checks.

:func:`build` makes the blocks and the interconnected loop; :func:`simulate`
runs it with ``control.input_output_response`` and returns python-control's
``TimeResponseData`` with named signals.

Solver: LSODA by default. The loop is stiff where it matters (the HGO's
poles sit near −100 ± 141j and −300 ± 141j rad/s for ε = 0.01; inside a
boundary layer the sliding term has slope γ/μ = 1000 s⁻¹) and non-stiff
elsewhere; LSODA switches between Adams and BDF by itself. ``max_step``
keeps the solver from stepping over the 3 rad/s disturbance and the
reference's features.
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass

import control as ct
import numpy as np

from .blocks.actuators import APPLIED_TORQUE
from .blocks.delay import COMPUTED_TORQUE, computation_delay
from .blocks.estimators.discrete import form_of
from .blocks.disturbance import disturbance_source
from .blocks.references import reference_generator
from .blocks.sensors import encoders, pose_sensor, sensor, wheel_angles
from .exceptions import KernelError, SimulationError
from .fast import RunWatch, check_overrides, run_fast, run_fast_sampled
from .loop import closed_loop
from .registry import CONTROLLERS, ESTIMATORS
from .sampled import diverged_error, overflow_error, sample_grid, sampled, wall_spent_error
from .checks import check_memory as _check_memory, method as check_method, output_times
from .checks import overrides, pose, solver_options
from .spec import DEFAULT_SAMPLE_TIME, LoopSpec, initial_state, resolve
from .response import closed_loop_response, describe_state

__all__ = ["check_memory", "simulate", "build", "run_loop", "LoopSetup", "CONTROLLERS", "ESTIMATORS"]


@dataclass
class LoopSetup:
    """What :func:`build` made: the loop, its initial state and the specification it came from."""

    loop: ct.InterconnectedSystem
    x0: np.ndarray
    spec: LoopSpec

    @property
    def true_params(self):
        return self.spec.true

    @property
    def nominal(self):
        return self.spec.nominal

    @property
    def gains(self):
        return self.spec.gains

    @property
    def settings(self) -> dict:
        return self.spec.settings()


def _block(spec: LoopSpec, kind: str, entry):
    """The block of a registry entry, or the system's own for it (a derived normal form)."""
    build = spec.system.blocks.get((kind, entry.name), entry.build)
    return build(spec)


def blocks_of(spec: LoopSpec) -> dict:
    """The loop's blocks by role (the keywords of :func:`nhcontrol.loop.closed_loop`)."""
    blocks = dict(plant=spec.system.plant(spec.true), reference=reference_generator(spec.path),
                  disturbance=disturbance_source(amplitude=spec.disturbance),
                  controller=_block(spec, "controller", spec.controller),
                  estimator=_estimator(spec))
    if spec.estimator.measures:
        blocks["sensor"] = _sensor(spec, "meas_fresh" in blocks["estimator"].input_labels)
    if spec.encoder_counts is not None:  # the wheel angles, read by encoders at the samples
        blocks["others"] = [wheel_angles(), encoders(spec.encoder_counts, spec.sample_time)]
    if spec.delay:  # the torques computed at t_k reach the wheels (and observers) later
        blocks["delay"] = computation_delay(spec.delay, spec.sample_time)
        ctrl = blocks["controller"]
        ctrl.update_names(outputs=[COMPUTED_TORQUE.get(n, n) for n in ctrl.output_labels])
    if spec.actuator is not None:  # the plant reads the applied torques, not the command
        blocks["actuator"] = spec.actuator.build(**spec.actuator_params)
        plant = blocks["plant"]
        plant.update_names(inputs=[APPLIED_TORQUE.get(n, n) for n in plant.input_labels])
    return blocks


def _estimator(spec: LoopSpec):
    """The estimator block, or its discrete-time form (``spec.discretization``)."""
    if spec.discretization is None:
        return _block(spec, "estimator", spec.estimator)
    return form_of(spec.estimator)(spec, spec.sample_time, spec.discretization)


def _sensor(spec: LoopSpec, fresh: bool):
    """The plain pose sensor, or the one with its own timing when asked for or read.

    An estimator that reads ``meas_fresh`` (a discrete form, odometry) needs
    the timed sensor, which at its defaults measures every sample as the
    plain one does.
    """
    Ts = spec.sample_time or DEFAULT_SAMPLE_TIME
    if not (spec.pose_sensor or fresh):
        return sensor(noise_std=spec.noise, seed=spec.seed, Ts=Ts, t_final=spec.t_final)
    return pose_sensor(Ts, period=spec.pose_period, latency=spec.pose_latency or 0.0,
                       noise_std=spec.noise, dropout=spec.pose_dropout or 0.0, seed=spec.seed,
                       t_final=spec.t_final, pose0=spec.xhat0)


def build(reference: LoopSpec | str = "circle", **kwargs) -> LoopSetup:
    """Blocks, closed loop and initial state of a loop specification.

    Parameters
    ----------
    reference : LoopSpec, str or Path
        A resolved specification, or a reference: then ``reference`` and
        ``kwargs`` are the arguments of :func:`nhcontrol.spec.resolve`
        (those of :func:`simulate`).

    Returns
    -------
    LoopSetup
    """
    spec = reference
    if not isinstance(spec, LoopSpec):
        spec = resolve(reference, **kwargs)
    elif kwargs:
        raise ValueError("build(spec) takes no further settings; resolve them into the spec")
    if spec.controller.check is not None:
        spec.controller.check(spec)
    blocks = blocks_of(spec)
    if spec.sampled:
        # python-control interconnects only blocks of one time base: the
        # sampled-data loop holds every input over Ts and integrates each
        # continuous block's own dynamics by RK4 (nhcontrol.sampled)
        blocks = {k: [sampled(o, spec.sample_time) for o in b] if k == "others" else
                  sampled(b, spec.sample_time) for k, b in blocks.items()}
    loop = closed_loop(**blocks)
    x_init = _initial_state(loop, spec)
    return LoopSetup(loop, x_init, spec)


def _initial_state(loop, spec):
    return initial_state(loop, plant=spec.system.initial_state(spec.x0, spec.true))


def simulate(reference="circle", controller="bsmc", estimator="state", uncertainty=0.2,
             disturbance=True, noise=0.0, t_final=None, x0=None, xhat0=None, seed=0,
             gains=None, nominal=None, tau_max=None, eps=None, sample_time=None, dt=0.01,
             method="auto", rtol=1e-6, atol=1e-8, max_step=0.01, bound=1e3, system="wmr",
             params=None, actuator=None, actuator_params=None, robot=None, delay=None,
             pose_rate=None, pose_latency=None, pose_dropout=None, encoder_counts=None,
             discretization=None):
    """Simulate a closed loop of registered blocks.

    Parameters
    ----------
    reference : str or Path
        A registered reference (:data:`nhcontrol.REFERENCES`: ``"circle"``,
        ``"lemniscate"``, ``"posture"``, and any you register) or a Path;
        ``"posture"`` stabilizes the pose (0, 0, 0).
    controller : str
        A registered controller (:data:`nhcontrol.CONTROLLERS`: ``"bsmc"``,
        ``"backstepping"``, …).
    estimator : str
        A registered estimator (:data:`nhcontrol.ESTIMATORS`): ``"state"``
        feeds the true state back; ``"hgo"`` the full-order high-gain
        observer driven by the measured pose; ``"ehgo"`` the extended HGO
        (the same gains plus a disturbance estimate per channel); ``"sta"``
        the super-twisting observer; ``"ekf"`` the filterpy extended Kalman
        filter, in a sampled-data loop.
    uncertainty : float or WMRParameters
        True parameters = nominal × (1 + uncertainty) (the paper: ±0.2), or
        the true parameters themselves.
    disturbance : bool
        Apply τd = [5 sin 3t, 5 sin 3t] N·m.
    noise : float
        Standard deviation of white noise on the measured pose (needs an
        observer).
    t_final : float, optional
        Horizon [s]; default the scenario's (30 circle, 160 lemniscate, 10 posture).
    x0, xhat0 : (x, y, theta), optional
        Initial pose and initial pose estimate [m, m, rad].
    seed : int
        Seed of the measurement noise.
    gains : BSMCGains, optional
        Controller gains (default: the scenario's).
    tau_max : float, optional
        Per-wheel torque bound [N·m] (Khalil's globally bounded control);
        default none under state feedback and the scenario's ``ofb_tau_max``
        (40 N·m) under output feedback, against observer peaking;
        ``math.inf`` switches it off.
    eps : float, optional
        HGO (and extended HGO) ε (default the paper's 0.01).
    sample_time : float, optional
        Run the whole loop sampled at this period [s] (zero-order hold, RK4
        on each block's own dynamics); the EKF and runs with measurement
        noise always run sampled, default 1 ms. Default: the continuous-time
        loop.
    dt : float
        Output sample time [s].
    method : str
        ``"auto"`` (default): the same loop compiled (:mod:`nhcontrol.fast`,
        BDF, same tolerances) where every block has kernels and the loop is
        continuous, python-control's LSODA otherwise; ``"fast"``: compiled
        or an error naming the block without kernels; or a
        ``scipy.integrate.solve_ivp`` method for python-control.
        ``resp.params["method"]`` says which ran.
    rtol, atol, max_step : float
        Integrator tolerances and largest step [s], on either path.
    bound : float
        The run stops with :class:`SimulationError` when the position leaves
        the box |x|, |y| < ``bound`` m.
    system : str
        A registered system of the class (:data:`nhcontrol.SYSTEMS`).
    params : dict, optional
        Overrides of the blocks' params (``plant_m``, ``bsmc_k1``, …),
        checked by the blocks on either path.
    actuator, actuator_params, robot
        The actuator between the torque command and the wheels, and a robot
        preset: see :func:`nhcontrol.spec.resolve`.
    delay : float, optional
        Computation delay of the sampled controller [s], a whole number of
        samples of ``sample_time`` (see :func:`nhcontrol.spec.resolve`).
    pose_rate, pose_latency, pose_dropout, encoder_counts, discretization
        The pose sensor's rate [Hz], latency [s] and dropout probability,
        wheel encoders (counts per revolution) and the observer's
        discrete-time form: see :func:`nhcontrol.spec.resolve` and
        ``docs/sensors.md``.

    Returns
    -------
    control.TimeResponseData
        Outputs: the loop's signals (``x, y, theta, x_ref, …, tau_r, tau_l``,
        the estimates and the controller's diagnostics) plus the true ``v``
        and ``omega``; ``resp.params`` holds the settings.

    Raises
    ------
    ValueError
        A bad setting (:class:`~nhcontrol.exceptions.RegistryError` for an
        unknown name, :class:`~nhcontrol.exceptions.ParameterError` for a
        bad override), named.
    SimulationError
        If the run diverges, produces NaN or the solver fails; the message
        says when and in which state.
    """
    spec = resolve(reference, controller, estimator, uncertainty, disturbance, noise, t_final,
                   x0, xhat0, seed, gains, nominal, tau_max, eps, sample_time, system,
                   actuator=actuator, actuator_params=actuator_params, robot=robot,
                   delay=delay, pose_rate=pose_rate, pose_latency=pose_latency,
                   pose_dropout=pose_dropout, encoder_counts=encoder_counts,
                   discretization=discretization)
    timepts = output_times(spec.t_final, dt)
    # checked before the blocks (a sensor's noise table, a delay line) allocate anything
    run = run_options(method, rtol, atol, max_step, bound, spec, params)
    step = min(timepts[1], spec.sample_time or timepts[1])
    _samples_fit(spec.t_final, step, _MIN_WIDTH)
    setup = build(spec)
    check_memory(setup, spec.t_final, step)
    return run_loop(setup, timepts, **run)


_COPIES = 4  # states and outputs, as solved, as a response, and once more as a table


def run_options(method, rtol, atol, max_step, bound, spec: LoopSpec, params=None) -> dict:
    """The run settings of :func:`run_loop`, checked against the loop ``spec``.

    Raises
    ------
    ValueError
        A method that is not one, a tolerance, step limit or bound out of
        range (:func:`nhcontrol.checks.solver_options`), an initial pose
        outside the box, or ``params`` that are not a dict of numbers.
    """
    rtol, atol, max_step, bound = solver_options(rtol, atol, max_step, bound, spec.t_final)
    for name, p in (("x0", spec.x0), ("xhat0", spec.xhat0)):
        if p is not None:
            pose(p, name, bound)
    return dict(method=check_method(method), rtol=rtol, atol=atol, max_step=max_step,
                bound=bound, params=overrides(params))


#: Fewer signals than any loop records: the check before the build never refuses a run
#: that the exact one after it would take.
_MIN_WIDTH = 16


def check_memory(setup: LoopSetup, t_final: float, dt: float) -> float:
    """The memory a run's samples take [bytes]; a ``ValueError`` beyond the budget.

    Samples every ``dt`` (the output step, or the sample time of a sampled
    loop if shorter) of every state and output, held about four times over
    (budget: :func:`nhcontrol.checks.memory_budget`).
    """
    return _samples_fit(t_final, dt, setup.loop.nstates + setup.loop.noutputs)


def _samples_fit(t_final: float, dt: float, width: int) -> float:
    samples = t_final / dt + 1
    return _check_memory(samples * width * 8.0 * _COPIES,
                         f"t_final = {t_final:g} s at a step of {dt:g} s is {samples:.3g} "
                         f"samples of {width} signals", "shorten t_final or raise dt")


def run_loop(setup: LoopSetup, timepts, method="auto", rtol=1e-6, atol=1e-8, max_step=0.01,
             bound=1e3, params=None, max_wall=None):
    """Integrate ``setup.loop``; watch for divergence; add true ``v, omega``.

    ``method``: ``"auto"`` runs the compiled path where every block has
    kernels and the loop is continuous, python-control's LSODA otherwise;
    ``"fast"`` insists on the compiled path (the error names a block without
    kernels); any ``solve_ivp`` method runs python-control. ``resp.params``
    says which one ran (``"method"``). ``params`` overrides the loop's
    params on either path, checked by the blocks. ``max_wall`` [s] ends a
    run with a ``SimulationError`` once spent (checked between the compiled
    path's chunks and python-control's steps or samples). A run longer than
    a second shows a progress bar on a terminal.
    """
    params = check_overrides(setup.loop, overrides(params))
    rtol, atol, max_step, bound = solver_options(rtol, atol, max_step, bound,
                                                 float(timepts[-1] - timepts[0]))
    method = check_method(method)
    sampled = setup.loop.isdtime(strict=True)
    if method in ("auto", "fast"):
        try:
            if sampled:
                return run_fast_sampled(setup, timepts, bound=bound, params=params,
                                        max_wall=max_wall)
            return run_fast(setup, timepts, rtol=rtol, atol=atol, max_step=max_step,
                            bound=bound, params=params, max_wall=max_wall)
        except KernelError:
            if method == "fast":
                raise
    if sampled:
        return _run_sampled(setup, timepts, bound, params, max_wall)
    method = "LSODA" if method == "auto" else method
    last = {"t": 0.0, "x": setup.x0}
    watch = RunWatch(timepts[0], timepts[-1], max_wall, None)

    def escaped(t, x):  # terminal event: position leaves the box, or NaN; called every step
        last["t"], last["x"] = t, x
        if watch(t):
            raise _WallSpent
        size = max(abs(x[0]), abs(x[1]))
        return bound - size if math.isfinite(size) else -1.0
    escaped.terminal = True

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # LSODA's own chatter; we report below
        try:
            resp = ct.input_output_response(
                setup.loop, timepts, 0, setup.x0, params=params, solve_ivp_method=method,
                solve_ivp_kwargs=dict(rtol=rtol, atol=atol, max_step=max_step, events=escaped))
        except RuntimeError as exc:
            raise SimulationError(f"solver failed near t = {last['t']:.4g} s in state "
                                  f"{_describe(setup, last['x'])}: {exc}") from None
        except _WallSpent:
            where = f"t = {last['t']:.4g} s; state {_describe(setup, last['x'])}"
            raise SimulationError(f"wall-time budget of {max_wall:g} s spent at {where}") from None
        finally:
            watch.close()
    t_end = resp.time[-1]
    if t_end < timepts[-1] - 1e-9:
        raise SimulationError(f"run diverged at t = {last['t']:.4g} s: position left the "
                              f"{bound:g} m box; state {_describe(setup, last['x'])}")
    if not np.all(np.isfinite(resp.states)):
        k = np.argmax(~np.all(np.isfinite(resp.states), axis=0))
        raise SimulationError(f"NaN in the state at t = {resp.time[k]:.4g} s")
    return closed_loop_response(resp, setup, dict(method=method))


class _WallSpent(Exception):
    """Raised from the solver's event function to end a python-control run."""


def _run_sampled(setup, timepts, bound, params=None, max_wall=None):
    """Step the sampled-data loop at its period; keep the samples on ``timepts``."""
    loop, Ts = setup.loop, setup.loop.dt
    steps, keep = sample_grid(timepts, Ts)
    watch, step = RunWatch(0.0, steps[-1], max_wall, None), loop._rhs

    def watched(t, x, u):
        if watch(t):
            raise _WallSpent(t)
        return step(t, x, u)

    # python-control (0.10) steps a discrete system by one sys._rhs(t, x, u) call a
    # sample: the one place to watch a sampled run (tests/test_limits.py checks it)
    loop._rhs = watched
    with np.errstate(all="ignore"):
        try:
            resp = ct.input_output_response(loop, steps, 0, setup.x0, params=params)
        except ValueError as exc:  # a kernel refusing overflowed values mid-run
            raise overflow_error(exc) from None
        except _WallSpent as spent:
            raise wall_spent_error(max_wall, spent.args[0]) from None
        finally:
            del loop._rhs
            watch.close()
    bad = ~np.all(np.isfinite(resp.states), axis=0) | (
        np.max(np.abs(resp.states[:2]), axis=0) > bound)
    if bad.any():
        k = int(np.argmax(bad))
        raise diverged_error(steps[k], bound, loop.state_labels, resp.states[:, max(k - 1, 0)])
    resp = ct.TimeResponseData(steps[keep], resp.outputs[:, keep], resp.states[:, keep], None,
                               issiso=False, output_labels=resp.output_labels,
                               state_labels=resp.state_labels)
    return closed_loop_response(resp, setup, dict(method="sampled"))


def _describe(setup, x):
    return describe_state(setup.loop.state_labels, x)
