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

from dataclasses import dataclass

import control as ct
import numpy as np

from .blocks.actuators import APPLIED_TORQUE
from .blocks.delay import COMPUTED_TORQUE, computation_delay
from .blocks.disturbance import disturbance_source
from .blocks.estimators.discrete import form_of
from .blocks.references import reference_generator
from .blocks.sensors import encoders, pose_sensor, sensor, wheel_angles
from .checks import check_memory as _check_memory
from .checks import method as check_method
from .checks import output_times, overrides, pose, solver_options
from .loop import closed_loop
from .registry import CONTROLLERS, ESTIMATORS
from .response import closed_loop_response
from .run import RUN_DEFAULTS, run
from .sampled import sampled
from .spec import DEFAULT_SAMPLE_TIME, LoopSpec, given_settings, initial_state, resolve

__all__ = ["check_memory", "simulate", "build", "run_loop", "LoopSetup", "CONTROLLERS",
           "ESTIMATORS"]


@dataclass
class LoopSetup:
    """What :func:`build` made: the loop, its initial state and the specification it came from.

    Parameters
    ----------
    loop : control.InterconnectedSystem
        The closed loop of the specification's blocks.
    x0 : ndarray
        Its initial state, in the order of ``loop.state_labels``.
    spec : LoopSpec
        The resolved settings the loop was built from.

    See Also
    --------
    build : makes one.
    run_loop : runs one.

    Examples
    --------
    >>> import nhcontrol
    >>> setup = nhcontrol.build("circle", t_final=0.5)
    >>> [block.name for block in setup.loop.syslist][:3]
    ['plant', 'disturbance', 'reference']
    >>> setup.x0.shape == (setup.loop.nstates,), setup.spec.t_final
    (True, 0.5)
    """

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

    **kwargs
        The settings of :func:`nhcontrol.spec.resolve` (``estimator``,
        ``t_final``, …), when ``reference`` is not a LoopSpec.

    Returns
    -------
    LoopSetup
        The loop, its initial state and the specification.

    Raises
    ------
    ValueError
        A bad setting (as for :func:`nhcontrol.spec.resolve`), or settings
        given with a resolved LoopSpec.

    See Also
    --------
    run_loop : integrates the loop built.
    simulate : build and run in one call.

    Examples
    --------
    >>> import nhcontrol
    >>> setup = nhcontrol.build("circle", estimator="hgo", t_final=0.5)
    >>> [block.name for block in setup.loop.syslist]
    ['plant', 'disturbance', 'reference', 'sensor', 'estimator', 'controller']
    >>> setup.loop.state_labels[:3]
    ['plant_x', 'plant_y', 'plant_theta']

    A resolved specification builds the same loop:

    >>> spec = nhcontrol.resolve("circle", estimator="hgo", t_final=0.5)
    >>> nhcontrol.build(spec).loop.nstates == setup.loop.nstates
    True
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


