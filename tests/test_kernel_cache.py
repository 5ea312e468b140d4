"""The compile cache (``nhcontrol.kernel``) in every install mode, never stale.

The end-to-end checks run a copy of the package in fresh processes, with
REAL read-only directories: the suite may run as root, who ignores file
modes, so the processes run without the capabilities that override them
(``setpriv``: root without CAP_DAC_OVERRIDE, or the user ``nobody``),
whichever of those can run this interpreter; they are skipped, with the
reason, when neither can. Each process imports ``nhcontrol.kernel`` and
``nhcontrol.systems.wmr`` without ``nhcontrol/__init__`` (python-control
and the rest take seconds) except the one that checks ``import nhcontrol``
itself, and compiles three small kernels: a probe module written into the
copy, decorated as in the fast path (``njit(cache=kernel.CACHE, ...)``),
that calls ``wheel_to_body`` (wmr.py), ``wrap_angle`` (kernel.py) and a
one-line kernel in another file whose constant the test then edits.
"""

from __future__ import annotations

import concurrent.futures
import functools
import json
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from nhcontrol import kernel
from nhcontrol.fast.ahead import HELPER_ENV
from nhcontrol.systems import wmr

# --- in process: the numba internals the cache relies on ------------------------

needs_cache = pytest.mark.skipif(not kernel.CACHE, reason="this checkout runs uncached "
                                 "(no writable cache directory)")


def _foreign():
    """Not a package function."""


@needs_cache
def test_numba_routes_package_functions_to_cache_dir():
    """The private hook (CacheImpl._locator_classes) still decides where numba caches."""
    from numba.core import caching
    impl_cls = getattr(caching, "CacheImpl", None) or caching._CacheImpl
    assert impl_cls._locator_classes[0].__name__ == "_PackageLocator"
    for fn in (wmr.plant_rhs, wmr.wheel_to_body, kernel.wrap_angle):
        cache = caching.FunctionCache(fn.py_func)
        assert type(cache._impl.locator).__name__ == "_PackageLocator"
        assert Path(cache.cache_path).is_relative_to(kernel.cache_dir())
        assert cache._impl.locator.get_source_stamp() == kernel._STAMP
    assert Path(wmr.plant_rhs.stats.cache_path) == kernel.cache_dir() / "kernels" / "systems"
    assert Path(kernel.wrap_angle.stats.cache_path) == kernel.cache_dir() / "kernels"


@needs_cache
def test_other_functions_keep_numbas_locators():
    from numba.core import caching
    locator = caching.FunctionCache(_foreign)._impl.locator
    assert type(locator).__name__ != "_PackageLocator"


def test_locator_implements_numbas_interface():
    from numba.core import caching
    base = getattr(caching, "CacheLocator", None) or caching._CacheLocator
    cls = kernel._locator_class()
    assert issubclass(cls, base)
    assert not getattr(cls, "__abstractmethods__", None), "numba added a locator method"
    for name in ("ensure_cache_path", "get_cache_path", "get_source_stamp",
                 "get_disambiguator", "from_function"):
        assert callable(getattr(cls, name))


@needs_cache
def test_self_check_notices_a_bypassed_hook():
    """If numba stopped asking our locator, the import would run uncached, not stale."""
    from numba.core import caching
    classes = (getattr(caching, "CacheImpl", None) or caching._CacheImpl)._locator_classes
    ours = classes.pop(0)
    try:
        assert kernel._self_check() is not None
    finally:
        classes.insert(0, ours)
    checked = caching.IndexDataCacheFile
    caching.IndexDataCacheFile = checked.numba_class  # files read unchecked: uncached too
    try:
        assert "checks" in kernel._self_check()
    finally:
        caching.IndexDataCacheFile = checked
    assert kernel._self_check() is None


@needs_cache
def test_numba_reads_and_writes_cache_files_through_our_checks(tmp_path, monkeypatch):
    """The private hooks: Cache makes its files with caching.IndexDataCacheFile (ours,
    a subclass whose file methods are overridden), and its load and save are guarded."""
    from numba.core import caching
    numba_class = caching.IndexDataCacheFile.numba_class
    assert caching.IndexDataCacheFile.__mro__[1] is numba_class
    for name in ("_load_index", "_save_index", "_load_data", "_save_data", "_dump",
                 "_data_path", "_open_for_write", "load", "save"):
        assert callable(getattr(numba_class, name))
    assert "IndexDataCacheFile" in caching.Cache.__init__.__code__.co_names
    assert caching.FunctionCache.load_overload.nhcontrol
    assert caching.FunctionCache.save_overload.nhcontrol
    assert caching.FunctionCache(wmr.plant_rhs.py_func)._cache_file._checked
    assert not caching.FunctionCache(_foreign)._cache_file._checked
    # the payload after our tag and SHA-256 is numba's own index, which load() reads back
    monkeypatch.setattr(kernel, "_CACHE_DIR", tmp_path / "ours")
    ours = caching.IndexDataCacheFile(str(tmp_path / "ours"), "f-1.py311", "stamp")
    theirs = numba_class(str(tmp_path / "theirs"), "f-1.py311", "stamp")
    for f in (ours, theirs):
        os.makedirs(f._cache_path)
        f.save(("sig",), {"data": 1})
    assert ours._checked
    assert ours.load(("sig",)) == theirs.load(("sig",)) == {"data": 1}
    for name in ("f-1.py311.nbi", "f-1.py311.1.nbc"):
        assert (kernel._read_summed(tmp_path / "ours" / name)
                == (tmp_path / "theirs" / name).read_bytes())


@needs_cache
def test_cache_dir_is_content_addressed_and_writable():
    d = kernel.cache_dir()
    assert d.name == f"nhcontrol-{kernel._version()}-{kernel._STAMP[:16]}"
    assert kernel._writable(d / "loops") is None


# --- in process: the choice of directory -----------------------------------------

def _ro(path: Path) -> None:
    path.mkdir(parents=True, exist_ok=True)
    path.chmod(0o555)


def test_choice_order(tmp_path):
    pkg, numba_dir, user = tmp_path / "pkg", tmp_path / "numba", tmp_path / "user"
    pkg.mkdir()
    choose = functools.partial(kernel._choose_cache_dir, "nhcontrol-1-0123456789abcdef",
                               package=pkg, user_base=user)
    assert choose(str(numba_dir)) == (numba_dir / "nhcontrol-1-0123456789abcdef", [])
    assert choose(None) == (pkg / "__pycache__" / "nhcontrol-1-0123456789abcdef", [])
    assert choose("", package=tmp_path / "missing") == (user / "nhcontrol-1-0123456789abcdef", [])
    assert choose("", package=tmp_path / "missing", user_base=None) == (None, [])


def test_user_cache_base():
    home = Path("/h")
    assert kernel._user_cache_base({"HOME": "/h"}, "linux") == home / ".cache" / "nhcontrol"
    assert (kernel._user_cache_base({"HOME": "/h", "XDG_CACHE_HOME": "/x"}, "linux")
            == Path("/x/nhcontrol"))
    assert (kernel._user_cache_base({"HOME": "/h", "XDG_CACHE_HOME": "rel"}, "linux")
            == home / ".cache" / "nhcontrol")
    assert kernel._user_cache_base({"HOME": "/h"}, "darwin") == home / "Library/Caches/nhcontrol"


def test_prune_removes_only_old_siblings(tmp_path):
    now = time.time()
    names = {"nhcontrol-0.1.0-0123456789abcdef": now - 2 * 86400,   # old: removed
             "nhcontrol-0.1.0-fedcba9876543210": now - 600,          # in use: kept
             "nhcontrol-0.1.0-notastamp": now - 2 * 86400,           # not ours: kept
             "systems_0123": now - 2 * 86400}                        # numba's: kept
    for name, mtime in names.items():
        (tmp_path / name).mkdir()
        os.utime(tmp_path / name, (mtime, mtime))
    chosen = tmp_path / "nhcontrol-0.1.0-aaaaaaaaaaaaaaaa"
    chosen.mkdir()
    os.utime(chosen, (now - 5 * 86400,) * 2)
    kernel._prune(chosen, now)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        set(names) - {"nhcontrol-0.1.0-0123456789abcdef"} | {chosen.name})
    assert chosen.stat().st_mtime > now - 60  # marked used


def test_stamp_ignores_pycache(tmp_path):
    """Generated modules in cache_dir() (under __pycache__) must not move cache_dir()."""
    (tmp_path / "a.py").write_text("x = 1\n")
    before = kernel._stamp_of(tmp_path)
    loops = tmp_path / "__pycache__" / "nhcontrol-0-0123456789abcdef" / "loops"
    loops.mkdir(parents=True)
    (loops / "g.py").write_text("")
    assert kernel._stamp_of(tmp_path) == before
    (tmp_path / "a.py").write_text("x = 2\n")
    assert kernel._stamp_of(tmp_path) != before
    assert kernel._source_relpath(loops / "g.py", tmp_path) is None
    assert kernel._source_relpath(tmp_path / "a.py", tmp_path) == Path("a.py")
    assert kernel._source_relpath("/elsewhere/a.py", tmp_path) is None


# --- fresh processes, real read-only directories ----------------------------------

_CALLEE = "systems/_cache_probe_callee.py"
_CALLEE_SRC = '''\
from ..kernel import kernel


@kernel
def offset():
    return 1.0
'''
_CALLER_SRC = '''\
"""A kernel decorated as in the fast path that inlines kernels of three other files."""
from numba import njit

from . import kernel as _kernel_module
from .kernel import wrap_angle
from .systems._cache_probe_callee import offset
from .systems.wmr import wheel_to_body

_jit = njit(cache=_kernel_module.CACHE, nogil=True, error_model="numpy")


@_jit
def caller(x, p):
    v, w = wheel_to_body(x, x, p)
    return wrap_angle(v + offset())
'''
_RUN = '''\
import json, sys, types, warnings
site, mode = sys.argv[1], sys.argv[2]
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    if mode == "full":
        import nhcontrol
    else:  # the package without its __init__ (python-control, matplotlib: seconds)
        pkg = types.ModuleType("nhcontrol")
        pkg.__path__ = [site + "/nhcontrol"]
        sys.modules["nhcontrol"] = pkg
    import numpy as np
    from nhcontrol import kernel, _cache_probe as probe
    from nhcontrol.systems import wmr
    p = np.array([1.0, 4.0, 0.5, 0.1, 0.2])
    value = probe.caller(0.5, p)
    wheel = wmr.wheel_to_body(1.0, 0.5, p)
print(json.dumps(dict(
    kernel_file=kernel.__file__, CACHE=kernel.CACHE,
    cache_dir=None if kernel.cache_dir() is None else str(kernel.cache_dir()),
    value=value, wheel=list(wheel),
    hits=sum(probe.caller.stats.cache_hits.values()),
    misses=sum(probe.caller.stats.cache_misses.values()),
    caller_path=probe.caller.stats.cache_path, wheel_path=wmr.wheel_to_body.stats.cache_path,
    warnings=[(w.category.__name__, str(w.message)) for w in caught])))
'''
_P = np.array([1.0, 4.0, 0.5, 0.1, 0.2])
_WHEEL = list(wmr.wheel_to_body.py_func(1.0, 0.5, _P))


def _expected(offset):
    return kernel.wrap_angle.py_func(0.5 + offset)


def _chmod_tree(root: Path, writable: bool, uid: int | None = None) -> None:
    """Directories 0755/0555, files 0644/0444; owned by ``uid`` (the runner) if given.

    Writable by their owner only: a cache directory others can write is not used.
    """
    dmode, fmode = (0o755, 0o644) if writable else (0o555, 0o444)
    for dirpath, _, files in os.walk(root):
        for path, mode in [*((os.path.join(dirpath, f), fmode) for f in files), (dirpath, dmode)]:
            if uid is not None and os.stat(path).st_uid != uid:
                os.chown(path, uid, uid)
            os.chmod(path, mode)


@functools.lru_cache(maxsize=1)
def _runner() -> tuple[list[str], str, int] | None:
    """A command prefix under which file modes hold, its name and uid; None if none works."""
    if os.geteuid() != 0:
        candidates = [([], "the current user", os.geteuid())]
    elif shutil.which("setpriv"):
        setpriv = shutil.which("setpriv")
        candidates = [([setpriv, "--bounding-set=-dac_override,-dac_read_search,-fowner",
                        "--inh-caps=-all"], "root without CAP_DAC_OVERRIDE", 0),
                      ([setpriv, "--reuid=65534", "--regid=65534", "--clear-groups"], "nobody",
                       65534)]
    else:
        return None
    probe = ("import numba, sys\n"
             "try:\n    open(sys.argv[1] + '/x', 'w')\nexcept PermissionError:\n"
             "    print('denied')\n")
    top = Path(tempfile.mkdtemp(prefix="nhc-runner-"))
    try:
        top.chmod(0o755)
        _ro(top / "ro")
        for prefix, name, uid in candidates:
            try:
                out = subprocess.run(prefix + [sys.executable, "-c", probe, str(top / "ro")],
                                     capture_output=True, text=True, timeout=60, cwd=top)
            except (OSError, subprocess.TimeoutExpired):
                continue
            if out.returncode == 0 and out.stdout.strip() == "denied":
                return prefix, name, uid
    finally:
        shutil.rmtree(top, ignore_errors=True)
    return None


