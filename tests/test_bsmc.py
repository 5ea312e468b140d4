"""The BSMC: exact virtual-control derivatives, gains, conditions C1-C3."""

import math

import numpy as np
import pytest

from nhcontrol import WMRParameters
from nhcontrol.blocks.bsmc import (
    TERM_NAMES,
    BSMCGains,
    bsmc_controller,
    bsmc_law,
    bsmc_terms,
    c2_margin,
    check_posture_conditions,
)
from nhcontrol.blocks.references import circle, lemniscate
from nhcontrol.systems.wmr import plant_rhs, wheel_to_body

T = {name: k for k, name in enumerate(TERM_NAMES)}
P0 = WMRParameters().array


def estimate(x):
    v, w = wheel_to_body(x[3], x[4], P0)
    return np.array([x[0], x[1], x[2], v, w])


def terms_at(t, x, path, g):
    return bsmc_terms(estimate(x), path(t), g)


def closed_loop_rate(t, x, path, g):
    """ẋ of the nominal plant (exact parameters, no disturbance) under the BSMC."""
    return plant_rhs(x, bsmc_law(estimate(x), path(t), g, P0), np.zeros(2), P0)


@pytest.mark.parametrize("path", [circle(), lemniscate()], ids=["circle", "lemniscate"])
@pytest.mark.parametrize("delta", [0.0, 0.05])
def test_virtual_control_derivatives_are_exact_along_nominal_model(path, delta):
    """φ̇2 and φ̇3 (all terms kept) equal central differences along the nominal loop."""
    rng = np.random.default_rng(7)
    g = BSMCGains(delta=delta).array
    checked = 0
    while checked < 100:
        t = rng.uniform(5, 150)
        ref = path(t)
        pose = ref[:3] + rng.normal(0, [0.05, 0.05, 0.1])
        v, w = ref[3] + rng.normal(0, 0.05), ref[4] + rng.normal(0, 0.1)
        x = np.array([*pose, (v + P0[2] * w) / P0[0], (v - P0[2] * w) / P0[0]])
        if abs(terms_at(t, x, path, g)[T["D"]]) < 0.05:
            continue  # keep 1/D well conditioned for the finite differences
        h = 1e-6
        xdot = closed_loop_rate(t, x, path, g)
        plus, minus = terms_at(t + h, x + h * xdot, path, g), terms_at(t - h, x - h * xdot, path, g)
        mid = terms_at(t, x, path, g)
        for phi, dphi in (("phi2", "dphi2"), ("phi3", "dphi3")):
            fd = (plus[T[phi]] - minus[T[phi]]) / (2 * h)
            assert mid[T[dphi]] == pytest.approx(fd, rel=1e-5, abs=1e-6 * (1 + abs(fd))), phi
        checked += 1


def test_sliding_variable_dynamics_on_nominal_model():
    """With exact parameters, ṡ1 = −e1,1 − γ1 sat(s1/μ1) (the Σ1 design)."""
    rng = np.random.default_rng(3)
    path, gains = circle(), BSMCGains()
    g = gains.array
    for _ in range(50):
        t = rng.uniform(0, 100)
        ref = path(t)
        pose = ref[:3] + rng.normal(0, [0.05, 0.05, 0.1])
        x = np.array([*pose, rng.uniform(0, 5), rng.uniform(0, 5)])
        h = 1e-6
        xdot = closed_loop_rate(t, x, path, g)
        s1 = [terms_at(t + k * h, x + k * h * xdot, path, g)[T["s1"]] for k in (-1, 1)]
        e11 = math.remainder(x[2] - ref[2], 2 * math.pi)
        s = terms_at(t, x, path, g)[T["s1"]]
        expected = -e11 - gains.gamma1 * max(-1, min(1, s / gains.mu1))
        assert (s1[1] - s1[0]) / (2 * h) == pytest.approx(expected, rel=1e-6, abs=1e-7)


@pytest.mark.parametrize("bad, match", [
    (dict(k1=0), "k1"), (dict(k3=-1), "k3"), (dict(k4=float("nan")), "k4"),
    (dict(a1=1.0), "a1"), (dict(a2=-0.1), "a2"), (dict(gamma1=0), "gamma1"),
    (dict(mu2=0), "mu2"), (dict(delta=-1), "delta"), (dict(tau_max=0), "tau_max"),
    (dict(k1="x"), "k1"), (dict(gamma2=float("inf")), "gamma2")])
def test_invalid_gains_raise(bad, match):
    with pytest.raises(ValueError, match=match):
        BSMCGains(**bad)


def test_c2_is_the_real_pole_condition():
    """C2 margin (G − k1)² − 4 is negative exactly when the heading poles are complex."""
    paper = BSMCGains.posture()
    assert c2_margin(paper) > 0
    check_posture_conditions(paper, math.radians(90))
    for gamma1 in np.linspace(0.01, 1.0, 25):
        gains = BSMCGains.posture(gamma1=gamma1, a1=0.0)
        G = gamma1 / gains.mu1
        poles = np.roots([1, gains.k1 + G, 1 + gains.k1 * G])
        assert (c2_margin(gains) > 0) == bool(np.all(np.abs(poles.imag) < 1e-9) and
                                               abs(np.diff(poles.real))[0] > 1e-9)
    with pytest.raises(ValueError, match="C2"):
        check_posture_conditions(BSMCGains.posture(gamma1=0.2, a1=0.0), 1.0)
    with pytest.raises(ValueError, match="C3"):
        check_posture_conditions(paper, 0.0)


def test_torque_saturation_and_block():
    gains = BSMCGains(tau_max=2.0)
    x = np.array([0.3, 0.7, math.radians(45), 0, 0])
    tau = bsmc_law(estimate(x), circle()(0.0), gains.array, P0)
    assert np.max(np.abs(tau)) == pytest.approx(2.0)
    block = bsmc_controller(gains)
    assert block.output_labels[:2] == ["tau_r", "tau_l"]
    assert block.params["bsmc_k1"] == 3.5 and block.params["ctrl_m"] == 4.0
    out = block.output(0.0, [], np.concatenate([estimate(x), circle()(0.0)]))
    np.testing.assert_allclose(out[:2], tau)
    out = block.output(0.0, [], np.concatenate([estimate(x), circle()(0.0)]),
                       params={"bsmc_tau_max": 1.0})
    assert np.max(np.abs(out[:2])) == pytest.approx(1.0)
