"""A derived normal form: the WMR against its closed forms, and a second system.

The blocks are the ones the WMR runs, rebound to the derived model's primitive
(:mod:`nhcontrol.systems.model`); they are checked against the closed forms (the
derived WMR) and against the lambdified NumPy reduction (both systems).

The second system is the inertial differential drive of
``nhcontrol.systems.examples`` (wheel angles in q, n = 5, m = 3). The
symbolic derivations are built once per module (fixtures). Closed-loop
bounds are the measured values with a margin of about two (see
``docs/generic.md`` for the numbers and the command).
"""

import control as ct
import numpy as np
import pytest
import sympy as sp
from conftest import random_states

from nhcontrol import DerivedParameters, simulate
from nhcontrol.blocks import estimators as est
from nhcontrol.blocks.bsmc import BSMCGains, bsmc_controller, bsmc_terms, estimate_to_normal
from nhcontrol.blocks.derived import derived_plant
from nhcontrol.blocks.estimators.hgo import hgo_injection
from nhcontrol.blocks.plant import wmr_plant
from nhcontrol.blocks.references import circle
from nhcontrol.metrics import position_error
from nhcontrol.plotting import signal
from nhcontrol.simulate import build
from nhcontrol.systems import wmr
from nhcontrol.systems.derived import DerivedModel
from nhcontrol.systems.examples import (
    INERTIAL_DDR_NOMINAL,
    coriolis_matrix,
    equivalent_wmr_parameters,
    inertial_ddr_description,
    reduced_inertia,
)
from nhcontrol.systems.wmr import WMRParameters
from nhcontrol.systems.wmr_symbolic import wmr_description

P0 = WMRParameters().array
TRUE = WMRParameters().scaled(1.2)
DDR0 = INERTIAL_DDR_NOMINAL
DDR_COUPLED = DDR0.copy()
DDR_COUPLED[3] = 0.01  # chassis CoM 1 cm left of the centre line


@pytest.fixture(scope="module")
def wmr_model():
    return DerivedModel(wmr_description())


@pytest.fixture(scope="module")
def ddr():
    return DerivedModel(inertial_ddr_description())


def random_estimates(rng, n):
    """[x, y, θ, v, ω] with moderate speeds."""
    return np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-3, 3, n),
                            rng.uniform(-np.pi, np.pi, n), rng.uniform(-2, 2, n),
                            rng.uniform(-3, 3, n)])


def ddr_states(rng, n):
    """Inertial-drive states [x, y, θ, φr, φl, ωr, ωl]."""
    base = random_states(rng, n)
    return np.column_stack([base[:, :3], rng.uniform(-50, 50, (n, 2)), base[:, 3:]])


def late(resp, t0, t1=np.inf):
    return (resp.time >= t0) & (resp.time <= t1)


# --- the derived WMR equals the hand-written blocks --------------------------------


def test_wmr_model_coordinates_and_torque_equal_closed_forms(rng, wmr_model):
    for x in random_states(rng, 100):
        z = wmr.normal_form(x, TRUE.array)
        np.testing.assert_allclose(wmr_model.state_from_normal(z, TRUE.array), x,
                                   rtol=1e-10, atol=1e-10)
        v, w = wmr.wheel_to_body(x[3], x[4], TRUE.array)
        np.testing.assert_allclose(wmr_model.estimate_from_state(x, TRUE.array),
                                   [*x[:3], v, w], rtol=1e-12, atol=1e-12)
        u = rng.uniform(-20, 20, 2)
        want = wmr.linearizing_torque(u, z, P0)
        np.testing.assert_allclose(wmr_model.linearizing_torque(u, z, P0), want,
                                   rtol=1e-10, atol=1e-10 * np.abs(want).max())


