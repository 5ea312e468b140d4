"""Sampled-data blocks: zero-order hold plus RK4 substeps of the block's own model."""

import math

import control as ct
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from nhcontrol.blocks import estimators as est
from nhcontrol.blocks.plant import wmr_plant
from nhcontrol.blocks.sensors import sensor
from nhcontrol.sampled import sampled, sampled_all
from nhcontrol.systems import wmr
from nhcontrol.systems.wmr import WMRParameters

X0 = np.array([0.3, 0.7, math.radians(45), 2.0, -1.0])
TORQUES = ["tau_r", "tau_l", "taud_r", "taud_l"]


def torques(t):
    """Smooth inputs that turn and accelerate the robot, with the disturbance shape."""
    return np.vstack([0.2 * np.sin(2 * t) + 0.05, 0.2 * np.cos(1.5 * t),
                      0.1 * np.sin(3 * t), 0.1 * np.sin(3 * t)])


def zoh_reference(rhs, x0, t, u):
    """The exact ZOH solution: solve_ivp (rtol 1e-12) over each held interval."""
    xs = [np.asarray(x0, dtype=float)]
    for k in range(len(t) - 1):
        sol = solve_ivp(lambda s, x, k=k: rhs(s, x, u[:, k]), (t[k], t[k + 1]), xs[-1],
                        method="DOP853", rtol=1e-12, atol=1e-13)
        xs.append(sol.y[:, -1])
    return np.array(xs).T


def test_sampled_plant_is_the_exact_zoh_discretization():
    """Measured: max |Δx| ≈ 4e-11 over 3 s at dt = 10 ms (one RK4 substep)."""
    plant = wmr_plant(WMRParameters().scaled(1.1))
    dt = 0.01
    t = np.arange(0, 3 + dt / 2, dt)
    u = torques(t)
    disc = sampled(plant, dt)
    got = ct.input_output_response(disc, t, u, X0).states
    ref = zoh_reference(lambda s, x, uk: plant.dynamics(s, x, uk), X0, t, u)
    assert np.ptp(got[1]) > 1.5 and np.ptp(got[2]) > 2  # it moved and turned
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)


def test_sampled_plant_converges_to_the_continuous_plant_at_first_order():
    """Smooth inputs, continuous reference with rtol 1e-11: the hold is the
    only error, O(dt). Measured max |Δx| 2.4e-3 at 1 ms, halving with dt."""
    plant = wmr_plant()
    t_end = 3.0
    cont = ct.input_output_response(
        plant, np.linspace(0, t_end, 3001), torques(np.linspace(0, t_end, 3001)), X0,
        solve_ivp_method="DOP853", solve_ivp_kwargs=dict(rtol=1e-11, atol=1e-12))
    errs = []
    for dt in (2e-3, 1e-3):
        t = np.arange(0, t_end + dt / 2, dt)
        got = ct.input_output_response(sampled(plant, dt), t, torques(t), X0).states
        ref = np.array([np.interp(t, cont.time, s) for s in cont.states])
        errs.append(np.abs(got - ref)[:3].max())
    assert errs[1] < 5e-3
    assert errs[0] / errs[1] == pytest.approx(2.0, rel=0.1)


def test_sampled_keeps_names_params_and_the_models_params():
    plant = wmr_plant()
    disc = sampled(plant, 1e-3)
    assert disc.dt == 1e-3 and disc.name == "plant"
    assert disc.state_labels == plant.state_labels
    assert disc.input_labels == plant.input_labels and disc.output_labels == plant.output_labels
    assert disc.params == plant.params
    x, u = X0, np.array([1.0, -1.0, 0.5, 0.2])
    heavy = {"plant_m": 8.0}
    # one RK4 step of the overridden model, by hand
    f = lambda s: plant.dynamics(0, s, u, params=heavy)  # noqa: E731
    k1 = f(x)
    k2 = f(x + 5e-4 * k1)
    k3 = f(x + 5e-4 * k2)
    k4 = f(x + 1e-3 * k3)
    np.testing.assert_allclose(disc.dynamics(0, x, u, params=heavy),
                               x + 1e-3 / 6 * (k1 + 2 * k2 + 2 * k3 + k4), rtol=1e-14)
    assert sampled(plant, 1e-3, name="robot").name == "robot"


def test_linear_block_matches_the_zoh_matrices():
    sys = ct.ss([[0, 1], [-4, -0.4]], [[0], [1]], [[1, 0]], 0)
    exact = ct.sample_system(sys, 0.05, method="zoh")
    disc = sampled(sys, 0.05, substeps=2)
    for x, u in [([1, 0], [0]), ([0, 1], [0]), ([0, 0], [1])]:
        np.testing.assert_allclose(disc.dynamics(0, x, u),
                                   exact.A @ x + exact.B @ np.asarray(u), atol=1e-8)


def test_static_blocks_become_discrete():
    blk = est.state_estimator()
    disc = sampled(blk, 1e-3)
    assert disc.nstates == 0 and disc.dt == 1e-3 and ct.isdtime(disc, strict=True)
    x = np.array([1.0, 2.0, 0.3, 4.0, 5.0])
    np.testing.assert_array_equal(disc.output(0, [], x), blk.output(0, [], x))
    assert disc.params == blk.params


