"""Host nanoseconds per ``nhc_step`` of the C export, double and float: export_step_time.md.

Exports each combination with a 10 s stored sequence (10 001 samples of the Python
sampled-data loop), builds the example ``main.c`` with the host gcc (``-O2``, the PIL
flags) and runs its timing mode (``main sequence.csv --time R``: per run, the seconds
of ``clock()`` over the sequence, the reference's own time subtracted); the median of
the runs.

    PYTHONPATH=$PWD python benchmarks/export_step_time.py [RUNS]
"""

from __future__ import annotations

import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from nhcontrol.export import export_c
from nhcontrol.export.pil import CFLAGS, FLOAT_FLAGS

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


def main(runs: int = 9) -> str:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for label, settings in CASES.items():
            cells = []
            for precision in ("double", "float"):
                folder = Path(tmp) / precision
                export_c(out=folder, precision=precision, sequence_seconds=10.0, **settings)
                cells.append(step_time(folder, precision, runs))
            rows.append(f"| {label} | {cells[0][0]:.0f} | {cells[1][0]:.0f} | "
                        f"{cells[0][1]:.0f} / {cells[1][1]:.0f} |")
    cpu = platform.processor() or platform.machine()
    return "\n".join([
        "# The C export: host time per step",
        "",
        f"`PYTHONPATH=$PWD python benchmarks/export_step_time.py {runs}` "
        f"({time.strftime('%Y-%m-%d')}, {cpu}, gcc -O2, a machine shared with other jobs).",
        "",
        f"Median over {runs} runs of a 10 s sequence (10 001 steps) of nanoseconds per "
        "`nhc_step` (the reference `nhc_reference` timed apart and subtracted).",
        "",
        "| module | double ns/step | float ns/step | nhc_reference ns (double / float) |",
        "|---|---|---|---|", *rows, ""])


if __name__ == "__main__":
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 9
    md = main(runs)
    Path(__file__).with_name("export_step_time.md").write_text(md)
    print(md)