def test_wmr_blocks_equal_hand_written_blocks(rng, wmr_model):
    system = wmr_model.system
    pairs = [(derived_plant(system, TRUE.array), wmr_plant(TRUE)),
             (bsmc_controller(BSMCGains(delta=0.01), wmr_model.parameters(), model=wmr_model),
              bsmc_controller(BSMCGains(delta=0.01)))]
    for mine, theirs in pairs:
        assert (mine.input_labels, mine.output_labels, mine.state_labels) == (
            theirs.input_labels, theirs.output_labels, theirs.state_labels)
        assert set(theirs.params) <= set(mine.params)
    (plant, plant_h), (ctrl, ctrl_h) = pairs
    path = circle()
    for x, e in zip(random_states(rng, 50), random_estimates(rng, 50)):
        u = np.concatenate([rng.uniform(-10, 10, 2), rng.uniform(-5, 5, 2)])
        want = plant_h.dynamics(0, x, u)
        np.testing.assert_allclose(plant.dynamics(0, x, u), want, rtol=1e-10,
                                   atol=1e-10 * np.abs(want).max())
        # the body speeds every plant outputs: the derived q̇ = C ϖ against the closed form
        np.testing.assert_allclose(plant.output(0, x, u), plant_h.output(0, x, u), rtol=1e-12,
                                   atol=1e-12)
        ref = path(rng.uniform(0, 100))
        e[:3] = ref[:3] + rng.normal(0, [0.1, 0.1, 0.2])  # near the path: C1 holds
        want = ctrl_h.output(0, [], np.concatenate([e, ref]))
        np.testing.assert_allclose(ctrl.output(0, [], np.concatenate([e, ref])), want,
                                   rtol=1e-10, atol=1e-10 * np.abs(want).max())
    # params override the nominal model, as in a simulation
    prm = {"ctrl_m": 5.0, "bsmc_k1": 2.0}
    inp = np.concatenate([e, ref])
    np.testing.assert_allclose(ctrl.output(0, [], inp, params=prm),
                               ctrl_h.output(0, [], inp, params=prm), rtol=1e-10)


def test_wmr_hgo_equals_hand_written_hgo(rng, wmr_model):
    hgo = est.hgo_estimator(**est.HGO_POSTURE, xhat0=est.XHAT0_POSTURE,
                            p0=wmr_model.parameters(), model=wmr_model)
    hgo_h = est.hgo_estimator(**est.HGO_POSTURE, xhat0=est.XHAT0_POSTURE)
    assert (hgo.input_labels, hgo.state_labels, hgo.output_labels) == (
        hgo_h.input_labels, hgo_h.state_labels, hgo_h.output_labels)
    assert set(hgo.params) == set(hgo_h.params)
    np.testing.assert_array_equal(hgo.initial_state, hgo_h.initial_state)
    for x in random_states(rng, 50):
        zh = wmr.normal_form(x, P0) + rng.normal(0, 0.3, 5)
        u = np.concatenate([x[:3] + rng.normal(0, 0.1, 3), rng.uniform(-5, 5, 2)])
        for prm in ({}, {"hgo_eps1": 0.05, "hgo_m": 5.0}):
            want = hgo_h.dynamics(0, zh, u, params=prm)
            # |want| ~ 1/ε² × error: relative rounding of the composition
            np.testing.assert_allclose(hgo.dynamics(0, zh, u, params=prm), want, rtol=1e-10,
                                       atol=1e-12 * np.abs(want).max())
        np.testing.assert_allclose(hgo.output(0, zh, u), hgo_h.output(0, zh, u), rtol=1e-12)
    with pytest.raises(ValueError, match="eps2"):
        hgo.dynamics(0, zh, u, params={"hgo_eps2": -1.0})


