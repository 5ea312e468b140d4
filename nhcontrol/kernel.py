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
the per-user cache directory that no other user can write (it is created
0700); with none, kernels run uncached after one :class:`CompileCacheWarning`.

A kernel outside the package decorated with :func:`kernel` is cached there
too, stamped with the code it reaches (:func:`sources_digest`). In that
directory every numba index and data file starts with a SHA-256 of its
bytes, checked before numba unpickles it; an entry that fails to load is
removed and compiled again, with one warning.
"""

from __future__ import annotations

import functools
import hashlib
import io
import math
import os
import pickle
import re
import shutil
import stat
import sys
import tempfile
import threading
import time
import types
import warnings
import weakref
from pathlib import Path
from typing import NamedTuple

import numba
import numpy as np
from numba import njit
from numba.core import event
from numba.core.dispatcher import Dispatcher

__all__ = ["kernel", "wrap_angle", "package_stamp", "sources_digest", "cache_dir",
           "announce_compile", "on_first_compile", "CACHE", "CompileCacheWarning"]

_PACKAGE = Path(__file__).resolve().parent

#: Name of a cache directory: ``nhcontrol-<version>-<16 hex of the stamp>``.
_DIR_NAME = re.compile(r"nhcontrol-[A-Za-z0-9.+_-]+-[0-9a-f]{16}\Z")
#: A sibling cache directory (another package content) unused this long is removed.
_PRUNE_AFTER = 24 * 3600.0
#: Numba's files go to ``cache_dir() / _KERNELS / <source dir relative to the package>``.
_KERNELS = "kernels"
#: Generated modules (:mod:`nhcontrol.fast.compile`); numba's files in its ``__pycache__``.
_LOOPS = "loops"
#: Kernels outside the package: ``cache_dir() / _PLUGINS / <dir name>_<hash of its path>``.
_PLUGINS = "plugins"


class CompileCacheWarning(RuntimeWarning):
    """The compile cache is off, not where asked, or had an unreadable file (compiled again)."""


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
    """Create ``path`` (and its parent) private if needed, prove it writable; the error if not."""
    try:
        path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        path.mkdir(mode=0o700, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()
    except OSError as exc:
        return exc
    return None


def _unsafe(path: Path) -> str | None:
    """Why another user could change what is in the cache directory ``path``; None if no one can.

    Numba's files are pickles: whoever writes them runs code in this
    process. ``path`` must be this user's, its parent this user's or root's,
    and neither writable by others, nor by a group other than the user's
    private one, except a sticky parent (like ``/tmp``). Without POSIX owners
    (Windows), not checked.
    """
    if not hasattr(os, "getuid"):
        return None
    uid = os.getuid()
    for where, owners in ((path, {uid}), (path.parent, {uid, 0})):
        try:
            st = where.stat()
        except OSError as exc:
            return f"{where}: {exc.strerror or exc}"
        if where != path and st.st_mode & stat.S_ISVTX:
            continue
        if st.st_uid not in owners:
            return f"{where} belongs to uid {st.st_uid}"
        if st.st_mode & stat.S_IWOTH or (st.st_mode & stat.S_IWGRP
                                          and not _private_group(st.st_gid)):
            return f"{where} is writable by other users (mode {stat.S_IMODE(st.st_mode):o})"
    return None


def _private_group(gid: int) -> bool:
    """``gid`` is this user's own group, with no other members (a user private group, whose
    umask 002 makes every folder group-writable)."""
    if gid != os.getgid():
        return False
    try:
        import grp
        import pwd
        return set(grp.getgrgid(gid).gr_mem) <= {pwd.getpwuid(os.getuid()).pw_name}
    except (ImportError, KeyError):
        return False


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


class _Note(NamedTuple):
    """Why a candidate directory was passed over; ``unsafe``: others could write it."""

    text: str
    unsafe: bool = False


def _choose_cache_dir(name: str, numba_cache_dir: str | None, package: Path,
                      user_base: Path | None) -> tuple[Path | None, list[_Note]]:
    """The cache directory ``<base>/<name>`` for the first usable base, and notes.

    Bases, in order: ``NUMBA_CACHE_DIR`` if set, the package's
    ``__pycache__``, the per-user cache base. A base is usable when
    ``<base>/<name>`` is writable and no other user can write it
    (:func:`_unsafe`). The notes say why a base was passed over.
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
        if err is not None:
            notes.append(_Note(f"{label} {path}: {err.strerror or err}"))
            continue
        why = _unsafe(path)
        if why is not None:
            notes.append(_Note(f"{label} {path}: {why}", unsafe=True))
            continue
        return path, notes
    return None, notes


