"""The BSMC vs backstepping comparison: runs, divergence handling, table, figures."""

import numpy as np
import pytest

from nhcontrol.paper.comparison import (
    RunSpec,
    comparison_runs,
    metrics_rows,
    posture_figure,
    run_one,
    table_markdown,
    tracking_figure,
)
from nhcontrol.plotting import plt


def test_the_run_list_covers_figures_and_table():
    keys = [s.key for s in comparison_runs()]
    assert len(keys) == len(set(keys)) == 26
    for key in ("lemniscate/sfb/+20%/bsmc", "posture/sfb/-20%/backstepping",
                "circle/hgo+noise0.001/+20%/backstepping", "lemniscate/hgo+noise0.0001/+20%/bsmc",
                "circle/sfb/nominal/bsmc"):
        assert key in keys


def test_short_runs_table_and_figures():
    runs = {s.key: run_one(s) for s in (
        RunSpec("circle", "bsmc", "+20%", 0.2, True, t_final=11),
        RunSpec("circle", "backstepping", "+20%", 0.2, True, t_final=11),
        RunSpec("posture", "bsmc", "+20%", 0.2, True, t_final=6),
        RunSpec("posture", "backstepping", "+20%", 0.2, True, t_final=6))}
    post = runs["posture/sfb/+20%/backstepping"]
    assert not post.ok and post.t_fail == pytest.approx(1.613, abs=0.01)
    assert post.resp is not None and post.resp.time[-1] == pytest.approx(1.59)  # kept, cut short
    rows = metrics_rows(runs)
    by = {r["key"]: r for r in rows}
    assert by["circle/sfb/+20%/bsmc"]["status"] == "ok"
    assert 0 < by["circle/sfb/+20%/bsmc"]["max_position_error"] < 5e-3
    assert by["posture/sfb/+20%/backstepping"]["status"].startswith("diverged at t = 1.61")
    assert by["posture/sfb/+20%/backstepping"]["max_position_error"] is None
    text = table_markdown(rows)
    assert "| circle | +20% | backstepping | ok |" in text
    assert "posture, +20%: no metrics (backstepping diverged" in text
    pair = lambda p: {c: runs[f"{p}/{c}"] for c in ("bsmc", "backstepping")}  # noqa: E731
    for fig in (tracking_figure(pair("circle/sfb/+20%"), "t"),
                posture_figure(pair("posture/sfb/+20%"), "p")):
        assert len(fig.axes) >= 3
        plt.close(fig)
    assert np.all(np.isfinite(runs["circle/sfb/+20%/backstepping"].resp.outputs))
