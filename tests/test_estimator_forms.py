"""Each estimator owns its forms: a user's estimator gets Euler and RK4, or brings its own.

The estimator here is defined only in this file, as a user writes one: a
nonlinear filter of the measured pose with numba kernels and one
registration, no discrete form written. Its discrete forms are checked
against its own continuous block: the solution under the same held inputs
(per sample by ``scipy.integrate.solve_ivp`` to 1e-12), to which each form
must converge at its order as Ts halves.

Last, the package is read (as python-control's ``tests/kwargs_test.py``
reads its modules) for the built-in estimators' names used as string
literals in code outside their own modules: the registry entries carry what
the rest of the package needs to know.
"""

import ast
import math
from pathlib import Path

import numpy as np
import pytest
from numba import njit
from scipy.integrate import solve_ivp

import nhcontrol
from nhcontrol import ESTIMATORS, BlockKernels, RegistryError, compiled_block
from nhcontrol.blocks.estimators import ESTIMATE_SIGNALS, ESTIMATOR_INPUTS
from nhcontrol.blocks.estimators.discrete import (
    GENERIC_FORMS,
    discrete_block,
    discrete_form,
    discretize,
)
from nhcontrol.commands.args import discretizations
from nhcontrol.spec import resolve

X0 = np.array([0.02, -0.01, 0.45])


@njit
def lag_rhs(t, x, u, p):
    """ẋi = (ui − xi)/τ (1 + c (ui − xi)²): a filter whose pull grows with the error."""
    e0, e1, e2 = u[0] - x[0], u[1] - x[1], u[2] - x[2]
    return (e0 / p[0] * (1.0 + p[1] * e0 * e0), e1 / p[0] * (1.0 + p[1] * e1 * e1),
            e2 / p[0] * (1.0 + p[1] * e2 * e2))


@njit
def lag_out(t, x, u, p):
    d = lag_rhs(t, x, u, p)
    return u[0], u[1], u[2], math.cos(u[2]) * d[0] + math.sin(u[2]) * d[1], d[2]


def lag_estimator(tau=0.02, c=100.0, xhat0=(0.0, 0.0, 0.0), name="estimator"):
    kernels = BlockKernels(out=lag_out, rhs=lag_rhs, params=("lag_tau", "lag_c"),
                           feedthrough=("x_meas", "y_meas", "theta_meas"))
    block = compiled_block(kernels, inputs=ESTIMATOR_INPUTS, outputs=ESTIMATE_SIGNALS,
                           states=("lag_x", "lag_y", "lag_theta"),
                           params={"lag_tau": tau, "lag_c": c}, name=name)
    block.initial_state = np.asarray(xhat0, float)[:3]
    return block


@njit
def lag_midpoint(t, x, u, p):
    """The user's own form: one explicit midpoint step (second order); p = [τ, c, Ts]."""
    h = p[2]
    k1 = lag_rhs(t, x, u, p)
    k2 = lag_rhs(t + 0.5 * h, (x[0] + 0.5 * h * k1[0], x[1] + 0.5 * h * k1[1],
                               x[2] + 0.5 * h * k1[2]), u, p)
    return x[0] + h * k2[0], x[1] + h * k2[1], x[2] + h * k2[2]


def midpoint_form(block, Ts, name=None):
    return discrete_block(block, Ts, lag_midpoint, lambda q: np.array([Ts]), "midpoint", name)


@pytest.fixture
def lag():
    entry = nhcontrol.register_estimator("lag", lambda spec: lag_estimator(xhat0=spec.xhat0),
                                         help="a nonlinear filter of the pose")
    yield entry
    ESTIMATORS.unregister("lag")


@pytest.fixture
def lag_own():
    entry = nhcontrol.register_estimator("lag_own", lambda spec: lag_estimator(xhat0=spec.xhat0),
                                         forms={"midpoint": midpoint_form})
    yield entry
    ESTIMATORS.unregister("lag_own")


def inputs(t):
    """A pose that moves and turns, torques, and meas_fresh = 1."""
    return np.array([0.5 * math.sin(2 * t) + 0.1 * t, 0.3 * (1 - math.cos(2 * t)),
                     0.4 + 1.5 * t, 0.3 * math.sin(3 * t), 0.2 * math.cos(2 * t), 1.0])


def stepped(block, Ts, n):
    """The discrete block's states at k Ts, the inputs held at inputs(k Ts)."""
    x, out = X0.copy(), [X0.copy()]
    for k in range(n):
        x = np.asarray(block.updfcn(k * Ts, x, inputs(k * Ts), {}), float)
        out.append(x)
    return np.array(out)


