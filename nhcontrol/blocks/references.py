"""Reference generators: a flat path (xr(t), yr(t)) to normal-form references.

A robot that cannot slide sideways follows a path with its heading along the
tangent, so the whole reference is a function of the path and its first four
time derivatives (the BSMC's φ̈2 needs ω̈r)::

    θr = atan2(ẏ, ẋ),  vr = √(ẋ² + ẏ²),  ωr = (ẋÿ − ẏẍ) / vr²
    ηr = xr sin θr − yr cos θr,  ξ2,1r = xr cos θr + yr sin θr,  ξ2,2r = vr − ωr ηr

Posture stabilization is the all-zero reference.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import control as ct
import numpy as np
from numba import njit

from ..kernel import kernel
from ..systems.wmr import pose_coordinates
from .compiled import BlockKernels, compiled_block

__all__ = ["REF_SIGNALS", "Path", "circle", "lemniscate", "posture", "path_from_callable",
           "flat_reference", "sinusoid_path", "reference_generator", "get_path",
           "sinusoid_reference", "sinusoid_reference_tuple", "zero_reference",
           "zero_reference_tuple", "REF_PREFIX", "sinusoid_derivatives", "reference_values"]

#: Parameter-name prefix of a reference block (its path parameters ``ref_pp0``, ...).
REF_PREFIX = "ref_"

#: Order of the reference vector every controller kernel reads.
REF_SIGNALS = ("x_ref", "y_ref", "theta_ref", "v_ref", "omega_ref", "eta_r", "xi21_r",
               "xi22_r", "domega_r", "ddomega_r", "dxi22_r")
N_REF = len(REF_SIGNALS)


@kernel
def sinusoid_derivatives(t, a, w, ph, c):
    """Derivatives 0..4 of a sin(w t + φ) + c, as a 5-tuple (one sine, one cosine)."""
    s, co = math.sin(w * t + ph), math.cos(w * t + ph)
    w2 = w * w
    return a * s + c, a * w * co, -a * w2 * s, -a * w2 * w * co, a * w2 * w2 * s


@kernel
def sinusoid_path(t, pp):
    """Derivatives 0..4 of x = ax sin(wx t + φx) + cx and likewise y.

    ``pp = [ax, wx, phx, cx, ay, wy, phy, cy]``; returns two arrays of length 5.
    """
    return (np.array(sinusoid_derivatives(t, pp[0], pp[1], pp[2], pp[3])),
            np.array(sinusoid_derivatives(t, pp[4], pp[5], pp[6], pp[7])))


@kernel
def reference_values(dx, dy):
    """Core of :func:`flat_reference`: the reference as an 11-tuple (``dx, dy`` indexable)."""
    x, x1, x2, x3, x4 = dx[0], dx[1], dx[2], dx[3], dx[4]
    y, y1, y2, y3, y4 = dy[0], dy[1], dy[2], dy[3], dy[4]
    sq = x1 * x1 + y1 * y1  # vr², with derivatives
    if not sq > 0.0:
        raise ValueError("reference path has zero speed: its tangent heading is undefined")
    sq1 = 2.0 * (x1 * x2 + y1 * y2)
    sq2 = 2.0 * (x2 * x2 + x1 * x3 + y2 * y2 + y1 * y3)
    num = x1 * y2 - y1 * x2  # ωr vr², with derivatives
    num1 = x1 * y3 - y1 * x3
    num2 = x2 * y3 + x1 * y4 - y2 * x3 - y1 * x4
    th = math.atan2(y1, x1)
    v = math.sqrt(sq)
    w = num / sq
    dw = num1 / sq - num * sq1 / sq ** 2
    ddw = (num2 / sq - 2.0 * num1 * sq1 / sq ** 2 - num * sq2 / sq ** 2
           + 2.0 * num * sq1 ** 2 / sq ** 3)
    dv = 0.5 * sq1 / v
    eta, xi21 = pose_coordinates(x, y, th)
    # the last: d/dt(vr − ωr ηr), with η̇r = ωr ξ2,1r
    return (x, y, th, v, w, eta, xi21, v - w * eta, dw, ddw, dv - dw * eta - w * (w * xi21))


@kernel
def flat_reference(dx, dy):
    """The reference vector (order of :data:`REF_SIGNALS`) from path derivatives."""
    return np.array(reference_values(dx, dy))


@kernel
def sinusoid_reference_tuple(t, x, u, p):
    """Block kernel of a sinusoidal path: p = the path parameters of :func:`sinusoid_path`."""
    return reference_values(sinusoid_derivatives(t, p[0], p[1], p[2], p[3]),
                            sinusoid_derivatives(t, p[4], p[5], p[6], p[7]))


@kernel
def sinusoid_reference(t, x, u, p):
    """:func:`sinusoid_reference_tuple` as an array (the block itself calls the tuple form)."""
    return np.array(sinusoid_reference_tuple(t, x, u, p))


@kernel
def zero_reference_tuple(t, x, u, p):
    """Block kernel of posture stabilization: the zero reference."""
    return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0


@kernel
def zero_reference(t, x, u, p):
    """:func:`zero_reference_tuple` as an array (the block itself calls the tuple form)."""
    return np.array(zero_reference_tuple(t, x, u, p))


def _is_jitted(fn) -> bool:
    return hasattr(fn, "py_func") and hasattr(fn, "signatures")


@functools.cache
def _flat_path_kernel(path_kernel):
    """Block kernel of a user's compiled path kernel ``(t, pp) -> (dx, dy)``."""
    @njit(error_model="numpy")
    def reference(t, x, u, p):
        dx, dy = path_kernel(t, p)
        return reference_values(dx, dy)
    return reference


