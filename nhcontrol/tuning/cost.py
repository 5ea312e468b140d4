"""A trial's Monte Carlo and its robust cost.

A trial runs the loop with its gains on M draws. Draw i is the Monte Carlo
draw of :mod:`nhcontrol.montecarlo`: ``SeedSequence(seed, spawn_key=(i,))``
gives the true parameters (uniform within ±F of nominal) and the
disturbance's phase. Where the loop has a seeded signal (measurement noise,
pose dropouts), draw i also has its own noise seed, :func:`nhcontrol.montecarlo.noise_seed_of`
of the evaluation's noise seed and i, as ``montecarlo(noise_per_draw=True)``
(``noise_per_draw=False``: one sequence, the noise seed's, for every draw).
Every trial sees the same draws, so trials differ by their gains alone
(common random numbers), and a draw's metrics are those ``nhcontrol
montecarlo`` gives for the same seeds and settings: the draws run on
montecarlo's own runner, :func:`nhcontrol.montecarlo.run_tasks`, without
traces (a chunk a dead worker lost is retried once, as in ``montecarlo``).

Per draw the metrics of :func:`nhcontrol.metrics.metrics` (after the transient
``min(5 s, t_final / 2)``, as ``montecarlo``, on its output grid of 10 ms),
and with a DC motor its demand on the same grid: the armature current the
torque command asks, |τcmd| / (η N kt), and the voltage the drive asks,
R i + ke N ϖ (ϖ the wheel speed, i within i_max: the kernel
:func:`nhcontrol.blocks.actuators.inversion_demand`, which the drive clips at
V_max), their peaks and the fraction of the samples at which they exceed i_max
and V_max.

The cost of a trial (:func:`robust_cost`)::

    cost = P_q(error) + w_effort · P_q(effort_abs) + w_chattering · P_q(chattering)

P_q the q-th percentile over the draws (numpy's linear interpolation),
``error`` the error metric (default: ``final_position_error`` for posture,
``max_position_error`` after the transient for tracking), ``effort_abs`` =
∫ |τr| + |τl| dt [N·m·s], ``chattering`` the total variation of the torque
command [N·m]; the weights are in m per N·m·s and m per N·m.
"""

from __future__ import annotations

import functools
import math
import os
from concurrent.futures import Executor
from dataclasses import dataclass

import numpy as np

from ..blocks.actuators import MOTOR_NAMES, inversion_demand
from ..checks import output_times, solver_options
from ..exceptions import ParameterError
from ..fast import FastLoop
from ..kernel import kernel
from ..montecarlo import (
    STATUS_COLUMNS,
    compiled_or_built,
    draw_tasks,
    metric_names,
    noise_seed_of,
    run_tasks,
    with_noise_seeds,
)
from ..run import RUN_DEFAULTS
from ..simulate import build

__all__ = ["Evaluation", "evaluate", "robust_cost", "OBJECTIVES", "MOTOR_COLUMNS",
           "default_error", "transient_of"]

#: The objectives of a multi-objective study and the metric each is the percentile of.
OBJECTIVES = {"error": None, "effort": "effort_abs", "chattering": "chattering",
              "peak_torque": "peak_torque"}
#: Per-draw columns of a loop with a DC motor: peak current and voltage demand [A, V], and
#: the fraction of the output samples at which a wheel's demand exceeds its limit [-].
MOTOR_COLUMNS = ("max_current_demand", "max_voltage_demand", "current_saturation",
                 "voltage_saturation")
#: Relative slack of the motor limits (the drive's own clipping lands exactly on them).
MOTOR_SLACK = 1e-9


def _seeded(spec) -> bool:
    """The loop has a signal its seed draws (measurement noise, pose dropouts)."""
    return bool(spec.noise) or bool(spec.pose_dropout)


def _base(spec, executor):
    """The loop of ``spec`` compiled, or on python-control (threads only); and its setup."""
    setup = build(spec)
    return compiled_or_built(setup, executor), setup


def default_error(spec) -> str:
    """The error metric of the cost: the final position error for posture, else the
    largest position error after the transient."""
    return "final_position_error" if spec.posture else "max_position_error"


