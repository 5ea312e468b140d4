"""Estimator blocks: state pass-through, the full-order HGO (Eq. 72), the EKF, the sensor."""

import math

import control as ct
import numpy as np
import pytest
from conftest import random_states

from nhcontrol.blocks import estimators as est
from nhcontrol.blocks.plant import wmr_plant
from nhcontrol.blocks.sensors import NoiseSequence, sensor
from nhcontrol.sampled import sampled
from nhcontrol.systems import wmr
from nhcontrol.systems.wmr import WMRParameters

P0 = WMRParameters().array
X0_TRACKING = [0.3, 0.7, math.radians(45), 0.0, 0.0]
TORQUE_INPUTS = ["tau_r", "tau_l", "taud_r", "taud_l"]
TRUTH = ["x", "y", "theta", "omega_r", "omega_l"]


def open_loop(estimator, sensor_block=None):
    """Plant → sensor → estimator, driven by external torques; outputs estimates then truth."""
    blocks = [wmr_plant(), sensor_block or sensor(), estimator]
    return ct.interconnect(blocks, inplist=TORQUE_INPUTS,
                           outlist=list(est.ESTIMATE_SIGNALS) + TRUTH)


def gentle_torques(t, dist=0.0):
    """Small smooth torques (v stays below 1 m/s) and the paper's disturbance shape."""
    return np.vstack([0.05 * np.sin(t) + 0.03, 0.05 * np.cos(1.3 * t),
                      dist * np.sin(3 * t), dist * np.sin(3 * t)])


def estimation_errors(y, p=P0):
    """[x, y, θ, v, ω] − estimates, from an ``open_loop`` response's outputs."""
    v, w = wmr.wheel_to_body(y[8], y[9], p)
    return np.vstack([y[5] - y[0], y[6] - y[1], y[7] - y[2], v - y[3], w - y[4]])


# ---------------------------------------------------------------- HGO kernel

def test_hgo_is_exact_on_the_true_trajectory(rng):
    """Exact estimate, exact model, no disturbance: the injection terms vanish
    and the observer moves exactly like the normal form (Eq. 60)."""
    gains = est.validate_hgo_gains(**est.HGO_TRACKING)
    for x in random_states(rng, 100):
        tau = rng.uniform(-5, 5, 2)
        z = wmr.normal_form(x, P0)
        np.testing.assert_allclose(est.hgo_rhs(z, x[:3], tau, gains, P0),
                                   wmr.nf_rhs(z, tau, np.zeros(2), P0), rtol=1e-12, atol=1e-12)
        v, w = wmr.wheel_to_body(x[3], x[4], P0)
        np.testing.assert_allclose(est.estimate_output(z, P0), [*x[:3], v, w],
                                   rtol=1e-12, atol=1e-12)


def test_hgo_injection_terms(rng):
    """Each output error drives only its own channel, with gains Lη, hi1/εi, hi2/εi²."""
    gains = est.validate_hgo_gains(2, 3, 6, 11, 0.01, 0.02, 5)
    x = random_states(rng, 1)[0]
    z = wmr.normal_form(x, P0)
    base = est.hgo_rhs(z, x[:3], np.zeros(2), gains, P0)
    for k, expect in [(0, [-5, 0, 0, 0, 0]), (1, [0, -2 / 0.01, -3 / 1e-4, 0, 0]),
                      (3, [0, 0, 0, -6 / 0.02, -11 / 4e-4])]:
        dz = np.zeros(5)
        dz[k] = 1e-7
        d = est.hgo_rhs(z + dz, x[:3], np.zeros(2), gains, P0) - base
        model = wmr.nf_rhs(z + dz, np.zeros(2), np.zeros(2), P0) - wmr.nf_rhs(
            z, np.zeros(2), np.zeros(2), P0)
        np.testing.assert_allclose((d - model) / 1e-7, expect, rtol=1e-6, atol=1e-3)