@pytest.mark.slow  # long; runs with -m slow
def test_derived_wmr_closed_loop_matches_hand_written():
    """State-feedback circle, +20 % parameters, disturbance, 5 s, tight tolerances."""
    hand = build("circle", estimator="state", uncertainty=0.2)
    derived = build("circle", estimator="state", uncertainty=0.2, system="wmr_derived")
    loop, x0 = derived.loop, derived.x0
    np.testing.assert_array_equal(x0, hand.x0)
    t = np.linspace(0, 5, 501)
    kw = dict(solve_ivp_method="LSODA",
              solve_ivp_kwargs=dict(rtol=1e-10, atol=1e-12, max_step=0.01))
    a = ct.input_output_response(hand.loop, t, 0, hand.x0, **kw)
    b = ct.input_output_response(loop, t, 0, x0, **kw)
    assert a.output_labels == b.output_labels
    diff = np.abs(a.states - b.states).max(axis=1)
    assert diff[:3].max() < 1e-8  # pose [m, rad]; measured 3e-10
    assert diff[3:].max() < 1e-6  # wheel speeds [rad/s], peak 80; measured 1e-7
    assert np.abs(signal(a, "tau_r") - signal(b, "tau_r")).max() < 1e-6  # measured 4e-8


# --- the second system: derivation ---------------------------------------------------


def test_christoffel_matrix_reproduces_the_papers_coriolis_terms(rng):
    """V from M alone gives the paper's V q̇ (its restored signs included), Ṁ − 2V skew."""
    system = wmr_description()
    q, qd = system.q, system.qdot
    V = coriolis_matrix(system.M, q, qd)
    assert sp.simplify(V * sp.Matrix(qd) - system.V * sp.Matrix(qd)) == sp.zeros(3, 1)
    Mdot = sum((system.M.diff(qk) * qdk for qk, qdk in zip(q, qd)), sp.zeros(3, 3))
    skew = Mdot - 2 * V
    assert sp.simplify(skew + skew.T) == sp.zeros(3, 3)


def test_inertial_drive_reduced_inertia(ddr):
    """Sᵀ M S in (v, ω) is [[m̄, −m_c e], [−m_c e, Ī]] (docs/generic.md)."""
    s = ddr.system
    r, L, d, e, m_c, m_w, I_c, I_d, I_s = s.params
    expected = sp.Matrix([[m_c + 2 * m_w + 2 * I_s / r ** 2, -m_c * e],
                          [-m_c * e, I_c + m_c * (d ** 2 + e ** 2) + 2 * m_w * L ** 2 + 2 * I_d
                           + 2 * L ** 2 * I_s / r ** 2]])
    assert sp.simplify(s.S.T * s.M * s.S - expected) == sp.zeros(2, 2)
    assert s.Bbar == sp.eye(2)
    m_bar, i_bar, _ = reduced_inertia(DDR0)
    assert m_bar == pytest.approx(5.94) and i_bar == pytest.approx(2.5353565)


def test_inertial_drive_without_lateral_offset_is_an_equivalent_wmr(rng, ddr):
    """e = 0: the pose and wheel speeds move as the paper's WMR with [r, m̄, L, −m_c d/m̄, Ī]."""
    f = ddr.system.rhs()
    for p in (DDR0, DDR0 * rng.uniform(0.8, 1.2, 9)):
        peq = equivalent_wmr_parameters(p)
        for x in ddr_states(rng, 100):
            tau, taud = rng.uniform(-10, 10, 2), rng.uniform(-5, 5, 2)
            xdot = f(x, tau, taud, p)
            want = wmr.plant_rhs(x[[0, 1, 2, 5, 6]], tau, taud, peq)
            np.testing.assert_allclose(xdot[[0, 1, 2, 5, 6]], want, rtol=1e-10,
                                       atol=1e-10 * np.abs(want).max())
            np.testing.assert_array_equal(xdot[3:5], x[5:])  # φ̇ = ϖ
            z = wmr.normal_form(x[[0, 1, 2, 5, 6]], peq)
            for got, exp in zip(ddr.terms(z, p), wmr.nf_terms(z, peq)):
                np.testing.assert_allclose(got, exp, rtol=1e-10, atol=1e-10)
    with pytest.raises(ValueError, match="lateral centre-of-mass offset"):
        equivalent_wmr_parameters(DDR_COUPLED)


