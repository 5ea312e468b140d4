"""How much computation delay the sampled circle takes, per estimator.

Run from the repository root::

    python benchmarks/computation_delay.py          # writes benchmarks/out/computation_delay.csv

The paper's circle (+20 %, τd), sampled at Ts = 1 ms, with the torques reaching
the wheels n samples after they are computed (``simulate(..., delay=n Ts)``).
Per run: the largest position error over the last half of the 10 s run, and
the torques' total variation there (Σ|Δτr| at the 10 ms samples), which jumps
when the loop starts to chatter. Compare the delay margins of
``nhcontrol analyze`` (the continuous loop broken at the torques).
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np

import nhcontrol
from nhcontrol.exceptions import SimulationError

HERE = Path(__file__).resolve().parent
ESTIMATORS = ("state", "hgo", "ehgo", "sta")
DELAYS = tuple(range(0, 9))  # samples of 1 ms
TS, T_FINAL = 1e-3, 10.0


def run(estimator: str, samples: int) -> dict:
    """One run's steady error [mm] and torque variation [N m], or a divergence."""
    try:
        r = nhcontrol.simulate("circle", estimator=estimator, sample_time=TS,
                               delay=samples * TS or None, t_final=T_FINAL)
    except SimulationError:
        return dict(error_mm=float("nan"), torque_variation=float("nan"), diverged=True)
    sig = dict(zip(r.output_labels, r.outputs))
    late = r.time >= T_FINAL / 2
    err = np.hypot(sig["x"] - sig["x_ref"], sig["y"] - sig["y_ref"])[late]
    return dict(error_mm=1e3 * float(err.max()),
                torque_variation=float(np.abs(np.diff(sig["tau_r"][late])).sum()),
                diverged=False)


def main() -> int:
    rows = []
    for est in ESTIMATORS:
        for n in DELAYS:
            rows.append(dict(estimator=est, delay_ms=1e3 * n * TS, **run(est, n)))
            print(f"{est} delay {n} ms: {rows[-1]['error_mm']:.3g} mm, "
                  f"TV {rows[-1]['torque_variation']:.3g} N m", file=sys.stderr, flush=True)
    out = HERE / "out" / "computation_delay.csv"
    out.parent.mkdir(exist_ok=True)
    with out.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    head = "| estimator | " + " | ".join(f"{n} ms" for n in DELAYS) + " |"
    print(head + "\n|---|" + "---|" * len(DELAYS))
    for est in ESTIMATORS:
        cells = [r for r in rows if r["estimator"] == est]
        print(f"| {est} | " + " | ".join(
            "diverges" if r["diverged"] else f"{r['error_mm']:.3g} mm ({r['torque_variation']:.0f})"
            for r in cells) + " |")
    print(f"\nwrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
