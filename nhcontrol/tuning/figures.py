"""A tuning's figures: ``history.png``, ``importance.png`` and ``pareto.png``.

- ``history.png``: each complete trial's cost (or first objective), the best so
  far, and the rejected trials by constraint;
- ``importance.png``: Optuna's importance of each gain (PED-ANOVA), or why there is
  none (fewer than two complete trials);
- ``pareto.png`` (several objectives): the trials and the Pareto front of the first
  two objectives, with the baseline gains'.
"""

from __future__ import annotations

import math

from .common import load_optuna

__all__ = ["tune_figures"]


def tune_figures(res) -> dict:
    """The figures of a :class:`~nhcontrol.tuning.TuneResult`, by file name."""
    s = res.summary
    title = (f"{s['settings']['loop']['reference']} / {s['settings']['loop']['controller']} / "
             f"{s['settings']['loop']['estimator']}: study {s['study']['name']}")
    objectives = s["study"]["objectives"]
    ok = [r for r in res.trials if r["state"] == "COMPLETE"]
    figs = {"history.png": _history_figure(res.trials, ok, objectives, title),
            "importance.png": _importance_figure(res.study, ok, objectives, title)}
    if res.pareto is not None:
        figs["pareto.png"] = _pareto_figure(res.pareto, ok, objectives, s.get("evaluation"),
                                            title)
    return figs


def _history_figure(rows: list[dict], ok: list[dict], objectives: list[str], title: str):
    """Each complete trial's cost, the best so far, the rejected trials by constraint."""
    import matplotlib.pyplot as plt

    key = "cost" if len(objectives) == 1 else objectives[0]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    if ok:
        x = [r["number"] for r in ok]
        y = [r[key] for r in ok]
        ax.plot(x, y, "o", ms=4, color="C0", label=f"{key} (met the constraints)")
        order = sorted(ok, key=lambda r: r["number"])
        best, line = math.inf, []
        for r in order:
            best = min(best, r[key])
            line.append(best)
        ax.step([r["number"] for r in order], line, where="post", color="C3", label="best so far")
        if all(v > 0 for v in y):
            ax.set_yscale("log")
    rejected = [r for r in rows if r["state"] == "PRUNED"]
    for k, name in enumerate(sorted({r["rejected_by"] for r in rejected})):
        xs = [r["number"] for r in rejected if r["rejected_by"] == name]
        ax.plot(xs, [0.02] * len(xs), "|", ms=12, color=f"C{(k + 4) % 10}",
                transform=ax.get_xaxis_transform(), label=f"rejected: {name} ({len(xs)})")
    ax.set(xlabel="trial", ylabel=key, title=title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def _importance_figure(study, ok: list[dict], objectives: list[str], title: str):
    """The gains' importance (of the first objective), or why there is none."""
    import warnings

    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    try:
        optuna = load_optuna()
        if len(ok) < 2:
            raise ValueError(f"{len(ok)} trial(s) met the constraints; importance needs 2")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            imp = optuna.importance.get_param_importances(
                study, target=(lambda t: t.values[0]) if len(objectives) > 1 else None)
        names = list(imp)[::-1]
        ax.barh(names, [imp[n] for n in names], color="C0")
        ax.set(xlabel="importance (PED-ANOVA, normalized)", title=title)
    except Exception as exc:  # noqa: BLE001 - too few trials, constant values: say so
        why = " ".join(str(exc).split()) or type(exc).__name__
        ax.text(0.5, 0.5, f"no importance: {why}", ha="center", va="center", wrap=True,
                transform=ax.transAxes)
        ax.set_axis_off()
    fig.tight_layout()
    return fig


def _pareto_figure(pareto: list[dict], ok: list[dict], objectives: list[str],
                   evaluation: dict | None, title: str):
    """The trials and the front of the first two objectives, and the baseline gains'."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 5))
    a, b = objectives[0], objectives[1]
    ax.plot([r[a] for r in ok], [r[b] for r in ok], "o", ms=4, color="C0", alpha=0.5,
            label="trials")
    front = sorted(pareto, key=lambda r: r[a])
    ax.plot([r[a] for r in front], [r[b] for r in front], "o-", color="C3",
            label="Pareto front")
    if evaluation:
        base = evaluation["tuning"]["baseline"]
        if base.get(a) is not None and base.get(b) is not None:
            ax.plot(base[a], base[b], "k*", ms=12, label="baseline gains")
    ax.set(xlabel=a, ylabel=b, title=title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig
