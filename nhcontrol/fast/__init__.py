"""The compiled fast path: any closed loop of kernel blocks, one numba function.

python-control evaluates an interconnected system in Python: every call of
the right-hand side walks the blocks, re-solves their outputs and copies
arrays. Here :mod:`.compile` writes the same interconnection as one numba
function that calls the *same* kernels the blocks call
(:mod:`nhcontrol.blocks.compiled`), and compiles it together with the
integrator of :mod:`.bdf`, a port of SciPy's BDF that knows nothing of the
loop. Any block with kernels runs here, the user's own included; a block
without them is named in the error (``method="auto"`` then runs
python-control). :func:`nhcontrol.run.run` is the runner that uses these.

:class:`FastLoop` is the compile-ready form of a built loop: the compiled
module, one parameter array per block (read from the loop's merged
``params``, so overrides apply on both paths) and the initial state. It
pickles to worker processes (they load the compiled module from the cache).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field, replace
from types import SimpleNamespace

import numpy as np

from ..blocks.compiled import kernel_vector
from ..exceptions import KernelError, ParameterError, SimulationError
from ..metrics import metrics
from ..outcomes import Outcome, describe_state
from .bdf import integrator
from .compile import LoopModule, compile_loop, pack_parameters, substeps_of

__all__ = ["FastLoop", "fast_loop", "integrate", "signals", "run_metrics", "step_samples",
           "check_overrides", "fault_error", "work_budget", "RunWatch"]


@dataclass(frozen=True)
class FastLoop:
    """A closed loop in compiled form.

    Attributes
    ----------
    module : LoopModule
        The compiled loop (``rhs``, ``outputs``, ``solve``).
    param_names : tuple of tuple of str
        Per block, the params-dict names of its kernel vector.
    param_values : tuple of arrays
        Per block, the kernel vector.
    x0 : array
        Initial closed-loop state.
    state_labels, output_labels : tuple of str
        Of the python-control loop it was made from.
    settings : dict
    """

    module: LoopModule
    param_names: tuple
    param_values: tuple
    x0: np.ndarray
    state_labels: tuple
    output_labels: tuple
    settings: dict = field(default_factory=dict)

    @property
    def prm(self) -> np.ndarray:
        """The flat parameter vector of the compiled functions, freshly made.

        The parameters, then the workspace of the blocks' inputs (written on
        every evaluation: one vector per run, never shared by two threads).

        A fresh array per run, because compiled code counts references to
        an array atomically: threads sharing one fight over its counter on
        every right-hand side (measured: 2 threads slower than 1).
        """
        return pack_parameters(self.module.module, self.param_values)

    def with_params(self, overrides: dict) -> FastLoop:
        """The same loop with some params (by their names in the loop's params) changed."""
        values = []
        for names, vals in zip(self.param_names, self.param_values):
            v = np.array(vals, dtype=float)
            for k, name in enumerate(names):
                if name in overrides:
                    v[k] = overrides[name]
            values.append(v)
        unknown = set(overrides) - {n for names in self.param_names for n in names}
        if unknown:
            raise ValueError(f"the loop has no parameter(s) {sorted(unknown)}")
        return replace(self, param_values=tuple(values))

    def rhs(self, t, x) -> np.ndarray:
        """The loop's state derivative (compiled); a kernel's error as :func:`fault_error`."""
        dx, prm = np.empty(len(self.state_labels)), self.prm
        if self.module.module.rhs(float(t), np.ascontiguousarray(x, dtype=float), prm, dx):
            raise fault_error(self, prm)
        return dx

    def outputs(self, t, x) -> np.ndarray:
        """The loop's outputs (compiled), in the order of :attr:`output_labels`."""
        out, prm = np.empty((len(self.output_labels), 1)), self.prm
        if self.module.module.write_outputs(float(t), np.ascontiguousarray(x, dtype=float),
                                            prm, out, 0):
            raise fault_error(self, prm)
        return out[:, 0]


def fast_loop(setup, params: dict | None = None) -> FastLoop:
    """Compile-ready form of a :class:`~nhcontrol.simulate.LoopSetup`.

    Parameters
    ----------
    setup : LoopSetup
    params : dict, optional
        Overrides of the loop's params, checked by each block as on the
        python-control path.

    Raises
    ------
    KernelError
        A block without kernels (named), a discrete-time block, external
        inputs or an algebraic loop.
    ParameterError
        A bad override (named with its block).
    """
    loop = setup.loop
    module, blocks = compile_loop(loop)
    merged = {**loop.params, **check_overrides(loop, params)}
    names = tuple(tuple(b.kernels.params) for b in blocks)
    values = tuple(np.asarray(kernel_vector(sys, merged), dtype=float)
                   for sys in loop.syslist)
    settings = setup.spec.settings() if hasattr(setup, "spec") else {}
    if loop.isdtime(strict=True):
        settings = {**settings, "dt": float(loop.dt), "substeps": substeps_of(loop)}
    return FastLoop(module, names, values, np.asarray(setup.x0, float),
                    tuple(loop.state_labels), tuple(loop.output_labels), settings)


def work_budget(t_span: float, max_step: float) -> int:
    """Default right-hand-side budget of a run: 50 per largest step, plus 100 000.

    A healthy run needs about 2.6 per largest step (the circle, 30 s at
    max_step 0.01 s: 7 800); a collapsing step size spends the budget in
    seconds and is reported instead of grinding for minutes.
    """
    return int(min(50.0 * t_span / max_step + 1e5, 2**62))


#: A run that lasts longer than this [s] shows a progress bar (on a terminal).
PROGRESS_AFTER = 1.0


def integrate(fl: FastLoop, timepts, rtol=1e-6, atol=1e-8, max_step=0.01, bound=1e3,
              max_nfev=None, max_wall=None, progress=None):
    """Run the compiled BDF on a :class:`FastLoop`.

    The integrator returns to Python every :data:`~nhcontrol.fast.bdf.CHUNK_NFEV`
    right-hand sides (tens of milliseconds), with no effect on the result:
    Ctrl-C stops a run there (KeyboardInterrupt), ``max_wall`` is checked, and
    a run longer than :data:`PROGRESS_AFTER` shows a tqdm bar.

    Parameters
    ----------
    max_nfev : int, optional
        Right-hand-side budget (default :func:`work_budget`): status 4 once spent.
    max_wall : float, optional
        Wall-time budget [s]: status 5 once spent (checked between chunks).
    progress : bool, optional
        Show the bar: default on a terminal, in the main thread only.

    Returns
    -------
    states : array (len(timepts), n)
        Rows past the stopping time are NaN.
    status : int
        A code of :class:`nhcontrol.outcomes.Outcome` (0: reached ``timepts[-1]``).
    t_stop : float
    counts : int array (4,)
        Right-hand sides, Jacobians, Newton-matrix inversions, steps.
    """
    t = np.array(timepts, dtype=float)  # a private copy (see FastLoop.prm)
    if t.ndim != 1 or t.size < 2 or not np.all(np.diff(t) > 0):
        raise ValueError("timepts must be at least two increasing times")
    if max_wall is not None and not max_wall > 0:
        raise ValueError(f"max_wall must be a number of seconds > 0, got {max_wall!r}")
    m, prm = fl.module.module, fl.prm
    budget = work_budget(t[-1] - t[0], max_step) if max_nfev is None else int(max_nfev)
    watch = RunWatch(t[0], t[-1], max_wall, progress)
    try:
        result = integrator()(m.rhs, m.box, prm, fl.x0.copy(), t, float(rtol), float(atol),
                              float(max_step), float(bound), budget, watch)
    finally:
        watch.close()
    if result[1] == FAULTED:
        raise fault_error(fl, prm)
    return result


#: The integrator's status for a right-hand side that failed: a kernel raised.
FAULTED = int(Outcome.FAULTED)


def fault_error(fl: FastLoop, prm) -> SimulationError:
    """The error of a kernel that raised inside a compiled evaluation, naming its block.

    numba cannot pass an exception out of the integrator's first-class
    functions, so the compiled loop records the kernel, the time and the
    state (:mod:`nhcontrol.fast.compile`, ``FAULT``); the kernel is called
    there again from Python, where its exception keeps its message.
    """
    m = fl.module.module
    site = int(prm[m.FAULT])
    if not site:
        return SimulationError("a compiled evaluation failed without a fault record",
                               outcome=Outcome.FAULTED)
    block, role, kernel, x0, nx, u0, nu, p0, p1, header = m.SITES[site - 1]
    t = float(prm[m.FAULT + 1])
    y = np.array(prm[m.FAULT + 2:m.FAULT + 2 + fl.x0.size])
    if p0 < 0:  # a block with a table: its range is in the table header
        p0, p1 = int(prm[header]), int(prm[header + 1])
    try:
        getattr(m, kernel)(t, y[x0:x0 + nx].copy(), np.array(prm[u0:u0 + nu]),
                           np.array(prm[p0:p1]))
        why = "it raised in compiled code (called again from Python, it did not)"
    except Exception as exc:  # noqa: BLE001 - whatever the kernel raised, reported
        why = " ".join(str(exc).split()) or type(exc).__name__
    return SimulationError(f"block {block!r} failed at t = {t:.4g} s ({role} kernel): {why}; "
                           f"state {describe_state(fl.state_labels, y)}",
                           outcome=Outcome.FAULTED, t=t, state=y)


class RunWatch:
    """Between two chunks of a run (or two steps of python-control's): the wall budget
    and the progress bar. ``watch(t)`` is True once ``max_wall`` [s] is spent."""

    def __init__(self, t0, t1, max_wall, progress):
        self.start, self.t0, self.t1, self.max_wall = time.perf_counter(), t0, t1, max_wall
        if progress is None:
            progress = threading.current_thread() is threading.main_thread()
        self.progress, self.bar = progress, None

    def __call__(self, t: float) -> bool:
        elapsed = time.perf_counter() - self.start
        if self.progress and self.bar is None and elapsed > PROGRESS_AFTER:
            from tqdm.auto import tqdm
            self.bar = tqdm(total=round(self.t1 - self.t0, 6), unit="s", desc="simulate",
                            disable=None, leave=False)  # None: quiet unless a terminal
        if self.bar is not None:
            self.bar.update(round(t - self.t0, 6) - self.bar.n)
        return self.max_wall is not None and elapsed > self.max_wall

    def close(self):
        if self.bar is not None:
            self.bar.close()


def signals(fl: FastLoop, timepts, states) -> np.ndarray:
    """The loop's outputs (rows, :attr:`FastLoop.output_labels`) at the sample times.

    Raises
    ------
    SimulationError
        A kernel raised at a sample (:func:`fault_error`).
    """
    prm = fl.prm
    out = fl.module.module.outputs_series(np.array(timepts, float),
                                          np.ascontiguousarray(states, dtype=float), prm)
    if prm[fl.module.module.FAULT]:
        raise fault_error(fl, prm)
    return out


def run_metrics(fl: FastLoop, timepts, rtol=1e-6, atol=1e-8, max_step=0.01, bound=1e3,
                transient: float = 5.0, tol: float = 0.01, max_nfev=None):
    """One run's :func:`nhcontrol.metrics.metrics`, without building a response (Monte Carlo).

    Integrates, evaluates the outputs at ``timepts`` (compiled, without the
    GIL) and computes the metrics on them (the plant outputs the true ``v, omega``):
    no ``TimeResponseData``, no labels dict per sample, no progress bar.

    Returns
    -------
    metrics : dict or None
        None if the run stopped early.
    signals : array (outputs, len(timepts))
        In the order of ``fl.output_labels``.
    status, t_stop, counts
        As :func:`integrate` returns them.
    """
    t = np.ascontiguousarray(timepts, dtype=float)
    states, status, t_stop, counts = integrate(fl, t, rtol, atol, max_step, bound,
                                               max_nfev=max_nfev, progress=False)
    sig = signals(fl, t, states)
    labels = list(fl.output_labels)
    if status:
        return None, sig, status, t_stop, counts
    resp = SimpleNamespace(time=t, output_labels=labels, outputs=sig)
    return metrics(resp, transient=transient, tol=tol), sig, status, t_stop, counts


def check_overrides(loop, params: dict | None) -> dict:
    """``params`` if every key is one of the loop's params, else a ParameterError naming it."""
    for key in sorted(set(params or {}) - set(loop.params)):
        prefix = key.split("_", 1)[0] + "_"
        for b in loop.syslist:  # the block whose parameters share the prefix
            own = sorted(k for k in b.params if k.startswith(prefix))
            if own:
                raise ParameterError(f"block {b.name!r} has no parameter {key!r}; its "
                                     f"parameters: {', '.join(sorted(b.params))}")
        raise ParameterError(f"the loop has no parameter {key!r}; its blocks' parameters: "
                             f"{', '.join(sorted(loop.params))}")
    return dict(params or {})


#: Samples per call of the compiled stepper (a few milliseconds): Ctrl-C, the
#: wall budget and the progress bar are looked at between two calls.
CHUNK_SAMPLES = 2048


def step_samples(fl: FastLoop, times, bound=1e3, max_wall=None, progress=None):
    """Step a sampled-data :class:`FastLoop` through the sample instants ``times``.

    Each sample is the one of :func:`nhcontrol.sampled.sampled`: the inputs
    evaluated at the instant and held, RK4 substeps for the continuous blocks,
    the update of the discrete ones.

    Returns
    -------
    states : array (len(times), n)
        Rows after a bad sample are NaN.
    outputs : array (outputs, len(times))
    bad : int
        The first sample whose state is not finite or beyond ``bound`` (-1: none).
    spent : bool
        The wall budget ran out (the rows not reached are NaN).
    """
    times = np.ascontiguousarray(times, dtype=float)
    m, n = fl.module.module, fl.x0.size
    if not getattr(m, "SAMPLED", False):
        raise KernelError("step_samples takes a sampled-data loop (the loop is continuous)")
    states = np.full((times.size, n), np.nan)
    out = np.full((len(fl.output_labels), times.size), np.nan)
    y, prm = fl.x0.copy(), fl.prm
    h, sub = fl.settings["dt"], fl.settings["substeps"]
    watch = RunWatch(times[0], times[-1], max_wall, progress)
    try:
        for k0 in range(0, times.size, CHUNK_SAMPLES):
            k1 = min(k0 + CHUNK_SAMPLES, times.size)
            bad = m.run_samples(times, k0, k1, y, prm, h, sub, states, out, float(bound))
            if prm[m.FAULT]:
                raise fault_error(fl, prm)
            if bad >= 0:  # its row is the bad state (rows after it stay NaN)
                return states, out, int(bad), False
            if watch(times[k1 - 1]) and k1 < times.size:
                return states, out, -1, True
    finally:
        watch.close()
    return states, out, -1, False
