"""A tuning's record: :class:`TuneResult` and its result set.

The rows of ``trials.csv`` (one per trial: state, cost, figures, gains, the
constraint that rejected it), ``summary.json`` (settings, sampler, counts,
rejections by constraint, the best trial, tuning and held-out figures, timing,
versions), ``best_gains.json`` (what ``simulate --gains`` and ``montecarlo
--gains`` read), ``report.md`` and, with several objectives, ``pareto.csv``; all
written as one result set through :func:`nhcontrol.io.result_set`, with the figures
of :mod:`~nhcontrol.tuning.figures`.
"""

from __future__ import annotations

import csv
import io as _io
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

from .common import FINISHED, load_optuna
from .constraints import CONSTRAINT_NAMES
from .cost import MOTOR_COLUMNS
from .figures import tune_figures
from .sampler import SAMPLER_WHY
from .storage import redacted

__all__ = ["TuneResult", "TUNE_FILES", "PARETO_FILES", "ANALYSIS_FIGURES", "trial_rows",
           "best_and_front", "summary_of", "best_gains_of", "timing_of", "versions_of",
           "report"]

#: The files of a tuning's result set (``pareto.png`` and ``pareto.csv`` with several
#: objectives; ``best_gains.json`` when a trial met every constraint).
TUNE_FILES = ("best_gains.json", "trials.csv", "summary.json", "report.md", "history.png",
              "importance.png")
#: The files added with several objectives.
PARETO_FILES = ("pareto.csv", "pareto.png")
#: The analysis' figures a trial may record (:mod:`nhcontrol.tuning.constraints`).
ANALYSIS_FIGURES = ("gain_margin", "disk_margin", "delay_margin", "max_sample_time")


@dataclass
class TuneResult:
    """What :func:`tune` returns.

    Attributes
    ----------
    study : optuna.Study
        The study (its storage holds every trial).
    summary : dict
        ``summary.json``: settings, counts, rejections by constraint, the best
        trial, and tuning and held-out figures of the best and the baseline gains.
    best_gains : dict or None
        ``best_gains.json`` (None if no trial met the constraints): ``gains``
        (the controller's, every field), ``estimator_gains``, and what they
        were tuned for; ``nhcontrol simulate --gains`` and ``montecarlo --gains``
        read it.
    trials : list of dict
        The rows of ``trials.csv``, one per trial.
    pareto : list of dict or None
        With several objectives, the Pareto-optimal trials (``pareto.csv``).

    See Also
    --------
    tune : makes one.

    Examples
    --------
    >>> import nhcontrol
    >>> res = nhcontrol.tune("posture", trials=2, draws=2, t_final=2.0, workers=1,
    ...                      space={"k1": (1.0, 5.0)}, progress=False)
    >>> [row["state"] for row in res.trials]
    ['COMPLETE', 'COMPLETE']
    >>> res.trials[0]["baseline"], res.trials[0]["k1"]  # the first trial: the paper's gains
    (1, 2.5)
    >>> res.files()[:3]
    ['best_gains.json', 'trials.csv', 'summary.json']

    ``res.write(folder)`` writes the files there as one result set.
    """

    study: object
    summary: dict
    best_gains: dict | None
    trials: list
    pareto: list | None = None

    def write(self, out) -> list[Path]:
        """Write the result set into ``out`` (:data:`TUNE_FILES`); returns the paths."""
        from ..io import result_set
        with result_set(out, command="tune", names=self.files()) as rs:
            self.write_into(rs)
        return rs.paths

    def files(self) -> list[str]:
        names = [n for n in TUNE_FILES if n != "best_gains.json" or self.best_gains]
        return names + (list(PARETO_FILES) if self.pareto is not None else [])

    def write_into(self, rs) -> None:
        """Write the files into an open :class:`nhcontrol.io.ResultSet`."""
        from ..io import save_figure, write_json, write_text
        if self.best_gains:
            write_json(self.best_gains, rs.file("best_gains.json"))
        write_text(_csv(self.trials), rs.file("trials.csv"))
        write_json(self.summary, rs.file("summary.json"))
        write_text(report(self.summary), rs.file("report.md"))
        if self.pareto is not None:
            write_text(_csv(self.pareto), rs.file("pareto.csv"))
        for name, fig in tune_figures(self).items():
            save_figure(fig, rs.file(name))


def _csv(rows: list[dict]) -> str:
    names = list(dict.fromkeys(k for r in rows for k in r))
    buf = _io.StringIO()
    w = csv.DictWriter(buf, fieldnames=names, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (repr(float(v)) if isinstance(v, float) else v) for k, v in r.items()})
    return buf.getvalue()


