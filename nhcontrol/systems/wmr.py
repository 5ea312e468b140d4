"""The differential-drive (2,0) wheeled mobile robot of the paper's Section 7.

Closed forms of the reduced Euler–Lagrange model (Eq. 10) and of the
generalized normal form (Eqs. 57–60). Every function below is a numba kernel
on float64 arrays so that the python-control blocks and the compiled fast
path run the same code. ``p`` is always the parameter vector
``[r, m, L, d, I]`` (see :class:`WMRParameters`).

Reduced dynamics, with v = r(ϖr + ϖl)/2, ω = r(ϖr − ϖl)/(2L) and the
disturbance entering as τ − τd (Eq. 6 has ``+ B τd`` on the left)::

    m v̇ = −m d ω² + (τr + τl − τdr − τdl) / r
    I ω̇ =  m d v ω + L (τr − τl − τdr + τdl) / r
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields, replace

import numpy as np

from ..exceptions import ParameterError
from ..kernel import kernel

__all__ = [
    "WMRParameters",
    "PARAMETER_NAMES",
    "plant_rhs",
    "wheel_to_body",
    "body_to_wheel",
    "normal_form",
    "normal_form_inverse",
    "nf_terms",
    "nf_rhs",
    "linearizing_torque",
    "WMRModel",
]

PARAMETER_NAMES = ("r", "m", "L", "d", "I")
_DESCRIPTIONS = {
    "r": "wheel radius [m]",
    "m": "total mass [kg]",
    "L": "half the wheel track [m]",
    "d": "offset of the centre of mass from the axle [m]",
    "I": "moment of inertia about the axle mid-point [kg m^2]",
}


@dataclass(frozen=True)
class WMRParameters:
    """Physical parameters of the WMR, validated on construction.

    Defaults are the paper's nominal values (Section 8): r = 0.05 m,
    m = 4 kg, 2L = 0.27 m, d = 0.05 m, I = 2.5 kg m².

    Parameters
    ----------
    r : float
        Wheel radius [m].
    m : float
        Total mass [kg].
    L : float
        Half the wheel track [m].
    d : float
        Offset of the centre of mass from the axle [m].
    I : float
        Moment of inertia about the axle mid-point [kg m²].

    Raises
    ------
    ValueError
        If any value is not a finite positive number; the message names it.

    Notes
    -----
    The decoupling gains of the normal form are :attr:`P3` = L / (r I),
    :attr:`P4` = 1 / (r m) and the Coriolis coupling :attr:`P5` = m d / I.

    Examples
    --------
    >>> from nhcontrol.systems.wmr import WMRParameters
    >>> p = WMRParameters()
    >>> p.array
    array([0.05 , 4.   , 0.135, 0.05 , 2.5  ])
    >>> round(p.P3, 6), round(p.P4, 6), round(p.P5, 6)
    (1.08, 5.0, 0.08)
    >>> p.scaled(1.2).m  # +20 %
    4.8
    >>> p.to_params("plant_")
    {'plant_r': 0.05, 'plant_m': 4.0, 'plant_L': 0.135, 'plant_d': 0.05, 'plant_I': 2.5}
    """

    r: float = 0.05
    m: float = 4.0
    L: float = 0.135
    d: float = 0.05
    I: float = 2.5  # noqa: E741 (the paper's name)

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            try:
                ok = math.isfinite(float(value)) and float(value) > 0
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise ValueError(
                    f"WMR parameter {f.name} ({_DESCRIPTIONS[f.name]}) must be a "
                    f"finite positive number, got {value!r}")
            object.__setattr__(self, f.name, float(value))

    @property
    def array(self) -> np.ndarray:
        """The kernel parameter vector ``[r, m, L, d, I]``."""
        return np.array([self.r, self.m, self.L, self.d, self.I])

    @property
    def P3(self) -> float:
        """L / (r I), the heading gain of the decoupling matrix."""
        return self.L / (self.r * self.I)

    @property
    def P4(self) -> float:
        """1 / (r m), the forward gain of the decoupling matrix."""
        return 1.0 / (self.r * self.m)

    @property
    def P5(self) -> float:
        """m d / I, the Coriolis coupling."""
        return self.m * self.d / self.I

    def scaled(self, factor: float | Mapping[str, float]) -> WMRParameters:
        """Perturbed parameters: every value times ``factor``.

        Parameters
        ----------
        factor : float or mapping
            One factor for all parameters (``1.2`` for +20 %), or a mapping
            from parameter name to its own factor (missing names keep 1).
        """
        if isinstance(factor, Mapping):
            unknown = set(factor) - set(PARAMETER_NAMES)
            if unknown:
                raise ValueError(f"unknown WMR parameter(s): {sorted(unknown)}")
            factors = {n: factor.get(n, 1.0) for n in PARAMETER_NAMES}
        else:
            factors = dict.fromkeys(PARAMETER_NAMES, factor)
        return WMRParameters(**{n: getattr(self, n) * factors[n] for n in PARAMETER_NAMES})

    def with_values(self, values: Mapping[str, float]) -> WMRParameters:
        """These parameters with some replaced by name (``{"m": 4.4}``).

        Raises
        ------
        ParameterError
            An unknown name (the message lists the parameters).
        ValueError
            A value that is not finite and positive.
        """
        unknown = [k for k in values if k not in PARAMETER_NAMES]
        if unknown:
            raise ParameterError(f"the WMR has no parameter(s) {unknown}; its parameters: "
                                 f"{', '.join(PARAMETER_NAMES)}")
        return replace(self, **values)

    def sample(self, rng: np.random.Generator, uncertainty: float) -> WMRParameters:
        """Draw true parameters uniformly within ±``uncertainty`` of these.

        Parameters
        ----------
        rng : numpy.random.Generator
        uncertainty : float
            Relative half-width, 0 <= uncertainty < 1 (0.2 for the paper's ±20 %).
        """
        if not 0 <= uncertainty < 1:
            raise ValueError(f"uncertainty must be in [0, 1), got {uncertainty!r}")
        draws = rng.uniform(1 - uncertainty, 1 + uncertainty, len(PARAMETER_NAMES))
        return self.scaled(dict(zip(PARAMETER_NAMES, draws)))

    def to_params(self, prefix: str) -> dict[str, float]:
        """A python-control ``params`` dict, names carrying a block prefix."""
        return {f"{prefix}{k}": v for k, v in asdict(self).items()}

    @classmethod
    def from_params(cls, params: Mapping[str, float], prefix: str,
                    default: WMRParameters | None = None) -> WMRParameters:
        """Inverse of :meth:`to_params`; names not in ``params`` keep ``default``."""
        base = asdict(default or cls())
        return cls(**{k: params.get(f"{prefix}{k}", v) for k, v in base.items()})


def params_array(params: Mapping[str, float], prefix: str, default: np.ndarray) -> np.ndarray:
    """Kernel parameter vector from a python-control ``params`` dict (hot path)."""
    if not params:
        return default
    return np.array([params.get(prefix + n, default[i]) for i, n in enumerate(PARAMETER_NAMES)])


# Each formula is written once, in a core kernel returning floats or a tuple
# of floats (no allocation: the fast path evaluates them about 10 000 times a
# run); the array-returning kernels of the public API wrap the cores.

@kernel
def wheel_to_body(wr, wl, p):
    """Wheel speeds (ϖr, ϖl) to forward and angular speed (v, ω)."""
    r, L = p[0], p[2]
    return 0.5 * r * (wr + wl), 0.5 * r * (wr - wl) / L


@kernel
def body_to_wheel(v, w, p):
    """Forward and angular speed (v, ω) to wheel speeds (ϖr, ϖl)."""
    r, L = p[0], p[2]
    return (v + L * w) / r, (v - L * w) / r


@kernel
def plant_derivative(x, tr, tl, p):
    """Core of :func:`plant_rhs`: ẋ as a 5-tuple, ``tr, tl`` the net torques τ − τd."""
    r, m, L, d, inertia = p[0], p[1], p[2], p[3], p[4]
    th = x[2]
    v, w = wheel_to_body(x[3], x[4], p)
    vdot = -d * w * w + (tr + tl) / (r * m)
    wdot = m * d * v * w / inertia + L * (tr - tl) / (r * inertia)
    return (v * math.cos(th), v * math.sin(th), w, (vdot + L * wdot) / r,
            (vdot - L * wdot) / r)


@kernel
def plant_rhs(x, tau, taud, p):
    """Reduced Euler–Lagrange dynamics ẋ = f(x, τ − τd) (Eq. 10, closed form).

    Parameters
    ----------
    x : array (5,)
        ``[x, y, theta, omega_r, omega_l]``.
    tau, taud : array (2,)
        Control and disturbance torques ``[right, left]``.
    p : array (5,)
        True physical parameters ``[r, m, L, d, I]``.
    """
    return np.array(plant_derivative(x, tau[0] - taud[0], tau[1] - taud[1], p))


@kernel
def pose_coordinates(x, y, th):
    """``(η, ξ2,1) = (x sin θ − y cos θ, x cos θ + y sin θ)``: the pose part of T."""
    c, s = math.cos(th), math.sin(th)
    return x * s - y * c, x * c + y * s


@kernel
def normal_form(x, p):
    """The diffeomorphism T: plant state to ``[eta, xi11, xi12, xi21, xi22]``."""
    v, w = wheel_to_body(x[3], x[4], p)
    eta, xi21 = pose_coordinates(x[0], x[1], x[2])
    return np.array((eta, x[2], w, xi21, v - w * eta))


@kernel
def pose_from_normal(eta, th, xi21):
    """Inverse of :func:`pose_coordinates`: ``(x, y)`` from ``(η, θ, ξ2,1)``."""
    c, s = math.cos(th), math.sin(th)
    return xi21 * c + eta * s, xi21 * s - eta * c


@kernel
def normal_form_inverse(z, p):
    """T⁻¹: ``[eta, xi11, xi12, xi21, xi22]`` back to the plant state."""
    eta, th, w, xi21, xi22 = z[0], z[1], z[2], z[3], z[4]
    x, y = pose_from_normal(eta, th, xi21)
    wr, wl = body_to_wheel(xi22 + w * eta, w, p)
    return np.array((x, y, th, wr, wl))


@kernel
def nf_coefficients(eta, th, w, xi21, xi22, p):
    """Core of :func:`nf_terms`: ``(ᾱ0, ᾱ1, Γ̄0, Γ̄1, β̄00, β̄01, β̄10, β̄11)``.

    The model primitive every normal-form block calls: another system of the
    class brings its own, with this signature (:mod:`nhcontrol.systems.model`).
    The WMR's terms do not depend on the heading ``th``.
    """
    r, m, L, d, inertia = p[0], p[1], p[2], p[3], p[4]
    p3 = L / (r * inertia)
    p4 = 1.0 / (r * m)
    p5 = m * d / inertia
    v = w * eta + xi22
    return (0.0, -w * w * xi21, p5 * w * v, -d * w * w - p5 * w * eta * v,
            p3, -p3, p4 - p3 * eta, p4 + p3 * eta)


@kernel
def nf_terms(z, p):
    """Closed-form ᾱ, Γ̄, β̄ of Eq. 60 at normal-form state ``z``.

    ξ̇i,2 = ᾱi + Γ̄i + β̄i (τ − τd). ᾱ does not depend on the parameters;
    Γ̄ and β̄ do (pass nominal ``p`` for Γ̄0, β̄0).
    """
    a0, a1, g0, g1, b00, b01, b10, b11 = nf_coefficients(z[0], z[1], z[2], z[3], z[4], p)
    beta = np.empty((2, 2))
    beta[0, 0], beta[0, 1], beta[1, 0], beta[1, 1] = b00, b01, b10, b11
    return np.array((a0, a1)), np.array((g0, g1)), beta


@kernel
def nf_derivative(z, tr, tl, p):
    """Core of :func:`nf_rhs`: ż as a 5-tuple, ``tr, tl`` the net torques τ − τd."""
    a0, a1, g0, g1, b00, b01, b10, b11 = nf_coefficients(z[0], z[1], z[2], z[3], z[4], p)
    return (z[2] * z[3], z[2], a0 + g0 + b00 * tr + b01 * tl, z[4],
            a1 + g1 + b10 * tr + b11 * tl)


@kernel
def nf_rhs(z, tau, taud, p):
    """Normal-form dynamics (Eq. 60): η̇ = ξ1,2 ξ2,1, ξ̇i,1 = ξi,2, ξ̇i,2 = ᾱ + Γ̄ + β̄(τ − τd)."""
    return np.array(nf_derivative(z, tau[0] - taud[0], tau[1] - taud[1], p))


@kernel
def decoupling_torque(u1, u2, eta, th, w, xi21, xi22, p0):
    """Core of :func:`linearizing_torque`: ``(τr, τl)`` at the normal-form state."""
    a0, a1, g0, g1, b00, b01, b10, b11 = nf_coefficients(eta, th, w, xi21, xi22, p0)
    det = b00 * b11 - b01 * b10
    if abs(det) <= 1e-12:  # (NaN inputs pass through as NaN)
        raise ValueError("decoupling matrix beta_0 is singular: feedback linearization undefined")
    b0 = u1 - a0 - g0
    b1 = u2 - a1 - g1
    return (b11 * b0 - b01 * b1) / det, (-b10 * b0 + b00 * b1) / det


@kernel
def linearizing_torque(u, z, p0):
    """Feedback-linearizing law τ = β̄0⁻¹ (u − ᾱ − Γ̄0) (Eq. 20), nominal ``p0``.

    Raises ``ValueError`` where β̄0 is singular (never for positive
    parameters: det β̄0 = 2 P3 P4).
    """
    return np.array(decoupling_torque(u[0], u[1], z[0], z[1], z[2], z[3], z[4], p0))


def _float_arrays(*arrays):
    """The kernels' argument types: contiguous float64 arrays (slices and lists come in)."""
    return [np.ascontiguousarray(a, dtype=float) for a in arrays]


class WMRModel:
    """The WMR's normal form through the interface of
    :class:`~nhcontrol.systems.derived.DerivedModel`.

    What the linear analysis reads of a system (``SystemEntry.model``): the
    closed forms above, on ``z = [η, ξ1,1, ξ1,2, ξ2,1, ξ2,2]`` and the plant
    state ``[x, y, θ, ϖr, ϖl]``.
    """

    state_labels = ("x", "y", "theta", "omega_r", "omega_l")

    def nf_rhs(self, z, tau, taud, p) -> np.ndarray:
        return nf_rhs(*_float_arrays(z, tau, taud, p))

    def state_from_normal(self, z, p) -> np.ndarray:
        return normal_form_inverse(*_float_arrays(z, p))

    def normal_from_state(self, x, p) -> np.ndarray:
        return normal_form(*_float_arrays(x, p))

    def linearizing_torque(self, u, z, p) -> np.ndarray:
        return linearizing_torque(*_float_arrays(u, z, p))

    def pose_state(self, pose) -> np.ndarray:
        """The plant at rest at ``(x, y, θ)``."""
        return np.array([*pose, 0.0, 0.0], dtype=float)
