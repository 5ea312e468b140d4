"""The smoothed super-twisting observer: its equations, its equilibrium, what δ buys, a closed loop.

Every number quoted in ``docs/estimators.md`` ("Super-twisting observer
(sta)") is measured here.
"""

import math

import control as ct
import numpy as np
import pytest
from conftest import random_states
from scipy.integrate import solve_ivp

from nhcontrol.blocks.bsmc import BSMCGains, bsmc_controller
from nhcontrol.blocks.disturbance import disturbance_source
from nhcontrol.blocks.estimators import hgo as hgo_mod
from nhcontrol.blocks.estimators import sta
from nhcontrol.blocks.estimators.common import XHAT0_POSTURE, XHAT0_TRACKING, estimate_output
from nhcontrol.blocks.plant import wmr_plant
from nhcontrol.blocks.references import reference_generator
from nhcontrol.blocks.sensors import sensor
from nhcontrol.loop import closed_loop
from nhcontrol.systems import wmr
from nhcontrol.systems.wmr import WMRParameters

NOMINAL = WMRParameters()
P0 = NOMINAL.array
X0_TRACKING = np.array([0.3, 0.7, math.radians(45), 0.0, 0.0])
X0_POSTURE = np.array([5.0, 5.0, math.radians(90), 0.0, 0.0])
#: What the nominal model misses in ξ̇2,2 under τd = 5 sin 3t on both wheels: 2 P4,0 |τd|.
F2_NOMINAL = 2 * NOMINAL.P4 * 5.0


def steady_error(F, k1, k2, delta):
    """Equilibrium (e1, e2) of ė1 = e2 − k1 φ1(e1), ė2 = F − k2 φ2(e1), |F| < k2."""
    rho = np.asarray(F) / k2
    return (delta * np.arctanh(rho),
            k1 * np.sign(rho) * np.sqrt(0.5 * delta * np.log(1.0 / (1.0 - rho ** 2))))


def log_cosh(x):
    """ln cosh x: its Taylor series below 0.1 (logaddexp cancels there), logaddexp above."""
    x = np.abs(np.asarray(x, float))
    x2 = x * x
    series = x2 / 2 - x2 ** 2 / 12 + x2 ** 3 / 45 - 17 * x2 ** 4 / 2520 + 31 * x2 ** 5 / 14175
    return np.where(x < 0.1, series, np.logaddexp(x, -x) - math.log(2.0))


# ---------------------------------------------------------------- the smoothing

@pytest.mark.parametrize("delta", [1e-6, 1e-4, 0.3])
def test_smoothed_pair(delta):
    """φ2 = tanh(e/δ), φ1 = sign(e) √(δ ln cosh(e/δ)): odd, increasing, φ2 = 2 φ1 φ1',
    slopes 1/√(2δ) and 1/δ at 0, the discontinuous pair for |e| ≫ δ."""
    e = delta * np.concatenate([-np.logspace(-8, 4, 200)[::-1], [0.0], np.logspace(-8, 4, 200)])
    phi = np.array([sta.sta_smooth(x, delta) for x in e])
    p1, p2 = phi[:, 0], phi[:, 1]
    np.testing.assert_allclose(p2, np.tanh(e / delta), rtol=1e-14, atol=1e-300)
    np.testing.assert_allclose(p1, np.sign(e) * np.sqrt(delta * log_cosh(e / delta)),
                               rtol=1e-13, atol=0)
    assert p1[200] == 0.0 and p2[200] == 0.0
    np.testing.assert_array_equal(p1, -p1[::-1])
    assert np.all(np.diff(p1) > 0) and np.all(np.diff(p2) >= 0) and np.all(np.abs(p2) <= 1.0)
    # φ2 = 2 φ1 φ1' (central differences away from 0)
    for x in delta * np.array([-7.0, -1.3, -0.2, 0.05, 0.6, 2.5, 11.0]):
        h = 1e-6 * delta
        d1 = (sta.sta_smooth(x + h, delta)[0] - sta.sta_smooth(x - h, delta)[0]) / (2 * h)
        assert 2 * sta.sta_smooth(x, delta)[0] * d1 == pytest.approx(sta.sta_smooth(x, delta)[1],
                                                                       rel=1e-6)
    # slopes at the equilibrium
    h = 1e-9 * delta
    assert sta.sta_smooth(h, delta)[0] / h == pytest.approx(1 / math.sqrt(2 * delta), rel=1e-9)
    assert sta.sta_smooth(h, delta)[1] / h == pytest.approx(1 / delta, rel=1e-9)
    # far out: φ1² = |e| − δ ln 2, φ2 = sign e
    big = np.abs(e) > 30 * delta
    np.testing.assert_allclose(p1[big] ** 2, np.abs(e[big]) - delta * math.log(2), rtol=1e-12)
    np.testing.assert_array_equal(np.abs(p2[big]), 1.0)
    assert np.all(p1[e > 0] ** 2 < e[e > 0])  # |k1 φ1| < k1 |e|^{1/2}: bounded injection
    # no overflow, no underflow to NaN
    for x in (1e300, -1e300, 1e-300, 5e-324):
        assert all(math.isfinite(v) for v in sta.sta_smooth(x, delta))