def _choice_message(chosen: Path | None, notes: list[_Note], numba_dir: str | None) -> str | None:
    """The one warning about the choice of :func:`_choose_cache_dir`, or None."""
    if chosen is None:
        return ("nhcontrol: no writable directory for the compile cache ("
                + "; ".join(n.text for n in notes)
                + "); kernels run uncached and compile in every process. "
                "Set NUMBA_CACHE_DIR to a writable directory to cache them.")
    unsafe = [n.text for n in notes if n.unsafe]
    if unsafe:
        return ("nhcontrol: a compile cache other users can write is not used ("
                + "; ".join(unsafe) + f"); the compile cache is in {chosen}")
    if numba_dir and notes:
        return (f"nhcontrol: NUMBA_CACHE_DIR is not writable ({notes[0].text}); "
                f"the compile cache is in {chosen}")
    return None


# --- what a kernel reaches ----------------------------------------------------

#: Modules whose functions numba implements itself (their Python code is never compiled).
_NUMBA_PROVIDED = frozenset({"numpy", "numba", "llvmlite", "math", "cmath", "operator",
                             "builtins", "ctypes", "cffi"})
_CONSTANT = (bool, int, float, complex, str, bytes, type(None))
_REACHED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_FILE_TOKENS: dict = {}


def sources_digest(functions) -> str:
    """SHA-256 of the code that the numba ``functions`` can call, outside the package.

    Reached, transitively: each function's source file, the numba and Python
    functions its code names (globals, attributes of modules it names,
    closure cells) and the plain constants it reads (numba freezes them).
    The package's own files are left out (they are in :func:`package_stamp`),
    and so are the functions of numpy, math and numba (numba implements
    those). Memoized per function: one walk per process.
    """
    tokens = set()
    for fn in functions:
        py = getattr(fn, "py_func", fn)
        if py not in _REACHED:
            _REACHED[py] = _walk(py)
        tokens |= _REACHED[py]
    return hashlib.sha256("\0".join(sorted(tokens)).encode()).hexdigest()


def _walk(root: types.FunctionType) -> frozenset:
    tokens, seen, todo = set(), set(), [root]
    while todo:
        fn = todo.pop()
        if id(fn) in seen:
            continue
        seen.add(id(fn))
        tokens.add(_file_token(fn.__code__.co_filename))
        names, codes = set(), [fn.__code__]
        while codes:
            code = codes.pop()
            names.update(code.co_names)
            codes += [c for c in code.co_consts if isinstance(c, types.CodeType)]
        values = [(n, fn.__globals__[n]) for n in names if n in fn.__globals__]
        for cell in fn.__closure__ or ():
            try:
                values.append(("<cell>", cell.cell_contents))
            except ValueError:  # an empty cell
                pass
        modules = set()
        while values:
            name, value = values.pop()
            py = value.py_func if isinstance(value, Dispatcher) else value
            if isinstance(py, types.FunctionType):
                if _top(py.__module__) not in _NUMBA_PROVIDED:
                    todo.append(py)
            elif isinstance(value, types.ModuleType):
                if id(value) not in modules and _top(value.__name__) not in _NUMBA_PROVIDED:
                    modules.add(id(value))
                    values += [(n, value.__dict__[n]) for n in names if n in value.__dict__]
            else:
                tokens.add(_value_token(name, value))
    tokens.discard(None)
    return frozenset(tokens)


def _top(module: str | None) -> str:
    return (module or "").partition(".")[0]


def _file_token(path: str) -> str | None:
    """``file <sha256>`` of a source outside the package; None for the package's, or no file."""
    if path not in _FILE_TOKENS:
        token = None
        if _source_relpath(path) is None:
            try:
                token = "file " + hashlib.sha256(Path(path).read_bytes()).hexdigest()
            except OSError:  # no such file (exec'd code): nothing to hash
                pass
        _FILE_TOKENS[path] = token
    return _FILE_TOKENS[path]