#: mode: (package dir writable, HOME writable, NUMBA_CACHE_DIR set, expected base of cache_dir())
MODES = {
    "writable package dir": (True, True, False, "site/nhcontrol/__pycache__"),
    "read-only package, writable HOME": (False, True, False, "home/.cache/nhcontrol"),
    "NUMBA_CACHE_DIR, writable package dir": (True, True, True, "numba"),
    "NUMBA_CACHE_DIR, read-only package and HOME": (False, False, True, "numba"),
    "read-only package and HOME": (False, False, False, None),
}


class Scenario:
    def __init__(self, top: Path, mode: str):
        self.top, self.mode = top, mode
        self.pkg_writable, home_writable, numba, self.base = MODES[mode]
        self.site, self.home = top / "site", top / "home"
        shutil.copytree(kernel._PACKAGE, self.site / "nhcontrol",
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        (self.site / "nhcontrol" / _CALLEE).write_text(_CALLEE_SRC)
        (self.site / "nhcontrol" / "_cache_probe.py").write_text(_CALLER_SRC)
        (top / "run.py").write_text(_RUN)
        self.home.mkdir()
        # HELPER_ENV: these processes compile their probe only, no integrator ahead
        self.env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HOME": str(self.home),
                    "PYTHONPATH": str(self.site), "PYTHONNOUSERSITE": "1", "LC_ALL": "C.UTF-8",
                    HELPER_ENV: "1"}
        if numba:
            (top / "numba").mkdir()
            self.env["NUMBA_CACHE_DIR"] = str(top / "numba")
        _chmod_tree(top, True, _runner()[2])
        top.chmod(0o755)
        (top / "run.py").chmod(0o444)
        if not self.pkg_writable:
            _chmod_tree(self.site, False)
        if not home_writable:
            _chmod_tree(self.home, False)
        self.runs = []

    def run(self, how="kernels"):
        prefix = _runner()[0]
        cmd = [sys.executable, str(self.top / "run.py"), str(self.site), how]
        out = subprocess.run(prefix + cmd, capture_output=True, text=True, env=self.env,
                             cwd=self.top, timeout=300)
        assert out.returncode == 0, f"{self.mode}: {out.stderr[-3000:]}"
        res = json.loads(out.stdout.strip().splitlines()[-1])
        res["cache_warnings"] = [m for c, m in res["warnings"] if c == "CompileCacheWarning"]
        self.runs.append(res)
        return res

    def edit_callee(self):
        """The 'upgrade': change one constant (and the file size) of the callee."""
        path = self.site / "nhcontrol" / _CALLEE
        os.chmod(path, 0o644)
        path.write_text(_CALLEE_SRC.replace("return 1.0", "return 2.25"))
        os.chmod(path, 0o644 if self.pkg_writable else 0o444)

    def sequence(self):
        if self.base is None:  # uncached: the full import, then an edit
            self.run("full")
            self.edit_callee()
            self.run()
        else:  # cold, warm, edited
            self.run()
            self.run()
            self.edit_callee()
            self.run()
        return self

    def index_files(self):
        return [p for p in self.top.rglob("*.nbi")]


@pytest.fixture(scope="module")
def scenarios():
    if _runner() is None:
        pytest.skip("no way to run a process that obeys file modes: the suite runs as root "
                    "and setpriv (root without CAP_DAC_OVERRIDE, or nobody) cannot run "
                    f"{sys.executable} with numba")
    top = Path(tempfile.mkdtemp(prefix="nhc-cache-test-"))
    try:
        top.chmod(0o755)
        made = {}
        for i, mode in enumerate(MODES):
            (top / str(i)).mkdir()
            made[mode] = Scenario(top / str(i), mode)
        with concurrent.futures.ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
            futures = {mode: pool.submit(s.sequence) for mode, s in made.items()}
        # a failed mode fails its own test only
        yield {mode: f.exception() or f.result() for mode, f in futures.items()}
    finally:
        _chmod_tree(top, True)
        shutil.rmtree(top, ignore_errors=True)


