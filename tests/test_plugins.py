"""Plugins: installed packages' blocks, a broken one is one warning, ``nhcontrol plugins``.

The plugins here come from a fake installed distribution: a ``*.dist-info``
folder (METADATA, entry_points.txt) and its module in a temporary directory
on ``sys.path``, as pip would leave them.
"""

import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

import nhcontrol
from nhcontrol import ESTIMATORS, PluginWarning, RegistryError
from nhcontrol.cli import main
from nhcontrol.registry import REGISTRIES, EstimatorEntry, Registry

ROOT = Path(__file__).resolve().parents[1]

_PLUGIN_MODULE = '''\
from nhcontrol.registry import ControllerEntry, EstimatorEntry


def _block(spec):
    raise AssertionError("a plugin's block is built only when a loop uses it")


GOOD = EstimatorEntry("good_plugin", build=_block, help="a good plugin")
NOT_AN_ENTRY = {"name": "not_an_entry"}
A_CONTROLLER = ControllerEntry("misplaced", build=_block, gains=lambda kind: None)


def good_factory():
    return EstimatorEntry("made_plugin", build=_block)


def raises():
    raise RuntimeError("the factory failed")
'''
#: The broken entry points, each with a word its one-line reason must hold.
BROKEN = {"missing": "ModuleNotFoundError", "not_an_entry": "type dict, not EstimatorEntry",
          "misplaced": "belongs in group nhcontrol.controllers",
          "raises": "RuntimeError: the factory failed"}
_BROKEN_POINTS = """\
[nhcontrol.estimators]
missing = r27_no_such_module:ENTRY
not_an_entry = r27_fake_plugin:NOT_AN_ENTRY
misplaced = r27_fake_plugin:A_CONTROLLER
raises = r27_fake_plugin:raises
good_plugin = r27_fake_plugin:GOOD
"""
BUILT_IN = {"controller": ["bsmc", "backstepping"],
            "estimator": ["state", "hgo", "ehgo", "ekf", "sta", "odometry"],
            "reference": ["circle", "lemniscate", "posture"],
            "system": ["wmr_derived", "inertial_ddr", "wmr"],
            "actuator": ["ideal", "lag", "rate_limit", "dc_motor"]}
BUILT_IN_ESTIMATORS = BUILT_IN["estimator"]


def write_distribution(root: Path, entry_points: str, name: str = "brokenplugins") -> Path:
    """An installed distribution ``name`` 1.0 with ``entry_points`` and the plugin module."""
    info = root / f"{name}-1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(entry_points)
    (root / "r27_fake_plugin.py").write_text(_PLUGIN_MODULE)
    return root


@pytest.fixture
def broken_dist(tmp_path, monkeypatch):
    """The broken distribution on ``sys.path``, and ESTIMATORS as if not read yet in this
    process (its entries as they are, restored afterwards)."""
    root = write_distribution(tmp_path / "site", _BROKEN_POINTS)
    monkeypatch.syspath_prepend(str(root))
    monkeypatch.delitem(sys.modules, "r27_fake_plugin", raising=False)
    for attr in ("_entries", "_origins", "_failures"):
        monkeypatch.setattr(ESTIMATORS, attr, type(getattr(ESTIMATORS, attr))(
            getattr(ESTIMATORS, attr)))
    monkeypatch.setattr(ESTIMATORS, "_loaded", False)
    return root


def _plugin_warnings(caught):
    return [str(w.message) for w in caught if issubclass(w.category, PluginWarning)]


def test_a_broken_plugin_is_one_warning_and_the_rest_registers(broken_dist):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        first = list(ESTIMATORS)
        second = list(ESTIMATORS)
    messages = _plugin_warnings(caught)
    assert len(messages) == len(BROKEN), messages
    for name, reason in BROKEN.items():
        said = [m for m in messages if f"entry point {name} = " in m]
        assert len(said) == 1 and "brokenplugins 1.0" in said[0] and reason in said[0], said
        assert "\n" not in said[0]
    assert first == second == [*BUILT_IN_ESTIMATORS, "good_plugin"]
    assert ESTIMATORS.origin("good_plugin") == (
        "plugin brokenplugins 1.0 (entry point good_plugin = r27_fake_plugin:GOOD)")
    assert ESTIMATORS.origin("hgo") == "built-in (nhcontrol.blocks.estimators.hgo)"
    assert [f.entry_point.split(" = ")[0] for f in ESTIMATORS.failures] == list(BROKEN)
    assert {f.distribution for f in ESTIMATORS.failures} == {"brokenplugins 1.0"}


def test_nhcontrol_plugins_lists_origins_and_failures(broken_dist, capsys):
    assert main(["plugins"]) == 0
    out, err = capsys.readouterr()
    lines = out.splitlines()
    assert any(line.split() == ["bsmc", "built-in", "(nhcontrol.blocks.bsmc)"] for line in lines)
    assert any(line.split()[:3] == ["good_plugin", "plugin", "brokenplugins"] for line in lines)
    assert any(line.split() == ["circle", "built-in", "(nhcontrol.scenarios)"] for line in lines)
    assert f"failed to load: {len(BROKEN)}" in lines
    for name, reason in BROKEN.items():
        assert any(f"entry point {name} = " in line and reason in line for line in lines), name
    assert err == ""  # the failures are listed, not warned about as well


