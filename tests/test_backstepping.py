"""The integral backstepping controller of the paper's [1] (a reconstruction)."""

import math

import numpy as np
import pytest

from nhcontrol import SimulationError, WMRParameters, simulate
from nhcontrol.blocks.backstepping import (
    BS_TERM_NAMES,
    BacksteppingGains,
    backstepping_controller,
    backstepping_law,
    backstepping_terms,
)
from nhcontrol.blocks.bsmc import TERM_NAMES, BSMCGains, bsmc_terms
from nhcontrol.blocks.references import circle, lemniscate
from nhcontrol.metrics import position_error
from nhcontrol.plotting import signal
from nhcontrol.systems.wmr import plant_rhs, wheel_to_body

T = {name: k for k, name in enumerate(BS_TERM_NAMES)}
P0 = WMRParameters().array
H = 1e-6


def estimate(x):
    v, w = wheel_to_body(x[3], x[4], P0)
    return np.array([x[0], x[1], x[2], v, w])


def terms_at(t, y, path, g):
    """Terms at the closed-loop state y = [plant x (5), χ (2)]."""
    return backstepping_terms(y[5:], estimate(y[:5]), path(t), g)[0]


def closed_loop_rate(t, y, path, g):
    """ẏ of the nominal plant (exact parameters, no disturbance) and the integrators."""
    tau, dchi = backstepping_law(y[5:], estimate(y[:5]), path(t), g, P0)
    return np.concatenate((plant_rhs(y[:5], tau, np.zeros(2), P0), dchi))


def rate_fd(name, t, y, path, g):
    """d/dt of term ``name`` along the nominal closed loop, central differences."""
    ydot = closed_loop_rate(t, y, path, g)
    plus = terms_at(t + H, y + H * ydot, path, g)[T[name]]
    minus = terms_at(t - H, y - H * ydot, path, g)[T[name]]
    return (plus - minus) / (2 * H)


def random_states(path, g, n, seed, min_D=0.05):
    """Closed-loop states near the reference, with 1/D well conditioned."""
    rng = np.random.default_rng(seed)
    while n:
        t = rng.uniform(5, 150)
        ref = path(t)
        pose = ref[:3] + rng.normal(0, [0.05, 0.05, 0.1])
        v, w = ref[3] + rng.normal(0, 0.05), ref[4] + rng.normal(0, 0.1)
        y = np.array([*pose, (v + P0[2] * w) / P0[0], (v - P0[2] * w) / P0[0],
                      *rng.normal(0, 0.05, 2)])
        if abs(terms_at(t, y, path, g)[T["D"]]) >= min_D:
            n -= 1
            yield t, y


@pytest.mark.parametrize("path", [circle(), lemniscate()], ids=["circle", "lemniscate"])
@pytest.mark.parametrize("delta", [0.0, 0.05])
def test_virtual_control_derivatives_are_exact_along_nominal_model(path, delta):
    """φ̇1, φ̇2, φ̇3 (all terms kept, integrators included) equal central differences."""
    g = BacksteppingGains(delta=delta).array
    for t, y in random_states(path, g, 60, seed=11):
        mid = terms_at(t, y, path, g)
        for phi in ("phi1", "phi2", "phi3"):
            fd = rate_fd(phi, t, y, path, g)
            assert mid[T["d" + phi]] == pytest.approx(fd, rel=1e-5, abs=1e-6 * (1 + abs(fd))), phi


