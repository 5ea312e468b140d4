"""Generate the site's results: run the commands, write the results page and the gallery.

Run from the repository root (23 minutes on two shared cores at a load of 6, 14 of them
the trade-off sweep; the notebooks another 4)::

    python docs/generate.py               # every command, then results.md and gallery.md
    python docs/generate.py --pages       # only rewrite the two pages from docs/figures/
    python docs/generate.py --notebooks   # execute notebooks/ into docs/notebooks/
    python docs/generate.py --only reproduce simulate-circle   # some of the runs

Each run is an ``nhcontrol`` command line (:data:`RUNS`) writing its result set into
``docs/figures/<name>/``; the script records the wall time of each and the machine in
``docs/figures/runs.json``. ``docs/results.md`` (Table 2, the comparison, the paper's
figures) and ``docs/gallery.md`` (every figure the commands wrote) are written from those
files, each stamped with its date, the versions and the machine. The site build
(``python -m sphinx -W -n -b html docs docs/_build/html``) runs nothing: the pages and
figures are committed.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import subprocess
import sys
import time
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
FIGURES = HERE / "figures"
NOTEBOOKS_OUT = HERE / "notebooks"

#: name -> (the command line's arguments after ``nhcontrol``, what it shows)
RUNS = {
    "reproduce": ("reproduce --out docs/figures/reproduce",
                  "the paper's Figures 2-6, Table 2 and the comparison with [1]"),
    "simulate-circle": ("simulate --reference circle --estimator hgo --uncertainty 0.2 "
                        "--animate --out docs/figures/simulate-circle",
                        "one run: circle, HGO, +20 % parameters, τd"),
    "simulate-posture": ("simulate --reference posture --estimator hgo "
                         "--out docs/figures/simulate-posture",
                         "one run: posture from (5 m, 5 m, 90°), HGO, τd"),
    "montecarlo": ("montecarlo --n 200 --uncertainty 0.2 --reference circle --estimator hgo "
                   "--seed 1 --out docs/figures/montecarlo",
                   "200 draws of every parameter within ±20 %"),
    "analyze-circle": ("analyze --reference circle --estimator hgo "
                       "--out docs/figures/analyze-circle",
                       "the linearized tracking loop: poles, margins, Bode, Nyquist"),
    "analyze-posture": ("analyze --reference posture --estimator hgo "
                        "--out docs/figures/analyze-posture",
                        "the linearized heading loop of the posture"),
    "analyze-tradeoff": ("analyze --reference circle --tradeoff --workers 2 "
                         "--out docs/figures/analyze-tradeoff",
                         "the ε–noise trade-off sweep (360 closed-loop runs)"),
}

#: Captions of the figures, by file name (a figure without one is listed by its name).
CAPTIONS = {
    "fig2.png": "Fig. 2: lemniscate, state feedback, +20 % parameters and τd; BSMC (dashed, "
                "on top) against the backstepping of [1] (wide, light). The inset is the "
                "largest position error in each 1 s window after the transient.",
    "fig2_minus20.png": "Fig. 2 at −20 % parameters.",
    "fig3_lemniscate.png": "Fig. 3 as the paper's text has it: lemniscate, HGO, white pose "
                           "noise σ = 1 mm / 1 mrad. Panel (d) shows the torques' 200 ms "
                           "moving average; the raw torques chatter between the ±40 N·m "
                           "bounds (the chattering column of the comparison table).",
    "fig3_circle.png": "Fig. 3 as the paper's caption has it: circle, HGO, σ = 1 mm. Torques "
                       "as a 200 ms moving average.",
    "fig3_lemniscate_sigma0.0001.png": "Fig. 3, lemniscate, σ = 0.1 mm.",
    "fig3_circle_sigma0.0001.png": "Fig. 3, circle, σ = 0.1 mm.",
    "fig4.png": "Fig. 4: circle, state feedback against output feedback with the HGO and the "
                "extended HGO. (c) v and ω on their own axes; (d) estimation errors, scaled "
                "to what follows the observer's peaking (first 0.5 s).",
    "fig5.png": "Fig. 5: posture, state feedback, +20 % and τd; BSMC against [1], which "
                "diverges at t = 1.6 s.",
    "fig5_minus20.png": "Fig. 5 at −20 % parameters.",
    "fig6.png": "Fig. 6: posture, state against output feedback, torque bound 40 N·m. "
                "(d) estimation errors on labelled twin axes, scaled to after the peaking.",
    "eps_scaling.png": "The HGO's velocity bias under τd, linear in ε; the extended HGO's, "
                       "quadratic, against the formulas.",
    "simulation.png": "`simulate`'s figure: path, tracking errors, torques, velocities. With "
                      "an observer the velocity panel keeps the true velocities in view; the "
                      "title says how far the estimates peak off it.",
    "animation.gif": "`simulate --animate`: the robot and its reference.",
    "envelope_trajectory.png": "Monte Carlo: the envelope of the paths.",
    "envelope_error.png": "Monte Carlo: the envelope of the position error over time.",
    "final_error_hist.png": "Monte Carlo: histogram of the final position error.",
    "hgo_poles.png": "The HGO's linearized error poles against the analytic roots, over ε.",
    "closed_loop_poles.png": "Closed-loop eigenvalues in tracking-error coordinates.",
    "bode_torque.png": "Bode plot, loop broken at one wheel torque at a time.",
    "bode_aux.png": "Bode plot, loop broken at the auxiliary inputs u1, u2.",
    "nyquist_torque.png": "Nyquist plot, loop broken at the wheel torques.",
    "nyquist_aux.png": "Nyquist plot, loop broken at u1, u2.",
    "margins_vs_eps.png": "Gain, phase and disk margins against ε.",
    "heading_poles.png": "The posture's heading subsystem: poles and condition C2.",
    "bode_heading.png": "Bode plot of the heading loop, broken at u1.",
    "nyquist_heading.png": "Nyquist plot of the heading loop.",
    "tradeoff_circle.png": "The ε–noise trade-off on the circle: steady tracking error over "
                           "ε × σ, the best ε per σ, and the theory from the gains.",
    "tradeoff_posture.png": "The same on the posture (a noise limit, not a design chart).",
}

#: The paper's figures on the results page, in order.
RESULT_FIGURES = ("fig2.png", "fig3_lemniscate.png", "fig3_circle.png", "fig4.png",
                  "fig5.png", "fig6.png", "eps_scaling.png")

_PACKAGES = ("nhcontrol", "control", "numpy", "scipy", "numba", "matplotlib", "filterpy")


def machine() -> dict:
    """Where the runs ran: processor, cores, memory, system, Python, package versions."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = None
    try:
        kb = next(int(line.split()[1]) for line in Path("/proc/meminfo").read_text().splitlines()
                  if line.startswith("MemTotal"))
        mem = f"{kb / 2**20:.1f} GiB"
    except (OSError, StopIteration, ValueError):
        pass
    versions = {}
    for name in _PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return {"cpu": cpu, "cores": os.cpu_count(), "memory": mem,
            "system": platform.platform(), "python": platform.python_version(),
            "versions": versions, "commit": _commit()}


