"""Benchmarks of the fast path against python-control, and of the Monte Carlo.

Run from the repository root::

    python benchmarks/bench.py            # full: 5 baseline runs, 1000 draws
    python benchmarks/bench.py --quick    # a smoke run (2 baseline runs, 100 draws)
    python benchmarks/bench.py --cold     # also the first run in a fresh cache (minutes)

Each part runs in its own subprocess, so its peak memory (``ru_maxrss``) is
its own. The machine may be shared: the baseline and the fast path are timed
interleaved in the same process (both see the same load), and the report
gives medians and the ratio of the medians, printed last; for the Monte
Carlo it also gives the CPU time per draw and how many cores were busy
(CPU time / wall time), which tells a loaded machine from a slow code.
Results go to stdout and to ``benchmarks/results.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
T_FINAL = 30.0
TOL = dict(rtol=1e-6, atol=1e-8, max_step=0.01)


def _peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def _cpu_median(fn, repeats: int) -> float:
    """Median CPU time of ``fn()`` in the calling thread [s].

    The thread's, not the process's: a shared machine's waits do not count,
    and neither do other threads (OpenBLAS's pool spins for a while after
    python-control's linear algebra, which made the process's CPU time
    exceed the wall time of a run).
    """
    times = []
    for _ in range(repeats):
        start = time.thread_time()
        fn()
        times.append(time.thread_time() - start)
    return _median(times)


def part_rhs(evals: int) -> dict:
    """One compiled ``loop_rhs`` evaluation, against python-control's ``loop.dynamics``."""
    import numpy as np
    from numba import njit

    from nhcontrol import fast
    from nhcontrol.simulate import build

    @njit
    def many(rhs, x, prm, n):  # the compiled rhs called from compiled code, as the solver does
        acc = 0.0
        dx = np.empty(x.shape[0])
        for _ in range(n):
            x[0] += 1e-15
            rhs(0.0, x, prm, dx)
            acc += dx[0]
        return acc

    out = {}
    for est in ("hgo", "ehgo"):
        setup = build("circle", estimator=est)
        fl = fast.fast_loop(setup)
        x, prm, rhs = fl.x0.copy(), fl.prm, fl.module.module.rhs
        many(rhs, x, prm, 10)
        fast_us = 1e6 * _cpu_median(lambda rhs=rhs, x=x, prm=prm: many(rhs, x, prm, evals),
                                    9) / evals
        u0 = np.zeros(0)
        slow_us = 1e6 * _cpu_median(
            lambda setup=setup, x=x, u0=u0: [setup.loop.dynamics(0.0, x, u0) for _ in range(200)],
            5) / 200
        out[est] = dict(fast_us=fast_us, slow_us=slow_us, nstates=int(x.size))
    return out