def _value_token(name: str, value) -> str | None:
    if isinstance(value, _CONSTANT) or (isinstance(value, tuple)
                                        and all(isinstance(v, _CONSTANT) for v in value)):
        return f"value {name}={value!r}"
    if isinstance(value, np.ndarray):
        data = hashlib.sha256(np.ascontiguousarray(value).tobytes()).hexdigest()
        return f"value {name}=array {value.dtype} {value.shape} {data}"
    return None


# --- the numba hook -----------------------------------------------------------
# Numba picks a cache locator per function from ``CacheImpl._locator_classes``
# and reads and writes its files through ``IndexDataCacheFile`` (private;
# tests/test_kernel_cache.py checks that it still does). Ours claims the
# package's sources, the generated modules in cache_dir()/loops and kernels
# decorated with :func:`kernel`, and points them at cache_dir(); everything
# else keeps numba's own locators and files.

_DECORATING = threading.local()  # .fn: the function kernel() is decorating


class _LazyStamp:
    """A kernel's stamp outside the package: the package and the code it reaches.

    Computed at its first load or save, when its module is complete.
    """

    def __init__(self, py_func):
        self.py_func = py_func

    def __call__(self):
        return (_STAMP, sources_digest([self.py_func]))


def _locator_class():
    from numba.core import caching
    base = getattr(caching, "CacheLocator", None) or caching._CacheLocator

    class _PackageLocator(base):
        """Our functions: cached in ``cache_dir()/<where>``, stamped with the package."""

        def __init__(self, py_func, py_file, where, stamp=None):
            self._py_file = py_file  # numba's CacheImpl reads it (warnings)
            self._lineno = py_func.__code__.co_firstlineno
            self._cache_path = os.path.join(_CACHE_DIR, *where)
            self._stamp = _STAMP if stamp is None else stamp

        def get_cache_path(self):
            return self._cache_path

        def get_source_stamp(self):
            return self._stamp  # the sources cache_dir() is named after (and more: _LazyStamp)

        def get_disambiguator(self):
            return str(self._lineno)

        @classmethod
        def from_function(cls, py_func, py_file):
            if _CACHE_DIR is None:
                return None
            rel = _source_relpath(py_file)
            if rel is not None:
                self = cls(py_func, py_file, (_KERNELS, *rel.parent.parts))
            elif os.path.dirname(os.path.abspath(py_file)) == str(_CACHE_DIR / _LOOPS):
                # a generated module, named after the digest of all it runs
                self = cls(py_func, py_file, (_LOOPS, "__pycache__"))
            elif getattr(_DECORATING, "fn", None) is py_func and os.path.isfile(py_file):
                self = cls(py_func, py_file, (_PLUGINS, cls.get_suitable_cache_subpath(py_file)),
                           _LazyStamp(py_func))
            else:
                return None  # not ours: numba's own locators decide
            try:
                self.ensure_cache_path()
            except OSError:
                pass  # never hand our file to a per-file locator: a failed save says why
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


#: Start of every numba file in cache_dir(); the SHA-256 of the rest follows.
_SUM_TAG = b"nhcontrol-sha256\n"


class _Unreadable(Exception):
    """A cache file whose bytes do not match their SHA-256."""


def _read_summed(path) -> bytes:
    with open(path, "rb") as f:
        blob = f.read()
    n = len(_SUM_TAG)
    body = blob[n + 32:]
    if blob[:n] != _SUM_TAG or hashlib.sha256(body).digest() != blob[n:n + 32]:
        raise _Unreadable(path)
    return body


def _in_cache_dir(path) -> bool:
    return _CACHE_DIR is not None and Path(path).is_relative_to(_CACHE_DIR)