def simulate(reference=None, *, dt=None, method=None, rtol=None, atol=None, max_step=None,
             bound=None, params=None, **settings):
    """Simulate a closed loop of registered blocks.

    Parameters
    ----------
    reference : str, Path or LoopSpec, optional
        A registered reference (:data:`nhcontrol.REFERENCES`: ``"circle"``,
        the default, ``"lemniscate"``, ``"posture"``, and any you register),
        a Path, or a resolved :class:`~nhcontrol.spec.LoopSpec` (then no
        further ``settings``).
    dt : float, optional
        Output sample time [s] (default 0.01; :data:`nhcontrol.run.RUN_DEFAULTS`).
    method : str, optional
        ``"auto"`` (default): the same loop compiled (:mod:`nhcontrol.fast`,
        BDF, same tolerances) where every block has kernels, python-control
        otherwise (LSODA; the sampled-data loop stepped per sample);
        ``"fast"``: compiled or an error naming the block without kernels;
        or a ``scipy.integrate.solve_ivp`` method for python-control.
        ``resp.params["method"]`` says which ran.
    rtol, atol, max_step : float, optional
        Integrator tolerances and largest step [s], on either path
        (defaults 1e-6, 1e-8, 0.01).
    bound : float, optional
        The run stops with :class:`SimulationError` when the position leaves
        the box |x|, |y| < ``bound`` m (default 1000).
    params : dict, optional
        Overrides of the blocks' params (``plant_m``, ``bsmc_k1``, …),
        checked by the blocks on either path; ``resp.params`` records them
        (``"params"``) and the gains and parameters they changed.

    **settings
        The loop: ``system``, ``controller``, ``estimator``,
        ``uncertainty``, ``disturbance``, ``noise``, ``seed``, ``t_final``,
        ``x0``, ``xhat0``, ``gains``, ``estimator_gains``, ``nominal``,
        ``tau_max``, ``eps``, ``sample_time``, ``delay``, ``actuator``,
        ``actuator_params``, ``robot``, ``pose_rate``, ``pose_latency``,
        ``pose_dropout``, ``encoder_counts``, ``discretization``: each
        described in :func:`nhcontrol.spec.resolve`, which checks them; a
        setting left out or None takes :data:`nhcontrol.spec.LOOP_DEFAULTS`'
        value (or the robot preset's). Estimators: ``"state"`` feeds the
        true state back; ``"hgo"``, ``"ehgo"``, ``"sta"`` are observers of
        the measured pose; ``"ekf"`` runs in a sampled-data loop. Under output
        feedback the controller's torque is bounded (``tau_max``, 40 N·m by
        default; ``resp.params["tau_max"]`` says which bound ran).

    Returns
    -------
    control.TimeResponseData
        Outputs: the loop's signals (``x, y, theta, x_ref, …, tau_r, tau_l``,
        the estimates and the controller's diagnostics) plus the true ``v``
        and ``omega``; ``resp.params`` holds the settings
        (:meth:`~nhcontrol.spec.LoopSpec.settings`).

    Raises
    ------
    ValueError
        A bad setting (:class:`~nhcontrol.exceptions.RegistryError` for an
        unknown name, :class:`~nhcontrol.exceptions.ParameterError` for a
        bad override or gain), named.
    SimulationError
        If the run diverges, produces NaN or the solver fails; its
        ``outcome`` (:class:`~nhcontrol.outcomes.Outcome`), ``t`` and
        ``state`` say why, when and where.

    See Also
    --------
    nhcontrol.spec.resolve : the settings, checked.
    build, run_loop : the two steps of a run, separately.
    nhcontrol.montecarlo : many runs of uncertain plants.

    Notes
    -----
    The compiled path and python-control's integrate the same loop at the
    same tolerances; ``resp.params["method"]`` says which one ran
    (``"fast"`` for the compiled one). The first compiled run of a loop
    compiles its kernels (tens of seconds, once: they are cached).

    Examples
    --------
    The paper's circle under state feedback, for half a second:

    >>> import nhcontrol
    >>> resp = nhcontrol.simulate("circle", t_final=0.5)
    >>> resp.params["method"], resp.params["estimator"]
    ('fast', 'state')
    >>> float(resp.time[-1]), resp.output_labels[:3]
    (0.5, ['x', 'y', 'theta'])
    >>> print(f"x(0.5) = {resp.outputs[0, -1]:.2f} m")
    x(0.5) = 0.9... m

    Output feedback through the high-gain observer bounds the torque:

    >>> resp = nhcontrol.simulate(estimator="hgo", t_final=0.5, dt=0.05)
    >>> resp.params["tau_max"], len(resp.time)
    (40.0, 11)

    A run that leaves the box raises, with the outcome and the time:

    >>> try:
    ...     nhcontrol.simulate(t_final=0.5, bound=0.9)
    ... except nhcontrol.SimulationError as exc:
    ...     print(exc.outcome.label, round(exc.t, 2))
    position left the box 0.1
    """
    spec = loop_spec(reference, settings)
    timepts = output_times(spec.t_final, RUN_DEFAULTS["dt"] if dt is None else dt)
    # checked before the blocks (a sensor's noise table, a delay line) allocate anything
    run = run_options(method, rtol, atol, max_step, bound, spec, params)
    step = min(timepts[1], spec.sample_time or timepts[1])
    _samples_fit(spec.t_final, step, _MIN_WIDTH)
    setup = build(spec)
    check_memory(setup, spec.t_final, step)
    return run_loop(setup, timepts, **run)


