"""Delay margins and the largest stable sample time (nhcontrol.analysis.digital)."""

import math

import control as ct
import numpy as np
import pytest

from nhcontrol.analysis import AnalysisConfig, analysis_loop, linearize, operating_point
from nhcontrol.analysis.digital import (
    block_step,
    delay_margin,
    delay_margins,
    delayed_loop_poles,
    delayed_response,
    discrete_closed_loop,
    max_sample_time,
    nonlinear_delay_check,
    sampled_run_check,
    split_loop,
)
from nhcontrol.analysis.margins import frequency_grid
from nhcontrol.analysis.observer import match_poles
from nhcontrol.sampled import sampled

OMEGA = frequency_grid(400)


@pytest.fixture(scope="module")
def hgo_loop():
    """The nominal circle with the HGO at the paper's ε: operating point, margins, split loop."""
    cfg = AnalysisConfig("tracking", "hgo")
    loop = analysis_loop(cfg)
    x_op = operating_point(loop, cfg).states
    return cfg, x_op, delay_margins(cfg, x_op, OMEGA), split_loop(cfg, x_op)


# ------------------------------------------------------------ analytic loops

@pytest.mark.parametrize("k, a", [(2.0, 0.0), (3.0, 1.5), (0.5, 4.0)])
def test_delay_margin_of_k_over_s_s_plus_a_is_the_closed_form(k, a):
    """L = k/(s(s+a)): ω_c⁴ + a²ω_c² = k², PM = π/2 − atan(ω_c/a), DM = PM/ω_c."""
    L = ct.ss(ct.tf([k], [1, a, 0]))
    wc = math.sqrt((-a * a + math.sqrt(a ** 4 + 4 * k * k)) / 2)
    pm = math.pi / 2 - (math.atan2(wc, a))
    dm = delay_margin(L, np.logspace(-3, 3, 600))
    assert dm["w_crossover"] == pytest.approx(wc, rel=1e-9)
    assert dm["delay_margin"] == pytest.approx(pm / wc, rel=1e-9)
    # the exact characteristic equation s² + a s + k e^{-sτ} = 0 at the margin: s = ±jω_c
    s, tau = 1j * wc, dm["delay_margin"]
    assert abs(s * s + a * s + k * np.exp(-s * tau)) < 1e-8 * k


def test_common_delay_margin_is_the_eigenvalue_crossing_of_a_coupled_loop():
    """T diag(k1/s, k2/s) T⁻¹: coupled, but det(I + L e^{-sτ}) = 0 first at τ = π/(2 max k)."""
    k1, k2 = 2.0, 5.0
    T = np.array([[1.0, 0.7], [-0.4, 1.0]])
    L = ct.ss(np.zeros((2, 2)), np.diag([k1, k2]) @ np.linalg.inv(T), T, np.zeros((2, 2)))
    dm = delay_margin(L, np.logspace(-2, 3, 500))
    assert dm["delay_margin"] == pytest.approx(math.pi / (2 * k2), rel=1e-9)
    assert sorted(c["w"] for c in dm["crossovers"]) == pytest.approx([k1, k2], rel=1e-9)
    G = -L  # the broken loop, closed with positive feedback through the delays
    inside = delayed_loop_poles(G, 0.95 * dm["delay_margin"]).real.max()
    outside = delayed_loop_poles(G, 1.05 * dm["delay_margin"]).real.max()
    assert inside < 0 < outside


def test_method_of_steps_brackets_the_analytic_margin_of_x_dot_minus_k_x_delayed():
    """ẋ(t) = −k x(t − τ) is stable iff k τ < π/2; the integrator sees it on either side."""
    k = 4.0
    block = ct.nlsys(lambda t, x, u, p: u, lambda t, x, u, p: -k * x, states=1, inputs=["w"],
                     outputs=["y"], name="integrator")
    broken = ct.interconnect([block], inplist=["w"], outlist=["y"], inputs=["w"], outputs=["y"])
    margin = math.pi / (2 * k)
    growth = {}
    for f in (0.9, 1.1):
        t, x = delayed_response(broken, [1e-3], f * margin, 12 * 2 * math.pi / k, margin / 50)
        q = len(t) // 4
        growth[f] = np.abs(x[-q:]).max() / np.abs(x[:q]).max()
    assert growth[0.9] < 0.5 and growth[1.1] > 2