@dataclass(frozen=True)
class Path:
    """A named reference: a kernel ``(t, pp) -> (dx, dy)`` and its parameters.

    ``kernel is None`` means posture stabilization (the zero reference).
    Build one with :func:`circle`, :func:`lemniscate`, :func:`posture` or
    :func:`path_from_callable`; calling it gives the reference vector.

    Parameters
    ----------
    name : str
        Name of the path (``"circle"``, ``"custom"`` …).
    kernel : callable or None
        ``kernel(t, pp) -> (dx, dy)``: the path coordinates ``xr, yr`` and
        their first four time derivatives, two arrays of 5. A numba function
        runs on the compiled fast path; None is the zero reference.
    pp : ndarray
        The parameters passed to ``kernel`` (they become the reference
        block's params ``ref_pp0, ref_pp1, …``).

    Notes
    -----
    ``path(t)`` returns the 11 signals of :data:`REF_SIGNALS` at time
    ``t``: the pose ``xr, yr, θr``, the speeds ``vr, ωr``, the normal-form
    references ``ηr, ξ2,1r, ξ2,2r`` and ``ω̇r, ω̈r, ξ̇2,2r``.

    Examples
    --------
    >>> import numpy as np
    >>> from nhcontrol.blocks import circle
    >>> path = circle(radius=2.0, rate=0.1)
    >>> path.name, path.is_posture
    ('circle', False)
    >>> r = path(0.0)
    >>> print(np.round(r[:5], 4))  # x_ref, y_ref, theta_ref, v_ref, omega_ref
    [2.     0.     1.5708 0.2    0.1   ]
    """

    name: str
    kernel: Callable | None
    pp: np.ndarray

    def __call__(self, t: float) -> np.ndarray:
        """The reference vector at time ``t``."""
        if self.kernel is None:
            return np.zeros(N_REF)
        return flat_reference(*self.kernel(float(t), self.pp))

    @property
    def is_posture(self) -> bool:
        return self.kernel is None

    @property
    def block_kernel(self):
        """The reference block's compiled output kernel, or None (a Python path)."""
        if self.kernel is None:
            return zero_reference_tuple
        if self.kernel is sinusoid_path:
            return sinusoid_reference_tuple
        return _flat_path_kernel(self.kernel) if _is_jitted(self.kernel) else None


def circle(radius: float = 1.0, rate: float = 0.05) -> Path:
    """A circle: xr = R cos(w t), yr = R sin(w t).

    The paper's Fig. 4 reference (R = 1 m, w = 0.05 rad/s), travelled
    counter-clockwise from (R, 0) at the speed vr = R w.

    Parameters
    ----------
    radius : float
        Radius R [m], finite > 0.
    rate : float
        Angular rate w [rad/s], finite > 0.

    Returns
    -------
    Path
        A sinusoidal path (compiled on the fast path) named ``"circle"``.

    Raises
    ------
    ValueError
        If ``radius`` or ``rate`` is not a finite positive number.

    Examples
    --------
    >>> import numpy as np
    >>> from nhcontrol.blocks import circle
    >>> path = circle()
    >>> t = np.pi / 2 / 0.05  # a quarter turn
    >>> print(np.round(path(t)[:5], 4))  # x_ref, y_ref, theta_ref, v_ref, omega_ref
    [0.     1.     3.1416 0.05   0.05  ]
    """
    _positive(radius=radius, rate=rate)
    return Path("circle", sinusoid_path,
                np.array([radius, rate, math.pi / 2, 0.0, radius, rate, 0.0, 0.0]))


def lemniscate(amplitude: float = 1.0, rate: float = 0.04) -> Path:
    """A figure eight: xr = A sin(w t), yr = A sin(2 w t).

    The paper's Fig. 2 reference (A = 1 m, w = 0.04 rad/s).

    Parameters
    ----------
    amplitude : float
        Amplitude A [m], finite > 0.
    rate : float
        Angular rate w [rad/s], finite > 0 (one loop of the eight takes
        2π / w).

    Returns
    -------
    Path
        A sinusoidal path (compiled on the fast path) named ``"lemniscate"``.

    Raises
    ------
    ValueError
        If ``amplitude`` or ``rate`` is not a finite positive number.

    Examples
    --------
    >>> import numpy as np
    >>> from nhcontrol.blocks import lemniscate
    >>> path = lemniscate()
    >>> r = path(0.0)  # at the origin, heading atan2(2 A w, A w)
    >>> print(np.round(r[:5], 4))  # x_ref, y_ref, theta_ref, v_ref, omega_ref
    [0.     0.     1.1071 0.0894 0.    ]
    """
    _positive(amplitude=amplitude, rate=rate)
    return Path("lemniscate", sinusoid_path,
                np.array([amplitude, rate, 0.0, 0.0, amplitude, 2 * rate, 0.0, 0.0]))


