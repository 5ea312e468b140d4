"""The one decorator for model kernels, and the compile cache they share.

``error_model="numpy"``: a division by zero gives inf/NaN instead of raising
inside compiled code, as in NumPy. python-control probes static blocks with
placeholder (zero) inputs while it resolves an interconnection, and the
simulators check every result for finiteness, so a NaN is always reported,
never silently kept.

Compile cache: numba checks a cached function against its *own* source file
only, but a kernel compiles the kernels it calls into itself, so an edit of
``wmr.py`` would leave ``bsmc_law``'s cache silently stale. The locator
below stamps every cached function of this package with a digest of all the
package's sources: any edit recompiles everything once (tens of seconds),
and an unchanged install loads in well under a second.
"""

from __future__ import annotations

import functools
import hashlib
import math
from pathlib import Path

from numba import njit

__all__ = ["kernel", "wrap_angle", "package_stamp"]

_PACKAGE = Path(__file__).resolve().parent


@functools.lru_cache(maxsize=1)
def package_stamp() -> str:
    """SHA-256 of every ``.py`` file of the package (path and content)."""
    digest = hashlib.sha256()
    for path in sorted(_PACKAGE.rglob("*.py")):
        digest.update(str(path.relative_to(_PACKAGE)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def _install_cache_locator() -> bool:
    """Register the package locator; False (no caching) if numba lacks the hook."""
    try:
        from numba.core import caching
        base = getattr(caching, "InTreeCacheLocator", None) or caching._InTreeCacheLocator
        impl = getattr(caching, "CacheImpl", None) or caching._CacheImpl
    except (ImportError, AttributeError):
        return False

    class _PackageLocator(base):
        @classmethod
        def from_function(cls, py_func, py_file):
            if _PACKAGE not in Path(py_file).resolve().parents:
                return None  # not ours: numba's own locators decide
            return super().from_function(py_func, py_file)

        def get_source_stamp(self):
            return package_stamp()

    if not any(c.__name__ == "_PackageLocator" for c in impl._locator_classes):
        impl._locator_classes.insert(0, _PackageLocator)
    return True


CACHE = _install_cache_locator()
kernel = njit(cache=CACHE, error_model="numpy")


@kernel
def wrap_angle(a):
    """Angle wrapped to (−π, π] (heading errors, innovations)."""
    return a - 2.0 * math.pi * math.ceil((a - math.pi) / (2.0 * math.pi))
