"""The one decorator for model kernels, and the compile cache they share.

``error_model="numpy"``: a division by zero gives inf/NaN instead of raising
inside compiled code, as in NumPy. python-control probes static blocks with
placeholder (zero) inputs while it resolves an interconnection, and the
simulators check every result for finiteness, so a NaN is always reported,
never silently kept.

Compile cache (``docs/performance.md``, "The compile cache"): numba checks a
cached function against its *own* source file only, but a kernel compiles
the kernels it calls into itself, so an edit of ``wmr.py`` would leave the
cache of a kernel in another file silently stale. Every cached function of
this package is therefore stored in ONE directory per package content,
:func:`cache_dir`, named after :func:`package_stamp` (a digest of all
package sources): an edited package gets a new, empty directory, and no
directory ever holds code compiled from other sources. The directory is the
first writable of ``$NUMBA_CACHE_DIR``, the package's ``__pycache__`` and
the per-user cache directory; with none, kernels run uncached after one
:class:`CompileCacheWarning`.
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
import re
import shutil
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numba
from numba import njit
from numba.core import event

__all__ = ["kernel", "wrap_angle", "package_stamp", "cache_dir", "announce_compile",
           "on_first_compile", "CACHE", "CompileCacheWarning"]

_PACKAGE = Path(__file__).resolve().parent

#: Name of a cache directory: ``nhcontrol-<version>-<16 hex of the stamp>``.
_DIR_NAME = re.compile(r"nhcontrol-[A-Za-z0-9.+_-]+-[0-9a-f]{16}\Z")
#: A sibling cache directory (another package content) unused this long is removed.
_PRUNE_AFTER = 24 * 3600.0
#: Numba's files go to ``cache_dir() / _KERNELS / <source dir relative to the package>``.
_KERNELS = "kernels"


class CompileCacheWarning(RuntimeWarning):
    """The compile cache is off (or not where asked): kernels compile in every process."""


def _source_relpath(path, package: Path | None = None) -> Path | None:
    """``path`` relative to the package if it is a package source, else None.

    Files under a ``__pycache__`` are not sources: the cache directory (and
    the generated modules written into it) may live there.
    """
    package = _PACKAGE if package is None else package
    try:
        rel = Path(path).resolve().relative_to(package)
    except (ValueError, OSError, RuntimeError):
        return None
    return None if "__pycache__" in rel.parts else rel


@functools.lru_cache(maxsize=1)
def package_stamp() -> str:
    """SHA-256 of every ``.py`` source of the package (path and content)."""
    return _stamp_of(_PACKAGE)


def _stamp_of(package: Path) -> str:
    digest = hashlib.sha256()
    for path in sorted(package.rglob("*.py")):
        rel = path.relative_to(package)
        if "__pycache__" in rel.parts:
            continue
        data = path.read_bytes()
        digest.update(f"{rel.as_posix()}\0{len(data)}\0".encode())
        digest.update(data)
    return digest.hexdigest()


def _version() -> str:
    """``__version__`` as written in this tree's ``__init__.py`` (no import: it runs first)."""
    try:
        text = (_PACKAGE / "__init__.py").read_text(encoding="utf-8")
    except OSError:
        text = ""
    m = re.search(r"""^__version__\s*=\s*["']([^"']+)["']""", text, re.M)
    return re.sub(r"[^A-Za-z0-9.+_-]", "_", m.group(1)) if m else "0"


def _user_cache_base(environ=os.environ, platform: str = sys.platform) -> Path | None:
    """Per-user cache base: ``$XDG_CACHE_HOME`` or ``~/.cache`` (Windows, macOS: theirs)."""
    home = environ.get("HOME") or environ.get("USERPROFILE")
    try:
        home = Path(home) if home else Path.home()
    except (RuntimeError, KeyError):
        home = None
    if platform == "win32":
        root = environ.get("LOCALAPPDATA")
        root = Path(root) if root else (home / "AppData" / "Local" if home else None)
    elif platform == "darwin":
        root = home / "Library" / "Caches" if home else None
    else:
        xdg = environ.get("XDG_CACHE_HOME", "")
        root = Path(xdg) if os.path.isabs(xdg) else (home / ".cache" if home else None)
    return root / "nhcontrol" if root is not None else None


