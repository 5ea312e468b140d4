"""The start-up benchmark's measurement and table (benchmarks/import_time.py), cheaply."""

import importlib.util
from pathlib import Path

_PATH = Path(__file__).resolve().parent.parent / "benchmarks" / "import_time.py"
_spec = importlib.util.spec_from_file_location("import_time", _PATH)
it = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(it)


def test_an_import_is_timed_inside_a_fresh_interpreter():
    assert 0 < it.time_import("import sys") < 0.5  # the interpreter's start-up is not in it
    assert it.time_command(["-c", "pass"]) > 0


def test_the_table_gives_medians_and_the_ratio_to_python_control():
    times = {label: [3.0, 1.0, 2.0] for label in [*it.IMPORTS, *it.COMMANDS]}
    times["import control"] = [4.0, 4.0, 5.0]
    times["import nhcontrol"] = [0.1, 0.2, 0.3]
    text = it.table(times)
    assert "| `import control` | 4000 ms | 4000-5000 ms | 3 |" in text
    assert "| `nhcontrol --version` | 2000 ms | 1000-3000 ms | 3 |" in text
    assert "`import nhcontrol` / `import control` (medians): 0.05" in text
