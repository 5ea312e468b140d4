"""The backstepping of [1] on the posture: why its D = omega_r + phi1 crosses zero.

The position loop divides by D (G = D/(D^2 + delta^2)); on a posture D is the
heading rate on s1 = 0, and the heading integrator (lam1 > 0, chi1(0) = 0)
makes the heading overshoot, so D changes sign. These tests check the
prediction (the nominal heading loop, linear) against its closed form and
against the simulated loop's own D, the warning, and the measured effect of
the integrator and of the torque bound documented in docs/backstepping.md.
"""

import math
import warnings

import numpy as np
import pytest

import nhcontrol
from nhcontrol.blocks.backstepping import (
    BacksteppingGains,
    check_backstepping_posture,
    heading_rate_sign_change,
)

THETA0 = math.radians(90)  # the posture scenario's start (5 m, 5 m, 90 deg)


def _sign_changes(resp, name="D"):
    d = resp.outputs[list(resp.output_labels).index(name)]
    i = np.nonzero(np.diff(np.sign(d)) != 0)[0]
    return resp.time[i]


def _final_distance(resp):
    lab = resp.state_labels
    x, y = resp.states[lab.index("plant_x")], resp.states[lab.index("plant_y")]
    return float(np.hypot(x[-1], y[-1]))


def test_crossing_tends_to_the_double_pole_time():
    # c1 >> k1: the heading loop is chi1'' + k1 chi1' + lam1 chi1 = 0, lam1 = k1^2/4,
    # e11 = theta0 (1 - a t) e^{-a t} with a = k1/2, D = e11' = 0 at t = 2/a = 4/k1
    for k1 in (1.0, 2.5, 4.0):
        g = BacksteppingGains(k1=k1, c1=1e5, lam1=k1 ** 2 / 4)
        t = heading_rate_sign_change(g, THETA0, horizon=20.0)
        assert t == pytest.approx(4.0 / k1, rel=1e-3)


def test_no_integrator_no_crossing():
    # lam1 = 0: D = -k1 e11 and the heading loop's poles are real ((c1 - k1)^2 > 4)
    g = BacksteppingGains.posture(lam1=0.0)
    assert heading_rate_sign_change(g, THETA0) is None
    assert heading_rate_sign_change(g, -THETA0) is None
    # the integrator, chi1(0) = 0: the heading's integral must come back to 0
    for lam1 in (0.5, 1.5625, 50.0):
        assert heading_rate_sign_change(BacksteppingGains.posture(lam1=lam1), THETA0) < 10


def test_prediction_is_the_simulated_loops_D():
    # the nominal closed loop's own D (the block's output) changes sign where the
    # linear heading loop says: Sigma1 on the nominal model is exactly that system
    g = BacksteppingGains.posture()
    t_pred = heading_rate_sign_change(g, THETA0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        resp = nhcontrol.simulate(reference="posture", controller="backstepping",
                                  uncertainty=0.0, disturbance=False, t_final=2.5)
    t_sim = _sign_changes(resp)
    assert t_sim.size >= 1
    assert t_sim[0] == pytest.approx(t_pred, abs=2e-2)


def test_warning_names_the_crossing():
    spec = nhcontrol.resolve("posture", controller="backstepping")
    with pytest.warns(UserWarning, match=r"changes sign at t = 1\.6 s.*1/\(2 delta\) = 500"):
        check_backstepping_posture(spec)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_backstepping_posture(nhcontrol.resolve("posture", controller="backstepping",
                                                     gains={"lam1": 0.0}))
        check_backstepping_posture(nhcontrol.resolve("circle", controller="backstepping"))


def test_simulate_warns_once_per_process(monkeypatch):
    from nhcontrol.blocks import backstepping

    monkeypatch.setitem(backstepping._WARNED, "posture", False)
    spec = nhcontrol.resolve("posture", controller="backstepping", t_final=2.0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for _ in range(3):  # the tuner builds a loop per trial
            nhcontrol.build(spec)
    assert [str(w.message)[:26] for w in caught] == ["backstepping on a posture:"]


def test_the_integrator_is_the_cause_and_the_bound_does_not_cure_it():
    # the measured figures of docs/backstepping.md: at +20 % with tau_d the fixed rule
    # leaves the 1000 m box at 1.61 s, the crossing; with lam1 = 0, all else equal, the
    # robot converges; with the 40 N m bound it does not diverge but does not converge
    # either (the heading spins)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        with pytest.raises(nhcontrol.SimulationError) as err:
            nhcontrol.simulate(reference="posture", controller="backstepping")
        assert err.value.t == pytest.approx(heading_rate_sign_change(
            BacksteppingGains.posture(), THETA0), abs=0.05)
        plain = nhcontrol.simulate(reference="posture", controller="backstepping",
                                   gains={"lam1": 0.0})
        bounded = nhcontrol.simulate(reference="posture", controller="backstepping",
                                     tau_max=40.0)
    assert _final_distance(plain) < 0.01
    assert _final_distance(bounded) > 1.0
