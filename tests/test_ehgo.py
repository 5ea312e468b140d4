"""The extended high-gain observer: what it estimates, its poles, what it buys in closed loop."""

import math

import numpy as np
import pytest
from conftest import random_states
from hypothesis import given, settings
from hypothesis import strategies as st

from nhcontrol.analysis import velocity_error_bound
from nhcontrol.analysis.observer import analytic_hgo_poles, eps_sweep, hgo_pole_check
from nhcontrol.blocks import estimators as est
from nhcontrol.metrics import metrics, position_error
from nhcontrol.plotting import signal
from nhcontrol.simulate import simulate
from nhcontrol.systems import wmr
from nhcontrol.systems.wmr import WMRParameters

P0 = WMRParameters().array


def late(resp, t0=5.0):
    return resp.time >= t0


# ---------------------------------------------------------------- kernel

def test_sigma_is_exactly_the_model_gap(rng):
    """With ẑ = z and σ̂ = σ (true rate minus nominal model), the observer
    moves exactly like the true normal form, parameter error and τd included."""
    gains = est.validate_ehgo_gains(**est.EHGO_TRACKING)
    for x in random_states(rng, 50):
        p = WMRParameters().scaled(rng.uniform(0.8, 1.2)).array
        tau, taud = rng.uniform(-5, 5, 2), rng.uniform(-5, 5, 2)
        z = wmr.normal_form(x, p)
        true = wmr.nf_rhs(z, tau, taud, p)
        sigma = true[[2, 4]] - wmr.nf_rhs(z, tau, np.zeros(2), P0)[[2, 4]]
        d = est.ehgo_rhs(np.concatenate([z, sigma]), x[:3], tau, gains, P0)
        np.testing.assert_allclose(d[:5], true, rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(d[5:], 0.0, atol=1e-12)


def test_injection_gains(rng):
    """Each output error drives only its own chain, with ai1/εi, ai2/εi², ai3/εi³."""
    gains = est.validate_ehgo_gains(4, 6, 3, 9, 30, 36, 0.01, 0.02, 5)
    x = random_states(rng, 1)[0]
    zh = np.concatenate([wmr.normal_form(x, P0), [0.3, -0.2]])
    base = est.ehgo_rhs(zh, x[:3], np.zeros(2), gains, P0)
    for k, expect in [(0, [-5, 0, 0, 0, 0, 0, 0]),
                      (1, [0, -4 / 0.01, -6 / 1e-4, 0, 0, -3 / 1e-6, 0]),
                      (3, [0, 0, 0, -9 / 0.02, -30 / 4e-4, 0, -36 / 8e-6])]:
        dz = np.zeros(7)
        dz[k] = 1e-7
        d = est.ehgo_rhs(zh + dz, x[:3], np.zeros(2), gains, P0) - base
        model = np.zeros(7)
        model[:5] = wmr.nf_rhs(zh[:5] + dz[:5], np.zeros(2), np.zeros(2), P0) - wmr.nf_rhs(
            zh[:5], np.zeros(2), np.zeros(2), P0)
        np.testing.assert_allclose((d - model) / 1e-7, expect, rtol=1e-6, atol=1e-3)
    # σ̂ enters its own velocity row with unit gain
    for k, row in ((5, 2), (6, 4)):
        dz = np.zeros(7)
        dz[k] = 1.0
        d = est.ehgo_rhs(zh + dz, x[:3], np.zeros(2), gains, P0) - base
        assert d[row] == pytest.approx(1.0) and np.count_nonzero(np.round(d, 12)) == 1


def test_block_equals_kernel_and_swaps_in_for_the_hgo(rng):
    blk = est.ehgo_estimator(**est.EHGO_POSTURE, xhat0=est.XHAT0_POSTURE)
    hgo = est.hgo_estimator(**est.HGO_POSTURE)
    assert blk.input_labels == hgo.input_labels and blk.output_labels == hgo.output_labels
    assert blk.state_labels == [*hgo.state_labels, "sigma1_hat", "sigma2_hat"]
    np.testing.assert_allclose(blk.initial_state, [0, math.radians(45), 0, 0, 0, 0, 0], atol=1e-15)
    gains = est.validate_ehgo_gains(**est.EHGO_POSTURE)
    for x in random_states(rng, 10):
        zh = np.concatenate([wmr.normal_form(x, P0), rng.normal(0, 5, 2)])
        u = np.concatenate([x[:3], rng.uniform(-5, 5, 2)])
        np.testing.assert_array_equal(blk.dynamics(0, zh, u),
                                      est.ehgo_rhs(zh, u[:3], u[3:], gains, P0))
        np.testing.assert_array_equal(blk.output(0, zh, u), est.estimate_output(zh[:5], P0))
    g2 = gains.copy()
    g2[6] = 0.05
    np.testing.assert_array_equal(blk.dynamics(0, zh, u, params={"ehgo_eps1": 0.05}),
                                  est.ehgo_rhs(zh, u[:3], u[3:], g2, P0))


@pytest.mark.parametrize("h1, h2", [(2.0, 3.0), (6.0, 11.0), (6.0, 13.0), (2.0, 6.0)])
def test_extended_gains_keep_the_pair_and_add_its_natural_frequency(h1, h2):
    a = est.extended_gains(h1, h2)
    np.testing.assert_allclose(sorted(np.roots([1, *a]), key=np.angle),
                               sorted([*np.roots([1, h1, h2]), -math.sqrt(h2)], key=np.angle),
                               rtol=1e-9)


# ---------------------------------------------------------------- validation

@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-20, 20, allow_nan=False), min_size=3, max_size=3))
def test_routh_check_agrees_with_the_roots(a):
    roots = np.roots([1.0, *a])
    margin = -roots.real.max()
    if abs(margin) < 1e-6:
        return  # on the boundary: either verdict is round-off
    args = dict(a11=a[0], a12=a[1], a13=a[2], a21=3, a22=3, a23=1, eps1=0.01, eps2=0.01, L_eta=5)
    if margin > 0:
        est.validate_ehgo_gains(**args)
    else:
        with pytest.raises(ValueError, match="not Hurwitz"):
            est.validate_ehgo_gains(**args)


