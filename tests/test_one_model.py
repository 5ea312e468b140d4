"""One model for the class: what a run reports comes from the system's own model.

The plant block outputs the true body speeds ``v, omega`` itself, so nothing after the
run assumes the WMR's wheels (``r``, ``L``, ``omega_r``) or its parameter names.
"""

import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid

import nhcontrol
from nhcontrol.blocks.derived import DerivedParameters
from nhcontrol.metrics import metrics
from nhcontrol.montecarlo import _draw

SHORT = dict(t_final=2.0, progress=False)


@pytest.fixture(scope="module", params=["state", "hgo"])
def ddr_study(request):
    return request.param, nhcontrol.montecarlo(3, system="inertial_ddr",
                                               estimator=request.param, workers=1, **SHORT)


def test_monte_carlo_columns_carry_the_systems_own_parameter_names(ddr_study):
    _, res = ddr_study
    spec = nhcontrol.resolve("circle", system="inertial_ddr")
    names = list(spec.nominal.to_params(""))
    assert "m" not in names and "I" not in names  # the WMR's names would be wrong here
    assert list(res.table)[1:1 + len(names) + 1] == [*names, "dist_phase"]
    for i in range(3):
        true, phase = _draw(0, i, 0.2, spec.nominal)
        np.testing.assert_array_equal([res.table[n][i] for n in names], true.array)
        assert res.table["dist_phase"][i] == phase


def test_each_draws_metrics_are_simulates_for_its_parameters(ddr_study):
    """Draw i of montecarlo and simulate with that draw's truth and phase: equal to 1e-9."""
    estimator, res = ddr_study
    spec = nhcontrol.resolve("circle", system="inertial_ddr")
    names = list(spec.nominal.to_params(""))
    for i in range(3):
        true = DerivedParameters(tuple(names), tuple(res.table[n][i] for n in names))
        resp = nhcontrol.simulate("circle", system="inertial_ddr", estimator=estimator,
                                  uncertainty=true, t_final=2.0, dt=0.01,
                                  params={"dist_phase": res.table["dist_phase"][i]})
        want = metrics(resp, transient=1.0)
        got = np.array([res.table[k][i] for k in want])
        np.testing.assert_allclose(got, list(want.values()), rtol=1e-9, atol=1e-9,
                                   equal_nan=True, err_msg=f"draw {i}: {list(want)}")
    if estimator == "state":  # the pass-through is exact: no estimation error at all
        assert np.all(res.table["max_omega_error"] == 0.0)
        assert np.all(res.table["max_v_error"] == 0.0)


def test_body_speeds_integrate_to_the_pose():
    """The plant's v, ω are the pose's rates: ∫ v cos θ, ∫ v sin θ, ∫ ω give x, y, θ back."""
    resp = nhcontrol.simulate("circle", system="inertial_ddr", estimator="state", t_final=1.0,
                              dt=1e-4, rtol=1e-10, atol=1e-12)
    sig = dict(zip(resp.output_labels, resp.outputs))
    t, th, v = resp.time, sig["theta"], sig["v"]
    for pose, rate in (("x", v * np.cos(th)), ("y", v * np.sin(th)), ("theta", sig["omega"])):
        got = sig[pose][0] + cumulative_trapezoid(rate, t, initial=0.0)
        # the trapezoid rule at h = 0.1 ms through the saturated transient: measured 1.2e-7
        np.testing.assert_allclose(got, sig[pose], rtol=0, atol=1e-6, err_msg=pose)


def test_the_records_of_a_renamed_wheel_system_need_no_r_or_l():
    """A response is built from the loop's own outputs (the issue's KeyError: 'r')."""
    spec = nhcontrol.resolve("circle", system="inertial_ddr")
    renamed = {f"plant_{n}" for n in spec.nominal.to_params("")}
    setup = nhcontrol.build(spec)
    plant = next(b for b in setup.loop.syslist if b.name == "plant")
    assert set(plant.params) == renamed
    assert plant.output_labels[-2:] == ["v", "omega"]
