"""A block's compiled form: the kernels python-control and the fast path both call.

A block of the toolbox is a python-control ``NonlinearIOSystem`` whose
update and output functions are two numba kernels with the signature of
python-control's own functions, the params dict replaced by a vector:

.. code-block:: python

    rhs(t, x, u, p) -> dx      # state derivative (omitted for a static block)
    update(t, x, u, p) -> x+   # or: the next state of a discrete-time block
    out(t, x, u, p) -> y       # outputs

``dx`` and ``y`` are a tuple of floats or a 1-D float array.

``x``, ``u`` and ``p`` are 1-D float arrays in the order of the block's
``state_labels``, ``input_labels`` and :attr:`BlockKernels.params` (names
in the block's params dict). :func:`compiled_block` makes the block from the
kernels, and stores them as ``sys.kernels``; the fast path
(:mod:`nhcontrol.fast`) wires the kernels of a loop's blocks by the same
connections as ``control.interconnect`` and compiles the whole loop into one
function. So the model code is written once and runs on both paths.

To be as fast as the built-in blocks, a kernel should be ``njit`` with
``error_model="numpy"`` (the toolbox's :data:`nhcontrol.kernel.kernel`) and
allocate nothing: return a tuple of floats (``return a, b, c``), and call
helpers that return floats or tuples, not arrays. Every ``np.array``,
``np.empty``, ``np.concatenate`` or arithmetic on arrays is a heap allocation,
and a closed loop evaluates its kernels about ten thousand times a run
(``docs/performance.md``, "Kernels as fast as the built-ins").
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import control as ct
import numpy as np

from ..exceptions import KernelError, ParameterError

__all__ = ["BlockKernels", "compiled_block", "check_kernels", "block_kernels", "kernel_vector",
           "param_vector"]


@dataclass(frozen=True)
class BlockKernels:
    """The compiled kernels of one block.

    Attributes
    ----------
    out : numba dispatcher
        ``out(t, x, u, p) -> y``.
    rhs : numba dispatcher or None
        ``rhs(t, x, u, p) -> dx``; None for a static or a discrete-time block.
    update : numba dispatcher or None
        ``update(t, x, u, p) -> x_next``: the state one sample later, for a
        block that is discrete time by nature (a delay line, a sensor with its
        own rate, a discrete observer). Such a block lives only in a
        sampled-data loop, and both paths call the kernel once a sample.
    params : tuple of str
        Names, in the block's params dict, of the entries of ``p``, in order.
    feedthrough : bool or tuple of str
        Which inputs ``out`` reads: all (True), none (False: a plant, an
        observer), or those named. The fast path evaluates a block's outputs
        once the inputs it reads are known, which is what breaks the loop's
        algebraic cycle (an estimator that reads the measured pose but not
        the torques it is also given).

    Notes
    -----
    Every kernel has the signature ``(t, x, u, p)`` with float ``t`` and
    float arrays ``x`` (states), ``u`` (inputs) and ``p`` (the values of
    ``params``, then any fixed table of :func:`compiled_block`), and returns
    an array or a tuple of floats. :func:`compiled_block` wraps the kernels
    into a python-control block; the fast path calls them directly.

    Examples
    --------
    The kernels of a first-order lag ``ẋ = (u − x) / T``, ``y = x``:

    >>> import numpy as np
    >>> from numba import njit
    >>> from nhcontrol.blocks import BlockKernels
    >>> @njit
    ... def lag_out(t, x, u, p):
    ...     return np.array([x[0]])
    >>> @njit
    ... def lag_rhs(t, x, u, p):
    ...     return np.array([(u[0] - x[0]) / p[0]])
    >>> lag = BlockKernels(out=lag_out, rhs=lag_rhs, params=("lag_T",), feedthrough=False)
    >>> lag.step is lag_rhs, lag.reads(["u"])
    (True, [])
    >>> BlockKernels(out=lag_out, feedthrough=("u2",)).reads(["u1", "u2"])
    [1]
    """

    out: Callable
    rhs: Callable | None = None
    params: tuple[str, ...] = ()
    feedthrough: bool | tuple[str, ...] = True
    update: Callable | None = None

    @property
    def step(self) -> Callable | None:
        """The state kernel: ``update`` for a discrete block, else ``rhs``."""
        return self.update if self.update is not None else self.rhs

    def reads(self, inputs) -> list[int]:
        """Indices of the inputs ``out`` reads (``inputs``: the block's input names)."""
        if self.feedthrough is True:
            return list(range(len(inputs)))
        if self.feedthrough is False:
            return []
        unknown = [n for n in self.feedthrough if n not in inputs]
        if unknown:
            raise KernelError(f"feedthrough names {unknown} are not inputs of the block "
                              f"({', '.join(inputs)})")
        return [i for i, n in enumerate(inputs) if n in self.feedthrough]


def _is_jitted(fn) -> bool:
    return hasattr(fn, "py_func") and hasattr(fn, "signatures")


def check_kernels(kernels: BlockKernels, nstates: int, ninputs: int, noutputs: int,
                  p: np.ndarray, label: str = "block") -> None:
    """Refuse kernels whose signature does not fit, by one probe call each.

    Raises
    ------
    KernelError
        If a kernel is not a numba function, fails on float arrays of the
        block's sizes, or returns an array of the wrong length.
    """
    role = "update" if kernels.update is not None else "rhs"
    probes = (("out", kernels.out, noutputs),) + (
        ((role, kernels.step, nstates),) if nstates else ())
    if nstates and kernels.step is None:
        raise KernelError(f"{label} has {nstates} states but no rhs (or update) kernel")
    if kernels.rhs is not None and kernels.update is not None:
        raise KernelError(f"{label} has both an rhs and an update kernel: a block is "
                          "continuous or discrete time, not both")
    x, u = np.zeros(nstates), np.zeros(ninputs)
    for what, fn, size in probes:
        if not _is_jitted(fn):
            raise KernelError(f"{label}'s {what} kernel must be a numba function "
                              f"(@numba.njit), got {fn!r}")
        try:
            with np.errstate(all="ignore"):
                got = np.asarray(fn(0.0, x, u, np.asarray(p, float)))
        except Exception as exc:  # noqa: BLE001 - any failure means the signature does not fit
            raise KernelError(f"{label}'s {what} kernel does not take (t, x[{nstates}], "
                              f"u[{ninputs}], p[{len(p)}]): {type(exc).__name__}: "
                              f"{str(exc).splitlines()[0] if str(exc) else ''}") from None
        if got.shape != (size,):
            raise KernelError(f"{label}'s {what} kernel returns shape {got.shape}, "
                              f"expected ({size},)")


def param_vector(prm: Mapping[str, float], names: Sequence[str], default: np.ndarray,
                 validate: Callable[[np.ndarray], np.ndarray] | None) -> np.ndarray:
    """The kernel vector from a (merged) params dict; overrides are validated."""
    if not prm:
        return default
    p = np.array([prm.get(k, default[i]) for i, k in enumerate(names)], dtype=float)
    if np.array_equal(p, default):
        return default
    return validate(p) if validate is not None else p


def compiled_block(kernels: BlockKernels, *, inputs: Sequence[str], outputs: Sequence[str],
                   states: Sequence[str] = (), params: Mapping[str, float],
                   validate: Callable[[np.ndarray], np.ndarray] | None = None,
                   name: str, check: bool = True, dt: float | None = None,
                   table: np.ndarray | None = None) -> ct.NonlinearIOSystem:
    """A python-control block that calls ``kernels`` (its compiled form is ``sys.kernels``).

    Parameters
    ----------
    kernels : BlockKernels
        The block's compiled kernels; ``kernels.params`` names the entries of
        the kernel vector ``p``.
    inputs, outputs, states : sequence of str
        Signal and state names of the block (``states`` empty for a static
        block).
    params : dict
        Every name of ``kernels.params`` with its default value; the block's
        python-control params.
    validate : callable, optional
        ``validate(p) -> p``: checks a parameter vector that differs from the
        defaults (an override through ``params=``) and raises
        :class:`~nhcontrol.exceptions.ParameterError` naming the parameter.
    name : str
        Block name.
    check : bool
        Probe the kernels once (:func:`check_kernels`).
    dt : float, optional
        Sample time of a discrete-time block (``kernels.update``); required
        with it, refused without it.
    table : array, optional
        Fixed data appended to the kernel vector after the named params (a
        pre-drawn noise sequence, a dropout pattern): ``p[len(params):]``.
        Not a python-control param, so it is not overridden by ``params=``.

    Returns
    -------
    control.NonlinearIOSystem
        A block whose ``dynamics`` and ``output`` call the kernels with the
        kernel vector built from its (merged) params; ``sys.kernels`` is
        ``kernels``, for the fast path.

    Raises
    ------
    KernelError
        If a name of ``kernels.params`` has no default, ``dt`` and
        ``kernels.update`` do not come together, or (with ``check``) a
        kernel does not fit the block's sizes.
    ParameterError
        When run with an override that ``validate`` refuses, or with a
        misspelled param of this block's prefix.

    Examples
    --------
    A first-order lag ``ẋ = (u − x) / T``, ``y = x`` with T = 0.5 s:

    >>> import numpy as np
    >>> from numba import njit
    >>> from nhcontrol.blocks import BlockKernels, compiled_block
    >>> @njit
    ... def lag_out(t, x, u, p):
    ...     return np.array([x[0]])
    >>> @njit
    ... def lag_rhs(t, x, u, p):
    ...     return np.array([(u[0] - x[0]) / p[0]])
    >>> kernels = BlockKernels(out=lag_out, rhs=lag_rhs, params=("lag_T",), feedthrough=False)
    >>> lag = compiled_block(kernels, inputs=["u"], outputs=["y"], states=["x"],
    ...                      params={"lag_T": 0.5}, name="lag")
    >>> lag.state_labels, lag.params
    (['x'], {'lag_T': 0.5})
    >>> print(lag.dynamics(0.0, [1.0], [2.0]))
    [2.]
    >>> lag.kernels is kernels
    True
    """
    names = tuple(kernels.params)
    missing = [k for k in names if k not in params]
    if missing:
        raise KernelError(f"block {name!r}: no default for the kernel parameter(s) {missing}")
    if (kernels.update is not None) != (dt is not None):
        raise KernelError(f"block {name!r}: an update kernel needs a sample time dt, and dt "
                          "an update kernel")
    default = np.array([float(params[k]) for k in names])
    extra = np.zeros(0) if table is None else np.ascontiguousarray(table, float).ravel()
    if check:
        check_kernels(kernels, len(states), len(inputs), len(outputs),
                      np.concatenate([default, extra]), f"block {name!r}")
    out, rhs = kernels.out, kernels.step
    full_default = np.concatenate([default, extra]) if extra.size else default
    default_values = tuple(default.tolist())
    own = set(params)
    prefixes = {k.split("_", 1)[0] + "_" for k in own if "_" in k}

    checked = [None, -1]  # the params dict whose keys were checked last, and its size
    known = set()  # key sets already checked (a new merged dict per dynamics() call)
    last = [None, full_default]  # the values last seen and their checked kernel vector

    def pvec(prm):
        # python-control hands every call of a run the same merged dict: check its
        # keys once per key set; its values are compared as a tuple, and only a
        # change builds and validates a new vector
        if not prm:
            return full_default
        if prm is not checked[0] or len(prm) != checked[1]:
            keys = tuple(prm)
            if keys not in known:
                _unknown_keys(prm, own, prefixes, name)
                known.add(keys)
            checked[0], checked[1] = prm, len(prm)
        values = tuple([prm.get(k, d) for k, d in zip(names, default_values)])
        if values == last[0]:
            return last[1]
        try:
            p = param_vector(prm, names, default, validate)
        except ParameterError:
            raise
        except ValueError as exc:
            raise ParameterError(f"block {name!r}: {exc}") from None
        p = full_default if p is default else (np.concatenate([p, extra]) if extra.size else p)
        last[0], last[1] = values, p
        return p

    def outfcn(t, x, u, prm):  # a kernel may return a tuple: python-control wants an array
        return np.asarray(out(float(t), np.asarray(x, float), np.asarray(u, float), pvec(prm)),
                          dtype=float)

    updfcn = None
    if states:
        def updfcn(t, x, u, prm):
            return np.asarray(rhs(float(t), np.asarray(x, float), np.asarray(u, float),
                                  pvec(prm)), dtype=float)

    shape = dict(states=list(states)) if states else {}
    if dt is not None:
        shape["dt"] = dt
    sys = ct.nlsys(updfcn, outfcn, name=name, inputs=list(inputs) or 0, outputs=list(outputs),
                   params=dict(params), **shape)
    sys.kernels = kernels
    sys.has_table = bool(extra.size)  # the fast path places such a vector last
    sys.kernel_params = pvec  # the fast path reads overrides through the same checks
    return sys


def _unknown_keys(prm, own, prefixes, name):
    """A misspelled key with this block's prefix would otherwise be silently ignored."""
    for k in prm:
        if k not in own and "_" in k and k.split("_", 1)[0] + "_" in prefixes:
            raise ParameterError(f"block {name!r} has no parameter {k!r}; its parameters: "
                                 f"{', '.join(sorted(own))}")


def block_kernels(sys) -> BlockKernels | None:
    """The compiled kernels of a block, or None (a block without a kernel)."""
    return getattr(sys, "kernels", None)


def kernel_vector(sys, params: Mapping[str, float]) -> np.ndarray:
    """A block's kernel vector from a loop's params, overrides checked as the block checks them."""
    read = getattr(sys, "kernel_params", None)
    if read is not None:
        return read(params)
    names = sys.kernels.params
    return np.array([float(params[k]) for k in names], dtype=float)


def finite_positive(names: Sequence[str], values, label: str, allow_inf=()) -> None:
    """Raise :class:`ParameterError` naming the first entry that is not > 0 (or NaN)."""
    for k, v in zip(names, values):
        if not (v > 0) or (math.isinf(v) and k not in allow_inf):
            raise ParameterError(f"{label} parameter {k} must be a finite number > 0, "
                                 f"got {float(v)!r}")
