"""Host nanoseconds per ``nhc_step`` of the C export, double and float, and per sample of
the same step on the toolbox's compiled (numba) path, in the same run: export_step_time.md.

Exports each combination with a 10 s stored sequence (10 001 samples of the Python
sampled-data loop), builds the example ``main.c`` with the host gcc (``-O2``, the PIL
flags) and runs its timing mode (``main sequence.csv --time R``: per run, the seconds
of ``clock()`` over the sequence, the reference's own time subtracted); the median of
the runs.

The baseline is the toolbox's own sampled step of the same blocks. The export's
firmware blocks (estimator, controller, delay: what ``nhc_step`` runs) and its reference
are wired to a replay block that outputs the stored sequence's measured pose and
``meas_fresh``, and that loop goes through the fast path's compiler
(:func:`nhcontrol.fast.compile.compile_loop`, the same generated ``sample_step`` a
simulation's ``run_samples`` calls once a sample). A compiled driver calls
``sample_step`` over the sequence; per run, the CPU time of a compiled loop of the
reference's and the replay's output kernels alone is subtracted (as the C subtracts
``nhc_reference``), and the median of the runs is taken. The replayed loop's double
commands are compared with the C's (``main sequence.csv``): it is the same step.

    PYTHONPATH=$PWD python benchmarks/export_step_time.py [RUNS]
"""

from __future__ import annotations

import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import control as ct
import numpy as np
from numba import njit

from nhcontrol.blocks.compiled import BlockKernels, compiled_block, kernel_vector
from nhcontrol.export import export_c
from nhcontrol.export.module import FIRMWARE_BLOCKS
from nhcontrol.export.pil import CFLAGS, FLOAT_FLAGS
from nhcontrol.fast import fast_loop, step_samples
from nhcontrol.sampled import sampled

CASES = {
    "bsmc + hgo (zoh)": dict(),
    "bsmc + ehgo (zoh)": dict(estimator="ehgo"),
    "bsmc + sta (implicit)": dict(estimator="sta"),
    "backstepping + hgo (zoh)": dict(controller="backstepping"),
    "Burger: bsmc + hgo, motors, 1-sample delay": dict(robot="turtlebot3_burger", delay=1e-3),
}


def step_time(folder: Path, precision: str, runs: int) -> tuple[float, float]:
    exe = folder / "timing"
    flags = [*CFLAGS, *(FLOAT_FLAGS if precision == "float" else ())]
    subprocess.run(["gcc", *flags, str(folder / "main.c"), str(folder / "nhcontrol_ctrl.c"),
                    "-o", str(exe), "-lm"], check=True)
    out = subprocess.run([str(exe), str(folder / "sequence.csv"), "--time", str(runs)],
                         capture_output=True, text=True, check=True).stdout.split()
    step = [float(out[i + 1]) for i, w in enumerate(out) if w == "ns_per_step"]
    ref = [float(out[i + 1]) for i, w in enumerate(out) if w == "ns_reference"]
    return float(np.median(step)), float(np.median(ref))


# ------------------------------------------------- the baseline: the compiled sampled step

@njit(error_model="numpy")
def replay_out(t, x, u, p):
    """The stored sequence's sample at t: p = [Ts, then (x, y, theta, fresh) per sample]."""
    k = 1 + 4 * int(t / p[0] + 0.5)
    return p[k], p[k + 1], p[k + 2], p[k + 3]


def replay_block(rows: np.ndarray, Ts: float) -> ct.NonlinearIOSystem:
    """A static block that outputs ``x_meas, y_meas, theta_meas, meas_fresh`` of ``rows``."""
    kernels = BlockKernels(out=replay_out, params=("replay_Ts",), feedthrough=False)
    blk = compiled_block(kernels, inputs=[], outputs=["x_meas", "y_meas", "theta_meas",
                                                      "meas_fresh"],
                         params={"replay_Ts": Ts}, name="replay", table=rows[:, 1:5])
    return sampled(blk, Ts)


def replay_loop(mod, replay: ct.NonlinearIOSystem):
    """The export's firmware blocks and reference, fed by ``replay``: a fast loop."""
    blocks = {b.name: b for b in mod.setup.loop.syslist}
    chosen = [replay, blocks["reference"], *(blocks[n] for n in FIRMWARE_BLOCKS if n in blocks)]
    loop = ct.interconnect(chosen, outlist=["tau_r", "tau_l"], dt=replay.dt, name="replayed",
                           check_unused=False)
    x0 = [_x0(mod, b.name) for b in chosen if b.nstates]  # the export loop's (nhc_init's)
    return fast_loop(_Setup(loop, np.concatenate(x0)))


class _Setup:
    """What :func:`nhcontrol.fast.fast_loop` reads of a LoopSetup."""

    def __init__(self, loop, x0):
        self.loop, self.x0 = loop, x0


def _x0(mod, name):
    """The initial state of block ``name`` in the export's loop."""
    loop = mod.setup.loop
    sizes = [b.nstates for b in loop.syslist]
    start = dict(zip([b.name for b in loop.syslist], np.cumsum([0, *sizes[:-1]])))
    n = {b.name: b.nstates for b in loop.syslist}[name]
    return np.asarray(mod.setup.x0, float)[start[name]:start[name] + n]


