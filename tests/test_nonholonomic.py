"""The generic reduction (Eq. 10) and normal form (Eqs. 11–19), tested as mathematics.

Two systems of the class: the paper's WMR and a Chaplygin sleigh (a blade
at distance ``a`` behind the centre of mass), so that nothing here passes
only because of the WMR's structure.
"""

import numpy as np
import pytest
import sympy as sp
from conftest import random_states

from nhcontrol.systems.nonholonomic import NonholonomicSystem
from nhcontrol.systems.wmr_symbolic import wmr_description

WMR_NOMINAL = np.array([0.05, 4.0, 0.135, 0.05, 2.5])
WMR_TRUE = WMR_NOMINAL * [0.9, 1.15, 1.05, 0.8, 1.2]


def sleigh_description(simplify=True):
    """Chaplygin sleigh: −ẋ sin θ + ẏ cos θ − a θ̇ = 0, thrust along the blade and a torque."""
    x, y, th = sp.symbols("x y theta", real=True)
    xd, yd, thd = sp.symbols("x_dot y_dot theta_dot", real=True)
    m, inertia, a = params = sp.symbols("m I a", positive=True)
    c, s = sp.cos(th), sp.sin(th)
    return NonholonomicSystem(
        q=(x, y, th), qdot=(xd, yd, thd), J=[[-s, c, -a]],
        S=[[c, -a * s], [s, a * c], [0, 1]], Q=sp.eye(2),
        M=sp.diag(m, m, inertia), V=sp.zeros(3, 3), B=[[c, 0], [s, 0], [0, 1]],
        params=params, outputs=[th, x * c + y * s], nominal=[1.0, 0.5, 0.3],
        simplify=simplify, name="Chaplygin sleigh")


@pytest.fixture(scope="module")
def wmr_sys():
    return wmr_description()


@pytest.fixture(scope="module")
def sleigh():
    return sleigh_description()


@pytest.fixture(scope="module", params=["wmr", "sleigh"])
def system_and_params(request, wmr_sys, sleigh):
    if request.param == "wmr":
        return wmr_sys, WMR_TRUE
    return sleigh, np.array([1.3, 0.4, 0.25])


def time_derivative(fun, x, xdot, h=1e-6):
    """d/dt fun(x(t)) along ẋ = xdot by central differences."""
    return (fun(x + h * xdot) - fun(x - h * xdot)) / (2 * h)


def numeric(system, expr):
    return sp.lambdify([list(system.x), list(system.params)], expr, modules="numpy")


def description_kwargs(system, **changes):
    kwargs = dict(q=system.q, qdot=system.qdot, J=system.J, S=system.S, Q=system.Q,
                  M=system.M, V=system.V, B=system.B, params=system.params,
                  varpi=system.varpi, simplify=False)
    kwargs.update(changes)
    return kwargs


# --- construction and validation ---------------------------------------------


def test_wmr_description_layout(wmr_sys):
    from nhcontrol.systems.wmr import PARAMETER_NAMES

    assert [str(s) for s in wmr_sys.params] == list(PARAMETER_NAMES) == ["r", "m", "L", "d", "I"]
    assert (wmr_sys.n, wmr_sys.m, wmr_sys.k) == (3, 1, 2)
    assert [str(s) for s in wmr_sys.x] == ["x", "y", "theta", "omega_r", "omega_l"]
    assert wmr_sys.Bbar == sp.eye(2)  # Cᵀ B = I: wheel torques drive wheel speeds