def _commit() -> str:
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "describe", "--always", "--dirty"],
                             capture_output=True, text=True, check=True)
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def run_commands(names) -> None:
    """Run each chosen command (from the repository root) and record its wall time."""
    record = _read_runs()
    record["machine"] = machine()
    env = dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
    for name in names:
        args, _ = RUNS[name]
        cmd = [sys.executable, "-m", "nhcontrol", *shlex.split(args)]
        print(f"$ nhcontrol {args}", flush=True)
        start = time.perf_counter()
        subprocess.run(cmd, cwd=ROOT, env=env, check=True)
        wall = time.perf_counter() - start
        record["runs"][name] = {"command": f"nhcontrol {args}", "wall_s": round(wall, 1),
                                "finished": _now(), "load_average": _load(),
                                "commit": record["machine"]["commit"]}
        print(f"  {wall:.0f} s", flush=True)
        (FIGURES / "runs.json").write_text(json.dumps(record, indent=2) + "\n")


def _read_runs() -> dict:
    path = FIGURES / "runs.json"
    if path.exists():
        data = json.loads(path.read_text())
        data.setdefault("runs", {})
        return data
    return {"runs": {}}


def _now() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")


def _load() -> float | None:
    try:
        return round(os.getloadavg()[0], 1)
    except OSError:
        return None



def stamp(record: dict, names) -> list[str]:
    """The stamp of a page: when each run finished, how long it took, on what."""
    m = record.get("machine", {})
    v = m.get("versions", {})
    lines = ["```{admonition} Produced by",
             "`python docs/generate.py`, on "
             f"{m.get('cpu', '?')} ({m.get('cores', '?')} cores, {m.get('memory', '?')}), "
             f"{m.get('system', '?')}, Python {m.get('python', '?')}; "
             + ", ".join(f"{k} {v[k]}" for k in _PACKAGES if k in v) + ".", ""]
    for name in names:
        run = record.get("runs", {}).get(name)
        if run is None:
            continue
        load = run.get("load_average")
        lines.append(f"- `{run['command']}`: finished {run['finished']} at commit "
                     f"`{run.get('commit', m.get('commit', '?'))}`, {run['wall_s']:.0f} s wall"
                     + (f" (load average {load:g})" if load is not None else "") + ".")
    lines.append("```")
    return lines


def _demote(markdown: str, levels: int = 1) -> str:
    """Shift the headings of an included table file down, below the page's own."""
    out = []
    fence = False
    for line in markdown.splitlines():
        if line.startswith("```"):
            fence = not fence
        if not fence and line.startswith("#"):
            line = "#" * levels + line
        out.append(line)
    return "\n".join(out)


