"""``nhcontrol.tune`` and ``nhcontrol tune``: the robust gain design of issue 25.

Small studies on short runs (the posture manoeuvre for 2 s, a few draws), each checking
something that can fail: the cost against percentiles computed independently from a
``montecarlo`` run on the same draws, a rejection against the condition computed by hand,
the Pareto front against dominance, a resumed study against the uninterrupted one.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import nhcontrol
from nhcontrol.blocks.bsmc import BSMCGains, c2_margin
from nhcontrol.cli import main

ROOT = Path(__file__).resolve().parents[1]
#: A cheap loop: the posture manoeuvre for 2 s under state feedback, 3 draws, one thread.
QUICK = ["--reference", "posture", "--t-final", "2", "--draws", "3", "--workers", "1",
         "--no-progress"]
QUICK_API = dict(t_final=2.0, draws=3, workers=1, progress=False)


def _rows(path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _study(out, name="nhcontrol-tune"):
    import optuna
    return optuna.load_study(study_name=name, storage=f"sqlite:///{out}/study.db")


def _trials(out, name="nhcontrol-tune"):
    """(number, state, params, values) of every stored trial: what must not be lost."""
    return [(t.number, t.state.name, dict(t.params), t.values)
            for t in _study(out, name).get_trials()]


def _cli(args, env=None, **kwargs):
    """``python -m nhcontrol`` in a subprocess (this worktree's package)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), **(env or {}))
    return subprocess.run([sys.executable, "-m", "nhcontrol", *args], env=env,
                          capture_output=True, text=True, timeout=600, **kwargs)


def _sigint_default():
    signal.signal(signal.SIGINT, signal.SIG_DFL)


# ------------------------------------------------------------------ end to end

def test_a_small_study_end_to_end(tmp_path):
    out = tmp_path / "tune"
    res = nhcontrol.tune("posture", trials=5, out=out, space={"k1": (1.0, 6.0),
                                                              "gamma1": (4.0, 40.0)},
                         **QUICK_API)
    for name in ("best_gains.json", "trials.csv", "summary.json", "report.md", "history.png",
                 "importance.png", "study.db"):
        assert (out / name).is_file(), name
    rows = _rows(out / "trials.csv")
    assert [int(r["number"]) for r in rows] == [0, 1, 2, 3, 4]
    assert rows[0]["baseline"] == "1"  # the first trial is the paper's posture gains
    assert float(rows[0]["k1"]) == 2.5 and float(rows[0]["gamma1"]) == 12.0
    s = json.loads((out / "summary.json").read_text())
    assert s["trials"]["finished"] == 5 and s["study"]["sampler"] == "tpe"
    costs = sorted((float(r["cost"]), int(r["number"])) for r in rows
                   if r["state"] == "COMPLETE")
    # the best: of the 5 trials of least cost, the one of least cost on the recheck's draws
    rc = s["recheck"]
    assert [c["trial"] for c in rc["candidates"]] == [n for _, n in costs[:5]]
    assert rc["seed"] == 2 and rc["noise_seed"] == 2  # neither the tuning's nor held-out's
    assert s["best"]["trial"] == min(rc["candidates"], key=lambda c: c["recheck_cost"])["trial"]
    ev = s["evaluation"]
    assert ev["tuning"]["best"]["cost"] == s["best"]["values"][0] == \
        float(rows[s["best"]["trial"]]["cost"])
    assert ev["tuning"]["baseline"]["cost"] == float(rows[0]["cost"])  # trial 0: the baseline
    assert ev["held_out"]["seed"] == 1 and ev["held_out"]["noise_seed"] == 1
    best = json.loads((out / "best_gains.json").read_text())
    assert best["gains"]["k1"] == s["best"]["params"]["k1"]
    assert best["gains"]["k3"] == 8.0  # not tuned: the baseline's
    assert best["estimator_gains"] is None and best["estimator"] == "state"
    assert best["gains"]["tau_max"] is None  # no bound (inf): null, "not given"
    assert res.best_gains["gains"] == {**best["gains"], "tau_max": float("inf")}
    report = (out / "report.md").read_text()
    assert "| held-out (seed 1, 3) | best |" in report


def test_the_cost_is_the_percentile_of_a_montecarlo_run_on_the_same_draws(tmp_path):
    """The best trial's cost, rebuilt from ``nhcontrol montecarlo --gains best_gains.json``
    with the same seed and draws: np.percentile of its draws.csv columns."""
    out, mc = tmp_path / "tune", tmp_path / "mc"
    args = ["--reference", "posture", "--t-final", "4", "--workers", "1", "--no-progress"]
    assert main(["tune", *args, "--trials", "4", "--draws", "5", "--seed", "3",
                 "--estimator", "hgo", "--tune", "k1=1:6", "--tune", "eps",
                 "--error", "max_position_error", "--percentile", "90",
                 "--weight", "chattering=1e-5", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert main(["montecarlo", *args, "--estimator", "hgo", "--n", "5", "--seed", "3",
                 "--gains", str(out / "best_gains.json"), "--out", str(mc)]) == 0
    draws = _rows(mc / "draws.csv")
    err = np.percentile([float(d["max_position_error"]) for d in draws], 90)
    chat = np.percentile([float(d["chattering"]) for d in draws], 90)
    best = s["evaluation"]["tuning"]["best"]
    assert best["error"] == pytest.approx(err, rel=1e-12)
    assert best["chattering"] == pytest.approx(chat, rel=1e-12)
    assert s["best"]["values"][0] == pytest.approx(err + 1e-5 * chat, rel=1e-12)
    ran = json.loads((mc / "summary.json").read_text())["settings"]
    assert ran["estimator_gains"]["eps1"] == s["best"]["params"]["eps"]


def test_with_noise_each_draw_has_its_own_noise_seed():
    """Draw i of a noisy loop is the draw of the same parameters and phase with the noise
    seed noise_seed_of(noise seed, i): montecarlo(noise_per_draw=True)'s draws; with
    noise_per_draw=False every draw has the noise seed's one sequence, as montecarlo's."""
    from nhcontrol.montecarlo import noise_seed_of
    from nhcontrol.tuning import evaluate

    spec = nhcontrol.resolve("posture", estimator="hgo", noise=1e-3, t_final=2.0,
                             uncertainty=0.0)
    own = evaluate(spec, 3, seed=2, uncertainty=0.2)
    shared = evaluate(spec, 3, seed=2, uncertainty=0.2, noise_per_draw=False)
    assert not np.array_equal(own.table["chattering"], shared.table["chattering"])
    for i in range(3):
        alone = evaluate(spec.replace(seed=noise_seed_of(0, i)), 3, seed=2, uncertainty=0.2,
                         noise_per_draw=False)
        assert own.table["chattering"][i] == alone.table["chattering"][i]
    kwargs = dict(seed=2, noise=1e-3, t_final=2.0, workers=1, progress=False)
    mc = nhcontrol.montecarlo(3, 0.2, "posture", "hgo", noise_per_draw=True, **kwargs)
    assert np.array_equal(own.table["chattering"], mc.table["chattering"])
    one = nhcontrol.montecarlo(3, 0.2, "posture", "hgo", **kwargs)
    assert np.array_equal(shared.table["final_position_error"],
                          one.table["final_position_error"])


def test_best_gains_round_trip_through_simulate_and_montecarlo(tmp_path):
    out = tmp_path / "tune"
    assert main(["tune", *QUICK, "--estimator", "hgo", "--trials", "3", "--tune", "k1",
                 "--tune", "h11=1:10", "--out", str(out)]) == 0
    best = json.loads((out / "best_gains.json").read_text())
    sim = tmp_path / "sim"
    assert main(["simulate", "--reference", "posture", "--estimator", "hgo", "--t-final", "2",
                 "--gains", str(out / "best_gains.json"), "--out", str(sim)]) == 0
    ran = json.loads((sim / "summary.json").read_text())
    assert ran["settings"]["gains"] == best["gains"]
    assert ran["settings"]["estimator_gains"] == best["estimator_gains"]
    again = tmp_path / "again"  # the record re-runs with the tuned gains
    assert main(["simulate", "--from", str(sim / "summary.json"), "--out", str(again)]) == 0
    assert json.loads((again / "summary.json").read_text())["metrics"] == ran["metrics"]
    mc = tmp_path / "mc"
    assert main(["montecarlo", "--reference", "posture", "--estimator", "hgo", "--t-final",
                 "2", "--n", "2", "--no-progress", "--gains", str(out / "best_gains.json"),
                 "--out", str(mc)]) == 0
    assert json.loads((mc / "summary.json").read_text())["settings"]["estimator_gains"] == \
        best["estimator_gains"]


def test_a_gains_file_tuned_for_another_estimator_is_one_line(tmp_path, capsys):
    path = tmp_path / "best_gains.json"
    path.write_text(json.dumps({"gains": {"k1": 3.0}, "estimator_gains": {"h11": 3.0},
                                "controller": "bsmc", "estimator": "hgo"}))
    code = main(["simulate", "--estimator", "ehgo", "--t-final", "1", "--gains", str(path),
                 "--out", str(tmp_path / "sim")])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "tuned for the 'hgo' estimator" in err and not (tmp_path / "sim").exists()


def test_the_progress_bar_shows_trials_best_and_rejections(capsys):
    nhcontrol.tune("posture", trials=3, draws=2, t_final=2.0, workers=1, progress=True,
                   space={"k1": (1.0, 6.0)})
    err = capsys.readouterr().err
    assert "tune" in err and "3/3" in err and "rejected 0" in err and "best " in err


# ----------------------------------------------------------------- constraints

def test_a_c2_violation_is_rejected_by_name_before_any_draw(tmp_path):
    """γ1/μ1 small enough that the heading loop's slope band meets [k1 − 2, k1 + 2]: C2
    fails, and exactly the trials whose gains fail it by c2_margin are rejected as C2."""
    res = nhcontrol.tune("posture", trials=8, space={"gamma1": (0.05, 20.0)}, **QUICK_API)
    rejected = 0
    for row in res.trials:
        gains = BSMCGains.posture(gamma1=row["gamma1"])
        if c2_margin(gains) > 0:
            assert row["state"] == "COMPLETE", row
        else:
            rejected += 1
            assert (row["state"], row["rejected_by"]) == ("PRUNED", "C2"), row
            assert "condition C2 violated" in row["reason"]
            assert row["seconds"] < 0.5 and np.isnan(row["error"])  # no draw ran
    assert rejected >= 1
    assert res.summary["trials"]["rejections"] == {"C2": rejected}


def test_an_observer_that_is_not_hurwitz_is_rejected_and_no_best_is_claimed(tmp_path,
                                                                               capsys):
    """The extended HGO's cubic s³ + a11 s² + a12 s + a13 with a13 > a11 a12 everywhere in
    the bounds: every trial rejected, observer_hurwitz; no best_gains.json, exit 1."""
    out = tmp_path / "tune"
    spec = nhcontrol.resolve("posture", estimator="ehgo")
    g = spec.estimator_gains
    low = 1.5 * g["a11"] * g["a12"]
    code = main(["tune", *QUICK, "--estimator", "ehgo", "--trials", "3", "--tune",
                 f"a13={low}:{10 * low}", "--out", str(out)])
    assert code == 1
    assert "no trial met every constraint" in capsys.readouterr().err
    rows = _rows(out / "trials.csv")
    assert [(r["state"], r["rejected_by"]) for r in rows] == [("PRUNED", "observer_hurwitz")] * 3
    assert all(float(r["a13"]) > g["a11"] * g["a12"] for r in rows)
    assert not (out / "best_gains.json").exists()
    assert json.loads((out / "summary.json").read_text())["best"] is None


def test_a_peak_torque_bound_rejects_after_the_draws(tmp_path):
    """State feedback has no torque bound: a 15 N m limit on the largest command rejects
    the trials whose draws exceed it, and every accepted one stays within it."""
    res = nhcontrol.tune("posture", trials=6, space={"k1": (0.5, 10.0)},
                         constraints={"max_peak_torque": 15.0}, **QUICK_API)
    states = {r["state"] for r in res.trials}
    assert states <= {"COMPLETE", "PRUNED"}
    for row in res.trials:
        if row["state"] == "PRUNED":
            assert row["rejected_by"] == "peak_torque" and row["max_peak_torque"] > 15.0
        else:
            assert row["max_peak_torque"] <= 15.0
    assert res.summary["trials"]["rejections"].get("peak_torque", 0) >= 1


def test_motor_limits_reject_commands_the_motors_cannot_follow():
    """The Burger's motors: a candidate whose command asks more current or voltage of a
    wheel's motor than i_max, V_max at more than the allowed fraction of the samples is
    rejected. Random search samples the same gains whatever the outcomes, so two studies
    that differ by the allowance alone must reject exactly the trials over each."""
    kwargs = dict(robot="turtlebot3_burger", trials=5, draws=2, t_final=2.0, workers=1,
                  progress=False, sampler="random", space={"k1": (0.3, 3.0)})
    strict = nhcontrol.tune("posture", **kwargs)
    assert strict.summary["constraints"]["motor"] is True
    p = nhcontrol.resolve("posture", robot="turtlebot3_burger").actuator_params
    fractions = []
    for row in strict.trials:
        over = row["current_saturation"] > 0 or row["voltage_saturation"] > 0
        assert (row["state"] == "PRUNED") == over, row
        if row["rejected_by"] == "motor_voltage":
            assert row["max_voltage_demand"] > p["V_max"]
        if row["state"] == "COMPLETE":
            assert row["max_current_demand"] <= p["i_max"] * (1 + 1e-9)
        fractions.append(max(row["current_saturation"], row["voltage_saturation"]))
    allowed = float(np.median(fractions))
    loose = nhcontrol.tune("posture", constraints={"motor_saturation": allowed}, **kwargs)
    for a, b, f in zip(strict.trials, loose.trials, fractions):
        assert a["k1"] == b["k1"]
        assert (b["state"] == "PRUNED") == (f > allowed), (b, f, allowed)


def test_margins_asked_where_the_analysis_does_not_apply_are_one_line(capsys):
    code = main(["tune", *QUICK, "--trials", "2", "--min-gain-margin", "2",
                 "--out", "/tmp/never-written-tune"])
    err = capsys.readouterr().err
    assert code == 2 and "min_gain_margin cannot apply" in err and "circle" in err
    assert not Path("/tmp/never-written-tune").exists()


@pytest.mark.slow
def test_the_sample_time_constraint_uses_the_analysis(tmp_path):
    """The circle sampled at 1 ms under the HGO: its largest stable sample time is set by
    the position loop's sliding slope γ2/μ2 (1.9 ms at the paper's 1000 1/s); a thinner
    boundary layer puts it below 1.5 ms. Those trials are rejected as sample_time, and the
    figure each trial records lies on the side its state says."""
    res = nhcontrol.tune("circle", estimator="hgo", sample_time=1e-3, trials=6, draws=2,
                         t_final=1.0, workers=1, progress=False, space={"mu2": (0.01, 0.12)})
    study_trials = res.study.get_trials()
    assert any(t.state.name == "PRUNED" for t in study_trials)
    for t in study_trials:
        ts = t.user_attrs["figures"]["max_sample_time"]
        if t.user_attrs.get("rejected_by") == "sample_time":
            assert ts < 1.5e-3
        else:
            assert ts >= 1.5e-3


def test_a_trial_that_raises_is_recorded_failed_and_the_study_goes_on(monkeypatch):
    from nhcontrol.tuning import study as st

    real, calls = st.robust_cost, []

    def flaky(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("a bug in trial 1")
        return real(*args, **kwargs)

    monkeypatch.setattr(st, "robust_cost", flaky)
    res = nhcontrol.tune("posture", trials=4, space={"k1": (1.0, 6.0)}, **QUICK_API)
    states = [(r["state"], r["rejected_by"]) for r in res.trials]
    assert states[1] == ("FAIL", "error") and "RuntimeError: a bug in trial 1" in \
        res.trials[1]["reason"]
    assert states.count(("COMPLETE", "")) == 3  # this run's budget: 4 trials, one failed
    assert res.summary["trials"]["failed"] == 1 and res.summary["trials"]["finished"] == 3


# ------------------------------------------------------------- multi-objective

def test_error_against_chattering_gives_a_pareto_front(tmp_path):
    out = tmp_path / "tune"
    assert main(["tune", *QUICK, "--trials", "8", "--objectives", "error,chattering",
                 "--tune", "k1", "--tune", "mu1", "--out", str(out)]) == 0
    assert (out / "pareto.png").is_file()
    front = _rows(out / "pareto.csv")
    done = [r for r in _rows(out / "trials.csv") if r["state"] == "COMPLETE"]
    points = np.array([[float(r["error"]), float(r["chattering"])] for r in done])
    for r in front:
        p = np.array([float(r["error"]), float(r["chattering"])])
        dominated = np.all(points <= p, axis=1) & np.any(points < p, axis=1)
        assert not dominated.any(), r
    for r in done:  # and every non-dominated trial is on it
        p = np.array([float(r["error"]), float(r["chattering"])])
        if not (np.all(points <= p, axis=1) & np.any(points < p, axis=1)).any():
            assert r["number"] in {f["number"] for f in front}
    s = json.loads((out / "summary.json").read_text())
    assert s["study"]["sampler"] == "nsga2" and s["study"]["objectives"] == ["error",
                                                                            "chattering"]


# ------------------------------------------------------------ reproducibility

def test_the_same_seed_and_trials_give_the_same_best_gains():
    space = {"k1": (1.0, 6.0), "k3": (2.0, 20.0), "mu1": (0.02, 0.5)}
    a = nhcontrol.tune("posture", trials=12, seed=5, space=space, **QUICK_API)
    b = nhcontrol.tune("posture", trials=12, seed=5, space=space, **QUICK_API)
    c = nhcontrol.tune("posture", trials=12, seed=6, space=space, **QUICK_API)
    assert a.summary["best"]["params"] == b.summary["best"]["params"]
    assert [r["cost"] for r in a.trials] == [r["cost"] for r in b.trials]
    assert [r["k1"] for r in a.trials][1:] != [r["k1"] for r in c.trials][1:]


def test_a_user_system_registered_in_this_file_is_tuned_end_to_end(tmp_path):
    """A WMR of another build, registered only here: its own nominal parameters (a heavier,
    wider robot), the WMR's plant and model; tuned, validated, and its gains re-run."""
    from dataclasses import replace

    from nhcontrol.registry import SYSTEMS

    wmr = SYSTEMS["wmr"]
    heavy = nhcontrol.WMRParameters(m=9.0, I=0.5, L=0.25)
    nhcontrol.register_system(replace(wmr, name="heavy_test_robot", nominal=lambda: heavy,
                                      help="a heavier, wider WMR (tests/test_tune.py)"),
                              replace=True)
    try:
        out = tmp_path / "tune"
        res = nhcontrol.tune("posture", system="heavy_test_robot", trials=5, out=out,
                             space={"k1": (1.0, 6.0), "gamma1": (4.0, 40.0)}, recheck=0,
                             **QUICK_API)
        assert res.summary["settings"]["loop"]["system"] == "heavy_test_robot"
        assert res.summary["settings"]["loop"]["nominal"]["m"] == 9.0
        ev = res.summary["evaluation"]
        assert ev["tuning"]["best"]["cost"] <= ev["tuning"]["baseline"]["cost"]
        again = nhcontrol.simulate("posture", system="heavy_test_robot", t_final=2.0,
                                   gains=res.best_gains["gains"])
        assert again.params["gains"] == res.best_gains["gains"]
    finally:
        SYSTEMS._entries.pop("heavy_test_robot", None)


@pytest.mark.slow
def test_the_draws_run_on_any_executor_with_the_same_costs():
    """Threads, processes and a dask cluster run each trial's draws; the study is the same."""
    from concurrent.futures import ProcessPoolExecutor

    kwargs = dict(trials=4, draws=4, t_final=2.0, progress=False, space={"k1": (1.0, 6.0)})
    serial = nhcontrol.tune("posture", workers=1, **kwargs)
    threads = nhcontrol.tune("posture", workers=2, **kwargs)
    with ProcessPoolExecutor(2) as pool:
        procs = nhcontrol.tune("posture", executor=pool, **kwargs)
    costs = [r["cost"] for r in serial.trials]
    assert [r["cost"] for r in threads.trials] == costs
    assert [r["cost"] for r in procs.trials] == costs
    distributed = pytest.importorskip("dask.distributed")
    with distributed.Client(distributed.LocalCluster(n_workers=2, threads_per_worker=1,
                                                     processes=True, dashboard_address=None)
                            ) as client:
        dask = nhcontrol.tune("posture", executor=client.get_executor(), **kwargs)
    assert [r["cost"] for r in dask.trials] == costs


def test_a_worker_killed_under_a_trial_costs_its_chunk_not_the_trial(monkeypatch):
    """The tuner runs its draws on montecarlo's runner: a chunk whose worker dies twice is
    recorded lost (so the cost is NaN and the trial is rejected by name), the other draws
    are those of a run without the fault."""
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    from nhcontrol.outcomes import Outcome
    from nhcontrol.tuning import evaluate

    spec = nhcontrol.resolve("posture", t_final=2.0)
    here = evaluate(spec, 6, seed=11, uncertainty=0.2)
    monkeypatch.setenv("NHCONTROL_FAULT", "SIGKILL@montecarlo:chunk:0")  # in every process
    with ProcessPoolExecutor(max_workers=2, mp_context=get_context("fork")) as pool:
        killed = evaluate(spec, 6, seed=11, uncertainty=0.2, executor=pool)
    np.testing.assert_array_equal(killed.table["status"], [Outcome.LOST] * 2 + [Outcome.OK] * 4)
    for name in here.table:
        np.testing.assert_array_equal(killed.table[name][2:], here.table[name][2:], err_msg=name)
    assert killed.failed == 2 and all("worker died" in c for c in killed.causes)
    assert np.isnan(killed.percentile("final_position_error", 95))


@pytest.mark.slow
def test_a_derived_system_defined_here_is_tuned_end_to_end():
    """The issue's user system (the body drive that test_user_system.py defines from its
    J, S, Q, M, V, B only): with the paper's posture gains its draws stall or fail;
    tuning γ1 and μ1 gives gains that finish every held-out draw, closer to the goal."""
    from test_user_system import body_drive

    from nhcontrol.blocks.derived import derived_system
    from nhcontrol.registry import SYSTEMS

    nhcontrol.register_system(derived_system("tune_test_drive", body_drive,
                                             ofb_tau_max=20.0), replace=True)
    try:
        res = nhcontrol.tune("posture", system="tune_test_drive", trials=12, draws=3,
                             t_final=10.0, workers=2, progress=False,
                             space={"gamma1": (5.0, 200.0), "mu1": (0.005, 0.2)})
        ev = res.summary["evaluation"]["held_out"]
        assert ev["best"]["failed_draws"] == 0
        base = ev["baseline"]
        assert base["failed_draws"] > 0 or ev["best"]["error"] < base["error"]
        assert res.best_gains["system"] == "tune_test_drive"
    finally:
        SYSTEMS._entries.pop("tune_test_drive", None)


# ------------------------------------------------------ storage, resume, workers

def test_a_second_run_completes_the_study_and_a_larger_n_adds(tmp_path):
    out = tmp_path / "tune"
    args = ["tune", *QUICK, "--tune", "k1", "--out", str(out)]
    assert main([*args, "--trials", "3"]) == 0
    first = _trials(out)
    assert main([*args, "--trials", "3"]) == 0  # nothing left to do
    assert _trials(out) == first
    assert main([*args, "--trials", "5"]) == 0
    now = _trials(out)
    assert now[:3] == first and len(now) == 5
    assert len(_rows(out / "trials.csv")) == 5


@pytest.mark.slow
def test_a_killed_study_resumes_to_n_losing_no_trial_and_as_if_never_killed(tmp_path):
    """SIGKILL while trial 3 runs, then the same command: the three finished trials are kept,
    the killed one is recorded failed (its worker is gone), the study reaches N, and its
    finished trials are those of a study never interrupted (the sampler is seeded by the
    count of finished trials)."""
    args = ["tune", *QUICK, "--trials", "6", "--tune", "k1", "--tune", "mu1"]
    ref = tmp_path / "ref"
    assert _cli([*args, "--out", str(ref)]).returncode == 0
    out = tmp_path / "killed"
    killed = _cli([*args, "--out", str(out)], env={"NHCONTROL_FAULT": "SIGKILL@tune:trial#4"})
    assert killed.returncode == -signal.SIGKILL
    before = _trials(out)
    assert [s for _, s, _, _ in before] == ["COMPLETE"] * 3 + ["RUNNING"]
    again = _cli([*args, "--out", str(out)])
    assert again.returncode == 0, again.stderr
    after = _trials(out)
    assert after[:3] == before[:3]
    assert after[3][1] == "FAIL"
    rows = _rows(out / "trials.csv")
    assert rows[3]["rejected_by"] == "interrupted" and "is gone" in rows[3]["reason"]
    finished = [t for t in after if t[1] in ("COMPLETE", "PRUNED")]
    assert len(finished) == 6
    reference = [t for t in _trials(ref) if t[1] in ("COMPLETE", "PRUNED")]
    assert [(p, v) for _, _, p, v in finished] == [(p, v) for _, _, p, v in reference]


def test_ctrl_c_loses_no_finished_trial(tmp_path):
    out = tmp_path / "tune"
    args = ["tune", *QUICK, "--trials", "5", "--tune", "k1", "--out", str(out)]
    proc = _cli(args, env={"NHCONTROL_FAULT": "SIGINT@tune:trial#3"},
                preexec_fn=_sigint_default)
    assert proc.returncode == 130, proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == "nhcontrol tune: interrupted"
    kept = _trials(out)
    assert [s for _, s, _, _ in kept] == ["COMPLETE", "COMPLETE", "FAIL"]
    assert not (out / "trials.csv").exists()  # the result set was not committed
    assert main(args) == 0
    after = _trials(out)
    assert after[:2] == kept[:2] and len([t for t in after if t[1] == "COMPLETE"]) == 5
    assert _rows(out / "trials.csv")[2]["rejected_by"] == "interrupted"


@pytest.mark.slow
def test_two_processes_share_one_sqlite_study(tmp_path):
    """Worker A stops itself (SIGSTOP) with its second trial under way; worker B starts on
    the same SQLite file; A continues once B has finished two trials, and both run side by
    side to the total. Every trial is stored once, none failed, both workers contributed."""
    db = tmp_path / "shared.db"
    common = ["tune", *QUICK, "--trials", "12", "--tune", "k1", "--tune", "mu1",
              "--storage", f"sqlite:///{db}", "--study", "shared"]
    env = dict(os.environ, PYTHONPATH=str(ROOT), NHCONTROL_FAULT="SIGSTOP@tune:trial#2")
    a = subprocess.Popen([sys.executable, "-m", "nhcontrol", *common, "--out",
                          str(tmp_path / "a")], env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    import optuna

    def stored():
        try:
            return optuna.load_study(study_name="shared",
                                     storage=f"sqlite:///{db}").get_trials()
        except Exception:  # noqa: BLE001 - not created yet
            return []

    def wait(cond, what, timeout=240):
        end = time.monotonic() + timeout
        while not cond():
            assert time.monotonic() < end, what
            time.sleep(0.2)

    try:
        wait(lambda: any(t.state.name == "RUNNING" for t in stored()), "A never started")
        wait(lambda: open(f"/proc/{a.pid}/stat").read().split()[2] == "T", "A never stopped")
        env_b = dict(os.environ, PYTHONPATH=str(ROOT))
        b = subprocess.Popen([sys.executable, "-m", "nhcontrol", *common, "--out",
                              str(tmp_path / "b")], env=env_b, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
        wait(lambda: sum(t.state.name == "COMPLETE" for t in stored()) >= 3, "B never ran")
        os.kill(a.pid, signal.SIGCONT)
        _, err_b = b.communicate(timeout=300)
        _, err_a = a.communicate(timeout=300)
    finally:
        for p in (a,):
            if p.poll() is None:
                os.kill(p.pid, signal.SIGCONT)
                p.kill()
    assert a.returncode == 0, err_a
    assert b.returncode == 0, err_b
    trials = stored()
    states = [t.state.name for t in trials]
    assert "FAIL" not in states and "RUNNING" not in states
    assert 12 <= len(trials) <= 13  # one more at most: the trial A had under way
    assert len({t.number for t in trials}) == len(trials)
    workers = {t.user_attrs["worker"] for t in trials}
    assert workers == {w for w in workers} and len(workers) == 2
    assert all(sum(t.user_attrs["worker"] == w for t in trials) >= 2 for w in workers)


# ------------------------------------------------------------------ bad input

BAD = [
    (["--tune", "k1=5:1"], "lower bound 5.0 is not below the upper 1.0"),
    (["--weight", "effort=-1"], "cost weight effort must be a finite number >= 0"),
    (["--weight", "chattering=nan"], "cost weight chattering must be a finite number >= 0"),
    (["--trials", "0"], "trials must be a whole number of trials >= 1"),
    (["--draws", "4"], "was made with other settings: draws (stored 3, now 4)"),
    (["--percentile", "90"], "percentile (stored 95.0, now 90.0)"),
    (["--tune", "k1=0.5:8"], "space.k1.high (stored 25.0, now 8.0)"),
    (["--storage", "sqlite:////nonexistent-folder/x/study.db"], "does not exist"),
    (["--storage", "nonsense://"], "cannot open storage"),
    (["--tune", "k9"], "unknown gain 'k9'"),
    (["--objectives", "error,bogus"], "objectives must be distinct names"),
]


@pytest.fixture(scope="module")
def stored_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("stored") / "tune"
    assert main(["tune", *QUICK, "--trials", "2", "--tune", "k1", "--out", str(out)]) == 0
    return out


def _snapshot(out):
    """The result set's files. The database is compared by its trials instead: its bytes,
    and SQLite's -wal and -shm files, which exist while any connection (this test's own
    reader included) is open, change without any trial changing."""
    return {p.name: p.read_bytes() for p in sorted(out.iterdir()) if p.is_file()
            and not p.name.startswith("study.db")}


@pytest.mark.parametrize("extra, message", BAD, ids=[" ".join(b[0]) for b in BAD])
def test_bad_input_is_one_line_exit_2_and_the_study_is_intact(stored_study, extra, message,
                                                              capsys):
    before, files = _trials(stored_study), _snapshot(stored_study)
    argv = ["tune", *QUICK, "--trials", "2", "--tune", "k1", "--out", str(stored_study)]
    for k in range(0, len(extra), 2):  # the bad option replaces the good one
        if extra[k] in argv:
            i = argv.index(extra[k])
            del argv[i:i + 2]
    code = main([*argv, *extra])
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and message in err, err
    assert _trials(stored_study) == before
    assert _snapshot(stored_study) == files


def _motor_by_hand(outputs, p):
    """The motor columns' closed form from a draw's outputs (an ``extra_columns`` hook):
    i = τ / (η N kt), V* = |R sat_imax(i) + ke N ϖ|, per wheel, the larger of the two."""
    from nhcontrol.tuning.cost import MOTOR_COLUMNS
    per_wheel = []
    for side in "rl":
        i = outputs[f"tau_{side}"] / (p["eta"] * p["N"] * p["kt"])
        volts = np.abs(p["R"] * np.clip(i, -p["i_max"], p["i_max"])
                       + p["ke"] * p["N"] * outputs[f"omega_{side}"])
        per_wheel.append((np.abs(i).max(), volts.max(),
                          np.mean(np.abs(i) > p["i_max"] * (1 + 1e-9)),
                          np.mean(volts > p["V_max"] * (1 + 1e-9))))
    return {f"hand_{name}": float(max(right, left))
            for name, right, left in zip(MOTOR_COLUMNS, *per_wheel)}


def test_the_motor_columns_are_the_closed_form_of_each_draw_on_any_executor():
    """The Burger's motors under strong sliding gains (commands beyond i_max and V_max):
    evaluate's motor columns are the closed form of each draw's own outputs (montecarlo's
    draw runner with a hook computing it by hand), and a process pool, which must pickle
    the tuner's motor hook, gives the same table."""
    from concurrent.futures import ProcessPoolExecutor
    from functools import partial
    from multiprocessing import get_context

    from nhcontrol.checks import output_times
    from nhcontrol.fast import fast_loop
    from nhcontrol.montecarlo import draw_tasks, run_chunk
    from nhcontrol.tuning import evaluate
    from nhcontrol.tuning.cost import MOTOR_COLUMNS, transient_of

    spec = nhcontrol.resolve("posture", robot="turtlebot3_burger", t_final=2.0)
    spec = spec.replace(gains=BSMCGains(**{**vars(spec.gains), "gamma1": 15.0,
                                           "gamma2": 120.0, "tau_max": 3.0}))
    ev = evaluate(spec, 2, seed=1, uncertainty=0.2)
    assert ev.failed == 0
    assert (ev.table["current_saturation"] > 0).all()
    assert (ev.table["voltage_saturation"] > 0).all()
    assert (ev.table["max_voltage_demand"] > spec.actuator_params["V_max"]).all()
    tol = (1e-6, 1e-8, 0.01, 1e3)
    task, = draw_tasks(fast_loop(nhcontrol.build(spec)), spec, range(2), 1, 0.2, 2,
                       output_times(2.0, 0.01), tol, transient_of(2.0), keep_traces=False,
                       extra_columns=partial(_motor_by_hand, p=spec.actuator_params))
    for k, row in enumerate(run_chunk(task).rows):
        for name in MOTOR_COLUMNS:
            assert ev.table[name][k] == pytest.approx(row[f"hand_{name}"], rel=1e-12), name
        assert ev.table["final_position_error"][k] == row["final_position_error"]
    with ProcessPoolExecutor(max_workers=1, mp_context=get_context("fork")) as pool:
        other = evaluate(spec, 2, seed=1, uncertainty=0.2, executor=pool)
    assert list(other.table) == list(ev.table)
    for name, col in ev.table.items():
        np.testing.assert_array_equal(other.table[name], col, err_msg=name)
