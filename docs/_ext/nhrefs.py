"""Two adjustments of autodoc's input and output for nhcontrol's docstrings.

- **Absolute values.** The docstrings write ``|x|`` for an absolute value, readable in
  ``help()``; reStructuredText reads it as a substitution. Outside inline literals,
  literal blocks, doctests and tables, each such ``|`` is escaped before numpydoc and
  docutils see the docstring.
- **References into the package that the site does not document.** The API reference
  documents the public names (``nhcontrol.__all__``, ``nhcontrol.blocks.__all__``);
  docstrings also name internal modules and functions (``nhcontrol.io.result_set``). A
  reference whose target exists in the code is rendered as code, without a link; a
  reference to a name that exists nowhere in the package (a typo, a renamed function)
  stays unresolved, so ``-n -W`` fails the build on it.
"""

from __future__ import annotations

import importlib
import pkgutil
import re

from docutils import nodes

_LITERAL = re.compile(r"(``.+?``|`[^`]+`_?|:[a-z:]+:`[^`]+`)")
# a bar that docutils would take as the start or end of a substitution reference
_BAR = re.compile(r"(?<!\\)\|")


def _escape_line(line: str) -> str:
    parts = _LITERAL.split(line)
    return "".join(p if i % 2 else _BAR.sub(r"\\|", p) for i, p in enumerate(parts))


def escape_bars(lines: list[str]) -> None:
    """Escape the absolute-value bars of a docstring, in place."""
    literal_indent = None  # indentation of the paragraph that opened a literal block
    for k, line in enumerate(lines):
        stripped = line.lstrip()
        indent = len(line) - len(stripped)
        if literal_indent is not None:
            if not stripped or indent > literal_indent:
                continue
            literal_indent = None
        if stripped.startswith((">>>", "... ", "| ", "+-", "+=", "===")):
            continue  # doctests, line blocks, tables
        if "|" in line:
            lines[k] = _escape_line(line)
        if stripped.endswith("::"):
            literal_indent = indent


def _process_docstring(app, what, name, obj, options, lines):
    escape_bars(lines)


_NAMES: set[str] | None = None


def package_names() -> set[str]:
    """Every module of nhcontrol and every attribute of each, fully qualified and short."""
    global _NAMES
    if _NAMES is None:
        import nhcontrol
        names = {"nhcontrol", *(f"nhcontrol.{n}" for n in dir(nhcontrol))}
        for info in pkgutil.walk_packages(nhcontrol.__path__, "nhcontrol."):
            if info.name.endswith("__main__"):  # importing it would run the command line
                continue
            try:
                mod = importlib.import_module(info.name)
            except Exception:  # noqa: BLE001 - an optional dependency missing
                continue
            names.add(info.name)
            for attr in dir(mod):
                names.add(f"{info.name}.{attr}")
                names.add(attr)
                obj = getattr(mod, attr, None)
                if isinstance(obj, type):  # methods, attributes and fields of classes
                    members = {*vars(obj), *getattr(obj, "__annotations__", {}),
                               *getattr(obj, "__dataclass_fields__", {})}
                    for member in members:
                        names.add(f"{info.name}.{attr}.{member}")
                        names.add(f"{attr}.{member}")
                        names.add(member)
        _NAMES = names
    return _NAMES


def _missing_reference(app, env, node, contnode):
    if node.get("refdomain") != "py":
        return None
    target = node.get("reftarget", "").lstrip("~.")
    if target in package_names():
        return contnode if isinstance(contnode, nodes.literal) else nodes.literal(
            "", contnode.astext())
    return None


def setup(app):
    app.connect("autodoc-process-docstring", _process_docstring, priority=400)
    app.connect("missing-reference", _missing_reference, priority=900)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
