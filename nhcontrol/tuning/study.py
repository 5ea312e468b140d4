"""Robust gain design with Optuna: :func:`tune`, the study's trials and their objective.

A run of :func:`tune` checks its arguments, opens the study in its storage
(:mod:`~nhcontrol.tuning.storage`: a stored study with other settings is refused),
runs trials with the seeded sampler (:mod:`~nhcontrol.tuning.sampler`) until the
study has ``trials`` finished ones, chooses the best gains (the recheck on fresh
draws), judges them and the baseline gains on held-out draws, and writes the
record (:mod:`~nhcontrol.tuning.report`, :mod:`~nhcontrol.tuning.figures`).

A trial proposes gains, checks the constraints that need no simulation, runs its
draws (:mod:`~nhcontrol.tuning.cost`), checks the others
(:mod:`~nhcontrol.tuning.constraints`) and returns the robust cost; a candidate
that violates a constraint is pruned with the constraint's name. A trial that
raises is recorded failed (``rejected_by = error``, the exception in
``reason``) and the run goes on. ``trials`` is the total the study should
reach, counting the finished trials (complete or rejected): a second run
completes the rest, a larger number adds trials. Several workers on one study
each run until the study has that many (it may end with a few more, one per
worker, by the trials under way when it reached them).
"""

from __future__ import annotations

import dataclasses
import math
import os
import socket
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass

from ..checks import number, whole
from ..checks import seed as check_seed
from ..exceptions import ParameterError
from ..io import _fault_point
from .common import load_optuna
from .constraints import (
    Constraints,
    Rejected,
    analysis_refusal_of,
    post_check,
    pre_check,
)
from .cost import (
    MOTOR_COLUMNS,
    OBJECTIVES,
    Evaluation,
    cpu_workers,
    default_error,
    evaluate,
    robust_cost,
)
from .report import (
    PARETO_FILES,
    TUNE_FILES,
    TuneResult,
    best_and_front,
    best_gains_of,
    summary_of,
    timing_of,
    trial_rows,
    versions_of,
)
from .sampler import SAMPLERS, reseeded_sampler
from .space import search_space
from .storage import fail_stale, open_storage, open_study, settings_record, storage_url

__all__ = ["tune", "ERROR_METRICS"]

#: The metrics the error term may be (:func:`nhcontrol.metrics.metrics`), SI units.
ERROR_METRICS = ("final_position_error", "max_position_error", "rms_position_error",
                 "max_heading_error", "final_heading_error")


# ------------------------------------------------------------------ the run

@dataclass(frozen=True)
class _Run:
    """The checked settings of one :func:`tune` run: built once by :func:`tune` and given
    to its steps (with the draws' executor by :func:`_pooled`).

    :meth:`evaluate` runs draws of a loop, :meth:`cost` scores them
    (:func:`~nhcontrol.tuning.cost.robust_cost`, looked up in this module).
    """

    # the loop: spec_of(ctrl, est, noise) with these gains (None: the entry's) and noise
    # seed; base, its baseline (spec_of(None, None)); space, the gains tuned
    spec_of: Callable
    base: object
    space: object
    # the constraints; refusal: why the analysis does not apply (None: it does)
    constraints: Constraints
    refusal: str | None
    # the cost: P_percentile of the error metric + weights; or several objectives
    error: str
    percentile: float
    weights: dict
    objectives: list
    # the tuning's draws, and the held-out and recheck draws (seeds other than seed;
    # noise seeds: the properties)
    draws: int
    seed: int
    noise_seed: int
    noise_per_draw: bool
    uncertainty: float
    holdout_seed: int
    holdout_draws: int
    recheck: int
    recheck_draws: int
    recheck_seed: int
    # the study: trials, the target of finished ones; sampler, its kind; its name and URL
    trials: int
    sampler: str
    name: str
    url: str
    # the draws' executor (None: a pool of workers threads in _pooled, else this thread)
    executor: object
    workers: int | None
    # the record: the command line, and the start (time.perf_counter)
    command: str | None
    start: float

    @property
    def multi(self) -> bool:
        """Several objectives (NSGA-II, a Pareto front)."""
        return len(self.objectives) > 1

    @property
    def holdout_noise_seed(self) -> int:
        """The noise seed of the held-out draws."""
        return self.noise_seed + 1

    @property
    def recheck_noise_seed(self) -> int:
        """The noise seed of the recheck draws."""
        return self.noise_seed + 2

    def evaluate(self, spec, n: int, seed: int) -> Evaluation:
        """``n`` draws of the loop ``spec`` from ``seed``, on the run's executor."""
        return evaluate(spec, n, seed, self.uncertainty, executor=self.executor,
                        noise_per_draw=self.noise_per_draw)

    def cost(self, ev: Evaluation) -> dict:
        """The robust cost's terms of the draws ``ev`` (:func:`robust_cost`)."""
        return robust_cost(ev, self.error, self.percentile, self.weights)


