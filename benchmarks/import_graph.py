"""The package's import graph, statically: edges, and what some modules import.

    python benchmarks/import_graph.py <tree>
"""

import ast
import pathlib
import sys

SHOWN = ("blocks.estimators.discrete", "blocks.generic", "analysis.loops", "spec",
         "systems.model", "systems.derived")


def edges(root: pathlib.Path) -> set:
    found = set()
    for f in (root / "nhcontrol").rglob("*.py"):
        if "__pycache__" in f.parts:
            continue
        mod = ".".join(f.relative_to(root).with_suffix("").parts).removesuffix(".__init__")
        pkg = mod if f.name == "__init__.py" else mod.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level:
                base = pkg.split(".")[:len(pkg.split(".")) - node.level + 1]
                found.add((mod, ".".join(base + ([node.module] if node.module else []))))
            elif (isinstance(node, ast.ImportFrom) and node.module
                  and node.module.startswith("nhcontrol")):
                found.add((mod, node.module))
    return found


if __name__ == "__main__":
    graph = edges(pathlib.Path(sys.argv[1]))
    print("edges", len(graph))
    for name in SHOWN:
        targets = sorted(b.replace("nhcontrol.", "") for a, b in graph
                         if a == "nhcontrol." + name)
        print(name, "imports", targets)
