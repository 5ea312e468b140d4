"""Watching and stopping a compiled run: chunks change no bit, Ctrl-C, budgets, quiet progress."""

import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from nhcontrol import fast
from nhcontrol.exceptions import SimulationError
from nhcontrol.fast import bdf
from nhcontrol.metrics import metrics
from nhcontrol.simulate import build, run_loop


@pytest.fixture(scope="module")
def circle():
    return build("circle", estimator="hgo")


def _solve(fl, t, **kwargs):
    m = fl.module.module
    return bdf.solve(m.rhs, m.box, fl.prm, fl.x0.copy(), t, 1e-6, 1e-8, 0.01, 1e3, 10**9,
                     **kwargs)


def test_chunks_change_no_bit(circle):
    """A run resumed every 37 right-hand sides is the run in one piece, bit for bit."""
    fl = fast.fast_loop(circle)
    t = np.arange(0.0, 3.0 + 1e-9, 0.01)
    whole = _solve(fl, t, chunk_nfev=2**62)
    calls = []
    pieces = _solve(fl, t, chunk_nfev=37, between=lambda s: calls.append(s) and False)
    assert whole[1] == pieces[1] == 0
    np.testing.assert_array_equal(pieces[0], whole[0])
    np.testing.assert_array_equal(pieces[3], whole[3])
    # a chunk ends at the first step after 37 right-hand sides (a step spends at most ~40)
    assert len(calls) > whole[3][0] // 80 and calls == sorted(calls)


def test_wall_budget_ends_a_run_with_where_it_was(circle, monkeypatch):
    monkeypatch.setattr(bdf, "CHUNK_NFEV", 500)
    t = np.arange(0.0, 300.0 + 1e-9, 0.01)
    with pytest.raises(SimulationError, match=r"at t = [0-9.e+-]+ s of 300 s: the wall-time "
                                              r"budget max_wall = 0.01 s is spent; state plant_x="):
        run_loop(circle, t, method="fast", max_wall=0.01)


def test_progress_is_quiet_off_a_terminal(circle, capsys, monkeypatch):
    monkeypatch.setattr(fast, "PROGRESS_AFTER", 0.0)
    monkeypatch.setattr(bdf, "CHUNK_NFEV", 300)
    states, status, *_ = fast.integrate(fast.fast_loop(circle), np.linspace(0, 2, 21),
                                        progress=True)
    assert status == 0
    assert capsys.readouterr().err == ""


def test_run_metrics_are_the_metrics_of_the_response(circle):
    """The Monte Carlo entry computes exactly what metrics() computes on simulate's response."""
    t = np.arange(0.0, 6.0 + 1e-9, 0.01)
    got, sig, status, t_stop, counts = fast.run_metrics(fast.fast_loop(circle), t)
    want = metrics(run_loop(circle, t, method="fast"), transient=5.0)
    assert status == 0 and got == want
    assert sig.shape == (len(fast.fast_loop(circle).output_labels), t.size)


_CHILD = textwrap.dedent("""
    import time
    import nhcontrol
    nhcontrol.simulate("circle", estimator="hgo", method="fast", t_final=0.1)  # load or compile
    print("ready", flush=True)
    try:
        nhcontrol.simulate("circle", estimator="hgo", method="fast", t_final=1e5, dt=10.0)
    except KeyboardInterrupt:
        print("interrupted", time.time(), flush=True)
        raise
    print("finished", flush=True)
""")


def test_ctrl_c_stops_a_long_compiled_run():
    """SIGINT to a process deep in a compiled run (about an hour of work): it exits at once."""
    # SIGINT as a terminal delivers it, even when the tests run as a background job (SIGINT
    # ignored, and inherited so)
    proc = subprocess.Popen([sys.executable, "-c", _CHILD], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(1.0)  # well inside the long run
        sent = time.time()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=20)
        exited = time.time() - sent
    finally:
        proc.kill()
    out, err = proc.communicate()
    assert "finished" not in out and "KeyboardInterrupt" in err
    stopped = float(out.split("interrupted")[1].split()[0]) - sent
    print(f"Ctrl-C: the compiled run stopped {stopped:.3f} s after SIGINT, the process "
          f"exited after {exited:.3f} s")
    assert stopped < 1.0 and exited < 10.0