# ----------------------------------------------------------------------- tune

def tune(reference=None, *, system=None, controller=None, estimator=None, robot=None,
         trials: int = 50, draws: int = 20, seed: int = 0, uncertainty: float = 0.2,
         noise_seed: int = 0, noise_per_draw: bool = True, space=None,
         error: str | None = None, percentile: float = 95.0,
         weights: dict | None = None, objectives=("error",), constraints=None,
         sampler: str = "tpe", storage: str | None = None, study: str = "nhcontrol-tune",
         out=None, holdout_seed: int | None = None, holdout_draws: int | None = None,
         recheck: int = 5, recheck_draws: int | None = None,
         executor=None, workers: int | None = None, progress: bool | None = None,
         command: str | None = None, **settings) -> TuneResult:
    """Tune a loop's controller and estimator gains against a robust Monte Carlo cost.

    Each trial of an Optuna study proposes gains, checks the constraints that
    need no simulation (:mod:`nhcontrol.tuning.constraints`), runs the loop
    on ``draws`` Monte Carlo draws (:mod:`nhcontrol.tuning.cost`), checks the
    others, and scores the draws by the q-th percentile of the error plus
    weighted effort and chattering. A candidate that violates a constraint is
    rejected (pruned) with the constraint's name. At the end the best gains
    and the baseline gains are judged on held-out draws the study never saw.

    Parameters
    ----------
    reference : str, optional
        A registered reference (default ``"circle"``).
    system, controller, estimator, robot : str, optional
        Registered names, as for :func:`nhcontrol.simulate`.
    trials : int
        The number of finished trials (complete or rejected) the study should
        reach, >= 1; a stored study with fewer gets the rest.
    draws : int
        Monte Carlo draws per trial, >= 1.
    seed : int
        Root seed of the draws (:func:`nhcontrol.montecarlo`'s) and of the sampler.
    uncertainty : float
        Half-width F of the draws' parameters, in [0, 1).
    noise_seed : int
        Seed of the measurement noise of the tuning draws.
    noise_per_draw : bool
        With measurement noise (or pose dropouts), each draw has its own noise
        seed (:func:`~nhcontrol.montecarlo.noise_seed_of` of ``noise_seed``
        and its index; the default); False: every draw sees ``noise_seed``'s
        sequence, as :func:`nhcontrol.montecarlo`.
    space : mapping or iterable, optional
        The gains to tune and their bounds (:func:`~nhcontrol.tuning.search_space`):
        ``{"k1": (0.5, 10.0), "eps": None}``; default the entry's defaults.
    error : str, optional
        The error metric (:data:`ERROR_METRICS`); default ``final_position_error``
        for posture, ``max_position_error`` (after the transient) for tracking.
    percentile : float
        q of the cost's percentiles, in (0, 100] (default 95).
    weights : dict, optional
        ``{"effort": w1, "chattering": w2}``, finite and >= 0 (default 0):
        cost = P_q(error) + w1 P_q(effort) + w2 P_q(chattering).
    objectives : sequence of str or str
        ``("error",)`` (one objective: the cost) or several of
        :data:`~nhcontrol.tuning.cost.OBJECTIVES` (``"error,chattering"``):
        NSGA-II and a Pareto front.
    constraints : Constraints or dict, optional
        Thresholds (:class:`~nhcontrol.tuning.Constraints`).
    sampler : {"tpe", "random"}
        The single-objective sampler (:mod:`~nhcontrol.tuning.sampler`: why TPE).
    storage : str, optional
        A database URL; default SQLite in ``out`` (``sqlite:///OUT/study.db``),
        in memory without ``out``.
    study : str
        The study's name in the storage.
    out : path, optional
        Write the result set there (:meth:`TuneResult.write`); checked first.
    holdout_seed : int, optional
        Root seed of the held-out draws and their noise (default ``seed + 1``
        and ``noise_seed + 1``); must differ from ``seed``.
    holdout_draws : int, optional
        Held-out draws (default ``draws``).
    recheck : int
        The best gains are chosen among the ``recheck`` trials of least cost by
        their cost on fresh draws (seed and noise seed: the first of ``seed + 2``,
        ``seed + 3`` ... that is neither ``seed`` nor ``holdout_seed``), against
        the winner's curse of a percentile over few draws; 0 or 1: the trial of
        least cost (default 5). One objective only.
    recheck_draws : int, optional
        Draws of the recheck (default ``draws``).
    executor : concurrent.futures.Executor, optional
        Runs each trial's draws (threads, processes, a dask client's
        ``get_executor()``); default a thread pool of ``workers`` threads.
    workers : int, optional
        Threads of the default pool (default: the CPU count).
    progress : bool, optional
        A progress bar: trials finished, best cost, rejections (default: on a
        terminal).
    command : str, optional
        The command line, recorded in ``best_gains.json``.
    **settings
        The loop, as for :func:`nhcontrol.simulate`: ``t_final``, ``noise``,
        ``sample_time``, ``actuator``, ``tau_max``, ``disturbance``, ``gains``
        and ``estimator_gains`` (the baseline) ...

    Returns
    -------
    TuneResult

    Raises
    ------
    ValueError
        Bad input, before any trial and with the stored study untouched: bounds
        with lower > upper, a negative or NaN weight, zero trials, an
        unwritable storage, a stored study whose settings differ.

    See Also
    --------
    nhcontrol.montecarlo : the draws of a trial, for given gains.

    Notes
    -----
    ``trials`` counts the study's finished trials, whichever run made them:
    interrupt a run and run it again, and it completes the rest.

    Examples
    --------
    A small study of the posture loop's k1 and δ under state feedback:

    >>> import nhcontrol
    >>> res = nhcontrol.tune("posture", trials=3, draws=2, t_final=2.0, workers=1,
    ...                      space={"k1": (1.0, 5.0), "delta": (1e-4, 1e-2)}, progress=False)
    >>> res.summary["trials"]["finished"], sorted(res.best_gains["gains"])[:3]
    (3, ['a1', 'a2', 'delta'])
    >>> res.summary["evaluation"]["held_out"]["seed"]
    1
    """
    start = time.perf_counter()
    load_optuna()  # imported, and its logging quiet
    trials = whole("trials", trials, 1, what="a whole number of trials >= 1")
    draws = whole("draws", draws, 1, what="a whole number of draws >= 1")
    seed = check_seed(seed)
    noise_seed = check_seed(noise_seed, "noise_seed")
    uncertainty = number("uncertainty", uncertainty, lambda v: 0 <= v < 1,
                         "a relative half-width in [0, 1)")
    percentile = number("percentile", percentile, lambda v: 0 < v <= 100, "in (0, 100]")
    weights, objectives, kind = _check_cost(weights, objectives, sampler)
    other_draws = _check_other_draws(seed, draws, holdout_seed, holdout_draws, recheck,
                                     recheck_draws)
    name = _check_name(study)
    if workers is not None:
        workers = whole("workers", workers, 1)
    constraints = _check_constraints(constraints)

    spec_of = _loop(settings, noise_seed, reference=reference, system=system,
                    controller=controller, estimator=estimator, robot=robot)
    base = spec_of(None, None)
    space = search_space(base, space)
    error = _check_error(error, base)
    refusal = _check_analysis(base, constraints)
    url = storage_url(storage, out)
    _prepare_out(out, storage)
    run = _Run(spec_of=spec_of, base=base, space=space, constraints=constraints,
               refusal=refusal, error=error, percentile=percentile, weights=weights,
               objectives=objectives, trials=trials, draws=draws, seed=seed,
               noise_seed=noise_seed, noise_per_draw=bool(noise_per_draw),
               uncertainty=uncertainty, **other_draws, sampler=kind, name=name, url=url,
               executor=executor, workers=workers, command=command, start=start)
    record = _settings_record(run)
    storage_obj = open_storage(url)
    baseline_params = space.baseline_params() if space.baseline_inside() else None
    with _result_set(out, run.multi) as rs:
        result = _run_study(run, storage_obj, record, baseline_params, progress)
        if rs is not None:
            result.write_into(rs)
    return result