def test_hgo_block_equals_kernel(rng):
    hgo = est.hgo_estimator(**est.HGO_POSTURE)
    gains = est.validate_hgo_gains(**est.HGO_POSTURE)
    assert hgo.input_labels == ["x_meas", "y_meas", "theta_meas", "tau_r", "tau_l"]
    assert hgo.state_labels == ["eta_hat", "xi11_hat", "xi12_hat", "xi21_hat", "xi22_hat"]
    assert hgo.output_labels == ["x_hat", "y_hat", "theta_hat", "v_hat", "omega_hat"]
    assert set(hgo.params) == {f"hgo_{k}" for k in est.HGO_GAIN_NAMES} | {
        f"hgo_{k}" for k in wmr.PARAMETER_NAMES}
    for x in random_states(rng, 20):
        zh = wmr.normal_form(x, P0) + rng.normal(0, 0.3, 5)
        u = np.concatenate([x[:3] + rng.normal(0, 0.1, 3), rng.uniform(-5, 5, 2)])
        np.testing.assert_array_equal(hgo.dynamics(0, zh, u),
                                      est.hgo_rhs(zh, u[:3], u[3:], gains, P0))
        np.testing.assert_array_equal(hgo.output(0, zh, u), est.estimate_output(zh, P0))
    # params override gains and the nominal model, as in a simulation
    g2, p2 = gains.copy(), WMRParameters(m=5.0).array
    g2[4] = 0.05
    np.testing.assert_array_equal(
        hgo.dynamics(0, zh, u, params={"hgo_eps1": 0.05, "hgo_m": 5.0}),
        est.hgo_rhs(zh, u[:3], u[3:], g2, p2))


def test_hgo_initial_state_from_the_papers_guesses():
    z = est.hgo_initial_state(est.XHAT0_TRACKING)
    np.testing.assert_allclose(z, [0, math.radians(57), 0, 0, 0], atol=1e-15)
    hgo = est.hgo_estimator(**est.HGO_POSTURE, xhat0=est.XHAT0_POSTURE)
    np.testing.assert_allclose(hgo.initial_state, [0, math.radians(45), 0, 0, 0], atol=1e-15)
    # a full guess with velocities maps through T and back
    z = est.hgo_initial_state((1.0, -2.0, 0.4, 0.5, 0.2))
    np.testing.assert_allclose(est.estimate_output(z, P0), [1.0, -2.0, 0.4, 0.5, 0.2])


# ---------------------------------------------------------------- HGO poles

@pytest.mark.parametrize("gains", [
    est.HGO_TRACKING, est.HGO_POSTURE,
    dict(h11=2.0, h12=3.0, h21=6.0, h22=11.0, eps1=0.01, eps2=0.03, L_eta=7.0)])
def test_hgo_linearized_error_poles(gains):
    """control.linearize of plant + HGO at rest (τ = 0, exact estimate).

    At rest every coupling through ᾱ, Γ̄0 (∝ ω) and β̄0 τ vanishes, and the
    only one left, ∂(ξ12 ξ21)/∂ξ12 = ξ21 ≠ 0 in the η̂ row, is triangular: the
    error poles are exactly −Lη and the roots of s² + hi1 s + hi2 over εi.
    """
    hgo = est.hgo_estimator(**gains)
    loop = open_loop(hgo)
    x_rest = np.array([0.4, -0.3, 0.7, 0.0, 0.0])  # ξ21 = 0.4 cos 0.7 − 0.3 sin 0.7 ≠ 0
    lin = ct.linearize(loop, np.concatenate([x_rest, wmr.normal_form(x_rest, P0)]), 0)
    A = lin.A
    np.testing.assert_allclose(A[:5, 5:], 0, atol=1e-9)  # the plant ignores the observer
    assert abs(A[5, 7]) > 0.1  # the triangular η̂ ← ξ̂12 coupling is really there
    expected = [-gains["L_eta"]]
    for i in (1, 2):
        eps = gains[f"eps{i}"]
        expected += list(np.roots([1, gains[f"h{i}1"], gains[f"h{i}2"]]) / eps)
    got = np.linalg.eigvals(A[5:, 5:])
    key = lambda s: (round(s.real, 3), s.imag)  # noqa: E731
    np.testing.assert_allclose(sorted(got, key=key), sorted(expected, key=key), rtol=1e-6)


