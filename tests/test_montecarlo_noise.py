"""Monte Carlo with each draw's own measurement noise (``noise_per_draw``)."""

import numpy as np
import pytest

import nhcontrol as nh
from nhcontrol.exceptions import ParameterError
from nhcontrol.metrics import metrics
from nhcontrol.montecarlo import montecarlo, noise_seed_of
from nhcontrol.spec import resolve

LOOP = dict(reference="circle", estimator="hgo", noise=0.001, t_final=2.0)


@pytest.mark.parametrize("sensor", [{}, {"pose_rate": 500.0, "pose_dropout": 0.1}])
def test_each_draw_is_the_run_of_its_own_noise_seed(sensor):
    """A draw under noise_per_draw is simulate() of its true plant, phase and noise seed:
    the noise tables a draw swaps in are the sensor's own for that seed (both sensors)."""
    mc = montecarlo(3, seed=3, noise_per_draw=True, workers=1, progress=False,
                    **LOOP, **sensor)
    seeds = mc.table["noise_seed"]
    assert list(seeds) == [noise_seed_of(0, i) for i in range(3)]
    assert len(set(seeds)) == 3
    spec = resolve(**LOOP, **sensor)
    for k in range(3):
        true = spec.nominal.__class__(**{n: mc.table[n][k] for n in ("r", "m", "L", "d", "I")})
        params = {**spec.truth_params(true), "dist_phase": mc.table["dist_phase"][k]}
        run = nh.simulate(**LOOP, **sensor, seed=int(seeds[k]), params=params)
        got = metrics(run, transient=1.0)
        for name in ("final_position_error", "max_position_error", "chattering"):
            assert mc.table[name][k] == got[name], name


def test_the_shared_sequence_differs_from_the_drawn_ones():
    shared = montecarlo(3, seed=3, workers=1, progress=False, **LOOP)
    drawn = montecarlo(3, seed=3, noise_per_draw=True, workers=1, progress=False, **LOOP)
    assert "noise_seed" not in shared.table
    np.testing.assert_array_equal(shared.table["m"], drawn.table["m"])  # the same plants
    assert not np.array_equal(shared.table["final_position_error"],
                              drawn.table["final_position_error"])
    assert drawn.summary["settings"]["noise_per_draw"] is True


def test_noise_per_draw_needs_noise():
    with pytest.raises(ParameterError, match="needs measurement noise"):
        montecarlo(2, reference="circle", estimator="hgo", t_final=1.0, noise_per_draw=True,
                   progress=False)