def _settings_record(run: _Run) -> dict:
    """The settings stored with the study (a stored study with others is refused)."""
    return settings_record(run.base, run.space, dict(
        trials=run.trials, draws=run.draws, seed=run.seed, noise_seed=run.noise_seed,
        noise_per_draw=run.noise_per_draw, uncertainty=run.uncertainty,
        error=run.error, percentile=run.percentile, weights=run.weights,
        objectives=run.objectives, constraints=run.constraints.record(),
        sampler=run.sampler))


def _run_study(run: _Run, storage, record: dict, baseline_params, progress) -> TuneResult:
    """Open the study in ``storage`` (its first trial ``baseline_params``), run its trials,
    choose the best gains and judge them."""
    study = open_study(storage, run.url, run.name, record, ["minimize"] * len(run.objectives),
                       reseeded_sampler(run.sampler, run.seed), baseline_params)
    worker = _worker_of(study)
    with _pooled(run) as run:
        limits, baseline_eval = _limits(run)
        _optimize(study, _objective(run, limits, worker), run.trials, progress, run.multi)
        chosen = _recheck(study, run, limits)
        return _result(study, run, record, baseline_eval, chosen)


# ------------------------------------------------------------- tune's steps

def _check_cost(weights, objectives, sampler: str) -> tuple[dict, list[str], str]:
    """The cost's weights, the objectives, and the sampler's kind for them."""
    weights = _check_weights(weights)
    objectives = _check_objectives(objectives)
    if len(objectives) > 1 and any(weights.values()):
        raise ParameterError("cost weights apply to one objective; with several objectives "
                             "each is its own percentile")
    if sampler not in SAMPLERS:
        raise ParameterError(f"sampler must be one of {', '.join(SAMPLERS)}, got {sampler!r}")
    return weights, objectives, sampler if len(objectives) == 1 else "nsga2"