def test_tracking_observer_poles_are_the_stiff_ones_of_the_design_notes():
    roots = np.concatenate([np.roots([1, 2, 3]), np.roots([1, 6, 11])]) / 0.01
    np.testing.assert_allclose(sorted(roots, key=lambda s: (s.real, s.imag)),
                               [-300 - 141.42j, -300 + 141.42j, -100 - 141.42j, -100 + 141.42j],
                               atol=0.01)


# ---------------------------------------------------------------- HGO runs

def test_hgo_converges_on_an_open_loop_run():
    """Exact parameters, no disturbance, the paper's tracking guess (0.76 m, 12° off).

    Measured (LSODA, rtol 1e-8): ξ̂ errors vanish within 0.1 s (poles ≥ 100
    rad/s); the pose error then decays with the internal observer's −Lη:
    |η − η̂| falls at rate 5.00/s, all errors < 2e-6 at t = 3 s.
    """
    hgo = est.hgo_estimator(**est.HGO_TRACKING, xhat0=est.XHAT0_TRACKING)
    t = np.linspace(0, 3, 601)
    resp = ct.input_output_response(
        open_loop(hgo), t, gentle_torques(t), [X0_TRACKING, hgo.initial_state],
        solve_ivp_method="LSODA", solve_ivp_kwargs=dict(rtol=1e-8, atol=1e-10))
    err = estimation_errors(resp.outputs)
    assert np.abs(err[:, 0]).max() > 0.5  # started far off
    assert np.abs(err[:, t >= 3.0 - 1e-9]).max() < 2e-6
    # heading channel (fast): θ̃ already tiny at 0.1 s
    assert np.abs(err[2, t >= 0.1]).max() < 1e-4
    # the slow mode is η̃ ∝ exp(−Lη t)
    states = resp.states
    eta = np.array([wmr.normal_form(s, P0)[0] for s in states[:5].T])
    eta_err = np.abs(eta - states[5])
    i1, i2 = np.searchsorted(t, [1.0, 2.5])
    rate = -np.log(eta_err[i2] / eta_err[i1]) / (t[i2] - t[i1])
    assert rate == pytest.approx(5.0, rel=0.02)


@pytest.mark.parametrize("eps", [0.01, 0.005])
def test_hgo_velocity_error_under_the_disturbance_scales_with_eps(eps):
    """With τd the model is wrong by Δ = −β̄2 τd = −50 sin 3t m/s² in ξ̇22.

    Quasi-statically (3 rad/s ≪ the observer poles) the channel-2 error is
    ξ22 − ξ̂22 = ε h21/h22 Δ: 0.27 m/s at the paper's ε = 0.01, half that at
    0.005 — it does not go to zero while the disturbance acts. Measured
    within 3 % of the formula after the transient.
    """
    gains = dict(est.HGO_TRACKING, eps1=eps, eps2=eps)
    hgo = est.hgo_estimator(**gains)
    x0 = [0.0, 0.0, 0.0, 0.0, 0.0]
    t = np.linspace(0, 2, 2001)
    resp = ct.input_output_response(
        open_loop(hgo), t, np.vstack([0 * t, 0 * t, 5 * np.sin(3 * t), 5 * np.sin(3 * t)]),
        [x0, wmr.normal_form(np.array(x0), P0)],
        solve_ivp_method="LSODA", solve_ivp_kwargs=dict(rtol=1e-9, atol=1e-10))
    xi22 = np.array([wmr.normal_form(s, P0)[4] for s in resp.states[:5].T])
    err = xi22 - resp.states[9]
    delta = -50 * np.sin(3 * t)
    big = (np.abs(delta) > 25) & (t > 0.5)
    ratio = err[big] / delta[big]
    assert np.allclose(ratio, eps * 6 / 11, rtol=0.03)
    assert np.abs(err[t > 0.5]).max() == pytest.approx(50 * eps * 6 / 11, rel=0.03)


# ---------------------------------------------------------------- validation

