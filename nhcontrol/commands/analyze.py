"""``nhcontrol analyze``: HGO poles, Hurwitz checks and margins to JSON and PNG."""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from ..analysis import AnalysisConfig, analyze, write_analysis
from ..analysis.loops import analysis_estimators, reference_observer
from ..analysis.observer import DEFAULT_EPS_SWEEP
from ..analysis.report import analysis_files
from ..io import result_set
from ..registry import ESTIMATORS, SYSTEMS
from .args import finite_float, float_list, name_value, out_dir, positive_float, positive_int


class _AnalysisChoices:
    """``--estimator`` choices: the registered estimators the analysis takes.

    Computed when argparse first asks (checking an observer builds its
    block), so the other sub-commands never pay for it.
    """

    def __contains__(self, name) -> bool:
        return name in analysis_estimators()

    def __iter__(self):
        return iter(analysis_estimators())

    def __len__(self) -> int:
        return len(analysis_estimators())


class _AnalysableSystems:
    """``--system`` choices: the registered systems with a model (their normal form)."""

    def __contains__(self, name) -> bool:
        return name in SYSTEMS and SYSTEMS[name].model is not None

    def __iter__(self):
        return iter([n for n, e in SYSTEMS.items() if e.model is not None])


def _system_help() -> str:
    listed = "; ".join(f"{n}: {SYSTEMS[n].help}" for n in _AnalysableSystems())
    return (f"the system of the class (default wmr); {listed}. A system with blocks of its "
            "own takes only the estimators it has (the derived ones: state, hgo)")


def _estimator_help() -> str:
    entries = {n: e for n, e in ESTIMATORS.items() if not e.discrete}
    listed = "; ".join(f"{n}: {e.help}" if e.help else n for n, e in entries.items())
    return ("estimator of the analysed loop (default hgo): a registered continuous-time "
            f"one that reads the plant state or is a normal-form observer; {listed}. "
            "State feedback is computed too, for comparison")


def _observer_help() -> str:
    groups: dict = {}  # gain names -> the estimators that take them
    for n, e in ESTIMATORS.items():
        if e.discrete or not e.measures or e.gains is None:
            continue
        groups.setdefault(", ".join(e.gains("tracking", None)), []).append(n)
    try:
        reported = reference_observer()  # state feedback reports it: its gains
    except ValueError:
        reported = None
    names = {", ".join((["state"] if reported in ns else []) + ns): g for g, ns in groups.items()}
    listed = "; ".join(f"{n}: {g}" for n, g in names.items())
    return f"override an observer gain ({listed}); repeatable"


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "analyze", help="linearized HGO poles, closed-loop Hurwitz checks and margins",
        description="Linearize the closed loop in tracking-error coordinates (the circle; "
                    "posture: the heading subsystem) and write DIR/analysis.json (poles, "
                    "Hurwitz verdicts, gain/phase/stability/disk margins; keys in "
                    "docs/analysis.md) and PNG figures.")
    p.add_argument("--reference", default="circle", choices=["circle", "posture"],
                   help="the circle's tracking loop (default) or the posture's heading loop")
    p.add_argument("--estimator", default="hgo", choices=_AnalysisChoices(),
                   help=_estimator_help())
    p.add_argument("--system", default="wmr", choices=_AnalysableSystems(),
                   help=_system_help())
    p.add_argument("--eps", type=positive_float, default=None,
                   help="HGO epsilon (default: the scenario's 0.01); not for an observer "
                        "without one (sta)")
    p.add_argument("--uncertainty", type=finite_float, default=0.0, metavar="F",
                   help="true parameters = nominal x (1 + F) (default 0: the operating "
                        "point is the origin)")
    p.add_argument("--gain", type=name_value, action="append", default=[], metavar="NAME=V",
                   help="override a BSMC gain (k1, k3, k4, a1, a2, gamma1, gamma2, mu1, mu2, "
                        "delta, tau_max); repeatable")
    p.add_argument("--observer", type=name_value, action="append", default=[],
                   metavar="NAME=V", help=_observer_help())
    p.add_argument("--eps-sweep", type=float_list, default=None, metavar="E1,E2,...",
                   help="epsilon grid of the sweeps (default 0.001,...,0.1)")
    _add_tradeoff_options(p)
    p.add_argument("--out", type=out_dir, default=Path("out/analyze"), metavar="DIR")
    return p


def _name_list(text: str) -> list[str]:
    return [v.strip() for v in text.split(",") if v.strip()]


def _add_tradeoff_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group(
        "the eps trade-off sweep", "closed-loop runs over eps x pose noise; steady tracking "
        "error, best eps per noise and the theory's (docs/analysis.md, 'The eps trade-off')")
    g.add_argument("--tradeoff", action="store_true",
                   help="also run the sweep: DIR/tradeoff_REFERENCE.png, tradeoff.csv and "
                        "analysis.json's 'tradeoff' (the default grid runs 360 loops)")
    g.add_argument("--tradeoff-eps", type=float_list, default=None, metavar="E1,E2,...",
                   help="eps grid (default 0.001,...,0.063, five a decade); the STA's "
                        "delta = eps^2/2")
    g.add_argument("--tradeoff-noise", type=float_list, default=None, metavar="S1,S2,...",
                   help="pose-noise std grid [m and rad] (default 0,3e-5,1e-4,3e-4,1e-3,3e-3)")
    g.add_argument("--tradeoff-references", type=_name_list, default=None,
                   metavar="R1,R2", help="circle, posture (default both)")
    g.add_argument("--tradeoff-estimators", type=_name_list, default=None, metavar="E1,...",
                   help="hgo, ehgo, sta (default all three)")
    g.add_argument("--tradeoff-t-final", type=positive_float, default=None, metavar="T",
                   help="horizon of each run [s] (default the scenario's: 30 circle, "
                        "10 posture); the steady error is over its last half")
    g.add_argument("--workers", type=positive_int, default=1, metavar="N",
                   help="processes running the sweep (default 1)")


