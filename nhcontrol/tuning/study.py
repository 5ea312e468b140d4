"""Robust gain design with Optuna: :func:`tune`.

The study, its storage and its record:

- **Sampler.** One objective: Optuna's TPE (tree-structured Parzen
  estimator) with ``multivariate=True`` (a joint density over the gains: the
  BSMC's gains act together, k1 against γ1/μ1 in C2, ε against the
  controller's bandwidth) and ``constant_liar=True`` (parallel workers do not
  all sample the same point). TPE is sample-efficient on a budget of tens to
  hundreds of trials, takes pruned (rejected) trials as bad ones, and needs no
  gradient of a noisy, non-smooth percentile. The first 10 trials are random
  (its start-up), the first of all is the baseline (the paper's, or the
  preset's, gains) when it lies within the bounds. ``sampler="random"`` is
  plain random search (a check on TPE). Several objectives: NSGA-II
  (population 20), the standard for a Pareto front.
- **Reproducibility.** The sampler of trial k is seeded with
  ``SeedSequence((seed, k)).generate_state(1)[0]``, k the number of trials
  finished before it, so a study on one worker is a function of its
  settings and seed alone: the same again gives the same trials, and a study
  interrupted and resumed gives the trials the uninterrupted one would.
- **Storage.** Optuna's RDB storage: by default SQLite, ``DIR/study.db``; any
  SQLAlchemy URL otherwise (``postgresql://user@host/db`` for machines that
  share a study). Every trial is written there when it ends, so an interrupt
  (Ctrl-C, a kill) loses no finished trial: the trial under way is recorded
  failed (``rejected_by = interrupted``), or, after a kill, failed by the next
  run on the same host (its worker is gone) or by Optuna's heartbeat after 3
  minutes. A trial that raises is recorded failed (``rejected_by = error``, the
  exception in ``reason``) and the run goes on. ``trials`` is the total the
  study should reach, counting the finished trials (complete or rejected): a
  second run completes the rest, a larger number adds trials. Several workers
  on one study each run until the study has that many (it may end with a few
  more, one per worker, by the trials under way when it reached them).
- **Record.** The settings that define the cost (the loop, the draws, the
  cost, the bounds, the constraints, the sampler) are the study's user
  attribute ``nhcontrol``; a run whose settings differ from a stored study's
  is refused, naming the differences, and the study is left as it was.
"""

from __future__ import annotations

