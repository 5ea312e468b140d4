"""Argument types and shared options of the sub-commands.

Poses are typed in degrees on the command line (``X,Y,THETA_DEG``) and
passed to the API in radians. Every parse error is one line (argparse's,
exit status 2).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from ..registry import ACTUATORS, CONTROLLERS, ESTIMATORS, REFERENCES, SYSTEMS
from ..robots import ROBOTS
from ..spec import LOOP_DEFAULTS

__all__ = ["pose_deg", "finite_float", "positive_float", "positive_int", "torque_bound",
           "name_value",
           "name_setting", "loop_settings", "gains_file", "file_gains", "MAX_GAINS_BYTES",
           "discretizations", "float_list", "out_dir", "add_loop_options", "add_out_option",
           "given_options", "SIGNED_OPTIONS"]

#: Options whose value may start with a minus sign (``--x0 -3,2,-60``).
SIGNED_OPTIONS = ("--x0", "--xhat0", "--uncertainty")


def pose_deg(text: str) -> tuple[float, float, float]:
    """Parse ``X,Y,THETA_DEG`` into ``(x, y, theta_rad)``."""
    try:
        x, y, th = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected X,Y,THETA_DEG (three numbers separated by commas), got {text!r}") from None
    if not all(math.isfinite(v) for v in (x, y, th)):
        raise argparse.ArgumentTypeError(f"pose values must be finite, got {text!r}")
    return x, y, math.radians(th)


def finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def positive_float(text: str) -> float:
    value = finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def torque_bound(text: str) -> float:
    """A positive number or ``inf``."""
    if text.strip().lower() in ("inf", "none"):
        return math.inf
    return positive_float(text)


def name_value(text: str) -> tuple[str, float]:
    """Parse ``NAME=VALUE`` (a gain override)."""
    name, sep, value = text.partition("=")
    try:
        if not (sep and name.strip()):
            raise ValueError
        return name.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected NAME=VALUE with a number, e.g. k1=3.5, got {text!r}") from None


def name_setting(text: str) -> tuple[str, float | str]:
    """Parse ``NAME=VALUE`` (an actuator setting): a number, or a word such as a drive."""
    name, sep, value = text.partition("=")
    if not (sep and name.strip() and value.strip()):
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, e.g. T=0.02, got {text!r}")
    try:
        return name.strip(), float(value)
    except ValueError:
        return name.strip(), value.strip()


def float_list(text: str) -> list[float]:
    """Parse ``E1,E2,...``."""
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected numbers separated by commas, got {text!r}") from None


def out_dir(text: str) -> Path:
    """An output directory that can take a result set (:func:`nhcontrol.io.check_out_dir`)."""
    from ..io import check_out_dir
    try:
        check_out_dir(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return Path(text)


def add_out_option(p: argparse.ArgumentParser, default: str) -> None:
    """``--out DIR``, added last: it also records the parser's defaults (:func:`given_options`)."""
    p.add_argument("--out", type=out_dir, default=Path(default), metavar="DIR",
                   help=f"output directory (default {default}); its result set is replaced "
                        "whole, a user's other files there are kept")
    p.set_defaults(option_defaults={a.dest: a.default for a in p._actions
                                    if a.dest != "help"})


#: Largest gains file that ``--gains`` reads [bytes] (a gains set is a few hundred).
MAX_GAINS_BYTES = 1 << 16


def gains_file(text: str) -> dict:
    """Read ``--gains FILE``: the controller's gains as a JSON object by name (the layout of
    ``summary.json``'s ``settings.gains``), each a number, or null for "not given"; or a
    tuning's ``best_gains.json``: ``{"gains": {...}, "estimator_gains": {...}, ...}`` (the
    controller's and the estimator's gains, and what they were tuned for). One-line errors.

    Returns the controller's gains; a tuning's file's estimator gains are under the key
    :data:`ESTIMATOR_GAINS_KEY` and what it was tuned for under :data:`TUNED_FOR_KEY`. The
    names are the blocks', checked when the loop is resolved.
    """
    import json
    import os
    import stat

    def bad(why):
        return argparse.ArgumentTypeError(f"{text!r}: {why}")

    def constant(name):
        raise bad(f"{name} is not a gain (the file must be strict JSON with finite numbers)")
    try:
        st = os.stat(text)
        if not stat.S_ISREG(st.st_mode):
            raise bad("not a regular file")
        if st.st_size > MAX_GAINS_BYTES:
            raise bad(f"{st.st_size} bytes, more than a gains file ({MAX_GAINS_BYTES} at most)")
        with open(text, "rb") as f:
            data = json.loads(f.read(MAX_GAINS_BYTES + 1), parse_constant=constant)
    except OSError as exc:
        raise bad(exc.strerror or type(exc).__name__) from None
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise bad("not JSON") from None
    except RecursionError:
        raise bad("nested too deeply for a gains file") from None
    if not isinstance(data, dict):
        raise bad(f"expected a JSON object of gains by name ({{\"k1\": 3.5, ...}}), got "
                  f"{type(data).__name__}")
    if isinstance(data.get("gains"), dict):  # a tuning's best_gains.json
        est = data.get("estimator_gains")
        if est is not None and not isinstance(est, dict):
            raise bad(f"estimator_gains must be an object of gains by name or null, got "
                      f"{type(est).__name__}")
        gains = _gain_values(data["gains"], bad)
        if est is not None:
            gains[ESTIMATOR_GAINS_KEY] = _gain_values(est, bad, "estimator gain")
        gains[TUNED_FOR_KEY] = {k: data.get(k) for k in ("controller", "estimator")
                                if isinstance(data.get(k), str)}
        return gains
    return _gain_values(data, bad)


