"""The TurtleBot3 Burger preset's realistic runs: motors, 1 ms controller, 1 mm pose noise.

Run from the repository root::

    python benchmarks/robot_runs.py              # every row, full horizons (a few minutes)
    python benchmarks/robot_runs.py --quick      # 10 s horizons (a smoke run)
    python benchmarks/robot_runs.py --out DIR    # default benchmarks/

Every run is ``nhcontrol.simulate(reference, robot="turtlebot3_burger", ...)``:
the preset's gains, torque bound, XL430-W250 motor model (``dc_motor``), its
own circle and posture starts, sampled at the preset's ``sample_time`` (1 ms)
with its pose ``noise`` (1 mm and 1 mrad, white, seed 0). Rows: state
feedback (no noise: it reads the true state), each observer in its
continuous form stepped by RK4 and in its recommended discrete form
(``discretization="auto"``), the EKF, odometry (pose sensor and 4096-count
encoders) at 1 kHz and at a 100 Hz motion-capture rate with 10 ms latency,
and the HGO with a one-sample computation delay. Two more tables on the
posture with the HGO: the noise level σ swept over four seeds, and the
posture law's δ (×1, ×10, ×100 the preset's) against σ (the Python call:
the CLI takes no gains).

Measures (``benchmarks/robot_runs.md`` and ``.csv``), all on the 1 ms output
grid: the steady tracking error, the largest and RMS position error
‖p − p_ref‖ over the last ``STEADY_WINDOW`` seconds (after the transient),
and the final heading error |θ − θ_ref| (wrapped); the peak applied torque
against the motor's stall torque and the peak wheel speed against its
no-load speed; ``status``: ``ok``, or the error of a run that diverged;
and the wall time. Each row carries its ``nhcontrol simulate`` command.
"""

from __future__ import annotations

import argparse
import csv
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

import nhcontrol
from nhcontrol.exceptions import SimulationError
from nhcontrol.robots import robot

HERE = Path(__file__).resolve().parent
BURGER = "turtlebot3_burger"
TB = robot(BURGER)
#: Seconds at the end of a run over which the steady error is measured.
STEADY_WINDOW = 10.0
MOCAP = dict(pose_rate=100, pose_latency=0.01)
ROWS = (  # (label, settings beyond the preset's sampling and noise)
    ("state", dict(estimator="state")),
    ("hgo", dict(estimator="hgo")),
    ("hgo, discrete (zoh)", dict(estimator="hgo", discretization="auto")),
    ("hgo, 1-sample delay", dict(estimator="hgo", delay=TB.sample_time)),
    ("ehgo", dict(estimator="ehgo")),
    ("ehgo, discrete (zoh)", dict(estimator="ehgo", discretization="auto")),
    ("sta", dict(estimator="sta")),
    ("sta, discrete (implicit)", dict(estimator="sta", discretization="auto")),
    ("ekf", dict(estimator="ekf")),
    ("odometry, pose 1 kHz", dict(estimator="odometry")),
    ("odometry, pose 100 Hz + 10 ms", dict(estimator="odometry", **MOCAP)),
    ("hgo, pose 100 Hz + 10 ms", dict(estimator="hgo", **MOCAP)),
)
COLUMNS = ("reference", "run", "seed", "noise", "delta", "t_final", "max_error_m", "rms_error_m",
           "final_error_m", "final_heading_error_rad", "rms_v_error", "rms_omega_error",
           "peak_torque_Nm", "peak_wheel_speed_rad_s", "status", "wall_s", "command")
#: The posture's sensitivity to the noise level: σ [m and rad], seeds, and the
#: final distance from the goal beyond which a run counts as having left it.
SWEEP_NOISE = (0.0, 1e-5, 1e-4, 3e-4, 1e-3, 3e-3)
SWEEP_SEEDS = (0, 1, 2, 3)
LEFT_GOAL = 0.5
#: The posture law's damping δ of G = D/(D² + δ²) against the noise: the preset's, ×10, ×100.
DELTA_SCALES = (1, 10, 100)
DELTA_NOISE = (1e-4, 1e-3, 3e-3)
DELTA_SEEDS = (0, 1)



def settings_of(run_settings: dict) -> dict:
    """The simulate arguments of a row: the preset's sampling and (for an observer) noise."""
    out = dict(robot=BURGER, sample_time=TB.sample_time, **run_settings)
    if out["estimator"] != "state":  # state feedback reads no sensor
        out.setdefault("noise", TB.noise)
    if not out.get("noise"):
        out.pop("noise", None)
    return out


