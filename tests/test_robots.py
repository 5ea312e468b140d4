"""The TurtleBot3 Burger preset: its sourced numbers, its gains rule, its runs with the motors."""

import importlib.util
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import nhcontrol
from nhcontrol.blocks.bsmc import POSTURE_GAINS, TRACKING_GAINS
from nhcontrol.exceptions import RegistryError
from nhcontrol.robots import SPEED_MARGIN, robot, time_scaled_gains
from nhcontrol.spec import resolve

BURGER = "turtlebot3_burger"

_PATH = Path(__file__).resolve().parent.parent / "benchmarks" / "robot_runs.py"
_spec = importlib.util.spec_from_file_location("robot_runs", _PATH)
robot_runs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(robot_runs)


def signal(resp, name):
    return resp.outputs[resp.output_labels.index(name)]


def peak_wheel_speed(resp):
    return float(max(np.abs(signal(resp, "omega_r")).max(), np.abs(signal(resp, "omega_l")).max()))


def test_the_burger_is_its_datasheet():
    tb = robot(BURGER)
    p = tb.params
    assert (p.r, p.m, 2 * p.L, p.d) == (0.033, 1.0, 0.160, 0.032)
    assert p.I == pytest.approx(1.0 * (0.138 ** 2 + 0.178 ** 2) / 12 + 1.0 * 0.032 ** 2)
    motor = tb.motor
    assert motor.stall_torque == pytest.approx(1.4)                     # N m at 11.1 V
    assert motor.no_load_speed == pytest.approx(57 * 2 * math.pi / 60)  # rad/s at 11.1 V
    assert motor.V_max / motor.R == pytest.approx(1.3)                  # the stall current
    assert 0 < motor.eta < 1 and motor.N == 258.5
    assert motor.no_load_speed * p.r < tb.max_speed  # the motors, not the spec, limit the speed
    assert tb.tau_max == pytest.approx(1.4)
    assert tb.circle_speed < tb.max_speed


def test_gains_are_the_papers_time_scaled():
    assert time_scaled_gains(TRACKING_GAINS, 1.0, math.inf) == TRACKING_GAINS
    lam = 0.25
    g = robot(BURGER).gains("tracking")
    assert (g.k1, g.k3, g.k4, g.mu2) == pytest.approx(
        (lam * TRACKING_GAINS.k1, lam * TRACKING_GAINS.k3, lam * TRACKING_GAINS.k4,
         lam * TRACKING_GAINS.mu2))
    assert g.gamma2 == pytest.approx(lam ** 2 * TRACKING_GAINS.gamma2)
    assert robot(BURGER).gains("posture").gamma1 == pytest.approx(lam ** 2 * POSTURE_GAINS.gamma1)


def test_resolve_from_the_preset_and_overrides():
    spec = resolve("circle", robot=BURGER, estimator="hgo")
    settings = spec.settings()
    tb = robot(BURGER)
    assert settings["robot"] == BURGER and settings["actuator"] == "dc_motor"
    assert settings["actuator_params"]["R"] == pytest.approx(tb.motor.R)
    assert spec.nominal == tb.params and spec.gains == tb.gains("tracking")
    assert spec.estimator_gains["eps1"] == pytest.approx(0.01 / 0.25)
    assert spec.path.pp[0] == tb.circle_radius and spec.x0 == tb.circle_x0
    mine = resolve("circle", robot=BURGER, actuator="ideal", t_final=5.0)
    assert mine.settings()["actuator"] == "ideal" and mine.t_final == 5.0
    with pytest.raises(RegistryError, match="turtlebot3_burger"):
        resolve("circle", robot="pioneer")