#: Keys of :func:`gains_file`'s result for a tuning's file (no gain has these names).
ESTIMATOR_GAINS_KEY, TUNED_FOR_KEY = "<estimator_gains>", "<tuned_for>"


def _gain_values(data: dict, bad, what: str = "gain") -> dict:
    """The gains of a JSON object: numbers, or null (not given)."""
    for name, value in data.items():
        if value is not None and (isinstance(value, bool)
                                  or not isinstance(value, (int, float))):
            raise bad(f"{what} {name} must be a number, got {value!r}")
        if isinstance(value, float) and not math.isfinite(value):
            raise bad(f"{what} {name} must be finite, got {value!r}")
    return dict(data)


def file_gains(args: argparse.Namespace) -> tuple[dict | None, dict | None]:
    """The controller's and the estimator's gains of ``--gains FILE`` and ``--gain``; a
    tuning's file made for another controller or estimator is a one-line error."""
    data = dict(args.gains or {})
    est = data.pop(ESTIMATOR_GAINS_KEY, None)
    tuned_for = data.pop(TUNED_FOR_KEY, {})
    for what in ("controller", "estimator"):
        want, have = tuned_for.get(what), getattr(args, what, None)
        if want is not None and have is not None and want != have:
            raise ValueError(f"--gains: the file holds gains tuned for the {want!r} {what}, "
                             f"not {have!r}; give --{what} {want}")
    return {**data, **dict(args.gain)} or None, est


def loop_settings(args: argparse.Namespace) -> dict:
    """The loop options (:func:`add_loop_options`) as settings of :func:`nhcontrol.resolve`
    (None: not given; ``uncertainty`` is each command's own)."""
    gains, estimator_gains = file_gains(args)
    return dict(system=args.system, reference=args.reference, controller=args.controller,
                estimator=args.estimator, disturbance=args.disturbance, t_final=args.t_final,
                noise=args.noise, x0=args.x0, xhat0=args.xhat0, tau_max=args.tau_max,
                eps=args.eps, gains=gains, estimator_gains=estimator_gains,
                actuator=args.actuator,
                actuator_params=dict(args.actuator_params) or None, robot=args.robot,
                sample_time=args.sample_time, delay=args.delay, pose_rate=args.pose_rate,
                pose_latency=args.pose_latency, pose_dropout=args.pose_dropout,
                encoder_counts=args.encoder_counts, discretization=args.discretization)


def given_options(args: argparse.Namespace) -> set[str]:
    """The options given on the command line with a value other than their default."""
    defaults = getattr(args, "option_defaults", {})
    return {k for k, v in vars(args).items() if k in defaults and v != defaults[k]}


