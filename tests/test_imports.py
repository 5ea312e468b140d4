"""The import graph of the package has no cycles, counting imports inside functions too;
``import nhcontrol`` and the command line's ``--version`` and ``--help`` load almost nothing."""

import ast
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "nhcontrol"


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(root: Path = PACKAGE) -> dict[str, set[str]]:
    """Module -> the package modules it imports (at any depth of the file)."""
    files = {module_name(p, root): p for p in root.rglob("*.py")
             if "__pycache__" not in p.parts}  # generated loop modules live there
    graph = {m: set() for m in files}
    for mod, path in files.items():
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text())):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[:len(package.split(".")) - node.level + 1]
                    base = ".".join(up + ([base] if base else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in files else base
                           for a in node.names]
            for t in targets:
                while t and t not in files:
                    t = t.rpartition(".")[0]
                if t and t != mod:
                    graph[mod].add(t)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return out


def _parents(mod):
    parts = mod.split(".")
    return {".".join(parts[:k]) for k in range(1, len(parts))}


def test_no_import_cycles():
    graph = import_graph()
    # a package's __init__ runs before its submodules: an edge from a submodule to its own
    # parent package is the same as importing a sibling, not a cycle through it
    graph = {m: {t for t in ts if t not in _parents(m)} for m, ts in graph.items()}
    assert cycles(graph) == []


def test_errors_are_at_the_bottom():
    assert import_graph()["nhcontrol.exceptions"] == set()
    assert import_graph()["nhcontrol.registry"] <= {"nhcontrol.exceptions"}


def test_sympy_loads_with_the_derived_blocks_not_with_the_package():
    """``import nhcontrol`` leaves sympy (a second) to the first use of a derived-form block."""
    code = ("import sys, nhcontrol; before = 'sympy' in sys.modules; nhcontrol.DerivedModel; "
            "print(before, 'sympy' in sys.modules)")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=PACKAGE.parent)
    assert run.stdout.split() == ["False", "True"]


_LOADED = """\
import sys
import nhcontrol.cli
for argv in (["--version"], ["--help"]):
    try:
        nhcontrol.cli.main(argv)
    except SystemExit:
        pass
print("LOADED", " ".join(sorted(sys.modules)))
"""


def test_version_and_help_import_no_block_nor_numba_matplotlib_dask():
    """``nhcontrol --version`` and ``--help`` start at once: no kernel module (numba), no
    python-control, matplotlib or dask; of the package only what they need."""
    run = subprocess.run([sys.executable, "-c", _LOADED], capture_output=True, text=True,
                         check=True, cwd=PACKAGE.parent)
    loaded = set(run.stdout.rpartition("LOADED ")[2].split())
    assert "usage: nhcontrol" in run.stdout and "nhcontrol 0.1.0" in run.stdout
    for heavy in ("numba", "matplotlib", "dask", "control", "scipy", "nhcontrol.kernel"):
        assert heavy not in loaded, heavy
    assert {m for m in loaded if m.startswith("nhcontrol")} == {
        "nhcontrol", "nhcontrol.cli", "nhcontrol.exceptions", "nhcontrol.registry"}


def test_the_lazy_names_are_their_modules():
    """Each name ``nhcontrol`` loads on first use is its module's, every name of
    nhcontrol.blocks' ``__all__`` is one, and ``__all__`` and ``dir`` hold them."""
    import importlib

    import nhcontrol
    for name, module in nhcontrol._LAZY.items():
        assert getattr(nhcontrol, name) is getattr(importlib.import_module(
            f"nhcontrol.{module}"), name), (name, module)
    assert set(nhcontrol._BLOCKS) == set(nhcontrol.blocks.__all__)
    assert set(nhcontrol.__all__) <= set(dir(nhcontrol))
    assert set(nhcontrol._LAZY) | set(nhcontrol._SUBMODULES) <= set(dir(nhcontrol))
    modules = {p.stem for p in PACKAGE.iterdir()
               if p.suffix == ".py" or (p / "__init__.py").exists()} - {"__init__", "__main__"}
    assert modules == set(nhcontrol._SUBMODULES) | {"simulate", "montecarlo"}


def test_a_submodule_does_not_hide_the_function_of_its_name():
    """The import system binds a new submodule on its package (``setattr``): importing
    nhcontrol.simulate (nhcontrol.plugins does) before anyone asked for the function
    ``nhcontrol.simulate`` would hide the function. The package refuses the binding."""
    import types

    import nhcontrol
    for name in ("simulate", "montecarlo"):
        try:
            nhcontrol.__dict__.pop(name, None)  # as before the function was asked for
            setattr(nhcontrol, name, sys.modules[f"nhcontrol.{name}"])  # as the import system
            assert isinstance(getattr(nhcontrol, name), types.FunctionType), name
        finally:
            nhcontrol.__dict__.pop(name, None)  # the function again on next use
