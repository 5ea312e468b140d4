"""The integrator compiled ahead, in a helper process, while a first run compiles its loop.

A first compiled run spends about half of its compile time on the integrator
(:mod:`nhcontrol.fast.bdf`: the same code for every loop) and the other half
on the loop's own kernels, and numba compiles one function at a time in a
process. So when a process starts its first compilation and the cache does
not hold the integrator, :func:`compile_ahead` starts a helper process that
compiles the integrator into the same cache on another core;
:func:`nhcontrol.fast.bdf.integrator` waits for it (:func:`wait`) and then
loads the result from the cache.

- One helper per cache at a time: the helper holds a lock file with its PID,
  taken before it imports anything; a lock whose process is gone is stale.
- A helper that fails or is killed costs only its time: the waiting process
  then compiles the integrator itself, as it would without a helper.
- With one core, caching off, or in the helper itself, nothing starts.
- The helper imports ``nhcontrol.kernel`` as every process does, so it
  writes into the same private, checked cache (``docs/performance.md``,
  "The compile cache"); its lock file is the user's own (0600).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from .. import kernel

__all__ = ["compile_ahead", "wait", "HELPER_ENV"]

#: Set in the helper's environment: a helper never starts a helper.
HELPER_ENV = "NHCONTROL_COMPILING_AHEAD"
_LOCK_NAME = "integrator.compiling"
_FRESH = 60.0  # [s] an empty lock younger than this is being written, not stale

# The helper takes the lock before it imports anything, so a second helper started
# meanwhile exits at once; it imports the integrator without the packages' __init__
# (python-control and the rest take seconds; bdf needs numba and nhcontrol.kernel only).
_HELPER = """\
import os, sys, types
lock, package = sys.argv[1], sys.argv[2]
try:
    fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600)
except OSError:
    sys.exit(0)
try:
    os.write(fd, str(os.getpid()).encode())
    os.close(fd)
    for name, path in (("nhcontrol", package), ("nhcontrol.fast", os.path.join(package, "fast"))):
        sys.modules[name] = types.ModuleType(name)
        sys.modules[name].__path__ = [path]
    from nhcontrol.fast import bdf
    bdf.integrator()
finally:
    os.unlink(lock)
"""

_STARTED: list = []  # this process's helper (at most one, ever)


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _cached(functions) -> bool:
    """Whether the cache has an index for each of ``functions`` (numba's files; False if unsure)."""
    try:
        return all(os.path.exists(f._cache._cache_file._index_path) for f in functions)
    except AttributeError:  # uncached dispatchers, or numba's internals moved
        return False


def _held(lock: Path) -> bool:
    """Whether a live helper holds ``lock``; a stale lock is removed."""
    try:
        text = lock.read_text()
        age = time.time() - lock.stat().st_mtime
    except OSError:  # no lock
        return False
    if os.name == "nt":  # os.kill(pid, 0) would end the process there: go by age
        if age < 10 * _FRESH:
            return True
    elif not text:
        if age < _FRESH:
            return True
    else:
        try:
            os.kill(int(text), 0)
            return True
        except PermissionError:  # alive, someone else's
            return True
        except (ProcessLookupError, ValueError):
            pass
    try:
        lock.unlink()
    except OSError:
        pass
    return False


def compile_ahead(functions) -> subprocess.Popen | None:
    """Start the helper unless the cache holds ``functions`` or it cannot help.

    Parameters
    ----------
    functions : sequence of numba dispatchers
        What the helper compiles (the integrator's ``start`` and ``advance``);
        it starts only if the cache lacks one of them.

    Returns
    -------
    subprocess.Popen or None
        The helper, or None if none was started.
    """
    where = kernel.cache_dir()
    if (_STARTED or where is None or os.environ.get(HELPER_ENV) or _cores() < 2
            or any(f.signatures for f in functions) or _cached(functions)):
        return None
    lock = where / _LOCK_NAME
    if _held(lock):
        return None
    package = str(Path(__file__).resolve().parents[1])  # this copy of nhcontrol
    helper = subprocess.Popen([sys.executable, "-c", _HELPER, str(lock), package],
                              env={**os.environ, HELPER_ENV: "1"}, stdin=subprocess.DEVNULL,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _STARTED.append(helper)
    return helper


def wait() -> None:
    """Wait for this process's helper, if it started one: its results are then in the cache."""
    for helper in _STARTED:
        helper.wait()
