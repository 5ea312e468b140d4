"""The compile cache is never stale, never fatal, and private (issue #27).

In process, with a cache directory of the test's own: a plugin kernel
(decorated with ``nhcontrol.kernel.kernel``) is compiled, its cache files
damaged, and a fresh dispatcher of the same function loads it (what a new
process does); a generated loop module is damaged and loaded again.
In fresh processes (a module cannot be imported twice): the audit's
plugin, whose kernel calls ``scale()`` of a second module, after an edit of
that module; and the one warning about a cache directory others can write.
"""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
import textwrap
import uuid
import warnings
from pathlib import Path

import numpy as np
import pytest

from nhcontrol import kernel
from nhcontrol.fast import compile as fc
from nhcontrol.fast.ahead import HELPER_ENV

needs_cache = pytest.mark.skipif(not kernel.CACHE, reason="this checkout runs uncached "
                                 "(no writable cache directory)")

_PLUGIN = '''\
from nhcontrol.kernel import kernel


@kernel
def f(x):
    return 2.0 * x + 1.0


@kernel
def ode(t, y, prm):
    return -prm[0] * y
'''


@pytest.fixture
def plugin(tmp_path, monkeypatch):
    """A plugin module in a directory on sys.path, and a private cache directory of its own."""
    cache = tmp_path / "cache"
    cache.mkdir(mode=0o700)
    monkeypatch.setattr(kernel, "_CACHE_DIR", cache)
    name = f"nhc_plugin_{uuid.uuid4().hex[:12]}"
    (tmp_path / f"{name}.py").write_text(_PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path))
    mod = __import__(name)
    yield mod
    sys.modules.pop(name, None)


def _cache_warnings(caught):
    return [str(w.message) for w in caught if issubclass(w.category, kernel.CompileCacheWarning)]


def _files(dispatcher, suffix):
    path = Path(dispatcher.stats.cache_path)
    return sorted(path.glob(f"{dispatcher.py_func.__module__}.f-*{suffix}"))


