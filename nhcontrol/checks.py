"""Checks of user settings: each bad value is one ``ValueError`` naming the setting.

:func:`nhcontrol.resolve`, :func:`nhcontrol.simulate`, :func:`nhcontrol.montecarlo`
and the command line check their settings here, before anything runs or is
allocated, so that the same value gets the same answer everywhere. Beside
the types and ranges, two budgets end a run that could not finish in
reasonable time or memory before it starts: :data:`MAX_STEPS` integrator
steps (a ``max_step`` too small for the horizon) and
:data:`MEMORY_BUDGET_GIB` of samples.
"""

from __future__ import annotations

import math
import numbers
import os
from collections.abc import Mapping

import numpy as np

from .exceptions import ParameterError

__all__ = ["number", "whole", "pose", "solver_options", "method", "output_times", "seed",
           "overrides", "memory_budget", "check_memory", "MAX_STEPS", "MIN_SAMPLE_BYTES",
           "MAX_HEADING",
           "MEMORY_BUDGET_GIB", "RTOL_MIN", "SOLVE_IVP_METHODS"]

#: Largest number of steps that ``max_step`` may force on a run: beyond it a run
#: takes minutes (the compiled path needs about 3 µs a step).
MAX_STEPS = 10_000_000
#: Largest |θ| of a pose [rad]: beyond it a heading's rounding error exceeds 1e-10 rad.
MAX_HEADING = 1e6
#: Smallest relative tolerance (SciPy's solve_ivp raises smaller ones to 100 ε).
RTOL_MIN = 100 * np.finfo(float).eps
#: Largest memory a run's (or a study's) samples may take [GiB]; environment
#: ``NHCONTROL_MEMORY_BUDGET`` overrides it.
MEMORY_BUDGET_GIB = 2.0
#: python-control's solvers (``scipy.integrate.solve_ivp``'s methods).
SOLVE_IVP_METHODS = ("RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA")


def number(name, value, ok=None, what="a finite number", finite=True) -> float:
    """``value`` as a float: a real number (not a bool or a string), finite unless
    ``finite=False``, and ``ok(value)`` when given; else a ValueError: ``name must be what``."""
    bad = ValueError(f"{name} must be {what}, got {value!r}")
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise bad
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        raise bad from None
    if math.isnan(v) or (finite and math.isinf(v)) or (ok is not None and not ok(v)):
        raise bad
    return v


def whole(name, value, lo=0, hi=2**63 - 1, what=None) -> int:
    """``value`` as an int in [lo, hi] (a whole float such as 3.0 too)."""
    what = what or (f"a whole number >= {lo}" if hi == 2**63 - 1 else
                    f"a whole number in [{lo}, {hi}]")
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be {what}, got {value!r}")
    if isinstance(value, numbers.Integral):
        v = int(value)
    else:
        f = number(name, value, lambda x: x == int(x), what)
        v = int(f)
    if not lo <= v <= hi:
        raise ValueError(f"{name} must be {what}, got {value!r}")
    return v


def seed(value, name="seed") -> int:
    """A seed of NumPy's generators: a whole number >= 0."""
    return whole(name, value, 0, 2**63 - 1)


def pose(value, name, bound=None) -> tuple[float, float, float]:
    """``(x, y, theta)``: three finite numbers, |θ| <= :data:`MAX_HEADING`, the
    position inside the box |x|, |y| < ``bound`` when given."""
    form = "three numbers (x [m], y [m], theta [rad])"
    if isinstance(value, (str, bytes, Mapping)):
        raise ValueError(f"{name} must be {form}, got {value!r}")
    try:
        p = tuple(float(v) for v in value)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{name} must be {form}, got {value!r}") from None
    if len(p) != 3 or not all(math.isfinite(v) for v in p):
        raise ValueError(f"{name} must be three finite numbers (x [m], y [m], theta [rad]), "
                         f"got {value!r}")
    if abs(p[2]) > MAX_HEADING:
        raise ValueError(f"{name}: the heading {p[2]:g} rad is beyond ±{MAX_HEADING:g} rad, "
                         "where its rounding error exceeds 1e-10 rad; wrap it")
    if bound is not None and max(abs(p[0]), abs(p[1])) >= bound:
        raise ValueError(f"{name}: the position ({p[0]:g}, {p[1]:g}) m is outside the box "
                         f"|x|, |y| < bound = {bound:g} m where a run stops")
    return p


