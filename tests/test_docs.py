"""The Python code of docs/extending.md runs as written."""

import re
from pathlib import Path

from nhcontrol import ESTIMATORS

DOC = Path(__file__).resolve().parents[1] / "docs" / "extending.md"


def test_extending_page_runs(capsys):
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)
    assert len(blocks) >= 4
    namespace = {"__name__": "__main__"}
    try:
        for code in blocks:
            exec(compile(code, str(DOC), "exec"), namespace)  # noqa: S102 - our own docs
    finally:
        if "dirty" in ESTIMATORS:
            ESTIMATORS.unregister("dirty")
    out = capsys.readouterr().out
    assert "fast dirty-derivative filter" in out
    assert "unknown estimator 'kalman'; registered: state, hgo" in out