def part_run(repeats: int) -> dict:
    """The pieces of one output-feedback circle run on the fast path (CPU medians)."""
    import numpy as np

    import nhcontrol
    from nhcontrol import fast
    from nhcontrol.fast import bdf
    from nhcontrol.simulate import build, run_loop

    t = np.arange(0.0, T_FINAL + 0.005, 0.01)
    nhcontrol.simulate("circle", estimator="hgo", method="fast", t_final=T_FINAL)
    setup = build("circle", estimator="hgo")
    fl = fast.fast_loop(setup)
    states, *_ = fast.integrate(fl, t, **TOL)
    m = fl.module.module
    one_chunk = lambda: bdf.solve(m.rhs, m.box, fl.prm, fl.x0.copy(), t, 1e-6, 1e-8, 0.01,  # noqa: E731
                                  1e3, 10**9, chunk_nfev=2**62)
    small_chunks = lambda: bdf.solve(m.rhs, m.box, fl.prm, fl.x0.copy(), t, 1e-6, 1e-8,  # noqa: E731
                                     0.01, 1e3, 10**9, chunk_nfev=500)
    pieces = {
        "simulate": lambda: nhcontrol.simulate("circle", estimator="hgo", method="fast",
                                               t_final=T_FINAL),
        "build": lambda: build("circle", estimator="hgo"),
        "run_loop": lambda: run_loop(setup, t, method="fast", **TOL),
        "fast_loop": lambda: fast.fast_loop(setup),
        "integrate": lambda: fast.integrate(fl, t, **TOL),
        "integrate_one_chunk": one_chunk,
        "integrate_chunks_of_500": small_chunks,
        "signals": lambda: fast.signals(fl, t, states),
        "run_metrics": lambda: fast.run_metrics(fl, t, **TOL),
    }
    out = {k: _cpu_median(fn, repeats) for k, fn in pieces.items()}
    wall = []
    for _ in range(repeats):
        start = time.perf_counter()
        pieces["simulate"]()
        wall.append(time.perf_counter() - start)
    out["simulate_wall"] = _median(wall)
    slow = []
    for _ in range(max(2, repeats // 10)):
        start = time.perf_counter()
        run_loop(setup, t, method="LSODA", **TOL)
        slow.append(time.perf_counter() - start)
    out["lsoda_wall"] = _median(slow)
    out["counts"] = [int(c) for c in fast.integrate(fl, t, **TOL)[3]]
    return out


def part_sampled(repeats: int, t_final: float) -> dict:
    """The noisy output-feedback circle (1 mm, sampled at 1 ms), compiled and on python-control."""
    import numpy as np

    import nhcontrol
    from nhcontrol.simulate import _run_sampled, build

    kw = dict(estimator="hgo", noise=1e-3, t_final=t_final)
    nhcontrol.simulate("circle", **kw)  # compile or load once
    setup = build("circle", **kw)
    t = np.arange(0.0, t_final + 0.005, 0.01)
    wall = []
    for _ in range(repeats):
        start = time.perf_counter()
        resp = nhcontrol.simulate("circle", **kw)
        wall.append(time.perf_counter() - start)
    slow = []
    for _ in range(2):
        start = time.perf_counter()
        _run_sampled(setup, t, 1e3)
        slow.append(time.perf_counter() - start)
    return dict(t_final=t_final, samples=int(round(t_final / 1e-3)), method=resp.params["method"],
                fast_wall=_median(wall), fast_cpu=_cpu_median(lambda: nhcontrol.simulate(
                    "circle", **kw), repeats), slow_wall=_median(slow))


def part_draws(n: int, estimator: str, reference: str) -> dict:
    """Marginal wall time per Monte Carlo draw: run_metrics on 1 and 2 threads."""
    from concurrent.futures import ThreadPoolExecutor

    import numpy as np

    from nhcontrol import fast
    from nhcontrol.simulate import build
    from nhcontrol.systems.wmr import PARAMETER_NAMES, WMRParameters

    t_final = 10.0 if reference == "posture" else T_FINAL
    t = np.arange(0.0, t_final + 0.005, 0.01)
    base = fast.fast_loop(build(reference, estimator=estimator))
    rng = np.random.default_rng(0)
    draws = []
    for _ in range(n):
        true = WMRParameters().sample(rng, 0.2)
        draws.append({**{f"plant_{k}": getattr(true, k) for k in PARAMETER_NAMES},
                      "dist_phase": rng.uniform(0, 2 * np.pi)})

    def draw(params):
        return fast.run_metrics(base.with_params(params), t, **TOL)[2]

    draw(draws[0])  # warm
    out = {}
    for workers in (1, 2):
        start = time.perf_counter()
        with ThreadPoolExecutor(workers) as pool:
            status = list(pool.map(draw, draws))
        out[workers] = dict(wall_per_draw=(time.perf_counter() - start) / n,
                            failed=sum(1 for s in status if s))
    return out


def part_cold() -> dict:
    """The first compiled run in a fresh process with an empty cache, then a warm one."""
    import tempfile

    # nhcontrol's face is lazy: the import is the modules a simulation loads
    code = ("import time; s = time.perf_counter(); import nhcontrol as n; "
            "import nhcontrol.simulate; i = time.perf_counter(); "
            "n.simulate('circle', estimator='hgo', method='fast'); "
            "print(i - s, time.perf_counter() - i)")
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for kind in ("cold", "warm"):
            run = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                                 text=True, check=True, cwd=HERE.parent)
            imp, first = map(float, run.stdout.split())
            out[kind] = dict(import_s=imp, first_run_s=first,
                             announced=run.stderr.count("compiling"))
    return out


def part_montecarlo(n: int, workers: int | None) -> dict:
    """One Monte Carlo study of the output-feedback circle, 30 s per draw."""
    from nhcontrol.montecarlo import montecarlo

    before = _peak_mib()
    start, cpu = time.perf_counter(), time.process_time()
    res = montecarlo(n, 0.2, "circle", "hgo", seed=0, workers=workers, progress=False)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    return dict(n=n, workers=res.summary["settings"]["executor"], wall=wall, cpu=cpu,
                draws_per_s=n / wall, diverged=res.summary["n_diverged"],
                peak_mib=_peak_mib(), peak_before_mib=before)


def _child(args: list[str]) -> dict:
    """Run one part in a fresh interpreter and return its JSON result."""
    out = subprocess.run([sys.executable, __file__, "--part", *args], check=True,
                         capture_output=True, text=True, cwd=HERE.parent)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _median(values):
    s = sorted(values)
    k = len(s) // 2
    return s[k] if len(s) % 2 else 0.5 * (s[k - 1] + s[k])


def report(rhs: dict, run: dict, draws: dict, mcs: list[dict], cold: dict | None,
           quick: bool, sampled: dict | None = None) -> str:
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    ms = {k: 1e3 * v for k, v in run.items() if isinstance(v, float)}
    lines = [
        "# Benchmarks: fast path vs python-control",
        "",
        f"Output-feedback circle (plant + HGO + BSMC + disturbance, ±20 %), {T_FINAL:g} s, "
        f"rtol {TOL['rtol']:g}, atol {TOL['atol']:g}, max_step {TOL['max_step']:g}. "
        f"Machine: {os.cpu_count()} cores ({platform.processor() or platform.machine()}), "
        f"shared; load average {load:.1f} at the end. Times are medians of CPU time "
        f"of the calling thread (`time.thread_time`: a shared machine's waits and other "
        f"threads do not count) unless marked wall. "
        f"Produced by `python benchmarks/bench.py{' --quick' if quick else ''}`.",
        "",
        "| measurement | value |",
        "|---|---|",
    ]
    for est, r in rhs.items():
        lines.append(f"| `loop_rhs`, {est} loop ({r['nstates']} states), compiled; python-control "
                     f"`loop.dynamics` | {r['fast_us']:.2f} µs; {r['slow_us']:.0f} µs "
                     f"({r['slow_us'] / r['fast_us']:.0f}x) |")
    lines += [
        f"| `simulate(\"circle\", estimator=\"hgo\", method=\"fast\")`, end to end | "
        f"{ms['simulate']:.1f} ms CPU, {ms['simulate_wall']:.1f} ms wall |",
        f"| of which `build` (python-control interconnect) | {ms['build']:.1f} ms |",
        f"| `run_loop(setup, method=\"fast\")` (a built loop) | {ms['run_loop']:.1f} ms |",
        f"| `fast_loop(setup)` (compiled module cached per built loop) | "
        f"{ms['fast_loop']:.2f} ms |",
        f"| `integrate` ({', '.join(map(str, run['counts']))}: RHS, Jacobians, inversions, "
        f"steps) | {ms['integrate']:.1f} ms |",
        f"| the same in one chunk; in chunks of 500 RHS (Ctrl-C granularity cost) | "
        f"{ms['integrate_one_chunk']:.1f} ms; {ms['integrate_chunks_of_500']:.1f} ms |",
        f"| `signals` at {int(T_FINAL / 0.01) + 1} samples | {ms['signals']:.1f} ms |",
        f"| `run_metrics` (integrate + signals + metrics, no response) | "
        f"{ms['run_metrics']:.1f} ms |",
        f"| python-control LSODA, same blocks, same process (wall) | {ms['lsoda_wall']:.0f} ms |",
        f"| **python-control LSODA / `simulate` fast (wall medians)** | "
        f"**{run['lsoda_wall'] / run['simulate_wall']:.0f}x** |",
    ]
    if sampled:
        sp = sampled
        lines += [
            f"| noisy circle (σ = 1 mm, HGO, sampled at 1 ms), {sp['t_final']:g} s = "
            f"{sp['samples']} samples: `simulate` compiled ({sp['method']}) | "
            f"{1e3 * sp['fast_cpu']:.1f} ms CPU, {1e3 * sp['fast_wall']:.1f} ms wall |",
            f"| the same loop stepped by python-control (wall) | {sp['slow_wall']:.2f} s "
            f"(**{sp['slow_wall'] / sp['fast_wall']:.0f}x**) |"]
    for name, d in draws.items():
        lines.append(f"| draw loop, {name}: wall per draw, 1 thread; 2 threads | "
                     f"{1e3 * d['1']['wall_per_draw']:.1f} ms; "
                     f"{1e3 * d['2']['wall_per_draw']:.1f} ms |")
    for mc in mcs:
        lines.append(f"| `montecarlo`, {mc['n']} draws x {T_FINAL:g} s, {mc['workers']} | "
                     f"{mc['wall']:.1f} s wall, {1e3 * mc['wall'] / mc['n']:.1f} ms wall per draw, "
                     f"{1e3 * mc['cpu'] / mc['n']:.0f} ms CPU per draw, "
                     f"{mc['cpu'] / mc['wall']:.2f} cores busy, {mc['diverged']} diverged |")
    if cold:
        for kind, c in cold.items():
            lines.append(f"| first `simulate` in a fresh process, {kind} cache | "
                         f"{c['first_run_s']:.1f} s (import {c['import_s']:.1f} s; "
                         f"'compiling' printed {c['announced']}x) |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="a smoke run")
    p.add_argument("--cold", action="store_true", help="also the first run in a fresh cache")
    p.add_argument("--part", nargs="+", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.part:
        kind, *rest = args.part
        result = {"rhs": lambda: part_rhs(int(rest[0])), "run": lambda: part_run(int(rest[0])),
                  "sampled": lambda: part_sampled(int(rest[0]), float(rest[1])),
                  "draws": lambda: part_draws(int(rest[0]), rest[1], rest[2]),
                  "cold": part_cold,
                  "montecarlo": lambda: part_montecarlo(
                      int(rest[0]), int(rest[1]) if rest[1] != "auto" else None)}[kind]()
        print(json.dumps(result))
        return 0

    quick = args.quick
    rhs = _child(["rhs", "20000" if quick else "100000"])
    run = _child(["run", "5" if quick else "21"])
    n = 20 if quick else 100
    draws = {f"{ref} {est}": _child(["draws", str(n), est, ref])
             for ref, est in (("circle", "hgo"), ("circle", "ehgo"), ("posture", "hgo"))}
    sampled = _child(["sampled", "3" if quick else "11", "5" if quick else "30"])
    mcs = [_child(["montecarlo", str(100 if quick else 1000), "auto"])]
    cold = _child(["cold"]) if args.cold else None
    text = report(rhs, run, draws, mcs, cold, quick, sampled)
    print(text)
    (HERE / "results.md").write_text(text)
    print(f"wrote {HERE / 'results.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
