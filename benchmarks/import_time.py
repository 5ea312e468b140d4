"""Start-up time: ``import nhcontrol`` against ``import control``, and the command line's.

Run from the repository root::

    python benchmarks/import_time.py   # 7 repetitions, table into benchmarks/import_time.md
    python benchmarks/import_time.py --repeat 3 --out /tmp/import_time.md

Every measurement is a fresh interpreter (``sys.executable``, the environment
of this process, so ``PYTHONPATH`` picks the tree measured). An import is
timed inside the child (``time.perf_counter`` around the import statement:
no interpreter start-up); a command is the wall time of the whole child, as
a user waits for it, next to the interpreter's own start-up (``python -c
pass``). The measurements run round-robin, ``--repeat`` rounds, so a shared
machine's load hits all of them alike; the table gives the medians, and the
ratio of ``import nhcontrol`` to ``import control``. The compile cache is the
usual one (warm after any earlier run); nothing here compiles.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

#: What is timed inside the child: label -> import statement(s).
IMPORTS = {
    "import control": "import control",
    "import nhcontrol": "import nhcontrol",
    "import nhcontrol; nhcontrol.simulate": "import nhcontrol; nhcontrol.simulate",
}
#: Commands timed whole (``python -c pass``: the interpreter's start-up alone).
COMMANDS = {
    "python -c pass": ["-c", "pass"],
    "nhcontrol --version": ["-m", "nhcontrol", "--version"],
    "nhcontrol --help": ["-m", "nhcontrol", "--help"],
    "nhcontrol simulate --help": ["-m", "nhcontrol", "simulate", "--help"],
}
_TIMED = "import time; _s = time.perf_counter(); {}; print(time.perf_counter() - _s)"


def time_import(statement: str) -> float:
    """Seconds ``statement`` takes in a fresh interpreter (measured inside it)."""
    run = subprocess.run([sys.executable, "-c", _TIMED.format(statement)], capture_output=True,
                         text=True, check=True)
    return float(run.stdout.split()[-1])


def time_command(args: list[str]) -> float:
    """Wall seconds of a fresh interpreter running ``args`` to its exit."""
    start = time.perf_counter()
    subprocess.run([sys.executable, *args], capture_output=True, check=True)
    return time.perf_counter() - start


def measure(repeat: int) -> dict[str, list[float]]:
    """Every measurement ``repeat`` times, round-robin; label -> seconds per round."""
    times: dict[str, list[float]] = {label: [] for label in [*IMPORTS, *COMMANDS]}
    for _ in range(repeat):
        for label, statement in IMPORTS.items():
            times[label].append(time_import(statement))
        for label, args in COMMANDS.items():
            times[label].append(time_command(args))
    return times


def table(times: dict[str, list[float]]) -> str:
    """The markdown table: per measurement its median, range and repetitions; then the ratio."""
    med = {label: statistics.median(ts) for label, ts in times.items()}
    rows = [f"| `{label}` | {1e3 * med[label]:.0f} ms | {1e3 * min(ts):.0f}-"
            f"{1e3 * max(ts):.0f} ms | {len(ts)} |" for label, ts in times.items()]
    ratio = med["import nhcontrol"] / med["import control"]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return "\n".join([
        "# Start-up time: `import nhcontrol` against `import control`", "",
        f"Fresh interpreters, medians of {len(next(iter(times.values())))} round-robin "
        f"repetitions; imports timed inside the child, commands as the wall time of the whole "
        f"child (`python -c pass`: the interpreter alone; `nhcontrol.simulate`: the first use "
        f"of the API, which imports python-control and the blocks). "
        f"Python {platform.python_version()}, {os.cpu_count()} cores "
        f"({platform.machine()}), shared; load average {load:.1f} at the end. Produced by "
        "`python benchmarks/import_time.py`.", "",
        "| measurement | median | range | runs |", "|---|---|---|---|", *rows, "",
        f"**`import nhcontrol` / `import control` (medians): {ratio:.2f}**", ""])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7, help="rounds (default 7)")
    parser.add_argument("--out", type=Path, default=HERE / "import_time.md",
                        help="the markdown table (default benchmarks/import_time.md)")
    args = parser.parse_args(argv)
    text = table(measure(args.repeat))
    args.out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
