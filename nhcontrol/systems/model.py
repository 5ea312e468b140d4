"""The one model primitive the normal-form blocks call, and how a system supplies its own.

Every block that works on the paper's normal form (the HGO, the extended HGO,
the super-twisting observer, the BSMC, the backstepping controller) reaches the
system only through one kernel, the normal-form coefficients::

    nf_coefficients(eta, th, w, xi21, xi22, p) -> (ᾱ0, ᾱ1, Γ̄0, Γ̄1, β̄00, β̄01, β̄10, β̄11)

with ξ̇i,2 = ᾱi + Γ̄i + β̄i (τ − τd) at z = [η1, θ, ξ1,2, ξ2,1, ξ2,2] and the
parameter vector ``p`` of the system's own parameters. The WMR's closed form is
:func:`nhcontrol.systems.wmr.nf_coefficients`; a derived system's is generated
from its J, S, Q, M, V, B (:class:`~nhcontrol.systems.derived.DerivedModel`).

The blocks' kernels are written once, against the WMR's primitive, and cached
on disk. :func:`rebind` makes the same kernels for another system: a copy of
each kernel whose calls (direct or through the kernels it calls) reach the
primitive, with the system's primitive in its place, compiled in memory. The
code is the same, only the model differs, so a block is never written twice.
"""

from __future__ import annotations

import dataclasses
import types
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numba import njit
from numba.core.dispatcher import Dispatcher

from ..checks import number
from ..exceptions import ParameterError

#: Outputs every plant of the class has beside its state: the true forward and
#: angular speed of the pose, which the metrics and state feedback read.
BODY_SPEEDS = ("v", "omega")

__all__ = ["BODY_SPEEDS", "rebind", "bind_kernels", "parameter_check", "nominal_of",
           "DerivedParameters"]

_REBOUND: dict = {}


def _key(subs: Mapping) -> tuple:
    return tuple(sorted((id(k), id(v)) for k, v in subs.items()))


def rebind(fn, subs: Mapping):
    """``fn`` with every kernel in ``subs`` replaced by its substitute, wherever it is called.

    Parameters
    ----------
    fn : numba dispatcher
        A kernel (``@kernel`` or ``njit``).
    subs : mapping of dispatcher to dispatcher
        Each primitive and its substitute (same signature and meaning).

    Returns
    -------
    numba dispatcher
        ``fn`` itself where nothing it calls reaches a primitive; else a copy
        of it (and of each kernel on the way) compiled in memory, made once
        per ``(fn, subs)``.

    Examples
    --------
    >>> from numba import njit
    >>> @njit
    ... def two():
    ...     return 2.0
    >>> @njit
    ... def three():
    ...     return 3.0
    >>> @njit
    ... def f(x):
    ...     return x * two()
    >>> rebind(f, {two: three})(1.0)
    3.0
    """
    if fn in subs:
        return subs[fn]
    if not isinstance(fn, Dispatcher):
        return fn
    key = (id(fn), _key(subs))
    hit = _REBOUND.get(key)
    if hit is not None:
        return hit[-1]
    py = fn.py_func
    changed = {}
    for name in py.__code__.co_names:
        value = py.__globals__.get(name)
        if isinstance(value, Dispatcher):
            new = rebind(value, subs)
            if new is not value:
                changed[name] = new
    cells = py.__closure__
    if cells:
        new_cells = tuple(types.CellType(rebind(c.cell_contents, subs))
                          if isinstance(c.cell_contents, Dispatcher) else c for c in cells)
        if any(a is not b for a, b in zip(new_cells, cells)):
            cells = new_cells
            changed["<closure>"] = True
    if not changed:
        out = fn
    else:
        copy = types.FunctionType(py.__code__, {**py.__globals__, **changed}, py.__name__,
                                  py.__defaults__, cells)
        copy.__qualname__ = f"{py.__qualname__}.<rebound>.<locals>"  # not importable
        copy.__doc__ = py.__doc__
        out = njit(error_model="numpy")(copy)
    _REBOUND[key] = (fn, tuple(subs.values()), out)  # keeps the ids in the key alive
    return out


