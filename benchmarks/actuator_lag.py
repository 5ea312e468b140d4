"""How far the paper's claims hold as the actuator slows down, and the TurtleBot3 preset's runs.

Run from the repository root::

    python benchmarks/actuator_lag.py               # full horizons (about 10 min cold)
    python benchmarks/actuator_lag.py --quick       # 3 lags, short horizons (a smoke run)
    python benchmarks/actuator_lag.py --out DIR     # default benchmarks/out

Three tables, all on the compiled fast path (``method="auto"``), written to
``DIR/actuator_lag.csv`` with a figure ``DIR/actuator_lag.png``:

``lag``
    The paper's robot and circle (Fig. 4, ±20 % parameters, τd = 5 sin 3t),
    state feedback and the HGO (ε = 0.01, the 40 N m output-feedback bound),
    behind a first-order torque lag T; T = 0 is the ideal actuator.
``motor``
    The TurtleBot3 Burger preset on its circle, behind its DC motors
    (XL430-W250, static-inversion drive) with electrical time constant
    Te = La/R swept (the preset assumes 1 ms; the datasheet does not give it).
``preset``
    The preset's circle and posture, state feedback against the HGO, ideal
    actuator against the motor model.

Columns: the final position error |p − pr| at t_final, its largest value over
the last 5 s (the steady tracking error, which the figure shows), the peak
wheel speed and applied torque, and ``status`` (``ok``, or the error of a run
that diverged).
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

import numpy as np

import nhcontrol
from nhcontrol.exceptions import SimulationError
from nhcontrol.robots import robot

HERE = Path(__file__).resolve().parent
LAGS_MS = (0, 1, 2, 5, 10, 20, 30, 40, 50, 100, 200)
BURGER = "turtlebot3_burger"
COLUMNS = ("table", "reference", "estimator", "actuator", "T_ms", "t_final", "final_error_m",
           "max_error_last5s_m", "peak_wheel_speed", "peak_torque", "status", "wall_s")


def _signal(resp, name):
    return resp.outputs[resp.output_labels.index(name)]


def run(table, reference, estimator, T_ms, t_final=None, **settings) -> dict:
    """One run and its row; a diverged run is a row with its error as the status."""
    actuator = settings.get("actuator") or ("dc_motor" if "robot" in settings else "ideal")
    row = dict(table=table, reference=reference, estimator=estimator, T_ms=T_ms,
               actuator=actuator)
    start = time.perf_counter()
    try:
        resp = nhcontrol.simulate(reference, estimator=estimator, t_final=t_final, **settings)
    except SimulationError as exc:
        return {**row, "status": str(exc).split(";")[0], "wall_s": time.perf_counter() - start}
    error = np.hypot(_signal(resp, "x") - _signal(resp, "x_ref"),
                     _signal(resp, "y") - _signal(resp, "y_ref"))
    torque = "tau_act_r" if "tau_act_r" in resp.output_labels else "tau_r"
    error = np.asarray(error)
    return {**row, "actuator": resp.params["actuator"], "t_final": float(resp.time[-1]),
            "final_error_m": float(error[-1]),
            "max_error_last5s_m": float(error[resp.time >= resp.time[-1] - 5.0].max()),
            "peak_wheel_speed": float(max(np.abs(_signal(resp, "omega_r")).max(),
                                          np.abs(_signal(resp, "omega_l")).max())),
            "peak_torque": float(max(np.abs(_signal(resp, torque)).max(),
                                     np.abs(_signal(resp, torque.replace("_r", "_l"))).max())),
            "status": "ok", "wall_s": time.perf_counter() - start}


def _lag(T_ms):
    return {} if T_ms == 0 else dict(actuator="lag", actuator_params={"T": T_ms * 1e-3})


def lag_table(lags, t_final):
    """The paper's robot behind a torque lag."""
    return [run("lag", "circle", est, T, t_final, **_lag(T))
            for est in ("state", "hgo") for T in lags]


def motor_table(lags, t_final):
    """The Burger behind its motors, electrical time constant swept (0: ideal actuator)."""
    R = robot(BURGER).motor.R
    rows = []
    for est in ("state", "hgo"):
        for T in lags:
            motor = (dict(actuator="ideal") if T == 0 else
                     dict(actuator_params={**robot(BURGER).actuator_params, "La": T * 1e-3 * R}))
            rows.append(run("motor", "circle", est, T, t_final, robot=BURGER, **motor))
    return rows


def preset_table(quick):
    Te_ms = 1.0  # the preset's assumption (docs/robots.md)
    rows = []
    for reference in ("circle", "posture"):
        t_final = 5.0 if quick else None
        for est in ("state", "hgo"):
            rows.append(run("preset", reference, est, 0, t_final, robot=BURGER,
                            actuator="ideal"))
            rows.append(run("preset", reference, est, Te_ms, t_final, robot=BURGER))
    return rows


def figure(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for ax, table, title in ((axes[0], "lag", "paper's robot, circle, torque lag T"),
                             (axes[1], "motor", "TurtleBot3 Burger, circle, motor Te")):
        for est, marker in (("state", "o"), ("hgo", "s")):
            sel = [r for r in rows if r["table"] == table and r["estimator"] == est]
            T = [max(r["T_ms"], 0.3) for r in sel]  # T = 0 (ideal) drawn at 0.3 ms
            err = [r["max_error_last5s_m"] if r["status"] == "ok" else np.nan for r in sel]
            ax.loglog(T, err, marker=marker, label=est)
            for r, t in zip(sel, T):
                if r["status"] != "ok":
                    ax.axvline(t, color="red" if est == "hgo" else "orange", ls=":", lw=1)
        ax.set(xlabel="T [ms] (0.3: ideal)", ylabel="largest position error, last 5 s [m]",
               title=title)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(title="dotted: diverged")
    fig.savefig(path, dpi=120)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=HERE / "out")
    args = parser.parse_args(argv)
    lags = (0, 5, 20) if args.quick else LAGS_MS
    rows = (lag_table(lags, 5.0 if args.quick else None)
            + motor_table(lags, 5.0 if args.quick else None) + preset_table(args.quick))
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "actuator_lag.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, COLUMNS)
        writer.writeheader()
        for r in rows:
            writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v)
                             for k, v in r.items()})
    figure(rows, args.out / "actuator_lag.png")
    for r in rows:
        print(" ".join(f"{k}={r[k]:.4g}" if isinstance(r.get(k), float) else f"{k}={r.get(k)}"
                       for k in COLUMNS if k in r))
    print(f"wrote {args.out / 'actuator_lag.csv'} and {args.out / 'actuator_lag.png'}")


if __name__ == "__main__":
    main()
