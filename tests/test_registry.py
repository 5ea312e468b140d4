"""The registries: users' blocks registered at run time run everywhere, compiled too.

Every block here is defined only in this file, the way a user writes one in
a notebook: numba kernels with the signature of
:mod:`nhcontrol.blocks.compiled`, a factory, one registration. On the fast
path they must agree with python-control to the tolerance of test_fast.py.
"""

import math

import control as ct
import numpy as np
import pytest
from numba import njit

import nhcontrol
from nhcontrol import (
    CONTROLLERS,
    ESTIMATORS,
    REFERENCES,
    BlockKernels,
    KernelError,
    ParameterError,
    RegistryError,
    compiled_block,
)
from nhcontrol.blocks.bsmc import CONTROLLER_INPUTS, CONTROLLER_OUTPUTS, bsmc_output
from nhcontrol.blocks.estimators import ESTIMATE_SIGNALS, ESTIMATOR_INPUTS
from nhcontrol.blocks.references import Path

TIGHT = dict(rtol=1e-10, atol=1e-12)


# --- a user's reference: an ellipse, its kernel (t, pp) -> (dx, dy) -------------------

@njit
def ellipse(t, pp):
    a, b, w = pp[0], pp[1], pp[2]
    dx, dy = np.empty(5), np.empty(5)
    for k in range(5):
        dx[k] = a * w ** k * math.cos(w * t + 0.5 * k * math.pi)
        dy[k] = b * w ** k * math.sin(w * t + 0.5 * k * math.pi)
    return dx, dy


# --- a user's estimator: a dirty-derivative filter of the measured pose -----------------

@njit
def dirty_rhs(t, x, u, p):
    out = np.empty(3)
    for i in range(3):
        out[i] = (u[i] - x[i]) / p[0]
    return out


@njit
def dirty_out(t, x, u, p):
    dx, dy, dth = (u[0] - x[0]) / p[0], (u[1] - x[1]) / p[0], (u[2] - x[2]) / p[0]
    out = np.empty(5)
    out[0], out[1], out[2] = u[0], u[1], u[2]
    out[3] = math.cos(u[2]) * dx + math.sin(u[2]) * dy  # v along the heading
    out[4] = dth
    return out


def dirty_estimator(tau_f=0.005, xhat0=(0.0, 0.0, 0.0), name="estimator"):
    kernels = BlockKernels(out=dirty_out, rhs=dirty_rhs, params=("dd_tau",),
                           feedthrough=("x_meas", "y_meas", "theta_meas"))  # not the torques
    block = compiled_block(kernels, inputs=ESTIMATOR_INPUTS, outputs=ESTIMATE_SIGNALS,
                           states=("xf", "yf", "thf"), params={"dd_tau": tau_f}, name=name)
    block.initial_state = np.asarray(xhat0, float)
    return block


# --- a user's controller: the BSMC with a smooth torque bound tau_s tanh(tau / tau_s) ----

@njit
def smooth_out(t, x, u, p):
    out = bsmc_output(t, x, u, p[:16])
    ts = p[16]
    out[0] = ts * math.tanh(out[0] / ts)
    out[1] = ts * math.tanh(out[1] / ts)
    return out


def smooth_controller(gains, nominal, tau_s=40.0, name="controller"):
    params = {**gains.to_params("bsmc_"), **nominal.to_params("ctrl_"), "smooth_tau": tau_s}
    return compiled_block(BlockKernels(out=smooth_out, params=tuple(params)),
                          inputs=CONTROLLER_INPUTS, outputs=CONTROLLER_OUTPUTS, params=params,
                          name=name)


@pytest.fixture
def user_blocks():
    nhcontrol.register_reference("ellipse", Path("ellipse", ellipse, np.array([1.5, 1.0, 0.1])),
                                 help="an ellipse")
    nhcontrol.register_estimator("dirty", lambda spec: dirty_estimator(xhat0=spec.xhat0),
                                 help="dirty-derivative filter")
    nhcontrol.register_controller("smooth", lambda spec: smooth_controller(spec.gains,
                                                                          spec.nominal),
                                  gains=CONTROLLERS["bsmc"].gains, help="smoothly bounded BSMC")
    yield
    for registry, name in ((REFERENCES, "ellipse"), (ESTIMATORS, "dirty"),
                           (CONTROLLERS, "smooth")):
        registry.unregister(name)