def test_lateral_offset_couples_forward_and_heading_channels(rng, ddr):
    """e ≠ 0: [[m̄, −m_c e], [−m_c e, Ī]] (v̇, ω̇) = (m_c d ω² + Fv, −m_c d v ω + Fω)."""
    p = DDR_COUPLED
    r, L, d, e, m_c = p[:5]
    m_bar, i_bar, c = reduced_inertia(p)
    N = np.array([[m_bar, -c], [-c, i_bar]])
    f = ddr.system.rhs()
    for x in ddr_states(rng, 100):
        tau, taud = rng.uniform(-10, 10, 2), rng.uniform(-5, 5, 2)
        v, w = r * (x[5] + x[6]) / 2, r * (x[5] - x[6]) / (2 * L)
        u = tau - taud
        acc = np.linalg.solve(N, [m_c * d * w * w + (u[0] + u[1]) / r,
                                  -m_c * d * v * w + L * (u[0] - u[1]) / r])
        xdot = f(x, tau, taud, p)
        np.testing.assert_allclose(xdot[5:], [(acc[0] + L * acc[1]) / r,
                                              (acc[0] - L * acc[1]) / r], rtol=1e-10)
    # the common-mode disturbance reaches the heading channel: ω̇ = 2 m_c e τd / (r det N)
    z = np.array([0.3, 0.4, 0.5, 0.6, 0.7])
    leak = ddr.terms(z, p).beta @ [1.0, 1.0]
    assert leak[0] == pytest.approx(2 * c / (r * np.linalg.det(N)), rel=1e-12)
    assert ddr.terms(z, DDR0).beta @ [1.0, 1.0] == pytest.approx([0.0, 2 / (r * m_bar)])


def test_inertial_drive_normal_form_is_a_diffeomorphism(rng, ddr):
    nf = ddr.system.normal_form()
    assert (ddr.system.n, ddr.system.m, len(nf.T)) == (5, 3, 7)
    nf.check_diffeomorphism(ddr_states(rng, 200), DDR_COUPLED)
    for x in ddr_states(rng, 50):
        full = nf.transform(x, DDR_COUPLED)
        z = full[[0, 3, 4, 5, 6]]  # η1 and the ξ: what the BSMC sees
        back = ddr.state_from_normal(z, DDR_COUPLED)
        np.testing.assert_allclose(back[[0, 1, 2, 5, 6]], x[[0, 1, 2, 5, 6]], rtol=1e-10,
                                   atol=1e-10)
        np.testing.assert_allclose(ddr.estimate_from_state(x, DDR_COUPLED),
                                   ddr.estimate_from_state(back, DDR_COUPLED), rtol=1e-10,
                                   atol=1e-10)


# --- outside the class, or outside what the BSMC can drive ----------------------------


def test_systems_the_bsmc_cannot_drive_are_rejected(wmr_model):
    from test_nonholonomic import sleigh_description

    sleigh = sleigh_description()
    with pytest.raises(ValueError, match=r"sleigh: internal coordinate eta1 is -a\*theta"):
        DerivedModel(sleigh)  # η = J q (Eq. 17) carries the blade offset a
    x, y, th = sleigh.q
    lateral = sleigh.normal_form(internal=[x * sp.sin(th) - y * sp.cos(th)])
    with pytest.raises(ValueError, match=r"sleigh: d\(eta1\)/dt = .*a.* slip sideways"):
        DerivedModel(sleigh, lateral)  # the blade's point slips: η̇ = ω (ξ21 − a)
    system = wmr_model.system
    x, y, th = system.q
    cases = [(dict(normal_form=system.normal_form([th, x])), r"output y2 is x"),
             (dict(normal_form=system.normal_form(internal=[x * sp.sin(th) + y])),
              r"internal coordinate eta1"),
             (dict(pose=(y, x, th)), r"output y2"),
             (dict(pose=(x, y)), r"pose must be three")]
    for kwargs, message in cases:
        with pytest.raises(ValueError, match=message):
            DerivedModel(system, **kwargs)