# ---------------------------------------------------------------- kernel and block

def numpy_sta_rhs(zh, meas, tau, g, p):
    """The observer written out from docs/estimators.md and the design notes, in NumPy."""
    k11, k12, k21, k22, delta, l_eta = g
    r, m, L, d, inertia = p
    p3, p4, p5 = L / (r * inertia), 1 / (r * m), m * d / inertia
    eta, xi11, w, xi21, xi22 = zh
    x, y, th = meas
    zeta, y1, y2 = x * np.sin(th) - y * np.cos(th), th, x * np.cos(th) + y * np.sin(th)
    v = w * eta + xi22
    alpha = np.array([0.0, -w ** 2 * xi21])
    gamma = np.array([p5 * w * v, -d * w ** 2 - p5 * w * eta * v])
    beta = np.array([[p3, -p3], [p4 - p3 * eta, p4 + p3 * eta]])
    acc = alpha + gamma + beta @ tau

    def phi(e):
        return np.sign(e) * np.sqrt(delta * log_cosh(e / delta)), np.tanh(e / delta)

    (r1, s1), (r2, s2) = phi(y1 - xi11), phi(y2 - xi21)
    return np.array([w * xi21 + l_eta * (zeta - eta), w + k11 * r1, acc[0] + k12 * s1,
                     xi22 + k21 * r2, acc[1] + k22 * s2])


def test_kernel_is_the_observer_equations(rng):
    """sta_rhs against the equations in NumPy, at random states and estimates,
    with errors from 1e-3 δ to 10⁴ δ (the linear zone and the sliding regime)."""
    for gains in (sta.STA_TRACKING, sta.STA_POSTURE, dict(sta.STA_TRACKING, delta=0.05, k12=2.0)):
        g = sta.validate_sta_gains(**gains)
        for x in random_states(rng, 40):
            z = wmr.normal_form(x, P0)
            zh = z + rng.choice([-1, 1], 5) * gains["delta"] * 10.0 ** rng.uniform(-3, 4, 5)
            tau = rng.uniform(-5, 5, 2)
            np.testing.assert_allclose(sta.sta_rhs(zh, x[:3], tau, g, P0),
                                       numpy_sta_rhs(zh, x[:3], tau, g, P0),
                                       rtol=1e-9, atol=1e-9)


