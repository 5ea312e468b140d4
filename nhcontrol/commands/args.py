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

__all__ = ["pose_deg", "finite_float", "positive_float", "positive_int", "torque_bound", "name_value",
           "name_setting", "loop_extras", "discretizations",
           "float_list", "out_dir", "add_loop_options", "add_out_option", "given_options",
           "SIGNED_OPTIONS"]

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


def loop_extras(args: argparse.Namespace) -> dict:
    """The actuator, robot and digital-controller options as keyword arguments of
    :func:`nhcontrol.resolve`."""
    return dict(actuator=args.actuator, actuator_params=dict(args.actuator_params) or None,
                robot=args.robot, sample_time=args.sample_time, delay=args.delay,
                pose_rate=args.pose_rate, pose_latency=args.pose_latency,
                pose_dropout=args.pose_dropout, encoder_counts=args.encoder_counts,
                discretization=args.discretization)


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


def add_loop_options(p: argparse.ArgumentParser, estimator: str = "state",
                     estimators=None) -> None:
    """The options that choose a loop, with choices and help from the registries."""
    p.add_argument("--system", default="wmr", choices=list(SYSTEMS),
                   help=f"the robot ({SYSTEMS.help()}; default wmr)")
    p.add_argument("--reference", default="circle", choices=list(REFERENCES),
                   help=f"what to track ({REFERENCES.help()}; default circle)")
    p.add_argument("--controller", default="bsmc", choices=list(CONTROLLERS),
                   help=f"{CONTROLLERS.help()} (default bsmc)")
    names = list(ESTIMATORS) if estimators is None else estimators
    p.add_argument("--estimator", default=estimator, choices=names,
                   help="; ".join(f"{n}: {ESTIMATORS[n].help}" for n in names)
                   + f" (default {estimator})")
    p.add_argument("--uncertainty", type=finite_float, default=0.2, metavar="F",
                   help="relative parameter error [-]: true parameters = nominal x (1 + F); F "
                        "may be negative (default 0.2)")
    p.add_argument("--no-disturbance", dest="disturbance", action="store_false",
                   help="switch off the disturbance tau_d = [5 sin 3t, 5 sin 3t] [N m]")
    p.add_argument("--t-final", type=positive_float, default=None, metavar="S",
                   help="horizon [s] (default: the reference's: circle 30, lemniscate 160, "
                        "posture 10)")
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
