"""``nhcontrol montecarlo``: robustness over random parameters, on the fast path."""

from __future__ import annotations

import argparse
import inspect

from ..montecarlo import montecarlo
from ..registry import ESTIMATORS
from .args import add_loop_options, add_out_option, loop_settings, positive_int

#: Seconds to wait for a dask scheduler before the one-line error.
SCHEDULER_TIMEOUT = 10


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "montecarlo", help="Monte Carlo robustness study (fast compiled path)",
        description="Draw each true physical parameter uniformly within +-F of nominal and the "
                    "disturbance phase uniformly, simulate every draw on the compiled fast "
                    "path and write one result set into DIR (written whole or not at all): "
                    "draws.csv (one row per draw: its parameters, status, t_stop [s] and "
                    "metrics in SI units; the same columns whatever the outcome), "
                    "summary.json (settings, versions, outcomes, each failed draw's cause, "
                    "percentiles), envelope_trajectory.png, envelope_error.png, "
                    "final_error_hist.png and, with --traces, traces.npz.")
    p.add_argument("--n", type=positive_int, default=100, metavar="N",
                   help="number of draws (default 100)")
    add_loop_options(p, estimator=inspect.signature(montecarlo).parameters["estimator"].default,
                     estimators=[n for n, e in ESTIMATORS.items() if not e.discrete],
                     noise_help=", and every draw sees the same noise sequence unless "
                                "--noise-per-draw")
    p.add_argument("--noise-per-draw", action="store_true",
                   help="each draw its own noise sequence (its seed in draws.csv's noise_seed "
                        "column)")
    p.add_argument("--seed", type=int, default=0, help="root seed of the draws (default 0)")
    p.add_argument("--chunk-size", type=positive_int, default=None, metavar="K",
                   help="draws per task (default: about four tasks per worker, at most 50)")
    p.add_argument("--workers", type=positive_int, default=None,
                   help="threads of the local executor (default: CPU count); not with "
                        "--scheduler")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on a dask.distributed cluster (e.g. tcp://host:8786); "
                        "needs the 'dist' extra")
    p.add_argument("--traces", action="store_true",
                   help="also write DIR/traces.npz: per draw x, y [m], position error [m] "
                        "and heading error [rad] every 0.1 s (np.load reads it)")
    p.add_argument("--no-progress", dest="progress", action="store_false",
                   help="no progress bar (default: one on a terminal)")
    p.set_defaults(progress=None)
    add_out_option(p, "out/montecarlo")
    return p


def run(args) -> int:
    if args.scheduler is not None and not args.scheduler.strip():
        raise ValueError("--scheduler needs the address of a dask scheduler "
                         "(e.g. tcp://host:8786), got ''")
    if args.scheduler and args.workers is not None:
        raise ValueError("--workers (local threads) does not apply with --scheduler")
    client = _client(args.scheduler) if args.scheduler else None
    try:
        half_width = {} if args.uncertainty is None else {"uncertainty": args.uncertainty}
        res = montecarlo(args.n, **half_width, seed=args.seed,
                         executor=client.get_executor() if client else None,
                         chunk_size=args.chunk_size, workers=args.workers,
                         progress=args.progress, out=args.out, traces=args.traces,
                         noise_per_draw=args.noise_per_draw, **loop_settings(args))
    finally:
        if client is not None:
            client.close()
    s = res.summary
    fin = s["percentiles"].get("final_position_error", {})
    failed = ", ".join(f"{k} {v}" for k, v in s["outcomes"].items() if k != "ok" and v)
    print(f"{s['n_draws']} draws ({s['n_diverged']} failed{': ' + failed if failed else ''}) "
          f"in {s['wall_time_s']:.1f} s ({s['draws_per_s']:.1f} draws/s); final position "
          f"error median {fin.get('p50', float('nan')):.3g} m, 95th percentile "
          f"{fin.get('p95', float('nan')):.3g} m; wrote {args.out}/draws.csv, summary.json, "
          f"envelope_*.png, final_error_hist.png{', traces.npz' if args.traces else ''}")
    return 0


def _client(address):
    try:
        from dask.distributed import Client
    except ImportError:
        raise ValueError("--scheduler needs dask.distributed: "
                         "pip install 'nhcontrol[dist]'") from None
    try:
        return Client(address, timeout=SCHEDULER_TIMEOUT)
    except (OSError, TimeoutError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(f"cannot reach the dask scheduler at {address!r}: {first}") from None
