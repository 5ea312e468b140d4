"""Output feedback with the HGO: claims of issue 4 on trajectories."""


import numpy as np
import pytest

from nhcontrol.analysis import velocity_error_bound
from nhcontrol.metrics import metrics, position_error
from nhcontrol.plotting import signal
from nhcontrol.simulate import simulate


def after(resp, t0):
    return resp.time >= t0


def test_circle_output_feedback_tracks_and_velocity_error_matches_prediction():
    resp = simulate("circle", estimator="hgo", t_final=30)
    late = after(resp, 5)
    assert position_error(resp)[late].max() < 0.02
    ev = np.abs(signal(resp, "v") - signal(resp, "v_hat"))[late].max()
    # the unknown input the HGO integrates is ≈ −β̄0 τd (see outputfeedback.py)
    assert ev == pytest.approx(velocity_error_bound("circle"), rel=0.05)
    assert np.abs(signal(resp, "omega") - signal(resp, "omega_hat"))[late].max() < 1e-3


def test_without_disturbance_errors_vanish():
    resp = simulate("circle", estimator="hgo", t_final=15, disturbance=False)
    late = after(resp, 5)
    assert position_error(resp)[late].max() < 5e-3
    assert np.abs(signal(resp, "v") - signal(resp, "v_hat"))[late].max() < 1e-3


def test_velocity_error_scales_with_eps():
    errors = [metrics(simulate("circle", estimator="hgo", eps=e, t_final=8), 5)["max_v_error"]
              for e in (0.01, 0.005)]
    assert errors[0] / errors[1] == pytest.approx(2.0, rel=0.05)


def final_pose(resp):
    return np.array([signal(resp, n)[-1] for n in ("x", "y", "theta")])


def test_posture_output_feedback_meets_the_target():
    """Issue 4: posture from (5 m, 5 m, 90°), the paper's initial estimate
    (7 m off), +20 %, τd, output feedback: |x|, |y| < 1 cm, |θ| < 0.01 rad at 10 s.

    Measured at t = 10 s: the extended HGO at the paper's ε = 0.01, x = 4.4 mm
    (state feedback: 4.2 mm); the paper's HGO at ε = 0.0025, x = 9.6 mm."""
    for kw in (dict(estimator="ehgo"), dict(estimator="hgo", eps=0.0025)):
        resp = simulate("posture", t_final=10, **kw)
        x, y, th = np.abs(final_pose(resp))
        assert x < 0.01 and y < 0.01 and th < 0.01, kw
        assert np.abs(signal(resp, "tau_r")).max() <= 40.0 + 1e-9


def test_posture_hgo_at_papers_eps_measured_bound():
    """The paper's HGO at ε = 0.01 misses the 1 cm target in x.

    Measured: θ within 1e-4 rad and y within 1 mm by t = 10 s, but x keeps a
    2.6 cm oscillation at the disturbance frequency (the HGO's velocity bias
    ε h2,1/h2,2 · 2 P4,0 |τd| = 0.17 m/s acting along the heading)."""
    resp = simulate("posture", estimator="hgo", t_final=10)
    k = after(resp, 6)
    assert np.abs(signal(resp, "theta")[k]).max() < 1e-3
    assert np.abs(signal(resp, "y")[k]).max() < 1e-2
    assert 0.015 < np.abs(signal(resp, "x")[k]).max() < 0.035
    ev = np.abs(signal(resp, "v") - signal(resp, "v_hat"))[k].max()
    assert ev == pytest.approx(velocity_error_bound("posture"), rel=0.05)


@pytest.mark.parametrize("estimator, bound", [("hgo", 0.035), ("ehgo", 0.006)])
def test_posture_output_feedback_long_run_finishes_and_stays_bounded(estimator, bound):
    """60 s: measured max position error after 10 s 2.7 cm (HGO), 4.4 mm (extended HGO)."""
    resp = simulate("posture", estimator=estimator, t_final=60)
    k = after(resp, 10)
    assert position_error(resp)[k].max() < bound
    assert np.abs(signal(resp, "theta")[k]).max() < 1e-3


@pytest.mark.slow  # long; runs with -m slow
def test_ekf_swapped_in_tracks_with_noise():
    """The EKF block in the sampled-data loop (1 ms), 1 mm / 1 mrad pose noise.

    Measured: max position error after 5 s 1.4 cm, |v − v̂| ≤ 0.47 m/s."""
    resp = simulate("circle", estimator="ekf", noise=1e-3, t_final=10)
    assert resp.params["sample_time"] == 1e-3
    late = after(resp, 5)
    assert position_error(resp)[late].max() < 0.02
    assert np.abs(signal(resp, "v") - signal(resp, "v_hat"))[late].max() < 0.7


def test_sampled_loop_matches_continuous_loop():
    """The same HGO loop sampled at 1 ms converges to the continuous one.

    Measured gap: 1.7 cm during the peaking transient (the sampled observer
    sees each measurement up to one sample late), 0.9 mm after 2 s, 6e-5 m
    after 3 s."""
    cont = simulate("circle", estimator="hgo", t_final=5, disturbance=False)
    samp = simulate("circle", estimator="hgo", t_final=5, disturbance=False, sample_time=1e-3)
    gap = np.hypot(signal(cont, "x") - signal(samp, "x"), signal(cont, "y") - signal(samp, "y"))
    assert gap.max() < 0.03
    assert gap[after(cont, 3)].max() < 1e-3