def _writable(path: Path) -> OSError | None:
    """Create ``path`` if needed and prove it writable; the error if not."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()
    except OSError as exc:
        return exc
    return None


def _prune(chosen: Path, now: float | None = None) -> None:
    """Mark ``chosen`` used; remove sibling cache directories unused for a day.

    Only names of the form ``nhcontrol-<version>-<16 hex>`` are touched. A
    directory is "used" when a process selects it at import.
    """
    now = time.time() if now is None else now
    try:
        os.utime(chosen)
        siblings = list(chosen.parent.iterdir())
    except OSError:
        return
    for entry in siblings:
        try:
            if (entry.name == chosen.name or not _DIR_NAME.match(entry.name)
                    or entry.is_symlink() or not entry.is_dir()
                    or now - entry.stat().st_mtime <= _PRUNE_AFTER):
                continue
        except OSError:
            continue
        shutil.rmtree(entry, ignore_errors=True)


def _choose_cache_dir(name: str, numba_cache_dir: str | None, package: Path,
                      user_base: Path | None) -> tuple[Path | None, list[str]]:
    """The cache directory ``<base>/<name>`` for the first usable base, and notes.

    Bases, in order: ``NUMBA_CACHE_DIR`` if set, the package's
    ``__pycache__``, the per-user cache base. The notes say why a base was
    passed over (``NUMBA_CACHE_DIR`` set but not writable, or every base).
    """
    notes = []
    candidates = []
    if numba_cache_dir:
        candidates.append(("NUMBA_CACHE_DIR", Path(numba_cache_dir).absolute()))
    if package.is_dir():
        candidates.append(("package __pycache__", package / "__pycache__"))
    if user_base is not None:
        candidates.append(("user cache", user_base))
    for label, base in candidates:
        path = base / name
        err = _writable(path)
        if err is None:
            return path, notes
        notes.append(f"{label} {path}: {err.strerror or err}")
    return None, notes


# --- the numba hook -----------------------------------------------------------
# Numba picks a cache locator per function from ``CacheImpl._locator_classes``
# (private; tests/test_kernel_cache.py checks that it still does). Ours claims
# the package's sources only and points them at cache_dir(); everything else
# keeps numba's own locators.

def _locator_class():
    from numba.core import caching
    base = getattr(caching, "CacheLocator", None) or caching._CacheLocator

    class _PackageLocator(base):
        """Package sources: cached in ``cache_dir()/kernels/<dir>``, stamped with the package."""

        def __init__(self, py_func, py_file, rel_dir):
            self._py_file = py_file  # numba's CacheImpl reads it (warnings)
            self._lineno = py_func.__code__.co_firstlineno
            self._cache_path = os.path.join(_CACHE_DIR, _KERNELS, *rel_dir.parts)

        def get_cache_path(self):
            return self._cache_path

        def get_source_stamp(self):
            return _STAMP  # the sources cache_dir() is named after

        def get_disambiguator(self):
            return str(self._lineno)

        @classmethod
        def from_function(cls, py_func, py_file):
            if _CACHE_DIR is None:
                return None
            rel = _source_relpath(py_file)
            if rel is None:
                return None  # not ours: numba's own locators decide
            self = cls(py_func, py_file, rel.parent)
            try:
                self.ensure_cache_path()
            except OSError:
                pass  # never hand a package file to a per-file locator: a failed save says why
            return self

    _PackageLocator.__module__ = __name__
    return _PackageLocator


def _install_locator() -> str | None:
    """Put the package locator first in numba's list; a reason if impossible."""
    try:
        from numba.core import caching
        impl = getattr(caching, "CacheImpl", None) or caching._CacheImpl
        classes = impl._locator_classes
        locator = _locator_class()
    except (ImportError, AttributeError) as exc:
        return f"numba {numba.__version__} has no cache locator hook ({exc})"
    if not isinstance(classes, list):
        return f"numba {numba.__version__}: CacheImpl._locator_classes is not a list"
    classes[:] = [c for c in classes
                  if not (c.__name__ == "_PackageLocator" and c.__module__ == __name__)]
    classes.insert(0, locator)
    return None


def _probe():
    """A package function: the locator numba picks for it must be ours."""