_SLOW = pytest.mark.slow  # each compiles the user's blocks in memory (~10 s); kw2 has all three


@pytest.mark.parametrize("kw", [pytest.param(dict(reference="ellipse", estimator="state"),
                                             marks=_SLOW),
                                pytest.param(dict(reference="circle", estimator="dirty"),
                                             marks=_SLOW),
                                dict(reference="ellipse", estimator="dirty", controller="smooth"),
                                pytest.param(dict(reference="circle", estimator="hgo",
                                                  controller="smooth"), marks=_SLOW)])
def test_users_blocks_run_compiled_and_agree_with_python_control(user_blocks, kw):
    setup = nhcontrol.build(**kw)
    t = np.arange(0.0, 1.5 + 1e-9, 0.01)  # through the observers' transient
    slow = nhcontrol.run_loop(setup, t, method="LSODA", **TIGHT)
    quick = nhcontrol.run_loop(setup, t, method="fast", **TIGHT)
    assert quick.params["method"] == "fast"
    np.testing.assert_allclose(quick.states[:, -1], slow.states[:, -1], rtol=0, atol=1e-6)
    scale = 1 + np.abs(slow.outputs).max(axis=1, keepdims=True)
    assert np.nanmax(np.abs(quick.outputs - slow.outputs) / scale) < 1e-6


def test_users_blocks_track(user_blocks):
    """Not only plumbing: the ellipse is tracked, by the user's estimator and controller too."""
    resp = nhcontrol.simulate("ellipse", estimator="dirty", controller="smooth", t_final=20)
    i = resp.output_labels.index
    e = np.hypot(resp.outputs[i("x")] - resp.outputs[i("x_ref")],
                 resp.outputs[i("y")] - resp.outputs[i("y_ref")])
    assert resp.params["method"] == "fast"
    assert np.max(e[resp.time > 10]) < 0.02


def test_cli_lists_and_runs_a_registered_reference(user_blocks, tmp_path, capsys):
    from nhcontrol.cli import main
    assert main(["simulate", "--reference", "ellipse", "--estimator", "dirty", "--t-final", "2",
                 "--out", str(tmp_path / "e")]) == 0
    assert (tmp_path / "e" / "trajectory.csv").exists()


def test_monte_carlo_runs_a_registered_estimator(user_blocks):
    res = nhcontrol.montecarlo(3, estimator="dirty", t_final=2.0, workers=1, progress=False)
    assert res.table["diverged"].sum() == 0


def test_unknown_names_list_what_is_registered():
    with pytest.raises(RegistryError, match=r"unknown estimator 'kalman'; registered: state, hgo"):
        nhcontrol.simulate(estimator="kalman")
    with pytest.raises(RegistryError, match="unknown reference 'square'.*circle, lemniscate"):
        nhcontrol.resolve("square")
    with pytest.raises(RegistryError, match="unknown controller"):
        nhcontrol.montecarlo(2, controller="pid")


def test_registering_twice_is_an_error_unless_replaced(user_blocks):
    with pytest.raises(RegistryError, match="already registered"):
        nhcontrol.register_estimator("dirty", lambda spec: dirty_estimator())
    nhcontrol.register_estimator("dirty", lambda spec: dirty_estimator(tau_f=0.01),
                                 replace=True)
    assert nhcontrol.build("circle", estimator="dirty").loop.params["dd_tau"] == 0.01


