"""Work-precision diagram: the fast path against established integrators, same compiled RHS.

Run from the repository root::

    python benchmarks/work_precision.py          # full: rtol 1e-3 ... 1e-10, half decades, 5 runs
    python benchmarks/work_precision.py --quick    # a smoke run (3 tolerances, 2 repeats)
    python benchmarks/work_precision.py --out DIR  # figure and CSV into DIR

Two loops (the output-feedback circle: HGO, ±20 %, τd, 30 s; the posture:
HGO, ±20 %, τd, 10 s). Every integrator runs the same compiled right-hand
side of the same loop (:func:`nhcontrol.fast.fast_loop`):

- ``fast``: :func:`nhcontrol.fast.integrate` (the compiled BDF port);
  also ``fast, no max_step`` (``max_step=inf``), to compare with numbalsoda
  on equal terms;
- ``LSODA``, ``BDF``, ``Radau``: :func:`scipy.integrate.solve_ivp`, the
  compiled RHS behind a Python call; BDF and Radau with their default
  finite-difference Jacobian (``jac=None``);
- ``CVODE``: scikit-sundae (``pip install .[benchmark]``), dense linear
  solver and its internal difference-quotient Jacobian, RHS behind a Python
  callback;
- ``numbalsoda``: its LSODA called with a numba ``cfunc`` wrapping the
  compiled RHS (no Python in the loop), where the package can be built (it
  needs a Fortran compiler); skipped with a note otherwise.

Every solver gets ``max_step`` = 0.01 s (the toolbox default) except
numbalsoda, whose LSODA has no such option. ``atol = rtol * 1e-2``. The
error is the largest absolute final-state difference (over the 10 states)
from a reference: the fast path at rtol 1e-12, atol 1e-14, checked against
CVODE and numbalsoda at the same tolerances (Radau takes over ten minutes
there for the circle; the test checks it on a short horizon). A solver
whose run at one tolerance takes longer than ``--cap`` seconds (default 4)
is not run at the tighter ones. The time is the median wall time of
``--repeats`` runs, timed round-robin over the solvers and tolerances so a
shared machine's load hits all of them alike. Results: a PNG figure, a CSV
and a markdown table (per integrator, the time to reach an error of 1e-6
and its ratio to the fast path).
"""

from __future__ import annotations

import argparse
import csv
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
MAX_STEP = 0.01
ATOL_PER_RTOL = 1e-2
REFERENCE_RTOL, REFERENCE_ATOL = 1e-12, 1e-14
TARGET_ERROR = 1e-6
SCENARIOS = {"circle": dict(reference="circle", estimator="hgo"),
             "posture": dict(reference="posture", estimator="hgo")}
TITLES = {"circle": "output-feedback circle (HGO, ±20 %, τd, 30 s)",
          "posture": "posture (HGO, ±20 %, τd, 10 s)"}


@dataclass
class Problem:
    """One loop in compiled form, with its right-hand side in the forms the solvers take."""

    name: str
    fl: object                    # nhcontrol.fast.FastLoop
    t_final: float
    rhs: Callable                 # f(t, x) -> dx, the compiled RHS behind one Python call
    kernel: Callable              # the compiled rhs(t, x, prm, dx) itself (numbalsoda's cfunc)
    prm: np.ndarray

    @property
    def x0(self) -> np.ndarray:
        return np.array(self.fl.x0, dtype=float)


def problem(name: str, t_final: float | None = None) -> Problem:
    """The scenario's loop, compiled (or loaded from the kernel cache)."""
    from nhcontrol.fast import fast_loop
    from nhcontrol.simulate import build

    setup = build(**SCENARIOS[name], t_final=t_final)
    fl = fast_loop(setup)
    kernel, prm = fl.module.module.rhs, fl.prm
    # FastLoop.rhs makes a fresh parameter vector per call (about 20 µs here);
    # binding it once gives SciPy and CVODE the bare compiled call (SciPy's
    # finite-difference Jacobian passes strided columns: hence the copy)
    def rhs(t, x):
        dx = np.empty(x.shape[0])
        kernel(t, np.ascontiguousarray(x), prm, dx)
        return dx
    return Problem(name, fl, float(setup.spec.t_final), rhs, kernel, prm)


# --------------------------------------------------------------------------- solvers
# each takes (problem, rtol, atol) and returns the final state (NaN if it failed)

