"""``nhcontrol export c``: the digital controller and observer as a C99 module."""

from __future__ import annotations

import argparse

_TARGETS = {"c": "a dependency-free C99 module (nhcontrol_ctrl.h/.c, main.c, README.md)"}


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("export", help="export the digital controller and observer as C99",
                       description="Export the controller and estimator in the discrete-time "
                                   "form of the sampled-data loop, as code for a robot's "
                                   "processor.")
    targets = p.add_subparsers(dest="target", metavar="TARGET", required=True,
                               parser_class=type(p))
    c = targets.add_parser(
        "c", help=_TARGETS["c"],
        description="Write a self-contained C99 module into DIR as one result set (a re-export "
                    "replaces it whole): nhcontrol_ctrl.h and nhcontrol_ctrl.c (the controller "
                    "and the discrete observer translated from the toolbox's kernels, gains, "
                    "nominal model, Ts and torque bound as constants; nhc_init, nhc_step, "
                    "nhc_reference and, for a robot with motors, nhc_drive), main.c (replays "
                    "sequence.csv, a run of the Python sampled-data loop), README.md and "
                    "export.json. Unsupported settings, a sample time beyond the largest stable "
                    "one, or gains failing the Hurwitz check or C1-C3: one line, exit 2, "
                    "nothing written.")
    c.add_argument("--controller", default="bsmc", help="bsmc (default) or backstepping")
    c.add_argument("--estimator", default="hgo", help="hgo (default), ehgo or sta")
    c.add_argument("--sample-time", dest="sample_time", type=float, default=1e-3,
                   metavar="TS", help="sample time [s] (default 0.001)")
    c.add_argument("--discretization", default=None, metavar="NAME",
                   help="the estimator's discrete form (default its recommended one: zoh "
                        "for hgo and ehgo, implicit for sta)")
    c.add_argument("--gains", default=None, metavar="FILE",
                   help='JSON file of the controller\'s gains by name, or {"controller": '
                        '{...}, "estimator": {...}}')
    c.add_argument("--robot", default=None, metavar="NAME",
                   help="a robot preset (e.g. turtlebot3_burger): its parameters, gains, "
                        "torque bound and motors")
    c.add_argument("--system", default=None, metavar="NAME",
                   help="a registered system of the class (default wmr)")
    c.add_argument("--reference", default="circle", metavar="NAME",
                   help="the reference exported as nhc_reference, and whose gain set applies "
                        "(default circle; posture: the posture gains)")
    c.add_argument("--delay", type=float, default=None, metavar="SECONDS",
                   help="computation delay, a whole number of samples (default none)")
    prec = c.add_mutually_exclusive_group()
    prec.add_argument("--float", dest="precision", action="store_const", const="float",
                      help="nhc_real is float")
    prec.add_argument("--double", dest="precision", action="store_const", const="double",
                      help="nhc_real is double (the default)")
    c.set_defaults(precision="double")
    c.add_argument("--sequence", type=float, default=1.0, metavar="SECONDS",
                   help="length of the stored measurement sequence main.c replays "
                        "(default 1; 0: none)")
    c.add_argument("--out", required=True, metavar="DIR", help="output directory")
    return p


def run(args) -> int:
    from ..export import export_c
    mod = export_c(controller=args.controller, estimator=args.estimator,
                   sample_time=args.sample_time, discretization=args.discretization,
                   gains=args.gains, robot=args.robot, system=args.system,
                   precision=args.precision, out=args.out, reference=args.reference,
                   delay=args.delay, sequence_seconds=args.sequence)
    s = mod.spec
    print(f"wrote {args.out}: {s.controller.name} + {s.estimator.name} ({s.discretization}), "
          f"Ts = {s.sample_time:g} s, {mod.info['precision']}")
    return 0