def nonnegative_float(text: str) -> float:
    """A finite number >= 0 (a delay, a latency)."""
    v = finite_float(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return v


def discretizations() -> list[str]:
    """``--discretization`` choices: ``auto`` and every form of the registered estimators."""
    return ["auto", *dict.fromkeys(m for e in ESTIMATORS.values() for m in e.forms)]


def add_digital_options(p: argparse.ArgumentParser) -> None:
    """The digital controller (sample time, computation delay, observer form) and the sensors."""
    p.add_argument("--sample-time", type=positive_float, default=None, metavar="S",
                   help="run the loop sampled: controller and estimator every S seconds, "
                        "torques held (zero-order hold) [s] (default: continuous time; with "
                        "--noise or the EKF 0.001)")
    p.add_argument("--delay", type=nonnegative_float, default=None, metavar="S",
                   help="computation delay of the sampled controller [s]: its torques reach "
                        "the wheels S later; whole samples of --sample-time (default 0)")
    p.add_argument("--discretization", default=None, choices=discretizations(),
                   help="the observer's discrete-time form in the sampled loop: auto (its "
                        "recommended one), or a method it has; "
                        + "; ".join(f"{n}: {', '.join(e.forms)}"
                                    for n, e in ESTIMATORS.items() if e.forms)
                        + " (default: the continuous observer stepped by RK4)")
    p.add_argument("--pose-rate", type=positive_float, default=None, metavar="HZ",
                   help="the pose sensor's own rate [Hz], a whole number of samples per "
                        "measurement (default: every sample)")
    p.add_argument("--pose-latency", type=nonnegative_float, default=None, metavar="S",
                   help="delay from taking a pose measurement to delivering it [s], whole "
                        "samples (default 0)")
    p.add_argument("--pose-dropout", type=nonnegative_float, default=None, metavar="P",
                   help="probability that a pose measurement is lost, in [0, 1) (default 0)")
    p.add_argument("--encoder-counts", type=positive_int, default=None, metavar="N",
                   help="wheel encoders of N counts per revolution, speed by differencing at "
                        "the sample rate (the odometry estimator reads them; default 4096 "
                        "there, none otherwise)")


def add_loop_options(p: argparse.ArgumentParser, estimator: str | None = None,
                     estimators=None, noise_help: str = "") -> None:
    """The options that choose a loop, with choices and help from the registries and
    defaults from :data:`nhcontrol.spec.LOOP_DEFAULTS` (``estimator``: a command's own)."""
    d = LOOP_DEFAULTS
    estimator = estimator or d["estimator"]
    p.add_argument("--system", default=d["system"], choices=list(SYSTEMS),
                   help=f"the robot ({SYSTEMS.help()}; default {d['system']})")
    p.add_argument("--reference", default=d["reference"], choices=list(REFERENCES),
                   help=f"what to track ({REFERENCES.help()}; default {d['reference']})")
    p.add_argument("--controller", default=d["controller"], choices=list(CONTROLLERS),
                   help=f"{CONTROLLERS.help()} (default {d['controller']})")
    names = list(ESTIMATORS) if estimators is None else estimators
    p.add_argument("--estimator", default=estimator, choices=names,
                   help="; ".join(f"{n}: {ESTIMATORS[n].help}" for n in names)
                   + f" (default {estimator})")
    p.add_argument("--uncertainty", type=finite_float, default=None, metavar="F",
                   help="relative parameter error [-]: true parameters = nominal x (1 + F); F "
                        f"may be negative (default {d['uncertainty']})")
    p.add_argument("--no-disturbance", dest="disturbance", action="store_const", const=False,
                   default=None,
                   help="switch off the disturbance tau_d = [5 sin 3t, 5 sin 3t] [N m]")
    p.add_argument("--t-final", type=positive_float, default=None, metavar="S",
                   help="horizon [s] (default: the reference's: circle 30, lemniscate 160, "
                        "posture 10)")
    p.add_argument("--noise", type=finite_float, default=None, metavar="STD",
                   help="white pose-measurement noise, std [m and rad] (needs an estimator "
                        "that reads the measured pose; the loop then runs sampled at 1 ms"
                        f"{noise_help}; default {d['noise']})")
    p.add_argument("--x0", type=pose_deg, default=None, metavar="X,Y,THETA_DEG",
                   help="initial pose [m, m, deg] (default: the reference's)")
    p.add_argument("--xhat0", type=pose_deg, default=None, metavar="X,Y,THETA_DEG",
                   help="initial pose estimate of the observer [m, m, deg] (an estimator "
                        "that reads the measured pose only)")
    p.add_argument("--tau-max", type=torque_bound, default=None, metavar="NM",
                   help="per-wheel torque bound [N m] (globally bounded control); 'inf' for "
                        "none (default: none under state feedback, 40 under output feedback)")
    p.add_argument("--eps", type=positive_float, default=None,
                   help="high-gain parameter epsilon [-] of the HGO and extended HGO "
                        "(default 0.01)")
    p.add_argument("--gains", type=gains_file, default=None, metavar="FILE",
                   help="the controller's gains from a JSON object by name, the layout of "
                        "summary.json's settings.gains (e.g. {\"k1\": 3.5, \"tau_max\": 40}); "
                        "the others keep the scenario's; or a tuning's best_gains.json "
                        "(nhcontrol tune): the controller's and the estimator's gains")
    p.add_argument("--gain", type=name_value, action="append", default=[], metavar="NAME=V",
                   help="one controller gain, e.g. k1=3.5 (over --gains); repeatable")
    p.add_argument("--actuator", default=None, choices=list(ACTUATORS),
                   help=f"between the torque command and the wheels: {ACTUATORS.help()} "
                        "(default ideal; a --robot brings its motors)")
    p.add_argument("--actuator-param", dest="actuator_params", type=name_setting,
                   action="append", default=[], metavar="NAME=V",
                   help="an actuator setting in SI units (lag: T [s]; rate_limit: rate "
                        "[N m/s], T [s]; dc_motor: R [ohm], La [H], kt [N m/A], ke [V s/rad], "
                        "N [-], eta [-], V_max [V], i_max [A], wc [rad/s], drive "
                        "inversion|current_loop); repeatable")
    p.add_argument("--robot", default=None, choices=list(ROBOTS),
                   help="a real robot's preset: its parameters, motors, gains, torque bound "
                        "and its own circle and posture start (docs/robots.md); add "
                        "--noise and --sample-time for its sensor and controller rate")
    add_digital_options(p)
