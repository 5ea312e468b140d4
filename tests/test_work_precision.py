"""The work-precision benchmark's mathematics, on the first 0.1 s of the HGO circle.

The horizon holds the observer's peaking (states up to about 70), the part
of the run where the integrators differ most.
"""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

_PATH = Path(__file__).resolve().parent.parent / "benchmarks" / "work_precision.py"
_spec = importlib.util.spec_from_file_location("work_precision", _PATH)
wp = importlib.util.module_from_spec(_spec)
sys.modules["work_precision"] = wp  # its dataclass looks itself up there
_spec.loader.exec_module(wp)

T_SHORT = 0.1
QUICK = ("fast", "fast, no max_step", "LSODA", "CVODE")  # numbalsoda: a 4 s cfunc compile
SLOW = ("BDF", "Radau", "numbalsoda")


@pytest.fixture(scope="module")
def short_circle():
    return wp.problem("circle", t_final=T_SHORT)


def _solvers(names):
    found, _ = wp.available_solvers()
    return {n: found[n] for n in names if n in found}


def _check_errors_shrink(problem, solvers):
    """Each solver's final-state error drops at least 10x from rtol 1e-3 to 1e-6."""
    x_ref, _ = wp.reference(problem, _solvers(["fast"]), (), rtol=1e-10, atol=1e-12)
    rows = wp.work_precision(problem, solvers, [1e-3, 1e-6], repeats=1, x_ref=x_ref, cap=60)
    for name in solvers:
        loose, tight = sorted((r for r in rows if r["solver"] == name), key=lambda r: -r["rtol"])
        assert 1e-4 < loose["error"] < 1.0, (name, loose["error"])
        assert tight["error"] < 0.1 * loose["error"], (name, loose["error"], tight["error"])
        assert tight["time_median"] > 0


@pytest.mark.slow
def test_tight_solvers_agree(short_circle):
    """The fast path (BDF port) and LSODA (ODEPACK), and CVODE where installed, agree
    at rtol 1e-10 to far below the errors at rtol 1e-6 (about 1e-5 here).

    Slow (16 s): the benchmark's reference, checked with the benchmark's other slow
    checks; the default run keeps the port against python-control's LSODA at tight
    tolerances (tests/test_fast.py)."""
    x_ref, agreement = wp.reference(short_circle, _solvers(["fast", "LSODA", "CVODE"]),
                                    ("LSODA", "CVODE"), rtol=1e-10, atol=1e-12)
    assert np.max(np.abs(x_ref)) > 10  # the peaking is inside the horizon
    assert agreement and all(v < 2e-7 for v in agreement.values()), agreement


def test_errors_shrink_with_tolerance(short_circle):
    _check_errors_shrink(short_circle, _solvers(QUICK))


@pytest.mark.slow
def test_errors_shrink_with_tolerance_slow_solvers(short_circle):
    _check_errors_shrink(short_circle, _solvers(SLOW))


@pytest.mark.slow
def test_radau_agrees_with_the_reference(short_circle):
    _, agreement = wp.reference(short_circle, _solvers(["fast", "Radau"]), ("Radau",),
                                rtol=1e-10, atol=1e-12)
    assert agreement["Radau"] < 2e-7, agreement


def test_time_at_error_interpolates_log_log():
    """Halfway in log error between two points gives the geometric mean of their times."""
    rows = [dict(rtol=1e-4, error=1e-5, time_median=0.01),
            dict(rtol=1e-6, error=1e-7, time_median=0.04),
            dict(rtol=1e-8, error=1e-9, time_median=0.16)]
    t, rtol = wp.time_at_error(rows, 1e-6)
    assert t == pytest.approx(0.02) and rtol == pytest.approx(1e-5)
    assert wp.time_at_error(rows, 1e-12) is None
    assert wp.time_at_error(rows, 1e-3) == (0.01, 1e-4)