def test_singular_decoupling_matrix_is_reported(wmr_model):
    p = WMRParameters(I=1e14).array  # heading gain P3 = L/(r I) ~ 1e-15: β̄ singular
    with pytest.raises(ValueError, match="beta is singular.*outside the class"):
        wmr_model.linearizing_torque(np.ones(2), np.full(5, 0.1), p)


# --- the second system in closed loop (measured bounds, docs/generic.md) ---------------
# simulate(system="inertial_ddr"): +20 % parameters by default, the scenarios' settings


def _params(values):
    return DerivedParameters(tuple(map(str, inertial_ddr_description().params)), tuple(values))


def test_a_derived_system_refuses_blocks_that_need_the_wmrs_own_model():
    with pytest.raises(ValueError, match="the 'ekf' estimator needs wmr_dynamics, which the "
                                         "'inertial_ddr' system does not provide"):
        simulate("circle", system="inertial_ddr", estimator="ekf", sample_time=1e-3)


def test_inertial_drive_tracks_the_circle_with_state_feedback(ddr):
    resp = simulate("circle", system="inertial_ddr", t_final=10)
    assert position_error(resp)[late(resp, 5)].max() < 2e-3  # measured 1.02e-3
    assert np.abs(signal(resp, "s1")[late(resp, 5)]).max() < 1e-5  # heading undisturbed


def test_lateral_offset_leaks_the_disturbance_into_the_heading(ddr):
    """e = 1 cm: 0.4 rad/s² of heading disturbance; s1 now carries it, tracking still holds."""
    resp = simulate("circle", system="inertial_ddr", t_final=10, nominal=_params(DDR_COUPLED))
    assert position_error(resp)[late(resp, 5)].max() < 3e-3  # measured 1.43e-3
    s1 = np.abs(signal(resp, "s1")[late(resp, 5)]).max()
    assert 2e-3 < s1 < 8e-3  # measured 4.0e-3 ≈ μ1 · 0.4 / γ1


def test_inertial_drive_posture_with_state_feedback(ddr):
    resp = simulate("posture", system="inertial_ddr", t_final=10)
    window = late(resp, 5)
    assert position_error(resp)[window].max() < 6e-3  # measured 2.9e-3
    assert np.abs(signal(resp, "theta")[window]).max() < 1e-4  # measured 8e-6


def test_inertial_drive_circle_with_hgo(ddr):
    resp = simulate("circle", system="inertial_ddr", estimator="hgo", t_final=10)
    window = late(resp, 5)
    assert position_error(resp)[window].max() < 0.015  # measured 7.1e-3
    for name in ("x", "y"):
        assert np.abs(signal(resp, name) - signal(resp, name + "_hat"))[window].max() < 1e-3


def test_inertial_drive_posture_with_hgo_and_bounded_torque(ddr):
    """The HGO peaks from a 7 m initial error; 60 N·m bounds it (state-feedback peak 49.5)."""
    gains = BSMCGains.posture(tau_max=60.0)
    resp = simulate("posture", system="inertial_ddr", estimator="hgo", t_final=10, gains=gains)
    window = late(resp, 6)
    assert position_error(resp)[window].max() < 0.035  # measured 1.8e-2
    assert np.abs(signal(resp, "theta")[window]).max() < 1e-3
    assert np.abs(signal(resp, "tau_r")).max() <= 60.0 + 1e-9


def test_a_derived_system_runs_on_every_path(tmp_path):
    """Monte Carlo and ``simulate`` compiled (its blocks carry kernels), and the CLI."""
    from nhcontrol import montecarlo
    from nhcontrol.cli import main
    res = montecarlo(2, system="inertial_ddr", estimator="state", t_final=1.0, workers=1,
                     progress=False)
    assert res.table["diverged"].sum() == 0 and np.all(res.table["nfev"] != 0)
    assert main(["simulate", "--system", "inertial_ddr", "--t-final", "1",
                 "--out", str(tmp_path / "ddr")]) == 0
    assert simulate("circle", system="inertial_ddr", t_final=0.5).params["method"] == "fast"
    assert res.summary["settings"]["method"] == "fast"