# ------------------------------------------------------------ the circle's loop

def test_circle_delay_margins_are_phase_margin_over_crossover_and_pade_bracketed(hgo_loop):
    cfg, x_op, dm, _ = hgo_loop
    for j, name in enumerate(("tau_r", "tau_l")):
        bl = analysis_loop(cfg, "torque", (j,))
        L = -linearize(bl, x_op, bl.output(0.0, x_op, np.zeros(1)))
        _, pm, _, _, wgc, _ = ct.stability_margins(L)
        assert dm[name]["delay_margin"] == pytest.approx(math.radians(pm) / wgc, rel=1e-6)
        assert dm[name]["pade_check"]["consistent"]
    assert dm["common"]["pade_check"]["consistent"]
    # one delay on both wheels costs more than either alone
    assert dm["common"]["delay_margin"] < min(dm["tau_r"]["delay_margin"],
                                              dm["tau_l"]["delay_margin"])
    assert dm["min_delay_margin"] == dm["common"]["delay_margin"]


@pytest.mark.slow  # two nonlinear delay runs per loop, ~10-30 s each on a loaded machine
@pytest.mark.parametrize("name, channels", [("tau_r", (0,)), ("common", (0, 1))])
def test_nonlinear_loop_through_a_pure_delay_brackets_the_margin(hgo_loop, name, channels):
    cfg, x_op, dm, _ = hgo_loop
    check = nonlinear_delay_check(cfg, x_op, channels, dm[name]["delay_margin"],
                                  dm[name]["w_crossover"], rel=0.1)
    assert check["step"] <= dm[name]["delay_margin"] / 50
    assert check["consistent"], check


@pytest.mark.slow  # two nonlinear delay runs per case, ~10-60 s each
@pytest.mark.parametrize("estimator", ["state", "ehgo", "sta"])
@pytest.mark.parametrize("name, channels", [("tau_l", (1,)), ("common", (0, 1))])
def test_every_estimators_nonlinear_delay_brackets_its_margin(estimator, name, channels):
    """The table of delay margins holds for each loop: stable at 0.9 x, unstable at 1.1 x."""
    cfg = AnalysisConfig("tracking", estimator)
    x_op = operating_point(analysis_loop(cfg), cfg).states
    dm = delay_margins(cfg, x_op, OMEGA)[name]
    check = nonlinear_delay_check(cfg, x_op, channels, dm["delay_margin"], dm["w_crossover"],
                                  rel=0.1)
    assert check["consistent"], check


def test_split_loop_closes_back_to_the_closed_loop(hgo_loop):
    cfg, x_op, _, parts = hgo_loop
    A = linearize(analysis_loop(cfg), x_op, []).A
    _, rel = match_poles(np.linalg.eigvals(parts["A_closed"]), np.linalg.eigvals(A))
    assert rel < 1e-6


def test_rk4_one_step_map_is_the_sampled_blocks(rng):
    """block_step(rk4 / euler) = nhcontrol.sampled's RK4 applied to a linear block."""
    A, B = rng.normal(size=(4, 4)) * 30, rng.normal(size=(4, 2))
    blk = sampled(ct.ss(A, B, np.eye(4), np.zeros((4, 2))), 2e-3, substeps=3)
    x, u = rng.normal(size=4), rng.normal(size=2)
    Phi, Gam = block_step(A, B, 2e-3, "rk4", substeps=3)
    np.testing.assert_allclose(Phi @ x + Gam @ u, blk.dynamics(0.0, x, u), rtol=1e-12)
    exact = ct.c2d(ct.ss(A, B, np.eye(4), np.zeros((4, 2))), 2e-3, method="zoh")
    np.testing.assert_allclose(np.hstack(block_step(A, B, 2e-3, "zoh")),
                               np.hstack([exact.A, exact.B]), rtol=1e-11, atol=1e-13)
    Phi_z, Gam_z = block_step(A, B, 1e-6, "zoh")
    Phi_e, Gam_e = block_step(A, B, 1e-6, "euler")
    np.testing.assert_allclose(Phi_z, Phi_e, atol=1e-8)  # the methods agree as Ts -> 0: O(Ts²)
    np.testing.assert_allclose(Gam_z, Gam_e, atol=1e-10)


