"""Actuator blocks: closed forms, the datasheet's torque-speed line, both paths, wiring, errors."""

import math
from types import SimpleNamespace

import control as ct
import numpy as np
import pytest
from numba import njit

import nhcontrol
from nhcontrol.blocks.actuators import XL430_W250, dc_motor, rate_limiter, torque_lag
from nhcontrol.blocks.compiled import BlockKernels, compiled_block
from nhcontrol.blocks.disturbance import disturbance_source
from nhcontrol.blocks.plant import wmr_plant
from nhcontrol.exceptions import ParameterError, RegistryError
from nhcontrol.fast import fast_loop
from nhcontrol.simulate import build
from nhcontrol.spec import resolve

TIGHT = dict(solve_ivp_method="LSODA", solve_ivp_kwargs=dict(rtol=1e-10, atol=1e-12))


def respond(block, t, u):
    """The block driven by the constant input ``u`` from rest."""
    U = np.repeat(np.asarray(u, float)[:, None], t.size, axis=1)
    return ct.input_output_response(block, t, U, block.initial_state, **TIGHT)


def test_lag_step_response_is_the_closed_form():
    T = 0.02
    t = np.linspace(0.0, 5 * T, 51)
    resp = respond(torque_lag(T), t, [1.0, -0.5, 3.0, 3.0])
    np.testing.assert_allclose(resp.outputs[0], 1 - np.exp(-t / T), atol=1e-8)
    np.testing.assert_allclose(resp.outputs[1], -0.5 * (1 - np.exp(-t / T)), atol=1e-8)


def test_rate_limit_slews_at_the_limit_then_settles():
    rate, T = 10.0, 1e-3
    t = np.linspace(0.0, 0.2, 201)
    tau = respond(rate_limiter(rate, T), t, [1.0, -1.0, 0.0, 0.0]).outputs[0]
    slope = np.diff(tau) / np.diff(t)
    assert slope.max() <= rate * (1 + 1e-6)
    assert slope[: 50].min() > 0.99 * rate  # far from the command: slewing at the limit
    assert tau[-1] == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("drive", ["inversion", "current_loop"])
def test_dc_motor_steady_state_is_the_datasheet_torque_speed_line(drive):
    w0 = 57 * 2 * math.pi / 60  # the XL430-W250's no-load speed at 11.1 V
    assert XL430_W250.no_load_speed == pytest.approx(w0)
    assert XL430_W250.stall_torque == pytest.approx(1.4)  # N m at 11.1 V, 1.3 A
    motor = dc_motor(drive=drive)
    t = np.linspace(0.0, 0.1, 11)  # 100 electrical time constants
    # a command beyond the motor: right wheel on the voltage-limited line, left
    # wheel back-driven, where the current limit (the stall current) holds
    line = respond(motor, t, [10.0, 10.0, 0.5 * w0, -0.5 * w0]).outputs[:, -1]
    assert line[0] == pytest.approx(1.4 * (1 - 0.5), rel=1e-6)
    assert line[1] == pytest.approx(1.4, rel=1e-6)
    at_no_load = respond(motor, t, [10.0, 0.3, w0, 0.5 * w0]).outputs[:, -1]
    assert at_no_load[0] == pytest.approx(0.0, abs=1e-6)
    assert at_no_load[1] == pytest.approx(0.3, rel=1e-6)  # within the limits: the command


def test_dc_motor_inversion_follows_the_electrical_time_constant():
    Te = XL430_W250.La / XL430_W250.R
    t = np.linspace(0.0, 4 * Te, 41)
    tau = respond(dc_motor(), t, [0.3, 0.0, 1.0, 1.0]).outputs[0]
    np.testing.assert_allclose(tau, 0.3 * (1 - np.exp(-t / Te)), atol=1e-8)


@njit
def constant_command(t, x, u, p):
    out = np.empty(2)
    out[0], out[1] = p[0], p[1]
    return out


@pytest.mark.filterwarnings("ignore:Unused output")
def test_fast_path_agrees_with_python_control_on_a_loop_with_an_actuator():
    """Plant, disturbance, a DC motor and a torque command: the compiled loop's rhs and outputs."""
    command = compiled_block(BlockKernels(out=constant_command, feedthrough=False,
                                          params=("cmd_r", "cmd_l")),
                             inputs=(), outputs=("tau_r", "tau_l"),
                             params=dict(cmd_r=0.3, cmd_l=0.1), name="command")
    plant = wmr_plant(nhcontrol.robot("turtlebot3_burger").params)
    plant.update_names(inputs=["tau_act_r", "tau_act_l", "taud_r", "taud_l"])
    blocks = [plant, disturbance_source(amplitude=0.05), command, dc_motor(drive="current_loop")]
    loop = ct.interconnect(blocks, inplist=[], outlist=["x", "y", "tau_act_r"],
                           outputs=["x", "y", "tau_act_r"])
    x0 = np.zeros(loop.nstates)
    fl = fast_loop(SimpleNamespace(loop=loop, x0=x0))
    rng = np.random.default_rng(3)
    for _ in range(5):
        x = rng.normal(size=loop.nstates)
        np.testing.assert_allclose(fl.rhs(0.3, x), loop.dynamics(0.3, x, []), rtol=1e-12,
                                   atol=1e-12)
    np.testing.assert_allclose(fl.outputs(0.3, x), loop.output(0.3, x, []), rtol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("actuator", ["lag", "dc_motor"])
def test_a_closed_loop_with_an_actuator_runs_alike_on_both_paths(actuator):
    runs = [nhcontrol.simulate("circle", estimator="hgo", actuator=actuator, t_final=2.0,
                               method=m, rtol=1e-8, atol=1e-10) for m in ("fast", "LSODA")]
    assert runs[0].params["method"] == "fast"
    for name in ("x", "y", "theta", "tau_act_r", "tau_act_l"):
        fast, python = (r.outputs[r.output_labels.index(name)] for r in runs)
        np.testing.assert_allclose(fast, python, rtol=1e-4, atol=1e-5)


def test_ideal_actuator_leaves_the_loop_identical():
    plain, ideal = build("circle"), build("circle", actuator="ideal")
    assert [b.name for b in ideal.loop.syslist] == [b.name for b in plain.loop.syslist]
    assert ideal.loop.state_labels == plain.loop.state_labels
    assert ideal.loop.output_labels == plain.loop.output_labels
    rng = np.random.default_rng(0)
    for x in (plain.x0, *rng.normal(size=(3, plain.loop.nstates))):
        assert np.array_equal(ideal.loop.dynamics(1.0, x, []), plain.loop.dynamics(1.0, x, []))
    assert ideal.spec.settings() == plain.spec.settings()
    assert plain.spec.settings()["actuator"] == "ideal"


def test_an_actuator_sits_between_the_command_and_the_plant():
    setup = build("circle", estimator="hgo", actuator="lag", actuator_params={"T": 0.005})
    blocks = {b.name: b for b in setup.loop.syslist}
    assert blocks["plant"].input_labels[:2] == ["tau_act_r", "tau_act_l"]
    assert blocks["estimator"].input_labels[3:5] == ["tau_r", "tau_l"]  # the command
    assert {"tau_act_r", "tau_act_l", "tau_r"} <= set(setup.loop.output_labels)
    assert setup.spec.settings()["actuator_params"] == {"T": 0.005}


@pytest.mark.parametrize("actuator, params, named", [
    ("lag", {"T": -0.01}, "-0.01"),
    ("lag", {"T": math.nan}, "nan"),
    ("lag", {"tau": 0.1}, "tau"),
    ("rate_limit", {"rate": 0.0}, "rate"),
    ("dc_motor", {"eta": 1.5}, "1.5"),
    ("dc_motor", {"La": "big"}, "big"),
    ("dc_motor", {"drive": "pwm"}, "pwm"),
    ("ideal", {"T": 0.01}, "T"),
    ("servo", None, "servo"),
])
def test_bad_actuator_settings_are_one_line_errors(actuator, params, named):
    with pytest.raises(ValueError) as info:
        resolve("circle", actuator=actuator, actuator_params=params)
    message = str(info.value)
    assert named in message and "\n" not in message
    if actuator == "servo":
        assert isinstance(info.value, RegistryError) and "dc_motor" in message


def test_a_bad_override_is_named_by_the_block():
    block = torque_lag(0.01)
    with pytest.raises(ParameterError, match="act_T"):
        block.dynamics(0.0, [0.0, 0.0], [1.0, 1.0, 0.0, 0.0], params={"act_T": -1.0})


def test_inversion_demand_is_the_closed_form_and_the_voltage_its_clip(rng):
    """The drive's unclipped demand R sat_imax(τ / (η N kt)) + ke N ϖ, and the voltage the
    drive applies (what the C export translates) exactly its clip at ±V_max, over commands
    within and beyond the current limit and demands within and beyond the supply."""
    from nhcontrol.blocks.actuators import MOTOR_NAMES, inversion_demand, inversion_voltage
    m = XL430_W250
    p = np.array([getattr(m, n) for n in MOTOR_NAMES])
    tau = rng.uniform(-3.0, 3.0, 400)
    speed = rng.uniform(-8.0, 8.0, 400)
    i_cmd = np.clip(tau / (m.eta * m.N * m.kt), -m.i_max, m.i_max)
    want = m.R * i_cmd + m.ke * m.N * speed
    demand = np.array([inversion_demand(a, w, p) for a, w in zip(tau, speed)])
    volts = np.array([inversion_voltage(a, w, p) for a, w in zip(tau, speed)])
    np.testing.assert_allclose(demand, want, rtol=1e-14, atol=1e-14)
    np.testing.assert_array_equal(volts, np.clip(demand, -m.V_max, m.V_max))
    beyond = np.abs(demand) > m.V_max
    assert beyond.any() and (~beyond).any()  # both sides of the supply's limit
    assert (np.abs(tau / (m.eta * m.N * m.kt)) > m.i_max).any()  # and of the current limit
    assert np.all(np.abs(volts[beyond]) == m.V_max)