def command(reference: str, settings: dict, t_final=None) -> str:
    """The ``nhcontrol simulate`` line of one run (the Python call where the CLI has no flag)."""
    if "gains" in settings:  # the CLI takes no gains: the call itself
        args = ", ".join(f"{k}={v!r}" for k, v in {**settings, "t_final": t_final}.items()
                         if k != "gains" and v is not None)
        return (f"nhcontrol.simulate({reference!r}, {args}, gains=replace(robot({BURGER!r})"
                f".gains('posture'), delta={settings['gains'].delta:g}))")
    words = ["nhcontrol simulate", f"--reference {reference}"]
    words += [f"--{key.replace('_', '-')} {value:g}" if isinstance(value, float)
              else f"--{key.replace('_', '-')} {value}" for key, value in settings.items()]
    if t_final is not None:
        words.append(f"--t-final {t_final:g}")
    return " ".join(words)


def _signal(resp, name):
    return np.asarray(resp.outputs[resp.output_labels.index(name)])


def _rms(values):
    return float(np.sqrt(np.mean(np.square(values))))


def steady_measures(resp) -> dict:
    """Errors over the last STEADY_WINDOW seconds and at the end; peaks over the whole run."""
    t = resp.time
    window = t >= t[-1] - STEADY_WINDOW
    error = np.hypot(_signal(resp, "x") - _signal(resp, "x_ref"),
                     _signal(resp, "y") - _signal(resp, "y_ref"))
    heading = _signal(resp, "theta")[-1] - _signal(resp, "theta_ref")[-1]
    out = dict(t_final=float(t[-1]), max_error_m=float(error[window].max()),
               rms_error_m=_rms(error[window]), final_error_m=float(error[-1]),
               final_heading_error_rad=abs(math.remainder(float(heading), 2 * math.pi)),
               peak_torque_Nm=max(float(np.abs(_signal(resp, f"tau_act_{w}")).max()) for w in "rl"),
               peak_wheel_speed_rad_s=max(float(np.abs(_signal(resp, f"omega_{w}")).max())
                                          for w in "rl"))
    if "v_hat" in resp.output_labels:  # an estimator: its velocity errors, fed back to the BSMC
        for q in ("v", "omega"):
            out[f"rms_{q}_error"] = _rms((_signal(resp, f"{q}_hat") - _signal(resp, q))[window])
    return out


def run(reference: str, label: str, run_settings: dict, t_final=None) -> dict:
    """One run and its row; a diverged run is a row with its error as the status."""
    settings = settings_of(run_settings)
    row = dict(reference=reference, run=label, seed=settings.get("seed", 0),
               noise=settings.get("noise", 0.0), command=command(reference, settings, t_final))
    start = time.perf_counter()
    try:
        resp = nhcontrol.simulate(reference, t_final=t_final, dt=TB.sample_time, **settings)
    except (SimulationError, ValueError) as exc:  # a kernel's ValueError: a blown-up state
        return {**row, "status": "diverged: " + str(exc).split(";")[0],
                "wall_s": time.perf_counter() - start}
    return {**row, **steady_measures(resp), "status": "ok", "wall_s": time.perf_counter() - start}


def _cell(value, scale=1.0, fmt="{:.3g}"):
    return "–" if value is None or value == "" else fmt.format(float(value) * scale)


def markdown(rows) -> str:
    """The main table: errors in mm and mrad, peaks against the motor's limits, the commands."""
    head = (f"| reference | run | max error, last {STEADY_WINDOW:g} s [mm] | RMS [mm] | "
            "final heading error [mrad] | RMS v̂ − v [m/s] | RMS ω̂ − ω [rad/s] | "
            f"peak torque [N m] (stall {TB.motor.stall_torque:.2g}) | "
            f"peak wheel speed [rad/s] (no-load {TB.motor.no_load_speed:.3g}) | status | "
            "wall [s] |")
    lines = [head, "|" + "---|" * 11]
    for r in rows:
        lines.append("| " + " | ".join([
            r["reference"], r["run"], _cell(r.get("max_error_m"), 1e3),
            _cell(r.get("rms_error_m"), 1e3),
            _cell(r.get("final_heading_error_rad"), 1e3), _cell(r.get("rms_v_error")),
            _cell(r.get("rms_omega_error")), _cell(r.get("peak_torque_Nm")),
            _cell(r.get("peak_wheel_speed_rad_s")), r["status"],
            _cell(r["wall_s"], fmt="{:.1f}")]) + " |")
    lines += ["", "Commands:", ""]
    lines += [f"- {r['reference']}, {r['run']}: `{r['command']}`" for r in rows]
    return "\n".join(lines) + "\n"


