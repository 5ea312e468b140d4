"""``nhcontrol simulate``: one closed-loop run to CSV, JSON and PNG, repeatable from its record."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from ..io import result_set, save_figure, write_json, write_response_csv
from .args import add_loop_options, add_out_option, given_options, loop_settings

#: Options a run recorded with ``--from`` may still take (where to write, and the GIF).
FROM_ALLOWS = {"out", "animate", "from_summary"}


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "simulate", help="simulate one closed-loop run",
        description="Simulate a closed loop and write one result set into DIR (written whole "
                    "or not at all; files of an earlier run there are replaced, other files "
                    "kept): trajectory.csv (t [s] and every signal, SI units, angles in "
                    "rad), summary.json (every setting, the versions, the metrics; "
                    "--from re-runs it), simulation.png, and animation.gif with --animate. "
                    "Poses are typed in degrees. Values that start with a minus sign may "
                    "be written as --x0 -3,2,-60 or --x0=-3,2,-60.")
    add_loop_options(p)
    p.add_argument("--method", default="auto",
                   choices=["auto", "fast", "LSODA", "BDF", "Radau", "RK45"],
                   help="auto (default): the compiled loop where every block has kernels, "
                        "else python-control's LSODA; fast: insist on the compiled loop; "
                        "or a solve_ivp method for python-control (not with --noise: the "
                        "loop runs sampled)")
    p.add_argument("--seed", type=int, default=None,
                   help="seed of the measurement noise (with --noise; default 0)")
    p.add_argument("--animate", action="store_true",
                   help="also write DIR/animation.gif, the robot following its reference")
    p.add_argument("--from", dest="from_summary", type=Path, default=None, metavar="SUMMARY",
                   help="re-run the run recorded in SUMMARY (a summary.json of simulate) with "
                        "its settings; only --out and --animate may be added")
    add_out_option(p, "out/simulate")
    return p


def _options(args) -> dict:
    """The keyword arguments of :func:`nhcontrol.simulate` for these options, every
    default spelled out (the run's record: SI units, angles in rad)."""
    if args.seed is not None and not args.noise:
        raise ValueError("--seed (of the measurement noise) does not apply without --noise")
    if args.noise and args.method not in ("auto", "fast"):
        raise ValueError(f"--method {args.method} does not apply with --noise: the loop runs "
                         "sampled at 1 ms")
    given = dict(loop_settings(args), uncertainty=args.uncertainty, seed=args.seed,
                 method=args.method)
    return _defaults() | {k: v for k, v in given.items() if v is not None}


def _defaults() -> dict:
    """The recordable options' defaults (:data:`~nhcontrol.spec.LOOP_DEFAULTS`,
    :data:`~nhcontrol.run.RUN_DEFAULTS`)."""
    from ..run import RUN_DEFAULTS
    from ..spec import LOOP_DEFAULTS
    return {n: v for n, v in {**LOOP_DEFAULTS, **RUN_DEFAULTS}.items() if n in recordable()}


def _encode(options: dict) -> dict:
    """JSON keeps every float exactly (repr); inf, which strict JSON lacks, as "inf"."""
    return {k: ("inf" if isinstance(v, float) and math.isinf(v) and v > 0 else
                list(v) if isinstance(v, tuple) else v) for k, v in options.items()}


def _decode(options: dict) -> dict:
    return {k: math.inf if v == "inf" else tuple(v) if isinstance(v, list) else v
            for k, v in options.items()}


#: Largest summary.json that --from reads [bytes] (a run's record is a few kB).
MAX_RECORD_BYTES = 1 << 20


def recorded_options(path: Path) -> dict:
    """The options recorded in a ``summary.json`` of ``simulate``; ``ValueError`` if it is not one.

    Only a regular file of at most :data:`MAX_RECORD_BYTES`, strict JSON (no
    NaN or Infinity), and only the options this command records: everything
    else is refused before the run (the values are checked by
    :func:`nhcontrol.simulate` as any others).
    """
    record = _read_record(Path(path))
    run = record.get("run") if isinstance(record, dict) else None
    if not (isinstance(run, dict) and run.get("command") == "simulate"
            and isinstance(run.get("options"), dict)):
        raise ValueError(f"--from {str(path)!r} is not a summary.json written by "
                         "'nhcontrol simulate' (no run.options)")
    unknown = set(run["options"]) - set(recordable())
    if unknown:
        raise ValueError(f"--from {str(path)!r} records options 'nhcontrol simulate' does not "
                         f"record: {sorted(unknown)}")
    return _decode(run["options"])


def recordable() -> list[str]:
    """The options a ``simulate`` record holds: :func:`nhcontrol.simulate`'s settings and run
    options (:data:`~nhcontrol.spec.LOOP_DEFAULTS`, :data:`~nhcontrol.run.RUN_DEFAULTS`),
    but the objects (the nominal model, params overrides)."""
    from ..run import RUN_DEFAULTS
    from ..spec import LOOP_DEFAULTS
    return [n for n in (*LOOP_DEFAULTS, *RUN_DEFAULTS) if n not in ("nominal", "params")]


def _read_record(path: Path):
    import os
    import stat

    def strict(constant):
        raise ValueError(f"--from {str(path)!r} is not strict JSON ({constant})")
    try:
        st = os.stat(path)
        if not stat.S_ISREG(st.st_mode):
            raise ValueError(f"--from {str(path)!r} is not a regular file")
        if st.st_size > MAX_RECORD_BYTES:
            raise ValueError(f"--from {str(path)!r} is {st.st_size} bytes, more than a run's "
                             f"record ({MAX_RECORD_BYTES} at most)")
        with open(path, "rb") as f:
            text = f.read(MAX_RECORD_BYTES + 1)
    except OSError as exc:
        raise ValueError(f"--from {str(path)!r}: {exc.strerror}") from None
    try:
        return json.loads(text, parse_constant=strict)
    except RecursionError:
        raise ValueError(f"--from {str(path)!r} is nested too deeply for a run's record") from None
    except UnicodeDecodeError:
        raise ValueError(f"--from {str(path)!r} is not UTF-8 text") from None
    except json.JSONDecodeError:
        raise ValueError(f"--from {str(path)!r} is not JSON") from None


def run(args) -> int:
    from ..metrics import metrics
    from ..plotting import plot_run
    from ..simulate import simulate
    if args.from_summary is not None:
        extra = given_options(args) - FROM_ALLOWS
        if extra:
            raise ValueError(f"--from re-runs the recorded settings; it does not combine with "
                             f"{', '.join('--' + n.replace('_', '-') for n in sorted(extra))}")
        options = recorded_options(args.from_summary)
    else:
        options = _options(args)
    names = ["trajectory.csv", "summary.json", "simulation.png"] + (
        ["animation.gif"] if args.animate else [])
    with result_set(args.out, command="simulate", names=names) as rs:  # checks DIR first
        resp = simulate(**options)
        summary = {"run": {"command": "simulate", "options": _encode(options)},
                   "settings": resp.params,
                   "metrics": metrics(resp, transient=min(5.0, resp.time[-1] / 2))}
        write_response_csv(resp, rs.file("trajectory.csv"))
        write_json(summary, rs.file("summary.json"))
        save_figure(plot_run(resp), rs.file("simulation.png"))
        if args.animate:
            from ..animation import animate  # pillow and a frame loop: only when asked
            animate(resp, rs.file("animation.gif"))
    m = summary["metrics"]
    print(f"{options['reference']} / {options['controller']} / {options['estimator']}: max "
          f"position error after transient {m['max_position_error']:.4g} m, final "
          f"{m['final_position_error']:.4g} m; wrote {args.out}/"
          + ", ".join(p.name for p in rs.paths))
    return 0