def test_block_update_is_the_kernel(rng):
    blk = sta.sta_estimator(**sta.STA_POSTURE, xhat0=(0.0, 0.0, math.radians(45)))
    hgo = hgo_mod.hgo_estimator()
    assert blk.input_labels == hgo.input_labels and blk.output_labels == hgo.output_labels
    assert blk.state_labels == hgo.state_labels == list(sta.STA_STATES)
    assert set(blk.params) == {f"sta_{k}" for k in sta.STA_GAIN_NAMES} | {
        f"sta_{k}" for k in wmr.PARAMETER_NAMES}
    assert blk.kernels.rhs is sta.sta_block_rhs
    np.testing.assert_allclose(blk.initial_state, [0, math.radians(45), 0, 0, 0], atol=1e-15)
    g = sta.validate_sta_gains(**sta.STA_POSTURE)
    for x in random_states(rng, 20):
        zh = wmr.normal_form(x, P0) + rng.normal(0, 0.05, 5)
        u = np.concatenate([x[:3], rng.uniform(-5, 5, 2)])
        np.testing.assert_array_equal(blk.dynamics(0, zh, u), sta.sta_rhs(zh, u[:3], u[3:], g, P0))
        np.testing.assert_array_equal(blk.output(0, zh, u), estimate_output(zh, P0))
    # params override the gains (δ included) and the nominal model, as in a simulation
    g2, p2 = g.copy(), WMRParameters(m=5.0).array
    g2[4] = 3e-3
    np.testing.assert_array_equal(blk.dynamics(0, zh, u, params={"sta_delta": 3e-3, "sta_m": 5.0}),
                                  sta.sta_rhs(zh, u[:3], u[3:], g2, p2))


def test_exact_estimate_stays_exact(rng):
    """ẑ = z, no parameter error, no τd: the injection vanishes (φ1(0) = φ2(0) = 0)
    and the estimate moves exactly like the normal form, so the error's derivative is 0."""
    for gains in (sta.STA_TRACKING, sta.STA_POSTURE, dict(sta.STA_TRACKING, delta=1e-8)):
        g = sta.validate_sta_gains(**gains)
        for x in random_states(rng, 50):
            tau = rng.uniform(-10, 10, 2)
            z = wmr.normal_form(x, P0)
            np.testing.assert_allclose(sta.sta_rhs(z, x[:3], tau, g, P0),
                                       wmr.nf_rhs(z, tau, np.zeros(2), P0), rtol=1e-13, atol=1e-12)
            np.testing.assert_allclose(sta.sta_injection(z, x[:3], g), 0.0, atol=1e-13)


@pytest.mark.parametrize("gains", [sta.STA_TRACKING, sta.STA_POSTURE,
                                   dict(sta.STA_TRACKING, delta=0.01, k11=1.0, k22=20.0)])
def test_linearized_error_poles(gains):
    """Plant + observer linearized at rest with the exact estimate (central differences).

    At rest every coupling through ᾱ, Γ̄0, β̄0 τ vanishes but the triangular
    η̂ ← ξ̂12 term, so the error poles are −Lη and, per channel, the roots of
    s² + (ki1/√(2δ)) s + ki2/δ: the HGO's with ε = √(2δ), h1 = ki1, h2 = 2 ki2.
    """
    g = sta.validate_sta_gains(**gains)
    x_rest = np.array([0.4, -0.3, 0.7, 0.0, 0.0])

    def f(s):
        return np.concatenate([wmr.plant_rhs(s[:5], np.zeros(2), np.zeros(2), P0),
                               sta.sta_rhs(s[5:], s[:3], np.zeros(2), g, P0)])

    s0 = np.concatenate([x_rest, wmr.normal_form(x_rest, P0)])
    h = 1e-3 * gains["delta"]
    A = np.column_stack([(f(s0 + h * e) - f(s0 - h * e)) / (2 * h) for e in np.eye(10)])
    np.testing.assert_allclose(A[:5, 5:], 0.0, atol=1e-9)
    d = gains["delta"]
    expected = [-gains["L_eta"]]
    hgo_equiv = [-gains["L_eta"]]
    for i in (1, 2):
        k1, k2 = gains[f"k{i}1"], gains[f"k{i}2"]
        expected += list(np.roots([1, k1 / math.sqrt(2 * d), k2 / d]))
        hgo_equiv += list(np.roots([1, k1, 2 * k2]) / math.sqrt(2 * d))
    key = lambda s: (round(s.real, 3), s.imag)  # noqa: E731
    got = sorted(np.linalg.eigvals(A[5:, 5:]), key=key)
    np.testing.assert_allclose(got, sorted(expected, key=key), rtol=1e-6)
    np.testing.assert_allclose(got, sorted(hgo_equiv, key=key), rtol=1e-6)