# ---------------------------------------------------------------- trials.csv

def trial_rows(study, names: list[str], objectives: list[str]) -> list[dict]:
    """The rows of ``trials.csv``: one per trial of ``study``, its gains ``names``."""
    rows = []
    trials = study.get_trials(deepcopy=False)
    seen = {k for t in trials for k in (t.user_attrs.get("figures") or {})}
    motor = [c for c in MOTOR_COLUMNS if c in seen]
    analysis = [c for c in ANALYSIS_FIGURES if c in seen]
    for t in trials:
        ua = t.user_attrs
        fig = ua.get("figures") or {}
        row = {"number": t.number, "state": t.state.name}
        values = t.values if t.values is not None else [math.nan] * len(objectives)
        if len(objectives) == 1:
            row["cost"] = float(values[0])
        else:
            row.update({o: float(v) for o, v in zip(objectives, values)})
        for k in ("error", "effort", "chattering", "max_peak_torque", *analysis, *motor):
            row[k] = float(fig[k]) if fig.get(k) is not None else math.nan
        row.update({n: float(t.params[n]) if n in t.params else math.nan for n in names})
        row["rejected_by"] = ua.get("rejected_by", "")
        row["reason"] = ua.get("reason", "")
        row["seconds"] = float(fig.get("seconds", math.nan))
        row["baseline"] = int(bool(ua.get("baseline", False)))
        row["worker"] = ua.get("worker", "")
        rows.append(row)
    return rows


def best_and_front(study, objectives: list[str], names: list[str], chosen: dict | None):
    """(the best trial, the Pareto front's rows); (None, None) if no trial is complete.

    One objective: the recheck's choice (``chosen["trial"]``), else the study's best
    trial. Several: of the front, the trial of least first objective; the front's rows
    (``pareto.csv``) have each trial's objectives and gains ``names``.
    """
    complete = [t for t in study.get_trials(deepcopy=False) if t.state.name == "COMPLETE"]
    if not complete:
        return None, None
    if len(objectives) == 1:
        best = study.best_trial if chosen is None or chosen["trial"] is None else next(
            t for t in complete if t.number == chosen["trial"])
        return best, None
    front = sorted(study.best_trials, key=lambda t: (t.values[0], t.number))
    pareto = [{"number": t.number, **dict(zip(objectives, map(float, t.values))),
               **{n: float(t.params[n]) for n in names}} for t in front]
    return front[0], pareto


# -------------------------------------------------------------- summary.json

def _counts(rows: list[dict], target: int) -> dict:
    """The trials by state, and the rejections by constraint (in the constraints' order)."""
    states = [r["state"] for r in rows]
    rejections: dict = {}
    for r in rows:
        if r["state"] == "PRUNED":
            rejections[r["rejected_by"]] = rejections.get(r["rejected_by"], 0) + 1
    return {"target": target, "total": len(rows),
            "finished": states.count("COMPLETE") + states.count("PRUNED"),
            "complete": states.count("COMPLETE"), "rejected": states.count("PRUNED"),
            "failed": states.count("FAIL"), "running": states.count("RUNNING"),
            "rejections": dict(sorted(rejections.items(),
                                      key=lambda kv: CONSTRAINT_NAMES.index(kv[0])
                                      if kv[0] in CONSTRAINT_NAMES else 99))}


def summary_of(rows: list[dict], *, record: dict, name: str, url, objectives: list[str],
               kind: str, seed: int, target: int, constraints, refusal, base, space,
               chosen) -> dict:
    """``summary.json`` before the best trial, its evaluation and the timing are known.

    ``record`` the stored settings, ``name`` and ``url`` the study's, ``kind`` the
    sampler, ``target`` the trials asked, ``refusal`` why the analysis does not apply
    (None: it does), ``base`` the baseline loop, ``chosen`` the recheck's record.
    """
    return {
        "command": "tune", "settings": record,
        "study": {"name": name, "storage": redacted(url), "directions": ["minimize"] *
                  len(objectives), "objectives": objectives, "sampler": kind,
                  "sampler_why": SAMPLER_WHY[kind], "seed": seed},
        "trials": _counts(rows, target),
        "constraints": {**constraints.record(),
                        "analysis": "applies" if refusal is None else f"not applicable: "
                                                                       f"{refusal}",
                        "motor": bool(constraints.motor and base.actuator is not None
                                      and base.actuator.name == "dc_motor")},
        "baseline": {"gains": space.controller, "estimator_gains": space.estimator},
        "recheck": chosen, "best": None, "evaluation": None,
    }