def _scenario(scenarios, mode) -> Scenario:
    s = scenarios[mode]
    if isinstance(s, BaseException):
        raise s
    return s


@pytest.mark.parametrize("mode", [m for m, v in MODES.items() if v[3] is not None])
def test_cached_mode(scenarios, mode):
    s = _scenario(scenarios, mode)
    cold, warm, edited = s.runs
    for r in s.runs:
        assert Path(r["kernel_file"]).is_relative_to(s.site), r["kernel_file"]
        assert r["CACHE"] is True
        assert r["cache_warnings"] == []
        assert Path(r["cache_dir"]).parent == s.top / s.base
        assert Path(r["caller_path"]) == Path(r["cache_dir"]) / "kernels"
        assert Path(r["wheel_path"]) == Path(r["cache_dir"]) / "kernels" / "systems"
        assert r["wheel"] == _WHEEL
    # cold: compiled and saved; warm: loaded from the cache
    assert (cold["value"], cold["misses"], cold["hits"]) == (_expected(1.0), 1, 0)
    assert (warm["value"], warm["misses"], warm["hits"]) == (_expected(1.0), 0, 1)
    assert warm["cache_dir"] == cold["cache_dir"]
    # edited callee in another file: a new directory, recompiled, the new value
    assert edited["cache_dir"] != cold["cache_dir"]
    assert (edited["value"], edited["misses"], edited["hits"]) == (_expected(2.25), 1, 0)
    # numba wrote nothing for the package outside the chosen directories
    # (no per-file caches in __pycache__, ~/.cache/numba or NUMBA_CACHE_DIR)
    dirs = {Path(r["cache_dir"]) for r in s.runs}
    stray = [p for p in s.index_files() if not any(p.is_relative_to(d) for d in dirs)]
    assert stray == []
    assert {p.name.split("-")[0] for p in s.index_files()} >= {
        "_cache_probe.caller", "wmr.wheel_to_body", "kernel.wrap_angle",
        "_cache_probe_callee.offset"}


def test_uncached_mode(scenarios):
    """Read-only package and HOME: `import nhcontrol` works, one warning, right results."""
    s = _scenario(scenarios, "read-only package and HOME")
    full, edited = s.runs
    for r in s.runs:
        assert Path(r["kernel_file"]).is_relative_to(s.site), r["kernel_file"]
        assert (r["CACHE"], r["cache_dir"], r["hits"]) == (False, None, 0)
        assert len(r["cache_warnings"]) == 1, r["warnings"]
        assert "no writable directory" in r["cache_warnings"][0]
        assert r["wheel"] == _WHEEL
    assert full["value"] == _expected(1.0)
    assert edited["value"] == _expected(2.25)
    assert s.index_files() == []
    assert not (s.site / "nhcontrol" / "__pycache__").exists()
    assert not any(s.home.iterdir())


def test_unwritable_numba_cache_dir_is_said_once(scenarios):
    """Read-only NUMBA_CACHE_DIR, package and HOME: one warning names all three."""
    s = _scenario(scenarios, "read-only package and HOME")
    env = dict(s.env, NUMBA_CACHE_DIR=str(s.home / "numba"))
    code = textwrap.dedent(f"""\
        import sys, types, warnings
        m = types.ModuleType("nhcontrol")
        m.__path__ = [{str(s.site / "nhcontrol")!r}]
        sys.modules["nhcontrol"] = m
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            import nhcontrol.kernel
        for w in caught:
            print(w.category.__name__, "|", w.message)
        """)
    out = subprocess.run(_runner()[0] + [sys.executable, "-c", code], capture_output=True,
                         text=True, env=env, cwd=s.top, timeout=120)
    assert out.returncode == 0, out.stderr
    lines = [line for line in out.stdout.splitlines() if line.startswith("CompileCacheWarning")]
    assert len(lines) == 1, out.stdout
    assert all(word in lines[0] for word in ("NUMBA_CACHE_DIR", "package __pycache__",
                                             "user cache"))
