"""Docstring coverage of a tree: every public def (AST), and the flat API's callables.

    python benchmarks/docstring_coverage.py <tree>
"""

import ast
import pathlib
import re
import subprocess
import sys

FLAT = r'''
import sys; sys.path.insert(0, ROOT)
import inspect, re, nhcontrol, nhcontrol.blocks as b
assert nhcontrol.__file__.startswith(ROOT), nhcontrol.__file__
names = sorted(set(nhcontrol.__all__) | set(b.__all__))
objs = [getattr(nhcontrol, n, None) or getattr(b, n) for n in names]
objs = [o for o in objs if callable(o)]
p = sum(bool(re.search(r"^Parameters\n-{5,}", inspect.getdoc(o) or "", re.M)) for o in objs)
e = sum(bool(re.search(r"^Examples\n-{5,}", inspect.getdoc(o) or "", re.M)) for o in objs)
print(f"flat API + blocks callables: {len(objs)}; Parameters {p}; Examples {e}")
'''


def package(root: pathlib.Path) -> str:
    tot = doc = par = ex = 0
    for f in (root / "nhcontrol").rglob("*.py"):
        if "__pycache__" in f.parts:
            continue
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.ClassDef)) and not node.name.startswith("_"):
                d = ast.get_docstring(node) or ""
                tot, doc = tot + 1, doc + bool(d)
                par += bool(re.search(r"^\s*Parameters\n\s*-{5,}", d, re.M))
                ex += bool(re.search(r"^\s*Examples\n\s*-{5,}", d, re.M))
    return f"all public defs: {tot}; docstring {doc}; Parameters {par}; Examples {ex}"


if __name__ == "__main__":
    root = pathlib.Path(sys.argv[1]).resolve()
    print(package(root))
    code = FLAT.replace("ROOT", repr(str(root)))
    print(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={"PATH": ""}).stdout.strip())