def _fast(max_step: float):
    def solve(p: Problem, rtol: float, atol: float) -> np.ndarray:
        from nhcontrol.fast import integrate

        # no work budget: the default one (a guard against collapsing steps)
        # stops the circle's run below rtol 1e-10
        states, status, _, _ = integrate(p.fl, [0.0, p.t_final], rtol, atol, max_step,
                                         max_nfev=10**9)
        return states[-1] if status == 0 else np.full(p.x0.size, np.nan)
    return solve


solve_fast = _fast(MAX_STEP)


def _scipy(method: str):
    def solve(p: Problem, rtol: float, atol: float) -> np.ndarray:
        from scipy.integrate import solve_ivp

        sol = solve_ivp(p.rhs, (0.0, p.t_final), p.x0, method=method, rtol=rtol, atol=atol,
                        max_step=MAX_STEP)
        return sol.y[:, -1] if sol.success else np.full(p.x0.size, np.nan)
    solve.__name__ = f"solve_{method.lower()}"
    return solve


def solve_cvode(p: Problem, rtol: float, atol: float) -> np.ndarray:
    from sksundae.cvode import CVODE

    rhs = p.rhs

    def rhsfn(t, y, yp):
        yp[:] = rhs(t, y.copy())  # y is read-only; the compiled signature wants writable

    solver = CVODE(rhsfn, method="BDF", rtol=rtol, atol=atol, max_step=MAX_STEP,
                   max_num_steps=10**7)
    sol = solver.solve(np.array([0.0, p.t_final]), p.x0)
    return sol.y[-1] if sol.success else np.full(p.x0.size, np.nan)


_CFUNCS: dict = {}


def _numbalsoda_rhs(p: Problem):
    """A numba cfunc calling the compiled rhs (cached per loop)."""
    from numba import carray, cfunc
    from numbalsoda import lsoda_sig

    key = (id(p.kernel), p.x0.size, p.prm.size)
    if key not in _CFUNCS:
        kernel, n, n_prm = p.kernel, p.x0.size, p.prm.size

        @cfunc(lsoda_sig)
        def f(t, u, du, data):
            kernel(t, carray(u, (n,)), carray(data, (n_prm,)), carray(du, (n,)))
        _CFUNCS[key] = f
    return _CFUNCS[key]


def solve_numbalsoda(p: Problem, rtol: float, atol: float) -> np.ndarray:
    from numbalsoda import lsoda

    f = _numbalsoda_rhs(p)
    usol, success = lsoda(f.address, p.x0, np.array([0.0, p.t_final]), data=p.prm,
                          rtol=rtol, atol=atol, mxstep=10**7)
    return usol[-1] if success else np.full(p.x0.size, np.nan)


def available_solvers() -> tuple[dict, list[str]]:
    """The solvers that can run here, and a note per one that cannot."""
    solvers = {"fast": solve_fast, "fast, no max_step": _fast(np.inf), "LSODA": _scipy("LSODA"),
               "BDF": _scipy("BDF"), "Radau": _scipy("Radau")}
    notes = []
    for name, module, solve, hint in (
            ("CVODE", "sksundae", solve_cvode, "pip install .[benchmark]"),
            ("numbalsoda", "numbalsoda", solve_numbalsoda,
             "pip install numbalsoda; it builds from source and needs a Fortran compiler")):
        try:
            __import__(module)
            solvers[name] = solve
        except ImportError:
            notes.append(f"{name} skipped: {module} is not installed ({hint})")
    return solvers, notes


# --------------------------------------------------------------------------- measurement

class _TooSlow(Exception):
    pass


def _with_deadline(p: Problem, seconds: float) -> Problem:
    """``p`` whose Python-called RHS raises :class:`_TooSlow` after ``seconds`` of wall time."""
    rhs, stop = p.rhs, time.perf_counter() + seconds

    def guarded(t, x):
        if time.perf_counter() > stop:
            raise _TooSlow
        return rhs(t, x)
    return replace(p, rhs=guarded)


def reference(p: Problem, solvers: dict, check_with=("CVODE", "numbalsoda"),
              rtol=REFERENCE_RTOL, atol=REFERENCE_ATOL) -> tuple[np.ndarray, dict]:
    """The fast path's final state at tight tolerances, and other tight solvers' distance.

    Returns
    -------
    x_ref : array
    agreement : dict
        Per solver of ``check_with`` that is available: the largest absolute
        final-state difference from ``x_ref`` at the same tight tolerances;
        it must lie well below the smallest error plotted.
    """
    x_ref = solvers["fast"](p, rtol, atol)
    agreement = {name: float(np.max(np.abs(solvers[name](p, rtol, atol) - x_ref)))
                 for name in check_with if name in solvers}
    return x_ref, agreement