@pytest.mark.parametrize("observer", ["rk4", "euler", "zoh"])
def test_discretized_loop_tends_to_exp_lambda_ts(hgo_loop, observer):
    """Eigenvalues of the sampled loop → exp(λ Ts) of the continuous loop, error O(Ts)."""
    _, _, _, parts = hgo_loop
    lam = np.linalg.eigvals(parts["A_closed"])
    errors = []
    for ts in (2e-6, 1e-6):
        z = np.linalg.eigvals(discrete_closed_loop(parts, ts, observer))
        _, rel = match_poles(np.log(z.astype(complex)) / ts, lam)
        errors.append(rel)
    assert errors[1] < 2e-3
    assert errors[1] == pytest.approx(errors[0] / 2, rel=0.1)  # first order in Ts


def test_largest_sample_time_is_where_the_spectral_radius_crosses_one(hgo_loop):
    _, _, _, parts = hgo_loop
    res = max_sample_time(parts, "rk4", plant="rk4")
    ts = res["max_sample_time"]

    def radius(v):
        return np.abs(np.linalg.eigvals(discrete_closed_loop(parts, v, "rk4", "rk4"))).max()

    assert radius(0.999 * ts) < 1 < radius(1.001 * ts)
    assert all(radius(v) < 1 for v in np.geomspace(1e-6, 0.99 * ts, 40))
    # the BSMC's boundary-layer mode, λ ≈ −γ2/μ2 = −1000: stepped, it reaches −1 near 2/1000 s
    assert res["critical_eigenvalue"][0] == pytest.approx(-1, abs=1e-3)
    assert 1.5e-3 < ts < 2.0e-3


def test_forward_euler_observer_at_small_eps_is_unstable_at_1_ms_and_rk4_is_not():
    cfg = AnalysisConfig("tracking", "hgo", eps=0.0025)
    parts = split_loop(cfg, np.zeros(10))
    euler = max_sample_time(parts, "euler")["max_sample_time"]
    rk4 = max_sample_time(parts, "rk4")["max_sample_time"]
    exact = max_sample_time(parts, "zoh")["max_sample_time"]
    assert euler < 1e-3 < rk4 < exact


@pytest.mark.parametrize("estimator", ["hgo", pytest.param("state", marks=pytest.mark.slow),
                                       pytest.param("ehgo", marks=pytest.mark.slow),
                                       pytest.param("sta", marks=pytest.mark.slow)])
def test_sampled_nonlinear_loop_brackets_the_largest_sample_time(estimator):
    cfg = AnalysisConfig("tracking", estimator)
    parts = split_loop(cfg, operating_point(analysis_loop(cfg), cfg).states)
    ts = max_sample_time(parts, "rk4", plant="rk4")["max_sample_time"]
    check = sampled_run_check(cfg, ts, factors=(0.8, 1.25), t_final=0.5)
    assert check["consistent"], check
    stable, unstable = check["runs"]
    assert stable["boundary_layer"] < 0.01 and unstable["torque_chatter"] > 1.0


def test_bad_settings_are_one_line_errors():
    with pytest.raises(ValueError, match="tracking loop.*'posture'"):
        delay_margins(AnalysisConfig("posture", "hgo"))
    with pytest.raises(ValueError, match="unknown discretization 'tustin'"):
        block_step(np.eye(2), np.ones((2, 1)), 1e-3, "tustin")
    block = ct.nlsys(lambda t, x, u, p: u, None, states=1, inputs=["w"], outputs=["y"])
    loop = ct.interconnect([block], inplist=["w"], outlist=["y"], inputs=["w"], outputs=["y"])
    with pytest.raises(ValueError, match="step 0 < h <= tau"):
        delayed_response(loop, [0.0], 1e-3, 1.0, 2e-3)


@pytest.mark.slow  # four sampled runs
def test_sampled_nonlinear_loop_is_the_linear_model_discretized_to_5_percent():
    """The sampled path (RK4 plant and HGO, τ held) flips from settling to chattering at ±5 %."""
    cfg = AnalysisConfig("tracking", "hgo")
    ts = max_sample_time(split_loop(cfg, np.zeros(10)), "rk4", plant="rk4")["max_sample_time"]
    check = sampled_run_check(cfg, ts, factors=(0.95, 1.05), t_final=0.5)
    assert check["consistent"], check
