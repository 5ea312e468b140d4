"""The WMR closed forms, tested as mathematics."""

import math

import control as ct
import numpy as np
import pytest
from conftest import random_states

from nhcontrol import WMRParameters, wmr_plant
from nhcontrol.systems import wmr


def time_derivative(fun, x, xdot, h=1e-6):
    """d/dt fun(x(t)) along ẋ = xdot by central differences."""
    return (fun(x + h * xdot) - fun(x - h * xdot)) / (2 * h)


def test_nominal_values_are_the_papers():
    p = WMRParameters()
    assert (p.r, p.m, 2 * p.L, p.d, p.I) == (0.05, 4.0, 0.27, 0.05, 2.5)
    np.testing.assert_allclose([p.P3, p.P4, p.P5], [0.135 / 0.125, 5.0, 0.08])


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf"), "abc", None])
@pytest.mark.parametrize("name", ["r", "m", "L", "d", "I"])
def test_bad_parameters_raise_naming_the_parameter(name, bad):
    with pytest.raises(ValueError, match=rf"parameter {name} .* got"):
        WMRParameters(**{name: bad})


def test_scaled_and_sampled_parameters(rng):
    p = WMRParameters()
    np.testing.assert_allclose(p.scaled(1.2).array, 1.2 * p.array)
    np.testing.assert_allclose(p.scaled({"m": 0.8}).array, p.array * [1, 0.8, 1, 1, 1])
    with pytest.raises(ValueError, match="unknown"):
        p.scaled({"mass": 2})
    draws = np.array([p.sample(rng, 0.2).array / p.array for _ in range(500)])
    assert draws.min() >= 0.8 and draws.max() <= 1.2
    assert draws.min() < 0.81 and draws.max() > 1.19  # uniform over the whole band
    with pytest.raises(ValueError, match="uncertainty"):
        p.sample(rng, 1.0)


def test_params_dict_round_trip():
    p = WMRParameters().scaled(1.1)
    d = p.to_params("plant_")
    assert set(d) == {"plant_r", "plant_m", "plant_L", "plant_d", "plant_I"}
    assert WMRParameters.from_params(d, "plant_") == p


def test_normal_form_round_trip(rng):
    p = WMRParameters().scaled(1.2).array
    for x in random_states(rng, 200):
        np.testing.assert_allclose(wmr.normal_form_inverse(wmr.normal_form(x, p), p), x,
                                   rtol=1e-12, atol=1e-12)


def test_normal_form_derivatives_match_chain_rule(rng):
    """dT(x)/dt along the Euler–Lagrange plant equals the closed forms of Eq. 60."""
    true = WMRParameters().scaled({"r": 0.9, "m": 1.15, "L": 1.05, "d": 0.8, "I": 1.2}).array
    worst = 0.0
    for x in random_states(rng, 300):
        tau, taud = rng.uniform(-10, 10, 2), rng.uniform(-5, 5, 2)
        xdot = wmr.plant_rhs(x, tau, taud, true)
        chain = time_derivative(lambda s: wmr.normal_form(s, true), x, xdot)
        z = wmr.normal_form(x, true)
        closed = wmr.nf_rhs(z, tau, taud, true)
        np.testing.assert_allclose(closed[0], z[2] * z[3])  # η̇ = ξ1,2 ξ2,1
        worst = max(worst, np.max(np.abs(chain - closed) / (1 + np.abs(closed))))
    assert worst < 1e-7


def test_feedback_linearization_gives_double_integrators(rng):
    """With exact parameters, τ = β̄⁻¹(u − ᾱ − Γ̄) makes ξ̈i = ui (no disturbance)."""
    p = WMRParameters().array
    for x in random_states(rng, 100):
        u = rng.uniform(-5, 5, 2)
        z = wmr.normal_form(x, p)
        tau = wmr.linearizing_torque(u, z, p)
        zdot = time_derivative(lambda s: wmr.normal_form(s, p), x,
                               wmr.plant_rhs(x, tau, np.zeros(2), p))
        np.testing.assert_allclose(zdot[[2, 4]], u, rtol=1e-7, atol=1e-7)


def test_linearizing_torque_rejects_singular_decoupling():
    p = WMRParameters().array.copy()
    p[0] = np.inf  # P3 = P4 = 0: β̄0 = 0
    with pytest.raises(ValueError, match="singular"):
        wmr.linearizing_torque(np.ones(2), np.ones(5), p)


def test_plant_block_signals_and_params():
    plant = wmr_plant()
    assert plant.state_labels == ["x", "y", "theta", "omega_r", "omega_l"]
    assert plant.input_labels == ["tau_r", "tau_l", "taud_r", "taud_l"]
    assert plant.output_labels == [*plant.state_labels, "v", "omega"]  # its body speeds
    assert set(plant.params) == {"plant_r", "plant_m", "plant_L", "plant_d", "plant_I"}
    x, u = np.array([0.1, 0.2, 0.3, 1.0, 2.0]), np.array([1.0, -1.0, 0.5, 0.2])
    heavy = WMRParameters(m=8.0).array
    np.testing.assert_allclose(plant.dynamics(0, x, u, params={"plant_m": 8.0}),
                               wmr.plant_rhs(x, u[:2], u[2:], heavy))


def test_nonholonomic_constraint_holds_along_a_trajectory():
    """J(q) q̇ = ẋ sin θ − ẏ cos θ = 0 on a simulated run of the block."""
    plant = wmr_plant(WMRParameters().scaled(1.2))
    t = np.linspace(0, 5, 501)
    u = np.vstack([2 * np.sin(t), np.cos(2 * t), 0.5 * np.sin(3 * t), 0.5 * np.sin(3 * t)])
    resp = ct.input_output_response(plant, t, u, [0.3, 0.7, math.radians(45), 0, 0],
                                    solve_ivp_kwargs=dict(rtol=1e-9, atol=1e-12))
    x = resp.states
    assert np.ptp(x[:2]) > 0.1  # it did move
    # velocities from the simulated positions themselves, not from the model
    xdot, ydot = np.gradient(x[0], t, edge_order=2), np.gradient(x[1], t, edge_order=2)
    speed = np.hypot(xdot, ydot)
    lateral = xdot * np.sin(x[2]) - ydot * np.cos(x[2])
    assert np.max(np.abs(lateral)) < 1e-3 * max(1.0, speed.max())
