"""Fault tests, second pass: inputs that hung a run, flooded stderr, ran out of memory or gave
a silently wrong result (the outside audit of issue #27).

Command line: each case runs ``nhcontrol.cli.main`` in a forked child (warm: no import or
compile again) under a time limit, and must end with exit status 2, one line on stderr, no
traceback and nothing written. API: each mistake raises a ``ValueError`` subclass that names
the setting, before anything runs. A kernel that raises inside a compiled run ends it at
once with a ``SimulationError`` naming the block.
"""

import json
import math
import multiprocessing
import os
import signal
import sys
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest
from numba import njit

import nhcontrol
from nhcontrol.blocks.references import path_from_callable
from nhcontrol.cli import main
from nhcontrol.exceptions import SimulationError

SHORT = ["--t-final", "0.5"]


def _child(argv, log):
    signal.signal(signal.SIGINT, signal.default_int_handler)
    with open(log, "w") as f:
        os.dup2(f.fileno(), 1)
        os.dup2(f.fileno(), 2)
        sys.stdout = sys.stderr = f
        code = main(argv)
        f.flush()
    os._exit(code)


def run_cli(argv, tmp_path, timeout=120):
    """``main(argv)`` in a forked child, killed after ``timeout`` s: (exit code, stderr lines)."""
    log = tmp_path / "log.txt"
    proc = multiprocessing.get_context("fork").Process(target=_child, args=(argv, log))
    proc.start()
    proc.join(timeout)
    if proc.exitcode is None:
        proc.kill()
        proc.join()
        pytest.fail(f"hung for {timeout} s; stderr began {log.read_text()[:300]!r}")
    text = log.read_text()
    return proc.exitcode, [ln for ln in text.splitlines() if "compiling" not in ln], text


@pytest.fixture(scope="module")
def records(tmp_path_factory):
    """A real summary.json of simulate, and crafted variants of it."""
    d = tmp_path_factory.mktemp("records")
    assert main(["simulate", *SHORT, "--out", str(d / "run")]) == 0
    text = (d / "run" / "summary.json").read_text()
    record = json.loads(text)

    def variant(name, **changes):
        r = json.loads(text)
        r["run"]["options"].update(changes)
        (d / name).write_text(json.dumps(r))
        return d / name

    tiny = variant("tiny_tolerances.json", rtol=1e-300, atol=1e-300)
    seed = d / "seed_inf.json"
    seed.write_text(text.replace('"seed": 0', '"seed": Infinity'))
    counts = d / "counts_inf.json"
    counts.write_text(text.replace('"encoder_counts": null', '"encoder_counts": Infinity'))
    nested = d / "nested.json"
    nested.write_text("[" * 100_000 + "]" * 100_000)
    assert '"seed": 0' in text and '"encoder_counts": null' in text
    gains = {}
    for key, body in (("GAINS_UNKNOWN", '{"k1": 3.5, "k9": 1.0}'), ("GAINS_TYPE", '{"k1": "3.5"}'),
                      ("GAINS_BOOL", '{"k1": true}'), ("GAINS_NAN", '{"k1": NaN}'),
                      ("GAINS_LIST", '[3.5]'), ("GAINS_NOT_JSON", "k1 = 3.5")):
        gains[key] = d / f"{key.lower()}.json"
        gains[key].write_text(body)
    return dict(tiny=tiny, seed=seed, counts=counts, nested=nested, gains=gains,
                nominal=variant("nominal.json", nominal={"m": 1}),
                params=variant("params.json", params=[1, 2]), record=record)


def _cases():
    return {
        # hung, flooding stderr with numba's "Exception ignored" (406 MB in 150 s)
        "x0 far away": ["simulate", *SHORT, "--x0", "1e308,0,0"],
        "heading far away": ["simulate", *SHORT, "--x0", "0,0,1e308"],
        "tolerances 1e-300": ["simulate", "--from", "TINY"],
        # MemoryError after a minute, or allocation before the check
        "delay 1e6 s": ["simulate", *SHORT, "--sample-time", "0.001", "--delay", "1e6"],
        "pose latency 1e5 s": ["simulate", *SHORT, "--estimator", "hgo", "--sample-time",
                               "0.001", "--pose-latency", "1e5"],
        "montecarlo t_final 1e9": ["montecarlo", "--n", "2", "--t-final", "1e9"],
        "montecarlo 1e8 draws": ["montecarlo", "--n", "100000000"],
        "montecarlo sample time 1e-8": ["montecarlo", "--n", "2", "--sample-time", "1e-8"],
        # tracebacks from crafted records
        "from seed Infinity": ["simulate", "--from", "SEED"],
        "from encoder_counts Infinity": ["simulate", "--from", "COUNTS"],
        "from nominal": ["simulate", "--from", "NOMINAL"],
        "from params": ["simulate", "--from", "PARAMS"],
        "from nested 100000 deep": ["simulate", "--from", "NESTED"],
        "from /dev/zero": ["simulate", "--from", "/dev/zero"],
        # silently local, or misleading
        "empty scheduler": ["montecarlo", "--n", "2", "--scheduler", ""],
        "sample time 1e9": ["simulate", "--sample-time", "1e9"],
        # --gains FILE: an unknown name, a wrong type, NaN, not JSON
        **{f"{cmd} --gains {kind}": [cmd, *SHORT, *(["--n", "2"] if cmd == "montecarlo" else []),
                                     "--gains", f"GAINS_{kind}"]
           for cmd in ("simulate", "montecarlo")
           for kind in ("UNKNOWN", "TYPE", "BOOL", "NAN", "LIST", "NOT_JSON")},
        "simulate --gain unknown": ["simulate", *SHORT, "--gain", "k9=1"],
        "montecarlo --gain not a number": ["montecarlo", "--n", "2", "--gain", "k1=x"],
    }