def loop_spec(reference, settings: dict) -> LoopSpec:
    """A :class:`LoopSpec` given, or resolved from a reference and settings (:func:`resolve`)."""
    if isinstance(reference, LoopSpec):
        given = given_settings(**settings)
        if given:
            raise ValueError(f"a resolved LoopSpec takes no further settings "
                             f"({', '.join(given)}); resolve them into it")
        return reference
    return resolve(reference, **settings)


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
    d = RUN_DEFAULTS
    rtol, atol, max_step, bound = solver_options(
        d["rtol"] if rtol is None else rtol, d["atol"] if atol is None else atol,
        d["max_step"] if max_step is None else max_step, d["bound"] if bound is None else bound,
        spec.t_final)
    for name, p in (("x0", spec.x0), ("xhat0", spec.xhat0)):
        if p is not None:
            pose(p, name, bound)
    return dict(method=check_method(d["method"] if method is None else method), rtol=rtol,
                atol=atol, max_step=max_step, bound=bound, params=overrides(params))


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


def run_loop(setup: LoopSetup, timepts, method=None, rtol=None, atol=None, max_step=None,
             bound=None, params=None, max_wall=None):
    """Integrate ``setup.loop`` (:func:`nhcontrol.run.run`); raise if it failed; add ``v, omega``.

    ``method``: ``"auto"`` runs the compiled path where every block has
    kernels, python-control's LSODA otherwise; ``"fast"`` insists on the
    compiled path (the error names a block without kernels); any ``solve_ivp``
    method runs python-control. ``resp.params`` says which one ran
    (``"method"``). ``params`` overrides the loop's params on either path,
    checked by the blocks, and recorded in ``resp.params``. ``max_wall`` [s]
    ends a run with a ``SimulationError`` once spent (checked between the
    compiled path's chunks and python-control's steps or samples). A run
    longer than a second shows a progress bar on a terminal. The defaults:
    :data:`nhcontrol.run.RUN_DEFAULTS`.

    Parameters
    ----------
    setup : LoopSetup
        What :func:`build` made.
    timepts : array_like
        Output times [s], increasing from 0.
    method : str, optional
        ``"auto"`` (default), ``"fast"`` or a ``solve_ivp`` method (above).
    rtol, atol, max_step : float, optional
        Integrator tolerances and largest step [s] (defaults 1e-6, 1e-8, 0.01).
    bound : float, optional
        The run stops when the position leaves the box |x|, |y| < ``bound``
        m (default 1000).
    params : dict, optional
        Overrides of the blocks' params (``plant_m``, ``bsmc_k1``, …).
    max_wall : float, optional
        Wall-time budget [s] (default none).

    Returns
    -------
    nhcontrol.response.ClosedLoopResponse
        As for :func:`simulate`: the loop's outputs plus ``v, omega``, and
        ``resp.params`` (settings, ``method`` and the solver's counts).

    Raises
    ------
    SimulationError
        The run's error (:mod:`nhcontrol.outcomes`).
    ValueError
        A bad option or override, named.

    See Also
    --------
    build : makes ``setup``.
    simulate : build and run in one call.

    Examples
    --------
    >>> import numpy as np
    >>> import nhcontrol
    >>> setup = nhcontrol.build("circle", estimator="hgo", t_final=0.5)
    >>> resp = nhcontrol.run_loop(setup, np.linspace(0, 0.5, 51))
    >>> resp.params["method"], resp.params["estimator"], resp.time.shape
    ('fast', 'hgo', (51,))
    >>> "v" in resp.output_labels and "omega" in resp.output_labels
    True
    """
    ran = run(setup, timepts, method=method, rtol=rtol, atol=atol, max_step=max_step,
              bound=bound, params=params, max_wall=max_wall).check()
    return closed_loop_response(ran.data(), setup, dict(method=ran.method, **ran.info),
                                params=overrides(params))


def _run_sampled(setup, timepts, bound, params=None, max_wall=None):
    """The sampled-data loop stepped by python-control (the compiled path's reference)."""
    return run_loop(setup, timepts, method="LSODA", bound=bound, params=params,
                    max_wall=max_wall)
