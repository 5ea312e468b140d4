"""Monte Carlo: reproducible draws, any executor, files, clear errors."""

import json
import pickle
import re
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import control as ct
import numpy as np
import pytest

from nhcontrol import montecarlo
from nhcontrol.cli import main
from nhcontrol.fast import fast_loop, integrate
from nhcontrol.montecarlo import draw_parameters, run_chunk
from nhcontrol.outcomes import LABELS, Outcome
from nhcontrol.simulate import build
from nhcontrol.systems.wmr import PARAMETER_NAMES, WMRParameters

SHORT = dict(uncertainty=0.2, reference="circle", estimator="hgo", t_final=2.0, progress=False)


def _same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.fixture(scope="module")
def local():
    return montecarlo(6, seed=11, chunk_size=4, workers=1, **SHORT)


def test_same_seed_same_table_whatever_the_chunking_or_executor(local):
    _same(montecarlo(6, seed=11, chunk_size=4, workers=1, **SHORT).table, local.table)
    _same(montecarlo(6, seed=11, chunk_size=1, workers=2, **SHORT).table, local.table)
    other = montecarlo(6, seed=12, chunk_size=4, workers=1, **SHORT).table
    assert not np.array_equal(other["m"], local.table["m"])


def test_draws_are_uniform_in_the_band_and_streams_by_index():
    nominal = WMRParameters().array
    draws = np.array([draw_parameters(3, i, 0.2)[0] for i in range(200)])
    assert np.all(np.abs(draws / nominal - 1) <= 0.2)
    assert np.all(draws.min(axis=0) / nominal < 0.85) and np.all(draws.max(axis=0) / nominal > 1.15)
    spawned = np.random.default_rng(np.random.SeedSequence(3).spawn(8)[7])
    np.testing.assert_array_equal(draw_parameters(3, 7, 0.2)[0],
                                  WMRParameters().sample(spawned, 0.2).array)


@pytest.mark.parametrize("estimator", ["hgo", "state"])
def test_a_draw_is_the_python_control_loop_with_those_parameters(estimator):
    """A draw sets the params the blocks read (plant_*, dist_phase; state feedback reads
    the plant's own v, omega outputs): spec.truth_params."""
    setup = build("circle", estimator=estimator, uncertainty=0.0)
    plant, phase = draw_parameters(0, 1, 0.2)
    t = np.arange(0.0, 1.0 + 1e-9, 0.01)
    params = {f"plant_{n}": v for n, v in zip(PARAMETER_NAMES, plant)} | {"dist_phase": phase}
    assert setup.spec.truth_params(WMRParameters(*plant)) | {"dist_phase": phase} == params
    states, status, *_ = integrate(fast_loop(setup).with_params(params), t, 1e-10, 1e-12)
    slow = ct.input_output_response(setup.loop, t, 0, setup.x0, params=params,
                                    solve_ivp_method="LSODA",
                                    solve_ivp_kwargs=dict(rtol=1e-10, atol=1e-12, max_step=0.01))
    assert status == 0
    np.testing.assert_allclose(states[-1], slow.states[:, -1], rtol=0, atol=1e-6)


def test_tasks_pickle_for_process_and_cluster_executors(local):
    from nhcontrol.montecarlo import draw_tasks
    setup = build("circle", estimator="hgo", uncertainty=0.0)
    t = np.arange(0.0, 2.0 + 1e-9, 0.01)
    task = draw_tasks(fast_loop(setup), setup.spec, range(2), 11, 0.2, 2, t,
                      (1e-6, 1e-8, 0.01, 1e3), 1.0, trace_stride=10)[0]
    res = run_chunk(pickle.loads(pickle.dumps(task)))
    assert res.rows[1]["final_position_error"] == local.table["final_position_error"][1]


def _final_speeds(outputs, scale):
    """An ``extra_columns`` hook (module level: it pickles): the last v and omega, scaled."""
    return {"v_end": scale * float(outputs["v"][-1]),
            "omega_end": scale * float(outputs["omega"][-1])}