def _check_weights(weights) -> dict:
    weights = dict(weights or {})
    unknown = sorted(set(weights) - {"effort", "chattering"})
    if unknown:
        raise ParameterError(f"unknown cost weight(s) {unknown}; the weights: effort, "
                             f"chattering")
    out = {}
    for k in ("effort", "chattering"):
        v = weights.get(k, 0.0)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                or v < 0:
            raise ParameterError(f"cost weight {k} must be a finite number >= 0, got {v!r}")
        out[k] = float(v)
    return out


def _check_objectives(objectives) -> list[str]:
    if isinstance(objectives, str):
        objectives = [o.strip() for o in objectives.split(",")]
    objectives = list(objectives or ["error"])
    bad = [o for o in objectives if o not in OBJECTIVES]
    if bad or not objectives or len(set(objectives)) != len(objectives):
        raise ParameterError(f"objectives must be distinct names of {', '.join(OBJECTIVES)}, "
                             f"got {','.join(map(str, objectives))!r}")
    return objectives


def _check_other_draws(seed: int, draws: int, holdout_seed, holdout_draws, recheck,
                       recheck_draws) -> dict:
    """The held-out and the recheck draws: ``holdout_seed``, ``holdout_draws``,
    ``recheck``, ``recheck_draws``, ``recheck_seed`` (:class:`_Run`'s fields), each seed
    other than the tuning's."""
    holdout_seed = seed + 1 if holdout_seed is None else check_seed(holdout_seed,
                                                                     "holdout_seed")
    if holdout_seed == seed:
        raise ParameterError(f"holdout_seed must differ from seed ({seed}): the held-out draws "
                             f"are draws the tuning never saw")
    holdout_draws = draws if holdout_draws is None else whole(
        "holdout_draws", holdout_draws, 1, what="a whole number of draws >= 1")
    recheck = whole("recheck", recheck, 0, what="a whole number of trials >= 0")
    recheck_draws = draws if recheck_draws is None else whole(
        "recheck_draws", recheck_draws, 1, what="a whole number of draws >= 1")
    recheck_seed = next(k for k in range(seed + 2, seed + 5) if k not in (seed, holdout_seed))
    return dict(holdout_seed=holdout_seed, holdout_draws=holdout_draws, recheck=recheck,
                recheck_draws=recheck_draws, recheck_seed=recheck_seed)


