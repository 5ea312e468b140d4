"""Monte Carlo robustness: random true parameters and disturbance phase on the fast path.

Draw ``i`` of a study with seed ``s`` uses its own random stream,
``SeedSequence(s, spawn_key=(i,))`` (what ``SeedSequence(s).spawn(n)[i]``
gives): each true physical parameter uniform within ±F of nominal
(the nominal parameters' ``sample``), then the disturbance phase uniform in
[0, 2π). A draw's numbers depend on (seed, i) only, and every draw runs the
same compiled code from the same inputs, so the table does not depend on
how the draws are chunked or which executor runs them: on one machine it is
bit-for-bit the same. Another CPU may round differently in the last bit,
which the adaptive integrator turns into differences at the level of its
tolerance, not more: the loop is contracting.

Draws run in chunks (``chunk_size`` draws per task) on any
``concurrent.futures.Executor``: by default a thread pool with one thread per
core (the compiled integrator releases the GIL), or a process pool, or
dask.distributed's ``Client.get_executor()``. A task carries plain arrays
(:class:`~nhcontrol.fast.FastLoop`), so it pickles to worker processes.

A loop with a block that has no compiled kernels (a system derived with
sympy, a user's Python block) runs on python-control instead, each draw's
parameters given as ``params`` overrides: the same table, much slower, and on
threads only (its blocks do not pickle).

Finished work is kept. A draw that fails is one row with its ``status``
(:class:`nhcontrol.outcomes.Outcome`: the step size collapsed, the position left the
box, NaN in the state, the work budget spent, a block that failed, an exception, a
dead worker) and its metric
columns NaN; the summary's ``failures`` gives each failed draw's cause in
words. A chunk whose task fails as a whole (a process worker that dies) is
run once more, on the same executor or, if that broke, in a fresh process;
if it fails again its draws are recorded as failed. ``draws.csv`` has the
same columns whatever the outcome.

The files (:meth:`MonteCarloResult.write`) are one result set
(:func:`nhcontrol.io.result_set`): ``draws.csv`` (one row per draw, the
columns of :attr:`MonteCarloResult.table`), ``summary.json``, the envelope
PNGs and, when asked, ``traces.npz`` (NumPy's NPZ, read with ``np.load``):
``t`` (coarse times [s]), ``draw`` (indices), ``signals`` (the names of the
traces: x [m], y [m], position error [m], heading error [rad]), ``traces``
(draws × signals × times, NaN where a draw stopped) and ``reference``
(x_ref, y_ref [m] on ``t``).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from concurrent.futures import (
    BrokenExecutor,
    Executor,
    ProcessPoolExecutor,
    ThreadPoolExecutor,
    as_completed,
)
from contextlib import nullcontext
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from .checks import check_memory, number, output_times, pose, solver_options, whole
from .checks import overrides as check_params
from .checks import seed as check_seed
from .exceptions import KernelError, ParameterError
from .fast import FastLoop, check_overrides, fast_loop, integrate, signals, step_samples
from .io import _fault_point, atomic_path, result_set
from .metrics import metrics
from .outcomes import LABELS, Outcome
from .response import versions
from .run import RUN_DEFAULTS, run
from .simulate import build
from .spec import resolve
from .systems.wmr import WMRParameters

__all__ = ["montecarlo", "MonteCarloResult", "draw_parameters", "noise_seed_of", "draw_tasks",
           "run_chunk", "run_tasks", "ChunkTask", "ChunkResult", "PERCENTILES"]

#: Percentiles reported in the summary.
PERCENTILES = (0, 5, 25, 50, 75, 95, 100)
#: Outcome columns: 1 if the draw did not finish, its :class:`~nhcontrol.outcomes.Outcome`
#: code, the time it stopped [s], the solver's right-hand sides.
STATUS_COLUMNS = ("diverged", "status", "t_stop", "nfev")
#: The stored traces (``traces.npz`` and :attr:`MonteCarloResult.traces`).
TRACE_SIGNALS = ("x", "y", "position_error", "heading_error")


def draw_parameters(seed: int, index: int, uncertainty: float,
                    nominal=None) -> tuple[np.ndarray, float]:
    """True parameters (``[r, m, L, d, I]`` for the WMR) and disturbance phase of draw ``index``."""
    true, phase = _draw(seed, index, uncertainty, nominal or WMRParameters())
    return true.array, phase


def _draw(seed, index, uncertainty, nominal):
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(index,)))
    true = nominal.sample(rng, uncertainty)
    return true, float(rng.uniform(0.0, 2.0 * math.pi))


@dataclass(frozen=True)
class ChunkTask:
    """Everything a worker needs for a run of draws (plain, picklable values).

    Made by :func:`draw_tasks`, run by :func:`run_chunk`: the one unit of work of
    :func:`montecarlo` and of the tuner's :func:`nhcontrol.tuning.evaluate`.
    """

    base: FastLoop
    indices: np.ndarray
    plants: np.ndarray
    phases: np.ndarray
    #: The system's parameter names, in the order of ``plants``' columns.
    parameter_names: tuple
    #: Loop params each draw sets: the true plant's, and those that follow it.
    override_names: tuple
    overrides: np.ndarray
    timepts: np.ndarray
    tolerances: tuple
    transient: float
    trace_stride: int
    #: The study's own ``params=`` overrides (a loop on python-control; compiled: in ``base``).
    params: dict = field(default_factory=dict)
    #: With ``noise_per_draw``: each draw's noise seed, and per noisy block of ``base``
    #: (its index, its named params' count, its table for a seed).
    noise_seeds: np.ndarray | None = None
    reseed: tuple = ()
    #: Keep each draw's traces (:data:`TRACE_SIGNALS` every ``trace_stride`` output
    #: samples) in :attr:`ChunkResult.traces`. False: none are kept (the traces are
    #: ``(draws, 4, 0)``, empty) and a failed run's outputs are not even computed.
    keep_traces: bool = True
    #: None, or ``extra_columns(outputs) -> dict``, called on each draw that finished
    #: with its outputs (output name -> array on ``timepts``); what it returns joins the
    #: draw's row after the metrics. It travels with the task, so it must pickle for a
    #: process or cluster executor: a module-level function, or a ``functools.partial``
    #: of one with picklable arguments.
    extra_columns: Callable[[dict], dict] | None = None


@dataclass
class ChunkResult:
    """Per draw of a chunk: table row values and traces on the coarse grid."""

    indices: np.ndarray
    rows: list
    #: (draws, 4 signals, coarse times): x, y, position error, heading error; (draws, 4, 0)
    #: when the task keeps no traces.
    traces: np.ndarray


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def noise_seed_of(seed: int, index: int) -> int:
    """Draw ``index``'s noise seed under ``noise_per_draw`` (a study's noise root ``seed``)."""
    return int(np.random.SeedSequence(seed, spawn_key=(index, 1)).generate_state(1)[0])


def _reseeded(task: ChunkTask, noise_seed) -> FastLoop:
    """``task.base`` with the noise tables of ``noise_seed`` (itself without one)."""
    if noise_seed is None:
        return task.base
    values = list(task.base.param_values)
    for i, named, table_for_seed in task.reseed:
        values[i] = np.concatenate([values[i][:named], table_for_seed(int(noise_seed))])
    return replace(task.base, param_values=tuple(values))


def _one_draw(task: ChunkTask, plant: np.ndarray, phase: float, overrides: np.ndarray,
              noise_seed=None):
    """Simulate one draw (:func:`nhcontrol.run.run`); its row (outcome, metrics of
    :mod:`nhcontrol.metrics`, the task's ``extra_columns``) and traces."""
    params = {**task.params, **dict(zip(task.override_names, overrides)), "dist_phase": phase}
    rtol, atol, max_step, bound = task.tolerances
    compiled = isinstance(task.base, FastLoop)
    ran = run(_reseeded(task, noise_seed), task.timepts, method=None if compiled else "LSODA",
              rtol=rtol, atol=atol, max_step=max_step, bound=bound, params=params, progress=False,
              partial=task.keep_traces)
    sig, labels = ran.outputs, ran.output_labels  # the plant's include the true v, omega
    row = _outcome(ran.outcome, ran.t_stop, ran.nfev)
    if ran.ok:
        resp = SimpleNamespace(time=task.timepts, output_labels=labels, outputs=sig)
        row.update(metrics(resp, transient=task.transient))
        if task.extra_columns is not None:
            row.update(task.extra_columns(dict(zip(labels, sig))))
    else:
        row["cause"] = f"{ran.outcome.label} at t = {ran.t_stop:.4g} s"
    if not task.keep_traces:
        return row, _no_traces(task)
    idx = {name: k for k, name in enumerate(labels)}
    err = np.hypot(sig[idx["x"]] - sig[idx["x_ref"]], sig[idx["y"]] - sig[idx["y_ref"]])
    head = np.abs(_wrap(sig[idx["theta"]] - sig[idx["theta_ref"]]))
    coarse = slice(None, None, task.trace_stride)
    traces = np.vstack([sig[idx["x"]][coarse], sig[idx["y"]][coarse], err[coarse], head[coarse]])
    return row, traces


def _outcome(status, t_stop=np.nan, nfev=np.nan) -> dict:
    return {"diverged": float(status != 0), "status": float(status), "t_stop": float(t_stop),
            "nfev": float(nfev)}


def _no_traces(task: ChunkTask) -> np.ndarray:
    """A draw's traces when it has none: NaN on the coarse grid; empty if none are kept."""
    times = task.timepts[::task.trace_stride].size if task.keep_traces else 0
    return np.full((len(TRACE_SIGNALS), times), np.nan)


def run_chunk(task: ChunkTask) -> ChunkResult:
    """Run the draws of one chunk (the unit of work an executor receives).

    The one draw runner of :func:`montecarlo` and of the tuner's
    :func:`nhcontrol.tuning.evaluate`. A draw that raises is recorded (status
    ``exception``, or the outcome the error carries, the error in ``cause``) and
    the chunk goes on.

    Parameters
    ----------
    task : ChunkTask
        The chunk (:func:`draw_tasks`); it pickles, so any executor can run it.

    Returns
    -------
    ChunkResult
        One row per draw, in the order of ``task.indices``: :data:`STATUS_COLUMNS`,
        ``cause`` for a failed draw, else the metrics and the task's ``extra_columns``;
        and the traces.

    Examples
    --------
    >>> import nhcontrol
    >>> from nhcontrol.checks import output_times
    >>> from nhcontrol.fast import fast_loop
    >>> from nhcontrol.montecarlo import draw_tasks, run_chunk
    >>> spec = nhcontrol.resolve("circle", t_final=0.5, uncertainty=0.0)
    >>> t = output_times(0.5, 0.01)
    >>> tasks = draw_tasks(fast_loop(nhcontrol.build(spec)), spec, range(3), seed=0,
    ...                    uncertainty=0.2, chunk_size=2, timepts=t,
    ...                    tolerances=(1e-6, 1e-8, 0.01, 1e3), transient=0.25,
    ...                    trace_stride=10)
    >>> [task.indices.tolist() for task in tasks]
    [[0, 1], [2]]
    >>> res = run_chunk(tasks[0])
    >>> [row["status"] for row in res.rows], res.traces.shape
    ([0.0, 0.0], (2, 4, 6))
    """
    _fault_point(f"montecarlo:chunk:{int(task.indices[0])}")
    rows, traces = [], []
    seeds = task.noise_seeds if task.noise_seeds is not None else [None] * len(task.indices)
    for plant, phase, over, noise_seed in zip(task.plants, task.phases, task.overrides, seeds):
        try:
            row, tr = _one_draw(task, plant, phase, over, noise_seed)
        except Exception as exc:  # noqa: BLE001 - one draw's failure, kept as its row
            what = getattr(exc, "outcome", None) or Outcome.EXCEPTION  # a kernel's fault
            row = _outcome(what, getattr(exc, "t", None) or np.nan) | {
                "cause": f"{type(exc).__name__}: {exc}"}
            tr = _no_traces(task)
        rows.append(row)
        traces.append(tr)
    return ChunkResult(task.indices, rows, np.array(traces))


def _lost_chunk(task: ChunkTask, exc: BaseException) -> ChunkResult:
    """The draws of a chunk that failed twice as a whole, recorded as failed."""
    cause = f"{Outcome.LOST.label}: {type(exc).__name__}: {exc}".rstrip(": ")
    rows = [_outcome(Outcome.LOST) | {"cause": cause} for _ in task.indices]
    return ChunkResult(task.indices, rows, np.array([_no_traces(task) for _ in task.indices]))


@dataclass
class MonteCarloResult:
    """The outcome of :func:`montecarlo`.

    Attributes
    ----------
    table : dict of str to array
        One entry per draw: ``draw``, the true parameters under the
        system's own names (``r, m, L, d, I`` for the WMR),
        ``dist_phase``, ``diverged`` (1: did not finish), ``status``
        (:class:`~nhcontrol.outcomes.Outcome`), ``t_stop`` [s], ``nfev`` and the metrics of
        :func:`nhcontrol.metrics.metrics` (NaN for a failed draw): the same
        columns whatever the outcome.
    summary : dict
        Settings, counts, timing and the :data:`PERCENTILES` of every column.
    trace_time : array
        Coarse time grid of the traces.
    traces : array (n, 4, len(trace_time))
        Per draw: x, y, position error [m], heading error [rad]
        (:data:`TRACE_SIGNALS`; NaN where a draw failed).
    reference : array (2, len(trace_time))
        The reference path on the coarse grid.

    See Also
    --------
    montecarlo : makes one.

    Examples
    --------
    >>> import nhcontrol
    >>> mc = nhcontrol.montecarlo(2, t_final=0.5, workers=1, progress=False)
    >>> list(mc.table)[:6]
    ['draw', 'r', 'm', 'L', 'd', 'I']
    >>> mc.traces.shape == (2, 4, len(mc.trace_time))
    True
    >>> mc.reference.shape == (2, len(mc.trace_time))
    True

    ``mc.write(folder)`` writes ``draws.csv``, ``summary.json`` and the
    figures there.
    """

    table: dict
    summary: dict
    trace_time: np.ndarray
    traces: np.ndarray
    reference: np.ndarray = field(repr=False)

    def write(self, out, traces: bool = False) -> list[Path]:
        """Write the result set into ``out``; returns the paths.

        ``draws.csv``, ``summary.json``, ``envelope_trajectory.png``,
        ``envelope_error.png``, ``final_error_hist.png`` and, with
        ``traces``, ``traces.npz`` (its arrays: see :mod:`nhcontrol.montecarlo`),
        written whole or not at all (:func:`nhcontrol.io.result_set`).
        """
        with result_set(out, command="montecarlo", names=_files(traces)) as rs:
            self.write_into(rs, traces)
        return rs.paths

    def write_into(self, rs, traces: bool = False) -> None:
        """Write the files into an open :class:`nhcontrol.io.ResultSet`."""
        from .io import save_figure, write_csv, write_json
        write_csv(rs.file("draws.csv"), self.table, fmt="%.17g")
        write_json(self.summary, rs.file("summary.json"))
        if traces:
            with atomic_path(rs.file("traces.npz")) as tmp, open(tmp, "wb") as f:
                np.savez_compressed(f, t=self.trace_time, draw=self.table["draw"].astype(int),
                                    signals=np.array(TRACE_SIGNALS), traces=self.traces,
                                    reference=self.reference)
        for name, fig in _figures(self).items():
            save_figure(fig, rs.file(name))


def _validate(n, uncertainty, seed, chunk_size, executor, workers, dt, trace_dt):
    whole("n (number of draws)", n, 1)
    number("uncertainty", uncertainty, lambda v: 0 <= v < 1,
           "a relative half-width in [0, 1)")
    check_seed(seed)
    if chunk_size is not None:
        whole("chunk_size", chunk_size, 1)
    if workers is not None:
        whole("workers", workers, 1)
    if isinstance(executor, type):
        raise ValueError(f"executor must be an executor, not its class: pass "
                         f"{executor.__name__}(), got {executor!r}")
    if executor is not None and not callable(getattr(executor, "submit", None)):
        raise ValueError(f"executor must be a concurrent.futures.Executor, got {executor!r}")
    dt = number("dt", dt, lambda v: v > 0, "a finite sample time > 0 [s]")
    trace_dt = number("trace_dt", trace_dt, lambda v: v >= dt,
                      f"a finite sample time >= dt = {dt:g} s")
    stride = trace_dt / dt
    if abs(stride - round(stride)) > 1e-9 * stride:
        raise ValueError(f"trace_dt = {trace_dt:g} s is not a whole number of dt = {dt:g} s")


#: Bytes a finished draw keeps besides its traces: its table row (a dict of some
#: 40 floats) and its share of the chunk's arrays.
_DRAW_BYTES = 4096


def _check_memory(n, spec, timepts, stride, workers):
    """The study's memory within the budget (:func:`nhcontrol.checks.memory_budget`):
    every draw's traces and row, and each worker's running draw, before any draw runs."""
    kept = n * (len(TRACE_SIGNALS) * (timepts[::stride].size) * 8 * 2 + _DRAW_BYTES)
    step = min(timepts[1], spec.sample_time or timepts[1])
    running = workers * (spec.t_final / step + 1) * 64 * 8 * 3  # signals as run, kept, metrics
    check_memory(kept + running, f"{n} draws of t_final = {spec.t_final:g} s "
                 f"(samples every {step:g} s, on {workers} workers)",
                 "fewer draws, a shorter t_final or a longer dt")


def montecarlo(n: int, uncertainty: float = 0.2, reference=None, estimator: str = "hgo",
               seed: int = 0, executor: Executor | None = None, chunk_size: int | None = None,
               *, workers: int | None = None, progress: bool | None = None, out=None,
               dt: float | None = None, trace_dt: float = 0.1, rtol: float | None = None,
               atol: float | None = None, max_step: float | None = None,
               bound: float | None = None, traces: bool = False, params: dict | None = None,
               noise_per_draw: bool = False, **settings) -> MonteCarloResult:
    """Monte Carlo robustness study of the closed loop on the fast path.

    Parameters
    ----------
    n : int
        Number of draws, >= 1.
    uncertainty : float
        Relative half-width F in [0, 1): each true parameter is uniform in
        nominal × [1 − F, 1 + F] (the paper's ±20 %: 0.2).
    reference : str
        A registered reference (``nhcontrol.REFERENCES``).
    estimator : str
        A registered continuous-time estimator (default the HGO; ``"state"``
        for state feedback).
    seed : int
        Root seed; draw i uses ``SeedSequence(seed, spawn_key=(i,))``.
    executor : concurrent.futures.Executor, optional
        Runs the chunks: any executor, e.g. a ``ProcessPoolExecutor`` or
        dask.distributed's ``Client(address).get_executor()``. Default: a
        thread pool of ``workers`` threads.
    chunk_size : int, optional
        Draws per task (default: about four tasks per worker, at most 50).
    workers : int, optional
        Threads of the default executor (default: the CPU count; 1 runs in
        this thread).
    progress : bool, optional
        tqdm progress bar (default: on when stderr is a terminal).
    out : path, optional
        If given, write the files of :meth:`MonteCarloResult.write` there
        as one result set; the folder is checked before the first draw.
    dt, trace_dt : float
        Sample time of the metrics [s]; of the stored traces (envelopes) [s].
    rtol, atol, max_step, bound : float, optional
        Integrator settings, as for :func:`nhcontrol.simulate.simulate`
        (defaults :data:`nhcontrol.run.RUN_DEFAULTS`).
    traces : bool
        With ``out``: also write the per-draw traces, ``traces.npz``.
    params : dict, optional
        Overrides of the loop's block params, as for :func:`nhcontrol.simulate`
        (not those a draw sets: the true plant's and ``dist_phase``).
    noise_per_draw : bool
        Each draw its own measurement-noise sequence, of the seed
        :func:`noise_seed_of` (the study's noise seed, the draw's index), in
        the table's ``noise_seed`` column, instead of one sequence for all
        draws. Needs measurement noise and the compiled path.
    **settings
        The loop, as for :func:`nhcontrol.simulate` (:func:`nhcontrol.spec.resolve`):
        ``system``, ``controller``, ``t_final``, ``disturbance`` (its phase is
        drawn), ``gains``, ``estimator_gains``, ``nominal`` (the draws scale
        it), ``tau_max``, ``eps``, ``x0``, ``xhat0``, ``actuator``,
        ``actuator_params``, ``robot`` (the draws scale the robot's
        parameters), and the digital controller and its sensors
        (``sample_time``, ``delay``, ``noise``, ``pose_rate``, ``pose_latency``,
        ``pose_dropout``, ``encoder_counts``, ``discretization``): each draw
        then runs sampled (compiled: :func:`nhcontrol.fast.step_samples`).
        Every draw sees the same noise sequence (seed 0), so the draws differ
        by their parameters and phase alone, unless ``noise_per_draw``. The true parameters are the
        draws', so ``uncertainty`` here is the draws' half-width and ``seed``
        their root seed.

    Returns
    -------
    MonteCarloResult

    Raises
    ------
    ValueError
        For n <= 0, uncertainty outside [0, 1), an unknown reference,
        estimator or controller, a bad seed or chunk size, an output folder
        that cannot take the files.
    KernelError
        If a block of the loop has no compiled kernel (the error names it).

    See Also
    --------
    MonteCarloResult : what it returns.
    nhcontrol.simulate : one run.

    Notes
    -----
    Each draw is one compiled run, so a draw costs about what a
    :func:`nhcontrol.simulate` run on the compiled path does. A draw that
    fails is a row with its :class:`~nhcontrol.outcomes.Outcome` and NaN
    metrics, not an error: the study always finishes.

    Examples
    --------
    Four draws of ±20 % parameters under the high-gain observer, for half a
    second each:

    >>> import nhcontrol
    >>> mc = nhcontrol.montecarlo(4, uncertainty=0.2, t_final=0.5, workers=1,
    ...                           progress=False)
    >>> mc.summary["n_draws"], mc.summary["n_diverged"], mc.summary["outcomes"]["ok"]
    (4, 0, 4)
    >>> mc.summary["settings"]["estimator"], mc.summary["settings"]["method"]
    ('hgo', 'fast')

    The true masses lie within ±20 % of the nominal 4 kg:

    >>> bool(((mc.table["m"] >= 3.2) & (mc.table["m"] <= 4.8)).all())
    True
    """
    dt = RUN_DEFAULTS["dt"] if dt is None else dt
    _validate(n, uncertainty, seed, chunk_size, executor, workers, dt, trace_dt)
    tolerances = tuple(RUN_DEFAULTS[k] if v is None else v for k, v in
                       (("rtol", rtol), ("atol", atol), ("max_step", max_step), ("bound", bound)))
    with (result_set(out, command="montecarlo", names=_files(traces)) if out is not None
          else nullcontext()) as rs:
        result = _study(n, uncertainty, seed, executor, chunk_size, workers, progress, dt,
                        trace_dt, tolerances, check_params(params),
                        dict(settings, reference=reference, estimator=estimator),
                        bool(noise_per_draw))
        if rs is not None:
            result.write_into(rs, traces)
    return result


def _study(n, uncertainty, seed, executor, chunk_size, workers, progress, dt, trace_dt,
           tolerances, params, settings, noise_per_draw=False):
    """The study of :func:`montecarlo` (its arguments checked), without the files."""
    # the nominal loop, resolved once; each draw then sets the true parameters and the phase
    spec = resolve(**settings, uncertainty=0.0)
    t_final = spec.t_final
    timepts = output_times(t_final, dt)
    tolerances = solver_options(*tolerances, t_final)
    for name, p in (("x0", spec.x0), ("xhat0", spec.xhat0)):
        if p is not None:
            pose(p, name, tolerances[3])
    workers = int(workers or os.cpu_count() or 1)
    stride = int(round(trace_dt / dt))
    _check_memory(n, spec, timepts, stride, 1 if executor is None and workers == 1 else
                  max(workers, 2))
    setup = build(spec)
    params = check_overrides(setup.loop, params)
    drawn = sorted(set(params) & {*spec.truth_params(spec.true), "dist_phase"})
    if drawn:
        raise ParameterError(f"params {drawn} are set by each draw (the true plant and the "
                             f"disturbance phase); give the nominal parameters instead")
    base = compiled_or_built(setup, executor, params)
    chunk_size = int(chunk_size or max(1, min(50, math.ceil(n / (4 * workers)))))
    tasks = draw_tasks(base, spec, range(n), seed, uncertainty, chunk_size, timepts,
                       tolerances, min(5.0, t_final / 2), trace_stride=stride,
                       params={} if isinstance(base, FastLoop) else params)
    if noise_per_draw:
        tasks = with_noise_seeds(tasks, setup, spec.seed)

    start = time.perf_counter()
    results = run_tasks(tasks, executor, workers, progress)
    wall = time.perf_counter() - start

    table, traces = _assemble(tasks, results)
    loop = {k: v for k, v in spec.settings(params, setup.loop).items()
            if k not in ("uncertainty", "true", "seed")}
    run_settings = dict(n=n, uncertainty=uncertainty, seed=seed, noise_seed=spec.seed,
                        noise_per_draw=noise_per_draw,
                        method="fast" if isinstance(base, FastLoop) else "LSODA",
                        chunk_size=chunk_size, rtol=tolerances[0], atol=tolerances[1],
                        max_step=tolerances[2], bound=tolerances[3], dt=dt, trace_dt=trace_dt,
                        executor=type(executor).__name__ if executor is not None else
                        f"ThreadPoolExecutor({workers})" if workers > 1 else "serial")
    summary = _summary(table, {**loop, **run_settings}, wall, _failures(tasks, results))
    reference_xy = _reference_path(base, timepts[::stride])
    return MonteCarloResult(table, summary, timepts[::stride], traces, reference_xy)


def draw_tasks(base, spec, indices, seed: int, uncertainty: float, chunk_size: int, timepts,
               tolerances: tuple, transient: float, *, trace_stride: int = 1,
               params: dict | None = None, keep_traces: bool = True,
               extra_columns: Callable[[dict], dict] | None = None) -> list[ChunkTask]:
    """The chunks of the draws ``indices`` of a study: :func:`run_chunk`'s tasks.

    Draw i's true parameters and disturbance phase are those of
    ``SeedSequence(seed, spawn_key=(i,))`` (:func:`draw_parameters`), whatever the
    other indices; consecutive ``chunk_size`` indices make one task.

    Parameters
    ----------
    base : FastLoop or LoopSetup
        The nominal loop, compiled (:func:`nhcontrol.fast.fast_loop`), or built
        (:func:`nhcontrol.simulate.build`) for a loop on python-control.
    spec : LoopSpec
        Its spec: the nominal parameters the draws scale, and the params they set.
    indices : iterable of int
        The draws.
    seed, uncertainty
        The draws' root seed and relative half-width.
    chunk_size : int
        Draws per task.
    timepts : array
        The output times of every draw.
    tolerances : tuple
        ``(rtol, atol, max_step, bound)``, checked (:func:`nhcontrol.checks.solver_options`).
    transient : float
        Start of the metrics' "after the transient" window [s].
    trace_stride : int
        Keep every ``trace_stride``-th output sample in the traces.
    params : dict, optional
        The study's params overrides (a loop on python-control; a compiled
        ``base`` has them already).
    keep_traces, extra_columns
        As :class:`ChunkTask`'s: the traces or none; extra row columns per finished draw.

    Returns
    -------
    list of ChunkTask

    Examples
    --------
    >>> import nhcontrol
    >>> from nhcontrol.checks import output_times
    >>> from nhcontrol.fast import fast_loop
    >>> from nhcontrol.montecarlo import draw_parameters, draw_tasks
    >>> spec = nhcontrol.resolve("circle", t_final=0.5, uncertainty=0.0)
    >>> tasks = draw_tasks(fast_loop(nhcontrol.build(spec)), spec, [4, 7, 9], seed=3,
    ...                    uncertainty=0.2, chunk_size=2, timepts=output_times(0.5, 0.01),
    ...                    tolerances=(1e-6, 1e-8, 0.01, 1e3), transient=0.25)
    >>> [task.indices.tolist() for task in tasks]
    [[4, 7], [9]]
    >>> bool((tasks[1].plants[0] == draw_parameters(3, 9, 0.2)[0]).all())
    True
    """
    idx = np.asarray(indices, dtype=int)
    draws = [_draw(seed, int(i), uncertainty, spec.nominal) for i in idx]
    plants = np.array([d[0].array for d in draws])
    phases = np.array([d[1] for d in draws])
    truth = [spec.truth_params(d[0]) for d in draws]
    names = tuple(truth[0])
    values = np.array([[t[k] for k in names] for t in truth])
    parameter_names = tuple(spec.nominal.to_params(""))
    return [ChunkTask(base, idx[k:k + chunk_size], plants[k:k + chunk_size],
                      phases[k:k + chunk_size], parameter_names, names,
                      values[k:k + chunk_size], timepts, tolerances, transient, trace_stride,
                      params or {}, keep_traces=keep_traces, extra_columns=extra_columns)
            for k in range(0, idx.size, chunk_size)]


def with_noise_seeds(tasks: list[ChunkTask], setup, noise_root: int) -> list[ChunkTask]:
    """The tasks with each draw's own noise seed (``noise_per_draw``).

    Draw i's seed is :func:`noise_seed_of` ``(noise_root, i)``; the tasks carry
    how to give their compiled ``base`` the noise tables of a seed.

    Parameters
    ----------
    tasks : list of ChunkTask
        Of one compiled loop (:func:`draw_tasks`).
    setup : LoopSetup
        That loop built (:func:`nhcontrol.simulate.build`): its noisy blocks.
    noise_root : int
        The study's noise seed.

    Returns
    -------
    list of ChunkTask

    Raises
    ------
    ParameterError
        The loop has no measurement noise, or runs on python-control.
    """
    base = tasks[0].base
    reseed = tuple((i, len(b.kernels.params), b.table_for_seed)
                   for i, b in enumerate(setup.loop.syslist)
                   if getattr(b, "table_for_seed", None) is not None)
    if not reseed:
        raise ParameterError("noise_per_draw needs measurement noise (noise > 0)")
    if not isinstance(base, FastLoop):
        raise ParameterError("noise_per_draw runs on the compiled path only; this loop has a "
                             "block without kernels")
    return [replace(t, noise_seeds=np.array([noise_seed_of(noise_root, int(i))
                                             for i in t.indices]), reseed=reseed)
            for t in tasks]


def run_tasks(tasks, executor=None, workers: int = 1, progress=None) -> list[ChunkResult]:
    """Run the chunks ``tasks`` (:func:`draw_tasks`); their results, in the tasks' order.

    The one way draws are run, by :func:`montecarlo` and by the tuner. The loop is
    compiled here first (:func:`warm`), then the chunks run on ``executor`` (any
    ``concurrent.futures`` executor), or, without one, on ``workers`` threads (1: here).
    A chunk that fails as a whole (a worker that died) is retried once, then its draws
    are recorded lost (status ``lost``); a draw that raises is its own failed row.

    Parameters
    ----------
    tasks : list of ChunkTask
    executor : concurrent.futures.Executor, optional
    workers : int
        Threads when no ``executor`` is given (1: here, in this thread).
    progress : bool, optional
        A bar of the draws done (None: only on a terminal).

    Returns
    -------
    list of ChunkResult
        One per task, in the order of ``tasks`` whatever the order of completion.

    Examples
    --------
    >>> from concurrent.futures import ThreadPoolExecutor
    >>> import nhcontrol
    >>> from nhcontrol.checks import output_times
    >>> from nhcontrol.fast import fast_loop
    >>> from nhcontrol.montecarlo import draw_tasks, run_tasks
    >>> spec = nhcontrol.resolve("circle", t_final=0.5, uncertainty=0.0)
    >>> tasks = draw_tasks(fast_loop(nhcontrol.build(spec)), spec, range(3), seed=0,
    ...                    uncertainty=0.2, chunk_size=2, timepts=output_times(0.5, 0.01),
    ...                    tolerances=(1e-6, 1e-8, 0.01, 1e3), transient=0.25)
    >>> here = run_tasks(tasks, progress=False)
    >>> with ThreadPoolExecutor(2) as pool:
    ...     there = run_tasks(tasks, pool, progress=False)
    >>> [r.rows == s.rows for r, s in zip(here, there)]
    [True, True]
    """
    from tqdm.auto import tqdm
    n = sum(len(t.indices) for t in tasks)
    warm(tasks[0])
    results: list = [None] * len(tasks)
    failed: dict = {}
    bar = tqdm(total=n, unit="draw", desc="montecarlo", disable=None if progress is None
               else not progress)
    try:
        own = executor is None and workers > 1
        pool = ThreadPoolExecutor(max_workers=workers) if own else executor
        try:
            for k, outcome in _first_tries(tasks, pool):
                if isinstance(outcome, ChunkResult):
                    results[k] = outcome
                    bar.update(len(tasks[k].indices))
                else:
                    failed[k] = outcome
        finally:
            if own:
                pool.shutdown(cancel_futures=True)
        for k in failed:
            try:
                results[k] = _retry(tasks[k], executor)
            except Exception as exc:  # noqa: BLE001 - the second failure: record, go on
                results[k] = _lost_chunk(tasks[k], exc)
            bar.update(len(tasks[k].indices))
        return results
    finally:
        bar.close()


def _first_tries(tasks, pool):
    """``(k, ChunkResult or the exception)`` per chunk, in completion order."""
    if pool is None:
        for k, task in enumerate(tasks):
            try:
                yield k, run_chunk(task)
            except Exception as exc:  # noqa: BLE001 - retried by the caller
                yield k, exc
        return
    futures = {}
    for k, task in enumerate(tasks):
        try:
            futures[pool.submit(run_chunk, task)] = k
        except (BrokenExecutor, RuntimeError) as exc:  # broke under an earlier chunk
            yield k, exc
    for fut in as_completed(futures):
        try:
            yield futures[fut], fut.result()
        except Exception as exc:  # noqa: BLE001 - retried by the caller
            yield futures[fut], exc


def _retry(task: ChunkTask, executor):
    """Run a failed chunk once more: here, for the default threads; on ``executor``
    while it still takes work, else (a process pool breaks when a worker dies) in a
    fresh process, or here if the task does not pickle (a loop on python-control)."""
    if executor is None:
        return run_chunk(task)
    try:
        future = executor.submit(run_chunk, task)
    except (BrokenExecutor, RuntimeError):  # broken, or shut down
        if not isinstance(task.base, FastLoop):
            return run_chunk(task)
        with ProcessPoolExecutor(max_workers=1) as fresh:
            return fresh.submit(run_chunk, task).result()
    return future.result()


def compiled_or_built(setup, executor=None, params: dict | None = None):
    """The draws' loop: ``setup`` compiled (:func:`nhcontrol.fast.fast_loop`, with the
    ``params`` overrides), or ``setup`` itself where a block has no kernels; that loop
    runs on python-control, which does not pickle, so on threads only (``executor``
    another kind: the :class:`~nhcontrol.exceptions.KernelError` is raised)."""
    try:
        return fast_loop(setup, params)
    except KernelError:
        if executor is not None and not isinstance(executor, ThreadPoolExecutor):
            raise
        return setup


def warm(task: ChunkTask) -> None:
    """Compile ``task``'s loop (or load it from the cache) here, on two output samples,
    not in every worker thread at once; nothing for a loop on python-control."""
    fl = task.base
    if isinstance(fl, FastLoop) and "dt" in fl.settings:
        step_samples(fl, np.array([0.0, fl.settings["dt"]]), progress=False)
    elif isinstance(fl, FastLoop):
        states, *_ = integrate(fl, task.timepts[:2], *task.tolerances)
        signals(fl, task.timepts[:2], states)


def _reference_path(base, t) -> np.ndarray:
    """``[x_ref, y_ref]`` on the times ``t`` (the reference block's outputs)."""
    if isinstance(base, FastLoop):
        sig = signals(base, t, np.tile(base.x0, (len(t), 1)))
        labels = base.output_labels
    else:
        labels = base.loop.output_labels
        sig = np.array([base.loop.output(tk, base.x0, np.zeros(0)) for tk in t]).T
    return sig[[labels.index("x_ref"), labels.index("y_ref")]]


def metric_names(task: ChunkTask) -> list[str]:
    """The metric columns (:func:`nhcontrol.metrics.metrics`) of ``task``'s loop, in the
    order of a finished draw's row: a table's columns whether or not any draw finished."""
    labels = list(task.base.output_labels if isinstance(task.base, FastLoop)
                  else task.base.loop.output_labels)
    zeros = SimpleNamespace(time=task.timepts, output_labels=labels,
                            outputs=np.zeros((len(labels), task.timepts.size)))
    return list(metrics(zeros, transient=task.transient))


def _assemble(tasks, results) -> tuple[dict, np.ndarray]:
    """Table columns in draw order, and the traces stacked in draw order."""
    rows = [row for res in results for row in res.rows]
    metrics_of = metric_names(tasks[0])
    table = {"draw": np.concatenate([t.indices for t in tasks]).astype(float)}
    plants = np.concatenate([t.plants for t in tasks])
    for j, name in enumerate(tasks[0].parameter_names):
        table[name] = plants[:, j]
    table["dist_phase"] = np.concatenate([t.phases for t in tasks])
    if tasks[0].noise_seeds is not None:
        table["noise_seed"] = np.concatenate([t.noise_seeds for t in tasks]).astype(float)
    for name in STATUS_COLUMNS + tuple(metrics_of):
        table[name] = np.array([row.get(name, np.nan) for row in rows], dtype=float)
    return table, np.concatenate([res.traces for res in results])


def _failures(tasks, results) -> list[dict]:
    """Each failed draw: its index, status and cause in words."""
    return [{"draw": int(i), "status": Outcome(int(row["status"])).label, "cause": row["cause"]}
            for task, res in zip(tasks, results) for i, row in zip(task.indices, res.rows)
            if row["status"] != 0]


def _summary(table, settings, wall, failures=()) -> dict:
    ok = table["diverged"] == 0
    stats = {}
    for name, col in table.items():
        if name in ("draw", "diverged", "status"):
            continue
        vals = col[ok & np.isfinite(col)]
        cuts = np.percentile(vals, PERCENTILES) if vals.size else ()
        stats[name] = ({f"p{q}": float(v) for q, v in zip(PERCENTILES, cuts)}
                       | {"mean": float(vals.mean()), "count": int(vals.size)} if vals.size else
                       {"count": 0})
    n = int(table["draw"].size)
    codes = table["status"].astype(int)
    return dict(settings=settings, n_draws=n, n_diverged=int((~ok).sum()),
                outcomes={name: int((codes == c).sum()) for c, name in LABELS.items()},
                failures=list(failures), versions=versions(), wall_time_s=wall,
                draws_per_s=n / wall if wall > 0 else None, percentiles=stats)


def _band(ax, t, data, color, label):
    """Median line with 5-95 % and min-max bands over the draws (rows)."""
    lo, p5, med, p95, hi = np.nanpercentile(data, [0, 5, 50, 95, 100], axis=0)
    ax.fill_between(t, lo, hi, color=color, alpha=0.15, lw=0, label=f"{label} min-max")
    ax.fill_between(t, p5, p95, color=color, alpha=0.35, lw=0, label=f"{label} 5-95 %")
    ax.plot(t, med, color=color, lw=1.5, label=f"{label} median")


def _files(traces: bool) -> list[str]:
    """The files of :meth:`MonteCarloResult.write`, declared before the study."""
    return ["draws.csv", "summary.json", *(["traces.npz"] if traces else []),
            "envelope_trajectory.png", "envelope_error.png", "final_error_hist.png"]


def _figures(res: MonteCarloResult) -> dict:
    import warnings

    import matplotlib.pyplot as plt

    t, tr, s = res.trace_time, res.traces, res.summary["settings"]
    title = (f"{s['reference']} / {s['controller']} / {s['estimator']}: {res.summary['n_draws']} "
             f"draws, uncertainty ±{100 * s['uncertainty']:.0f} %, seed {s['seed']}")
    figs = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns after a divergence
        fig, ax = plt.subplots(1, 2, figsize=(12, 5))
        for k in range(min(len(tr), 100)):
            ax[0].plot(tr[k, 0], tr[k, 1], color="C0", lw=0.5, alpha=0.25)
        ax[0].plot(res.reference[0], res.reference[1], "k--", lw=1.5, label="reference")
        ax[0].set(xlabel="x [m]", ylabel="y [m]", aspect="equal",
                  title=f"paths (first {min(len(tr), 100)} draws)")
        ax[0].legend()
        _band(ax[1], t, tr[:, 0], "C0", "x")
        _band(ax[1], t, tr[:, 1], "C1", "y")
        ax[1].plot(t, res.reference[0], "k--", lw=0.8)
        ax[1].plot(t, res.reference[1], "k:", lw=0.8)
        ax[1].set(xlabel="t [s]", ylabel="[m]", title="position envelope")
        ax[1].legend(fontsize=7, ncol=2)
        fig.suptitle(title)
        figs["envelope_trajectory.png"] = fig

        fig, ax = plt.subplots(1, 2, figsize=(12, 4.5))
        _band(ax[0], t, tr[:, 2], "C3", "position error")
        ax[0].set(xlabel="t [s]", ylabel="[m]", yscale="log", title="position error envelope")
        _band(ax[1], t, tr[:, 3], "C2", "heading error")
        ax[1].set(xlabel="t [s]", ylabel="[rad]", yscale="log", title="heading error envelope")
        for a in ax:
            a.legend(fontsize=7)
        fig.suptitle(title)
        figs["envelope_error.png"] = fig

        fig, ax = plt.subplots(figsize=(7, 4.5))
        final = res.table.get("final_position_error", np.array([]))
        final = final[np.isfinite(final)]
        ax.hist(final, bins=max(10, min(60, int(np.sqrt(max(final.size, 1))) * 2)), color="C0")
        ax.set(xlabel="final position error [m]", ylabel="draws",
               title=f"final position error ({final.size} converged draws)")
        fig.suptitle(title, fontsize=9)
        figs["final_error_hist.png"] = fig
    for f in figs.values():
        for a in f.axes:
            a.grid(True, alpha=0.3)
        f.tight_layout()
    return figs