def _timed(solve, p, rtol, atol):
    start = time.perf_counter()
    x = solve(p, rtol, atol)
    return time.perf_counter() - start, x


def _errors(p: Problem, solvers: dict, tolerances, x_ref, cap: float) -> dict:
    """Per (solver, rtol), loosest first: the error, or None once a run takes over ``cap`` s.

    The loosest tolerance runs to the end whatever it takes: every solver gets a point.
    """
    errors = {}
    for name, solve in solvers.items():
        too_slow = False
        for k, rtol in enumerate(sorted(tolerances, reverse=True)):
            if too_slow:
                errors[name, rtol] = None
                continue
            try:
                elapsed, x = _timed(solve, _with_deadline(p, np.inf if k == 0 else cap), rtol,
                                    rtol * ATOL_PER_RTOL)
            except _TooSlow:
                elapsed, x = np.inf, None
            too_slow = elapsed > cap
            errors[name, rtol] = None if x is None else float(np.max(np.abs(x - x_ref)))
    return errors


def work_precision(p: Problem, solvers: dict, tolerances, repeats: int = 5,
                   x_ref: np.ndarray | None = None, cap: float = 4.0) -> list[dict]:
    """Error and median wall time of every solver at every tolerance.

    A first untimed run per solver and tolerance (it compiles cfuncs, fills
    caches, and gives the error); then ``repeats`` timed rounds, each over
    all the solvers and tolerances in turn. A solver whose first run at one
    tolerance takes over ``cap`` seconds is not run at the tighter ones (it
    always runs at the loosest).

    Returns
    -------
    list of dict
        Per (solver, rtol): ``scenario, solver, rtol, atol, error`` (largest
        absolute final-state difference from ``x_ref``; NaN if the solver
        failed or was skipped), ``time_median``, ``time_min`` [s] (NaN if
        skipped), ``repeats``.
    """
    if x_ref is None:
        x_ref, _ = reference(p, solvers)
    errors = _errors(p, solvers, [float(r) for r in tolerances], x_ref, cap)
    cases = [case for case, err in errors.items() if err is not None]
    times = {case: [] for case in cases}
    for _ in range(repeats):
        for name, rtol in cases:
            times[name, rtol].append(_timed(solvers[name], p, rtol, rtol * ATOL_PER_RTOL)[0])
    nan = float("nan")
    return [dict(scenario=p.name, solver=name, rtol=rtol, atol=rtol * ATOL_PER_RTOL,
                 error=nan if err is None else err,
                 time_median=statistics.median(times[name, rtol]) if err is not None else nan,
                 time_min=min(times[name, rtol]) if err is not None else nan, repeats=repeats)
            for (name, rtol), err in errors.items()]


def time_at_error(rows: list[dict], target: float = TARGET_ERROR) -> tuple[float, float] | None:
    """(time, rtol) where one solver's error first reaches ``target``, tightening rtol.

    Log-log interpolation between the last tolerance above the target and the
    first at or below it; None if no tolerance reaches it.
    """
    rows = sorted(rows, key=lambda r: -r["rtol"])
    prev = None
    for r in rows:
        if np.isfinite(r["error"]) and r["error"] <= target:
            if prev is None or not np.isfinite(prev["error"]):
                return r["time_median"], r["rtol"]
            w = np.log(prev["error"] / target) / np.log(prev["error"] / r["error"])
            log_t = (1 - w) * np.log(prev["time_median"]) + w * np.log(r["time_median"])
            log_tol = (1 - w) * np.log(prev["rtol"]) + w * np.log(r["rtol"])
            return float(np.exp(log_t)), float(np.exp(log_tol))
        prev = r
    return None


# --------------------------------------------------------------------------- output