def continuous(block, Ts, n):
    """The continuous block's own solution with the same held inputs (solve_ivp per sample)."""
    x, out = X0.copy(), [X0.copy()]
    for k in range(n):
        u = inputs(k * Ts)[:5]
        sol = solve_ivp(lambda t, z, u=u: block.updfcn(t, z, u, {}), (k * Ts, (k + 1) * Ts), x,
                        method="DOP853", rtol=1e-12, atol=1e-14)
        x = sol.y[:, -1]
        out.append(x)
    return np.array(out)


def errors(form_of_ts, cont, steps, t_end=0.064):
    return [np.max(np.abs(stepped(form_of_ts(Ts), Ts, round(t_end / Ts))
                          - continuous(cont, Ts, round(t_end / Ts)))) for Ts in steps]


def test_users_estimator_gets_euler_and_rk4_converging_at_their_order(lag):
    """Registered with continuous kernels only, it has rk4 and euler (rk4 recommended);
    each converges to its own continuous block's solution as Ts halves: error ratios near
    2 (Euler, first order) and 16 (RK4, fourth)."""
    assert list(lag.forms) == ["rk4", "euler"]
    assert lag.forms["rk4"] is GENERIC_FORMS["rk4"]
    cont = lag_estimator()
    for method, low, high in (("euler", 1.8, 2.3), ("rk4", 13.0, 19.0)):
        errs = errors(lambda Ts, method=method: discrete_form(
                          resolve("circle", estimator="lag", sample_time=Ts,
                                  discretization=method), Ts, method),
                      cont, (2e-3, 1e-3))
        assert low < errs[0] / errs[1] < high, (method, errs)
        assert errs[1] < (2e-2 if method == "euler" else 1e-6), (method, errs)


def test_users_estimator_runs_sampled_with_its_generic_form(lag):
    """simulate(..., discretization="rk4") is the continuous block stepped by RK4 (the
    default of a sampled loop) to rounding, on the compiled path (the filter made linear,
    c = 0: its cubic pull on the circle's 0.7 m initial error would be too fast for 1 ms)."""
    kw = dict(estimator="lag", sample_time=1e-3, t_final=0.3, params={"lag_c": 0.0})
    rk4 = nhcontrol.simulate("circle", discretization="rk4", **kw)
    held = nhcontrol.simulate("circle", **kw)
    assert rk4.params["discretization"] == "rk4" and held.params["discretization"] is None
    labels = [k for k in held.output_labels if k in rk4.output_labels]  # + meas_fresh
    a = np.array([rk4.outputs[rk4.output_labels.index(k)] for k in labels])
    b = np.array([held.outputs[held.output_labels.index(k)] for k in labels])
    assert np.ptp(b[labels.index("v_hat")]) > 0.1  # a real transient
    assert np.max(np.abs(a - b) / (1 + np.abs(b).max(axis=1, keepdims=True))) < 1e-12


def test_users_own_discrete_form_is_used_and_recommended(lag_own):
    """A form given at registration comes first (the recommended one: "auto"), the generic
    ones after it; the loop's block steps with the user's kernel, which converges at its
    second order (ratio near 4)."""
    assert list(lag_own.forms) == ["midpoint", "rk4", "euler"]
    spec = resolve("circle", estimator="lag_own", sample_time=1e-3, discretization="auto")
    assert spec.discretization == "midpoint"
    block = discrete_form(spec, 1e-3, spec.discretization)
    assert block.kernels.update is lag_midpoint and block.discretization == "midpoint"
    errs = errors(lambda Ts: discretize(lag_estimator(), Ts, "midpoint", forms=lag_own.forms),
                  lag_estimator(), (2e-3, 1e-3))
    assert 3.6 < errs[0] / errs[1] < 4.5, errs
    assert "midpoint" in discretizations()  # the command line's choices follow the registry


def test_a_form_the_estimator_does_not_have_is_one_line_naming_its_forms(lag):
    for name, has in (("lag", "auto, rk4, euler"), ("hgo", "auto, zoh, rk4, euler"),
                      ("sta", "auto, implicit, rk4, euler")):
        wrong = "implicit" if name != "sta" else "zoh"
        with pytest.raises(ValueError) as err:
            resolve("circle", estimator=name, sample_time=1e-3, discretization=wrong)
        assert str(err.value) == (f"discretization {wrong!r} does not apply to the {name!r} "
                                  f"estimator; it has: {has}")
    with pytest.raises(ValueError, match=r"^the 'state' estimator has no discrete-time forms "
                                         r"\(discretization applies to hgo, ehgo, sta, lag\)$"):
        resolve("circle", estimator="state", sample_time=1e-3, discretization="auto")
    with pytest.raises(ValueError, match="^unknown discretization 'zoh' for the 'lag' estimator; "
                                         "choose one of rk4, euler or 'auto' \\(= rk4\\)$"):
        discretize(lag_estimator(), 1e-3, "zoh", forms=ESTIMATORS["lag"].forms, label="'lag'")


@pytest.mark.parametrize("fields, message", [
    (dict(forms={"a b": midpoint_form}), "form name 'a b' must be a Python identifier"),
    (dict(forms={"auto": midpoint_form}), "form name 'auto' must be a Python identifier other"),
    (dict(forms={"mine": 3}), "form 'mine' must be callable form\\(block, Ts, name\\)"),
    (dict(forms=[midpoint_form]), "forms must be a mapping"),
    (dict(needs=("legs",)), "unknown need\\(s\\) \\['legs'\\]; known: wheels"),
    (dict(needs="wheels"), "needs must be a sequence of names"),
    (dict(linear={"h11": 1.0}), "linear must be a LinearForm, got dict"),
    (dict(forms={"broken": lambda block, Ts, name: 1 / 0}),
     "its 'broken' form failed at Ts = 1 ms: ZeroDivisionError"),
])
def test_bad_form_fields_are_refused_in_one_line_and_nothing_is_registered(fields, message):
    with pytest.raises(RegistryError, match=message) as err:
        nhcontrol.register_estimator("lag_bad", lambda spec: lag_estimator(), **fields)
    assert "\n" not in str(err.value)
    assert "lag_bad" not in ESTIMATORS


# ------------------------------------------------ the names stay in their modules

PACKAGE = Path(nhcontrol.__file__).resolve().parent
#: The built-in estimators whose names must not steer code outside their own modules.
OWNED = {"hgo": "blocks/estimators/hgo.py", "ehgo": "blocks/estimators/ehgo.py",
         "sta": "blocks/estimators/sta.py", "odometry": "blocks/estimators/odometry.py"}
#: The paper's case study names its observers by design.
ALLOWED_DIRS = ("paper/",)
#: Literals that are not the estimator's name but a word of a file format, and why.
ALLOWED = {("analysis/report.py", "hgo"): "the analysis report's JSON key of the equivalent "
                                          "HGO's gains (docs/analysis.md, observer.equivalence)"}


def _docstrings(tree):
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                out.add(id(body[0].value))
    return out


def _defaults(tree):
    """Constants that only set a default: a parameter's default, ``add_argument(default=…)``,
    a sub-command's default estimator (``add_loop_options(p, estimator=…)``)."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            out |= {id(d) for d in node.args.defaults + node.args.kw_defaults if d is not None}
        elif isinstance(node, ast.Call):
            callee = getattr(node.func, "attr", getattr(node.func, "id", ""))
            for kw in node.keywords:
                if kw.arg == "default" or (callee == "add_loop_options" and kw.arg == "estimator"):
                    out.add(id(kw.value))
    return out


def _registrations(tree):
    """The keys of a system registration's own blocks (``SystemEntry(blocks={(kind, name):
    build})``): registering a system's block for an estimator names it."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "id", "") == "SystemEntry":
            for kw in node.keywords:
                if kw.arg == "blocks":
                    out |= {id(c) for c in ast.walk(kw.value) if isinstance(c, ast.Constant)}
    return out


def estimator_names_in_code():
    """``(file, line, name)`` of every string literal equal to an owned name outside its module."""
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE).as_posix()
        if rel.startswith(ALLOWED_DIRS) or "__pycache__" in path.parts:  # generated loops
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"))
        skip = _docstrings(tree) | _defaults(tree) | _registrations(tree)
        for node in ast.walk(tree):
            if (isinstance(node, ast.Constant) and isinstance(node.value, str)
                    and node.value in OWNED and OWNED[node.value] != rel
                    and id(node) not in skip and (rel, node.value) not in ALLOWED):
                found.append((rel, node.lineno, node.value))
    return found


def test_no_estimator_name_steers_code_outside_its_own_module():
    """Outside its module an estimator's name appears only in registration (its own; a
    system's block for it), documentation (docstrings) and defaults; everything else reads
    the registry entries (forms, linear, tradeoff, needs)."""
    assert estimator_names_in_code() == []


def test_the_name_check_can_fail(tmp_path, monkeypatch):
    """The check sees a name in code (a comparison), and not in a docstring or a default."""
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "mod.py").write_text('"""Uses "hgo" in prose."""\n\n\ndef f(est="sta"):\n'
                                '    """Default sta."""\n    return est == "odometry"\n')
    monkeypatch.setitem(globals(), "PACKAGE", pkg)
    assert estimator_names_in_code() == [("mod.py", 6, "odometry")]
