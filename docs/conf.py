"""Sphinx configuration of the nhcontrol site.

Build, offline, warnings and broken cross-references as errors::

    python -m pip install -e ".[docs]"
    python -m sphinx -W -n -b html docs docs/_build/html

The API reference is generated from the code on every build: ``api/flat.rst`` and
``api/blocks.rst`` list ``nhcontrol.__all__`` and ``nhcontrol.blocks.__all__`` for
autosummary, which writes one page per name into ``api/generated/``. The notebooks in
``docs/notebooks/`` are the ones of ``notebooks/`` with their outputs, written by
``python docs/generate.py --notebooks``; the build does not execute them.
"""

from __future__ import annotations

import importlib
import inspect
import os
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))  # the checkout being documented, not an installed copy
os.environ.setdefault("MPLBACKEND", "Agg")

import nhcontrol  # noqa: E402
import nhcontrol.blocks  # noqa: E402

project = "nhcontrol"
author = "the nhcontrol developers"
copyright = "the nhcontrol developers"  # noqa: A001 - Sphinx's name
release = version = nhcontrol.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "numpydoc",
    "myst_nb",
    "nhrefs",  # docs/_ext: |x| in docstrings, references to undocumented internals
]
sys.path.insert(0, str(HERE / "_ext"))

# --- sources ---------------------------------------------------------------------------------
exclude_patterns = ["_build", "jupyter_execute", "**.ipynb_checkpoints", "figures", "README.md"]
templates_path = ["_templates"]
source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}
root_doc = "index"
nitpicky = True
# Offline: no intersphinx. Names of other projects that signatures and docstrings mention
# are plain text, not links (a link would need their inventories).
nitpick_ignore_regex = [
    (r"py:.*", r"(numpy|np|scipy|control|ct|matplotlib|plt|filterpy|dask|pandas|sympy|numba"
               r"|concurrent|pathlib|os|typing|collections|dataclasses|enum|types)(\..*)?"),
    (r"py:.*", r"(int|float|str|bool|dict|list|tuple|set|callable|object|None|bytes"
               r"|complex|type|Path|PathLike|Callable|Iterable|Sequence|Mapping"
               r"|Any|ndarray|array_like|array|optional|default|path|function"
               r"|iterable|sequence|mapping|scalar|Executor|Future|TimeResponseData"
               r"|NonlinearIOSystem|InterconnectedSystem|Figure|Axes)"),
]

# --- API reference ----------------------------------------------------------------------------
autosummary_generate = True
autosummary_imported_members = True
autodoc_typehints = "none"  # numpydoc's Parameters sections carry the types
autodoc_default_options = {"members": False}
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False

#: The pages of the API reference: (file, title, module, names).
API_PAGES = (
    ("flat", "The flat API: ``nhcontrol``", "nhcontrol", list(nhcontrol.__all__)),
    ("blocks", "Blocks: ``nhcontrol.blocks``", "nhcontrol.blocks",
     list(nhcontrol.blocks.__all__)),
)


def _kind(module: str, name: str) -> str:
    obj = getattr(importlib.import_module(module), name)
    if inspect.isclass(obj):
        return "exception" if issubclass(obj, BaseException) else "class"
    return "function" if callable(obj) else "data"


def write_api_pages() -> None:
    """Write ``api/<file>.rst``: an autosummary table per kind of every name in ``__all__``.

    A name of ``nhcontrol.blocks`` that the flat API also exports has one page, the flat
    one; the blocks page lists it there (one object, one description).
    """
    titles = {"function": "Functions", "class": "Classes", "data": "Registries and constants",
              "exception": "Errors and warnings"}
    flat = set(nhcontrol.__all__)
    for stem, title, module, names in API_PAGES:
        kinds: dict[str, list[str]] = {}
        for name in names:
            kinds.setdefault(_kind(module, name), []).append(name)
        lines = [title, "=" * len(title), "", f".. currentmodule:: {module}", ""]
        if stem == "blocks":
            lines += [".. automodule:: nhcontrol.blocks", "   :no-members:", ""]
        for kind in ("function", "class", "data", "exception"):
            if kind not in kinds:
                continue
            lines += [titles[kind], "-" * len(titles[kind]), ""]
            own = [n for n in kinds[kind] if stem == "flat" or n not in flat]
            shared = [n for n in kinds[kind] if n not in own]
            if shared:
                lines += [".. autosummary::", "   :nosignatures:", ""]
                lines += [f"   ~nhcontrol.{n}" for n in shared] + [""]
            if own:
                lines += [".. autosummary::", "   :toctree: generated", "   :nosignatures:", ""]
                lines += [f"   {n}" for n in own] + [""]
        text = "\n".join(lines)
        path = HERE / "api" / f"{stem}.rst"
        if not path.exists() or path.read_text() != text:
            path.write_text(text)


import shutil  # noqa: E402

shutil.rmtree(HERE / "api" / "generated", ignore_errors=True)  # no page of a removed name
write_api_pages()

# --- notebooks --------------------------------------------------------------------------------
nb_execution_mode = "off"  # docs/notebooks/ hold their outputs (docs/generate.py --notebooks)
nb_merge_streams = True
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence"]
myst_heading_anchors = 3
suppress_warnings = ["mystnb.unknown_mime_type"]

# --- HTML -------------------------------------------------------------------------------------
html_theme = "pydata_sphinx_theme"
html_title = f"nhcontrol {release}"
html_static_path: list[str] = []
html_theme_options = {
    "navigation_depth": 2,
    "show_toc_level": 2,
    "secondary_sidebar_items": ["page-toc"],
    "footer_start": ["copyright"],
    "footer_end": [],
}
html_last_updated_fmt = None