def sweep_markdown(rows) -> str:
    """The posture noise sweep: per σ, the final distances from the goal over the seeds."""
    lines = [f"| σ [mm, mrad] | final ‖p‖ per seed {SWEEP_SEEDS} [mm] | seeds that left the goal "
             f"(final ‖p‖ > {LEFT_GOAL * 1e3:g} mm) | command (seed 0) |", "|---|---|---|---|"]
    for noise in SWEEP_NOISE:
        mine = [r for r in rows if r["noise"] == noise]
        finals = [r.get("final_error_m", math.inf) for r in mine]
        lines.append(f"| {noise * 1e3:g} | {', '.join(_cell(f, 1e3) for f in finals)} | "
                     f"{sum(f > LEFT_GOAL for f in finals)} of {len(finals)} | "
                     f"`{mine[0]['command']}` |")
    return "\n".join(lines) + "\n"


def delta_markdown(rows) -> str:
    """The δ sweep: per δ and σ, the final distances from the goal over the seeds."""
    lines = ["| δ | " + " | ".join(f"σ = {n * 1e3:g} mm: final ‖p‖ [mm]" for n in DELTA_NOISE)
             + " |", "|---|" + "---|" * len(DELTA_NOISE)]
    for scale in DELTA_SCALES:
        delta = TB.gains("posture").delta * scale
        cells = [", ".join(_cell(r.get("final_error_m", math.inf), 1e3) for r in rows
                           if r["delta"] == delta and r["noise"] == n) for n in DELTA_NOISE]
        lines.append(f"| {delta:g} | " + " | ".join(cells) + " |")
    example = next(r for r in rows if r["delta"] == delta and r["noise"] == 1e-3 and r["seed"] == 0)
    lines += ["", f"Call (seed 0, σ = 1 mm, δ × {DELTA_SCALES[-1]}): `{example['command']}`"]
    return "\n".join(lines) + "\n"


def _progress(row):
    print(f"{row['reference']:8s} {row['run']:40s} "
          f"max {_cell(row.get('max_error_m'), 1e3):>8s} mm  "
          f"final {_cell(row.get('final_error_m'), 1e3):>8s} mm  {row['status'][:60]}  "
          f"{row['wall_s']:.1f} s", flush=True)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="12 s horizons (a smoke run)")
    parser.add_argument("--out", type=Path, default=HERE, help="output directory")
    args = parser.parse_args(argv)
    t_final = 12.0 if args.quick else None
    rows, sweep = [], []
    for reference in ("circle", "posture"):
        for label, run_settings in ROWS:
            rows.append(run(reference, label, run_settings, t_final))
            _progress(rows[-1])
    for noise in SWEEP_NOISE:
        for seed in SWEEP_SEEDS:
            sweep.append(run("posture", f"hgo, σ = {noise:g}, seed {seed}",
                             dict(estimator="hgo", noise=noise, seed=seed), t_final))
            _progress(sweep[-1])
    deltas = []
    for scale in DELTA_SCALES:
        gains = replace(TB.gains("posture"), delta=TB.gains("posture").delta * scale)
        for noise in DELTA_NOISE:
            for seed in DELTA_SEEDS:
                label = f"hgo, δ = {gains.delta:g}, σ = {noise:g}, seed {seed}"
                deltas.append({**run("posture", label,
                                     dict(estimator="hgo", noise=noise, seed=seed, gains=gains),
                                     t_final), "delta": gains.delta})
                _progress(deltas[-1])
    gains = replace(TB.gains("posture"), delta=TB.gains("posture").delta * DELTA_SCALES[-1])
    for label, run_settings in ROWS:  # the widest δ with every estimator at the preset's noise
        if "pose_rate" not in run_settings and "delay" not in run_settings:
            rows.append(run("posture", f"{label}, δ = {gains.delta:g}",
                            dict(run_settings, gains=gains), t_final))
            _progress(rows[-1])
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "robot_runs.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows({k: r.get(k, "") for k in COLUMNS} for r in rows + sweep + deltas)
    (args.out / "robot_runs.md").write_text(
        "# TurtleBot3 Burger: sampled, noisy runs with the motors\n\n"
        f"Command: `python benchmarks/robot_runs.py`. Sample time {TB.sample_time * 1e3:g} ms, "
        f"pose noise {TB.noise * 1e3:g} mm / {TB.noise * 1e3:g} mrad (seed 0), XL430-W250 motors; "
        f"errors over the last {STEADY_WINDOW:g} s of each run. Analysis: docs/robots.md.\n\n"
        + markdown(rows) + "\n## The posture against the noise level (HGO)\n\n"
        + sweep_markdown(sweep)
        + "\n## The posture's δ against the noise (HGO)\n\n" + delta_markdown(deltas))
    print(f"wrote {args.out / 'robot_runs.md'} and robot_runs.csv")


if __name__ == "__main__":
    main()