def test_a_chunk_without_traces_and_with_extra_columns_has_the_same_rows(local):
    """The tuner's task (no traces, a hook's columns): the same rows as the study's draws,
    the hook's columns after the metrics, computed from the draw's own outputs; a failed
    draw has no hook columns. It pickles (process and cluster executors)."""
    from functools import partial

    from nhcontrol.checks import output_times
    from nhcontrol.montecarlo import draw_tasks
    from nhcontrol.run import run
    setup = build("circle", estimator="hgo", uncertainty=0.0)
    t, tol = output_times(2.0, 0.01), (1e-6, 1e-8, 0.01, 1e3)
    hook = partial(_final_speeds, scale=2.0)

    def task(keep_traces, extra_columns, tolerances=tol):
        return draw_tasks(fast_loop(setup), setup.spec, range(3), 11, 0.2, 3, t, tolerances,
                          1.0, trace_stride=10, keep_traces=keep_traces,
                          extra_columns=extra_columns)[0]

    plain, bare = task(True, None), task(False, hook)
    with_traces = run_chunk(plain)
    res = run_chunk(pickle.loads(pickle.dumps(bare)))
    assert with_traces.traces.shape == (3, 4, 21) and res.traces.shape == (3, 4, 0)
    for k, (row, ref) in enumerate(zip(res.rows, with_traces.rows)):
        assert list(row) == [*ref, "v_end", "omega_end"]
        np.testing.assert_array_equal([row[name] for name in ref], list(ref.values()))
        assert row["final_position_error"] == local.table["final_position_error"][k]
    params = dict(zip(plain.override_names, plain.overrides[2])) | {
        "dist_phase": plain.phases[2]}
    ran = run(plain.base, t, params=params, progress=False)  # draw 2 by hand
    assert res.rows[2]["v_end"] == 2.0 * ran.outputs[ran.output_labels.index("v")][-1]
    failed = run_chunk(task(False, hook, (*tol[:3], 0.701))).rows
    assert all(row["status"] == Outcome.LEFT_BOX and "v_end" not in row for row in failed)


def test_dask_cluster_gives_the_local_table(local):
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        res = montecarlo(6, seed=11, chunk_size=2, executor=client.get_executor(), **SHORT)
    _same(res.table, local.table)
    assert res.summary["settings"]["executor"] == "ClientExecutor"