def test_default_poles_quoted_in_the_docstring():
    d = sta.STA_POSTURE["delta"]
    c2 = np.roots([1, sta.STA_POSTURE["k21"] / math.sqrt(2 * d), sta.STA_POSTURE["k22"] / d])
    np.testing.assert_allclose(sorted(c2, key=np.imag), [-918.6 - 1567.2j, -918.6 + 1567.2j],
                               atol=0.1)
    d = sta.STA_TRACKING["delta"]
    c2 = np.roots([1, sta.STA_TRACKING["k21"] / math.sqrt(2 * d), sta.STA_TRACKING["k22"] / d])
    c1 = np.roots([1, sta.STA_TRACKING["k11"] / math.sqrt(2 * d), sta.STA_TRACKING["k12"] / d])
    np.testing.assert_allclose(sorted(c2, key=np.imag), [-474.3 - 809.3j, -474.3 + 809.3j],
                               atol=0.1)
    np.testing.assert_allclose(sorted(c1, key=np.imag), [-118.6 - 202.3j, -118.6 + 202.3j],
                               atol=0.1)


# ---------------------------------------------------------------- the gain rule

def test_default_gains_follow_levant_rule_on_the_bounds(rng):
    """k = (1.5 √f+, 1.1 f+) on STA_BOUNDS, and the bounds are the stated rule.

    f2+ = 2 P4 |τd| + 2 |ΔP4| τman at the −20 % corner of r and m: 78.1 m/s²
    from τd (which β̄2 sees as 2 P4 τd whatever η; channel 1 not at all), plus
    225 m/s² for posture, whose manoeuvre uses the 40 N·m bound (τman = 40).
    """
    for kind, gains in (("tracking", sta.STA_TRACKING), ("posture", sta.STA_POSTURE)):
        f1, f2 = sta.STA_BOUNDS[kind]
        assert (gains["k11"], gains["k12"]) == pytest.approx((1.5 * math.sqrt(f1), 1.1 * f1))
        assert (gains["k21"], gains["k22"]) == pytest.approx((1.5 * math.sqrt(f2), 1.1 * f2))
        assert sta.sta_gains(kind) == gains
    assert sta.STA_TRACKING["L_eta"] == hgo_mod.HGO_TRACKING["L_eta"]
    assert sta.STA_POSTURE["L_eta"] == hgo_mod.HGO_POSTURE["L_eta"]
    assert F2_NOMINAL == pytest.approx(50.0)
    corner = NOMINAL.scaled(0.8)
    from_taud = 2 * corner.P4 * 5.0
    from_torque = 2 * (corner.P4 - NOMINAL.P4) * 40.0
    assert (from_taud, from_torque) == pytest.approx((78.125, 225.0))
    assert sta.STA_BOUNDS["tracking"][1] == pytest.approx(from_taud, abs=2.0)
    assert sta.STA_BOUNDS["posture"][1] == pytest.approx(from_taud + from_torque, abs=3.2)
    worst = 0.0
    taud = np.array([5.0, 5.0])
    for x in random_states(rng, 200):
        p = NOMINAL.sample(rng, 0.2).array
        _, _, beta = wmr.nf_terms(wmr.normal_form(x, p), p)
        assert (beta @ taud)[0] == pytest.approx(0.0, abs=1e-12)  # common mode: not in channel 1
        assert (beta @ taud)[1] == pytest.approx(10 / (p[0] * p[1]), rel=1e-12)  # 2 P4 τd
        worst = max(worst, abs((beta @ taud)[1]))
    assert worst <= from_taud < sta.STA_BOUNDS["tracking"][1]
    with pytest.raises(ValueError, match="f_plus"):
        sta.levant_gains(0.0)
    with pytest.raises(ValueError, match="kind"):
        sta.sta_gains("lemniscate")


# ---------------------------------------------------------------- open-loop runs