# --- compiled kernels (generated from the sympy expressions) equal the NumPy path -----


def _rel(got, want):
    return np.abs(np.asarray(got) - want).max() / max(np.abs(want).max(), 1e-300)


def _controller_reference(model, gains, p):
    """The BSMC by the lambdified reduction: u from bsmc_terms, τ = β̄0⁻¹ (u − ᾱ − Γ̄0)."""
    g = gains.array

    def out(inp, prm):
        g_ = g.copy()
        g_[0] = prm.get("bsmc_k1", g[0])
        p_ = p.copy()
        for k, name in enumerate(model.system.params):
            p_[k] = prm.get("ctrl_" + str(name), p[k])
        est_, ref = np.ascontiguousarray(inp[:5]), np.ascontiguousarray(inp[5:])
        terms = bsmc_terms(est_, ref, g_)
        tau = model.linearizing_torque(terms[8:10], estimate_to_normal(est_), p_)
        return np.clip(tau, -g_[10], g_[10])
    return out


@pytest.mark.parametrize("which", ["wmr", "ddr"])
def test_rebound_blocks_equal_the_lambdified_reduction(rng, wmr_model, ddr, which):
    """Plant rhs and outputs (generated kernels), and the WMR's BSMC and HGO rebound to the
    derived primitive, against the lambdified NumPy model: 1e-10 relative at random states."""
    model, p = (wmr_model, TRUE.array) if which == "wmr" else (ddr, DDR_COUPLED)
    states = random_states(rng, 40) if which == "wmr" else ddr_states(rng, 40)
    system = model.system
    nominal = DerivedParameters(tuple(map(str, system.params)), tuple(p))
    plant = derived_plant(system, p), derived_plant(system, p, compiled=False)
    gains = BSMCGains(delta=0.01, tau_max=1e6)
    ctrl = bsmc_controller(gains, nominal, model=model)
    ctrl_ref = _controller_reference(model, gains, p)
    hgo = est.hgo_estimator(**est.HGO_POSTURE, p0=nominal, xhat0=est.XHAT0_POSTURE, model=model)
    hgo_gains = np.array([est.HGO_POSTURE[k] for k in est.HGO_GAIN_NAMES])
    assert plant[0].kernels is not None and not hasattr(plant[1], "kernels")
    assert (plant[0].input_labels, plant[0].output_labels, plant[0].state_labels) == (
        plant[1].input_labels, plant[1].output_labels, plant[1].state_labels)
    # rebound, not the WMR's cached kernels: compiled in memory
    assert ctrl.kernels.out is not bsmc_controller().kernels.out
    path, worst = circle(), {}
    for x, e in zip(states, random_estimates(rng, 40)):
        u = np.concatenate([rng.uniform(-10, 10, 2), rng.uniform(-5, 5, 2)])
        pk = plant[0].kernels.rhs(0.0, x, u, p)  # the kernel itself, and through the block
        worst["plant"] = max(worst.get("plant", 0), _rel(pk, plant[1].dynamics(0, x, u)),
                             _rel(plant[0].dynamics(0, x, u), plant[1].dynamics(0, x, u)))
        worst["plant_out"] = max(worst.get("plant_out", 0), _rel(plant[0].output(0, x, u),
                                                                  plant[1].output(0, x, u)))
        ref = path(rng.uniform(0, 100))
        e[:3] = ref[:3] + rng.normal(0, [0.1, 0.1, 0.2])
        inp = np.concatenate([e, ref])
        for prm in ({}, {"bsmc_k1": 2.0, "ctrl_" + str(system.params[1]): 5.0}):
            worst["ctrl"] = max(worst.get("ctrl", 0),
                                _rel(ctrl.output(0, [], inp, params=prm)[:2], ctrl_ref(inp, prm)))
        z = model.estimate_from_state(x, p)
        zh = estimate_to_normal(z) + rng.normal(0, 0.3, 5)
        hu = np.concatenate([x[model._index] + rng.normal(0, 0.1, 3), rng.uniform(-5, 5, 2)])
        want = (model.nf_rhs(zh, hu[3:5], np.zeros(2), p)
                + hgo_injection(zh, np.ascontiguousarray(hu[:3]), hgo_gains))
        worst["hgo"] = max(worst.get("hgo", 0), _rel(hgo.dynamics(0, zh, hu), want))
    assert max(worst.values()) < 1e-10, worst  # measured <= 6e-15 (relative to the largest entry)
    with pytest.raises(ValueError, match="eps2"):
        hgo.dynamics(0, zh, hu, params={"hgo_eps2": -1.0})
    with pytest.raises(ValueError, match="k1"):
        ctrl.output(0, [], inp, params={"bsmc_k1": -1.0})