def _truncate(path):
    data = path.read_bytes()
    path.write_bytes(data[:len(data) // 2])


def _flip(path):
    data = bytearray(path.read_bytes())
    for k in range(len(data) // 3, len(data), max(1, len(data) // 7)):
        data[k] ^= 0x5A
    path.write_bytes(bytes(data))


def _unpicklable(path):
    """A well-formed file whose payload numba cannot unpickle (what no checksum catches)."""
    payload = b"\x80\x05not a pickle"
    path.write_bytes(kernel._SUM_TAG + __import__("hashlib").sha256(payload).digest() + payload)


DAMAGE = {"truncated .nbc": (".nbc", _truncate), "flipped bytes in .nbc": (".nbc", _flip),
          "flipped bytes in .nbi": (".nbi", _flip), "truncated .nbi": (".nbi", _truncate),
          "unpicklable .nbc": (".nbc", _unpicklable)}


@needs_cache
@pytest.mark.parametrize("damage", DAMAGE)
def test_a_damaged_entry_is_rebuilt_with_one_warning(plugin, damage):
    assert plugin.f(3.0) == 7.0  # compiled and saved
    suffix, spoil = DAMAGE[damage]
    (target,) = _files(plugin.f, suffix)
    spoil(target)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        again = kernel.kernel(plugin.f.py_func)  # a new process's dispatcher: loads the files
        assert again(3.0) == 7.0
    (message,) = _cache_warnings(caught)
    assert str(target) in message and "\n" not in message
    assert sum(again.stats.cache_misses.values()) == 1  # compiled again, and saved
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        clean = kernel.kernel(plugin.f.py_func)
        assert clean(3.0) == 7.0
    assert _cache_warnings(caught) == []
    assert sum(clean.stats.cache_hits.values()) == 1


@needs_cache
def test_a_failed_save_is_not_fatal(plugin, monkeypatch):
    def full(self, path, payload):
        raise OSError(28, "No space left on device", path)

    monkeypatch.setattr(type(plugin.f._cache._cache_file), "_write_summed", full)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert plugin.f(3.0) == 7.0
    (message,) = _cache_warnings(caught)
    assert "could not save" in message and "No space left" in message


@needs_cache
def test_cache_files_carry_their_checksum(plugin):
    plugin.f(1.0)
    for suffix in (".nbi", ".nbc"):
        (path,) = _files(plugin.f, suffix)
        assert Path(path).is_relative_to(kernel.cache_dir() / "plugins")
        assert kernel._read_summed(path)  # the tag and a matching SHA-256


def _fresh_ode(plugin, monkeypatch):
    """``compile_ode`` as in a new process: nothing compiled or imported yet."""
    monkeypatch.setattr(fc, "_MEMO", {})
    for name in [n for n in sys.modules if n.startswith("nhcontrol_ode_")]:
        monkeypatch.delitem(sys.modules, name)
    return fc.compile_ode(plugin.ode)


def _dy(loop_module):
    dy = np.zeros(2)
    loop_module.module.rhs(0.0, np.array([1.0, -2.0]), np.array([0.5]), dy)
    return list(dy)


@needs_cache
@pytest.mark.parametrize("how, damage", [("compile_ode", "invalid UTF-8"),
                                         ("unpickled in a worker", "truncated")])
def test_a_damaged_loop_module_is_written_again(plugin, monkeypatch, how, damage):
    built = _fresh_ode(plugin, monkeypatch)
    assert built.path is not None and _dy(built) == [-0.5, 1.0]
    path = Path(built.path)
    path.write_bytes(path.read_bytes()[:120] + (b"\xff\xfe" if damage != "truncated" else b""))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        if how == "compile_ode":
            again = _fresh_ode(plugin, monkeypatch)
        else:
            shipped = pickle.dumps(built)
            monkeypatch.delitem(sys.modules, built.module.__name__)
            again = pickle.loads(shipped)
        assert _dy(again) == [-0.5, 1.0]
    (message,) = _cache_warnings(caught)
    assert str(path) in message
    assert path.read_text() == built.text
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        clean = _fresh_ode(plugin, monkeypatch)
    assert _cache_warnings(caught) == []
    assert sum(clean.module.rhs.stats.cache_hits.values()) == 1


# --- a private directory --------------------------------------------------------

_NAME = "nhcontrol-1-0123456789abcdef"


def _choose(tmp_path, numba_dir):
    pkg = tmp_path / "pkg"
    pkg.mkdir(exist_ok=True)
    return kernel._choose_cache_dir(_NAME, str(numba_dir), pkg, tmp_path / "user")


def _mode(path):
    return path.stat().st_mode & 0o7777


@pytest.mark.skipif(not hasattr(os, "getuid"), reason="POSIX owners and modes")
@pytest.mark.parametrize("case", ["directory 0777", "parent 0777", "directory of another uid"])
def test_a_directory_others_can_write_is_not_used(tmp_path, case):
    shared = tmp_path / "shared"
    (shared / _NAME).mkdir(parents=True)
    if case == "directory 0777":
        (shared / _NAME).chmod(0o777)
    elif case == "parent 0777":
        shared.chmod(0o777)
    else:
        if os.geteuid() != 0:
            pytest.skip("chown to another uid needs root")
        os.chown(shared / _NAME, 4321, 4321)
    chosen, notes = _choose(tmp_path, shared)
    assert chosen == tmp_path / "pkg" / "__pycache__" / _NAME
    assert _mode(chosen) == 0o700 and _mode(chosen.parent) == 0o700  # created private
    message = kernel._choice_message(chosen, notes, str(shared))
    assert "\n" not in message and str(shared / _NAME) in message and str(chosen) in message
    assert ("uid 4321" if case.endswith("uid") else "writable by other users") in message


@pytest.mark.skipif(not hasattr(os, "getuid"), reason="POSIX owners and modes")
def test_a_sticky_parent_is_fine_and_none_left_runs_uncached(tmp_path):
    sticky = tmp_path / "tmp"
    sticky.mkdir()
    sticky.chmod(0o1777)  # like /tmp
    chosen, notes = _choose(tmp_path, sticky)
    assert (chosen, notes) == (sticky / _NAME, [])
    assert _mode(chosen) == 0o700
    chosen.chmod(0o770)  # writable by a group with other members: refused, as the others below
    if os.geteuid() == 0:
        os.chown(chosen, -1, 4321)
    elif kernel._private_group(chosen.stat().st_gid):
        pytest.skip("no group other than the user's private one to give the directory")
    for base in (tmp_path / "pkg" / "__pycache__", tmp_path / "user"):
        (base / _NAME).mkdir(parents=True)
        (base / _NAME).chmod(0o777)
    chosen, notes = _choose(tmp_path, sticky)
    assert chosen is None and all(n.unsafe for n in notes) and len(notes) == 3
    message = kernel._choice_message(None, notes, str(sticky))
    assert "run uncached" in message and "\n" not in message


@pytest.mark.skipif(not hasattr(os, "getuid"), reason="POSIX owners and modes")
def test_import_passes_over_a_shared_cache_with_one_warning(tmp_path):
    """A fresh process: NUMBA_CACHE_DIR others can write, one line, the next base used."""
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)
    code = textwrap.dedent(f"""\
        import sys, types, warnings
        m = types.ModuleType("nhcontrol")
        m.__path__ = [{str(kernel._PACKAGE)!r}]
        sys.modules["nhcontrol"] = m
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            import nhcontrol.kernel as k
        for w in caught:
            print(w.category.__name__, "|", w.message)
        print("DIR", k.cache_dir(), oct(k.cache_dir().stat().st_mode & 0o777))
        """)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(shared), HOME=str(tmp_path / "home"))
    env.pop("XDG_CACHE_HOME", None)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    warned = [line for line in lines if line.startswith("CompileCacheWarning")]
    assert len(warned) == 1 and "writable by other users" in warned[0], out.stdout
    (where,) = [line.split() for line in lines if line.startswith("DIR")]
    assert not Path(where[1]).is_relative_to(shared) and where[2] == "0o700"


# --- the audit's stale helper, in fresh processes --------------------------------

_HELPER = '''\
from numba import njit


@njit
def scale():
    return 1.0
'''
_PLUG_NJIT = '''\
from numba import njit

from nhc_helper import scale


@njit
def rhs(t, y, prm):
    return scale() * y
'''
_PLUG_KERNEL = '''\
import nhc_helper
from nhcontrol.kernel import kernel


@kernel
def rhs(t, y, prm):
    return _scaled(y)


@kernel
def _scaled(y):  # defined after its caller, reached as an attribute of a module
    return nhc_helper.scale() * y
'''
_RUN = '''\
import json, sys, types
site = sys.argv[1]
for name in ("nhcontrol", "nhcontrol.fast", "nhcontrol.blocks"):  # not their __init__: seconds
    sys.modules[name] = types.ModuleType(name)
    sys.modules[name].__path__ = [site + "/" + name.replace(".", "/")]
blocks = sys.modules["nhcontrol.blocks.compiled"] = types.ModuleType("nhcontrol.blocks.compiled")
blocks.block_kernels = None  # compile_ode needs no blocks (python-control: seconds)
import numpy as np
from nhcontrol.fast.compile import compile_ode
import nhc_plug_kernel, nhc_plug_njit
out = {}
for plug in (nhc_plug_njit, nhc_plug_kernel):
    loop = compile_ode(plug.rhs)
    dy = np.zeros(1)
    loop.module.rhs(0.0, np.ones(1), np.zeros(1), dy)
    out[plug.__name__] = [dy[0], sum(loop.module.rhs.stats.cache_hits.values())]
print(json.dumps(out))
'''


def test_an_edited_helper_module_changes_the_result(tmp_path):
    """The audit: a plugin kernel calls ``scale()`` of another module, which is then edited."""
    for name, text in (("nhc_helper", _HELPER), ("nhc_plug_njit", _PLUG_NJIT),
                       ("nhc_plug_kernel", _PLUG_KERNEL)):
        (tmp_path / f"{name}.py").write_text(text)
    (tmp_path / "run.py").write_text(_RUN)
    (tmp_path / "numba").mkdir()
    site = str(kernel._PACKAGE.parent)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([site, str(tmp_path)]),
               NUMBA_CACHE_DIR=str(tmp_path / "numba"), HOME=str(tmp_path),
               PYTHONDONTWRITEBYTECODE="1", **{HELPER_ENV: "1"})

    def run():
        out = subprocess.run([sys.executable, str(tmp_path / "run.py"), site],
                             capture_output=True, text=True, env=env, timeout=300, cwd=tmp_path)
        assert out.returncode == 0, out.stderr[-3000:]
        return json.loads(out.stdout.splitlines()[-1])

    assert run() == {"nhc_plug_njit": [1.0, 0], "nhc_plug_kernel": [1.0, 0]}  # compiled
    (tmp_path / "nhc_helper.py").write_text(_HELPER.replace("return 1.0", "return 3.0"))
    # before: [1.0, 1] each, the old loop from the cache (a warm run's hits are checked
    # in process above)
    assert run() == {"nhc_plug_njit": [3.0, 0], "nhc_plug_kernel": [3.0, 0]}  # compiled again


@pytest.mark.skipif(not hasattr(os, "getuid"), reason="POSIX owners and modes")
def test_a_directory_writable_by_the_users_private_group_is_used(tmp_path):
    """umask 002 with a user private group makes every folder group-writable: not a risk."""
    if not kernel._private_group(os.getgid()):
        pytest.skip("the user's group has other members")
    base = tmp_path / "upg"
    (base / _NAME).mkdir(parents=True)
    base.chmod(0o775)
    (base / _NAME).chmod(0o770)
    assert _choose(tmp_path, base) == (base / _NAME, [])