def run_open_loop(rhs, gains, T, x0, z0, dist=5.0, gentle=True, rtol=1e-9, atol=1e-11):
    """Nominal plant (plant_rhs) and observer integrated together by SciPy's LSODA.

    Torques [0.05 sin t + 0.03, 0.05 cos 1.3t] (``gentle``) or zero, plus
    τd = dist·sin 3t on both wheels. Returns t, the plant states, the estimates.
    """
    g = np.asarray(gains, float)

    def f(t, s):
        tau = (np.array([0.05 * math.sin(t) + 0.03, 0.05 * math.cos(1.3 * t)]) if gentle
               else np.zeros(2))
        taud = np.full(2, dist * math.sin(3 * t))
        return np.concatenate([wmr.plant_rhs(s[:5], tau, taud, P0),
                               rhs(s[5:], s[:3], tau, g, P0)])

    t = np.linspace(0, T, round(T * 1000) + 1)
    sol = solve_ivp(f, (0, T), np.concatenate([x0, z0]), method="LSODA", t_eval=t,
                    rtol=rtol, atol=atol)
    assert sol.success
    return sol.t, sol.y[:5], sol.y[5:], sol.nfev


def velocity_errors(x, zh):
    v, w = wmr.wheel_to_body(x[3], x[4], P0)
    est = np.array([estimate_output(z, P0) for z in zh.T]).T
    return v - est[3], w - est[4]


def test_steady_error_is_the_smoothed_equilibrium_and_scales_with_delta():
    """Plant at rest, τ = 0, τd = 5 sin 3t: the model misses F2 = −50 sin 3t m/s² in ξ̇2,2.

    The error follows the equilibrium e21 = δ artanh(F/k22),
    e22 = k21 √(δ/2 · ln 1/(1 − F²/k22²)) (quasi-static: 3 rad/s against
    poles ≥ 10² rad/s), e22 within 0.15 % and e21 within 2 % (its lag, at δ = 1e-3)
    for every δ, so the band is ∝ δ in position
    and ∝ √δ in velocity. Measured max |e22| after 0.5 s: 0.187 (δ = 1e-3),
    0.0592 (1e-4), 0.0187 (1e-5) m/s; max |e21| 6.45e-4, 6.45e-5, 6.45e-6 m;
    ratios per decade of δ √10 and 10. The price is solver work: SciPy's LSODA
    (rtol 1e-9) needs 835, 1809 and 5192 evaluations for the 2 s. The HGO
    (ε = 0.01) under the same input: 0.273 m/s, 4.6× the default STA's.
    """
    x0 = np.zeros(5)
    z0 = wmr.normal_form(x0, P0)
    k21, k22 = sta.STA_TRACKING["k21"], sta.STA_TRACKING["k22"]
    band, nfev = {}, {}
    for delta in (1e-3, 1e-4, 1e-5):
        g = sta.validate_sta_gains(**dict(sta.STA_TRACKING, delta=delta))
        t, x, zh, nfev[delta] = run_open_loop(sta.sta_rhs, g, 2.0, x0, z0, gentle=False)
        z = np.array([wmr.normal_form(s, P0) for s in x.T]).T
        e = z - zh
        F = -F2_NOMINAL * np.sin(3 * t)
        e1, e2 = steady_error(F, k21, k22, delta)
        big = (t > 0.5) & (np.abs(F) > 25)
        np.testing.assert_allclose(e[3, big], e1[big], rtol=0.025)
        np.testing.assert_allclose(e[4, big], e2[big], rtol=2e-3)
        late = t > 0.5
        np.testing.assert_allclose(e[[1, 2]][:, late], 0.0, atol=1e-12)  # no input in channel 1
        band[delta] = (np.abs(e[3, late]).max(), np.abs(e[4, late]).max())
    assert band[1e-4][1] == pytest.approx(steady_error(F2_NOMINAL, k21, k22, 1e-4)[1], rel=1e-3)
    assert band[1e-4][1] == pytest.approx(0.0592, abs=1e-4)
    for big_d, small_d in ((1e-3, 1e-4), (1e-4, 1e-5)):
        assert band[big_d][0] / band[small_d][0] == pytest.approx(10.0, rel=5e-3)
        assert band[big_d][1] / band[small_d][1] == pytest.approx(math.sqrt(10.0), rel=5e-3)
        assert nfev[small_d] > nfev[big_d]  # the price: a stiffer observer, more solver work
    # the HGO under the same input: ε h21/h22 · 50 m/s²
    t, x, zh, _ = run_open_loop(hgo_mod.hgo_rhs, hgo_mod.validate_hgo_gains(**hgo_mod.HGO_TRACKING),
                                2.0, x0, z0, gentle=False)
    z = np.array([wmr.normal_form(s, P0) for s in x.T]).T
    ev_hgo = np.abs(z[4] - zh[4])[t > 0.5].max()
    assert ev_hgo == pytest.approx(0.01 * 6 / 11 * F2_NOMINAL, rel=0.01)
    assert ev_hgo / band[1e-4][1] == pytest.approx(4.6, abs=0.05)


