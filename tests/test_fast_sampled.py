"""The compiled sampled-data path: the same samples as python-control's stepping.

A sampled loop (sample_time, measurement noise, a computation delay) runs
compiled when every block has kernels: the inputs are evaluated at each
sample and held, the continuous blocks take the RK4 step of
nhcontrol.sampled, the discrete blocks their update. Both paths call the
same kernels in the same order, so they agree to the last bit.
"""

import math
import re

import control as ct
import numpy as np
import pytest

import nhcontrol
from nhcontrol import fast
from nhcontrol.blocks.delay import computation_delay
from nhcontrol.exceptions import SimulationError
from nhcontrol.montecarlo import draw_parameters
from nhcontrol.simulate import _run_sampled, build, run_loop
from nhcontrol.systems.wmr import PARAMETER_NAMES

T = np.arange(0.0, 1.5 + 1e-9, 0.01)


@pytest.fixture(scope="module")
def noisy():
    return build("circle", estimator="hgo", noise=1e-3, t_final=1.5)


@pytest.fixture(scope="module")
def delayed():
    return build("circle", estimator="hgo", sample_time=1e-3, delay=2e-3, t_final=1.5)


@pytest.mark.parametrize("which", ["noisy", "delayed"])
def test_compiled_samples_are_python_controls_bit_for_bit(which, request):
    setup = request.getfixturevalue(which)
    fastest = run_loop(setup, T)
    assert fastest.params["method"] == "sampled-fast"
    slow = _run_sampled(setup, T, 1e3)
    np.testing.assert_array_equal(fastest.states, slow.states)
    np.testing.assert_array_equal(fastest.outputs, slow.outputs)
    assert fastest.output_labels == slow.output_labels


@pytest.mark.slow
@pytest.mark.parametrize("kwargs", [dict(estimator="state"), dict(estimator="ehgo"),
                                    dict(estimator="sta"), dict(estimator="hgo",
                                                                actuator="dc_motor")])
def test_every_estimator_and_an_actuator_agree_too(kwargs):
    setup = build("circle", sample_time=1e-3, t_final=1.0, **kwargs)
    t = T[T <= 1.0]
    np.testing.assert_array_equal(run_loop(setup, t, method="fast").states,
                                  _run_sampled(setup, t, 1e3).states)


def test_params_overrides_apply_on_the_compiled_samples(noisy):
    plant, phase = draw_parameters(0, 3, 0.2)
    params = {f"plant_{n}": v for n, v in zip(PARAMETER_NAMES, plant)} | {"dist_phase": phase}
    np.testing.assert_array_equal(run_loop(noisy, T, params=params).states,
                                  _run_sampled(noisy, T, 1e3, params=params).states)


def test_a_divergence_reads_the_same_on_both_paths(noisy):
    """A 0.2 m box is left early: same sample, same state in the message."""
    with pytest.raises(SimulationError) as compiled:
        run_loop(noisy, T, bound=0.2)
    with pytest.raises(SimulationError) as python:
        _run_sampled(noisy, T, 0.2)
    assert str(compiled.value) == str(python.value)
    assert "run diverged at t =" in str(compiled.value)


def test_the_wall_budget_stops_a_compiled_sampled_run(noisy):
    longer = build(noisy.spec.replace(t_final=6.0))  # three chunks of samples
    with pytest.raises(SimulationError,
                       match="run stopped at t = 2.04.*max_wall = 1e-06 s is spent"):
        run_loop(longer, np.arange(0.0, 6.0, 0.01), max_wall=1e-6)


def test_the_noise_table_follows_the_horizon_without_a_new_compile(noisy):
    """The table rides after the workspace (pack_parameters): the module is the same."""
    longer = build(noisy.spec.replace(t_final=3.0))
    a, b = fast.fast_loop(noisy), fast.fast_loop(longer)
    assert a.module is b.module
    np.testing.assert_array_equal(run_loop(longer, T).states, run_loop(noisy, T).states)