@pytest.mark.parametrize("change, message", [
    (lambda s: {"J": [[1, 2]]}, r"J must be m x 3"),
    (lambda s: {"J": sp.zeros(3, 3)}, r"J must be m x 3 with 1 <= m < 3"),
    (lambda s: {"S": s.S[:, 0]}, r"S must be 3x2"),
    (lambda s: {"Q": sp.eye(3)}, r"Q must be 2x2"),
    (lambda s: {"M": sp.eye(2)}, r"M must be 3x3"),
    (lambda s: {"V": sp.zeros(3, 2)}, r"V must be 3x3"),
    (lambda s: {"B": s.B[:, 0]}, r"B must be 3x2"),
    (lambda s: {"qdot": s.qdot[:2]}, r"qdot must have 3 symbols"),
    (lambda s: {"q": (s.q[0], s.q[0], s.q[2])}, r"repeated"),
    (lambda s: {"q": ("x", "y", "theta")}, r"sympy Symbols"),
    (lambda s: {"varpi": s.q[:2]}, r"distinct"),
    (lambda s: {"nominal": [1.0, 2.0]}, r"nominal must have 5 values"),
    (lambda s: {"S": [[1, 0], [0, 0], [0, 1]]}, r"J\(q\) S\(q\) is not identically zero"),
    (lambda s: {"M": s.M + sp.eye(3) * sp.Symbol("mystery")}, r"M depends on \['mystery'\]"),
    (lambda s: {"Q": s.Q * s.q[2]}, r"Q must be constant"),
    (lambda s: {"B": s.B * s.qdot[2]}, r"B depends on \['theta_dot'\]"),
    (lambda s: {"S": sp.Matrix([[s.S[0, 0]] * 2, [s.S[1, 0]] * 2, [0, 0]])}, r"C\(q\).*rank below"),
])
def test_bad_descriptions_raise_clear_errors(wmr_sys, change, message):
    with pytest.raises(ValueError, match=message):
        NonholonomicSystem(**description_kwargs(wmr_sys, **change(wmr_sys)))


def test_js_zero_needs_trigonometric_simplification(sleigh):
    # a sin²θ + a cos²θ − a: zero only after simplification, and accepted
    assert sp.expand(sleigh.J * sleigh.S) != sp.zeros(1, 2)


# --- the reduced model (Eq. 10) --------------------------------------------------


def test_reduced_model_satisfies_the_constraint(rng, system_and_params):
    system, p = system_and_params
    f = system.rhs()
    for x in random_states(rng, 200):
        qdot = f(x, rng.uniform(-5, 5, 2), rng.uniform(-5, 5, 2), p)[:3]
        res = system.constraint_residual(x, p)
        assert abs(res[0]) <= 1e-12 * (1 + np.linalg.norm(qdot))


def test_reduced_model_solves_the_euler_lagrange_equation(rng, system_and_params):
    """M q̈ + V q̇ + B τd − B τ = −Jᵀλ: its residual has no component along S."""
    system, p = system_and_params
    f = system.rhs()
    el = numeric(system, (system.M, system.B, system.S))
    worst = 0.0
    for x in random_states(rng, 200):
        tau, taud = rng.uniform(-10, 10, 2), rng.uniform(-5, 5, 2)
        xdot = f(x, tau, taud, p)
        qddot = time_derivative(lambda s, tau=tau, taud=taud: f(s, tau, taud, p)[:3], x, xdot)
        qdot = xdot[:3]
        M, B, S = el(x, p)
        V = numeric(system, system.V.subs(dict(zip(system.qdot, qdot))))(x, p)
        force = np.asarray(M, float) @ qddot + np.asarray(V, float) @ qdot
        res = force - np.asarray(B, float) @ (tau - taud)
        scale = np.linalg.norm(force) + np.linalg.norm(np.asarray(B, float) @ (tau - taud))
        worst = max(worst, np.linalg.norm(np.asarray(S, float).T @ res) / scale)
    assert worst < 1e-7


def test_numeric_matrices_match_the_reduction(wmr_sys):
    x = np.array([0.3, -0.2, 0.7, 4.0, -3.0])
    C, N, F, Bbar = wmr_sys.matrices(x, WMR_NOMINAL)
    qdot, N2, Fw, Bbar2 = wmr_sys.reduced_terms(x, WMR_NOMINAL)
    np.testing.assert_allclose(C @ x[3:], qdot, rtol=1e-14)
    np.testing.assert_allclose(F @ x[3:], Fw, rtol=1e-14)
    np.testing.assert_array_equal(N, N2)
    np.testing.assert_array_equal(Bbar, Bbar2)
    np.testing.assert_allclose(N, N.T)
    assert np.all(np.linalg.eigvalsh(N) > 0)  # Cᵀ M C inherits M's definiteness


# --- the normal form (Eqs. 11–19) ------------------------------------------------


