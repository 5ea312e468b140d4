"""``nhcontrol tune``: robust gain design with an Optuna study that persists and resumes."""

from __future__ import annotations

import argparse
import math
import shlex
import sys
from pathlib import Path

from ..registry import ESTIMATORS
from .args import (
    add_loop_options,
    add_out_option,
    finite_float,
    loop_settings,
    name_value,
    positive_float,
    positive_int,
)


def _bound(text: str):
    from ..tuning.space import parse_bound
    try:
        return parse_bound(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _threshold(text: str):
    """A positive number or ``baseline`` (the baseline gains' figure)."""
    if text.strip().lower() == "baseline":
        return "baseline"
    return positive_float(text)


def _factor_or_off(text: str):
    if text.strip().lower() in ("off", "none"):
        return None
    return positive_float(text)


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "tune", help="robust gain design: an Optuna study against Monte Carlo percentiles",
        description="Choose the controller's and the estimator's gains to minimize a robust "
                    "cost over Monte Carlo draws (the q-th percentile of the error after the "
                    "transient, plus weighted effort and chattering), under the paper's "
                    "conditions, the observer's Hurwitz conditions, the analysis' margins "
                    "and sample time and the actuators' limits; a candidate that violates "
                    "one is rejected by name. The study lives in --storage (default "
                    "DIR/study.db, SQLite): re-running the command resumes it, up to "
                    "--trials finished trials in all; several processes may share it. "
                    "DIR receives best_gains.json (simulate --gains and montecarlo --gains "
                    "read it), trials.csv, summary.json, report.md (tuning and held-out "
                    "figures side by side), history.png, importance.png, and with several "
                    "--objectives pareto.csv and pareto.png. docs/tuning.md has the details.")
    add_loop_options(p, estimators=[n for n, e in ESTIMATORS.items() if not e.discrete],
                     noise_help=", the same noise sequence in every draw of a trial")
    g = p.add_argument_group("the study")
    g.add_argument("--trials", type=int, default=50, metavar="N",
                   help="finished trials the study should reach in all (default 50); a "
                        "re-run completes the rest, a larger N adds trials")
    g.add_argument("--draws", type=int, default=20, metavar="M",
                   help="Monte Carlo draws per trial (default 20)")
    g.add_argument("--seed", type=int, default=0,
                   help="root seed of the draws and the sampler (default 0)")
    g.add_argument("--noise-seed", type=int, default=0, metavar="S",
                   help="seed of the measurement noise of the tuning draws (default 0)")
    g.add_argument("--same-noise", action="store_true",
                   help="every draw sees the noise sequence of --noise-seed (as montecarlo); "
                        "default: with --noise, each draw has its own noise seed")
    g.add_argument("--storage", default=None, metavar="URL",
                   help="Optuna storage, a database URL (default sqlite:///DIR/study.db; "
                        "e.g. postgresql://user@host/db for several machines)")
    g.add_argument("--study", default="nhcontrol-tune", metavar="NAME",
                   help="the study's name in the storage (default nhcontrol-tune)")
    g.add_argument("--sampler", default="tpe", choices=["tpe", "random"],
                   help="single-objective sampler: tpe (default: multivariate TPE, seeded) "
                        "or random; several --objectives use NSGA-II")
    g.add_argument("--holdout-seed", type=int, default=None, metavar="S",
                   help="root seed of the held-out draws (default --seed + 1; their noise "
                        "--noise-seed + 1)")
    g.add_argument("--holdout-draws", type=int, default=None, metavar="M",
                   help="held-out draws (default --draws)")
    c = p.add_argument_group("the cost")
    c.add_argument("--tune", dest="space", type=_bound, action="append", default=[],
                   metavar="NAME[=LO:HI]",
                   help="a gain to tune, with log-uniform bounds (default a decade either "
                        "side of its baseline); repeatable; default: the controller's main "
                        "gains and the observer's eps (docs/tuning.md). controller.NAME or "
                        "estimator.NAME where both have NAME")
    c.add_argument("--error", default=None,
                   choices=["final_position_error", "max_position_error", "rms_position_error",
                            "max_heading_error", "final_heading_error"],
                   help="the error metric (default: final_position_error for posture, "
                        "max_position_error after the transient for tracking)")
    c.add_argument("--percentile", type=finite_float, default=95.0, metavar="Q",
                   help="the percentile over the draws, in (0, 100] (default 95)")
    c.add_argument("--weight", type=name_value, action="append", default=[],
                   metavar="NAME=W",
                   help="cost weight, >= 0: effort=W [m per N m s] and chattering=W [m per "
                        "N m] (default 0); repeatable")
    c.add_argument("--objectives", default="error", metavar="A,B",
                   help="objectives: error (default), or several of error, effort, "
                        "chattering, peak_torque (NSGA-II, a Pareto front)")
    k = p.add_argument_group("the constraints (docs/tuning.md)")
    k.add_argument("--min-gain-margin", type=positive_float, default=None, metavar="F",
                   help="smallest upper gain margin of the wheel-torque loops, a factor > 1")
    k.add_argument("--min-disk-margin", type=positive_float, default=None, metavar="ALPHA",
                   help="smallest MIMO disk margin alpha at the torque break")
    k.add_argument("--min-delay-margin", type=positive_float, default=None, metavar="S",
                   help="smallest delay margin [s]")
    k.add_argument("--sample-time-factor", type=_factor_or_off, default=1.5, metavar="F",
                   help="a sampled loop's largest stable sample time >= F x its own "
                        "(default 1.5; off: not checked)")
    k.add_argument("--max-peak-torque", type=_threshold, default=None, metavar="NM",
                   help="largest |tau| command over the draws [N m], or 'baseline'")
    k.add_argument("--max-chattering", type=_threshold, default=None, metavar="NM",
                   help="largest percentile of the torque's total variation [N m], or "
                        "'baseline'")
    k.add_argument("--no-motor-limits", dest="motor", action="store_false",
                   help="do not reject a candidate whose torque command asks more current "
                        "or voltage of the DC motors than their limits")
    k.add_argument("--motor-saturation", type=finite_float, default=0.0, metavar="F",
                   help="the largest fraction of a draw's samples (10 ms) at which a motor's "
                        "current or voltage demand may exceed its limit, in [0, 1) "
                        "(default 0: never)")
    e = p.add_argument_group("where the draws run")
    e.add_argument("--executor", default="threads", choices=["threads", "processes", "dask"],
                   help="runs each trial's draws: threads (default), processes, or dask "
                        "(with --scheduler)")
    e.add_argument("--workers", type=positive_int, default=None,
                   help="threads or processes (default: CPU count)")
    e.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="the dask scheduler (tcp://host:8786) of --executor dask")
    e.add_argument("--no-progress", dest="progress", action="store_false",
                   help="no progress bar (default: one on a terminal)")
    p.set_defaults(progress=None)
    add_out_option(p, "out/tune")
    return p


