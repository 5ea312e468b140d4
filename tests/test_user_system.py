"""A member of the class defined only here, registered at run time, runs everything.

The body drive below has no ``r``, ``L`` or ``omega_r``: its pseudo-velocities are
the body speeds ``u_fwd, u_rot``, its wheels have different radii ``rho_r, rho_l``
at half-track ``b``, and its centre of mass sits ``c_o`` ahead of the axle. Every
estimator that needs only the normal form, and both controllers, run on it through
the one model primitive (:mod:`nhcontrol.systems.model`); those that need more are
refused with one line naming what is missing.
"""

import numpy as np
import pytest
import sympy as sp

import nhcontrol
from nhcontrol.analysis import AnalysisConfig, analyze
from nhcontrol.blocks.derived import derived_system
from nhcontrol.systems.nonholonomic import NonholonomicSystem

NAME = "body_drive_test"
NOMINAL = np.array([4.0, 0.3, 0.06, 0.0612, 0.16, 0.04])  # 2 % radius mismatch


def body_drive() -> NonholonomicSystem:
    x, y, th = sp.symbols("x y theta", real=True)
    xd, yd, thd = sp.symbols("x_dot y_dot theta_dot", real=True)
    mass, inertia, rho_r, rho_l, b, c_o = params = sp.symbols(
        "M_b J_b rho_r rho_l b c_o", positive=True)
    c, s = sp.cos(th), sp.sin(th)
    return NonholonomicSystem(
        q=(x, y, th), qdot=(xd, yd, thd),
        J=[[s, -c, 0]], S=[[c, 0], [s, 0], [0, 1]], Q=sp.eye(2),
        M=[[mass, 0, mass * c_o * s], [0, mass, -mass * c_o * c],
           [mass * c_o * s, -mass * c_o * c, inertia]],
        V=[[0, 0, mass * c_o * thd * c], [0, 0, mass * c_o * thd * s], [0, 0, 0]],
        B=sp.Matrix([[c / rho_r, c / rho_l], [s / rho_r, s / rho_l], [b / rho_r, -b / rho_l]]),
        params=params, varpi=sp.symbols("u_fwd u_rot", real=True),
        outputs=[th, x * c + y * s], internal=[x * s - y * c],
        nominal=NOMINAL, name="body drive")


@pytest.fixture(scope="module", autouse=True)
def registered():
    nhcontrol.register_system(derived_system(NAME, body_drive, ofb_tau_max=20.0), replace=True)
    yield
    nhcontrol.SYSTEMS._entries.pop(NAME, None)  # other test files must not see it


def _error(resp):
    s = dict(zip(resp.output_labels, resp.outputs))
    return np.hypot(s["x"] - s["x_ref"], s["y"] - s["y_ref"])


def test_its_records_carry_its_own_names():
    resp = nhcontrol.simulate("circle", system=NAME, t_final=1.0)
    assert {"v", "omega"} <= set(resp.output_labels)
    assert not {"omega_r", "omega_l"} & set(resp.output_labels)
    spec = nhcontrol.resolve("circle", system=NAME)
    plant = next(b for b in nhcontrol.build(spec).loop.syslist if b.name == "plant")
    # its pseudo-velocities are the body speeds: not repeated as outputs
    assert plant.output_labels == ["x", "y", "theta", "u_fwd", "u_rot", "v", "omega"]
    assert list(spec.nominal.to_params("")) == ["M_b", "J_b", "rho_r", "rho_l", "b", "c_o"]


@pytest.mark.parametrize("estimator", ["state", "hgo", "ehgo", "sta"])
def test_every_normal_form_estimator_tracks_the_circle(estimator):
    resp = nhcontrol.simulate("circle", system=NAME, estimator=estimator, t_final=8.0)
    err = _error(resp)
    assert resp.params["method"] == "fast"
    assert err[resp.time >= 6.0].max() < 0.02, err[-1]


@pytest.mark.parametrize("controller", ["bsmc", "backstepping"])
def test_both_controllers_track_the_circle_under_state_feedback(controller):
    resp = nhcontrol.simulate("circle", system=NAME, controller=controller, t_final=10.0)
    assert _error(resp)[-1] < 0.01  # measured 2.2 and 2.4 mm


def test_the_papers_posture_gains_stall_on_this_drive():
    """Measured, not wished: 16 cm from the goal at 10 s with the BSMC and the paper's
    posture gains (the WMR: 3 mm); the integral backstepping law diverges at 2.6 s.
    Choosing gains for a new robot is what ``nhcontrol tune`` is for (#25)."""
    resp = nhcontrol.simulate("posture", system=NAME, t_final=10.0)
    assert 0.05 < _error(resp)[-1] < 0.3


def test_the_compiled_path_equals_python_control():
    kw = dict(system=NAME, estimator="hgo", t_final=1.0, rtol=1e-10, atol=1e-12)
    fast = nhcontrol.simulate("circle", method="fast", **kw)
    slow = nhcontrol.simulate("circle", method="LSODA", **kw)
    assert np.abs(fast.states[:, -1] - slow.states[:, -1]).max() < 1e-6


def test_the_sampled_compiled_path_and_monte_carlo_run_it():
    resp = nhcontrol.simulate("circle", system=NAME, estimator="hgo", sample_time=1e-3,
                              t_final=2.0)
    assert resp.params["method"] == "sampled-fast" and np.all(np.isfinite(resp.outputs))
    res = nhcontrol.montecarlo(2, system=NAME, estimator="sta", t_final=2.0, workers=1,
                               progress=False)
    assert res.table["diverged"].sum() == 0
    assert {"rho_r", "rho_l", "c_o"} <= set(res.table)


@pytest.mark.parametrize("estimator, need", [("odometry", "wheels"), ("ekf", "wmr_dynamics")])
def test_estimators_that_need_more_are_refused_naming_what_is_missing(estimator, need):
    with pytest.raises(ValueError, match=f"needs {need}, which the '{NAME}' system does not"):
        nhcontrol.simulate("circle", system=NAME, estimator=estimator, sample_time=1e-3)


def test_analyze_linearizes_it():
    report = analyze(AnalysisConfig("tracking", "state", system=NAME), eps_values=()).report
    assert report["closed_loop"]["hurwitz"]
