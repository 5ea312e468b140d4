"""Runs beyond the memory budget are refused up front, with the estimate."""

import subprocess
import sys

import pytest

import nhcontrol
from nhcontrol.simulate import build, check_memory


def test_a_huge_horizon_is_refused_before_any_work():
    with pytest.raises(ValueError, match=r"about [0-9.e+]+ GiB, beyond the memory budget of 2 GiB"):
        nhcontrol.simulate("circle", t_final=1e9, method="python")


def test_the_estimate_is_the_sample_count_times_the_width(monkeypatch):
    setup = build("circle", estimator="hgo")
    width = setup.loop.nstates + setup.loop.noutputs
    assert check_memory(setup, 30.0, 0.01) == pytest.approx(3001 * width * 8 * 4)
    monkeypatch.setenv("NHCONTROL_MEMORY_BUDGET", "0.001")  # 1 MiB: 30 s at 10 ms needs more
    with pytest.raises(ValueError, match="memory budget of 0.001 GiB"):
        check_memory(setup, 30.0, 0.01)
    check_memory(setup, 1.0, 0.01)  # 101 samples fit


def test_sampled_loops_count_their_sample_time():
    setup = build("circle", estimator="hgo", sample_time=1e-3)
    assert check_memory(setup, 10.0, 1e-3) > 9.9 * check_memory(setup, 10.0, 1e-2)


def test_cli_refuses_a_huge_horizon_in_one_line():
    run = subprocess.run([sys.executable, "-m", "nhcontrol", "simulate", "--t-final", "1e9"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2, run.stderr
    assert len(run.stderr.strip().splitlines()) == 1 and "GiB" in run.stderr


def test_a_python_control_run_keeps_to_its_wall_budget():
    import numpy as np

    from nhcontrol.exceptions import SimulationError
    from nhcontrol.simulate import run_loop
    setup = build("circle", estimator="hgo")
    with pytest.raises(SimulationError,
                       match=r"run stopped at t = .*wall-time budget max_wall = 0.2 s is spent"):
        run_loop(setup, np.arange(0, 30.005, 0.01), method="LSODA", max_wall=0.2)


def test_a_sampled_run_keeps_to_its_wall_budget():
    """The watch sits on python-control's per-sample call: this fails if that call moves."""
    import numpy as np

    from nhcontrol.exceptions import SimulationError
    from nhcontrol.simulate import run_loop
    setup = build("circle", estimator="hgo", sample_time=1e-3)
    with pytest.raises(SimulationError,
                       match=r"run stopped at t = [0-9.]+ s .*max_wall = 0.3 s is spent"):
        run_loop(setup, np.arange(0, 30.005, 0.01), method="LSODA", max_wall=0.3)
    assert "_rhs" not in vars(setup.loop)  # the watch is removed again
