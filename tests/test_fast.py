"""The compiled fast path runs the loop python-control runs, and the BDF port is SciPy's."""

import math

import control as ct
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from nhcontrol import fast
from nhcontrol.blocks.references import circle
from nhcontrol.exceptions import KernelError, SimulationError
from nhcontrol.loop import closed_loop
from nhcontrol.metrics import metrics
from nhcontrol.simulate import LoopSetup, build, run_loop, simulate

TIGHT = dict(rtol=1e-10, atol=1e-12)  # two integrators agree to their tolerance, no better


@pytest.fixture(scope="module", params=["hgo", "ehgo"])
def ofb_circle(request):
    return build("circle", estimator=request.param)


def test_rhs_and_outputs_equal_the_interconnection(ofb_circle, rng):
    """Same kernels, same wiring: the compiled rhs is python-control's dynamics, to round-off."""
    fl = fast.fast_loop(ofb_circle)
    loop = ofb_circle.loop
    assert fl.output_labels == tuple(loop.output_labels)
    for _ in range(5):
        t = rng.uniform(0, 30)
        x = ofb_circle.x0 + rng.normal(0, 0.3, loop.nstates)
        np.testing.assert_allclose(fl.rhs(t, x), loop.dynamics(t, x, np.zeros(0)),
                                   rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(fl.outputs(t, x), loop.output(t, x, np.zeros(0)),
                                   rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("reference, estimator", [("circle", "hgo"), ("posture", "hgo"),
                                                  ("posture", "ehgo"), ("lemniscate", "state")])
def test_fast_path_agrees_with_python_control(reference, estimator):
    """Final states within 1e-6 (measured: ~1e-8 at these tolerances, 3 s horizon)."""
    setup = build(reference, estimator=estimator)
    t = np.arange(0.0, 3.0 + 1e-9, 0.01)
    slow = run_loop(setup, t, method="LSODA", **TIGHT)
    quick = run_loop(setup, t, method="fast", **TIGHT)
    assert quick.output_labels == slow.output_labels
    assert quick.state_labels == slow.state_labels
    np.testing.assert_allclose(quick.states[:, -1], slow.states[:, -1], rtol=0, atol=1e-6)
    scale = 1 + np.abs(slow.outputs).max(axis=1, keepdims=True)
    assert np.nanmax(np.abs(quick.outputs - slow.outputs) / scale) < 1e-6


def test_bdf_port_takes_scipys_steps():
    """Same algorithm: same Jacobian and LU counts as solve_ivp(BDF), same solution."""
    fl = fast.fast_loop(build("circle", estimator="state"))
    t = np.linspace(0.0, 1.0, 11)
    states, status, _, counts = fast.integrate(fl, t)
    ref = solve_ivp(fl.rhs, (0.0, 1.0), fl.x0,
                    method="BDF", rtol=1e-6, atol=1e-8, max_step=0.01, t_eval=t)
    assert status == 0
    assert (counts[1], counts[2]) == (ref.njev, ref.nlu)
    np.testing.assert_allclose(states, ref.y.T, rtol=0, atol=1e-8)


def test_simulate_method_fast_is_a_drop_in():
    resp = simulate("circle", estimator="hgo", t_final=6.0, method="fast")
    m = metrics(resp, transient=3.0)
    assert m["max_position_error"] < 0.02
    assert {"v", "omega", "x_hat", "c1_margin"} <= set(resp.output_labels)
    assert resp.params["estimator"] == "hgo" and resp.params["fast_counts"][0] > 0
    assert resp.params["method"] == "fast"


def test_auto_runs_compiled_where_it_can():
    assert simulate("circle", estimator="hgo", t_final=1.0).params["method"] == "fast"
    assert simulate("circle", estimator="ekf", t_final=0.05).params["method"] == "sampled"


def test_custom_circle_keeps_its_parameters():
    """The path comes from the reference block, not from its preset name."""
    setup = build(circle(radius=2.0, rate=0.1), estimator="state")
    resp = run_loop(setup, np.arange(0.0, 1.0, 0.01), method="fast")
    x_ref = resp.outputs[resp.output_labels.index("x_ref")]
    np.testing.assert_allclose(x_ref[0], 2.0)


def test_divergence_is_reported():
    setup = build("posture", estimator="hgo", tau_max=math.inf)  # HGO peaking, unbounded law
    with pytest.raises(SimulationError, match="diverged|NaN|step size"):
        run_loop(setup, np.arange(0.0, 2.0, 0.01), method="fast")


def test_what_the_fast_path_does_not_run_is_a_clear_error():
    """The EKF (filterpy) has no kernels: named; auto runs it on python-control."""
    with pytest.raises(KernelError, match="'estimator' has no compiled kernel"):
        fast.fast_loop(build("circle", estimator="ekf"))


def test_a_block_without_a_kernel_is_named_and_auto_falls_back():
    """A Python-only block runs everywhere but the fast path, which names it."""
    setup = build("circle", estimator="state")
    plant = setup.loop.syslist[0]
    slow = ct.nlsys(plant.updfcn, plant.outfcn, name="plant", inputs=plant.input_labels,
                    outputs=plant.output_labels, states=plant.state_labels, params=plant.params)
    blocks = {b.name: b for b in setup.loop.syslist}
    blocks["plant"] = slow
    setup = LoopSetup(closed_loop(**blocks), setup.x0, setup.spec)
    t = np.arange(0.0, 0.5, 0.01)
    with pytest.raises(KernelError, match="block 'plant' has no compiled kernel"):
        run_loop(setup, t, method="fast")
    assert run_loop(setup, t, method="auto").params["method"] == "LSODA"


@pytest.mark.parametrize("reference, estimator", [("circle", "state"), ("circle", "hgo")])
def test_backstepping_on_the_fast_path_matches_python_control(reference, estimator):
    """The controller with states (its integrators) runs compiled too."""
    setup = build(reference, controller="backstepping", estimator=estimator)
    t = np.arange(0.0, 2.0 + 1e-9, 0.01)
    tight = dict(rtol=1e-10, atol=1e-12, max_step=0.01)
    ref = run_loop(setup, t, method="LSODA", **tight)
    got = run_loop(setup, t, method="fast", **tight)
    assert got.output_labels == ref.output_labels
    np.testing.assert_allclose(got.states[:, -1], ref.states[:, -1], rtol=1e-6, atol=1e-6)


def test_a_closed_loop_response_plots_and_converts_like_python_controls():
    import matplotlib
    matplotlib.use("Agg", force=True)
    resp = simulate("circle", estimator="hgo", t_final=1.0)
    assert isinstance(resp, ct.TimeResponseData)
    cplt = resp.plot()
    assert cplt.axes.shape[0] == 5  # x, y, theta, tau_r, tau_l, not 27 axes
    assert resp.plot(signals=["v", "v_hat"]).axes.shape[0] == 2
    with pytest.raises(ValueError, match="no output"):
        resp.plot(signals=["speed"])
    df = resp.to_pandas()
    assert {"time", "x", "x_hat", "tau_r"} <= set(df.columns) and len(df) == resp.time.size


def _allocations(fn):
    """numba's allocations (NRT MemInfo objects) made while ``fn()`` runs."""
    from numba.core.runtime import _nrt_python as nrt

    was = nrt.memsys_stats_enabled()
    nrt.memsys_enable_stats()
    try:
        before = nrt.memsys_get_stats_mi_alloc()
        fn()
        return nrt.memsys_get_stats_mi_alloc() - before
    finally:
        if not was:
            nrt.memsys_disable_stats()


def test_the_right_hand_side_and_the_integrators_step_allocate_nothing():
    """The hot paths of a run make no numba allocation: 1 or 400 right-hand sides, a run of
    0.2 s or of 2 s (some 300 steps more) allocate the same (the arrays passed in from Python,
    nothing more)."""
    from numba import njit

    from nhcontrol.fast import bdf

    @njit
    def evaluate(rhs, x, prm, dx, n):
        for k in range(n):
            rhs(0.01 * k, x, prm, dx)

    fl = fast.fast_loop(build("circle", estimator="hgo", t_final=2.0))
    m, prm = fl.module.module, fl.prm
    x, dx = fl.x0.copy(), np.empty(fl.x0.size)
    evaluate(m.rhs, x, prm, dx, 1)
    assert (_allocations(lambda: evaluate(m.rhs, x, prm, dx, 400))
            == _allocations(lambda: evaluate(m.rhs, x, prm, dx, 1)))

    def run(t_final):
        t = np.arange(0.0, t_final + 0.005, 0.01)
        work = bdf.start(m.rhs, prm, fl.x0.copy(), t, 1e-6, 1e-8, 0.01)
        allocated = _allocations(lambda: bdf.advance(m.rhs, m.box, prm, t, 1e-6, 1e-8, 0.01,
                                                     1e3, 10**9, 10**9, *work))
        return allocated, work[1][3]

    (short, steps_short), (long, steps_long) = run(0.2), run(2.0)
    assert steps_long > steps_short + 250 and short == long
