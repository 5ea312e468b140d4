"""The integrator compiled ahead in a helper process (nhcontrol.fast.ahead), without compiling it.

The helper script runs for real on a stand-in package whose ``fast/bdf.py``
only records the call, so no test takes more than a fraction of a second;
what the helper saves on a real first run is measured by
``python benchmarks/bench.py --cold``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from types import SimpleNamespace

import pytest

from nhcontrol import kernel
from nhcontrol.fast import ahead


def _dispatcher(index_path, compiled=False):
    """What compile_ahead reads of a numba dispatcher: signatures and the cache index's path."""
    return SimpleNamespace(signatures=[object()] if compiled else [],
                           _cache=SimpleNamespace(_cache_file=SimpleNamespace(
                               _index_path=str(index_path))))


@pytest.fixture
def fresh(monkeypatch, tmp_path):
    """A process that started no helper, a cache directory of its own, two cores."""
    started = []

    class Popen:
        def __init__(self, args, **kwargs):
            self.args, self.kwargs, self.waited = args, kwargs, 0
            started.append(self)

        def wait(self):
            self.waited += 1
            return 0

    monkeypatch.setattr(ahead, "_STARTED", [])
    monkeypatch.setattr(ahead.subprocess, "Popen", Popen)
    monkeypatch.setattr(ahead, "_cores", lambda: 2)
    monkeypatch.setattr(kernel, "cache_dir", lambda: tmp_path)
    monkeypatch.delenv(ahead.HELPER_ENV, raising=False)
    return SimpleNamespace(started=started, cache=tmp_path,
                           functions=[_dispatcher(tmp_path / "start.nbi"),
                                      _dispatcher(tmp_path / "advance.nbi")])


def test_starts_one_helper_when_the_cache_lacks_the_integrator(fresh):
    helper = ahead.compile_ahead(fresh.functions)
    assert fresh.started == [helper]
    assert helper.args[:2] == [sys.executable, "-c"]
    assert helper.args[3] == str(fresh.cache / "integrator.compiling")  # the lock
    assert helper.kwargs["env"][ahead.HELPER_ENV] == "1"  # a helper starts no helper
    assert ahead.compile_ahead(fresh.functions) is None  # one per process, ever
    ahead.wait()
    ahead.wait()
    assert helper.waited == 2


@pytest.mark.parametrize("why", ["cached", "compiled", "helper", "one core", "uncached",
                                 "lock held"])
def test_starts_none_when_it_cannot_help(fresh, monkeypatch, why):
    functions = fresh.functions
    if why == "cached":
        for f in functions:
            open(f._cache._cache_file._index_path, "w").close()
    elif why == "compiled":
        functions = [functions[0], _dispatcher(fresh.cache / "advance.nbi", compiled=True)]
    elif why == "helper":
        monkeypatch.setenv(ahead.HELPER_ENV, "1")
    elif why == "one core":
        monkeypatch.setattr(ahead, "_cores", lambda: 1)
    elif why == "uncached":
        monkeypatch.setattr(kernel, "cache_dir", lambda: None)
    else:
        (fresh.cache / "integrator.compiling").write_text(str(os.getpid()))
    assert ahead.compile_ahead(functions) is None
    assert fresh.started == []
    ahead.wait()  # nothing to wait for


def test_a_stale_lock_is_removed_and_a_live_or_fresh_one_kept(tmp_path):
    lock = tmp_path / "integrator.compiling"
    assert not ahead._held(lock)
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()
    lock.write_text(dead)
    assert not ahead._held(lock) and not lock.exists()
    lock.write_text(str(os.getpid()))
    assert ahead._held(lock)
    lock.write_text("")  # a helper between taking the lock and writing its PID
    assert ahead._held(lock)
    old = time.time() - 2 * ahead._FRESH
    os.utime(lock, (old, old))  # ... or one killed in between
    assert not ahead._held(lock) and not lock.exists()


@pytest.fixture
def stand_in(tmp_path):
    """A package whose __init__ must not run and whose bdf.integrator() leaves a mark."""
    pkg = tmp_path / "pkg"
    (pkg / "fast").mkdir(parents=True)
    for init in (pkg / "__init__.py", pkg / "fast" / "__init__.py"):
        init.write_text("raise SystemExit(3)  # the helper skips the packages' __init__\n")
    mark = tmp_path / "compiled"
    (pkg / "fast" / "bdf.py").write_text(
        "import os\n"
        "def integrator():\n"
        f"    assert os.path.exists({str(tmp_path / 'lock')!r})  # held while compiling\n"
        f"    assert os.stat({str(tmp_path / 'lock')!r}).st_mode & 0o077 == 0  # the user's own\n"
        f"    open({str(mark)!r}, 'w').write('yes')\n")
    return SimpleNamespace(pkg=pkg, mark=mark, lock=tmp_path / "lock")


def _run_helper(s):
    return subprocess.run([sys.executable, "-c", ahead._HELPER, str(s.lock), str(s.pkg)],
                          capture_output=True, text=True, timeout=60)


def test_the_helper_compiles_under_the_lock_and_releases_it(stand_in):
    run = _run_helper(stand_in)
    assert run.returncode == 0, run.stderr
    assert stand_in.mark.read_text() == "yes"
    assert not stand_in.lock.exists()


def test_the_helper_leaves_a_held_lock_alone(stand_in):
    stand_in.lock.write_text(str(os.getpid()))
    run = _run_helper(stand_in)
    assert run.returncode == 0, run.stderr
    assert not stand_in.mark.exists()
    assert stand_in.lock.read_text() == str(os.getpid())


def test_first_compile_hooks_run_once_and_may_fail(monkeypatch, capsys):
    calls = []

    def broken():
        calls.append("broken")
        raise RuntimeError("a hook that fails")

    monkeypatch.setattr(kernel, "_ANNOUNCED", [])
    monkeypatch.setattr(kernel, "_FIRST_COMPILE_HOOKS", [])
    kernel.on_first_compile(broken)
    kernel.on_first_compile(lambda: calls.append("ok"))
    kernel.announce_compile()
    kernel.announce_compile()
    assert calls == ["broken", "ok"]
    assert capsys.readouterr().err.count("compiling") == 1