def test_the_delay_line_delays_by_whole_samples():
    """tau[k] = tau_c[k - n], zero before the first command arrives."""
    Ts, n = 0.01, 3
    block = computation_delay(n, Ts)
    t = np.arange(0.0, 0.2, Ts)
    u = np.vstack([np.sin(7 * t) + 2, np.cos(5 * t)])
    y = ct.input_output_response(block, t, u, np.zeros(2 * n)).outputs
    np.testing.assert_array_equal(y[:, n:], u[:, :-n])
    np.testing.assert_array_equal(y[:, :n], 0.0)
    with pytest.raises(ValueError, match="whole number of samples >= 1"):
        computation_delay(0.5, Ts)


def test_a_computation_delay_is_recorded_and_costs_tracking(delayed):
    assert delayed.spec.settings()["delay"] == pytest.approx(2e-3)
    assert "delay_tau_r_2" in delayed.loop.state_labels


@pytest.mark.parametrize("kwargs, match", [
    (dict(delay=-1e-3, sample_time=1e-3), "delay must be a finite time >= 0"),
    (dict(delay=1e-3), "needs a sampled-data loop"),
    (dict(delay=1.5e-3, sample_time=1e-3), r"delay = 0.0015 s is not a whole number"),
    (dict(sample_time=1e-3, t_final=1.0005), r"t_final = 1.0005 s is not a whole number"),
    (dict(delay=math.nan, sample_time=1e-3), "delay must be")])
def test_bad_digital_settings_are_one_line_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        nhcontrol.resolve("circle", **kwargs)


@pytest.mark.slow  # a Monte Carlo of a sampled loop, ~10 s
def test_monte_carlo_runs_sampled_draws_compiled():
    """A sampled draw is the loop stepped with that draw's parameters."""
    res = nhcontrol.montecarlo(2, estimator="hgo", t_final=1.0, sample_time=1e-3,
                               delay=1e-3, workers=1, progress=False)
    assert res.summary["settings"]["method"] == "fast"
    assert res.summary["outcomes"]["ok"] == 2
    setup = build("circle", estimator="hgo", uncertainty=0.0, t_final=1.0, sample_time=1e-3,
                  delay=1e-3)
    plant, phase = draw_parameters(0, 1, 0.2)
    params = setup.spec.truth_params(type(setup.spec.nominal)(*plant)) | {"dist_phase": phase}
    resp = run_loop(setup, np.arange(0.0, 1.0 + 1e-9, 0.01), params=params)
    err = np.hypot(*(resp.outputs[resp.output_labels.index(a)] -
                     resp.outputs[resp.output_labels.index(b)] for a, b in
                     (("x", "x_ref"), ("y", "y_ref"))))
    assert res.table["final_position_error"][1] == pytest.approx(err[-1], rel=1e-12)


# ------------------------------------------------------------ sensors and discrete forms wired

@pytest.mark.slow  # three more loop variants to compile
@pytest.mark.parametrize("kwargs", [
    dict(estimator="odometry", pose_rate=20, pose_latency=0.01),
    dict(estimator="hgo", pose_rate=50, pose_latency=0.01, pose_dropout=0.1, noise=1e-4),
    dict(estimator="sta", discretization="auto", encoder_counts=1024, delay=1e-3)])
def test_sensors_and_discrete_observers_run_compiled_bit_for_bit(kwargs):
    setup = build("circle", t_final=1.0, **kwargs)
    t = T[T <= 1.0]
    fastest = run_loop(setup, t)
    assert fastest.params["method"] == "sampled-fast"
    np.testing.assert_array_equal(fastest.states, _run_sampled(setup, t, 1e3).states)


