"""Closed-loop claims of issue 3, checked on trajectories (state feedback)."""

import math

import numpy as np
import pytest

from nhcontrol import ConditionWarning, SimulationError, simulate
from nhcontrol.blocks.bsmc import BSMCGains
from nhcontrol.metrics import metrics, position_error
from nhcontrol.plotting import signal


def window(resp, t0, t1=np.inf):
    return (resp.time >= t0) & (resp.time <= t1)


@pytest.mark.parametrize("uncertainty", [0.2, -0.2])
def test_circle_tracking_under_uncertainty_and_disturbance(uncertainty):
    resp = simulate("circle", uncertainty=uncertainty, t_final=30)
    err = position_error(resp)[window(resp, 5)]
    assert err.max() < 5e-3
    # after the reaching phase the sliding variables stay in their boundary
    # layers; s2 keeps a residual of the disturbance, ≈ 2 P4 |τd| μ2/γ2 = 0.05
    late = window(resp, 5)
    assert np.abs(signal(resp, "s1")[late]).max() <= 0.1
    assert np.abs(signal(resp, "s2")[late]).max() <= 0.1
    without = simulate("circle", uncertainty=uncertainty, t_final=30, disturbance=False)
    assert np.abs(signal(without, "s2")[late]).max() < 0.5 * np.abs(signal(resp, "s2")[late]).max()


def test_posture_stabilization():
    resp = simulate("posture", uncertainty=0.2, t_final=10)
    late = window(resp, 6, 10)
    for name, bound in (("x", 0.01), ("y", 0.01), ("theta", 0.01)):
        assert np.abs(signal(resp, name)[late]).max() < bound, name


def test_posture_long_run_neither_stalls_nor_drifts():
    """60 s: the damped inverse (δ = 1e-3) releases the position loop at θ ≈ 0."""
    resp = simulate("posture", uncertainty=0.2, t_final=60)
    late = window(resp, 10)
    assert np.abs(signal(resp, "theta")[late]).max() < 0.01
    assert position_error(resp)[late].max() < 0.01


def test_lemniscate_with_and_without_the_c1_remedy():
    """The paper's law (δ = 0) loses the position loop at the inflection point;
    the damped inverse keeps the robot within 1 cm over a full period."""
    with pytest.warns(ConditionWarning, match="C1"), pytest.raises(SimulationError, match="t ="):
        simulate("lemniscate", gains=BSMCGains(delta=0.0), t_final=20)
    resp = simulate("lemniscate", uncertainty=0.2, t_final=160)
    err = position_error(resp)[window(resp, 10, 160)]
    assert err.max() < 0.01
    assert np.sqrt(np.mean(err ** 2)) < 0.005


def test_metrics_of_a_run():
    resp = simulate("circle", t_final=10)
    m = metrics(resp, transient=5)
    assert m["max_position_error"] >= m["final_position_error"]
    assert m["max_position_error"] >= m["rms_position_error"] > 0
    assert 0 < m["convergence_time"] < 5
    assert m["effort_sq"] > 0 and m["chattering"] > 0
    with pytest.raises(ValueError, match="transient"):
        metrics(resp, transient=20)


@pytest.mark.parametrize("kwargs, match", [
    (dict(reference="square"), "unknown reference"),
    (dict(controller="pid"), "unknown controller"),
    (dict(estimator="kalman"), "unknown estimator"),
    (dict(uncertainty=-1.5), "uncertainty"),
    (dict(noise=-1.0), "noise"),
    (dict(noise=0.01), "needs an estimator"),
    (dict(x0=(0, float("nan"), 0)), "x0"),
    (dict(t_final=-1), "t_final"),
    (dict(reference="posture", x0=(1, 1, 0)), "C3"),
    (dict(reference="posture", gains=BSMCGains.posture(gamma1=0.2, a1=0)), "C2")])
def test_bad_settings_raise_clear_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        simulate(**{"t_final": 1.0, **kwargs})


def test_divergence_is_reported_with_time_and_state():
    """Output feedback for the posture without a torque bound: the HGO peaks
    and the robot is thrown out of the box; the error says when and where."""
    with pytest.raises(SimulationError, match=r"diverged at t = [0-9.]+ s.*plant_x="):
        simulate("posture", estimator="hgo", t_final=2, tau_max=math.inf)
