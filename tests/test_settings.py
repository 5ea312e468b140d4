"""The settings pass once (issue #23): one resolver, defaults stated once, presets merged as
mappings with None for "not given"; the records say what ran; one outcome vocabulary."""

import json
import pickle
import re
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import nhcontrol
from nhcontrol import fast
from nhcontrol.blocks import (
    BSMCGains,
    bsmc_controller,
    disturbance_source,
    hgo_estimator,
    reference_generator,
    sensor,
    wmr_plant,
)
from nhcontrol.cli import main
from nhcontrol.exceptions import SimulationError
from nhcontrol.loop import closed_loop
from nhcontrol.metrics import metrics
from nhcontrol.montecarlo import draw_parameters
from nhcontrol.outcomes import LABELS, MESSAGES, Outcome, error, outcome
from nhcontrol.robots import robot
from nhcontrol.spec import LOOP_DEFAULTS, resolve

README = Path(__file__).resolve().parents[1] / "README.md"


# ------------------------------------------------------------------ one resolver

def test_none_is_not_given_and_the_defaults_are_stated_once():
    assert resolve().settings() == resolve(**dict.fromkeys(LOOP_DEFAULTS)).settings()
    spec = resolve()
    assert spec.uncertainty == LOOP_DEFAULTS["uncertainty"]
    assert spec.estimator.name == LOOP_DEFAULTS["estimator"]
    assert spec.noise == LOOP_DEFAULTS["noise"] and spec.seed == LOOP_DEFAULTS["seed"]


def test_a_preset_is_merged_under_what_is_given_even_a_default_value():
    """A value equal to its default is given: it overrides the robot's (it did not before)."""
    name = "turtlebot3_burger"
    preset = robot(name).settings("circle", "state")
    plain = resolve(robot=name)
    assert plain.disturbance != 5.0  # the robot's own, scaled to its motors
    assert resolve(robot=name, disturbance=True).disturbance == 5.0
    assert resolve(robot=name, uncertainty=0.2).uncertainty == 0.2
    assert plain.gains.tau_max == preset["tau_max"]
    # gains by name are merged over the preset's gains, not over the scenario's
    k1 = resolve(robot=name, gains={"k1": 2.0}).gains
    assert k1 == replace(plain.gains, k1=2.0)


def test_gains_and_estimator_gains_by_name():
    spec = resolve(estimator="hgo", gains={"k1": 2.0}, estimator_gains={"h11": 3.0})
    assert spec.gains.k1 == 2.0 and spec.gains.k3 == resolve(estimator="hgo").gains.k3
    assert spec.gains.tau_max == 40.0  # the output-feedback bound still applies
    assert spec.estimator_gains["h11"] == 3.0
    assert spec.estimator_gains["h12"] == resolve(estimator="hgo").estimator_gains["h12"]


def test_simulate_and_montecarlo_take_the_same_settings():
    """A draw of a study given gains, estimator gains and params equals simulate's run of the
    same true parameters and settings (metrics to 1e-9)."""
    settings = dict(estimator="hgo", t_final=3.0, gains={"k1": 3.0},
                    estimator_gains={"h11": 2.5}, tau_max=30.0)
    params = {"bsmc_k4": 18.0}
    res = nhcontrol.montecarlo(2, 0.2, seed=5, workers=1, progress=False, params=params,
                               **settings)
    assert res.summary["settings"]["gains"]["k1"] == 3.0
    assert res.summary["settings"]["gains"]["k4"] == 18.0  # the override, folded in
    assert res.summary["settings"]["tau_max"] == 30.0
    assert res.summary["settings"]["estimator_gains"]["h11"] == 2.5
    assert res.summary["settings"]["params"] == params
    for i in range(2):
        true, phase = draw_parameters(5, i, 0.2)
        resp = nhcontrol.simulate(uncertainty=nhcontrol.WMRParameters(*true),
                                  params={**params, "dist_phase": phase}, **settings)
        mine = metrics(resp, transient=min(5.0, 3.0 / 2))
        for name, value in mine.items():
            assert res.table[name][i] == pytest.approx(value, rel=1e-9, abs=1e-12), name


# ------------------------------------------------------------------ true records

def test_params_overrides_are_in_the_record_and_in_the_values_they_change():
    base = nhcontrol.simulate(estimator="hgo", t_final=2.0)
    over = {"bsmc_k1": 2.0, "hgo_h11": 3.0, "plant_m": 5.0, "dist_phase": 0.5}
    other = nhcontrol.simulate(estimator="hgo", t_final=2.0, params=over)
    assert base.params != other.params
    assert base.params["gains"]["k1"] == 3.5 and other.params["gains"]["k1"] == 2.0
    assert other.params["estimator_gains"]["h11"] == 3.0
    assert other.params["true"]["m"] == 5.0 and base.params["true"]["m"] != 5.0
    assert other.params["params"] == over and base.params["params"] == {}
    # the rest is the same record
    same = {k for k in base.params if k not in ("gains", "estimator_gains", "true", "params",
                                                "fast_counts", "versions")}
    assert {k: base.params[k] for k in same} == {k: other.params[k] for k in same}


def _hand_wired(p, gains):
    true, nominal = nhcontrol.WMRParameters(**p["true"]), nhcontrol.WMRParameters(**p["nominal"])
    loop = closed_loop(plant=wmr_plant(true), reference=reference_generator(p["reference"]),
                       controller=bsmc_controller(gains, nominal),
                       estimator=hgo_estimator(**p["estimator_gains"], p0=nominal,
                                               xhat0=p["xhat0"]),
                       disturbance=disturbance_source(amplitude=p["disturbance"]),
                       sensor=sensor())
    return loop, nhcontrol.initial_state(loop, plant=[*p["x0"], 0.0, 0.0])