@pytest.mark.parametrize("bad, match", [
    (dict(h11=-2.0), "h11.*not Hurwitz"),
    (dict(h12=0.0), "h12.*not Hurwitz"),
    (dict(h21=0.0, h22=-1.0), "h21.*not Hurwitz"),
    (dict(eps1=0.0), "eps1 must be > 0"),
    (dict(eps2=-0.01), "eps2 must be > 0"),
    (dict(L_eta=0.0), "L_eta must be > 0"),
    (dict(h11=float("nan")), "h11 must be a finite"),
    (dict(eps1=float("inf")), "eps1 must be a finite"),
    (dict(L_eta="five"), "L_eta must be a finite"),
])
def test_bad_hgo_gains_raise(bad, match):
    with pytest.raises(ValueError, match=match):
        est.hgo_estimator(**dict(est.HGO_TRACKING, **bad))


@pytest.mark.parametrize("guess", [(float("nan"), 0, 0), (0, 0, float("inf")), (0, 0),
                                   (0, 0, 0, 1)])
def test_bad_initial_estimate_raises(guess):
    with pytest.raises(ValueError, match="initial estimate"):
        est.hgo_estimator(xhat0=guess)
    with pytest.raises(ValueError, match="initial estimate"):
        est.ekf_estimator(xhat0=guess)


def test_bad_gain_passed_as_simulation_param_raises():
    hgo = est.hgo_estimator()
    with pytest.raises(ValueError, match="eps2 must be > 0"):
        hgo.dynamics(0, np.zeros(5), np.zeros(5), params={"hgo_eps2": -1.0})


# ---------------------------------------------------------------- state estimator

def test_state_estimator_passes_the_state_through(rng):
    blk = est.state_estimator()
    assert blk.nstates == 0 and not blk.params
    assert blk.input_labels == ["x", "y", "theta", "v", "omega"]
    assert blk.output_labels == list(est.ESTIMATE_SIGNALS)
    u = rng.normal(size=5)
    np.testing.assert_array_equal(blk.output(0, [], u), u)


def test_the_plant_outputs_its_true_body_speeds(rng):
    """v, ω from the wheel speeds at the plant's own (true) parameters, not the nominal."""
    true = WMRParameters().scaled(1.2)
    plant = wmr_plant(true)
    assert plant.output_labels == [*TRUTH, "v", "omega"]
    x = random_states(rng, 1)[0]
    r, L = true.r, true.L
    want = [*x, r * (x[3] + x[4]) / 2, r * (x[3] - x[4]) / (2 * L)]
    np.testing.assert_allclose(plant.output(0, x, np.zeros(4)), want, rtol=1e-15)


# ---------------------------------------------------------------- sensor

def test_sensor_passthrough_and_reproducible_noise():
    clean = sensor()
    assert clean.input_labels == ["x", "y", "theta"]
    assert clean.output_labels == ["x_meas", "y_meas", "theta_meas"]
    u = np.array([1.0, 2.0, 3.0])
    assert np.array_equal(clean.output(0.123, [], u), u)

    noisy, again = sensor(0.01, seed=7), sensor(0.01, seed=7)
    times = np.random.default_rng(0).uniform(0, 100, 300)  # any order, past the first chunk
    a = np.array([noisy.output(t, [], u) for t in times])
    b = np.array([again.output(t, [], u) for t in times[::-1]])[::-1]
    np.testing.assert_array_equal(a, b)  # a function of time, not of call order
    other = sensor(0.01, seed=8)
    assert not np.array_equal(a, np.array([other.output(t, [], u) for t in times]))
    # piecewise constant on 1 ms cells; sample instants k·Ts fall in cell k
    assert np.array_equal(noisy.output(0.0052, [], u), noisy.output(0.0059, [], u))
    assert not np.array_equal(noisy.output(0.0049, [], u), noisy.output(0.005, [], u))
    seq = NoiseSequence([0.01] * 3, 1e-3, 7)
    assert seq.index(3 * 0.1) == 300 and seq.index(1e-3 * 4999) == 4999
    # white with the requested spread
    n = np.array([seq(k * 1e-3) for k in range(8000)])
    np.testing.assert_allclose(n.std(axis=0), 0.01, rtol=0.05)
    assert abs(np.corrcoef(n[1:, 0], n[:-1, 0])[0, 1]) < 0.05
    with pytest.raises(ValueError, match="noise_std"):
        sensor(-1.0)


