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

import functools
import math
import os
import socket
import time
from contextlib import contextmanager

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
    holdout_seed, holdout_draws, recheck, recheck_draws, recheck_seed = _check_other_draws(
        seed, draws, holdout_seed, holdout_draws, recheck, recheck_draws)
    if not isinstance(study, str) or not study.strip():
        raise ParameterError(f"study must be a name, got {study!r}")
    name = study.strip()
    if workers is not None:
        workers = whole("workers", workers, 1)
    constraints = _check_constraints(constraints)

    spec_of = _loop(settings, noise_seed, reference=reference, system=system,
                    controller=controller, estimator=estimator, robot=robot)
    base = spec_of(None, None)
    space = search_space(base, space)
    error = _check_error(error, base)
    refusal = analysis_refusal_of(base)
    if constraints.margins and refusal is not None:
        raise ParameterError(f"{', '.join(f'min_{k}' for k in constraints.margins)} cannot "
                             f"apply: {refusal}")

    url = storage_url(storage, out)
    _prepare_out(out, storage)
    record = settings_record(base, space, dict(
        trials=trials, draws=draws, seed=seed, noise_seed=noise_seed,
        noise_per_draw=bool(noise_per_draw), uncertainty=uncertainty,
        error=error, percentile=percentile, weights=weights, objectives=objectives,
        constraints=constraints.record(), sampler=kind))
    storage_obj = open_storage(url)
    baseline_params = space.baseline_params() if space.baseline_inside() else None
    with _result_set(out, len(objectives) > 1) as rs:
        the_study = open_study(storage_obj, url, name, record, ["minimize"] * len(objectives),
                               reseeded_sampler(kind, seed), baseline_params)
        worker = _worker_of(the_study)
        with _draws_runner(executor, workers, noise_per_draw) as draws_of:
            limits, baseline_eval = _limits(constraints, base, draws, seed, uncertainty,
                                            draws_of, error, percentile, weights)
            objective = _objective(spec_of, base, space, constraints, refusal is None, draws,
                                   seed, uncertainty, draws_of, error, percentile, weights,
                                   objectives, limits, worker)
            _optimize(the_study, objective, trials, progress, len(objectives) > 1)
            chosen = _recheck(the_study, space, spec_of, objectives, recheck, recheck_draws,
                              recheck_seed, noise_seed + 2, uncertainty, draws_of, error,
                              percentile, weights, limits, constraints)
            result = _result(the_study, base, space, spec_of, objectives, error, percentile,
                             weights, draws, seed, noise_seed, holdout_seed, holdout_draws,
                             uncertainty, draws_of, constraints, refusal, record, url,
                             name, kind, trials, baseline_eval, command, start, chosen)
        if rs is not None:
            result.write_into(rs)
    return result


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
                       recheck_draws) -> tuple[int, int, int, int, int]:
    """The held-out and the recheck draws: ``(holdout_seed, holdout_draws, recheck,
    recheck_draws, recheck_seed)``, each seed other than the tuning's."""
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
    return holdout_seed, holdout_draws, recheck, recheck_draws, recheck_seed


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
def _draws_runner(executor, workers, noise_per_draw: bool):
    """``draws_of(spec, n, seed, uncertainty)``: a trial's draws on ``executor``, else on a
    pool of ``workers`` threads of its own (shut down on leaving), else in this thread."""
    own_pool = None
    if executor is None and cpu_workers(workers) > 1:
        from concurrent.futures import ThreadPoolExecutor
        own_pool = ThreadPoolExecutor(max_workers=cpu_workers(workers))
    try:
        yield functools.partial(evaluate, executor=executor or own_pool,
                                noise_per_draw=noise_per_draw)
    finally:
        if own_pool is not None:
            own_pool.shutdown(cancel_futures=True)


def _limits(c: Constraints, base, draws, seed, uncertainty, draws_of, error, q, weights):
    """The thresholds as numbers, the baseline's where asked (its tuning draws)."""
    wanted = {"max_peak_torque": c.max_peak_torque, "max_chattering": c.max_chattering}
    baseline = None
    if "baseline" in wanted.values():
        ev = draws_of(base, draws, seed, uncertainty)
        if ev.failed:
            raise ParameterError(f"a 'baseline' threshold needs the baseline's draws, and "
                                 f"{ev.failed} of them failed ({ev.causes[0]})")
        baseline = (ev, robust_cost(ev, error, q, weights))
    terms = baseline[1] if baseline else {}
    limits = {"max_peak_torque": terms.get("max_peak_torque") if wanted["max_peak_torque"]
              == "baseline" else wanted["max_peak_torque"],
              "max_chattering": terms.get("chattering") if wanted["max_chattering"]
              == "baseline" else wanted["max_chattering"]}
    return limits, baseline

