"""The linear analysis of the other systems of the class (the registry's derived systems).

The WMR derived from its matrices must give the closed forms' poles and
margins; a different robot (the inertial drive) must give, with its nominal
plant, the design's poles (feedback linearization makes the closed loop the
same linear system for every member of the class) and, with a mismatch,
poles and margins of its own.
"""

import json

import numpy as np
import pytest

from nhcontrol.analysis import AnalysisConfig, heading_analysis
from nhcontrol.analysis.report import break_margins, closed_loop_poles, observer_section
from nhcontrol.cli import main


def _poles(**kw):
    section, x_op = closed_loop_poles(AnalysisConfig(**kw))
    return np.sort_complex(np.asarray(section["poles"], complex)), section, x_op


def _rel(a, b):
    return float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-12)))


@pytest.mark.parametrize("estimator", ["state", "hgo"])
def test_derived_wmr_poles_equal_the_closed_forms(estimator):
    """+20 %: the operating point moves off the origin, and both routes agree there."""
    closed, _, _ = _poles(estimator=estimator, uncertainty=0.2)
    derived, section, _ = _poles(estimator=estimator, uncertainty=0.2, system="wmr_derived")
    assert section["operating_point"]["found_by"] == "control.find_operating_point"
    assert _rel(derived, closed) < 1e-7


def test_derived_wmr_torque_margins_equal_the_closed_forms():
    margins = {}
    for system in ("wmr", "wmr_derived"):
        cfg = AnalysisConfig(estimator="hgo", uncertainty=0.2, system=system)
        _, x_op = closed_loop_poles(cfg)
        margins[system] = break_margins(cfg, "torque", x_op)["channels"]
    for a, b in zip(margins["wmr"], margins["wmr_derived"]):
        for key in ("gain_margin_upper", "phase_margin", "stability_margin"):
            assert b[key] == pytest.approx(a[key], rel=1e-6), key


def test_nominal_member_of_the_class_has_the_design_poles():
    """Exact feedback linearization: the inertial drive's nominal loop is the WMR's."""
    wmr, _, _ = _poles(estimator="state")
    ddr, section, _ = _poles(estimator="state", system="inertial_ddr")
    assert section["operating_point"]["found_by"] == "origin"
    assert _rel(ddr, wmr) < 1e-7


def test_mismatched_inertial_drive_is_its_own_loop():
    ddr, section, x_op = _poles(estimator="hgo", uncertainty=0.2, system="inertial_ddr")
    wmr, _, _ = _poles(estimator="hgo", uncertainty=0.2)
    assert section["hurwitz"]
    assert _rel(ddr, wmr) > 1e-4  # another robot: the mismatch acts through its own terms
    cfg = AnalysisConfig(estimator="hgo", uncertainty=0.2, system="inertial_ddr")
    ch = break_margins(cfg, "torque", x_op)["channels"]
    for c in ch:  # margins bracketed by re-closing the nonlinear loop, as for the WMR
        assert c["time_domain"]["upper"]["consistent"]


def test_derived_observer_poles_are_the_analytic_ones():
    section = observer_section(AnalysisConfig(estimator="hgo", system="inertial_ddr"), [0.005])
    assert section["max_relative_error"] < 1e-7
    assert section["decoupling"] < 1e-6
    assert section["eps_sweep"][0]["max_relative_error"] < 1e-7


def test_derived_heading_poles_are_the_analytic_roots():
    h = heading_analysis(AnalysisConfig(scenario="posture", estimator="hgo",
                                        system="inertial_ddr"))
    assert h["max_relative_error"] < 1e-6 and h["c2"]["holds"]


def test_refusals_are_one_line():
    with pytest.raises(ValueError, match="cannot take the 'odometry' estimator: it is "
                                         "discrete-time .* it takes: state, hgo, ehgo, sta$"):
        AnalysisConfig(estimator="odometry", system="inertial_ddr")
    with pytest.raises(ValueError, match="unknown system 'nope'"):
        AnalysisConfig(system="nope")


def test_cli_analyze_system(tmp_path, capsys):
    out = tmp_path / "an"
    assert main(["analyze", "--system", "inertial_ddr", "--reference", "posture",
                 "--out", str(out)]) == 0
    report = json.loads((out / "analysis.json").read_text())
    assert report["settings"]["system"] == "inertial_ddr"
    assert "inertial_ddr" in capsys.readouterr().out