def transient_of(t_final: float) -> float:
    """Start of the "after the transient" window [s], as ``nhcontrol montecarlo``'s."""
    return min(5.0, t_final / 2)


def _motor_constants(spec) -> np.ndarray | None:
    """The DC motor's kernel vector (:data:`~nhcontrol.blocks.actuators.MOTOR_NAMES`), or
    None without one."""
    if spec.actuator is None or spec.actuator.name != "dc_motor":
        return None
    return np.array([float(spec.actuator_params[n]) for n in MOTOR_NAMES])


@kernel
def _voltage_demand(tau_cmd, wheel_speed, p):
    """The drive's voltage demand at every sample (:func:`inversion_demand`) [V]."""
    out = np.empty(tau_cmd.size)
    for k in range(tau_cmd.size):
        out[k] = inversion_demand(tau_cmd[k], wheel_speed[k], p)
    return out


def _motor_demand(sig: dict, motor: np.ndarray) -> dict:
    """Peak current and voltage demand of the torque command, and the fraction of the
    output samples at which a wheel's demand exceeds its limit (``ChunkTask.extra_columns``:
    ``motor`` the motor's kernel vector)."""
    m = dict(zip(MOTOR_NAMES, motor))
    k = m["eta"] * m["N"] * m["kt"]  # the torque of one ampere
    v_max, i_max = m["V_max"], m["i_max"]
    out = dict.fromkeys(MOTOR_COLUMNS, 0.0)
    for side in ("r", "l"):
        tau = np.ascontiguousarray(sig[f"tau_{side}"], dtype=float)
        i = tau / k  # the current the command asks
        speed = sig.get(f"omega_{side}")
        speed = np.zeros(tau.size) if speed is None else np.ascontiguousarray(speed, float)
        volts = np.abs(_voltage_demand(tau, speed, motor))  # the drive's V*, unclipped
        over_i = np.abs(i) > i_max * (1 + MOTOR_SLACK)
        over_v = volts > v_max * (1 + MOTOR_SLACK)
        for name, value in (("max_current_demand", float(np.abs(i).max())),
                            ("max_voltage_demand", float(volts.max())),
                            ("current_saturation", float(over_i.mean())),
                            ("voltage_saturation", float(over_v.mean()))):
            out[name] = max(out[name], value)
    return out


@dataclass
class Evaluation:
    """The draws of one set of gains.

    Attributes
    ----------
    table : dict of str to array
        Per draw: ``draw``, ``status`` (:class:`~nhcontrol.outcomes.Outcome`),
        the metrics (NaN for a failed draw) and, with a DC motor,
        :data:`MOTOR_COLUMNS`.
    causes : list of str
        Each failed draw's cause, ``"draw i: ..."``.
    seconds : float
        Wall time of the draws.
    """

    table: dict
    causes: list
    seconds: float

    @property
    def failed(self) -> int:
        return int(np.count_nonzero(self.table["status"] != 0))

    def percentile(self, column: str, q: float) -> float:
        """The q-th percentile of ``column`` over the draws (NaN if any draw failed)."""
        col = self.table[column]
        return float(np.percentile(col, q)) if np.all(np.isfinite(col)) else math.nan

    def max(self, column: str) -> float:
        col = self.table[column]
        return float(col.max()) if np.all(np.isfinite(col)) else math.nan


