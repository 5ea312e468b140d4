"""The public API's docstrings: numpydoc sections that name every parameter, and Examples
that run.

Modelled on python-control's ``tests/docstrings_test.py``: for every function and class
of ``nhcontrol.__all__`` and ``nhcontrol.blocks.__all__`` (and the class of an instance
there, the registries' :class:`~nhcontrol.registry.Registry`), the docstring exists, its
Parameters section (a class's, or its ``__init__``'s; a dataclass may list its fields under
Attributes) names each parameter of the signature, a function has Returns, and the Examples
section exists and passes under :mod:`doctest` (ELLIPSIS | NORMALIZE_WHITESPACE). Each
check is parametrized by name, so a failure names the object.
"""

from __future__ import annotations

import doctest
import enum
import inspect

import numpy as np
import pytest
from numpydoc.docscrape import NumpyDocString

import nhcontrol
import nhcontrol.blocks


def _public():
    """(qualified name, object) of every function and class of both ``__all__`` lists."""
    out = {}
    for module in (nhcontrol, nhcontrol.blocks):
        for name in module.__all__:
            obj = getattr(module, name)
            if inspect.isclass(obj) or inspect.isfunction(obj):
                out.setdefault(name, (f"{module.__name__}.{name}", obj))
            elif type(obj).__module__.startswith("nhcontrol."):
                # an instance (the registries): its class, the page the reader gets
                cls = type(obj)
                out.setdefault(cls.__name__, (f"{cls.__module__}.{cls.__qualname__}", cls))
    return sorted(out.items())


PUBLIC = _public()
IDS = [name for name, _ in PUBLIC]


def _doc(obj) -> str:
    return inspect.getdoc(obj) or ""


def _documented_names(section) -> set[str]:
    """The names of a numpydoc Parameters-like section; ``a, b : float`` names both."""
    names = set()
    for param in section:
        for part in param.name.split(","):
            names.add(part.strip())
    return names


def _own_init(cls):
    """``cls.__init__`` if the class defines one (not object's or an exception's)."""
    init = cls.__dict__.get("__init__")
    return init if inspect.isfunction(init) else None


def _signature_parameters(obj):
    """The parameters a reader passes: no ``self``; classes: the constructor's."""
    try:
        sig = inspect.signature(obj)
    except (TypeError, ValueError):  # builtins without a signature (plain exceptions)
        return []
    params = list(sig.parameters.values())
    if params and params[0].name in ("self", "cls"):
        params = params[1:]
    return params


def _has_own_signature(cls) -> bool:
    """True for classes with their own constructor: a dataclass, an ``__init__``."""
    return (_own_init(cls) is not None or "__dataclass_fields__" in cls.__dict__
            or "__new__" in cls.__dict__)


@pytest.mark.parametrize("name, entry", PUBLIC, ids=IDS)
def test_has_docstring(name, entry):
    qualname, obj = entry
    assert _doc(obj).strip(), f"{qualname} has no docstring"


def _undocumented(obj) -> list[str] | None:
    """The parameters of ``obj`` its Parameters section leaves out; None: it has no section.

    ``*args`` and ``**kwargs`` count as documented when the docstring names them so.
    """
    params = _signature_parameters(obj)
    init = _own_init(obj) if inspect.isclass(obj) else None
    owners = [obj] + ([init] if init is not None else [])
    documented = set()
    for owner in owners:
        doc = NumpyDocString(_doc(owner))
        documented |= _documented_names(doc["Parameters"])
        documented |= _documented_names(doc["Other Parameters"])
        if inspect.isclass(obj):  # a dataclass's fields are its parameters
            documented |= _documented_names(doc["Attributes"])
    if params and not documented:
        return None
    text = "\n".join(_doc(o) for o in owners)
    missing = []
    for p in params:
        star = {p.VAR_POSITIONAL: "*", p.VAR_KEYWORD: "**"}.get(p.kind)
        if star is not None:
            if star + p.name not in documented and star + p.name not in text:
                missing.append(star + p.name)
        elif p.name not in documented:
            missing.append(p.name)
    return missing