# ---------------------------------------------------------------- EKF

def test_ekf_kernels():
    x = np.array([0.3, -0.2, 0.8, 12.0, 7.0])
    tau = np.array([0.4, -0.1])
    dt = 1e-3
    # the RK4 step matches a tight solve_ivp of the same rhs
    from scipy.integrate import solve_ivp
    ref = solve_ivp(lambda t, s: wmr.plant_rhs(s, tau, np.zeros(2), P0), (0, dt), x,
                    rtol=1e-12, atol=1e-14).y[:, -1]
    np.testing.assert_allclose(est.plant_step(x, tau, P0, dt), ref, rtol=1e-11, atol=1e-13)
    # F agrees with a coarser independent difference and has the kinematic block
    F = est.plant_step_jacobian(x, tau, P0, dt)
    h = 1e-5
    Fc = np.column_stack([(est.plant_step(x + h * e, tau, P0, dt)
                           - est.plant_step(x - h * e, tau, P0, dt)) / (2 * h)
                          for e in np.eye(5)])
    np.testing.assert_allclose(F, Fc, rtol=1e-6, atol=1e-9)
    r = P0[0]
    np.testing.assert_allclose(F[0, 3:], 0.5 * r * math.cos(0.8) * dt, rtol=1e-2)
    # Q is PSD; the common-mode (v̇) noise hits both wheels equally
    Q = est.ekf_process_noise(F, np.array([50.0, 0.0]), P0, dt)
    assert np.linalg.eigvalsh(Q).min() > -1e-12 * np.abs(Q).max()
    np.testing.assert_allclose(Q[3:, 3:], (50 * dt / r) ** 2 * np.ones((2, 2)), rtol=1e-12)
    # heading wrap
    assert est.wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    assert est.wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert est.wrap_angle(-0.1 - 4 * math.pi) == pytest.approx(-0.1)


def test_ekf_block_signals():
    ekf = est.ekf_estimator(2e-3)
    assert ekf.dt == 2e-3 and ekf.nstates == 30
    assert ekf.input_labels == ["x_meas", "y_meas", "theta_meas", "tau_r", "tau_l"]
    assert ekf.output_labels == list(est.ESTIMATE_SIGNALS)
    assert ekf.state_labels[:5] == ["xhat_x", "xhat_y", "xhat_theta", "xhat_omega_r",
                                    "xhat_omega_l"]
    assert set(ekf.params) == {f"ekf_{k}" for k in wmr.PARAMETER_NAMES}
    s0 = ekf.initial_state
    np.testing.assert_allclose(s0[:5], [0, 0, math.radians(57), 0, 0])
    np.testing.assert_allclose(s0[5:].reshape(5, 5), np.diag([1, 1, 0.25, 400, 400]))
    with pytest.raises(ValueError, match="meas_std"):
        est.ekf_estimator(meas_std=0.0)
    with pytest.raises(ValueError, match="Ts"):
        est.ekf_estimator(0.0)
    with pytest.raises(ValueError, match="P0"):
        est.ekf_estimator(P0=np.zeros((5, 5)))


def test_ekf_wraps_the_heading_innovation():
    """A sensor reporting θ in (−π, π] jumps by 2π; θ̂ must not follow the jump."""
    ekf = est.ekf_estimator()
    s = np.concatenate([[0, 0, math.pi - 0.01, 0, 0], np.diag([1e-4] * 5).ravel()])
    nxt = ekf.dynamics(0, s, [0, 0, -math.pi + 0.01, 0, 0])  # truth: θ = π + 0.01
    assert nxt[2] == pytest.approx(math.pi + 0.01, abs=2e-3)