def evaluate(spec, draws: int, seed: int, uncertainty: float, executor: Executor | None = None,
             workers: int | None = None, transient: float | None = None,
             noise_per_draw: bool = True) -> Evaluation:
    """Run the loop ``spec`` on ``draws`` Monte Carlo draws; per-draw metrics.

    Parameters
    ----------
    spec : LoopSpec
        The loop (its gains); its ``seed`` is the noise seed, its own
        uncertainty is replaced by each draw's parameters.
    draws, seed, uncertainty
        The draws: ``SeedSequence(seed, spawn_key=(i,))`` for i < draws,
        within ±``uncertainty`` of nominal (as :func:`nhcontrol.montecarlo`).
    executor : concurrent.futures.Executor, optional
        Runs the chunks (threads, processes, dask's ``Client.get_executor()``);
        default: here, in this thread, when ``workers`` is 1 or None, else a
        thread pool made for the call.
    transient : float, optional
        Start of the "after transient" window [s] (default :func:`transient_of`).
    noise_per_draw : bool
        With measurement noise or dropouts, draw i's noise seed is
        :func:`~nhcontrol.montecarlo.noise_seed_of` of ``spec.seed`` and i (default); False: every
        draw sees the sequence of ``spec.seed``.

    Returns
    -------
    Evaluation

    Examples
    --------
    >>> import nhcontrol
    >>> from nhcontrol.tuning import evaluate
    >>> spec = nhcontrol.resolve("posture", t_final=2.0)
    >>> ev = evaluate(spec, 3, seed=1, uncertainty=0.2)
    >>> ev.failed, len(ev.table["final_position_error"])
    (0, 3)
    """
    import time

    dt = RUN_DEFAULTS["dt"]
    timepts = output_times(spec.t_final, dt)
    tol = solver_options(RUN_DEFAULTS["rtol"], RUN_DEFAULTS["atol"], RUN_DEFAULTS["max_step"],
                         RUN_DEFAULTS["bound"], spec.t_final)
    n_workers = int(workers or 1)
    chunk_size = max(1, min(50, math.ceil(draws / (4 * n_workers))))
    transient = transient_of(spec.t_final) if transient is None else transient
    if not 0 <= transient < spec.t_final:
        raise ParameterError(f"transient = {transient:g} s must lie in [0, t_final = "
                             f"{spec.t_final:g} s)")
    base, setup = _base(spec, executor)
    motor = _motor_constants(spec)
    draw_args = dict(keep_traces=False,
                     extra_columns=None if motor is None else
                     functools.partial(_motor_demand, motor=motor))
    if noise_per_draw and _seeded(spec) and not isinstance(base, FastLoop):
        # python-control's loop: one loop per draw, with the draw's noise seed
        tasks = []
        for i in range(draws):
            s = spec.replace(seed=noise_seed_of(spec.seed, i))
            tasks += draw_tasks(_base(s, executor)[0], s, [i], seed, uncertainty, chunk_size,
                                timepts, tol, transient, **draw_args)
    else:
        tasks = draw_tasks(base, spec, range(draws), seed, uncertainty, chunk_size, timepts,
                           tol, transient, **draw_args)
        if noise_per_draw and _seeded(spec):  # each draw's noise tables into the one loop
            tasks = with_noise_seeds(tasks, setup, spec.seed)
    start = time.perf_counter()
    results = run_tasks(tasks, executor, n_workers, progress=False)
    seconds = time.perf_counter() - start
    rows = [r for res in results for r in res.rows]
    # the same columns whatever the outcome (every draw may have failed)
    names = list(dict.fromkeys([*STATUS_COLUMNS, *metric_names(tasks[0]),
                                *(MOTOR_COLUMNS if motor is not None else ()),
                                *(k for r in rows for k in r if k != "cause")]))
    table = {"draw": np.arange(draws, dtype=float)}
    for name in names:
        table[name] = np.array([r.get(name, np.nan) for r in rows], dtype=float)
    causes = [f"draw {i}: {r['cause']}" for i, r in enumerate(rows) if "cause" in r]
    return Evaluation(table, causes, seconds)


def robust_cost(ev: Evaluation, error: str, q: float, weights: dict) -> dict:
    """The cost terms of an evaluation (:mod:`nhcontrol.tuning.cost`).

    Returns
    -------
    dict
        ``error``, ``effort``, ``chattering``, ``peak_torque`` (each its
        q-th percentile over the draws), ``max_peak_torque`` (the largest over
        the draws) and ``cost`` = error + w_effort effort + w_chattering
        chattering.
    """
    out = {"error": ev.percentile(error, q),
           **{k: ev.percentile(col, q) for k, col in OBJECTIVES.items() if col is not None},
           "max_peak_torque": ev.max("peak_torque")}
    out["cost"] = (out["error"] + weights.get("effort", 0.0) * out["effort"]
                   + weights.get("chattering", 0.0) * out["chattering"])
    return out


def cpu_workers(workers: int | None) -> int:
    """``workers``, or the CPU count."""
    return int(workers or os.cpu_count() or 1)