def _file_class(base):
    """numba's ``IndexDataCacheFile``; in cache_dir(), each file carries its SHA-256."""

    class _CheckedFile(base):
        """Index and data files as numba writes them, after :data:`_SUM_TAG` and a SHA-256."""

        def __init__(self, cache_path, filename_base, source_stamp):
            super().__init__(cache_path, filename_base, source_stamp)
            self._checked = _in_cache_dir(cache_path)
            self.last_read = self._index_path  # what a failure to load is blamed on

        def _stamp(self):
            if isinstance(self._source_stamp, _LazyStamp):
                self._source_stamp = self._source_stamp()
            return self._source_stamp

        def _load_index(self):
            self._stamp()
            if not self._checked:
                return super()._load_index()
            self.last_read = self._index_path
            try:
                stream = io.BytesIO(_read_summed(self._index_path))
            except FileNotFoundError:
                return {}
            if pickle.load(stream) != self._version:
                return {}  # another numba's (numba does not unpickle the rest either)
            stamp, overloads = pickle.loads(stream.read())
            return overloads if stamp == self._stamp() else {}

        def _save_index(self, overloads):
            self._stamp()
            if not self._checked:
                return super()._save_index(overloads)
            self._write_summed(self._index_path, pickle.dumps(self._version, protocol=-1)
                               + self._dump((self._stamp(), overloads)))

        def _load_data(self, name):
            if not self._checked:
                return super()._load_data(name)
            self.last_read = self._data_path(name)
            return pickle.loads(_read_summed(self.last_read))

        def _save_data(self, name, data):
            if not self._checked:
                return super()._save_data(name, data)
            self._write_summed(self._data_path(name), self._dump(data))

        def _write_summed(self, path, payload):
            with self._open_for_write(path) as f:
                f.write(_SUM_TAG + hashlib.sha256(payload).digest() + payload)

    _CheckedFile.__module__ = __name__
    _CheckedFile.numba_class = base
    return _CheckedFile


def _discard(cache_file, exc: Exception, saving: bool) -> None:
    """Remove a function's index and data files after ``exc``, with one warning."""
    name = cache_file._index_name[:-len(".nbi")]
    data = re.compile(re.escape(name) + r"\.\d+\.nbc\Z")
    try:
        files = [f for f in os.listdir(cache_file._cache_path) if data.match(f)]
    except OSError:
        files = []
    for f in [cache_file._index_name, *files]:
        try:
            os.unlink(os.path.join(cache_file._cache_path, f))
        except OSError:
            pass
    why = ("its SHA-256 does not match" if isinstance(exc, _Unreadable) else
           f"{type(exc).__name__}: {(str(exc).splitlines() or [''])[0][:200]}")
    if saving:
        message = (f"nhcontrol: could not save {name} to the compile cache ({why}); "
                   "it is compiled in this process only")
    else:
        message = (f"nhcontrol: compile cache file {cache_file.last_read} is damaged ({why}); "
                   "removed, compiling again")
    warnings.warn(message, CompileCacheWarning, stacklevel=3)


def _guarded(method, saving: bool):
    """``Cache.load_overload`` or ``save_overload``: a failure in cache_dir() discards."""
    if getattr(method, "nhcontrol", False):  # this module imported again
        method = method.__wrapped__

    @functools.wraps(method)
    def guarded(self, sig, arg):
        cache_file = getattr(self, "_cache_file", None)
        if not getattr(cache_file, "_checked", False):
            return method(self, sig, arg)
        try:
            return method(self, sig, arg)
        except Exception as exc:  # noqa: BLE001 - a cache file may hold anything: never fatal
            _discard(cache_file, exc, saving)
            return None  # loading: numba compiles (and saves) it; saving: it stays in memory

    guarded.nhcontrol = True
    return guarded


def _install_checks() -> str | None:
    """Checked cache files and guarded loads in numba; a reason if impossible."""
    try:
        from numba.core import caching
        base = caching.IndexDataCacheFile
        base = getattr(base, "numba_class", base)
        for name in ("_load_index", "_save_index", "_load_data", "_save_data", "_dump",
                     "_data_path", "_open_for_write"):
            getattr(base, name)
        if "IndexDataCacheFile" not in caching.Cache.__init__.__code__.co_names:
            return f"numba {numba.__version__}: Cache no longer makes an IndexDataCacheFile"
        caching.IndexDataCacheFile = _file_class(base)
        caching.Cache.load_overload = _guarded(caching.Cache.load_overload, saving=False)
        caching.Cache.save_overload = _guarded(caching.Cache.save_overload, saving=True)
    except (ImportError, AttributeError) as exc:
        return f"numba {numba.__version__} has no cache file hook ({exc})"
    return None


def _probe():
    """A package function: the locator numba picks for it must be ours."""


