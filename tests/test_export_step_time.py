"""The C step-time benchmark's Python baseline (benchmarks/export_step_time.py), cheaply: the
replayed compiled step is the C's step (its commands equal the double build's bit for bit),
so the ratio it reports compares the same work."""

import importlib.util
import shutil
from pathlib import Path

import numpy as np
import pytest

from nhcontrol.export import export_c

_PATH = Path(__file__).resolve().parent.parent / "benchmarks" / "export_step_time.py"
_spec = importlib.util.spec_from_file_location("export_step_time", _PATH)
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


def test_replayed_compiled_step_commands_what_the_c_step_commands(tmp_path):
    """The firmware blocks on the fast path, fed the stored sequence, give the C double
    build's commands exactly: the Burger's module, BSMC + HGO (zoh) and the one-sample
    delay line (about 10 s, most of it compiling the replayed loop). The times of so short
    a sequence are clock() noise: only their being numbers is checked."""
    mod = export_c(out=tmp_path, sequence_seconds=0.2, robot="turtlebot3_burger", delay=1e-3)
    c_ns, c_ref = bench.step_time(tmp_path, "double", 1)
    ns, ref, dtau = bench.numba_step_time(mod, tmp_path, 1)
    assert dtau == 0.0
    assert np.all(np.isfinite([c_ns, c_ref, ns, ref]))


def test_replay_block_outputs_the_stored_sample():
    rows = np.column_stack([np.arange(5) * 1e-3, np.arange(20.0).reshape(5, 4),
                            np.zeros((5, 2))])
    blk = bench.replay_block(rows, 1e-3)
    p = np.asarray(bench.kernel_vector(blk, {}), float)
    for k in range(5):
        got = bench.replay_out(k * 1e-3, np.zeros(0), np.zeros(0), p)
        assert got == tuple(rows[k, 1:5])