def test_discrete_blocks_pass_through_or_refuse_another_rate():
    ekf = est.ekf_estimator(1e-3)
    assert sampled(ekf, 1e-3) is ekf
    with pytest.raises(ValueError, match="discrete with dt"):
        sampled(ekf, 2e-3)
    with pytest.raises(ValueError, match="dt must be > 0"):
        sampled(wmr_plant(), 0.0)
    with pytest.raises(ValueError, match="substeps"):
        sampled(wmr_plant(), 1e-3, substeps=0)
    with pytest.raises(TypeError):
        sampled(lambda t: t, 1e-3)
    # the reason for all this: python-control refuses mixed timebases
    with pytest.raises(ValueError, match="timebases"):
        ct.interconnect([wmr_plant(), sensor(), ekf], inplist=TORQUES, outlist=["x_hat"],
                        check_unused=False)
    blocks = sampled_all([wmr_plant(), sensor(), ekf], 1e-3)
    loop = ct.interconnect(blocks, inplist=TORQUES, outlist=["x_hat"], check_unused=False)
    assert loop.dt == 1e-3


def hgo_loop():
    hgo = est.hgo_estimator(**est.HGO_TRACKING)
    blocks = [wmr_plant(), sensor(), hgo]
    return hgo, blocks, ct.interconnect(
        blocks, inplist=TORQUES,
        outlist=list(est.ESTIMATE_SIGNALS) + list(wmr_plant().output_labels))


def rk4_amplification(z):
    """RK4's stability function R(z) = 1 + z + z²/2 + z³/6 + z⁴/24."""
    return 1 + z + z ** 2 / 2 + z ** 3 / 6 + z ** 4 / 24


@pytest.mark.parametrize("substeps", [1, 4, 10])
def test_sampled_hgo_poles_are_rk4_of_the_continuous_ones(substeps):
    """At an equilibrium the sampled block's Jacobian is exactly R(h J)^n.

    At dt = 10 ms the HGO's fastest pole (|λ| ≈ 335 rad/s) gives |λ| h = 3.4
    with one substep: outside RK4's stability region (|R| = 2.1 per step),
    so the sampled observer diverges; four substeps (|λ| h = 0.84) are stable.
    """
    hgo = est.hgo_estimator(**est.HGO_TRACKING)
    rest = np.array([0.4, -0.3, 0.7, 0.0, 0.0])
    z_eq, u_eq = wmr.normal_form(rest, wmr.WMRParameters().array), np.r_[rest[:3], 0, 0]
    cont = np.linalg.eigvals(ct.linearize(hgo, z_eq, u_eq).A)
    dt = 0.01
    disc = ct.linearize(sampled(hgo, dt, substeps), z_eq, u_eq)
    assert disc.dt == dt
    expected = rk4_amplification(cont * dt / substeps) ** substeps
    got = np.linalg.eigvals(disc.A)
    key = lambda s: (round(abs(s), 4), s.imag)  # noqa: E731
    np.testing.assert_allclose(sorted(got, key=key), sorted(expected, key=key),
                               rtol=1e-5, atol=1e-8)
    radius = np.abs(got).max()
    assert (radius > 2) if substeps == 1 else (radius < 1)


def test_sampled_interconnection_matches_the_exact_zoh_solution():
    """A whole continuous loop (plant + HGO, ε = 0.01) sampled at 10 ms.

    Against the exact ZOH solution, relative to each state's peak, measured:
    10 substeps (|λ| h = 0.34) 3.5e-4 during the observer's peaking transient
    and 8e-7 after 0.5 s; 20 substeps 1.8e-5 (RK4's fourth order: ×19 for ×2).
    """
    hgo, _, loop = hgo_loop()
    dt = 0.01
    t = np.arange(0, 1 + dt / 2, dt)
    u = torques(t)
    x0 = np.concatenate([X0, hgo.initial_state])
    ref = zoh_reference(lambda s, x, uk: loop.dynamics(s, x, uk), x0, t, u)
    scale = 1 + np.abs(ref).max(axis=1, keepdims=True)
    rel = {n: np.abs(ct.input_output_response(sampled(loop, dt, substeps=n), t, u, x0).states
                     - ref) / scale for n in (10, 20)}
    assert rel[10].max() < 1e-3 and rel[10][:, t >= 0.5].max() < 2e-6
    assert rel[10].max() / rel[20].max() > 12


@pytest.mark.parametrize("dt", [1e-3, 5e-4])
def test_hgo_in_a_sampled_data_loop_converges(dt):
    """Every block at dt (the EKF's loop): the HGO, fed held samples, converges
    to a lag. Each held measurement is on average dt/2 old, so the pose
    estimate trails by ≈ v dt/2. Measured at 2 s (v = 1.39 m/s): pose error
    5.9e-4 m at 1 ms and 2.9e-4 m at 0.5 ms, |v − v̂| 3.9e-3 and 2.0e-3 m/s.
    """
    hgo, blocks, _ = hgo_loop()
    loop = ct.interconnect(sampled_all(blocks, dt), inplist=TORQUES,
                           outlist=list(est.ESTIMATE_SIGNALS) + list(blocks[0].output_labels))
    t = np.arange(0, 2 + dt / 2, dt)
    y = ct.input_output_response(loop, t, torques(t), [X0, hgo.initial_state]).outputs
    v, w = wmr.wheel_to_body(y[8], y[9], WMRParameters().array)
    err = np.abs(np.vstack([y[5] - y[0], y[6] - y[1], y[7] - y[2], v - y[3], w - y[4]]))
    assert err[:, 0].max() > 0.5
    assert v[-1] > 1.0
    assert err[:3, -1].max() < 0.5 * v[-1] * dt  # 0.42 v dt measured
    assert err[3:, -1].max() < 3 * v[-1] * dt  # 2.8 v dt measured
