"""One run of a built loop, on whichever path fits it; the one runner of the toolbox.

:func:`run` integrates a :class:`~nhcontrol.simulate.LoopSetup` (or a
compiled :class:`~nhcontrol.fast.FastLoop`) on the compiled path where every
block has kernels, python-control's otherwise, continuous or sampled, and
returns a :class:`Run`: the samples and how the run ended
(:class:`~nhcontrol.outcomes.Outcome`, with its
:class:`~nhcontrol.exceptions.SimulationError` when it failed). It raises
nothing for a run that fails: :func:`nhcontrol.simulate.run_loop` raises
that error, :func:`nhcontrol.montecarlo` records the outcome as a draw's row.

The four paths:

- compiled, continuous: :func:`nhcontrol.fast.integrate` (BDF) and
  :func:`~nhcontrol.fast.signals`;
- compiled, sampled: :func:`nhcontrol.fast.step_samples`;
- python-control, continuous: ``control.input_output_response`` with a
  ``solve_ivp`` method (LSODA by default), a terminal event on the box;
- python-control, sampled: the same, stepping the sampled-data loop
  (:mod:`nhcontrol.sampled`) one sample at a time.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import control as ct
import numpy as np

from .checks import method as check_method
from .checks import overrides, solver_options
from .exceptions import KernelError, SimulationError
from .fast import FastLoop, RunWatch, check_overrides, fast_loop, integrate, signals, step_samples
from .outcomes import Outcome, error, outcome
from .sampled import sample_grid

__all__ = ["run", "Run", "RUN_DEFAULTS"]

#: The run settings' defaults, stated once (:func:`nhcontrol.simulate` and
#: :func:`nhcontrol.montecarlo` read them): output step [s], method, the integrator's
#: tolerances and largest step [s], and the box |x|, |y| < bound [m] that ends a run.
RUN_DEFAULTS = dict(dt=0.01, method="auto", rtol=1e-6, atol=1e-8, max_step=0.01, bound=1e3)


@dataclass
class Run:
    """What :func:`run` returns: the samples, and how the run ended.

    Attributes
    ----------
    time : array
        The output times (the sample instants kept, for a sampled loop).
    outputs, states : array or None
        (outputs, times) and (states, times); None for a failed run unless
        ``partial`` was asked (then NaN where it had stopped; python-control's
        paths give NaN throughout).
    output_labels, state_labels : list of str
    outcome : Outcome
    t_stop : float
        When it stopped [s] (the horizon if it finished; NaN if not known).
    nfev : float
        Right-hand sides evaluated (RK4's four stages per substep for a
        sampled loop; NaN on python-control's paths).
    method : str
        ``"fast"``, ``"sampled-fast"``, ``"sampled"`` or the ``solve_ivp`` method.
    info : dict
        What the response records besides the settings (``fast_counts``).
    error : SimulationError or None
        The error of a failed run (its ``outcome``, ``t`` and ``state``).
    """

    time: np.ndarray
    outputs: np.ndarray | None
    states: np.ndarray | None
    output_labels: list
    state_labels: list
    outcome: Outcome
    t_stop: float
    nfev: float
    method: str
    info: dict = field(default_factory=dict)
    error: SimulationError | None = None

    @property
    def ok(self) -> bool:
        return self.outcome is Outcome.OK

    def check(self) -> Run:
        """This run, or its :class:`SimulationError` raised if it failed."""
        if self.error is not None:
            raise self.error
        return self

    def data(self) -> ct.TimeResponseData:
        """python-control's ``TimeResponseData`` of the samples."""
        return ct.TimeResponseData(self.time, self.outputs, self.states, None, issiso=False,
                                   output_labels=list(self.output_labels),
                                   state_labels=list(self.state_labels), return_x=True)


def _setting(name, value):
    return RUN_DEFAULTS[name] if value is None else value


def run(loop, timepts, *, method=None, rtol=None, atol=None, max_step=None, bound=None,
        params=None, max_wall=None, max_nfev=None, progress=None, partial=False) -> Run:
    """Run a built loop through ``timepts``; never raises for a run that fails.

    Parameters
    ----------
    loop : LoopSetup or FastLoop
        A built loop (:func:`nhcontrol.simulate.build`), or one already in
        compiled form (a Monte Carlo draw's: then nothing is checked again).
    timepts : array
        Output times, from 0.
    method : str, optional
        ``"auto"`` (default): compiled where every block has kernels,
        python-control's LSODA otherwise; ``"fast"``: compiled or the
        :class:`~nhcontrol.exceptions.KernelError` naming the block; a
        ``solve_ivp`` method: python-control.
    rtol, atol, max_step, bound : float, optional
        Tolerances, largest step [s], the box [m] (:data:`RUN_DEFAULTS`).
    params : dict, optional
        Overrides of the loop's params, checked by its blocks.
    max_wall : float, optional
        Wall-time budget [s].
    max_nfev : int, optional
        Right-hand-side budget of the compiled integrator.
    progress : bool, optional
        A progress bar for a long run (default: on a terminal, main thread).
    partial : bool
        Keep the outputs of a failed run (Monte Carlo traces).

    Returns
    -------
    Run
    """
    method = _setting("method", method)
    rtol, atol, max_step, bound = (_setting(n, v) for n, v in
                                   (("rtol", rtol), ("atol", atol), ("max_step", max_step),
                                    ("bound", bound)))
    if isinstance(loop, FastLoop):
        fl = loop.with_params(params) if params else loop
        return _compiled(fl, timepts, rtol, atol, max_step, bound, max_nfev, max_wall,
                         progress, partial)
    params = check_overrides(loop.loop, overrides(params))
    rtol, atol, max_step, bound = solver_options(rtol, atol, max_step, bound,
                                                 float(timepts[-1] - timepts[0]))
    method = check_method(method)
    if method in ("auto", "fast"):
        try:
            fl = fast_loop(loop, params)
        except KernelError:
            if method == "fast":
                raise
        else:
            return _compiled(fl, timepts, rtol, atol, max_step, bound, max_nfev, max_wall,
                             progress, partial)
    if loop.loop.isdtime(strict=True):
        return _python_sampled(loop, timepts, bound, params, max_wall, partial)
    return _python_continuous(loop, timepts, "LSODA" if method in ("auto", "fast") else method,
                              rtol, atol, max_step, bound, params, max_wall, partial)


def _compiled(fl, timepts, rtol, atol, max_step, bound, max_nfev, max_wall, progress, partial):
    if "dt" in fl.settings:
        return _compiled_sampled(fl, timepts, bound, max_wall, progress, partial)
    t = np.ascontiguousarray(timepts, dtype=float)
    states, status, t_stop, counts = integrate(fl, t, rtol, atol, max_step, bound,
                                               max_nfev=max_nfev, max_wall=max_wall,
                                               progress=progress)
    what, err = outcome(status), None
    if what.failed:
        k = max(int(np.searchsorted(t, t_stop, side="right")) - 1, 0)
        err = error(what, t_stop, t[-1], states[k], fl.state_labels, bound=bound,
                    nfev=int(counts[0]), max_wall=max_wall or 0.0)
    out = signals(fl, t, states) if partial or not what.failed else None
    return Run(t, out, states.T, list(fl.output_labels), list(fl.state_labels), what,
               float(t_stop), counts[0], "fast", dict(fast_counts=[int(c) for c in counts]),
               err)


def _compiled_sampled(fl, timepts, bound, max_wall, progress, partial):
    steps, keep = sample_grid(timepts, fl.settings["dt"])
    per_sample = 4 * fl.settings["substeps"]  # right-hand sides: RK4's four stages a substep
    labels = list(fl.output_labels), list(fl.state_labels)
    try:
        states, out, bad, spent = step_samples(fl, steps, bound, max_wall, progress)
    except (ValueError, ZeroDivisionError) as exc:  # a kernel refusing overflowed values
        return _failed(steps[keep], *labels, error(Outcome.OVERFLOW, detail=exc),
                       "sampled-fast")
    what, err, t_stop, n = Outcome.OK, None, float(steps[-1]), steps.size
    if spent:
        n = int(np.argmax(np.isnan(states[:, 0])))
        what, t_stop = Outcome.WALL_SPENT, float(steps[n])
        err = error(what, t_stop, steps[-1], states[max(n - 1, 0)], fl.state_labels,
                    max_wall=max_wall)
    elif bad >= 0:
        what, t_stop, n = _diverged(states[bad]), float(steps[bad]), bad
        err = error(what, t_stop, steps[-1], states[max(bad - 1, 0)], fl.state_labels,
                    bound=bound)
    keep_out = partial or not what.failed
    return Run(steps[keep], out[:, keep] if keep_out else None, states[keep].T, *labels, what,
               t_stop, per_sample * n, "sampled-fast", {}, err)


def _diverged(state) -> Outcome:
    """A sample beyond the box (a finite state), or NaN."""
    return Outcome.LEFT_BOX if np.all(np.isfinite(state)) else Outcome.NAN


def _failed(time, output_labels, state_labels, err, method) -> Run:
    """A run of python-control's that left no samples: NaN throughout."""
    return Run(time, np.full((len(output_labels), len(time)), np.nan),
               np.full((len(state_labels), len(time)), np.nan), output_labels, state_labels,
               err.outcome, np.nan if err.t is None else err.t, np.nan, method, {}, err)


class _WallSpent(Exception):
    """Raised from the solver's event function (or a sampled step) to end a run."""


def _python_continuous(setup, timepts, method, rtol, atol, max_step, bound, params, max_wall,
                       partial):
    loop = setup.loop
    labels = list(loop.output_labels), list(loop.state_labels)
    last = {"t": 0.0, "x": setup.x0}
    watch = RunWatch(timepts[0], timepts[-1], max_wall, None)
    t_end = float(timepts[-1])

    def escaped(t, x):  # terminal event: position leaves the box, or NaN; called every step
        last["t"], last["x"] = t, x
        if watch(t):
            raise _WallSpent
        size = max(abs(x[0]), abs(x[1]))
        return bound - size if math.isfinite(size) else -1.0
    escaped.terminal = True

    def failed(what, **fields):
        return _failed(np.asarray(timepts, float), *labels,
                       error(what, last["t"], t_end, last["x"], loop.state_labels, **fields),
                       method)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # LSODA's own chatter; we report below
        try:
            resp = ct.input_output_response(
                loop, timepts, 0, setup.x0, params=params, solve_ivp_method=method,
                solve_ivp_kwargs=dict(rtol=rtol, atol=atol, max_step=max_step, events=escaped))
        except RuntimeError as exc:
            return failed(Outcome.SOLVER_FAILED, detail=exc)
        except _WallSpent:
            return failed(Outcome.WALL_SPENT, max_wall=max_wall)
        finally:
            watch.close()
    if resp.time[-1] < timepts[-1] - 1e-9:
        return failed(_diverged(last["x"]), bound=bound)
    if not np.all(np.isfinite(resp.states)):
        k = int(np.argmax(~np.all(np.isfinite(resp.states), axis=0)))
        last["t"], last["x"] = float(resp.time[k]), resp.states[:, k]
        return failed(Outcome.NAN)
    return Run(resp.time, resp.outputs, resp.states, *labels, Outcome.OK, t_end, np.nan,
               method)


def _python_sampled(setup, timepts, bound, params, max_wall, partial):
    """Step the sampled-data loop at its period; keep the samples on ``timepts``."""
    loop, Ts = setup.loop, setup.loop.dt
    labels = list(loop.output_labels), list(loop.state_labels)
    steps, keep = sample_grid(timepts, Ts)
    watch, step = RunWatch(0.0, steps[-1], max_wall, None), loop._rhs

    def watched(t, x, u):
        if watch(t):
            raise _WallSpent(t, x)
        return step(t, x, u)

    # python-control (0.10) steps a discrete system by one sys._rhs(t, x, u) call a
    # sample: the one place to watch a sampled run (tests/test_limits.py checks it)
    loop._rhs = watched
    with np.errstate(all="ignore"):
        try:
            resp = ct.input_output_response(loop, steps, 0, setup.x0, params=params)
        except ValueError as exc:  # a kernel refusing overflowed values mid-run
            return _failed(steps[keep], *labels, error(Outcome.OVERFLOW, detail=exc),
                           "sampled")
        except _WallSpent as spent:
            t, x = spent.args
            return _failed(steps[keep], *labels,
                           error(Outcome.WALL_SPENT, t, steps[-1], x, loop.state_labels,
                                 max_wall=max_wall), "sampled")
        finally:
            del loop._rhs
            watch.close()
    bad = ~np.all(np.isfinite(resp.states), axis=0) | (
        np.max(np.abs(resp.states[:2]), axis=0) > bound)
    if bad.any():
        k = int(np.argmax(bad))
        what = _diverged(resp.states[:, k])
        return _failed(steps[keep], *labels,
                       error(what, steps[k], steps[-1], resp.states[:, max(k - 1, 0)],
                             loop.state_labels, bound=bound), "sampled")
    return Run(steps[keep], resp.outputs[:, keep], resp.states[:, keep], *labels, Outcome.OK,
               float(steps[-1]), np.nan, "sampled")
