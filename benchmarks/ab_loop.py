"""A/B of one tree: the compiled ``loop_rhs`` and one 30 s ``simulate`` (CPU medians, JSON).

Run it alternately in two trees (``PYTHONPATH=<tree> python benchmarks/ab_loop.py``) and
compare the medians of the rounds.
"""

import json
import time

import numpy as np
from numba import njit

import nhcontrol
from nhcontrol import fast
from nhcontrol.simulate import build


@njit
def many(rhs, x, prm, n):  # the compiled rhs called from compiled code, as the solver does
    acc = 0.0
    dx = np.empty(x.shape[0])
    for _ in range(n):
        x[0] += 1e-15
        rhs(0.0, x, prm, dx)
        acc += dx[0]
    return acc


def cpu_median(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.process_time()
        fn()
        times.append(time.process_time() - start)
    return float(np.median(times))


def measure(est: str) -> dict:
    fl = fast.fast_loop(build("circle", estimator=est))
    x, prm, rhs = fl.x0.copy(), fl.prm, fl.module.module.rhs
    many(rhs, x, prm, 10)
    nhcontrol.simulate("circle", estimator=est, t_final=30.0)
    return {f"rhs_{est}_us": 1e6 * cpu_median(lambda: many(rhs, x, prm, 200000), 7) / 200000,
            f"simulate_{est}_ms": 1e3 * cpu_median(
                lambda: nhcontrol.simulate("circle", estimator=est, t_final=30.0), 7)}


if __name__ == "__main__":
    print(json.dumps({k: v for est in ("hgo", "state") for k, v in measure(est).items()}))