def test_normal_form_matches_chain_rule(rng, system_and_params):
    """Ż from the derived drift and β equals dT(x(t))/dt along the reduced model."""
    system, p = system_and_params
    nf, f = system.normal_form(), system.rhs()
    worst = 0.0
    for x in random_states(rng, 200):
        tau, taud = rng.uniform(-10, 10, 2), rng.uniform(-5, 5, 2)
        chain = time_derivative(lambda s: nf.transform(s, p), x, f(x, tau, taud, p))
        zdot = nf.zdot(x, tau, taud, p)
        worst = max(worst, np.linalg.norm(chain - zdot) / np.linalg.norm(zdot))
    assert worst <= 1e-7


def test_terms_split_the_second_derivative(rng, system_and_params):
    system, p = system_and_params
    nf = system.normal_form()
    for x in random_states(rng, 20):
        alpha, gamma, beta = nf.terms(x, p)
        np.testing.assert_array_equal(nf.drift(x, p), alpha + gamma)
        np.testing.assert_array_equal(nf.beta(x, p), beta)
        u = np.array([1.0, -2.0])
        np.testing.assert_allclose(nf.zdot(x, u, 0 * u, p)[[2, 4]], alpha + gamma + beta @ u)


def test_jacobian_matches_finite_differences(rng, system_and_params):
    system, p = system_and_params
    nf = system.normal_form()
    for x in random_states(rng, 10):
        numeric_jac = np.column_stack([time_derivative(lambda s: nf.transform(s, p), x, e)
                                       for e in np.eye(5)])
        np.testing.assert_allclose(nf.jacobian(x, p), numeric_jac, rtol=1e-6, atol=1e-8)


def test_T_is_a_diffeomorphism_on_random_samples(rng, system_and_params):
    system, p = system_and_params
    system.normal_form().check_diffeomorphism(random_states(rng, 200), p)


def test_check_diffeomorphism_names_the_failing_point(rng, wmr_sys):
    x, y, th = wmr_sys.q
    nf = wmr_sys.normal_form(internal=[(x * sp.sin(th) - y * sp.cos(th)) ** 2])
    samples = random_states(rng, 5)
    nf.check_diffeomorphism(samples, WMR_NOMINAL)  # η ≠ 0 there: fine
    samples[3, :3] = [1.0, 0.0, 0.0]  # η = 0: ∂(η²)/∂q = 0
    failing = r"not a local diffeomorphism at sample 3, x = \[ ?1\. +0\. +0\."
    with pytest.raises(ValueError, match=failing):
        nf.check_diffeomorphism(samples, WMR_NOMINAL)
    with pytest.raises(ValueError, match="samples must have 5 columns"):
        nf.check_diffeomorphism(samples[:, :3], WMR_NOMINAL)


def test_default_outputs_follow_eq_11(sleigh):
    # without outputs, h = Sᵀ(q) q and η = J(q) q (Eqs. 11, 17)
    system = NonholonomicSystem(**description_kwargs(sleigh, nominal=[1.0, 0.5, 0.3]))
    nf = system.normal_form()
    assert sp.simplify(nf.h - system.S.T * sp.Matrix(system.q)) == sp.zeros(2, 1)
    assert nf.psi == system.J * sp.Matrix(system.q)


@pytest.mark.parametrize("outputs, internal, message", [
    (lambda q, w: [q[2], w[0]], None, r"y2 = omega_r .* relative degree one; outside the class"),
    (lambda q, w: [q[2], q[0] * sp.cos(q[2]) + q[1] * sp.sin(q[2])], lambda q, w: [q[0] + w[1]],
     r"eta1 .* outside the class \(Eq. 16\)"),
    (lambda q, w: [q[2], 2 * q[2]], None, r"singular at every sampled point.*outside the class"),
    # the internal coordinate as an output: Φ rows proportional everywhere
    (lambda q, w: [q[2], q[0] * sp.sin(q[2]) - q[1] * sp.cos(q[2])], None,
     r"singular at every sampled point.*outside the class"),
    (lambda q, w: [q[2], sp.Integer(7)], None, r"y2 = 7 has L_g L_f h = 0 .* outside the class"),
    (lambda q, w: [q[2]], None, r"outputs must have 2 entries"),
    (lambda q, w: [q[2], sp.Symbol("x_dot")], None, r"write velocities as varpi"),
])
def test_systems_outside_the_class_are_rejected(wmr_sys, outputs, internal, message):
    q, w = wmr_sys.q, wmr_sys.varpi
    with pytest.raises(ValueError, match=message):
        wmr_sys.normal_form(outputs(q, w), None if internal is None else internal(q, w))


