"""``nhcontrol simulate``: one closed-loop run to CSV, JSON and PNG."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub) -> argparse.ArgumentParser:
    from ..cli import finite_float, pose_deg, positive_float, torque_bound
    from ..simulate import CONTROLLERS, ESTIMATORS
    p = sub.add_parser(
        "simulate", help="simulate one closed-loop run",
        description="Simulate the WMR in closed loop and write DIR/trajectory.csv, "
                    "DIR/summary.json and DIR/simulation.png. Values that start with a "
                    "minus sign may be written as --x0 -3,2,-60 or --x0=-3,2,-60.")
    p.add_argument("--reference", default="circle", choices=["circle", "lemniscate", "posture"])
    p.add_argument("--controller", default="bsmc", choices=list(CONTROLLERS))
    p.add_argument("--estimator", default="state", choices=list(ESTIMATORS))
    p.add_argument("--uncertainty", type=finite_float, default=0.2, metavar="F",
                   help="true parameters = nominal x (1 + F); F may be negative (default 0.2)")
    p.add_argument("--no-disturbance", dest="disturbance", action="store_false",
                   help="switch off tau_d = [5 sin 3t, 5 sin 3t] N m")
    p.add_argument("--noise", type=finite_float, default=0.0, metavar="STD",
                   help="white measurement noise on the pose (needs --estimator hgo, ehgo or ekf)")
    p.add_argument("--t-final", type=positive_float, default=None, metavar="T",
                   help="horizon [s] (default: the scenario's: 30, 160 or 10)")
    p.add_argument("--x0", type=pose_deg, default=None, metavar="X,Y,THETA_DEG")
    p.add_argument("--xhat0", type=pose_deg, default=None, metavar="X,Y,THETA_DEG",
                   help="initial pose estimate of the observer")
    p.add_argument("--tau-max", type=torque_bound, default=None, metavar="NM",
                   help="per-wheel torque bound (globally bounded control); 'inf' for none "
                        "(default: none, 40 N m for posture under output feedback)")
    p.add_argument("--eps", type=positive_float, default=None, help="HGO epsilon")
    p.add_argument("--method", default="LSODA", choices=["LSODA", "BDF", "Radau", "RK45", "fast"],
                   help="solve_ivp method for python-control's solver (default LSODA), or "
                        "'fast' for the compiled loop (same kernels, continuous time only)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("out/simulate"), metavar="DIR")
    p.add_argument("--animate", action="store_true",
                   help="also write DIR/animation.gif, the robot following its reference")
    return p


def run(args) -> int:
    from ..io import save_figure, write_json, write_response_csv
    from ..metrics import metrics
    from ..plotting import plot_run
    from ..simulate import simulate
    resp = simulate(reference=args.reference, controller=args.controller,
                    estimator=args.estimator, uncertainty=args.uncertainty,
                    disturbance=args.disturbance, noise=args.noise, t_final=args.t_final,
                    x0=args.x0, xhat0=args.xhat0, seed=args.seed, tau_max=args.tau_max,
                    eps=args.eps, method=args.method)
    summary = {"settings": resp.params, "metrics": metrics(resp, transient=min(5.0, resp.time[-1] / 2))}
    write_response_csv(resp, args.out / "trajectory.csv")
    write_json(summary, args.out / "summary.json")
    save_figure(plot_run(resp), args.out / "simulation.png")
    written = "trajectory.csv, summary.json, simulation.png"
    if getattr(args, "animate", False):
        from ..animation import animate
        animate(resp, args.out / "animation.gif")
        written += ", animation.gif"
    m = summary["metrics"]
    print(f"{args.reference} / {args.controller} / {args.estimator}: max position error after "
          f"transient {m['max_position_error']:.4g} m, final {m['final_position_error']:.4g} m; "
          f"wrote {args.out}/{written}")
    return 0