def test_a_kernel_that_does_not_fit_is_refused_when_registered():
    @njit
    def two_args(t, x):
        return x

    def bad_block(spec):
        return compiled_block(BlockKernels(out=two_args, params=()), inputs=ESTIMATOR_INPUTS,
                              outputs=ESTIMATE_SIGNALS, params={}, name="estimator")

    with pytest.raises(KernelError, match="does not take"):
        nhcontrol.register_estimator("bad", bad_block)
    assert "bad" not in ESTIMATORS

    def python_kernel(t, x, u, p):
        return np.zeros(5)

    with pytest.raises(KernelError, match="must be a numba function"):
        nhcontrol.register_estimator("bad", lambda spec: compiled_block(
            BlockKernels(out=python_kernel), inputs=ESTIMATOR_INPUTS, outputs=ESTIMATE_SIGNALS,
            params={}, name="estimator"))

    @njit
    def wrong_size(t, x, u, p):
        return np.zeros(4)

    with pytest.raises(KernelError, match=r"returns shape \(4,\), expected \(5,\)"):
        nhcontrol.register_estimator("bad", lambda spec: compiled_block(
            BlockKernels(out=wrong_size), inputs=ESTIMATOR_INPUTS, outputs=ESTIMATE_SIGNALS,
            params={}, name="estimator"))


def test_a_block_without_the_contracts_signals_is_refused():
    def mute(spec):
        return ct.nlsys(None, lambda t, x, u, p: np.zeros(2), inputs=list(ESTIMATOR_INPUTS),
                        outputs=["x_hat", "y_hat"], name="estimator")
    with pytest.raises(RegistryError, match="lacks the output"):
        nhcontrol.register_estimator("mute", mute)


@pytest.mark.parametrize("override, match", [
    ({"bsmc_k1": -1.0}, r"block 'controller'.*k1"),
    ({"plant_m": -4.0}, r"block 'plant'.*m"),
    ({"bsmc_kk1": 3.0}, r"block 'controller' has no parameter 'bsmc_kk1'"),
    ({"hgo_eps1": float("nan")}, r"block 'estimator'.*eps1")])
def test_params_overrides_are_checked_on_both_paths(override, match):
    setup = nhcontrol.build("circle", estimator="hgo")
    t = np.arange(0.0, 0.1, 0.01)
    with pytest.raises(ParameterError, match=match):
        ct.input_output_response(setup.loop, t, 0, setup.x0, params=override)
    with pytest.raises(ParameterError, match=match):
        nhcontrol.run_loop(setup, t, method="fast", params=override)


def test_a_valid_override_runs_the_same_on_both_paths():
    setup = nhcontrol.build("circle", estimator="hgo")
    t = np.arange(0.0, 1.0 + 1e-9, 0.01)
    over = {"plant_m": 5.0, "bsmc_k4": 15.0}
    slow = nhcontrol.run_loop(setup, t, method="LSODA", params=over, **TIGHT)
    quick = nhcontrol.run_loop(setup, t, method="fast", params=over, **TIGHT)
    base = nhcontrol.run_loop(setup, t, method="fast", **TIGHT)
    np.testing.assert_allclose(quick.states[:, -1], slow.states[:, -1], atol=1e-6)
    assert np.abs(quick.states[:, -1] - base.states[:, -1]).max() > 1e-4  # it did something


def test_a_hand_wired_loop_gets_its_initial_state_from_its_blocks():
    from nhcontrol.blocks import (
        bsmc_controller,
        disturbance_source,
        hgo_estimator,
        reference_generator,
        sensor,
        wmr_plant,
    )
    from nhcontrol.loop import closed_loop

    est = hgo_estimator(xhat0=(0.0, 0.0, 0.5))
    loop = closed_loop(plant=wmr_plant(), reference=reference_generator("circle"),
                       controller=bsmc_controller(), estimator=est,
                       disturbance=disturbance_source(), sensor=sensor())
    x0 = nhcontrol.initial_state(loop, plant=[0.3, 0.7, 0.8, 0.0, 0.0])
    np.testing.assert_array_equal(x0, np.concatenate([[0.3, 0.7, 0.8, 0, 0], est.initial_state]))
    assert x0.size == loop.nstates
    with pytest.raises(ValueError, match="has 5 states, got an initial state of 3"):
        nhcontrol.initial_state(loop, plant=[0, 0, 0])
    with pytest.raises(ValueError, match="no block named"):
        nhcontrol.initial_state(loop, robot=[0, 0, 0, 0, 0])
    # the factories default to the scenarios' gains: the damped inverse, delta = 0.01
    assert bsmc_controller().params["bsmc_delta"] == 0.01