def test_a_hand_wired_loop_with_the_reported_settings_is_simulates_run():
    resp = nhcontrol.simulate("circle", estimator="hgo")
    p = resp.params
    assert p["tau_max"] == 40.0 == p["gains"]["tau_max"]  # the bound simulate added, reported
    runs = {}
    for name, gains in (("reported", BSMCGains(**p["gains"])),
                        ("no bound", BSMCGains(**{**p["gains"], "tau_max": np.inf}))):
        loop, x0 = _hand_wired(p, gains)
        states, status, *_ = fast.integrate(fast.fast_loop(SimpleNamespace(loop=loop, x0=x0)),
                                            resp.time)
        assert status == 0
        runs[name] = np.hypot(*(states.T[:2] - resp.states[:2])).max()
    assert runs["reported"] <= 1e-9
    assert runs["no bound"] > 0.01  # the 40 N m bound is what the factory lacked


def test_the_readmes_hand_wired_example_runs_as_written(capsys):
    text = README.read_text()
    blocks = [b for b in re.findall(r"```python\n(.*?)```", text, flags=re.S)
              if "closed_loop(" in b]
    assert len(blocks) == 1 and "tau_max=40.0" in blocks[0]
    code = blocks[0].replace("t_final=10.0", "t_final=2.0")  # a shorter run, the same loop
    exec(compile(code, str(README), "exec"), {"__name__": "__main__"})  # noqa: S102
    tau, diff = capsys.readouterr().out.split()
    assert float(tau) == 40.0 and float(diff) <= 1e-9


# ------------------------------------------------------------------ outcomes

def test_the_integrators_codes_are_the_outcomes_first_members():
    assert [int(o) for o in Outcome][:7] == list(range(7))
    assert outcome(2.0) is Outcome.LEFT_BOX and outcome(np.int64(3)) is Outcome.NAN
    assert set(LABELS) == set(MESSAGES) == set(Outcome)
    err = error(Outcome.LEFT_BOX, 1.25, 30.0, [1.0, 2.0], ["a", "b"], bound=7.0)
    assert str(err) == ("run diverged at t = 1.25 s of 30 s: position left the 7 m box; "
                        "state a=1, b=2")
    again = pickle.loads(pickle.dumps(err))  # through a process worker
    assert (again.outcome, again.t, list(again.state)) == (Outcome.LEFT_BOX, 1.25, [1.0, 2.0])


@pytest.mark.parametrize("method, sample_time", [("fast", None), ("LSODA", None),
                                                 ("fast", 1e-3), ("LSODA", 1e-3)])
def test_every_path_says_why_when_and_where_a_run_stopped(method, sample_time):
    with pytest.raises(SimulationError) as info:
        nhcontrol.simulate(estimator="hgo", t_final=1.0, bound=0.701, method=method,
                           sample_time=sample_time)
    e = info.value
    assert e.outcome is Outcome.LEFT_BOX
    assert 0 < e.t < 0.2 and e.state is not None
    assert np.max(np.abs(e.state[:2])) <= 0.701 + 0.05  # near the box, where it left it
    assert f"at t = {e.t:.4g} s" in str(e)


def test_a_draw_without_kernels_gets_its_outcome_from_the_error_not_its_words(monkeypatch):
    """python-control's draws: status from SimulationError.outcome."""
    import sys
    mc = sys.modules["nhcontrol.montecarlo"]

    def no_kernels(*args, **kwargs):
        raise nhcontrol.KernelError("no kernels here")

    monkeypatch.setattr(mc, "fast_loop", no_kernels)
    res = nhcontrol.montecarlo(2, t_final=1.0, bound=0.701, workers=1, progress=False)
    assert res.summary["settings"]["method"] == "LSODA"
    np.testing.assert_array_equal(res.table["status"], [Outcome.LEFT_BOX] * 2)
    assert np.all(res.table["t_stop"] < 0.2)
    assert res.summary["outcomes"][Outcome.LEFT_BOX.label] == 2


# ------------------------------------------------------------------ command line

def test_gains_from_a_file_and_by_name_reach_the_record(tmp_path):
    gains = tmp_path / "gains.json"
    gains.write_text(json.dumps({"k1": 2.5, "k3": 4.5, "tau_max": None}))
    out = tmp_path / "sim"
    assert main(["simulate", "--estimator", "hgo", "--t-final", "1", "--gains", str(gains),
                 "--gain", "k3=5", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    settings = summary["settings"]
    assert settings["gains"]["k1"] == 2.5 and settings["gains"]["k3"] == 5.0
    assert settings["tau_max"] == 40.0  # null: not given
    # the record's gains, as a file, give montecarlo the same gains
    again = tmp_path / "again.json"
    again.write_text(json.dumps(settings["gains"]))
    mc = tmp_path / "mc"
    assert main(["montecarlo", "--n", "2", "--t-final", "1", "--workers", "1",
                 "--no-progress", "--gains", str(again), "--out", str(mc)]) == 0
    assert json.loads((mc / "summary.json").read_text())["settings"]["gains"] == \
        settings["gains"]
    # and --from replays the run with them
    rerun = tmp_path / "rerun"
    assert main(["simulate", "--from", str(out / "summary.json"), "--out", str(rerun)]) == 0
    assert json.loads((rerun / "summary.json").read_text())["settings"]["gains"] == \
        settings["gains"]