def test_singular_input_matrix_is_outside_the_class(wmr_sys):
    c, s = sp.cos(wmr_sys.q[2]), sp.sin(wmr_sys.q[2])
    one_wheel = sp.Matrix([[c, 0], [s, 0], [wmr_sys.params[2], 0]]) / wmr_sys.params[0]
    system = NonholonomicSystem(**description_kwargs(wmr_sys, B=one_wheel))
    with pytest.raises(ValueError, match=r"Bbar singular.*outside the class"):
        system.normal_form(wmr_sys.normal_form().h, wmr_sys.normal_form().psi)


def test_wmr_terms_equal_restored_closed_forms_symbolically(wmr_sys):
    """ᾱ, Γ̄, β̄ of the design notes, in plant coordinates, are exactly the derived ones."""
    x, y, th = wmr_sys.q
    wr, wl = wmr_sys.varpi
    r, m, L, d, inertia = wmr_sys.params
    v, w = r * (wr + wl) / 2, r * (wr - wl) / (2 * L)
    eta, xi21 = x * sp.sin(th) - y * sp.cos(th), x * sp.cos(th) + y * sp.sin(th)
    p3, p4, p5 = L / (r * inertia), 1 / (r * m), m * d / inertia
    expected = (sp.Matrix([0, -w ** 2 * xi21]),
                sp.Matrix([p5 * w * v, -d * w ** 2 - p5 * w * eta * v]),
                sp.Matrix([[p3, -p3], [p4 - p3 * eta, p4 + p3 * eta]]))
    derived = wmr_sys.normal_form().symbolic_terms(simplify=False)
    for got, want in zip(derived, expected):
        assert sp.simplify(got - want) == sp.zeros(*want.shape)


def test_symbolic_terms_agree_with_numeric_terms(rng, sleigh):
    nf = sleigh.normal_form()
    sym = numeric(sleigh, tuple(nf.symbolic_terms()))
    p = np.array([1.3, 0.4, 0.25])
    for x in random_states(rng, 20):
        for got, want in zip(nf.terms(x, p), sym(x, p)):
            np.testing.assert_allclose(got, np.asarray(want, float).reshape(got.shape),
                                       rtol=1e-12, atol=1e-12)


# --- agreement with the closed-form kernels (nhcontrol.systems.wmr) --------------


def test_generic_reduction_equals_wmr_plant_rhs(rng, wmr_sys):
    wmr = pytest.importorskip("nhcontrol.systems.wmr")
    f = wmr_sys.rhs()
    for x in random_states(rng, 200):
        tau, taud = rng.uniform(-10, 10, 2), rng.uniform(-5, 5, 2)
        closed = wmr.plant_rhs(x, tau, taud, WMR_TRUE)
        np.testing.assert_allclose(f(x, tau, taud, WMR_TRUE), closed, rtol=1e-10,
                                   atol=1e-10 * np.abs(closed).max())


def test_derived_normal_form_equals_wmr_nf_terms(rng, wmr_sys):
    wmr = pytest.importorskip("nhcontrol.systems.wmr")
    nf = wmr_sys.normal_form()
    for x in random_states(rng, 200):
        z = nf.transform(x, WMR_TRUE)
        np.testing.assert_allclose(z, wmr.normal_form(x, WMR_TRUE), rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(wmr.normal_form_inverse(z, WMR_TRUE), x, rtol=1e-10,
                                   atol=1e-10)
        alpha, gamma, beta = nf.terms(x, WMR_TRUE)
        a_c, g_c, b_c = wmr.nf_terms(z, WMR_TRUE)
        scale = 1 + np.abs(a_c + g_c).max()
        np.testing.assert_allclose(alpha + gamma, a_c + g_c, rtol=1e-10, atol=1e-10 * scale)
        np.testing.assert_allclose(beta, b_c, rtol=1e-10, atol=1e-10)
        # the paper's split too: ᾱ = Φ̇ ϖ (kinematic), Γ̄ = −Φ N⁻¹ F ϖ (dynamic)
        np.testing.assert_allclose(alpha, a_c, rtol=1e-10, atol=1e-10 * scale)