def posture() -> Path:
    """The zero reference: stabilize the pose (0, 0, 0).

    Returns
    -------
    Path
        A path named ``"posture"`` with no kernel and no parameters; every
        reference signal is 0 at all times.

    Examples
    --------
    >>> from nhcontrol.blocks import posture
    >>> path = posture()
    >>> path.is_posture, path(3.0).tolist() == [0.0] * 11
    (True, True)
    """
    return Path("posture", None, np.zeros(0))


def path_from_callable(fun: Callable[[float], tuple], name: str = "custom") -> Path:
    """A user path from ``fun(t) -> (dx, dy)``, each with four time derivatives.

    ``dx`` and ``dy`` are arrays of 5: the path coordinate and its first four
    time derivatives.

    A ``numba.njit`` function runs compiled on the fast path too; a plain
    Python function runs on the python-control path.

    Parameters
    ----------
    fun : callable
        ``fun(t) -> (dx, dy)`` with ``dx = (xr, ẋr, ẍr, x⃛r, x⁗r)`` at time
        ``t`` [s], and ``dy`` likewise. The path must not stop (vr > 0):
        the heading is the direction of its tangent.
    name : str
        Name of the path.

    Returns
    -------
    Path
        The path, with no parameters (``pp`` is empty).

    Examples
    --------
    A straight line along y = x at 0.1 m/s in each axis:

    >>> import numpy as np
    >>> from nhcontrol.blocks import path_from_callable
    >>> def line(t):
    ...     d = np.array([0.1 * t, 0.1, 0.0, 0.0, 0.0])
    ...     return d, d
    >>> path = path_from_callable(line, name="diagonal")
    >>> print(np.round(path(10.0)[:5], 4))  # x_ref, y_ref, theta_ref, v_ref, omega_ref
    [1.     1.     0.7854 0.1414 0.    ]
    """
    if _is_jitted(fun):
        return Path(name, _no_parameters(fun), np.zeros(0))
    return Path(name, lambda t, pp: tuple(np.asarray(a, float) for a in fun(t)), np.zeros(0))


@functools.cache
def _no_parameters(fun):
    @njit(error_model="numpy")
    def path_kernel(t, pp):
        return fun(t)
    return path_kernel


PRESETS = {"circle": circle, "lemniscate": lemniscate, "posture": posture}


def get_path(reference: str | Path) -> Path:
    """A preset by name, or ``reference`` itself if it is a :class:`Path`."""
    if isinstance(reference, Path):
        return reference
    try:
        return PRESETS[reference]()
    except (KeyError, TypeError):
        raise ValueError(f"unknown reference {reference!r}; choose one of "
                         f"{', '.join(PRESETS)} or pass a Path") from None


def reference_generator(reference: str | Path = "circle",
                        name: str = "reference") -> ct.NonlinearIOSystem:
    """A source block whose outputs are the signals of :data:`REF_SIGNALS`.

    Parameters
    ----------
    reference : str or Path
        ``"circle"``, ``"lemniscate"``, ``"posture"`` (the presets at their
        default parameters) or a :class:`Path`.
    name : str
        Block name.

    Returns
    -------
    control.NonlinearIOSystem
        No inputs and no states; outputs the 11 reference signals
        ``x_ref, y_ref, theta_ref, v_ref, omega_ref, eta_r, xi21_r, xi22_r,
        domega_r, ddomega_r, dxi22_r``. A compiled path's parameters become
        the params ``ref_pp0, ref_pp1, …``; a plain Python path gives a
        python-control block without kernels (no fast path).

    Raises
    ------
    ValueError
        If ``reference`` is neither a preset name nor a :class:`Path`.

    Examples
    --------
    >>> import numpy as np
    >>> from nhcontrol.blocks import reference_generator
    >>> ref = reference_generator("circle")
    >>> ref.ninputs, ref.output_labels[:5]
    (0, ['x_ref', 'y_ref', 'theta_ref', 'v_ref', 'omega_ref'])
    >>> ref.params["ref_pp0"], ref.params["ref_pp1"]  # radius and rate
    (1.0, 0.05)
    >>> print(np.round(ref.output(0.0, [], [])[:5], 4))
    [1.     0.     1.5708 0.05   0.05  ]
    """
    path = get_path(reference)
    out = path.block_kernel
    if out is None:  # a Python path: python-control only
        return ct.nlsys(None, lambda t, x, u, params: path(t), name=name,
                        inputs=0, outputs=list(REF_SIGNALS))
    names = tuple(f"{REF_PREFIX}pp{i}" for i in range(len(path.pp)))
    return compiled_block(BlockKernels(out=out, params=names, feedthrough=False), inputs=(),
                          outputs=REF_SIGNALS, params=dict(zip(names, map(float, path.pp))),
                          name=name)


def _positive(**values):
    for k, v in values.items():
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{k} must be a finite positive number, got {v!r}")