def _objective(spec_of, base, space, constraints, analysable, draws, seed, uncertainty, draws_of,
               error, q, weights, objectives, limits, worker):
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
                  for b in space.bounds}
        figures: dict = {}
        try:
            spec, _ = pre_check(spec_of, base, space, params, constraints, analysable,
                                figures)
            ev = draws_of(spec, draws, seed, uncertainty)
            terms = robust_cost(ev, error, q, weights)
            figures.update(terms)
            for col in MOTOR_COLUMNS:  # the largest over the draws
                if col in ev.table:
                    figures[col] = ev.max(col)
            post_check(ev, terms, spec, limits, constraints.motor,
                       constraints.motor_saturation)
        except Rejected as r:
            _record_figures(trial, figures, t0, r.name, r.reason)
            raise optuna.TrialPruned(f"{r.name}: {r.reason}") from None
        except Exception as exc:  # a failure of the trial itself: recorded failed, go on
            _record_figures(trial, figures, t0, "error",
                            " ".join(f"{type(exc).__name__}: {exc}".split()))
            raise
        _record_figures(trial, figures, t0)
        if len(objectives) == 1:
            return terms["cost"]
        return [terms[o] for o in objectives]

    return objective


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

def _result(study, base, space, spec_of, objectives, error, q, weights, draws, seed,
            noise_seed, holdout_seed, holdout_draws, uncertainty, draws_of, constraints,
            refusal, record, url, name, kind, target, baseline_eval, command,
            start, chosen=None) -> TuneResult:
    """The record of the study: its trials' rows, the summary, the best gains judged on
    the tuning and the held-out draws."""
    rows = trial_rows(study, space.names, objectives)
    best, pareto = best_and_front(study, objectives, space.names, chosen)
    summary = summary_of(rows, record=record, name=name, url=url, objectives=objectives,
                         kind=kind, seed=seed, target=target, constraints=constraints,
                         refusal=refusal, base=base, space=space, chosen=chosen)
    best_gains = None
    if best is not None:
        ctrl, est = space.gains(best.params)
        summary["best"] = {"trial": best.number, "params": dict(best.params),
                           "values": list(map(float, best.values)), "gains": ctrl,
                           "estimator_gains": est}
        summary["evaluation"] = _validation(base, spec_of, ctrl, est, error, q, weights, draws,
                                            seed, noise_seed, holdout_seed, holdout_draws,
                                            uncertainty, draws_of, baseline_eval)
        best_gains = best_gains_of(best, ctrl, est, base, objectives, name, url, command)
    summary["timing"] = timing_of(rows, start)
    summary["versions"] = versions_of()
    return TuneResult(study, summary, best_gains, rows, pareto)


def _recheck(study, space, spec_of, objectives, k, n, seed, noise_seed, uncertainty, draws_of,
             error, q, weights, limits, constraints) -> dict | None:
    """The best of the ``k`` trials of least cost, by their cost on ``n`` fresh draws."""
    if len(objectives) > 1 or k < 1:
        return None
    complete = sorted((t for t in study.get_trials(deepcopy=False)
                       if t.state.name == "COMPLETE"), key=lambda t: (t.value, t.number))
    rows = []
    for t in complete[:k]:
        ctrl, est = space.gains(t.params)
        spec = spec_of(ctrl, est, noise_seed)
        ev = draws_of(spec, n, seed, uncertainty)
        terms = robust_cost(ev, error, q, weights)
        row = {"trial": t.number, "cost": float(t.value), "recheck_cost": terms["cost"],
               "rejected_by": None}
        try:
            post_check(ev, terms, spec, limits, constraints.motor,
                       constraints.motor_saturation)
        except Rejected as r:
            row.update(rejected_by=r.name, reason=r.reason)
        rows.append(row)
    ok = [r for r in rows if r["rejected_by"] is None and math.isfinite(r["recheck_cost"])]
    winner = min(ok, key=lambda r: (r["recheck_cost"], r["trial"])) if ok else None
    return {"seed": seed, "draws": n, "noise_seed": noise_seed, "candidates": rows,
            "trial": None if winner is None else winner["trial"],
            "note": None if winner is not None or not rows else
            "no candidate met the constraints on the recheck draws: the trial of least cost "
            "is kept"}

def _validation(base, spec_of, ctrl, est, error, q, weights, draws, seed, noise_seed,
                holdout_seed, holdout_draws, uncertainty, draws_of, baseline_eval) -> dict:
    """The best and the baseline gains on the tuning draws and on held-out draws."""
    out = {}
    for where, s, n, noise in (("tuning", seed, draws, noise_seed),
                               ("held_out", holdout_seed, holdout_draws, noise_seed + 1)):
        sec = {"seed": s, "draws": n, "noise_seed": noise}
        for who, spec in (("best", spec_of(ctrl, est, noise)),
                          ("baseline", base if noise == noise_seed else
                           base.replace(seed=noise))):
            if where == "tuning" and who == "baseline" and baseline_eval is not None:
                ev, terms = baseline_eval
            else:
                ev = draws_of(spec, n, s, uncertainty)
                terms = robust_cost(ev, error, q, weights)
            sec[who] = _terms_record(ev, terms, error)
        out[where] = sec
    return out

def _terms_record(ev: Evaluation, terms: dict, error: str) -> dict:
    return {"error_metric": error, **{k: terms[k] for k in terms},
            "failed_draws": ev.failed, "seconds": ev.seconds}