def test_compiled_controller_reports_a_singular_beta(wmr_model):
    ctrl = bsmc_controller(BSMCGains(delta=0.01), wmr_model.parameters(), model=wmr_model)
    singular = {f"ctrl_{s}": v for s, v in zip(wmr_model.system.params,
                                                WMRParameters(I=1e14).array)}
    inp = np.concatenate([[0.1, 0.2, 0.3, 0.4, 0.5], circle()(1.0)])
    with pytest.raises(ValueError, match="beta_0 is singular"):
        ctrl.output(0, [], inp, params=singular)


@pytest.mark.slow  # LSODA on the derived loop, ~15 s
def test_derived_wmr_hgo_loop_fast_equals_lsoda_and_the_hand_written_loop():
    from nhcontrol import run_loop
    t = np.linspace(0, 3, 301)
    kw = dict(rtol=1e-10, atol=1e-12)
    derived = build("circle", system="wmr_derived", estimator="hgo")
    hand = build("circle", estimator="hgo")
    fast = run_loop(derived, t, method="fast", **kw)
    assert fast.params["method"] == "fast"
    lsoda = run_loop(derived, t, method="LSODA", **kw)
    ref = run_loop(hand, t, method="fast", **kw)
    assert lsoda.params["method"] == "LSODA" and ref.params["method"] == "fast"
    assert np.abs(fast.states[:, -1] - lsoda.states[:, -1]).max() < 1e-6  # measured 3.5e-9
    assert np.abs(fast.states[:, -1] - ref.states[:, -1]).max() < 2e-8  # measured 6.3e-9


def test_inertial_drive_runs_compiled_and_a_draw_equals_python_control():
    from nhcontrol import montecarlo, resolve, run_loop
    from nhcontrol.montecarlo import _draw
    res = montecarlo(4, system="inertial_ddr", estimator="state", t_final=2.0, workers=1,
                     progress=False)
    assert res.summary["settings"]["method"] == "fast"
    assert res.table["diverged"].sum() == 0
    spec = resolve("circle", system="inertial_ddr", estimator="state", t_final=2.0)
    true = _draw(0, 1, 0.2, spec.nominal)[0]
    prm = spec.truth_params(true)
    names = [str(s) for s in inertial_ddr_description().params]
    # the draw reaches every plant parameter, and only those: the pass-through reads the
    # plant's own (v, ω) outputs
    assert set(prm) == {"plant_" + n for n in names}
    setup = build(spec)
    t = np.linspace(0, 2, 201)
    fast = run_loop(setup, t, method="fast", rtol=1e-10, atol=1e-12, params=prm)
    slow = run_loop(setup, t, method="LSODA", rtol=1e-10, atol=1e-12, params=prm)
    assert (fast.params["method"], slow.params["method"]) == ("fast", "LSODA")
    assert np.abs(fast.states[:, -1] - slow.states[:, -1]).max() < 1e-6
    # the draw differs from the spec's own truth, so the overrides did reach the plant
    base = run_loop(setup, t, method="fast", rtol=1e-10, atol=1e-12)
    assert np.abs(base.states[:, -1] - fast.states[:, -1]).max() > 1e-6
