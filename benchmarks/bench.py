"""Benchmarks of the fast path against python-control, and of the Monte Carlo.

Run from the repository root::

    python benchmarks/bench.py            # full: 5 baseline runs, 1000 draws
    python benchmarks/bench.py --quick    # a smoke run (2 baseline runs, 100 draws)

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


def part_simulate(repeats: int) -> dict:
    """Interleaved python-control LSODA and fast-path runs of the output-feedback circle."""
    import numpy as np

    from nhcontrol.simulate import build, run_loop

    setup = build("circle", estimator="hgo")
    t = np.arange(0.0, T_FINAL + 0.005, 0.01)
    start = time.perf_counter()
    fast = run_loop(setup, t, method="fast", **TOL)  # loads (or compiles) the cached code
    first_call = time.perf_counter() - start
    slow_times, fast_times = [], []
    for _ in range(repeats):
        start = time.perf_counter()
        slow = run_loop(setup, t, method="LSODA", **TOL)
        slow_times.append(time.perf_counter() - start)
        for _ in range(4):  # the fast run is short: more samples for its median
            start = time.perf_counter()
            fast = run_loop(setup, t, method="fast", **TOL)
            fast_times.append(time.perf_counter() - start)
    diff = float(np.max(np.abs(slow.states[:, -1] - fast.states[:, -1])))
    return dict(slow=slow_times, fast=fast_times, first_call=first_call, final_diff=diff,
                fast_counts=fast.params["fast_counts"], peak_mib=_peak_mib())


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


def report(sim: dict, mcs: list[dict], quick: bool) -> str:
    slow, fast = _median(sim["slow"]), _median(sim["fast"])
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    lines = [
        "# Benchmarks: fast path vs python-control",
        "",
        f"Output-feedback circle (plant + HGO + BSMC + disturbance), {T_FINAL:g} s, "
        f"rtol {TOL['rtol']:g}, atol {TOL['atol']:g}, max_step {TOL['max_step']:g}. "
        f"Machine: {os.cpu_count()} cores ({platform.processor() or platform.machine()}), "
        f"shared; load average {load:.1f} at the end. Produced by "
        f"`python benchmarks/bench.py{' --quick' if quick else ''}`.",
        "",
        "| measurement | value |",
        "|---|---|",
        f"| python-control `input_output_response`, LSODA (median of {len(sim['slow'])}) "
        f"| {slow:.3f} s |",
        f"| fast path, `simulate(method=\"fast\")` (median of {len(sim['fast'])}) "
        f"| {1e3 * fast:.1f} ms |",
        f"| fast path, first call in a fresh process (cache load) | {sim['first_call']:.2f} s |",
        f"| fast path work: RHS evaluations, Jacobians, LU, steps | "
        f"{', '.join(str(c) for c in sim['fast_counts'])} |",
        f"| max final-state difference, fast vs LSODA | {sim['final_diff']:.1e} |",
        f"| peak memory, single-run process | {sim['peak_mib']:.0f} MiB |",
    ]
    for mc in mcs:
        lines.append(f"| Monte Carlo, {mc['n']} draws x {T_FINAL:g} s, {mc['workers']} | "
                     f"{mc['wall']:.1f} s wall, {mc['draws_per_s']:.1f} draws/s, "
                     f"{1e3 * mc['cpu'] / mc['n']:.0f} ms CPU per draw, "
                     f"{mc['cpu'] / mc['wall']:.2f} cores busy, {mc['diverged']} diverged |")
        lines.append(f"| peak memory, Monte Carlo process ({mc['workers']}) | "
                     f"{mc['peak_mib']:.0f} MiB ({mc['peak_before_mib']:.0f} MiB after imports) |")
    lines.append(f"| **speed-up, python-control LSODA / fast path (medians)** | "
                 f"**{slow / fast:.0f}x** |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="a smoke run")
    p.add_argument("--part", nargs="+", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.part:
        kind, *rest = args.part
        if kind == "simulate":
            result = part_simulate(int(rest[0]))
        else:
            result = part_montecarlo(int(rest[0]), int(rest[1]) if rest[1] != "auto" else None)
        print(json.dumps(result))
        return 0

    repeats, n_draws = (2, 100) if args.quick else (5, 1000)
    sim = _child(["simulate", str(repeats)])
    print(f"python-control LSODA: median {_median(sim['slow']):.3f} s of {sim['slow']}")
    print(f"fast path:            median {1e3 * _median(sim['fast']):.1f} ms")
    mcs = [_child(["montecarlo", str(n_draws), "auto"]),
           _child(["montecarlo", str(max(50, n_draws // 5)), "1"])]
    for mc in mcs:
        print(f"Monte Carlo {mc['n']} draws ({mc['workers']}): {mc['wall']:.1f} s, "
              f"{mc['draws_per_s']:.1f} draws/s, {mc['cpu'] / mc['wall']:.2f} cores busy, "
              f"peak {mc['peak_mib']:.0f} MiB")
    text = report(sim, mcs, args.quick)
    (HERE / "results.md").write_text(text)
    print(f"wrote {HERE / 'results.md'}")
    print(f"speed-up (python-control LSODA / fast, medians): "
          f"{_median(sim['slow']) / _median(sim['fast']):.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