def driver(step):
    """A compiled loop calling the fast path's ``sample_step`` at every time, as run_samples
    does (without recording the states and outputs)."""
    @njit(error_model="numpy")
    def run(times, y, prm, h, substeps):
        n = y.shape[0]
        w1, w2, w3, w4 = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
        s, x = np.empty(n), np.empty(n)
        for k in range(times.shape[0]):
            if step(times[k], y, prm, h, substeps, w1, w2, w3, w4, s, x):
                return k
            for m in range(n):
                y[m] = x[m]
        return -1
    return run


def reference_driver(reference_out):
    """A compiled loop of the two kernels of the step that nhc_step does not run: the
    reference's and the replay's outputs (timed apart and subtracted, as main.c does)."""
    @njit(error_model="numpy")
    def run(times, p_ref, p_rep, x, u):
        sink = 0.0
        for k in range(times.shape[0]):
            a = reference_out(times[k], x, u, p_ref)
            b = replay_out(times[k], x, u, p_rep)
            sink += a[0] + b[0]
        return sink
    return run


def _ns(fn, times, *args) -> tuple[float, object]:
    """CPU nanoseconds per sample of ``fn(times, *args)`` (the process's time, as main.c's
    clock()), and what it returned."""
    start = time.process_time_ns()
    result = fn(times, *args)
    return (time.process_time_ns() - start) / times.size, result


def numba_step_time(mod, folder: Path, runs: int) -> tuple[float, float, float]:
    """Median ns per sample of the compiled sampled step of the firmware blocks (the replay
    and reference's own time subtracted per run), that time, and the max |Δτ| of the
    replayed loop's commands against the C double build's (``main sequence.csv``)."""
    rows = np.loadtxt(folder / "sequence.csv", delimiter=",", skiprows=1, ndmin=2)
    times = np.ascontiguousarray(rows[:, 0])
    replay = replay_block(rows, float(mod.setup.loop.dt))
    fl = replay_loop(mod, replay)
    _, out, bad, _ = step_samples(fl, times, bound=np.inf)
    if bad >= 0:
        raise RuntimeError(f"the replayed loop went bad at sample {bad}")
    c_out = subprocess.run([str(folder / "timing"), str(folder / "sequence.csv")],
                           capture_output=True, text=True, check=True).stdout.split()
    c_tau = np.array([[float(v) for v in line.split(",")[1:3]] for line in c_out])
    dtau = float(np.max(np.abs(c_tau - out.T)))
    reference = {b.name: b for b in mod.setup.loop.syslist}["reference"]
    step, ref = driver(fl.module.module.sample_step), reference_driver(reference.kernels.out)
    p_ref = np.asarray(kernel_vector(reference, {}), float)
    p_rep = np.asarray(kernel_vector(replay, {}), float)
    empty = np.zeros(0)
    h, sub = fl.settings["dt"], fl.settings["substeps"]

    def once():
        base, _ = _ns(ref, times, p_ref, p_rep, empty, empty)
        y, prm = fl.x0.copy(), fl.prm  # nhc_init's state, a fresh workspace
        full, bad = _ns(step, times, y, prm, h, sub)
        if bad >= 0:
            raise RuntimeError(f"a kernel of the replayed loop raised at sample {bad}")
        return full - base, base

    once()  # compiles both
    spent = np.array([once() for _ in range(runs)])
    return float(np.median(spent[:, 0])), float(np.median(spent[:, 1])), dtau


def main(runs: int = 9) -> str:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for label, settings in CASES.items():
            cells = []
            for precision in ("double", "float"):
                folder = Path(tmp) / precision
                mod = export_c(out=folder, precision=precision, sequence_seconds=10.0,
                               **settings)
                cells.append(step_time(folder, precision, runs))
                if precision == "double":
                    fast = numba_step_time(mod, folder, runs)
            dtau = f"{fast[2]:.1e}" if fast[2] else "0"
            rows.append(f"| {label} | {cells[0][0]:.0f} | {cells[1][0]:.0f} | {fast[0]:.0f} | "
                        f"{cells[0][0] / fast[0]:.2f} | {cells[1][0] / fast[0]:.2f} | "
                        f"{cells[0][1]:.0f} / {cells[1][1]:.0f} / {fast[1]:.0f} | {dtau} |")
    cpu = platform.processor() or platform.machine()
    return "\n".join([
        "# The C export: host time per step, and the toolbox's compiled step",
        "",
        f"`PYTHONPATH=$PWD python benchmarks/export_step_time.py {runs}` "
        f"({time.strftime('%Y-%m-%d')}, {cpu}, gcc -O2, a machine shared with other jobs).",
        "",
        f"Median over {runs} runs of a 10 s sequence (10 001 steps) of nanoseconds per "
        "`nhc_step` (the reference `nhc_reference` timed apart and subtracted).",
        "",
        "numba: the same blocks (estimator, controller, delay) stepped by the fast path's "
        "compiled `sample_step` (`nhcontrol.fast.compile`, what a simulation runs once a "
        "sample), fed by a replay of the same sequence, in the same run: CPU time per "
        "sample (`time.process_time_ns`, as `clock()`), the reference's and the replay's "
        "outputs timed apart and subtracted per run, the median of the runs. "
        "max \\|Δτ\\|: the replayed loop's commands against the C double build's [N·m] "
        "(0: the same step).",
        "",
        "| module | C double ns/step | C float ns/step | numba ns/step | C double / numba | "
        "C float / numba | reference ns (C double / C float / numba + replay) | "
        "max \\|Δτ\\| |",
        "|---|---|---|---|---|---|---|---|", *rows, ""])


if __name__ == "__main__":
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 9
    md = main(runs)
    Path(__file__).with_name("export_step_time.md").write_text(md)
    print(md)