def test_the_tracking_gains_keep_the_wheels_within_the_motor_speed():
    """The gains rule: the largest λ of the grid whose state-feedback circle stays below 80 %."""
    tb = robot(BURGER)
    limit = SPEED_MARGIN * tb.motor.no_load_speed
    chosen = nhcontrol.simulate("circle", robot=BURGER, actuator="ideal")
    faster = nhcontrol.simulate("circle", robot=replace(tb, lam_tracking=0.5), actuator="ideal")
    assert peak_wheel_speed(chosen) < limit < peak_wheel_speed(faster)
    error = np.hypot(signal(chosen, "x") - signal(chosen, "x_ref"),
                     signal(chosen, "y") - signal(chosen, "y_ref"))
    assert error[-1] < 0.01 * tb.circle_radius


def test_output_feedback_recovers_state_feedback_with_the_motor():
    """Short horizon, python-control: the HGO's estimate converges and the robots move alike."""
    runs = {est: nhcontrol.simulate("circle", robot=BURGER, estimator=est, t_final=0.2,
                                    method="LSODA") for est in ("state", "hgo")}
    hgo = runs["hgo"]
    miss = np.hypot(signal(hgo, "x_hat") - signal(hgo, "x"),
                    signal(hgo, "y_hat") - signal(hgo, "y"))
    assert miss[-1] < miss[0] / 5
    gap = math.hypot(*(signal(hgo, n)[-1] - signal(runs["state"], n)[-1] for n in ("x", "y")))
    assert gap < 0.02
    assert signal(hgo, "tau_act_r")[0] == 0.0  # the motor starts without current


@pytest.mark.slow
@pytest.mark.parametrize("reference", ["circle", "posture"])
def test_the_presets_full_runs_converge_with_the_motor(reference):
    tb = robot(BURGER)
    for est in ("state", "hgo"):
        resp = nhcontrol.simulate(reference, robot=BURGER, estimator=est)
        error = np.hypot(signal(resp, "x") - signal(resp, "x_ref"),
                         signal(resp, "y") - signal(resp, "y_ref"))
        assert error[-1] < 0.02
        assert peak_wheel_speed(resp) < 1.1 * tb.motor.no_load_speed  # back-EMF caps the speed


# The preset's realistic runs (benchmarks/robot_runs.py, docs/robots.md "Sampled, noisy
# runs"): 1 ms controller, 1 mm / 1 mrad pose noise, the motors. Each threshold is the
# table's value with a margin; a row is the benchmark's own run and measures.

def _row(reference, **run_settings):
    row = robot_runs.run(reference, "test", run_settings)
    assert row["status"] == "ok", row["status"]
    return row


@pytest.mark.slow  # the preset sampled with noise, ~10 s
def test_the_sampled_noisy_circle_with_the_hgo_converges():
    """Table: 16.9 mm steady error (state feedback 3.2), v̂ within 0.05 m/s rms, 0.25 N m."""
    tb = robot(BURGER)
    row = _row("circle", estimator="hgo", discretization="auto")
    assert row["max_error_m"] < 0.025              # 5 % of the 0.5 m radius
    assert row["final_heading_error_rad"] < 0.01
    assert row["peak_torque_Nm"] < 0.25 * tb.motor.stall_torque
    assert row["peak_wheel_speed_rad_s"] < 1.1 * tb.motor.no_load_speed


@pytest.mark.slow
def test_every_estimator_tracks_the_sampled_noisy_circle():
    """Table: max error over the last 10 s, mm (EKF 14.7 left out: two minutes)."""
    measured = {"state": 3.23, "hgo": 16.9, "ehgo": 5.85, "sta": 23.2, "odometry": 52.2}
    errors = {est: _row("circle", estimator=est)["max_error_m"] for est in measured}
    for est, mm in measured.items():
        assert errors[est] < 1.5e-3 * mm, est
    # the extended HGO removes the disturbance's bias ε (h21/h22) Δ of the HGO
    assert errors["ehgo"] < errors["hgo"] / 2
    # the encoders' count noise (1.53 rad/s a count at 1 ms) makes odometry the worst
    assert errors["odometry"] > max(errors[e] for e in ("hgo", "ehgo", "sta"))