def _check_name(study) -> str:
    if not isinstance(study, str) or not study.strip():
        raise ParameterError(f"study must be a name, got {study!r}")
    return study.strip()


def _check_constraints(constraints) -> Constraints:
    if isinstance(constraints, dict):
        constraints = Constraints(**constraints)
    constraints = constraints or Constraints()
    if not isinstance(constraints, Constraints):
        raise ParameterError(f"constraints must be a Constraints or a dict, got "
                             f"{type(constraints).__name__}")
    return constraints


def _loop(settings: dict, noise_seed: int, **names):
    """``spec_of(ctrl, est, noise=noise_seed)``: the loop of ``settings`` and the registered
    ``names``, nominal (the draws perturb it), with these gains (None: the entry's)."""
    from ..spec import resolve
    loop = dict(settings, **names)
    for k in ("uncertainty", "seed"):
        if k in settings:
            raise ParameterError(f"{k} is the tuning's own argument (the draws'), not a loop "
                                 f"setting")

    def spec_of(ctrl, est, noise=noise_seed):
        given = dict(loop)
        if ctrl is not None:
            given["gains"] = dict(ctrl)
        if est is not None:
            given["estimator_gains"] = dict(est)
        return resolve(**given, uncertainty=0.0, seed=noise)

    return spec_of


def _check_error(error: str | None, base) -> str:
    error = default_error(base) if error is None else error
    if error not in ERROR_METRICS:
        raise ParameterError(f"error must be one of {', '.join(ERROR_METRICS)}, got {error!r}")
    return error


def _check_analysis(base, constraints: Constraints) -> str | None:
    """Why the analysis does not apply to ``base`` (None: it does); refused with margins."""
    refusal = analysis_refusal_of(base)
    if constraints.margins and refusal is not None:
        raise ParameterError(f"{', '.join(f'min_{k}' for k in constraints.margins)} cannot "
                             f"apply: {refusal}")
    return refusal


def _prepare_out(out, storage) -> None:
    """Check ``out`` for the result set; make it for the default storage, its ``study.db``."""
    if out is None:
        return
    from ..io import check_out_dir
    out_dir = check_out_dir(out)
    if storage is None:
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ParameterError(f"cannot make the output directory {str(out)!r}: "
                                 f"{exc.strerror}") from None


def _result_set(out, multi: bool):
    """The result set of ``out`` for the tuning's files (a null context without ``out``)."""
    if out is None:
        from contextlib import nullcontext
        return nullcontext()
    from ..io import result_set
    names = list(TUNE_FILES) + (list(PARETO_FILES) if multi else [])
    return result_set(out, command="tune", names=names)


def _worker_of(study) -> str:
    """This worker's name, ``host:pid``, once the trials this host's dead workers left
    running are failed."""
    host = socket.gethostname()
    worker = f"{host}:{os.getpid()}"
    fail_stale(study, host)
    return worker


@contextmanager
def _pooled(run: _Run):
    """``run`` with its draws' executor: its own, else a pool of ``workers`` threads of its
    own (shut down on leaving), else None (the draws run in this thread)."""
    own_pool = None
    if run.executor is None and cpu_workers(run.workers) > 1:
        from concurrent.futures import ThreadPoolExecutor
        own_pool = ThreadPoolExecutor(max_workers=cpu_workers(run.workers))
    try:
        yield dataclasses.replace(run, executor=run.executor or own_pool)
    finally:
        if own_pool is not None:
            own_pool.shutdown(cancel_futures=True)


def _limits(run: _Run) -> tuple[dict, tuple | None]:
    """The thresholds as numbers, the baseline's where asked, and then the baseline's
    tuning draws and their cost's terms (else None)."""
    c = run.constraints
    wanted = {"max_peak_torque": c.max_peak_torque, "max_chattering": c.max_chattering}
    baseline = None
    if "baseline" in wanted.values():
        ev = run.evaluate(run.base, run.draws, run.seed)
        if ev.failed:
            raise ParameterError(f"a 'baseline' threshold needs the baseline's draws, and "
                                 f"{ev.failed} of them failed ({ev.causes[0]})")
        baseline = (ev, run.cost(ev))
    terms = baseline[1] if baseline else {}
    limits = {"max_peak_torque": terms.get("max_peak_torque") if wanted["max_peak_torque"]
              == "baseline" else wanted["max_peak_torque"],
              "max_chattering": terms.get("chattering") if wanted["max_chattering"]
              == "baseline" else wanted["max_chattering"]}
    return limits, baseline