def ekf_run(dist, sigma, T=4.0, seed=3):
    """Open-loop sampled plant, recorded noisy pose, EKF alone on the record."""
    Ts = 1e-3
    t = np.arange(0, T, Ts)
    u = gentle_torques(t, dist)
    truth = ct.input_output_response(sampled(wmr_plant(), Ts), t, u, X0_TRACKING).states
    noise = NoiseSequence([sigma] * 3, Ts, seed)
    z = truth[:3] + np.array([noise(tk) for tk in t]).T
    ekf = est.ekf_estimator(Ts, meas_std=sigma, xhat0=est.XHAT0_TRACKING)
    y = ct.input_output_response(ekf, t, np.vstack([z, u[:2]]), ekf.initial_state).outputs
    err = estimation_errors(np.vstack([y, truth]))
    return t, err, truth


def test_ekf_converges_and_tracks_velocities_without_disturbance():
    """Noise σ = 1 mm / 1 mrad, exact model, paper's tracking guess.

    Measured (seed 3) after 0.5 s: |pose error| ≤ 1.6 mm, 0.9 mrad;
    |v − v̂| ≤ 0.22 m/s (rms 0.06), |ω − ω̂| ≤ 0.04 rad/s (rms 0.01) with
    |v| up to 0.84 m/s. The speed noise is the price of the process noise
    sized for the paper's 50 m/s² disturbance (ωn ≈ 224 rad/s).
    """
    t, err, _ = ekf_run(0.0, 1e-3)
    late = err[:, t >= 0.5]
    assert np.abs(late[:2]).max() < 3e-3
    assert np.abs(late[2]).max() < 2e-3
    assert np.abs(late[3]).max() < 0.35 and np.sqrt(np.mean(late[3] ** 2)) < 0.09
    assert np.abs(late[4]).max() < 0.07 and np.sqrt(np.mean(late[4] ** 2)) < 0.015


def test_ekf_velocity_lag_under_the_disturbance():
    """τd = 5 sin 3t on both wheels (open loop: v swings 0 … −33 m/s).

    The unmodelled 50 m/s² makes v̂ lag by ≈ √2·50/ωn = 0.32 m/s at the
    peaks (ωn = √(σa/σ) ≈ 224 rad/s); measured max 0.52, rms 0.26 m/s,
    ω unaffected (the disturbance is common-mode).
    """
    t, err, truth = ekf_run(5.0, 1e-3)
    late = err[:, t >= 0.5]
    v = wmr.wheel_to_body(truth[3], truth[4], P0)[0]
    assert np.abs(v).max() > 30  # v̇ = −50 sin 3t: v swings 0 … −33 m/s
    rms_v = np.sqrt(np.mean(late[3] ** 2))
    predicted_rms = math.sqrt(2) * 50 / math.sqrt(50 / 1e-3) / math.sqrt(2)
    assert 0.8 * predicted_rms < rms_v < 1.4 * predicted_rms
    assert np.abs(late[3]).max() < 0.7
    assert np.abs(late[4]).max() < 0.07
    assert np.abs(late[:2]).max() < 5e-3


def test_ekf_in_a_sampled_diagram_matches_the_standalone_filter():
    """Plant, noisy sensor and EKF interconnected at Ts: the same numbers as
    running the filter on the recorded measurements (the noise and the filter
    are pure functions of time and state)."""
    Ts, sigma = 1e-3, 1e-3
    t = np.arange(0, 0.5, Ts)
    u = gentle_torques(t)
    ekf = est.ekf_estimator(Ts, meas_std=sigma)
    loop = ct.interconnect(
        [sampled(wmr_plant(), Ts), sampled(sensor(sigma, seed=3, Ts=Ts), Ts), ekf],
        inplist=TORQUE_INPUTS, outlist=list(est.ESTIMATE_SIGNALS) + TRUTH
        + ["x_meas", "y_meas", "theta_meas"])
    resp = ct.input_output_response(loop, t, u, [X0_TRACKING, ekf.initial_state])
    alone = ct.input_output_response(ekf, t, np.vstack([resp.outputs[10:13], u[:2]]),
                                     ekf.initial_state)
    np.testing.assert_allclose(resp.outputs[:5], alone.outputs, rtol=1e-12, atol=1e-12)
    assert np.abs(estimation_errors(resp.outputs[:10])[:3, t > 0.05]).max() < 5e-3