def write_results_page(record: dict) -> Path:
    """docs/results.md: Table 2, the comparison and the paper's figures, from reproduce."""
    rep = FIGURES / "reproduce"
    lines = ["# Results", "",
             "The paper's Table 2 and Figures 2-6 as `nhcontrol reproduce` writes them, with "
             "the comparison against the controller of the paper's reference [1]. This page "
             "is generated by `python docs/generate.py` from the files of that run; "
             "[](paper.md) says where and why the numbers differ from the paper's.", ""]
    lines += stamp(record, ["reproduce"]) + [""]
    lines += ["## Table 2 and the posture", ""]
    lines += [_demote((rep / "table2.md").read_text().strip(), 1), ""]
    lines += ["## The paper's figures", ""]
    for name in RESULT_FIGURES:
        if (rep / name).exists():
            lines += [f"```{{figure}} figures/reproduce/{name}", f":alt: {name}", "",
                      CAPTIONS.get(name, name), "```", ""]
    lines += ["## BSMC against backstepping [1]", ""]
    lines += [_demote((rep / "comparison.md").read_text().strip().replace(
        "## BSMC vs backstepping [1] (reconstruction)", "").strip(), 1), ""]
    lines += ["```{note}",
              "In the nominal tracking rows the BSMC's errors (1e-7 to 1e-5 m) are the "
              "integrator's, not the controller's: they move with `rtol` "
              "(`simulate(..., rtol=, atol=)`), so their ratios to backstepping compare "
              "round-off. The other nominal values do not move with `rtol`.", "```", ""]
    path = HERE / "results.md"
    path.write_text("\n".join(lines))
    return path


def gallery_figures() -> dict[str, list[Path]]:
    """Every figure under docs/figures/, by run, in the order of :data:`RUNS`."""
    out = {}
    for name in RUNS:
        folder = FIGURES / name
        if folder.is_dir():
            files = sorted(p for p in folder.iterdir() if p.suffix in (".png", ".gif"))
            if files:
                out[name] = files
    return out


def write_gallery_page(record: dict) -> Path:
    """docs/gallery.md: every figure the commands wrote, with its command and caption."""
    figures = gallery_figures()
    lines = ["# Gallery", "",
             "Every figure the command line writes, from the runs below (generated by "
             "`python docs/generate.py`). Click a figure for full size.", ""]
    lines += stamp(record, list(figures)) + [""]
    for name, files in figures.items():
        args, what = RUNS[name]
        lines += [f"## {name}", "", f"{what[0].upper()}{what[1:]}:", "",
                  "```bash", f"nhcontrol {args}", "```", ""]
        for p in files:
            rel = p.relative_to(HERE).as_posix()
            lines += [f"```{{figure}} {rel}", f":alt: {p.name}", ":width: 100%", "",
                      f"**{p.name}**: {CAPTIONS.get(p.name, p.name)}", "```", ""]
    path = HERE / "gallery.md"
    path.write_text("\n".join(lines))
    return path


def execute_notebooks() -> None:
    """Execute notebooks/*.ipynb (full horizons) into docs/notebooks/, outputs kept."""
    import nbformat
    from nbclient import NotebookClient
    NOTEBOOKS_OUT.mkdir(exist_ok=True)
    work = ROOT / "out" / "docs-notebooks"  # the files the notebooks write land here
    work.mkdir(parents=True, exist_ok=True)
    os.environ["PYTHONPATH"] = str(ROOT)
    os.environ["MPLBACKEND"] = "module://matplotlib_inline.backend_inline"
    for src in sorted((ROOT / "notebooks").glob("*.ipynb")):
        nb = nbformat.read(src, as_version=4)
        start = time.perf_counter()
        NotebookClient(nb, timeout=1800, kernel_name="python3",
                       resources={"metadata": {"path": str(work)}}).execute()
        nb.metadata.pop("widgets", None)
        nbformat.write(nb, NOTEBOOKS_OUT / src.name)
        print(f"{src.name}: {time.perf_counter() - start:.0f} s", flush=True)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", nargs="+", choices=list(RUNS), help="run only these")
    parser.add_argument("--pages", action="store_true", help="only rewrite the two pages")
    parser.add_argument("--notebooks", action="store_true",
                        help="only execute the notebooks into docs/notebooks/")
    args = parser.parse_args(argv)
    if args.notebooks:
        execute_notebooks()
        return 0
    FIGURES.mkdir(exist_ok=True)
    if not args.pages:
        run_commands(args.only or list(RUNS))
    record = _read_runs()
    print("wrote", write_results_page(record), write_gallery_page(record))
    return 0


if __name__ == "__main__":
    sys.exit(main())