def _run_examples(obj, qualname) -> tuple[int, int, str]:
    """Run the ``>>>`` lines of ``obj``'s own docstring: (examples, failures, report)."""
    finder = doctest.DocTestFinder(recurse=False)
    runner = doctest.DocTestRunner(
        optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    tests = finder.find(obj, qualname, globs={"np": np, "nhcontrol": nhcontrol})
    report = []
    for test in tests:
        runner.run(test, out=report.append)
    result = runner.summarize(verbose=False)
    return sum(len(t.examples) for t in tests), result.failed, "".join(report)


@pytest.mark.parametrize("name, entry", PUBLIC, ids=IDS)
def test_parameters_documented(name, entry):
    qualname, obj = entry
    if inspect.isclass(obj) and issubclass(obj, enum.Enum):
        pytest.skip("an enumeration: its members are its documentation")
    if inspect.isclass(obj) and issubclass(obj, BaseException) and _own_init(obj) is None:
        pytest.skip("an exception without its own constructor")
    if inspect.isclass(obj) and not _has_own_signature(obj):
        pytest.skip("no constructor of its own")
    missing = _undocumented(obj)
    assert missing is not None, f"{qualname} has no numpydoc Parameters section"
    assert not missing, f"{qualname}: parameters not in its Parameters section: {missing}"


@pytest.mark.parametrize("name, entry", [e for e in PUBLIC if inspect.isfunction(e[1][1])],
                         ids=[n for n, e in PUBLIC if inspect.isfunction(e[1])])
def test_functions_have_returns(name, entry):
    qualname, obj = entry
    doc = NumpyDocString(_doc(obj))
    assert doc["Returns"] or doc["Yields"], f"{qualname} has no Returns section"


@pytest.mark.parametrize("name, entry", PUBLIC, ids=IDS)
def test_examples(name, entry):
    qualname, obj = entry
    assert NumpyDocString(_doc(obj))["Examples"], f"{qualname} has no Examples section"
    examples, failed, report = _run_examples(obj, qualname)
    assert examples, f"{qualname}'s Examples section has no >>> lines"
    assert failed == 0, f"{qualname}'s examples failed:\n{report}"


def _sloppy(a, b, *args, c=1, **kwargs):
    """A function documented badly.

    Parameters
    ----------
    a : int
        Documented.
    *args
        Documented as such.

    Returns
    -------
    int

    Examples
    --------
    >>> 1 + 1
    3
    """


def _careful(a, **kwargs):
    """A function documented well.

    Parameters
    ----------
    a : float
        The number.
    **kwargs
        Passed on.

    Returns
    -------
    float

    Examples
    --------
    >>> round(2 / 3, 3)
    0.667
    >>> list(range(20))
    [0, 1, ..., 19]
    """


def _validation_config() -> tuple[set, set]:
    import tomllib
    from pathlib import Path
    cfg = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())
    cfg = cfg["tool"]["numpydoc_validation"]
    assert cfg["checks"][0] == "all"
    return set(cfg["checks"][1:]), set(cfg["exclude_PR01"])


@pytest.mark.parametrize("name, entry", PUBLIC, ids=IDS)
def test_numpydoc_validation_passes(name, entry):
    """numpydoc's own validator, with the short ignore list of pyproject.toml."""
    from numpydoc.validate import validate
    ignored, no_pr01 = _validation_config()
    qualified, obj = entry
    errors = validate(f"{obj.__module__}.{obj.__qualname__}")["errors"]
    left = [(code, msg) for code, msg in errors if code not in ignored
            and not (name in no_pr01 and code in ("PR01", "PR02"))]
    assert not left, left


def test_the_checks_can_fail():
    # the helpers catch what they are there for, and pass what is right
    assert _undocumented(_sloppy) == ["b", "c", "**kwargs"]
    assert _undocumented(_careful) == []
    assert _undocumented(lambda x: x) is None
    assert _run_examples(_sloppy, "_sloppy")[:2] == (1, 1)
    assert _run_examples(_careful, "_careful")[:2] == (2, 0)