@pytest.mark.slow
@pytest.mark.parametrize("estimator", ["hgo", "ehgo", "sta"])
def test_the_recommended_discrete_form_is_the_continuous_observer_at_1ms(estimator):
    """Table: the discrete forms within 20 % of the RK4-stepped continuous ones (STA 19.7 vs
    23.2)."""
    continuous = _row("circle", estimator=estimator)["max_error_m"]
    discrete = _row("circle", estimator=estimator, discretization="auto")["max_error_m"]
    assert discrete == pytest.approx(continuous, rel=0.2)


@pytest.mark.slow
def test_a_one_sample_delay_and_a_100hz_mocap_cost_the_hgo_little():
    """Table: 16.9 mm; 17.1 with a 1 ms computation delay; 21.0 at 100 Hz with 10 ms latency."""
    base = _row("circle", estimator="hgo")["max_error_m"]
    delayed = _row("circle", estimator="hgo", delay=robot(BURGER).sample_time)["max_error_m"]
    mocap = _row("circle", estimator="hgo", pose_rate=100, pose_latency=0.01)["max_error_m"]
    assert base <= delayed < 1.1 * base
    assert base < mocap < 1.5 * base


@pytest.mark.slow
def test_the_posture_under_noise_saturates_the_motors_but_stays_near_the_goal():
    """Table: state feedback 3.6 mm and 0.15 N m; the observers at 1 mm noise reach the
    1.4 N m stall torque and stay within 0.21 m (STA) of the goal over the last 10 s."""
    tb = robot(BURGER)
    state = _row("posture", estimator="state")
    assert state["max_error_m"] < 0.006 and state["peak_torque_Nm"] < 0.2
    for est in ("hgo", "ehgo", "sta", "odometry"):
        row = _row("posture", estimator=est)
        assert row["max_error_m"] < 0.3, est
        assert row["peak_torque_Nm"] > 0.95 * tb.tau_max, est


@pytest.mark.slow
def test_the_hgo_posture_leaves_the_goal_at_a_tenth_of_a_millimetre_of_noise():
    """Sweep table: at σ = 0.1 mm every seed ends metres away (the heading has converged, so
    D = −k1 e1,1 → 0 and the position loop has no authority); at 1 mm and 10 µm none does."""
    def final(noise, seed):
        return _row("posture", estimator="hgo", noise=noise, seed=seed)["final_error_m"]

    assert all(final(1e-4, seed) > 1.0 for seed in (0, 1))
    assert all(final(noise, seed) < 0.2 for noise in (1e-5, 1e-3) for seed in (0, 1))


@pytest.mark.slow
def test_a_wider_posture_damping_removes_the_drift():
    """δ table: the band of noise that drives the robot off moves with δ (×10: 1 mm leaves,
    0.1 mm stays), and δ × 100 holds the goal at both levels, the torque back to 0.23 N m."""
    base = robot(BURGER).gains("posture")

    def row(scale, noise):
        return _row("posture", estimator="hgo", noise=noise,
                    gains=replace(base, delta=scale * base.delta))

    assert row(10, 1e-3)["final_error_m"] > 1.0 > 0.05 > row(10, 1e-4)["final_error_m"]
    for noise in (1e-4, 1e-3):
        wide = row(100, noise)
        assert wide["final_error_m"] < 0.02 and wide["max_error_m"] < 0.035
        assert wide["peak_torque_Nm"] < 0.3


@pytest.mark.slow
def test_with_the_wider_damping_the_ehgo_settles_the_posture_and_odometry_still_drives_off():
    """δ × 100 rows at 1 mm: extended HGO 4.95 mm over the last 10 s; odometry ends 5.8 m away."""
    tb = robot(BURGER)
    gains = replace(tb.gains("posture"), delta=100 * tb.gains("posture").delta)
    assert _row("posture", estimator="ehgo", gains=gains)["max_error_m"] < 0.0075
    assert _row("posture", estimator="odometry", gains=gains)["final_error_m"] > 1.0
