"""What every estimator block shares: the contract's signals, gain checks, initial estimates.

An estimator block reads the measured pose and the applied torques
(:data:`ESTIMATOR_INPUTS`) or, for state feedback, the plant state, and
outputs :data:`ESTIMATE_SIGNALS`; swapping one changes one block of the
diagram and nothing else.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ...kernel import kernel
from ...systems.model import bind_kernels, parameter_check
from ...systems.wmr import nf_derivative, pose_coordinates, pose_from_normal
from ..compiled import BlockKernels, compiled_block
from ..signals import ESTIMATE_SIGNALS, MEAS_SIGNALS

__all__ = ["ESTIMATE_SIGNALS", "MEAS_SIGNALS", "ESTIMATOR_INPUTS", "XHAT0_TRACKING",
           "XHAT0_POSTURE", "output_errors", "estimate_output", "validate_observer_gains",
           "pose_guess", "finite", "observer_block", "observer_output", "observer_output_tuple",
           "measured_errors", "estimate_values", "held_terms"]

ESTIMATOR_INPUTS = MEAS_SIGNALS + ("tau_r", "tau_l")
#: The paper's initial pose guesses (x̂, ŷ, θ̂) [m, m, rad].
XHAT0_TRACKING = (0.0, 0.0, math.radians(57.0))
XHAT0_POSTURE = (0.0, 0.0, math.radians(45.0))


@kernel
def measured_errors(zh, meas):
    """Core of :func:`output_errors`: ``(ζ − η̂, y1 − ξ̂1,1, y2 − ξ̂2,1)``."""
    eta, xi21 = pose_coordinates(meas[0], meas[1], meas[2])
    return eta - zh[0], meas[2] - zh[1], xi21 - zh[3]


@kernel
def held_terms(x, u, p0):
    """What an exact discrete step holds over a sample: the measurements ζ, y2 and the
    nominal model's q = ξ̂1,2 ξ̂2,1, f1, f2 (:func:`~nhcontrol.systems.wmr.nf_derivative`)."""
    m = nf_derivative(x, u[3], u[4], p0)
    zeta, y2 = pose_coordinates(u[0], u[1], u[2])
    return zeta, y2, m[0], m[2], m[4]


@kernel
def output_errors(zh, meas):
    """Measured minus estimated ``[ζ − η̂, y1 − ξ̂1,1, y2 − ξ̂2,1]``.

    ζ = η, y1 = θ and y2 = ξ2,1 are functions of the pose only (the pose
    part of the normal-form map, :func:`~nhcontrol.systems.wmr.pose_coordinates`).
    """
    return np.array(measured_errors(zh, meas))


@kernel
def estimate_values(zh):
    """Core of :func:`estimate_output`: ``(x̂, ŷ, θ̂, v̂, ω̂)`` as a tuple."""
    x, y = pose_from_normal(zh[0], zh[1], zh[3])
    return x, y, zh[1], zh[4] + zh[2] * zh[0], zh[2]


@kernel
def estimate_output(zh, p0):
    """Normal-form estimate to ``[x_hat, y_hat, theta_hat, v_hat, omega_hat]``.

    The pose comes from T⁻¹ (:func:`~nhcontrol.systems.wmr.pose_from_normal`;
    ``p0`` would only scale the wheel speeds, which are not output);
    ω̂ = ξ̂1,2 and v̂ = ξ̂2,2 + ω̂ η̂ (the inverse of ξ2,2 = v − ω η).
    """
    return np.array(estimate_values(zh))


def finite(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a finite number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return v


#: Hurwitz test of a monic polynomial by its lower coefficients (Routh), and what it needs.
_HURWITZ = {
    2: (lambda a: a[0] > 0 and a[1] > 0, "{0} > 0 and {1} > 0"),
    3: (lambda a: a[0] > 0 and a[2] > 0 and a[0] * a[1] > a[2],
        "{0} > 0, {2} > 0 and {0} {1} > {2}"),
}


def _polynomial(keys) -> str:
    n = len(keys)
    powers = [f" s^{n - 1 - j}" if n - 1 - j > 1 else " s" if n - 1 - j == 1 else ""
              for j in range(n)]
    return " + ".join([f"s^{n}"] + [k + p for k, p in zip(keys, powers)])


def validate_observer_gains(label: str, names, values, degree: int) -> np.ndarray:
    """Finite gains, a Hurwitz polynomial per channel, εi > 0, Lη > 0; the kernel vector."""
    g = {k: finite(f"{label} gain {k}", v) for k, v in zip(names, values)}
    test, needs = _HURWITZ[degree]
    for i in (1, 2):
        keys = names[(i - 1) * degree:i * degree]
        if not test([g[k] for k in keys]):
            shown = ", ".join(f"{k}={g[k]!r}" for k in keys)
            raise ValueError(f"{label} gains {shown}: {_polynomial(keys)} is not Hurwitz "
                             f"(needs {needs.format(*keys)})")
        if not g[f"eps{i}"] > 0:
            raise ValueError(f"{label} gain eps{i} must be > 0, got {g[f'eps{i}']!r}")
    if not g["L_eta"] > 0:
        raise ValueError(f"{label} gain L_eta must be > 0, got {g['L_eta']!r}")
    return np.array([g[k] for k in names])



def pose_guess(xhat0: Sequence[float]) -> np.ndarray:
    """(x, y, θ[, v, ω]) guess as a checked 5-vector [x, y, θ, v, ω]."""
    guess = np.asarray(xhat0, dtype=float).ravel()
    if guess.size not in (3, 5):
        raise ValueError(f"initial estimate must be (x, y, theta[, v, omega]), got {xhat0!r}")
    if not np.all(np.isfinite(guess)):
        raise ValueError(f"initial estimate must be finite, got {xhat0!r}")
    return np.concatenate([guess, np.zeros(5 - guess.size)])



@kernel
def observer_output_tuple(t, x, u, p):
    """Block kernel of every normal-form observer: :func:`estimate_output` of the
    first five states (the normal-form estimate)."""
    return estimate_values(x)


@kernel
def observer_output(t, x, u, p):
    """:func:`observer_output_tuple` as an array (the block itself calls the tuple form)."""
    return np.array(observer_output_tuple(t, x, u, p))


def observer_block(block_rhs, validate, gain_names, prefix, states, gains, p0, z0, name,
                   model=None):
    """Block of a normal-form observer whose block kernel is ``block_rhs(t, x, u, p)``.

    Inputs :data:`ESTIMATOR_INPUTS`; the output reads the normal-form
    estimate, the first five states (:func:`observer_output`); params
    ``<prefix><gain>`` then the nominal model (``p0``'s parameters, the
    WMR's ``<prefix>r … <prefix>I``; ``p`` in that order), overrides checked
    by ``validate(*gains)`` and ``p0``'s own class. ``model``: the system
    whose normal-form primitive the kernels call (:mod:`nhcontrol.systems.model`;
    None: the WMR's).
    """
    ng = len(gain_names)
    nominal_check = parameter_check(p0)

    def check(p):
        return np.concatenate([validate(*p[:ng]), nominal_check(p[ng:])])

    params = {prefix + k: float(v) for k, v in zip(gain_names, gains)}
    params |= p0.to_params(prefix)
    kernels = bind_kernels(BlockKernels(out=observer_output_tuple, rhs=block_rhs,
                                        feedthrough=False, params=tuple(params)), model)
    sys = compiled_block(kernels, inputs=ESTIMATOR_INPUTS, outputs=ESTIMATE_SIGNALS,
                         states=states, params=params, validate=check, name=name)
    sys.initial_state = np.asarray(z0, float)
    return sys