def test_converges_from_the_papers_guess_into_a_band_that_shrinks_with_delta():
    """Known gentle torques plus τd = 5 sin 3t, plant from (0.3, 0.7, 45°), estimate from
    (0, 0, 57°) (0.76 m and 12° off, velocities 0).

    The velocity errors enter the quasi-static band B(δ) = 1.05 · k21 √(δ/2 · ln
    1/(1 − (50/k22)²)) (0.062 m/s at the default δ) at a finite time T_in and
    stay in it to the end of the 3 s run. Measured: T_in = 0.240 s (δ = 1e-3),
    0.285 s (1e-4), 0.353 s (1e-5); the band after 1.5 s is 0.187, 0.0592,
    0.0187 m/s (ratio √10 per decade); |ω − ω̂| after 0.5 s 2.0e-4, 2.6e-6,
    2.6e-7 rad/s. Peaks during the transient: |v − v̂| 6.4 m/s, |ω − ω̂|
    0.83 rad/s, bounded by the injection (ξ̂̇22 − model ≤ k22 = 88 m/s²); the
    HGO (ε = 0.01) from the same guess peaks at 92 m/s and 19 rad/s, enters
    its own band (0.273 m/s, 1.05 × that) at 0.035 s and stays there.
    """
    z0 = hgo_mod.hgo_initial_state(XHAT0_TRACKING)
    k21, k22 = sta.STA_TRACKING["k21"], sta.STA_TRACKING["k22"]
    bands, entry = {}, {}
    for delta in (1e-3, 1e-4, 1e-5):
        g = sta.validate_sta_gains(**dict(sta.STA_TRACKING, delta=delta))
        t, x, zh, _ = run_open_loop(sta.sta_rhs, g, 3.0, X0_TRACKING, z0)
        ev, ew = velocity_errors(x, zh)
        B = 1.05 * steady_error(F2_NOMINAL, k21, k22, delta)[1]
        outside = np.flatnonzero(np.abs(ev) > B)
        assert outside.size and outside[-1] < t.size - 1
        entry[delta] = t[outside[-1] + 1]
        assert 0.1 < entry[delta] < 0.5
        bands[delta] = np.abs(ev[t >= 1.5]).max()
        assert np.abs(ew[t >= 0.5]).max() < 1e-3
        if delta == 1e-4:
            peak_v, peak_w = np.abs(ev).max(), np.abs(ew).max()
    assert bands[1e-3] / bands[1e-4] == pytest.approx(math.sqrt(10), rel=0.02)
    assert bands[1e-4] / bands[1e-5] == pytest.approx(math.sqrt(10), rel=0.02)
    t, x, zh, _ = run_open_loop(hgo_mod.hgo_rhs, hgo_mod.validate_hgo_gains(**hgo_mod.HGO_TRACKING),
                                3.0, X0_TRACKING, z0)
    ev_h, ew_h = velocity_errors(x, zh)
    hgo_band = np.abs(ev_h[t >= 1.5]).max()
    assert hgo_band == pytest.approx(0.01 * 6 / 11 * F2_NOMINAL, rel=0.03)
    assert hgo_band > 4 * bands[1e-4]
    assert peak_v < 10 and peak_w < 1.0           # bounded injection: no peaking
    assert np.abs(ev_h).max() > 50 and np.abs(ew_h).max() > 10  # the HGO peaks


# ---------------------------------------------------------------- closed loop