def _objective(run: _Run, limits: dict, worker: str):
    """The study's objective: a trial's gains checked, drawn and scored (``worker`` runs
    it, ``limits`` the thresholds as numbers)."""
    optuna = load_optuna()

    def objective(trial):
        try:
            return attempt(trial)
        except KeyboardInterrupt:  # Optuna records the trial failed; say why
            trial.set_user_attr("rejected_by", "interrupted")
            trial.set_user_attr("reason", "interrupted (SIGINT)")
            raise

    def attempt(trial):
        t0 = time.perf_counter()
        trial.set_user_attr("worker", worker)  # first: a killed trial's worker is known
        _fault_point("tune:trial")  # the tests' kill and interrupt, with a trial under way
        params = {b.name: trial.suggest_float(b.name, b.low, b.high, log=True)
                  for b in run.space.bounds}
        figures: dict = {}
        try:
            terms = _trial_terms(run, params, limits, figures)
        except Rejected as r:
            _record_figures(trial, figures, t0, r.name, r.reason)
            raise optuna.TrialPruned(f"{r.name}: {r.reason}") from None
        except Exception as exc:  # a failure of the trial itself: recorded failed, go on
            _record_figures(trial, figures, t0, "error",
                            " ".join(f"{type(exc).__name__}: {exc}".split()))
            raise
        _record_figures(trial, figures, t0)
        if not run.multi:
            return terms["cost"]
        return [terms[o] for o in run.objectives]

    return objective


def _trial_terms(run: _Run, params: dict, limits: dict, figures: dict) -> dict:
    """The cost's terms of the gains ``params`` (into ``figures`` with the motor's and the
    analysis'); :class:`Rejected` by the first constraint they violate."""
    c = run.constraints
    spec, _ = pre_check(run.spec_of, run.base, run.space, params, c, run.refusal is None,
                        figures)
    ev = run.evaluate(spec, run.draws, run.seed)
    terms = run.cost(ev)
    figures.update(terms)
    for col in MOTOR_COLUMNS:  # the largest over the draws
        if col in ev.table:
            figures[col] = ev.max(col)
    post_check(ev, terms, spec, limits, c.motor, c.motor_saturation)
    return terms


def _record_figures(trial, figures: dict, t0: float, name: str | None = None,
                    reason: str | None = None) -> None:
    """A trial's figures as one user attribute (one write to the storage), and a rejection's
    ``rejected_by`` and ``reason``."""
    figures = {k: (float(v) if math.isfinite(v) else None) for k, v in figures.items()}
    figures["seconds"] = time.perf_counter() - t0
    trial.set_user_attr("figures", figures)
    if name is not None:
        trial.set_user_attr("rejected_by", name)
        trial.set_user_attr("reason", reason)


def _optimize(study, objective, target: int, progress, multi: bool) -> None:
    """Run trials until the study has ``target`` finished ones."""
    from tqdm.auto import tqdm

    def counts():
        done = rejected = 0
        for t in study.get_trials(deepcopy=False):
            if t.state.name == "COMPLETE":
                done += 1
            elif t.state.name == "PRUNED":
                done += 1
                rejected += 1
        return done, rejected

    done, rejected = counts()
    if done >= target:
        return
    bar = tqdm(total=target, initial=done, unit="trial", desc="tune",
               disable=None if progress is None else not progress)

    def best_text():
        if multi:
            return f"{len(study.best_trials)} on the front"
        try:
            return f"{study.best_value:.4g}"
        except ValueError:
            return "-"

    def callback(study, trial):
        d, r = counts()
        bar.n = min(d, target)
        bar.set_postfix_str(f"best {best_text()}, rejected {r}")
        if d >= target:
            study.stop()

    bar.set_postfix_str(f"best {best_text()}, rejected {rejected}")
    try:
        study.optimize(objective, n_trials=target - done, callbacks=[callback],
                       catch=(Exception,), gc_after_trial=False)
    finally:
        bar.close()