def test_error_dynamics_are_the_designed_ones():
    """On the nominal model: ṡ1 = −e11 − c1 s1, ż = −ηe ω − k4 z + s2,
    ṡ2 = −z − c2 s2 and (δ = 0) η̇e = −k3 ηe − λ2 χ2 + ω z + φ1 ξ21r + s1 (ξ21r + φ2)."""
    gains, path = BacksteppingGains(), circle()
    g = gains.array
    for t, y in random_states(path, g, 40, seed=5):
        m, ref, est = terms_at(t, y, path, g), path(t), estimate(y[:5])
        e11 = math.remainder(y[2] - ref[2], 2 * math.pi)
        eta = y[0] * math.sin(y[2]) - y[1] * math.cos(y[2])
        ee, w, xi21r = eta - ref[5], est[4], ref[6]
        expected = {"s1": -e11 - gains.c1 * m[T["s1"]],
                    "z": -ee * w - gains.k4 * m[T["z"]] + m[T["s2"]],
                    "s2": -m[T["z"]] - gains.c2 * m[T["s2"]]}
        for name, value in expected.items():
            assert rate_fd(name, t, y, path, g) == pytest.approx(value, rel=1e-5, abs=1e-6), name
        ydot = closed_loop_rate(t, y, path, g)
        deta = ydot[0] * math.sin(y[2]) - ydot[1] * math.cos(y[2]) + ydot[2] * (
            y[0] * math.cos(y[2]) + y[1] * math.sin(y[2]))
        dee = deta - ref[4] * xi21r  # η̇r = ωr ξ21r
        rhs = (-gains.k3 * ee - gains.lam2 * y[6] + w * m[T["z"]] + m[T["phi1"]] * xi21r
               + m[T["s1"]] * (xi21r + m[T["phi2"]]))
        assert dee == pytest.approx(rhs, rel=1e-9, abs=1e-9)


def test_without_integrators_it_is_the_bsmc_inside_its_boundary_layers():
    """λ = 0, χ = 0, c = γ/μ: the same law as the BSMC wherever |s| < μ."""
    bsmc = BSMCGains(delta=0.01)
    ibs = BacksteppingGains.from_bsmc(bsmc, lam1=0.0, lam2=0.0).array
    path, checked = lemniscate(), 0
    rng = np.random.default_rng(2)
    bt = {name: k for k, name in enumerate(TERM_NAMES)}
    while checked < 30:
        t = rng.uniform(0, 150)
        ref = path(t)
        est = np.array([*(ref[:3] + rng.normal(0, [1e-3, 1e-3, 1e-3])), ref[3], ref[4]])
        a = bsmc_terms(est, ref, bsmc.array)
        if abs(a[bt["s1"]]) >= bsmc.mu1 or abs(a[bt["s2"]]) >= bsmc.mu2:
            continue
        b = backstepping_terms(np.zeros(2), est, ref, ibs)[0]
        for name in ("s1", "z", "s2", "D", "phi2", "dphi2", "phi3", "dphi3", "u1", "u2"):
            assert b[T[name]] == pytest.approx(a[bt[name]], rel=1e-9, abs=1e-9), name
        checked += 1


def test_gain_rule_from_bsmc():
    paper = BSMCGains()
    g = BacksteppingGains.from_bsmc(paper)
    assert (g.k1, g.k3, g.k4) == (paper.k1, paper.k3, paper.k4)
    assert (g.c1, g.c2) == (paper.gamma1 / paper.mu1, paper.gamma2 / paper.mu2)
    assert (g.lam1, g.lam2) == (paper.k1 ** 2 / 4, paper.k3 ** 2 / 4)
    assert g == BacksteppingGains()  # the defaults are the rule applied to the paper's gains
    post = BacksteppingGains.posture()
    assert (post.k1, post.c2, post.lam2, post.delta) == (2.5, 1500.0, 16.0, 1e-3)
    # critically damped first steps: s² + k s + λ has a double real root
    for k, lam in ((g.k1, g.lam1), (g.k3, g.lam2)):
        assert k * k - 4 * lam == pytest.approx(0.0)


@pytest.mark.parametrize("bad, match", [
    (dict(k1=0), "k1"), (dict(k3=-1), "k3"), (dict(k4=float("nan")), "k4"),
    (dict(c1=0), "c1"), (dict(c2=float("inf")), "c2"), (dict(lam1=-0.1), "lam1"),
    (dict(lam2=float("inf")), "lam2"), (dict(delta=-1), "delta"), (dict(tau_max=0), "tau_max"),
    (dict(k1="x"), "k1"), (dict(c1=None), "c1")])
def test_invalid_gains_raise(bad, match):
    with pytest.raises(ValueError, match=rf"backstepping gain {match}"):
        BacksteppingGains(**bad)