import csv
import functools
import io as _io
import json
import math
import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..checks import number, whole
from ..checks import seed as check_seed
from ..exceptions import ParameterError
from ..io import _fault_point
from .constraints import (
    CONSTRAINT_NAMES,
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
from .space import SearchSpace, search_space

__all__ = ["tune", "TuneResult", "TUNE_FILES", "ERROR_METRICS", "SAMPLERS", "open_storage",
           "storage_url"]

#: The files of a tuning's result set (``pareto.png`` and ``pareto.csv`` with several
#: objectives; ``best_gains.json`` when a trial met every constraint).
TUNE_FILES = ("best_gains.json", "trials.csv", "summary.json", "report.md", "history.png",
              "importance.png")
#: The metrics the error term may be (:func:`nhcontrol.metrics.metrics`), SI units.
ERROR_METRICS = ("final_position_error", "max_position_error", "rms_position_error",
                 "max_heading_error", "final_heading_error")
#: The analysis' figures a trial may record (:mod:`nhcontrol.tuning.constraints`).
ANALYSIS_FIGURES = ("gain_margin", "disk_margin", "delay_margin", "max_sample_time")
#: Single-objective samplers.
SAMPLERS = ("tpe", "random")
#: Trials of TPE's random start-up; NSGA-II's population.
STARTUP_TRIALS = 10
POPULATION = 20
#: Optuna's heartbeat on RDB storage [s]: a trial silent for the grace period is failed.
HEARTBEAT, GRACE = 60, 180
#: SQLite's busy timeout [s] (several workers on one file).
SQLITE_TIMEOUT = 60.0
#: Settings keys a stored study may differ in (how the work is done, not what it computes).
_FREE = ("trials",)
_FINISHED = ("COMPLETE", "PRUNED")
_WHY = {"tpe": "TPE (multivariate, seeded): sample-efficient for tens to hundreds of noisy, "
               "non-smooth evaluations; rejected trials count as bad ones",
        "random": "random search: the baseline sampler TPE should beat",
        "nsga2": "NSGA-II (seeded): the standard evolutionary sampler for a Pareto front"}


def _optuna():
    import optuna
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna


def _make_sampler(kind: str, seed: int):
    optuna = _optuna()
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        if kind == "tpe":
            return optuna.samplers.TPESampler(seed=seed, multivariate=True, constant_liar=True,
                                              n_startup_trials=STARTUP_TRIALS)
        if kind == "random":
            return optuna.samplers.RandomSampler(seed=seed)
        return optuna.samplers.NSGAIISampler(seed=seed, population_size=POPULATION)


def _reseeded_sampler(kind: str, seed: int):
    """A sampler that is ``kind``'s, seeded afresh for each trial by how many have finished."""
    optuna = _optuna()

    class Reseeded(optuna.samplers.BaseSampler):
        def __init__(self):
            self._inner = _make_sampler(kind, seed)

        def before_trial(self, study, trial):
            done = sum(1 for t in study.get_trials(deepcopy=False)
                       if t.state.name in _FINISHED)
            state = np.random.SeedSequence((seed, done)).generate_state(1)[0]
            self._inner = _make_sampler(kind, int(state))
            self._inner.before_trial(study, trial)

        def infer_relative_search_space(self, study, trial):
            return self._inner.infer_relative_search_space(study, trial)

        def sample_relative(self, study, trial, search_space):
            return self._inner.sample_relative(study, trial, search_space)

        def sample_independent(self, study, trial, param_name, param_distribution):
            return self._inner.sample_independent(study, trial, param_name, param_distribution)

        def after_trial(self, study, trial, state, values):
            self._inner.after_trial(study, trial, state, values)

        def reseed_rng(self):
            self._inner.reseed_rng()

    return Reseeded()


# --------------------------------------------------------------------- storage

def storage_url(storage: str | None, out) -> str | None:
    """The storage URL: ``storage``, else SQLite in ``out`` (``sqlite:///OUT/study.db``),
    else None (in memory)."""
    if storage is not None:
        if not isinstance(storage, str) or not storage.strip():
            raise ParameterError(f"storage must be a database URL (sqlite:///FILE, "
                                 f"postgresql://USER@HOST/DB), got {storage!r}")
        return storage.strip()
    if out is None:
        return None
    return f"sqlite:///{Path(out).resolve() / 'study.db'}"


def _redacted(url: str | None) -> str | None:
    if url is None:
        return None
    try:
        from sqlalchemy.engine import make_url
        return make_url(url).render_as_string(hide_password=True)
    except Exception:  # noqa: BLE001 - not a URL SQLAlchemy reads: said when it is opened
        return url


def _sqlite_file(url: str) -> Path | None:
    if not url.startswith("sqlite:"):
        return None
    path = url.split("://", 1)[1][1:] if "://" in url else ""
    return None if path in ("", ":memory:") else Path(path.split("?", 1)[0])


def open_storage(url: str | None):
    """Optuna storage for ``url`` (None: in memory); a one-line :class:`ParameterError` if it
    cannot be opened or written.

    SQLite gets a busy timeout of :data:`SQLITE_TIMEOUT` (several workers on one
    file) and, as every RDB storage, Optuna's heartbeat.
    """
    optuna = _optuna()
    if url is None:
        return optuna.storages.InMemoryStorage()
    file = _sqlite_file(url)
    if file is not None:
        folder = file.parent if str(file.parent) else Path(".")
        if not folder.is_dir():
            raise ParameterError(f"storage {url!r}: the folder {str(folder)!r} does not exist")
        if file.exists() and not (file.is_file() and os.access(file, os.R_OK | os.W_OK)):
            raise ParameterError(f"storage {url!r}: {str(file)!r} is not a writable file")
        if not file.exists() and not os.access(folder, os.W_OK | os.X_OK):
            raise ParameterError(f"storage {url!r}: the folder {str(folder)!r} is not writable")
    kwargs = ({"connect_args": {"timeout": SQLITE_TIMEOUT}} if file is not None
              else {"pool_pre_ping": True})
    import warnings
    try:
        if file is not None:
            _write_ahead(file)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            storage = optuna.storages.RDBStorage(url, engine_kwargs=kwargs,
                                                 heartbeat_interval=HEARTBEAT,
                                                 grace_period=GRACE)
    except Exception as exc:  # noqa: BLE001 - SQLAlchemy's and the driver's errors, one line
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise ParameterError(f"cannot open storage {_redacted(url)!r}: {first}") from None
    if file is not None:
        from sqlalchemy import event
        event.listen(storage.engine, "connect", _sqlite_normal)
        storage.engine.dispose()  # connections from now on are the listener's
    return storage


def _write_ahead(file: Path) -> None:
    """SQLite's write-ahead log for the study's file (kept in the file): readers (a second
    worker, optuna-dashboard) do not block a writer, and a commit is one append."""
    import sqlite3
    with sqlite3.connect(file, timeout=SQLITE_TIMEOUT) as con:
        con.execute("PRAGMA journal_mode=WAL")
    con.close()


def _sqlite_normal(dbapi_connection, _record) -> None:
    """``synchronous=NORMAL`` under the write-ahead log: a commit is on disk when the process
    ends, however it ends (a kill loses no finished trial); only a power loss can lose the
    last commits, never the file."""
    dbapi_connection.execute("PRAGMA synchronous=NORMAL")


def _jsonable(obj):
    """Settings as JSON keeps them (tuples as lists, inf as "inf"): for the comparison."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else str(v)
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def _differences(stored: dict, wanted: dict, prefix="") -> list[str]:
    out = []
    for k in sorted(set(stored) | set(wanted)):
        if k in _FREE and not prefix:
            continue
        a, b = stored.get(k, "<absent>"), wanted.get(k, "<absent>")
        if isinstance(a, dict) and isinstance(b, dict):
            out += _differences(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append(f"{prefix}{k} (stored {json.dumps(a)}, now {json.dumps(b)})")
    return out


def _open_study(storage, url, name, record, directions, sampler, baseline, space):
    """Create the study, or load it and check that its settings are these."""
    optuna = _optuna()
    try:
        study = optuna.create_study(storage=storage, study_name=name, sampler=sampler,
                                    directions=directions, load_if_exists=True)
    except ValueError as exc:  # directions of a stored study differ
        raise ParameterError(f"the stored study {name!r} in {_redacted(url)!r} does not match "
                             f"this command: {exc}") from None
    except Exception as exc:  # noqa: BLE001 - the storage's errors (a read-only file), one line
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise ParameterError(f"cannot use storage {_redacted(url)!r}: {first}") from None
    stored = study.user_attrs.get("nhcontrol")
    if stored is None:
        if study.get_trials(deepcopy=False):
            raise ParameterError(f"the stored study {name!r} in {_redacted(url)!r} was not made "
                                 f"by nhcontrol tune (it has trials and no settings); choose "
                                 f"another --study")
        study.set_user_attr("nhcontrol", record)
        if baseline is not None:
            study.enqueue_trial(baseline, user_attrs={"baseline": True})
        return study
    diff = _differences(stored, record)
    if diff:
        raise ParameterError(f"the stored study {name!r} in {_redacted(url)!r} was made with "
                             f"other settings: {'; '.join(diff)}; re-run with its settings, or "
                             f"give another --study or --storage")
    return study


def _fail_stale(study, worker_host: str) -> int:
    """Fail the trials left running by dead workers of this host (killed runs)."""
    optuna = _optuna()
    n = 0
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        host, _, pid = str(t.user_attrs.get("worker", "")).rpartition(":")
        if host != worker_host or not pid.isdigit() or _alive(int(pid)):
            continue
        try:
            study._storage.set_trial_user_attr(t._trial_id, "rejected_by", "interrupted")
            study._storage.set_trial_user_attr(t._trial_id, "reason",
                                               f"its worker (pid {pid}) is gone")
            study.tell(t.number, state=optuna.trial.TrialState.FAIL)
            n += 1
        except Exception:  # noqa: BLE001 - another run failed it meanwhile
            continue
    return n


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


# --------------------------------------------------------------------- results

@dataclass
class TuneResult:
    """What :func:`tune` returns.

    Attributes
    ----------
    study : optuna.Study
        The study (its storage holds every trial).
    summary : dict
        ``summary.json``: settings, counts, rejections by constraint, the best
        trial, and tuning and held-out figures of the best and the baseline gains.
    best_gains : dict or None
        ``best_gains.json`` (None if no trial met the constraints): ``gains``
        (the controller's, every field), ``estimator_gains``, and what they
        were tuned for; ``nhcontrol simulate --gains`` and ``montecarlo --gains``
        read it.
    trials : list of dict
        The rows of ``trials.csv``, one per trial.
    pareto : list of dict or None
        With several objectives, the Pareto-optimal trials (``pareto.csv``).

    See Also
    --------
    tune : makes one.

    Examples
    --------
    >>> import nhcontrol
    >>> res = nhcontrol.tune("posture", trials=2, draws=2, t_final=2.0, workers=1,
    ...                      space={"k1": (1.0, 5.0)}, progress=False)
    >>> [row["state"] for row in res.trials]
    ['COMPLETE', 'COMPLETE']
    >>> res.trials[0]["baseline"], res.trials[0]["k1"]  # the first trial: the paper's gains
    (1, 2.5)
    >>> res.files()[:3]
    ['best_gains.json', 'trials.csv', 'summary.json']

    ``res.write(folder)`` writes the files there as one result set.
    """

    study: object
    summary: dict
    best_gains: dict | None
    trials: list
    pareto: list | None = None

    def write(self, out) -> list[Path]:
        """Write the result set into ``out`` (:data:`TUNE_FILES`); returns the paths."""
        from ..io import result_set
        with result_set(out, command="tune", names=self.files()) as rs:
            self.write_into(rs)
        return rs.paths

    def files(self) -> list[str]:
        names = [n for n in TUNE_FILES if n != "best_gains.json" or self.best_gains]
        return names + (["pareto.csv", "pareto.png"] if self.pareto is not None else [])

    def write_into(self, rs) -> None:
        """Write the files into an open :class:`nhcontrol.io.ResultSet`."""
        from ..io import save_figure, write_json, write_text
        if self.best_gains:
            write_json(self.best_gains, rs.file("best_gains.json"))
        write_text(_csv(self.trials), rs.file("trials.csv"))
        write_json(self.summary, rs.file("summary.json"))
        write_text(report(self.summary), rs.file("report.md"))
        if self.pareto is not None:
            write_text(_csv(self.pareto), rs.file("pareto.csv"))
        for name, fig in _figures(self).items():
            save_figure(fig, rs.file(name))


def _csv(rows: list[dict]) -> str:
    names = list(dict.fromkeys(k for r in rows for k in r))
    buf = _io.StringIO()
    w = csv.DictWriter(buf, fieldnames=names, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (repr(float(v)) if isinstance(v, float) else v) for k, v in r.items()})
    return buf.getvalue()


def _trial_rows(study, names: list[str], objectives: list[str]) -> list[dict]:
    rows = []
    trials = study.get_trials(deepcopy=False)
    seen = {k for t in trials for k in (t.user_attrs.get("figures") or {})}
    motor = [c for c in MOTOR_COLUMNS if c in seen]
    analysis = [c for c in ANALYSIS_FIGURES if c in seen]
    for t in trials:
        ua = t.user_attrs
        fig = ua.get("figures") or {}
        row = {"number": t.number, "state": t.state.name}
        values = t.values if t.values is not None else [math.nan] * len(objectives)
        if len(objectives) == 1:
            row["cost"] = float(values[0])
        else:
            row.update({o: float(v) for o, v in zip(objectives, values)})
        for k in ("error", "effort", "chattering", "max_peak_torque", *analysis, *motor):
            row[k] = float(fig[k]) if fig.get(k) is not None else math.nan
        row.update({n: float(t.params[n]) if n in t.params else math.nan for n in names})
        row["rejected_by"] = ua.get("rejected_by", "")
        row["reason"] = ua.get("reason", "")
        row["seconds"] = float(fig.get("seconds", math.nan))
        row["baseline"] = int(bool(ua.get("baseline", False)))
        row["worker"] = ua.get("worker", "")
        rows.append(row)
    return rows


def _terms_record(ev: Evaluation, terms: dict, error: str) -> dict:
    return {"error_metric": error, **{k: terms[k] for k in terms},
            "failed_draws": ev.failed, "seconds": ev.seconds}


def report(summary: dict) -> str:
    """``report.md``: tuning and held-out figures of the best and the baseline gains."""
    s = summary
    ev = s.get("evaluation") or {}
    lines = [f"# Tuning {s['study']['name']}: {s['settings']['loop']['reference']} / "
             f"{s['settings']['loop']['controller']} / {s['settings']['loop']['estimator']}", "",
             f"Cost: P{s['settings']['percentile']:g} of {s['settings']['error']} over the draws"
             + "".join(f" + {w:g} x P{s['settings']['percentile']:g}({k})"
                       for k, w in s["settings"]["weights"].items() if w) + ".",
             f"Trials: {s['trials']['finished']} finished of {s['trials']['target']} "
             f"({s['trials']['complete']} met the constraints, {s['trials']['rejected']} "
             f"rejected, {s['trials']['failed']} failed); sampler {s['study']['sampler']}.", ""]
    if s["trials"]["rejections"]:
        lines.append("Rejections: " + ", ".join(f"{k} {v}" for k, v in
                                                s["trials"]["rejections"].items()) + ".")
        lines.append("")
    if not ev:
        lines.append("No trial met every constraint: no best gains.")
        return "\n".join(lines) + "\n"
    cols = ["error", "effort", "chattering", "max_peak_torque", "failed_draws"]
    lines += ["| draws | gains | " + " | ".join(cols) + " |",
              "|---|---|" + "---|" * len(cols)]
    for where in ("tuning", "held_out"):
        sec = ev[where]
        for who in ("best", "baseline"):
            fig = sec[who]
            lines.append(f"| {where.replace('_', '-')} (seed {sec['seed']}, {sec['draws']}) | "
                         f"{who} | " + " | ".join(_fmt(fig.get(c)) for c in cols) + " |")
    rc = s.get("recheck")
    if rc and rc["candidates"]:
        lines += ["", f"Best: trial {s['best']['trial']}, of the {len(rc['candidates'])} "
                  f"trials of least cost the one of least cost on {rc['draws']} fresh draws "
                  f"(seed {rc['seed']}): "
                  + ", ".join(f"trial {c['trial']} {_fmt(c['cost'])} -> "
                              f"{_fmt(c['recheck_cost'])}"
                              + (f" ({c['rejected_by']})" if c["rejected_by"] else "")
                              for c in rc["candidates"]) + "."
                  + (f" {rc['note']}." if rc.get("note") else "")]
    lines += ["", f"error: P{s['settings']['percentile']:g} of {s['settings']['error']} [m]; "
              f"effort: P of the integral of |tau| [N m s]; chattering: P of the torque's "
              f"total variation [N m]; max_peak_torque: largest |tau| over the draws [N m].",
              "", "Best gains: " + json.dumps(s["best"]["params"])]
    return "\n".join(lines) + "\n"


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, int):
        return str(v)
    return f"{v:.4g}"


# ------------------------------------------------------------------------ tune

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
        The single-objective sampler (module docstring: why TPE).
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
    _optuna()  # imported, and its logging quiet
    trials = whole("trials", trials, 1, what="a whole number of trials >= 1")
    draws = whole("draws", draws, 1, what="a whole number of draws >= 1")
    seed = check_seed(seed)
    noise_seed = check_seed(noise_seed, "noise_seed")
    uncertainty = number("uncertainty", uncertainty, lambda v: 0 <= v < 1,
                         "a relative half-width in [0, 1)")
    percentile = number("percentile", percentile, lambda v: 0 < v <= 100, "in (0, 100]")
    weights = _check_weights(weights)
    objectives = _check_objectives(objectives)
    if len(objectives) > 1 and any(weights.values()):
        raise ParameterError("cost weights apply to one objective; with several objectives "
                             "each is its own percentile")
    if sampler not in SAMPLERS:
        raise ParameterError(f"sampler must be one of {', '.join(SAMPLERS)}, got {sampler!r}")
    kind = sampler if len(objectives) == 1 else "nsga2"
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
    if not isinstance(study, str) or not study.strip():
        raise ParameterError(f"study must be a name, got {study!r}")
    if workers is not None:
        workers = whole("workers", workers, 1)
    if isinstance(constraints, dict):
        constraints = Constraints(**constraints)
    constraints = constraints or Constraints()
    if not isinstance(constraints, Constraints):
        raise ParameterError(f"constraints must be a Constraints or a dict, got "
                             f"{type(constraints).__name__}")

    from ..spec import resolve
    loop = dict(settings, reference=reference, system=system, controller=controller,
                estimator=estimator, robot=robot)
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

    base = spec_of(None, None)
    space = search_space(base, space)
    error = default_error(base) if error is None else error
    if error not in ERROR_METRICS:
        raise ParameterError(f"error must be one of {', '.join(ERROR_METRICS)}, got {error!r}")
    refusal = analysis_refusal_of(base)
    if constraints.margins and refusal is not None:
        raise ParameterError(f"{', '.join(f'min_{k}' for k in constraints.margins)} cannot "
                             f"apply: {refusal}")

    url = storage_url(storage, out)
    if out is not None:
        from ..io import check_out_dir
        out_dir = check_out_dir(out)
        if storage is None:
            try:
                out_dir.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise ParameterError(f"cannot make the output directory {str(out)!r}: "
                                     f"{exc.strerror}") from None
    record = _jsonable(_record(base, space, locals_record=dict(
        trials=trials, draws=draws, seed=seed, noise_seed=noise_seed,
        noise_per_draw=bool(noise_per_draw), uncertainty=uncertainty,
        error=error, percentile=percentile, weights=weights, objectives=objectives,
        constraints=constraints.record(), sampler=kind)))
    storage_obj = open_storage(url)
    baseline_params = space.baseline_params() if space.baseline_inside() else None
    directions = ["minimize"] * len(objectives)

    from contextlib import nullcontext

    from ..io import result_set
    names = list(TUNE_FILES) + (["pareto.csv", "pareto.png"] if len(objectives) > 1 else [])
    rs_context = result_set(out, command="tune", names=names) if out is not None \
        else nullcontext()
    with rs_context as rs:
        the_study = _open_study(storage_obj, url, study.strip(), record, directions,
                                _reseeded_sampler(kind, seed), baseline_params, space)
        host = socket.gethostname()
        worker = f"{host}:{os.getpid()}"
        _fail_stale(the_study, host)

        own_pool = None
        if executor is None and cpu_workers(workers) > 1:
            from concurrent.futures import ThreadPoolExecutor
            own_pool = ThreadPoolExecutor(max_workers=cpu_workers(workers))
        draws_of = functools.partial(evaluate, executor=executor or own_pool,
                                     noise_per_draw=noise_per_draw)
        try:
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
                             study.strip(), kind, trials, baseline_eval, command, start,
                             chosen)
        finally:
            if own_pool is not None:
                own_pool.shutdown(cancel_futures=True)
        if rs is not None:
            result.write_into(rs)
    return result


def _record(base, space: SearchSpace, locals_record: dict) -> dict:
    """The settings that define the study's cost (stored; compared on resume)."""
    loop = base.settings()
    for k in ("gains", "estimator_gains", "true", "uncertainty", "seed", "params"):
        loop.pop(k, None)
    return {"version": 1, **locals_record, "loop": loop,
            "baseline": {"gains": space.controller, "estimator_gains": space.estimator},
            "space": space.record()}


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
    optuna = _optuna()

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
    rows = _trial_rows(study, space.names, objectives)
    states = [r["state"] for r in rows]
    rejections: dict = {}
    for r in rows:
        if r["state"] == "PRUNED":
            rejections[r["rejected_by"]] = rejections.get(r["rejected_by"], 0) + 1
    complete = [t for t in study.get_trials(deepcopy=False) if t.state.name == "COMPLETE"]
    best = None
    pareto = None
    if complete:
        if len(objectives) == 1:
            best = study.best_trial if chosen is None or chosen["trial"] is None else next(
                t for t in complete if t.number == chosen["trial"])
        else:
            front = sorted(study.best_trials, key=lambda t: (t.values[0], t.number))
            best = front[0]
            pareto = [{"number": t.number, **dict(zip(objectives, map(float, t.values))),
                       **{n: float(t.params[n]) for n in space.names}} for t in front]
    summary = {
        "command": "tune", "settings": record,
        "study": {"name": name, "storage": _redacted(url), "directions": ["minimize"] *
                  len(objectives), "objectives": objectives, "sampler": kind,
                  "sampler_why": _WHY[kind], "seed": seed},
        "trials": {"target": target, "total": len(rows),
                   "finished": states.count("COMPLETE") + states.count("PRUNED"),
                   "complete": states.count("COMPLETE"), "rejected": states.count("PRUNED"),
                   "failed": states.count("FAIL"), "running": states.count("RUNNING"),
                   "rejections": dict(sorted(rejections.items(),
                                             key=lambda kv: CONSTRAINT_NAMES.index(kv[0])
                                             if kv[0] in CONSTRAINT_NAMES else 99))},
        "constraints": {**constraints.record(),
                        "analysis": "applies" if refusal is None else f"not applicable: "
                                                                       f"{refusal}",
                        "motor": bool(constraints.motor and base.actuator is not None
                                      and base.actuator.name == "dc_motor")},
        "baseline": {"gains": space.controller, "estimator_gains": space.estimator},
        "recheck": chosen, "best": None, "evaluation": None,
    }
    best_gains = None
    if best is not None:
        ctrl, est = space.gains(best.params)
        summary["best"] = {"trial": best.number, "params": dict(best.params),
                           "values": list(map(float, best.values)), "gains": ctrl,
                           "estimator_gains": est}
        summary["evaluation"] = _validation(base, spec_of, ctrl, est, error, q, weights, draws,
                                            seed, noise_seed, holdout_seed, holdout_draws,
                                            uncertainty, draws_of, baseline_eval)
        s = base.settings()
        best_gains = {"gains": ctrl, "estimator_gains": est, "controller": s["controller"],
                      "estimator": s["estimator"], "system": s["system"],
                      "reference": s["reference"], "robot": s["robot"],
                      "trial": best.number, "values": dict(zip(objectives,
                                                               map(float, best.values))),
                      "study": name, "storage": _redacted(url), "command": command}
    summary["timing"] = {"wall_s": time.perf_counter() - start,
                         "mean_trial_s": _mean([r["seconds"] for r in rows
                                                if r["state"] in _FINISHED])}
    from ..response import versions
    summary["versions"] = {**versions(), "optuna": _optuna().__version__}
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


def _mean(values) -> float | None:
    v = [x for x in values if isinstance(x, float) and math.isfinite(x)]
    return sum(v) / len(v) if v else None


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


def _figures(res: TuneResult) -> dict:
    import warnings

    import matplotlib.pyplot as plt

    rows = res.trials
    s = res.summary
    title = (f"{s['settings']['loop']['reference']} / {s['settings']['loop']['controller']} / "
             f"{s['settings']['loop']['estimator']}: study {s['study']['name']}")
    figs = {}
    objectives = s["study"]["objectives"]
    key = "cost" if len(objectives) == 1 else objectives[0]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ok = [r for r in rows if r["state"] == "COMPLETE"]
    if ok:
        x = [r["number"] for r in ok]
        y = [r[key] for r in ok]
        ax.plot(x, y, "o", ms=4, color="C0", label=f"{key} (met the constraints)")
        order = sorted(ok, key=lambda r: r["number"])
        best, line = math.inf, []
        for r in order:
            best = min(best, r[key])
            line.append(best)
        ax.step([r["number"] for r in order], line, where="post", color="C3", label="best so far")
        if all(v > 0 for v in y):
            ax.set_yscale("log")
    rejected = [r for r in rows if r["state"] == "PRUNED"]
    for k, name in enumerate(sorted({r["rejected_by"] for r in rejected})):
        xs = [r["number"] for r in rejected if r["rejected_by"] == name]
        ax.plot(xs, [0.02] * len(xs), "|", ms=12, color=f"C{(k + 4) % 10}",
                transform=ax.get_xaxis_transform(), label=f"rejected: {name} ({len(xs)})")
    ax.set(xlabel="trial", ylabel=key, title=title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    figs["history.png"] = fig

    fig, ax = plt.subplots(figsize=(7, 4.5))
    why = None
    try:
        optuna = _optuna()
        if len(ok) < 2:
            raise ValueError(f"{len(ok)} trial(s) met the constraints; importance needs 2")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            imp = optuna.importance.get_param_importances(
                res.study, target=(lambda t: t.values[0]) if len(objectives) > 1 else None)
        names = list(imp)[::-1]
        ax.barh(names, [imp[n] for n in names], color="C0")
        ax.set(xlabel="importance (PED-ANOVA, normalized)", title=title)
    except Exception as exc:  # noqa: BLE001 - too few trials, constant values: say so
        why = " ".join(str(exc).split()) or type(exc).__name__
        ax.text(0.5, 0.5, f"no importance: {why}", ha="center", va="center", wrap=True,
                transform=ax.transAxes)
        ax.set_axis_off()
    fig.tight_layout()
    figs["importance.png"] = fig

    if res.pareto is not None:
        fig, ax = plt.subplots(figsize=(7, 5))
        a, b = objectives[0], objectives[1]
        ax.plot([r[a] for r in ok], [r[b] for r in ok], "o", ms=4, color="C0", alpha=0.5,
                label="trials")
        front = sorted(res.pareto, key=lambda r: r[a])
        ax.plot([r[a] for r in front], [r[b] for r in front], "o-", color="C3",
                label="Pareto front")
        ev = s.get("evaluation")
        if ev:
            base = ev["tuning"]["baseline"]
            if base.get(a) is not None and base.get(b) is not None:
                ax.plot(base[a], base[b], "k*", ms=12, label="baseline gains")
        ax.set(xlabel=a, ylabel=b, title=title)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        figs["pareto.png"] = fig
    return figs