def _result(study, run: _Run, record: dict, baseline_eval, chosen) -> TuneResult:
    """The record of the study: its trials' rows, the summary, the best gains judged on
    the tuning and the held-out draws."""
    rows = trial_rows(study, run.space.names, run.objectives)
    best, pareto = best_and_front(study, run.objectives, run.space.names, chosen)
    summary = summary_of(rows, record=record, name=run.name, url=run.url,
                         objectives=run.objectives, kind=run.sampler, seed=run.seed,
                         target=run.trials, constraints=run.constraints,
                         refusal=run.refusal, base=run.base, space=run.space, chosen=chosen)
    best_gains = None
    if best is not None:
        ctrl, est = run.space.gains(best.params)
        summary["best"] = {"trial": best.number, "params": dict(best.params),
                           "values": list(map(float, best.values)), "gains": ctrl,
                           "estimator_gains": est}
        summary["evaluation"] = _validation(run, ctrl, est, baseline_eval)
        best_gains = best_gains_of(best, ctrl, est, run.base, run.objectives, run.name,
                                   run.url, run.command)
    summary["timing"] = timing_of(rows, run.start)
    summary["versions"] = versions_of()
    return TuneResult(study, summary, best_gains, rows, pareto)


def _recheck(study, run: _Run, limits: dict) -> dict | None:
    """The best of the ``run.recheck`` trials of least cost, by their cost on
    ``run.recheck_draws`` fresh draws (None with several objectives or no recheck)."""
    if run.multi or run.recheck < 1:
        return None
    complete = sorted((t for t in study.get_trials(deepcopy=False)
                       if t.state.name == "COMPLETE"), key=lambda t: (t.value, t.number))
    rows = [_recheck_row(run, t, limits) for t in complete[:run.recheck]]
    ok = [r for r in rows if r["rejected_by"] is None and math.isfinite(r["recheck_cost"])]
    winner = min(ok, key=lambda r: (r["recheck_cost"], r["trial"])) if ok else None
    return {"seed": run.recheck_seed, "draws": run.recheck_draws,
            "noise_seed": run.recheck_noise_seed, "candidates": rows,
            "trial": None if winner is None else winner["trial"],
            "note": None if winner is not None or not rows else
            "no candidate met the constraints on the recheck draws: the trial of least cost "
            "is kept"}


def _recheck_row(run: _Run, t, limits: dict) -> dict:
    """The trial ``t``'s cost, its cost on the recheck draws and what rejects it there."""
    ctrl, est = run.space.gains(t.params)
    spec = run.spec_of(ctrl, est, run.recheck_noise_seed)
    ev = run.evaluate(spec, run.recheck_draws, run.recheck_seed)
    terms = run.cost(ev)
    row = {"trial": t.number, "cost": float(t.value), "recheck_cost": terms["cost"],
           "rejected_by": None}
    try:
        post_check(ev, terms, spec, limits, run.constraints.motor,
                   run.constraints.motor_saturation)
    except Rejected as r:
        row.update(rejected_by=r.name, reason=r.reason)
    return row


def _validation(run: _Run, ctrl: dict, est, baseline_eval) -> dict:
    """The best (``ctrl``, ``est``) and the baseline gains on the tuning draws and on
    held-out draws (``baseline_eval``: the baseline's tuning draws and terms, if known)."""
    out = {}
    for where, s, n, noise in (("tuning", run.seed, run.draws, run.noise_seed),
                               ("held_out", run.holdout_seed, run.holdout_draws,
                                run.holdout_noise_seed)):
        sec = {"seed": s, "draws": n, "noise_seed": noise}
        for who, spec in (("best", run.spec_of(ctrl, est, noise)),
                          ("baseline", run.base if noise == run.noise_seed else
                           run.base.replace(seed=noise))):
            if where == "tuning" and who == "baseline" and baseline_eval is not None:
                ev, terms = baseline_eval
            else:
                ev = run.evaluate(spec, n, s)
                terms = run.cost(ev)
            sec[who] = _terms_record(ev, terms, run.error)
        out[where] = sec
    return out


def _terms_record(ev: Evaluation, terms: dict, error: str) -> dict:
    return {"error_metric": error, **{k: terms[k] for k in terms},
            "failed_draws": ev.failed, "seconds": ev.seconds}
