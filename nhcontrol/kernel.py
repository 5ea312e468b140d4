"""The one decorator for model kernels.

``error_model="numpy"``: a division by zero gives inf/NaN instead of raising
inside compiled code, as in NumPy. python-control probes static blocks with
placeholder (zero) inputs while it resolves an interconnection, and the
simulators check every result for finiteness, so a NaN is always reported,
never silently kept.
"""

import math

from numba import njit

__all__ = ["kernel", "wrap_angle"]

kernel = njit(cache=True, error_model="numpy")


@kernel
def wrap_angle(a):
    """Angle wrapped to (−π, π] (heading errors, innovations)."""
    return a - 2.0 * math.pi * math.ceil((a - math.pi) / (2.0 * math.pi))