def bind_kernels(kernels, model):
    """``kernels`` (a :class:`~nhcontrol.blocks.compiled.BlockKernels`) for ``model``.

    ``model`` None, or one without its own primitives (the WMR's), gives
    ``kernels`` unchanged: the cached kernels of the package.
    """
    subs = getattr(model, "primitives", None)
    subs = subs() if callable(subs) else subs
    if not subs:
        return kernels
    return dataclasses.replace(kernels, **{role: rebind(getattr(kernels, role), subs)
                               for role in ("out", "rhs", "update")
                               if getattr(kernels, role) is not None})


def parameter_check(nominal):
    """``check(p) -> p``: a kernel vector of ``nominal``'s parameters, checked by their own
    class (``with_values``: the WMR's positivity, a derived system's finiteness)."""
    names = tuple(nominal.to_params(""))

    def check(p):
        return nominal.with_values(dict(zip(names, p))).array
    return check


def nominal_of(model):
    """The nominal parameters of ``model`` (its ``parameters()``); the WMR's for None."""
    if model is not None and hasattr(model, "parameters"):
        return model.parameters()
    from .wmr import WMRParameters  # wmr.py's kernels import nothing of this module
    return WMRParameters()


@dataclass(frozen=True)
class DerivedParameters:
    """The parameters of a derived system, with the methods the loop needs of them.

    The counterpart, for any system of the class, of
    :class:`~nhcontrol.systems.wmr.WMRParameters`: ``array``, ``scaled``,
    ``with_values``, ``sample`` and ``to_params`` behave alike.

    Parameters
    ----------
    names : tuple of str
        Parameter names, in the order of the description's ``params``.
    values : tuple of float
        Their values, each finite and >= 0.

    Raises
    ------
    ValueError
        If a value is not finite or negative; the message names it.

    Examples
    --------
    >>> from nhcontrol.systems.model import DerivedParameters
    >>> p = DerivedParameters(("m", "I"), (4.0, 2.5))
    >>> p.array
    array([4. , 2.5])
    >>> p.scaled(2.0).values
    (8.0, 5.0)
    >>> p.with_values({"m": 5.0}).values
    (5.0, 2.5)
    >>> p.to_params("plant_")
    {'plant_m': 4.0, 'plant_I': 2.5}
    """

    names: tuple
    values: tuple

    def __post_init__(self):
        for n, v in zip(self.names, self.values):
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"parameter {n} must be finite and >= 0, got {v!r}")

    @property
    def array(self) -> np.ndarray:
        return np.array(self.values, dtype=float)

    def scaled(self, factor: float) -> DerivedParameters:
        return DerivedParameters(self.names, tuple(float(v) * factor for v in self.values))

    def with_values(self, values) -> DerivedParameters:
        """These parameters with some replaced by name; a ParameterError for an unknown one."""
        unknown = [k for k in values if k not in self.names]
        if unknown:
            raise ParameterError(f"the system has no parameter(s) {unknown}; its parameters: "
                                 f"{', '.join(self.names)}")
        return DerivedParameters(self.names, tuple(number(f"nominal {n}", values.get(n, v))
                                                   for n, v in
                                                   zip(self.names, self.values)))

    def sample(self, rng: np.random.Generator, uncertainty: float) -> DerivedParameters:
        """Each value uniform within ±``uncertainty`` of these."""
        draws = rng.uniform(1 - uncertainty, 1 + uncertainty, len(self.values))
        return DerivedParameters(self.names, tuple(float(v) * d for v, d in
                                                   zip(self.values, draws)))

    def to_params(self, prefix: str) -> dict[str, float]:
        return {f"{prefix}{n}": float(v) for n, v in zip(self.names, self.values)}