@pytest.mark.parametrize("name", list(_cases()))
def test_bad_command_line_is_one_line_exit_2(name, records, tmp_path):
    names = {"TINY": records["tiny"], "SEED": records["seed"], "COUNTS": records["counts"],
             "NOMINAL": records["nominal"], "PARAMS": records["params"],
             "NESTED": records["nested"], **records["gains"]}
    argv = [str(names.get(a, a)) for a in _cases()[name]]
    out = tmp_path / "out"
    code, lines, text = run_cli([*argv, "--out", str(out)], tmp_path)
    assert code == 2, text[:2000]
    assert len(lines) == 1 and "Traceback" not in text, text[:2000]
    assert not out.exists()


@pytest.mark.parametrize("name, expect", [
    ("sample time 1e9", "longer than the run"),
    ("montecarlo sample time 1e-8", "memory budget"),
    ("x0 far away", "outside the box"),
    ("heading far away", "heading"),
    ("tolerances 1e-300", "rtol"),
    ("delay 1e6 s", "delay"),
    ("simulate --gains UNKNOWN", "no gain(s) 'k9'"),
    ("montecarlo --gains UNKNOWN", "no gain(s) 'k9'"),
    ("simulate --gains TYPE", "gain k1 must be a number"),
    ("simulate --gains BOOL", "gain k1 must be a number"),
    ("simulate --gains NAN", "NaN"),
    ("simulate --gains LIST", "a JSON object"),
    ("simulate --gains NOT_JSON", "not JSON"),
])
def test_the_messages_say_what_is_wrong(name, expect, records, tmp_path):
    names = {"TINY": records["tiny"], **records["gains"]}
    argv = [str(names.get(a, a)) for a in _cases()[name]]
    code, lines, _ = run_cli([*argv, "--out", str(tmp_path / "out")], tmp_path)
    assert code == 2 and expect in lines[0], lines


def test_a_real_record_still_runs_from_its_file(records, tmp_path):
    (tmp_path / "summary.json").write_text(json.dumps(records["record"]))
    assert main(["simulate", "--from", str(tmp_path / "summary.json"), "--out",
                 str(tmp_path / "again")]) == 0


# ------------------------------------------------------------------------ the API