def run_loop(est, reference="circle", scale=1.2, T=10.0):
    """The brief's loop, wired by hand: BSMC with the 40 N·m bound (tracking gains with
    δ = 0.01 on the circle, ``BSMCGains.posture`` for posture), true parameters
    ``scale`` × nominal, τd = 5 sin 3t, the paper's start; python-control's
    LSODA, rtol 1e-6, atol 1e-8, max_step 0.01. Returns the measures and the
    number of the solver's right-hand-side calls."""
    true = NOMINAL.scaled(scale)
    if reference == "posture":
        gains, start = BSMCGains.posture(tau_max=40.0), X0_POSTURE
    else:
        gains, start = BSMCGains(delta=0.01, tau_max=40.0), X0_TRACKING
    loop = closed_loop(plant=wmr_plant(true), reference=reference_generator(reference),
                       controller=bsmc_controller(gains), estimator=est,
                       disturbance=disturbance_source(5.0), sensor=sensor())
    calls = [0]
    rhs = loop._rhs

    def counted(t, x, u):
        calls[0] += 1
        return rhs(t, x, u)

    loop._rhs = counted  # count the solver's calls of the loop's right-hand side
    x0 = np.concatenate([start, est.initial_state])
    resp = ct.input_output_response(loop, np.linspace(0, T, int(T * 100) + 1), 0, x0,
                                    solve_ivp_method="LSODA",
                                    solve_ivp_kwargs=dict(rtol=1e-6, atol=1e-8, max_step=0.01))
    y = {k: np.asarray(v, float) for k, v in zip(resp.output_labels, resp.outputs)}
    v, w = wmr.wheel_to_body(y["omega_r"], y["omega_l"], true.array)
    tau = np.vstack([y["tau_r"], y["tau_l"]])
    taud = np.vstack([y["taud_r"], y["taud_l"]])
    # what the nominal model misses in ξ̇·,2 along the run, at the true state
    F = np.array([wmr.nf_rhs(wmr.normal_form(s, true.array), tq, td, true.array)[[2, 4]]
                  - wmr.nf_rhs(wmr.normal_form(s, true.array), tq, np.zeros(2), P0)[[2, 4]]
                  for s, tq, td in zip(resp.states[:5].T, tau.T, taud.T)]).T
    late, after = resp.time >= 5.0, resp.time >= 0.5
    pos = np.hypot(y["x"] - y["x_ref"], y["y"] - y["y_ref"])
    ev, ew = np.abs(v - y["v_hat"]), np.abs(w - y["omega_hat"])
    return dict(pos0=pos[0], pos=pos[late].max() if late.any() else np.nan, final=pos[-1],
                ev=ev[late].max() if late.any() else np.nan,
                ew=ew[late].max() if late.any() else np.nan,
                ev_peak=ev.max(), ew_peak=ew.max(), tau_peak=np.abs(tau).max(),
                F_after=np.abs(F[:, after]).max(axis=1), F_peak=np.abs(F).max(axis=1),
                calls=calls[0])


def test_closed_loop_circle_with_parameter_error_and_disturbance():
    """The STA at its defaults in the loop of :func:`run_loop` on the circle, true
    parameters 1.2 × nominal, 10 s.

    Measured after 5 s: position error 3.35 mm, |v − v̂| 0.0592 m/s = the
    open-loop equilibrium for F2 = −β̄0 τd = −50 sin 3t, |ω − ω̂| 1.4e-6
    rad/s. Peaks: |v − v̂| 6.3 m/s, |ω − ω̂| 0.62 rad/s, |τ| 19.4 N·m, so the
    40 N·m bound is never reached. The same loop with the HGO (ε = 0.01,
    ad-hoc run): 1.05 cm, 0.273 m/s, peaks 28 m/s, 17 rad/s, 40 N·m. The
    model misses at most |F1| 0.64 rad/s², |F2| 50.1 m/s² after 0.5 s, inside
    k12 = 5.5, k22 = 88. The solver does not stall: 4.5e3 right-hand-side
    calls for the 10 s (the HGO loop, ad hoc: 3.4e3).
    """
    T = 10.0
    s = run_loop(sta.sta_estimator(), T=T)
    assert s["pos0"] > 0.5 and s["pos"] < 4e-3
    k21, k22 = sta.STA_TRACKING["k21"], sta.STA_TRACKING["k22"]
    assert s["ev"] == pytest.approx(steady_error(F2_NOMINAL, k21, k22, 1e-4)[1], rel=0.01)
    assert s["ew"] < 1e-5
    assert s["ev_peak"] < 10 and s["ew_peak"] < 1
    assert s["tau_peak"] < 25
    assert s["F_after"][0] < sta.STA_TRACKING["k12"] and s["F_after"][1] < k22
    assert s["calls"] < 1000 * T