def test_a_package_contributes_an_entry_or_a_factory_read_on_first_use(tmp_path, monkeypatch):
    root = write_distribution(tmp_path, "[nhcontrol.estimators]\n"
                              "good_plugin = r27_fake_plugin:GOOD\n"
                              "made_plugin = r27_fake_plugin:good_factory\n", name="goodplugins")
    monkeypatch.delitem(sys.modules, "r27_fake_plugin", raising=False)
    fresh = Registry("estimator", EstimatorEntry, "nhcontrol.estimators")
    monkeypatch.syspath_prepend(str(root))  # after the registry was made: read on first use
    with warnings.catch_warnings():
        warnings.simplefilter("error", PluginWarning)
        assert list(fresh) == ["good_plugin", "made_plugin"]
    assert fresh["good_plugin"] is sys.modules["r27_fake_plugin"].GOOD
    assert fresh.origin("made_plugin").startswith("plugin goodplugins 1.0 (entry point made_plugin")
    assert fresh.failures == ()


def test_unreadable_entry_points_are_one_warning_naming_the_distribution(tmp_path, monkeypatch):
    root = write_distribution(tmp_path, "[nhcontrol.estimators]\nno equals sign here\n",
                              name="mangled")
    monkeypatch.syspath_prepend(str(root))
    fresh = Registry("estimator", EstimatorEntry, "nhcontrol.estimators")
    with pytest.warns(PluginWarning, match=r"the entry points of mangled 1.0"):
        assert list(fresh) == []
    assert len(fresh.failures) == 1


def test_version_exits_0_with_a_broken_plugin_installed(tmp_path):
    root = write_distribution(tmp_path, _BROKEN_POINTS)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(root), str(ROOT)]))
    run = subprocess.run([sys.executable, "-m", "nhcontrol", "--version"], capture_output=True,
                         text=True, env=env, cwd=tmp_path, timeout=120)
    assert (run.returncode, run.stdout, run.stderr) == (0, f"nhcontrol {nhcontrol.__version__}\n",
                                                        "")


_SIMULATE_HELP = """\
import contextlib, io, json, sys
from nhcontrol.cli import main
help_text = io.StringIO()
with contextlib.redirect_stdout(help_text):
    code = main(["simulate", "--help"])
from numba.core.registry import CPUDispatcher
called = sorted(f"{m}.{n}" for m, mod in list(sys.modules.items()) if m.startswith("nhcontrol")
                for n, v in vars(mod).items() if isinstance(v, CPUDispatcher) and v.signatures)
import nhcontrol
print(json.dumps(dict(code=code, help=help_text.getvalue(), called=called,
                      registries={r.kind: list(r) for r in nhcontrol.registry.REGISTRIES})))
"""


def test_simulate_help_with_a_broken_plugin_warns_in_one_line_and_calls_no_kernel(tmp_path):
    """A fresh process: the registries are complete when first read (their built-in modules
    imported by the registries themselves), and no kernel is compiled or loaded."""
    root = write_distribution(tmp_path, _BROKEN_POINTS)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(root), str(ROOT)]))
    run = subprocess.run([sys.executable, "-c", _SIMULATE_HELP], capture_output=True,
                         text=True, env=env, cwd=tmp_path, timeout=300)
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout)
    assert report["code"] == 0 and "--estimator" in report["help"]
    assert "good_plugin" in report["help"] and "lemniscate" in report["help"]
    assert report["called"] == []
    assert report["registries"] == BUILT_IN | {"estimator": [*BUILT_IN_ESTIMATORS, "good_plugin"]}
    lines = run.stderr.splitlines()
    assert len(lines) == len(BROKEN), run.stderr
    assert all(line.startswith("nhcontrol: warning: skipped entry point ") for line in lines)
    assert "Traceback" not in run.stderr


@pytest.mark.parametrize("name", ["-rf", "a b", "1x", "", "x-y"])
@pytest.mark.parametrize("kind", ["controller", "estimator", "reference", "system"])
def test_a_name_the_command_line_cannot_take_is_refused(kind, name):
    from nhcontrol.registry import SystemEntry
    never = lambda *a: pytest.fail("built for a name that is refused")  # noqa: E731
    register = {
        "controller": lambda: nhcontrol.register_controller(name, never, gains=never),
        "estimator": lambda: nhcontrol.register_estimator(name, never),
        "reference": lambda: nhcontrol.register_reference(name, never),
        "system": lambda: nhcontrol.register_system(SystemEntry(name, never, never, never))}
    with pytest.raises(RegistryError, match=f"{kind} name must be a Python identifier"):
        register[kind]()
    assert name not in {r.kind: r for r in REGISTRIES}[kind]


def test_every_registered_name_is_an_identifier_and_every_built_in_module_is_named():
    """The registries import ``builtins`` on first read: every built-in entry's module is one
    of them (or inside one), so no built-in can be missing in a process that imported less."""
    for registry in REGISTRIES:
        assert registry.builtins and all(name.isidentifier() for name in registry), registry.kind
        for name in registry:
            origin = registry.origin(name)
            if origin.startswith("built-in"):
                module = origin.removeprefix("built-in (").removesuffix(")")
                assert any(module == m or module.startswith(f"{m}.") for m in registry.builtins), (
                    registry.kind, name, module)


def test_a_users_registration_is_checked_against_the_plugins(broken_dist):
    """A registration from outside the package reads the registry first: built-ins and
    plugins are there, so a plugin's name is taken."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PluginWarning)
        with pytest.raises(RegistryError, match="'good_plugin' is already registered"):
            ESTIMATORS.register(EstimatorEntry("good_plugin", build=print))
    assert ESTIMATORS.origin("good_plugin").startswith("plugin brokenplugins")