def test_block_signals_states_and_params():
    block = backstepping_controller(BSMCGains(tau_max=2.0))
    bsmc_like = ["tau_r", "tau_l", "s1", "z", "s2", "D", "c1_margin"]
    assert block.output_labels == bsmc_like and block.state_labels == ["chi_theta", "chi_eta"]
    assert block.input_labels[:5] == ["x_hat", "y_hat", "theta_hat", "v_hat", "omega_hat"]
    assert block.params["ibs_c2"] == 1000.0 and block.params["ctrl_m"] == 4.0
    x = np.array([0.3, 0.7, math.radians(45), 0, 0])
    u = np.concatenate([estimate(x), circle()(0.0)])
    chi = np.array([0.1, -0.2])
    out = block.output(0.0, chi, u)
    assert np.max(np.abs(out[:2])) == pytest.approx(2.0)
    np.testing.assert_allclose(block.dynamics(0.0, chi, u),
                               backstepping_law(chi, estimate(x), circle()(0.0),
                                                BacksteppingGains.from_bsmc(BSMCGains()).array,
                                                P0)[1])
    out = block.output(0.0, chi, u, params={"ibs_tau_max": 1.0})
    assert np.max(np.abs(out[:2])) == pytest.approx(1.0)


@pytest.mark.slow  # long; runs with -m slow
def test_circle_nominal_converges():
    """No uncertainty, no disturbance: the error goes to zero (integrators too).
    Measured: max error after 10 s 5.8e-6 m, 3e-11 m at 20 s."""
    resp = simulate("circle", controller="backstepping", uncertainty=0.0, disturbance=False,
                    t_final=20, method="BDF")
    err = position_error(resp)
    assert err[resp.time >= 10].max() < 1e-4
    assert err[-1] < 1e-8
    assert np.abs(resp.states[-2:, -1]).max() < 1e-8  # χ → 0: no offset to hold


@pytest.mark.parametrize("uncertainty", [0.2, -0.2])
def test_circle_under_uncertainty_and_disturbance(uncertainty):
    """±20 % and τd: bounded, not zero. Measured over 10-20 s: max 1.76 mm, RMS
    1.23 mm for both signs (BSMC: 1.52 mm, 1.06 mm); the residual is the
    3 rad/s disturbance ripple, which neither the integrators nor a linear
    damping term removes."""
    resp = simulate("circle", controller="backstepping", uncertainty=uncertainty, t_final=20)
    late = resp.time >= 10
    err = position_error(resp)[late]
    assert 1e-3 < err.max() < 2.5e-3
    assert np.sqrt(np.mean(err ** 2)) < 1.6e-3
    assert np.abs(signal(resp, "theta") - signal(resp, "theta_ref"))[late].max() < 1e-5


@pytest.mark.slow  # long; runs with -m slow
def test_posture_heading_integral_drives_D_through_zero():
    """χ1(0) = 0 and χ1 → 0 need ∫θ dt = 0: θ changes sign, so the heading rate
    D crosses zero (at ≈ 4/k1 = 1.6 s) and φ2 ~ 1/D flings the robot away.
    Measured: nominal, D changes sign once at 1.6 s, θ dips to −0.216 rad, the
    robot reaches |x| ≈ 124 m and comes back (1e-8 m at 10 s); +20 % with τd
    leaves the 1000 m box at 1.613 s."""
    resp = simulate("posture", controller="backstepping", uncertainty=0.0, disturbance=False,
                    method="BDF")
    D = signal(resp, "D")
    flips = resp.time[1:][np.diff(np.sign(D)) != 0]
    assert len(flips) == 1 and flips[0] == pytest.approx(4 / 2.5, abs=0.05)
    assert signal(resp, "theta").min() < -0.2
    assert np.abs(signal(resp, "x")).max() > 50
    assert position_error(resp)[-1] < 1e-6
    with pytest.raises(SimulationError, match=r"diverged at t = 1\.6"):
        simulate("posture", controller="backstepping", uncertainty=0.2, method="BDF")