def _self_check() -> str | None:
    """None if numba caches a package function in cache_dir(), else why not."""
    try:
        from numba.core.caching import FunctionCache
        path = FunctionCache(_probe).cache_path
    except Exception as exc:  # noqa: BLE001 - any failure means: do not cache
        return f"numba {numba.__version__} found no cache for package functions ({exc})"
    if Path(path) != _CACHE_DIR / _KERNELS:
        return (f"numba {numba.__version__} caches package functions in {path}, "
                f"not {_CACHE_DIR / _KERNELS} (its locator hook changed)")
    return None


def _setup() -> tuple[Path | None, str | None]:
    if not _PACKAGE.is_dir():  # e.g. a zip: no sources to stamp, so nothing may be cached
        return None, (f"nhcontrol: the package {_PACKAGE} is not a directory, its sources "
                      "cannot be stamped; kernels run uncached and compile in every process.")
    name = f"nhcontrol-{_version()}-{_STAMP[:16]}"
    numba_dir = os.environ.get("NUMBA_CACHE_DIR") or getattr(numba.config, "CACHE_DIR", "")
    chosen, notes = _choose_cache_dir(name, numba_dir, _PACKAGE, _user_cache_base())
    if chosen is None:
        return None, ("nhcontrol: no writable directory for the compile cache ("
                      + "; ".join(notes)
                      + "); kernels run uncached and compile in every process. "
                      "Set NUMBA_CACHE_DIR to a writable directory to cache them.")
    global _CACHE_DIR
    _CACHE_DIR = chosen
    problem = _install_locator() or _self_check()
    if problem:
        _CACHE_DIR = None
        return None, f"nhcontrol: compile cache off: {problem}; kernels run uncached."
    _prune(chosen)
    if numba_dir and notes:
        return chosen, (f"nhcontrol: NUMBA_CACHE_DIR is not writable ({notes[0]}); "
                        f"the compile cache is in {chosen}")
    return chosen, None


_STAMP = package_stamp()
_CACHE_DIR: Path | None = None
_CACHE_DIR, _message = _setup()
if _message:
    warnings.warn(_message, CompileCacheWarning, stacklevel=2)
del _message

#: True when package kernels are cached (in :func:`cache_dir`); pass as ``njit(cache=CACHE)``.
CACHE = _CACHE_DIR is not None


def cache_dir() -> Path | None:
    """The compile cache directory of this package content, or None (uncached).

    Writable (checked at import) whenever it is not None. It is specific to
    the package's sources (:func:`package_stamp`), so anything derived from
    them may be stored in it without further invalidation; it may be removed
    after a day without use, so create subdirectories with ``exist_ok``.
    """
    return _CACHE_DIR


kernel = njit(cache=CACHE, error_model="numpy")


@kernel
def wrap_angle(a):
    """Angle wrapped to (−π, π] (heading errors, innovations)."""
    return a - 2.0 * math.pi * math.ceil((a - math.pi) / (2.0 * math.pi))


_ANNOUNCED = []
_FIRST_COMPILE_HOOKS = []


def on_first_compile(hook) -> None:
    """Call ``hook()`` when this process starts its first compilation (see :func:`announce_compile`).

    :mod:`nhcontrol.fast.ahead` starts compiling the integrator there. A hook
    that raises is ignored: what it speeds up happens anyway.
    """
    _FIRST_COMPILE_HOOKS.append(hook)


def announce_compile() -> None:
    """Say once per process that kernels are being compiled (the first run waits for it)."""
    if not _ANNOUNCED:
        _ANNOUNCED.append(True)
        print("nhcontrol: compiling kernels for the fast path (once; cached)",
              file=sys.stderr, flush=True)
        for hook in _FIRST_COMPILE_HOOKS:
            try:
                hook()
            except Exception:  # noqa: BLE001 - an optimization must not break compiling
                pass


class _CompileNotice(event.Listener):
    """numba's event API: a compilation of one of ours starts (a cache load is no event)."""

    def on_start(self, ev):
        func = getattr(ev.data.get("dispatcher"), "py_func", None)
        # (a jitclass's property functions have __module__ None)
        if (getattr(func, "__module__", None) or "").startswith("nhcontrol"):  # + loop modules
            announce_compile()

    def on_end(self, ev):
        pass


event.register("numba:compile", _CompileNotice())