@pytest.mark.parametrize("change, message", [
    (dict(a12=0.5), "a11 a12 > a13"), (dict(a23=-1.0), "not Hurwitz"),
    (dict(eps2=0.0), "eps2 must be > 0"), (dict(eps1=-0.01), "eps1 must be > 0"),
    (dict(L_eta=0.0), "L_eta must be > 0"), (dict(a21=math.nan), "finite"),
])
def test_bad_gains_are_refused(change, message):
    with pytest.raises(ValueError, match=message):
        est.ehgo_estimator(**{**est.EHGO_TRACKING, **change})


def test_bad_initial_estimate_and_eps_through_simulate():
    with pytest.raises(ValueError, match="finite"):
        est.ehgo_estimator(xhat0=(0.0, math.nan, 0.0))
    with pytest.raises(ValueError, match="eps must be a finite number > 0, got 0.0"):
        simulate("circle", estimator="ehgo", eps=0.0, t_final=1)
    with pytest.raises(ValueError, match="eps1 must be > 0"):
        simulate("circle", estimator="ehgo", t_final=1, params={"ehgo_eps1": -0.01})


# ---------------------------------------------------------------- poles

@pytest.mark.parametrize("gains", [est.EHGO_TRACKING, est.EHGO_POSTURE])
def test_linearized_error_poles_are_the_cubics_roots_over_eps(gains):
    check = hgo_pole_check(gains)
    assert check["max_relative_error"] < 1e-8
    assert check["decoupling"] < 1e-9
    assert check["hurwitz"] and len(check["poles"]) == 7
    # the paper's HGO poles, plus one real pole per channel at -sqrt(hi2)/eps
    hgo = est.HGO_TRACKING if gains is est.EHGO_TRACKING else est.HGO_POSTURE
    extra = [-math.sqrt(hgo["h12"]) / 0.01, -math.sqrt(hgo["h22"]) / 0.01]
    np.testing.assert_allclose(sorted(check["poles"], key=lambda z: (z.real, z.imag)),
                               sorted([*analytic_hgo_poles(hgo), *extra],
                                      key=lambda z: (z.real, z.imag)), rtol=1e-8)
    for row in eps_sweep(gains, (0.005, 0.05)):
        assert row["max_relative_error"] < 1e-8


# ---------------------------------------------------------------- closed loop

def test_circle_recovers_state_feedback_and_velocity_error_matches_prediction():
    """Output feedback, +20 %, τd: the position error is the state-feedback one.

    Measured over [5, 30] s: 1.53 mm max (state feedback 1.52 mm; the HGO
    1.05 cm), |v − v̂| 3.83e-3 m/s = ε² (a21/a23) ω_d 2 P4,0 |τd|."""
    resp = simulate("circle", estimator="ehgo", t_final=30)
    k = late(resp)
    assert position_error(resp)[k].max() < 2.5e-3
    ev = np.abs(signal(resp, "v") - signal(resp, "v_hat"))[k].max()
    assert ev == pytest.approx(velocity_error_bound("circle", estimator="ehgo"), rel=0.05)
    assert np.abs(signal(resp, "omega") - signal(resp, "omega_hat"))[k].max() < 1e-4