def test_the_loop_takes_the_sensors_it_is_asked_for():
    odo = build("circle", estimator="odometry", pose_rate=20, t_final=1.0)
    names = [b.name for b in odo.loop.syslist]
    assert {"wheel_angles", "encoders", "sensor"} <= set(names)
    assert "meas_fresh" in odo.loop.output_labels and "omega_r_enc" in odo.loop.output_labels
    rec = odo.spec.settings()
    assert (rec["pose_period"], rec["encoder_counts"], rec["sample_time"]) == (0.05, 4096, 1e-3)
    zoh = build("circle", estimator="hgo", discretization="auto", t_final=1.0)
    assert zoh.spec.discretization == "zoh" and zoh.spec.sample_time == 1e-3
    assert "meas_fresh" in zoh.loop.syslist[[b.name for b in zoh.loop.syslist].index(
        "estimator")].input_labels
    plain = build("circle", estimator="hgo", noise=1e-3, t_final=1.0)
    assert "meas_fresh" not in plain.loop.output_labels  # the paper's loop is unchanged


@pytest.mark.parametrize("argv, match", [
    (["--estimator", "hgo", "--pose-rate", "300"], "pose_rate = 300 Hz is not a whole number"),
    (["--estimator", "hgo", "--pose-latency", "0.0015"], "pose_latency = 0.0015 s is not"),
    (["--estimator", "hgo", "--pose-dropout", "1"], r"probability in \[0, 1\)"),
    (["--pose-rate", "50"], "needs an estimator that reads the measured pose"),
    (["--estimator", "sta", "--discretization", "zoh"], "it has: auto, implicit, rk4, euler"),
    (["--estimator", "ekf", "--discretization", "auto"], "has no discrete-time forms"),
    (["--encoder-counts", "0"], "positive integer"),
    (["--delay", "-0.001", "--sample-time", "0.001"], "must be >= 0"),
    (["--delay", "0.001"], "needs a sampled-data loop"),
    (["--sample-time", "0.001", "--t-final", "1.0005"], "not a whole number of samples")])
def test_bad_digital_and_sensor_options_are_one_line_and_exit_2(argv, match, capsys, tmp_path):
    from nhcontrol.cli import main
    assert main(["simulate", *argv, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert re.search(match, err), err
    assert not (tmp_path / "out").exists()


def test_the_sampled_loop_tends_to_the_continuous_loop_at_first_order():
    """Zero-order hold: the sampled circle's pose deviation from the continuous run shrinks
    with Ts, its ratio per halving tending to 2 from above (measured 2.75, 2.58, 2.32 from
    Ts = 2 ms; 2.28 at the next halving: the HGO's peaking adds higher orders at coarse Ts)."""
    t = np.arange(0.0, 2.0 + 1e-9, 0.01)
    reference = run_loop(build("circle", estimator="hgo", t_final=2.0), t, rtol=1e-10,
                         atol=1e-12, max_step=1e-3).states[:3]
    gaps = []
    for Ts in (2e-3, 1e-3, 5e-4, 2.5e-4):
        run = run_loop(build("circle", estimator="hgo", sample_time=Ts, t_final=2.0), t)
        gaps.append(float(np.max(np.abs(run.states[:3] - reference))))
    ratios = np.array(gaps[:-1]) / np.array(gaps[1:])
    assert np.all((ratios > 1.8) & (ratios < 3.0)) and ratios[-1] < 2.5, (gaps, ratios)
    assert np.all(np.diff(ratios) < 0), ratios  # towards first order


def test_a_sampled_loop_without_states_compiles_and_matches_python_control():
    """A loop of static blocks only (a sampled reference): no state to update, the same
    outputs as python-control's stepping."""
    from types import SimpleNamespace

    from nhcontrol.blocks import reference_generator
    from nhcontrol.sampled import sampled

    Ts = 0.01
    loop = ct.interconnect([sampled(reference_generator("circle"), Ts)],
                           outlist=["x_ref", "y_ref", "theta_ref"], dt=Ts, check_unused=False)
    t = np.arange(0.0, 0.5 + 1e-9, Ts)
    states, outputs, bad, spent = fast.step_samples(
        fast.fast_loop(SimpleNamespace(loop=loop, x0=np.zeros(0))), t)
    assert bad == -1 and not spent and states.shape == (t.size, 0)
    np.testing.assert_array_equal(outputs, ct.input_output_response(loop, t, 0).outputs)
