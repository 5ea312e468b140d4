"""The tuning goals of issue 25, each a study, judged on held-out draws.

    python benchmarks/tune_goals.py [--only NAME ...] [--work DIR]

Each goal is one ``nhcontrol tune`` command (the user's system, which only a
test file defines, runs through :func:`nhcontrol.tune` after registering it).
The tuned gains go to ``benchmarks/tuned/NAME.json`` with the command that
produced them, and ``benchmarks/tuned/README.md`` gets one row per goal:
its target, the tuned and the baseline gains' figures on the held-out draws
(a seed the study never saw), whether the target holds, and the wall time.
Validate a file again on draws of your own with
``nhcontrol montecarlo --gains benchmarks/tuned/NAME.json --seed S ...``
and the goal's loop settings (its ``command`` in the file).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
TUNED = HERE / "tuned"
ROOT = HERE.parent
#: The docs page of the goals and its figures (each goal's history.png).
PAGE = ROOT / "docs" / "tuning_goals.md"
FIGURES = ROOT / "docs" / "img" / "tuning"  # a benchmark's figures, as img/work_precision.png

#: Controller gains only: a goal that fixes the paper's observer tunes no ε.
BSMC_GAINS = ["k1", "k3", "k4", "gamma1", "gamma2", "mu1", "mu2", "delta"]
BACKSTEPPING_GAINS = None  # its entry's defaults (docs/tuning.md)


def _tune(*gains):
    return [a for g in gains for a in ("--tune", g)]


#: name -> (what the goal asks, the tune arguments, the check on the held-out figures).
#: Every check compares the tuned gains (best) with the baseline on the same draws.
GOALS = {
    "posture_paper_hgo": (
        "posture, the paper's HGO (eps = 0.01), +-20 %, tau_d: P95 final position error "
        "< 1 cm, peak torque no higher than the paper's gains'",
        ["--reference", "posture", "--estimator", "hgo", "--eps", "0.01",
         "--max-peak-torque", "baseline", *_tune(*BSMC_GAINS),
         "--trials", "150", "--draws", "40", "--holdout-draws", "200"],
        lambda b, base: b["error"] < 0.01 and b["max_peak_torque"] <= base["max_peak_torque"]),
    "burger_posture_hgo": (
        "TurtleBot3 Burger posture, sampled at 1 ms, 1 mm / 1 mrad noise, its motors, "
        "the HGO: P95 final position error < 1 cm within the motors' limits (the demand "
        "beyond them in at most 10 % of the samples, the start's transient; the preset's "
        "own gains: 17 %)",
        ["--robot", "turtlebot3_burger", "--reference", "posture", "--estimator", "hgo",
         "--noise", "0.001", "--sample-time", "0.001", "--motor-saturation", "0.10",
         "--recheck", "10", "--trials", "300", "--draws", "40", "--holdout-draws", "100"],
        lambda b, base: b["error"] < 0.01),
    "circle_noise_hgo": (
        "circle, 1 mm / 1 mrad pose noise, the HGO: P95 error after the transient at least "
        "30 % below the paper's gains', at equal or lower chattering",
        ["--reference", "circle", "--estimator", "hgo", "--noise", "0.001",
         "--max-chattering", "baseline", "--recheck", "10",
         "--trials", "600", "--draws", "20", "--holdout-draws", "100"],
        lambda b, base: b["error"] <= 0.7 * base["error"]
        and b["chattering"] <= base["chattering"]),
}
#: The fair comparison: both controllers, the same scenario, budget and cost.
for _ref in ("circle", "posture"):
    for _ctrl, _gains in (("bsmc", BSMC_GAINS), ("backstepping", BACKSTEPPING_GAINS)):
        GOALS[f"compare_{_ref}_{_ctrl}"] = (
            f"{_ref}, state feedback, +-20 %, tau_d, torques bounded at 40 N m: {_ctrl} "
            f"tuned under the comparison's common budget and cost (beside the fixed rule)",
            ["--reference", _ref, "--controller", _ctrl, "--estimator", "state",
             "--tau-max", "40",
             *(_tune(*_gains) if _gains else []),
             "--trials", "100", "--draws", "30", "--holdout-draws", "100"],
            lambda b, base: base["error"] is None or b["error"] <= base["error"])
USER_GOAL = "user_body_drive"


def _command(name, args, work: Path) -> list[str]:
    return ["nhcontrol", "tune", *args, "--seed", "1", "--study", name, "--no-progress",
            "--out", os.path.relpath(work / name, ROOT)]  # run from ROOT


def run_cli_goal(name, args, work: Path) -> tuple[dict, list[str]]:
    cmd = _command(name, args, work)
    done = subprocess.run([sys.executable, "-m", "nhcontrol", *cmd[1:]], cwd=ROOT)
    if done.returncode:  # a study whose trials all broke a constraint: its files say which
        print(f"{name}: nhcontrol tune exited {done.returncode}", flush=True)
    return json.loads((work / name / "summary.json").read_text()), cmd


def run_user_goal(work: Path) -> tuple[dict, list[str]]:
    """The body drive of tests/test_user_system.py, registered here, tuned by the API."""
    import nhcontrol
    from nhcontrol.blocks.derived import derived_system
    spec = importlib.util.spec_from_file_location(
        "user_system", ROOT / "tests" / "test_user_system.py")
    user = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(user)
    nhcontrol.register_system(derived_system(user.NAME, user.body_drive, ofb_tau_max=20.0),
                              replace=True)
    out = work / USER_GOAL
    nhcontrol.tune("posture", system=user.NAME, estimator="state", tau_max=20.0,
                   trials=150, draws=20, seed=1, study=USER_GOAL, out=out, progress=False,
                   holdout_draws=100)
    cmd = ["python", "benchmarks/tune_goals.py", "--only", USER_GOAL]
    return json.loads((out / "summary.json").read_text()), cmd


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", choices=[*GOALS, USER_GOAL], default=None)
    ap.add_argument("--work", type=Path, default=ROOT / "out" / "tune_goals")
    ap.add_argument("--render", action="store_true",
                    help="only write the tables and the page from results.json and --work")
    args = ap.parse_args(argv)
    TUNED.mkdir(exist_ok=True)
    rows_path = TUNED / "results.json"
    rows = json.loads(rows_path.read_text()) if rows_path.exists() else {}
    for name in [] if args.render else args.only or [*GOALS, USER_GOAL]:
        start = time.perf_counter()
        if name == USER_GOAL:
            summary, cmd = run_user_goal(args.work)
            asks = ("a system only a test file defines (the body drive of "
                    "tests/test_user_system.py), posture, state feedback, +-20 %, tau_d, "
                    "torques bounded at 20 N m: tuned end to end")
            met = None
        else:
            asks, tune_args, check = GOALS[name]
            summary, cmd = run_cli_goal(name, tune_args, args.work)
        held = summary["evaluation"]["held_out"]
        if name != USER_GOAL:
            met = bool(held["best"] and check(held["best"], held["baseline"]))
        wall = time.perf_counter() - start
        best = args.work / name / "best_gains.json"
        if best.exists():
            tuned = json.loads(best.read_text())
            tuned["command"] = shlex.join(cmd)
            (TUNED / f"{name}.json").write_text(json.dumps(tuned, indent=2) + "\n")
        FIGURES.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(args.work / name / "history.png", FIGURES / f"{name}_history.png")
        rows[name] = {"asks": asks, "command": shlex.join(cmd), "met": met,
                      "date": time.strftime("%Y-%m-%d"), "best": tuned.get("gains") if
                      best.exists() else None,
                      "wall_s": round(wall, 1), "trials": summary["trials"],
                      "held_out": held, "tuning": summary["evaluation"]["tuning"]}
        rows_path.write_text(json.dumps(rows, indent=1) + "\n")
        verdict = {True: "met", False: "NOT met", None: "-"}[met]
        print(f"{name}: held-out {_figures(held)}; target {verdict}; {wall:.0f} s", flush=True)
    for name, r in rows.items() if args.render else ():
        done = args.work / name / "summary.json"
        if done.exists():
            r.setdefault("date", time.strftime("%Y-%m-%d", time.gmtime(done.stat().st_mtime)))
            FIGURES.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(args.work / name / "history.png", FIGURES / f"{name}_history.png")
    rows_path.write_text(json.dumps(rows, indent=1) + "\n")
    (TUNED / "README.md").write_text(_markdown(rows))
    PAGE.write_text(_page(rows))
    shutil.rmtree(args.work / "__pycache__", ignore_errors=True)
    return 0


def _g(d, key) -> str:
    """A figure, or "failed" where draws failed (no percentile)."""
    v = (d or {}).get(key)
    return "failed" if v is None or v != v else f"{v:.4g}"


def _figures(held) -> str:
    b, base = held["best"], held["baseline"]
    return (f"error {_g(b, 'error')} (baseline {_g(base, 'error')}) "
            f"{base['error_metric']}, chattering {_g(b, 'chattering')} "
            f"(baseline {_g(base, 'chattering')})")


def _markdown(rows) -> str:
    lines = ["# Tuned gains (issue 25)", "",
             "Written by `python benchmarks/tune_goals.py`. Each goal's gains are in "
             "`NAME.json` with the command that produced them. The figures are on the "
             "held-out draws (a root seed and noise seed the study never saw): the tuned "
             "(best) gains against the baseline (the paper's, the preset's or the fixed "
             "rule's) on the same draws. Error in m (P95 of the goal's metric), chattering "
             "the P95 of the torque's total variation in N m.", "",
             "| goal | asks | error: tuned / baseline | chattering: tuned / baseline | "
             "trials (rejected) | met | wall [s] |", "|---|---|---|---|---|---|---|"]
    for name, r in rows.items():
        b, base = r["held_out"]["best"], r["held_out"]["baseline"]
        t = r["trials"]
        met = {True: "yes", False: "**no**", None: "-"}[r["met"]]
        fails = (f" ({base['failed_draws']} draws failed)" if base.get("failed_draws") else "")
        lines.append(
            f"| `{name}` | {r['asks']} | {_g(b, 'error')} / {_g(base, 'error')}{fails} | "
            f"{_g(b, 'chattering')} / {_g(base, 'chattering')} | "
            f"{t.get('finished', t)} ({t.get('rejected', '-')}) | {met} | {r['wall_s']:.0f} |")
    return "\n".join(lines) + "\n"


def _page(rows) -> str:
    """docs/tuning_goals.md: the table, then each goal's command, date and history."""
    table = _markdown(rows).split("\n", 2)[2]  # without its title
    out = ["# Tuning goals, measured", "",
           "The goals of the tuning issue, each one study of `nhcontrol tune` judged on "
           "held-out draws, written by `python benchmarks/tune_goals.py` (the tuned gains: "
           "`benchmarks/tuned/NAME.json`). [](tuning.md) explains the cost, the "
           "constraints, the sampler and the recheck.", "", table.replace(
               "Written by `python benchmarks/tune_goals.py`. ", ""), ""]
    for name, r in rows.items():
        out += [f"## `{name}`", "", r["asks"] + ".", "", "```bash", r["command"], "```", "",
                f"```{{figure}} img/tuning/{name}_history.png", f":alt: {name}: history",
                ":width: 80%", "",
                f"The study's cost per trial, the best so far and the rejections by "
                f"constraint; `{r['command']}`, {r.get('date', '')}.", "```", ""]
    return "\n".join(out)


if __name__ == "__main__":
    sys.exit(main())
