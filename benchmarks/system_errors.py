"""Each estimator's and controller's error on a system (default ``inertial_ddr``), as a table.

The scenarios' defaults: the circle (30 s, +20 %, τd) and the posture (10 s)::

    python benchmarks/system_errors.py [system]
"""

import sys

import numpy as np

import nhcontrol

ESTIMATORS = ("state", "hgo", "ehgo", "sta", "ekf", "odometry")


def row(system: str, controller: str, estimator: str, reference: str) -> tuple:
    try:
        r = nhcontrol.simulate(reference, system=system, controller=controller,
                               estimator=estimator)
    except ValueError as exc:  # what the system does not provide, in one line
        return controller, estimator, reference, "refused", str(exc)[:90], ""
    s = dict(zip(r.output_labels, r.outputs))
    e, t = np.hypot(s["x"] - s["x_ref"], s["y"] - s["y_ref"]), r.time
    late = t >= t[-1] - 5
    return (controller, estimator, reference, f"{1000 * e[late].max():.2f}",
            f"{1000 * e[-1]:.2f}", f"{t[-1]:g}")


def main(system: str) -> None:
    print("| controller | estimator | reference | max error, last 5 s [mm] | final [mm] "
          "| t_final [s] |")
    print("|---|---|---|---|---|---|")
    for controller in ("bsmc", "backstepping"):
        for estimator in ESTIMATORS:
            for reference in ("circle", "posture"):
                print("| " + " | ".join(row(system, controller, estimator, reference)) + " |")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "inertial_ddr")