def best_gains_of(best, ctrl: dict, est, base, objectives: list[str], name: str, url,
                  command: str | None) -> dict:
    """``best_gains.json``: the best trial's gains and what they were tuned for."""
    s = base.settings()
    return {"gains": ctrl, "estimator_gains": est, "controller": s["controller"],
            "estimator": s["estimator"], "system": s["system"],
            "reference": s["reference"], "robot": s["robot"],
            "trial": best.number, "values": dict(zip(objectives, map(float, best.values))),
            "study": name, "storage": redacted(url), "command": command}


def timing_of(rows: list[dict], start: float) -> dict:
    """The wall time since ``start`` (``time.perf_counter``) and the mean finished trial's."""
    return {"wall_s": time.perf_counter() - start,
            "mean_trial_s": _mean([r["seconds"] for r in rows if r["state"] in FINISHED])}


def versions_of() -> dict:
    """The versions of the toolbox, its dependencies and Optuna."""
    from ..response import versions
    return {**versions(), "optuna": load_optuna().__version__}


def _mean(values) -> float | None:
    v = [x for x in values if isinstance(x, float) and math.isfinite(x)]
    return sum(v) / len(v) if v else None


# ----------------------------------------------------------------- report.md

def report(summary: dict) -> str:
    """``report.md``: tuning and held-out figures of the best and the baseline gains."""
    s = summary
    ev = s.get("evaluation") or {}
    lines = [f"# Tuning {s['study']['name']}: {s['settings']['loop']['reference']} / "
             f"{s['settings']['loop']['controller']} / {s['settings']['loop']['estimator']}", "",
             f"Cost: P{s['settings']['percentile']:g} of {s['settings']['error']} over the draws"
             + "".join(f" + {w:g} x P{s['settings']['percentile']:g}({k})"
                       for k, w in s["settings"]["weights"].items() if w) + ".",
             f"Trials: {s['trials']['finished']} finished of {s['trials']['target']} "
             f"({s['trials']['complete']} met the constraints, {s['trials']['rejected']} "
             f"rejected, {s['trials']['failed']} failed); sampler {s['study']['sampler']}.", ""]
    if s["trials"]["rejections"]:
        lines.append("Rejections: " + ", ".join(f"{k} {v}" for k, v in
                                                s["trials"]["rejections"].items()) + ".")
        lines.append("")
    if not ev:
        lines.append("No trial met every constraint: no best gains.")
        return "\n".join(lines) + "\n"
    lines += _figures_table(ev)
    rc = s.get("recheck")
    if rc and rc["candidates"]:
        lines += ["", _recheck_line(rc, s["best"]["trial"])]
    lines += ["", f"error: P{s['settings']['percentile']:g} of {s['settings']['error']} [m]; "
              f"effort: P of the integral of |tau| [N m s]; chattering: P of the torque's "
              f"total variation [N m]; max_peak_torque: largest |tau| over the draws [N m].",
              "", "Best gains: " + json.dumps(s["best"]["params"])]
    return "\n".join(lines) + "\n"


def _figures_table(ev: dict) -> list[str]:
    """The table of the best and the baseline gains' figures, tuning and held out."""
    cols = ["error", "effort", "chattering", "max_peak_torque", "failed_draws"]
    lines = ["| draws | gains | " + " | ".join(cols) + " |",
             "|---|---|" + "---|" * len(cols)]
    for where in ("tuning", "held_out"):
        sec = ev[where]
        for who in ("best", "baseline"):
            fig = sec[who]
            lines.append(f"| {where.replace('_', '-')} (seed {sec['seed']}, {sec['draws']}) | "
                         f"{who} | " + " | ".join(_fmt(fig.get(c)) for c in cols) + " |")
    return lines


def _recheck_line(rc: dict, best: int) -> str:
    """How the recheck chose trial ``best``: each candidate's cost, then on fresh draws."""
    return (f"Best: trial {best}, of the {len(rc['candidates'])} "
            f"trials of least cost the one of least cost on {rc['draws']} fresh draws "
            f"(seed {rc['seed']}): "
            + ", ".join(f"trial {c['trial']} {_fmt(c['cost'])} -> "
                        f"{_fmt(c['recheck_cost'])}"
                        + (f" ({c['rejected_by']})" if c["rejected_by"] else "")
                        for c in rc["candidates"]) + "."
            + (f" {rc['note']}." if rc.get("note") else ""))


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, int):
        return str(v)
    return f"{v:.4g}"