def _self_check() -> str | None:
    """None if numba caches a package function in cache_dir(), checked, else why not."""
    try:
        from numba.core.caching import FunctionCache
        cache = FunctionCache(_probe)
        path = cache.cache_path
        checked = (getattr(cache._cache_file, "_checked", False)
                   and getattr(FunctionCache.load_overload, "nhcontrol", False)
                   and getattr(FunctionCache.save_overload, "nhcontrol", False))
    except Exception as exc:  # noqa: BLE001 - any failure means: do not cache
        return f"numba {numba.__version__} found no cache for package functions ({exc})"
    if Path(path) != _CACHE_DIR / _KERNELS:
        return (f"numba {numba.__version__} caches package functions in {path}, "
                f"not {_CACHE_DIR / _KERNELS} (its locator hook changed)")
    if not checked:
        return f"numba {numba.__version__} does not read its cache files through our checks"
    return None


def _setup() -> tuple[Path | None, str | None]:
    if not _PACKAGE.is_dir():  # e.g. a zip: no sources to stamp, so nothing may be cached
        return None, (f"nhcontrol: the package {_PACKAGE} is not a directory, its sources "
                      "cannot be stamped; kernels run uncached and compile in every process.")
    name = f"nhcontrol-{_version()}-{_STAMP[:16]}"
    numba_dir = os.environ.get("NUMBA_CACHE_DIR") or getattr(numba.config, "CACHE_DIR", "")
    chosen, notes = _choose_cache_dir(name, numba_dir, _PACKAGE, _user_cache_base())
    message = _choice_message(chosen, notes, numba_dir)
    if chosen is None:
        return None, message
    global _CACHE_DIR
    _CACHE_DIR = chosen
    problem = _install_locator() or _install_checks() or _self_check()
    if problem:
        _CACHE_DIR = None
        return None, f"nhcontrol: compile cache off: {problem}; kernels run uncached."
    _prune(chosen)
    return chosen, message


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

    Writable and this user's own (checked at import) whenever it is not
    None. It is specific to the package's sources (:func:`package_stamp`),
    so anything derived from them may be stored in it without further
    invalidation; it may be removed after a day without use, so create
    subdirectories with ``exist_ok``.
    """
    return _CACHE_DIR


_jit = njit(cache=CACHE, error_model="numpy")


def kernel(fn):
    """``numba.njit(cache=CACHE, error_model="numpy")``: a model kernel, cached in cache_dir().

    Outside the package too: such a kernel is stamped with the package and
    the code it reaches (:func:`sources_digest`), so an edit of a module it
    calls compiles it again.
    """
    _DECORATING.fn = fn
    try:
        return _jit(fn)
    finally:
        _DECORATING.fn = None


@kernel
def wrap_angle(a):
    """Angle wrapped to (−π, π] (heading errors, innovations)."""
    return a - 2.0 * math.pi * math.ceil((a - math.pi) / (2.0 * math.pi))


_ANNOUNCED = []
_FIRST_COMPILE_HOOKS = []


def on_first_compile(hook) -> None:
    """Call ``hook()`` when this process starts its first compilation
    (see :func:`announce_compile`).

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


#: Python frames numba's SSA pass may need while it compiles a loop's long straight-line
#: functions: it recurses once per definition of a variable, past the default limit of
#: 1000 for a robot preset's sampled loop (motor, pose sensor, delay, discrete observer).
COMPILE_RECURSION = 20000


class _CompileNotice(event.Listener):
    """numba's event API: a compilation of one of ours starts (a cache load is no event).

    While numba compiles, the recursion limit is at least :data:`COMPILE_RECURSION`
    (restored when the outermost compilation ends).
    """

    def __init__(self):
        self._depth, self._limit = 0, None

    def on_start(self, ev):
        if self._depth == 0:
            self._limit = sys.getrecursionlimit()
            sys.setrecursionlimit(max(self._limit, COMPILE_RECURSION))
        self._depth += 1
        func = getattr(ev.data.get("dispatcher"), "py_func", None)
        # (a jitclass's property functions have __module__ None)
        if (getattr(func, "__module__", None) or "").startswith("nhcontrol"):  # + loop modules
            announce_compile()

    def on_end(self, ev):
        self._depth -= 1
        if self._depth == 0 and self._limit is not None:
            sys.setrecursionlimit(self._limit)


event.register("numba:compile", _CompileNotice())