def _executor(args):
    """The executor of the draws, and what closes it."""
    if args.executor != "dask" and args.scheduler is not None:
        raise ValueError("--scheduler applies to --executor dask")
    if args.executor == "threads":
        return None, None
    if args.executor == "processes":
        from concurrent.futures import ProcessPoolExecutor
        pool = ProcessPoolExecutor(max_workers=args.workers)
        return pool, pool.shutdown
    if not args.scheduler:
        raise ValueError("--executor dask needs --scheduler ADDRESS (e.g. tcp://host:8786)")
    if args.workers is not None:
        raise ValueError("--workers (local threads or processes) does not apply with dask")
    from .montecarlo import _client
    client = _client(args.scheduler)
    return client.get_executor(), client.close


def _command_line() -> str | None:
    """The command as typed, when run as ``nhcontrol`` or ``python -m nhcontrol``."""
    name = Path(sys.argv[0]).name if sys.argv else ""
    if name in ("nhcontrol", "__main__.py") and "tune" in sys.argv[1:]:
        return "nhcontrol " + shlex.join(sys.argv[1:])
    return None


def run(args) -> int:
    from ..tuning import Constraints, tune
    if args.uncertainty is not None and not 0 <= args.uncertainty < 1:
        raise ValueError(f"--uncertainty is the draws' half-width, in [0, 1); got "
                         f"{args.uncertainty:g}")
    settings = loop_settings(args)
    space = dict(args.space) if args.space else None
    if args.space and len(space) != len(args.space):
        raise ValueError("--tune names a gain twice")
    weights = {}
    for name, value in args.weight:
        if name in weights:
            raise ValueError(f"--weight {name} is given twice")
        weights[name] = value
    constraints = Constraints(min_gain_margin=args.min_gain_margin,
                              min_disk_margin=args.min_disk_margin,
                              min_delay_margin=args.min_delay_margin,
                              sample_time_factor=args.sample_time_factor,
                              max_peak_torque=args.max_peak_torque,
                              max_chattering=args.max_chattering, motor=args.motor,
                              motor_saturation=args.motor_saturation)
    half_width = {} if args.uncertainty is None else {"uncertainty": args.uncertainty}
    executor, close = _executor(args)
    try:
        res = tune(**settings, **half_width, trials=args.trials, draws=args.draws,
                   seed=args.seed, noise_seed=args.noise_seed,
                   noise_per_draw=not args.same_noise, space=space, error=args.error,
                   percentile=args.percentile, weights=weights, objectives=args.objectives,
                   constraints=constraints, sampler=args.sampler, storage=args.storage,
                   study=args.study, out=args.out, holdout_seed=args.holdout_seed,
                   holdout_draws=args.holdout_draws, executor=executor, workers=args.workers,
                   progress=args.progress, command=_command_line())
    finally:
        if close is not None:
            close()
    s = res.summary
    t = s["trials"]
    rej = ", ".join(f"{k} {v}" for k, v in t["rejections"].items())
    failed = f", {t['failed']} failed" if t["failed"] else ""
    head = (f"{t['finished']} trials finished of {t['target']} ({t['complete']} met the "
            f"constraints, {t['rejected']} rejected{': ' + rej if rej else ''}{failed})")
    if s["best"] is None:
        print(f"{head}; no trial met every constraint, so no best_gains.json; wrote "
              f"{args.out}/trials.csv, summary.json, report.md, history.png", file=sys.stderr)
        return 1
    ev = s["evaluation"]
    q = s["settings"]["percentile"]
    metric = s["settings"]["error"]

    def fig(where, who):
        v = ev[where][who]["error"]
        return "nan" if v is None or not math.isfinite(v) else f"{v:.4g}"
    print(f"{head}; best trial {s['best']['trial']}: P{q:g} {metric} {fig('tuning', 'best')} "
          f"m on the tuning draws (baseline {fig('tuning', 'baseline')}), "
          f"{fig('held_out', 'best')} m held out (baseline {fig('held_out', 'baseline')}); "
          f"wrote {args.out}/" + ", ".join(res.files()))
    return 0