_TRADEOFF_KEYS = {"tradeoff_eps": "eps", "tradeoff_noise": "noise",
                  "tradeoff_references": "references", "tradeoff_estimators": "estimators",
                  "tradeoff_t_final": "t_final"}


def tradeoff_settings(args) -> dict | None:
    """The sweep's keywords from the ``--tradeoff*`` options (None: no sweep)."""
    given = {k: getattr(args, opt) for opt, k in _TRADEOFF_KEYS.items()
             if getattr(args, opt) is not None}
    if not args.tradeoff:
        if given or args.workers != 1:
            first = next(iter(given), "workers")
            raise ValueError(f"--{'tradeoff-' if first != 'workers' else ''}"
                             f"{first.replace('_', '-')} applies only with --tradeoff")
        return None
    return given


def _fmt(x, unit=""):
    return "inf" if x is None else f"{x:.4g}{unit}"


def summary_line(report: dict) -> str:
    """One line with the verdicts and the headline margins."""
    s = report["settings"]
    obs = report["observer"]
    who = "HGO" if "observer_gains" not in obs else s["estimator"]
    parts = [f"{s['scenario']} / {s['estimator']}"
             + ("" if s.get("system", "wmr") == "wmr" else f" / {s['system']}"),
             f"{who} error poles {'Hurwitz' if obs['hurwitz'] else 'NOT Hurwitz'} "
             f"(margin {obs['margin_to_axis']:.4g} rad/s)"]
    if "heading" in report:
        h = report["heading"]
        parts.append(f"heading poles {', '.join(f'{p[0]:.4g}' for p in h['poles'][:2])}; "
                     f"C2 {'holds' if h['c2']['holds'] else 'FAILS'} "
                     f"(K2^2-4K1 = {h['c2']['margin_linearized']:.4g})")
    else:
        cl = report["closed_loop"]
        parts.append(f"closed loop {'Hurwitz' if cl['hurwitz'] else 'NOT Hurwitz'} "
                     f"(max Re {cl['max_real']:.4g})")
        if report.get("margins"):
            ch = report["margins"]["torque"]["channels"]
            parts.append("torque GM " + ", ".join(
                f"{c['channel']} {_fmt(c['gain_margin_upper_db'], ' dB')}" for c in ch)
                + ", PM " + ", ".join(f"{_fmt(c['phase_margin'], ' deg')}" for c in ch)
                + f", MIMO disk alpha {report['margins']['torque']['mimo']['disk']['alpha']:.4g}")
        parts.append(f"delay margin {1e3 * report['delay_margin']['min_delay_margin']:.3g} ms, "
                     f"largest stable sample time "
                     f"{1e3 * report['max_sample_time']['sampled_loop']['max_sample_time']:.3g} ms")
    return "; ".join(parts)


def run(args) -> int:
    cfg = AnalysisConfig(scenario="posture" if args.reference == "posture" else "tracking",
                         estimator=args.estimator, eps=args.eps, system=args.system,
                         uncertainty=args.uncertainty, gains=dict(args.gain),
                         observer=dict(args.observer))
    sweep = tradeoff_settings(args)
    with result_set(args.out, command="analyze", names=analysis_files()) as rs:  # DIR first
        if sweep is None or args.workers == 1:
            analysis = analyze(cfg, eps_values=args.eps_sweep or DEFAULT_EPS_SWEEP,
                               tradeoff=sweep)
        else:
            with ProcessPoolExecutor(max_workers=args.workers) as pool:
                analysis = analyze(cfg, eps_values=args.eps_sweep or DEFAULT_EPS_SWEEP,
                                   tradeoff={**sweep, "executor": pool})
        written = write_analysis(analysis, args.out, rs)
    line = summary_line(analysis.report)
    if analysis.tradeoff is not None:
        line += "; " + tradeoff_line(analysis.report["tradeoff"])
    print(f"{line}; wrote {args.out}/" + ", ".join(p.name for p in written))
    return 0


def tradeoff_line(table: dict) -> str:
    """The best eps at 1 mm of noise (or the largest sigma swept), per reference and observer."""
    noise = table["settings"]["noise"]
    sigma = min(noise, key=lambda v: abs(v - 1e-3))
    picks = [b for b in table["best_eps"] if b["noise"] == sigma]
    runs = table["runs"]
    parts = [f"{b['reference']}/{b['estimator']} "
             + ("none (all diverged)" if b["eps"] is None else f"{b['eps']:.3g}") for b in picks]
    return (f"trade-off: {len(runs)} runs ({sum(r['diverged'] for r in runs)} diverged), "
            f"best eps at {1e3 * sigma:g} mm: " + ", ".join(parts))