def test_velocity_error_is_quadratic_in_eps():
    errors = [metrics(simulate("circle", estimator="ehgo", eps=e, t_final=8), 5)["max_v_error"]
              for e in (0.01, 0.005)]
    assert errors[0] / errors[1] == pytest.approx(4.0, rel=0.05)


def test_small_eps_without_torque_bound_diverges_with_a_clear_error():
    """Peaking grows as ε shrinks; unbounded, the loop leaves the box (measured t = 0.34 s)."""
    from nhcontrol import SimulationError
    with pytest.raises(SimulationError, match=r"diverged at t = 0\.\d+ s"):
        simulate("circle", estimator="ehgo", eps=0.0025, tau_max=math.inf, t_final=2)
    ok = simulate("circle", estimator="ehgo", eps=0.0025, tau_max=40.0, t_final=6)
    assert position_error(ok)[late(ok)].max() < 2.5e-3


@pytest.mark.slow  # a sampled loop to compile, ~11 s; tests/test_fast_sampled.py -m slow covers it
def test_sampled_and_fast_paths_run_it():
    samp = simulate("circle", estimator="ehgo", t_final=6, sample_time=1e-3)
    assert position_error(samp)[late(samp)].max() < 2.5e-3
    quick = simulate("posture", estimator="ehgo", t_final=10, method="fast")
    assert max(abs(signal(quick, n)[-1]) for n in ("x", "y")) < 0.01


# ---------------------------------------------------------------- linear analysis

def test_closed_loop_separates_into_state_feedback_and_observer_poles():
    """Tracking error loop on the circle with the extended HGO, nominal plant:
    the poles are the state-feedback ones and the observer's, to round-off."""
    from nhcontrol.analysis import AnalysisConfig
    from nhcontrol.analysis.observer import match_poles
    from nhcontrol.analysis.report import _separation, closed_loop_poles
    cfg = AnalysisConfig("tracking", "ehgo")
    assert set(cfg.hgo_gains) == set(est.EHGO_GAIN_NAMES)
    section, _ = closed_loop_poles(cfg)
    assert section["hurwitz"] and len(section["poles"]) == 12
    assert _separation(cfg, section["poles"]) < 1e-8
    sf, _ = closed_loop_poles(AnalysisConfig("tracking", "state"))
    # on the circle (ω_r = 0.05 rad/s) the observer poles sit a little off their
    # at-rest values (measured: 1.1e-4 relative, -331.62 against -331.66)
    union = np.concatenate([sf["poles"], analytic_hgo_poles(est.EHGO_TRACKING)])
    assert match_poles(section["poles"], union)[1] < 1e-3


def test_extended_hgo_costs_torque_gain_margin():
    """Measured at the right-wheel torque, ε = 0.01: HGO 25.6 dB, extended HGO 21.7 dB."""
    from nhcontrol.analysis import AnalysisConfig, analysis_loop, linearize
    from nhcontrol.analysis.margins import frequency_grid, siso_margins
    margins = {}
    for name in ("hgo", "ehgo"):
        bl = analysis_loop(AnalysisConfig("tracking", name), "torque", (0,))
        x0 = np.zeros(bl.nstates)  # the nominal loop's equilibrium
        L = -linearize(bl, x0, bl.output(0.0, x0, np.zeros(1)))
        margins[name] = siso_margins(L, frequency_grid(400))["gain_margin_upper_db"]
    assert 20 < margins["ehgo"] < margins["hgo"] - 2


def test_analysis_refuses_gains_of_the_other_observer():
    from nhcontrol.analysis import AnalysisConfig
    with pytest.raises(ValueError, match="unknown observer gain"):
        AnalysisConfig("tracking", "ehgo", observer={"h11": 2.0})
    with pytest.raises(ValueError, match="not Hurwitz"):
        AnalysisConfig("tracking", "ehgo", observer={"a13": 100.0})


def test_monte_carlo_posture_with_the_extended_hgo():
    """±20 % draws of every parameter and of the disturbance phase, output feedback.

    Measured on 200 draws (seed 1, ``nhcontrol montecarlo --n 200 --reference
    posture --estimator ehgo``): final position error median 3.3 mm, 95th
    percentile 4.4 mm (the HGO: 2.0 cm and 2.7 cm), none diverged."""
    from nhcontrol.montecarlo import montecarlo
    res = montecarlo(12, 0.2, "posture", "ehgo", seed=1)
    final = np.asarray(res.table["final_position_error"])
    assert res.summary["n_diverged"] == 0
    assert final.max() < 0.01