def machine() -> str:
    """One line: cores, CPU model, Python and the load (``uptime``)."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    nproc = subprocess.run(["nproc"], capture_output=True, text=True).stdout.strip()
    uptime = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    return f"nproc {nproc or os.cpu_count()} ({model}), Python {platform.python_version()}; " \
           f"uptime: {uptime}"


def table(rows: list[dict], solvers) -> str:
    """Markdown: per integrator and scenario, the time to an error of 1e-6, and / fast."""
    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    head = "| integrator | " + " | ".join(f"{s}: time at error 1e-6 (rtol) | {s}: / fast"
                                          for s in scenarios) + " |"
    lines = [head, "|---|" + "---|---|" * len(scenarios)]
    for name in solvers:
        cells = []
        for s in scenarios:
            mine = time_at_error([r for r in rows if r["scenario"] == s and r["solver"] == name])
            fast = time_at_error([r for r in rows if r["scenario"] == s and r["solver"] == "fast"])
            if mine is None:
                cells += ["not reached in the rtol range run", "–"]
                continue
            ratio = f"{mine[0] / fast[0]:.2f}" if fast else "–"
            cells += [f"{1e3 * mine[0]:.1f} ms ({mine[1]:.1e})", ratio]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def figure(rows: list[dict], solvers, caption: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    fig, axes = plt.subplots(1, len(scenarios), figsize=(6.2 * len(scenarios), 5.2),
                             squeeze=False)
    markers = dict(zip(solvers, "o o s ^ v D P X".split()))
    for ax, s in zip(axes[0], scenarios):
        for name in solvers:
            mine = sorted((r for r in rows if r["scenario"] == s and r["solver"] == name
                           and np.isfinite(r["error"]) and r["error"] > 0),
                          key=lambda r: -r["rtol"])
            ax.loglog([r["error"] for r in mine], [r["time_median"] for r in mine],
                      marker=markers[name], lw=2.2 if name.startswith("fast") else 1.2,
                      ls=":" if name == "fast, no max_step" else "-", label=name)
        ax.axvline(TARGET_ERROR, color="0.6", ls="--", lw=0.8)
        ax.set_title(TITLES[s], fontsize=10)
        ax.set_xlabel("final-state error, max |x(T) − x_ref(T)|")
        ax.set_ylabel("wall time [s], median")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.text(0.01, 0.01, caption, fontsize=7, va="bottom", wrap=True)
    fig.tight_layout(rect=(0, 0.09, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_csv(rows: list[dict], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, help="directory for the figure and the CSV "
                    "(default: docs/img/work_precision.png, benchmarks/work_precision.csv)")
    ap.add_argument("--quick", action="store_true", help="a smoke run: 3 tolerances, 2 repeats")
    ap.add_argument("--repeats", type=int, help="timed repeats per point (default 5, quick 2)")
    ap.add_argument("--cap", type=float, default=4.0,
                    help="seconds: a solver slower than this at one tolerance skips the "
                    "tighter ones (default 4)")
    args = ap.parse_args(argv)
    tolerances = [1e-4, 1e-6, 1e-8] if args.quick else [10.0 ** (-k / 2) for k in range(6, 21)]
    repeats = args.repeats or (2 if args.quick else 5)
    if repeats < 1:
        print(f"work_precision.py: --repeats must be >= 1, got {repeats}", file=sys.stderr)
        return 2
    png = (args.out / "work_precision.png") if args.out else ROOT / "docs/img/work_precision.png"
    out_csv = (args.out / "work_precision.csv") if args.out else \
        ROOT / "benchmarks/work_precision.csv"

    load_before = machine()
    print(f"machine at start: {load_before}")
    solvers, notes = available_solvers()
    for note in notes:
        print(f"note: {note}")
    rows, checks = [], []
    for name in SCENARIOS:
        p = problem(name)
        x_ref, agreement = reference(p, solvers)
        rows += work_precision(p, solvers, tolerances, repeats, x_ref, args.cap)
        smallest = min(r["error"] for r in rows if r["scenario"] == name and r["error"] > 0)
        checks.append(f"{name}: reference the fast path at rtol {REFERENCE_RTOL:g}, atol "
                      f"{REFERENCE_ATOL:g}; at the same tolerances " +
                      ", ".join(f"{k} differs by {v:.1e}" for k, v in agreement.items()) +
                      f"; smallest error plotted {smallest:.1e}.")
        print(checks[-1])
    load_after = machine()
    print(f"machine at end:   {load_after}")

    caption = (f"Same compiled RHS for all; atol = rtol·{ATOL_PER_RTOL:g}, rtol "
               f"{max(tolerances):g} … {min(tolerances):g}; max_step {MAX_STEP:g} s for all but "
               f"numbalsoda (no such option) and 'fast, no max_step'; median of {repeats}; "
               f"solvers slower than {args.cap:g} s at one rtol skip the tighter ones. "
               + " ".join(checks) + " "
               + " ".join(n + "." for n in notes) + f" Load: {load_after.split('load')[-1]}")
    write_csv(rows, out_csv)
    figure(rows, solvers, caption, png)
    print()
    print(table(rows, solvers))
    print()
    print(f"wrote {png} and {out_csv}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
