"""The one decorator for model kernels.

``error_model="numpy"``: a division by zero gives inf/NaN instead of raising
inside compiled code, as in NumPy. python-control probes static blocks with
placeholder (zero) inputs while it resolves an interconnection, and the
simulators check every result for finiteness, so a NaN is always reported,
never silently kept.
"""

from numba import njit

__all__ = ["kernel"]

kernel = njit(cache=True, error_model="numpy")