def test_posture_needs_the_larger_channel_2_bound():
    """Posture from (5 m, 5 m, 90°), true parameters 0.8 × nominal (the corner where
    P4 = 1/(r m) is 56 % above nominal).

    The manoeuvre uses the torque bound, and the parameter error on it is what
    the model misses: with tracking-sized channel-2 gains (f2+ = 80, k22 = 88)
    |F2| reaches 119 m/s² > k22 after 0.5 s (measured over 2 s). With the
    posture defaults (f2+ = 300, k22 = 330) |F2| stays below k22 over the
    whole run (peak 146 m/s²) and at 10 s the robot is 7.8 mm from the
    origin (11.8 mm with the tracking-sized gains, ad-hoc run; the HGO
    26 mm), |v − v̂| ≤ 0.028 m/s after 5 s; peaks |v − v̂| 36 m/s, |τ| 28.6 N·m.
    """
    small = run_loop(sta.sta_estimator(**dict(sta.STA_POSTURE, k21=sta.STA_TRACKING["k21"],
                                              k22=sta.STA_TRACKING["k22"]),
                                       xhat0=XHAT0_POSTURE), "posture", 0.8, T=2.0)
    assert small["F_after"][1] > 1.25 * sta.STA_TRACKING["k22"]
    p = run_loop(sta.sta_estimator(**sta.STA_POSTURE, xhat0=XHAT0_POSTURE), "posture", 0.8)
    assert p["F_peak"][1] < sta.STA_POSTURE["k22"] and p["F_after"][0] < sta.STA_POSTURE["k12"]
    assert p["pos0"] > 7 and p["final"] < 1e-2
    k21, k22 = sta.STA_POSTURE["k21"], sta.STA_POSTURE["k22"]
    assert p["ev"] == pytest.approx(steady_error(F2_NOMINAL, k21, k22, 1e-4)[1], rel=0.02)
    assert p["tau_peak"] < 40.0


# ---------------------------------------------------------------- validation

@pytest.mark.parametrize("name", sta.STA_GAIN_NAMES)
@pytest.mark.parametrize("value, match", [(0.0, "must be > 0"), (-1.0, "must be > 0"),
                                          (float("nan"), "must be a finite"),
                                          (float("inf"), "must be a finite"),
                                          ("big", "must be a finite")])
def test_bad_gains_raise_naming_the_gain(name, value, match):
    with pytest.raises(ValueError, match=f"STA gain {name} {match}"):
        sta.sta_estimator(**dict(sta.STA_TRACKING, **{name: value}))
    with pytest.raises(ValueError, match=f"STA gain {name} {match}"):
        sta.validate_sta_gains(**dict(sta.STA_TRACKING, **{name: value}))


def test_bad_gain_passed_as_simulation_param_raises():
    blk = sta.sta_estimator()
    with pytest.raises(ValueError, match="delta must be > 0"):
        blk.dynamics(0, np.zeros(5), np.zeros(5), params={"sta_delta": -1e-4})
    with pytest.raises(ValueError, match="k22 must be a finite"):
        blk.dynamics(0, np.zeros(5), np.zeros(5), params={"sta_k22": float("nan")})


@pytest.mark.parametrize("guess", [(float("nan"), 0, 0), (0, 0), (0, 0, 0, 1)])
def test_bad_initial_estimate_raises(guess):
    with pytest.raises(ValueError, match="initial estimate"):
        sta.sta_estimator(xhat0=guess)