def test_cli_writes_table_summary_and_figures(tmp_path, capsys):
    out = tmp_path / "mc"
    assert main(["montecarlo", "--n", "3", "--t-final", "2", "--seed", "4", "--no-progress",
                 "--traces", "--out", str(out)]) == 0
    header = (out / "draws.csv").read_text().splitlines()[0].split(",")
    assert header[:7] == ["draw", *PARAMETER_NAMES, "dist_phase"]
    assert "final_position_error" in header
    data = np.loadtxt(out / "draws.csv", delimiter=",", skiprows=1)
    assert data.shape == (3, len(header))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_draws"] == 3 and summary["settings"]["seed"] == 4
    assert {"numpy", "numba", "nhcontrol"} <= set(summary["versions"])
    assert summary["outcomes"]["ok"] == 3
    assert set(summary["percentiles"]["final_position_error"]) >= {"p5", "p50", "p95"}
    for name in ("envelope_trajectory.png", "envelope_error.png", "final_error_hist.png"):
        assert (out / name).read_bytes()[:4] == b"\x89PNG"
    assert "draws/s" in capsys.readouterr().out
    res = montecarlo(3, seed=4, workers=1, **SHORT)
    with np.load(out / "traces.npz") as z:  # the per-draw traces, as documented
        assert list(z["signals"]) == ["x", "y", "position_error", "heading_error"]
        np.testing.assert_array_equal(z["t"], res.trace_time)
        np.testing.assert_array_equal(z["draw"], [0, 1, 2])
        np.testing.assert_allclose(z["traces"], res.traces, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(z["reference"], res.reference)
    # the position error trace is the distance of (x, y) from the reference path
    np.testing.assert_allclose(res.traces[:, 2], np.hypot(res.traces[:, 0] - res.reference[0],
                                                          res.traces[:, 1] - res.reference[1]),
                               rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("argv, match", [
    (["--n", "0"], "positive integer"),
    (["--n", "-3"], "positive integer"),
    (["--uncertainty", "1"], r"\[0, 1\)"),
    (["--uncertainty", "-0.1"], r"\[0, 1\)"),
    (["--reference", "square"], "invalid choice: 'square'"),
    (["--estimator", "ekf"], "invalid choice: 'ekf'")])
def test_bad_input_is_one_line_and_exit_2(argv, match, capsys, tmp_path):
    assert main(["montecarlo", *argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert re.search(match, err)


@pytest.mark.parametrize("kwargs", [dict(n=1.5), dict(n=True), dict(n=2, chunk_size=0),
                                    dict(n=2, executor="pool"), dict(n=2, seed=-1),
                                    dict(n=2, workers=0)])
def test_api_rejects_bad_arguments(kwargs):
    with pytest.raises(ValueError):
        montecarlo(**kwargs)


# ------------------------------------------------------------ finished work is kept

def _dies_once(fn, *args):
    """The first task a process worker gets: it dies (as under the OOM killer)."""
    import os
    import signal
    os.kill(os.getpid(), signal.SIGKILL)


class DyingOnceExecutor(ProcessPoolExecutor):
    """A process pool whose first worker dies: the pool breaks under every chunk in flight."""

    died = False

    def submit(self, fn, *args, **kwargs):
        if not self.died:
            self.died = True
            return super().submit(_dies_once, fn, *args)
        return super().submit(fn, *args, **kwargs)


def test_a_dead_process_worker_costs_nothing_its_chunks_are_retried(local):
    with DyingOnceExecutor(max_workers=2, mp_context=get_context("fork")) as pool:
        res = montecarlo(6, seed=11, chunk_size=4, executor=pool, **SHORT)
    _same(res.table, local.table)  # processes: the same numbers as one thread
    assert res.summary["outcomes"]["ok"] == 6 and res.summary["failures"] == []


def test_a_chunk_that_kills_its_worker_twice_is_recorded_and_the_rest_completes(
        local, monkeypatch):
    monkeypatch.setenv("NHCONTROL_FAULT", "SIGKILL@montecarlo:chunk:0")  # in every process
    with ProcessPoolExecutor(max_workers=2, mp_context=get_context("fork")) as pool:
        res = montecarlo(6, seed=11, chunk_size=4, executor=pool, **SHORT)
    assert res.table.keys() == local.table.keys()
    np.testing.assert_array_equal(res.table["status"], [Outcome.LOST] * 4 + [Outcome.OK] * 2)
    for name in local.table:  # the other chunk's draws, as if nothing had happened
        np.testing.assert_array_equal(res.table[name][4:], local.table[name][4:], err_msg=name)
    assert np.all(np.isnan(res.table["final_position_error"][:4]))
    assert np.all(np.isnan(res.traces[:4])) and np.all(np.isfinite(res.traces[4:]))
    assert [f["draw"] for f in res.summary["failures"]] == [0, 1, 2, 3]
    assert all("worker died" in f["cause"] for f in res.summary["failures"])
    assert res.summary["outcomes"] == {**dict.fromkeys(LABELS.values(), 0), "ok": 2,
                                       "worker died": 4}


def test_a_draw_that_raises_is_its_own_row_with_the_cause(local, monkeypatch):
    import sys
    mc = sys.modules["nhcontrol.montecarlo"]  # the package's montecarlo is the function
    real = mc._one_draw

    def flaky(task, plant, phase, overrides, noise_seed=None):
        if plant[1] == local.table["m"][2]:
            raise FloatingPointError("overflow in the user's block")
        return real(task, plant, phase, overrides, noise_seed)

    monkeypatch.setattr(mc, "_one_draw", flaky)
    res = montecarlo(6, seed=11, chunk_size=4, workers=1, **SHORT)
    assert res.table["status"][2] == Outcome.EXCEPTION and res.table["diverged"][2] == 1
    assert res.summary["failures"] == [
        {"draw": 2, "status": "exception",
         "cause": "FloatingPointError: overflow in the user's block"}]
    keep = np.arange(6) != 2
    for name in local.table:
        np.testing.assert_array_equal(res.table[name][keep], local.table[name][keep],
                                      err_msg=name)


def test_the_table_has_the_same_columns_when_every_draw_fails(local):
    """A box just around the start (0.3, 0.7): every draw leaves it soon; the table
    (draws.csv's columns, in order) keeps its metric columns, and the figures still draw."""
    import matplotlib.pyplot as plt

    from nhcontrol.montecarlo import _figures
    res = montecarlo(3, seed=11, bound=0.701, **SHORT)
    assert list(res.table) == list(local.table)
    assert np.all(res.table["status"] == 2) and np.all(res.table["t_stop"] < 0.5)
    assert all(f["cause"].startswith("position left the box at t = ")
               for f in res.summary["failures"])
    assert res.summary["percentiles"]["final_position_error"] == {"count": 0}
    for fig in _figures(res).values():
        plt.close(fig)