def solver_options(rtol, atol, max_step, bound, t_final=None) -> tuple[float, float, float, float]:
    """The integrator's ``rtol, atol, max_step, bound``, checked.

    ``rtol`` in [:data:`RTOL_MIN`, 1), ``atol`` and ``bound`` finite and > 0,
    ``max_step`` > 0 (``inf``: no limit) and, with ``t_final``, at most
    :data:`MAX_STEPS` steps of it.
    """
    rtol = number("rtol", rtol, lambda v: RTOL_MIN <= v < 1,
                  f"a relative tolerance in [{RTOL_MIN:.3g}, 1)")
    atol = number("atol", atol, lambda v: v > 0, "a finite absolute tolerance > 0")
    max_step = number("max_step", max_step, lambda v: v > 0, "a step > 0 [s] (inf: no limit)",
                      finite=False)
    bound = number("bound", bound, lambda v: v > 0, "a finite size > 0 [m]")
    if t_final is not None and t_final / max_step > MAX_STEPS:
        raise ValueError(f"max_step = {max_step:g} s forces {t_final / max_step:.3g} steps on "
                         f"t_final = {t_final:g} s, beyond the budget of {MAX_STEPS:.0e} steps; "
                         "raise max_step or shorten t_final")
    return rtol, atol, max_step, bound


def method(value) -> str:
    """``"auto"``, ``"fast"`` or a ``solve_ivp`` method (python-control's path)."""
    choices = ("auto", "fast", *SOLVE_IVP_METHODS)
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"method must be one of {', '.join(choices)}, got {value!r}")
    return value


#: Fewer signals than any closed loop records per sample, held fewer times than a run
#: holds them: a bound below what any run needs, checked before a time vector exists.
MIN_SAMPLE_BYTES = 16 * 8 * 4


def output_times(t_final: float, dt, name="dt") -> np.ndarray:
    """The output samples 0, dt, ..., t_final; ``t_final`` a whole number of ``dt``, and
    their signals (at least :data:`MIN_SAMPLE_BYTES` a sample) within the memory budget."""
    dt = number(name, dt, lambda v: v > 0, "a finite sample time > 0 [s]")
    n = t_final / dt
    if n < 1:
        raise ValueError(f"t_final = {t_final:g} s is shorter than one output sample "
                         f"{name} = {dt:g} s")
    if abs(n - round(n)) > 1e-9 * max(1.0, n):
        raise ValueError(f"t_final = {t_final:g} s is not a whole number of output samples "
                         f"{name} = {dt:g} s ({n:.6g} samples): the run would end early")
    check_memory((n + 1) * MIN_SAMPLE_BYTES, f"t_final = {t_final:g} s at an output step "
                 f"{name} = {dt:g} s is {n + 1:.3g} samples", f"shorten t_final or raise {name}")
    return np.arange(round(n) + 1) * dt


def overrides(params, name="params") -> dict:
    """A ``params=`` dict: string keys, real values (the blocks check their ranges, and
    name themselves in the error)."""
    if params is None:
        return {}
    if not isinstance(params, Mapping):
        raise ParameterError(f"{name} must be a dict of block parameters "
                             f"({{'bsmc_k1': 2.0, ...}}), got {type(params).__name__}")
    out = {}
    for key, value in params.items():
        if not isinstance(key, str):
            raise ParameterError(f"{name}: a parameter name is a string "
                                 f"('bsmc_k1', 'plant_m', ...), got {key!r}")
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
            raise ParameterError(f"{name}[{key!r}] must be a number, got {value!r}")
        out[key] = float(value)
    return out


def memory_budget() -> float:
    """The memory budget [bytes]: :data:`MEMORY_BUDGET_GIB` or ``NHCONTROL_MEMORY_BUDGET``."""
    text = os.environ.get("NHCONTROL_MEMORY_BUDGET")
    if text is None:
        return MEMORY_BUDGET_GIB * 2**30
    try:
        gib = float(text)
    except ValueError:
        gib = math.nan
    return number("NHCONTROL_MEMORY_BUDGET", gib, lambda v: v > 0,
                  f"a number of GiB > 0 (it is {text!r})") * 2**30


def check_memory(need: float, what: str, remedy: str) -> float:
    """``need`` [bytes] if within :func:`memory_budget`, else a ValueError saying ``what``."""
    budget = memory_budget()
    if need > budget:
        raise ValueError(f"{what}: about {need / 2**30:.3g} GiB, beyond the memory budget of "
                         f"{budget / 2**30:g} GiB (NHCONTROL_MEMORY_BUDGET); {remedy}")
    return need
