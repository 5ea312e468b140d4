"""The public API's docstrings: numpydoc sections that name every parameter, and Examples
that run.

Modelled on python-control's ``tests/docstrings_test.py``: for every function and class
of ``nhcontrol.__all__`` and ``nhcontrol.blocks.__all__``, the docstring exists, its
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

#: Names documented on the branch r24-doc-blocks (nhcontrol/blocks/**, nhcontrol/systems/**);
#: their Parameters and Examples checks are skipped until it is merged. The lead removes this
#: set after the merge.
PENDING = {
    "BlockKernels", "compiled_block", "DerivedParameters", "DerivedModel", "derived_plant",
    "derived_system", "Path", "circle", "lemniscate", "posture", "path_from_callable",
    "reference_generator", "disturbance_source", "sensor", "wmr_plant", "state_estimator",
    "hgo_estimator", "ehgo_estimator", "ekf_estimator", "sta_estimator", "observer_estimator",
    "bsmc_controller", "backstepping_controller", "BSMCGains", "BacksteppingGains",
    "torque_lag", "rate_limiter", "dc_motor", "WMRParameters",
}
PENDING_REASON = "documented in r24-doc-blocks"


def _public():
    """(qualified name, object) of every function and class of both ``__all__`` lists."""
    out = {}
    for module in (nhcontrol, nhcontrol.blocks):
        for name in module.__all__:
            obj = getattr(module, name)
            if inspect.isclass(obj) or inspect.isfunction(obj):
                out.setdefault(name, (f"{module.__name__}.{name}", obj))
    return sorted(out.items())


PUBLIC = _public()
IDS = [name for name, _ in PUBLIC]


def _skip_pending(name):
    if name in PENDING:
        pytest.skip(PENDING_REASON)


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


@pytest.mark.parametrize("name, entry", PUBLIC, ids=IDS)
def test_parameters_documented(name, entry):
    _skip_pending(name)
    qualname, obj = entry
    if inspect.isclass(obj) and issubclass(obj, enum.Enum):
        pytest.skip("an enumeration: its members are its documentation")
    if inspect.isclass(obj) and issubclass(obj, BaseException) and _own_init(obj) is None:
        pytest.skip("an exception without its own constructor")
    if inspect.isclass(obj) and not _has_own_signature(obj):
        pytest.skip("no constructor of its own")
    params = _signature_parameters(obj)
    if not params:
        return
    docs = [NumpyDocString(_doc(obj))]
    if inspect.isclass(obj) and _own_init(obj) is not None and _doc(_own_init(obj)):
        docs.append(NumpyDocString(_doc(_own_init(obj))))
    documented = set()
    for doc in docs:
        documented |= _documented_names(doc["Parameters"])
        documented |= _documented_names(doc["Other Parameters"])
        if inspect.isclass(obj):  # a dataclass's fields are its parameters
            documented |= _documented_names(doc["Attributes"])
    assert documented, f"{qualname} has no numpydoc Parameters section"
    text = "\n".join(_doc(o) for o in [obj] + ([_own_init(obj)] if inspect.isclass(obj)
                                              and _own_init(obj) else []))
    missing = []
    for p in params:
        if p.kind is p.VAR_POSITIONAL:
            # documented as such: ``*args`` in the section, or mentioned in the text
            if f"*{p.name}" not in documented and f"*{p.name}" not in text:
                missing.append(f"*{p.name}")
        elif p.kind is p.VAR_KEYWORD:
            if f"**{p.name}" not in documented and f"**{p.name}" not in text:
                missing.append(f"**{p.name}")
        elif p.name not in documented:
            missing.append(p.name)
    assert not missing, f"{qualname}: parameters not in its Parameters section: {missing}"


@pytest.mark.parametrize("name, entry", [e for e in PUBLIC if inspect.isfunction(e[1][1])],
                         ids=[n for n, e in PUBLIC if inspect.isfunction(e[1])])
def test_functions_have_returns(name, entry):
    _skip_pending(name)
    qualname, obj = entry
    doc = NumpyDocString(_doc(obj))
    assert doc["Returns"] or doc["Yields"], f"{qualname} has no Returns section"


@pytest.mark.parametrize("name, entry", PUBLIC, ids=IDS)
def test_examples(name, entry):
    _skip_pending(name)
    qualname, obj = entry
    doc = NumpyDocString(_doc(obj))
    assert doc["Examples"], f"{qualname} has no Examples section"
    finder = doctest.DocTestFinder(recurse=False)
    runner = doctest.DocTestRunner(
        optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    tests = finder.find(obj, qualname, globs={"np": np, "nhcontrol": nhcontrol})
    examples = sum(len(t.examples) for t in tests)
    assert examples, f"{qualname}'s Examples section has no >>> lines"
    report = []
    for test in tests:
        runner.run(test, out=report.append)
    result = runner.summarize(verbose=False)
    assert result.failed == 0, f"{qualname}'s examples failed:\n" + "".join(report)