API_MISTAKES = {
    "simulate seed inf": (nhcontrol.simulate, dict(seed=math.inf), "seed"),
    "simulate seed 1.5": (nhcontrol.simulate, dict(seed=1.5), "seed"),
    "simulate encoder_counts inf": (nhcontrol.simulate, dict(encoder_counts=math.inf),
                                    "encoder_counts"),
    "simulate method 3": (nhcontrol.simulate, dict(method=3), "method"),
    "simulate an unknown setting": (nhcontrol.simulate, dict(estimater="hgo"), "estimater"),
    "simulate gains unknown name": (nhcontrol.simulate, dict(gains={"k9": 1.0}), "k9"),
    "simulate gains string": (nhcontrol.simulate, dict(gains={"k1": "2"}), "k1"),
    "simulate gains nan": (nhcontrol.simulate, dict(gains={"k1": math.nan}), "k1 is NaN"),
    "simulate gains bool": (nhcontrol.simulate, dict(gains={"k1": True}), "k1"),
    "simulate gains out of range": (nhcontrol.simulate, dict(gains={"k1": -1.0}), "k1"),
    "simulate estimator_gains unknown": (nhcontrol.simulate,
                                         dict(estimator="hgo", estimator_gains={"k1": 1.0}),
                                         "'hgo' estimator has no gain"),
    "simulate estimator_gains for state": (nhcontrol.simulate,
                                           dict(estimator_gains={"h11": 1.0}), "no gains"),
    "simulate a LoopSpec and settings": (nhcontrol.simulate,
                                         dict(reference=nhcontrol.resolve(), estimator="hgo"),
                                         "LoopSpec takes no further"),
    "simulate params int key": (nhcontrol.simulate, dict(params={1: 2.0}), "params"),
    "simulate params nan": (nhcontrol.simulate, dict(params={"bsmc_k1": math.nan}), "k1"),
    "simulate params string": (nhcontrol.simulate, dict(params={"bsmc_k1": "2"}), "bsmc_k1"),
    "simulate params list": (nhcontrol.simulate, dict(params=[1, 2]), "params"),
    "simulate nominal unknown name": (nhcontrol.simulate, dict(nominal={"mass": 4.0}), "mass"),
    "simulate nominal wrong type": (nhcontrol.simulate, dict(nominal=[1, 2]), "nominal"),
    "simulate dt does not divide t_final": (nhcontrol.simulate, dict(t_final=1.0, dt=0.7),
                                            "whole number"),
    "simulate rtol -1": (nhcontrol.simulate, dict(rtol=-1.0), "rtol"),
    "simulate max_step 1e-9": (nhcontrol.simulate, dict(max_step=1e-9), "max_step"),
    "simulate bound nan": (nhcontrol.simulate, dict(bound=math.nan), "bound"),
    "simulate x0 outside the box": (nhcontrol.simulate, dict(x0=(2e3, 0, 0)), "x0"),
    "montecarlo executor class": (nhcontrol.montecarlo,
                                  dict(n=2, executor=ProcessPoolExecutor), "executor"),
    "montecarlo dt 0": (nhcontrol.montecarlo, dict(n=2, dt=0), "dt"),
    "montecarlo rtol -1": (nhcontrol.montecarlo, dict(n=2, rtol=-1.0), "rtol"),
    "montecarlo max_step 0": (nhcontrol.montecarlo, dict(n=2, max_step=0), "max_step"),
    "montecarlo bound nan": (nhcontrol.montecarlo, dict(n=2, bound=math.nan), "bound"),
    "montecarlo atol nan": (nhcontrol.montecarlo, dict(n=2, atol=math.nan), "atol"),
    "montecarlo max_step 1e-9": (nhcontrol.montecarlo, dict(n=2, max_step=1e-9), "max_step"),
    "montecarlo seed -1": (nhcontrol.montecarlo, dict(n=2, seed=-1), "seed"),
    "montecarlo gains unknown name": (nhcontrol.montecarlo, dict(n=2, gains={"k9": 1.0}), "k9"),
    "montecarlo params unknown": (nhcontrol.montecarlo, dict(n=2, params={"bsmc_k9": 1.0}),
                                  "bsmc_k9"),
    "montecarlo params drawn": (nhcontrol.montecarlo, dict(n=2, params={"plant_m": 4.0}),
                                "set by each draw"),
    "montecarlo an unknown setting": (nhcontrol.montecarlo, dict(n=2, sample_tim=1e-3),
                                      "sample_tim"),
    "montecarlo trace_dt below dt": (nhcontrol.montecarlo, dict(n=2, trace_dt=0.001),
                                     "trace_dt"),
}


@pytest.mark.parametrize("name", list(API_MISTAKES))
def test_api_mistakes_are_value_errors_that_name_the_setting(name):
    fun, kwargs, word = API_MISTAKES[name]
    kwargs = dict(kwargs, t_final=kwargs.get("t_final", 0.5))
    with pytest.raises(ValueError, match=word):
        fun(**kwargs)


def test_a_nominal_dict_changes_the_model_by_name():
    resp = nhcontrol.simulate(t_final=0.5, nominal={"m": 4.4})
    assert resp.params["nominal"]["m"] == 4.4 and resp.params["nominal"]["r"] == 0.05
    spec = nhcontrol.resolve(nominal={"m": 4.4}, uncertainty=0.0)
    assert spec.true.m == pytest.approx(4.4)


# --------------------------------------------------- a kernel that raises mid-run

@njit
def _path_that_ends(t):
    """A circle of 1 m at 0.5 rad/s that refuses t > 0.3 s, as a broken user kernel might."""
    if t > 0.3:
        raise ValueError("this path ends at t = 0.3 s")
    w = 0.5
    c, s = math.cos(w * t), math.sin(w * t)
    return (np.array([c, -w * s, -w * w * c, w ** 3 * s, w ** 4 * c]),
            np.array([s, w * c, -w * w * s, -w ** 3 * c, w ** 4 * s]))


def test_a_kernel_that_raises_ends_the_run_at_once_naming_its_block(capfd):
    path = path_from_callable(_path_that_ends, name="ends")
    with pytest.raises(SimulationError, match=r"block 'reference' failed at t = 0\.3.*"
                                              r"this path ends at t = 0\.3 s"):
        nhcontrol.simulate(path, t_final=1.0, method="fast")
    assert "Exception ignored" not in capfd.readouterr().err


def test_a_kernel_that_raises_in_the_sampled_loop_names_its_block():
    path = path_from_callable(_path_that_ends, name="ends")
    with pytest.raises(SimulationError, match=r"block 'reference'.*this path ends"):
        nhcontrol.simulate(path, t_final=1.0, sample_time=0.01, method="fast")
