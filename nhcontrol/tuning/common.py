"""What the tuning's modules share: Optuna, imported on first use, and the finished states.

The study (:mod:`~nhcontrol.tuning.study`), its sampler
(:mod:`~nhcontrol.tuning.sampler`), storage (:mod:`~nhcontrol.tuning.storage`),
record (:mod:`~nhcontrol.tuning.report`) and figures
(:mod:`~nhcontrol.tuning.figures`) import Optuna through :func:`load_optuna`, so that
``import nhcontrol.tuning`` does not load it.
"""

from __future__ import annotations

__all__ = ["load_optuna", "FINISHED"]

#: The states of a finished trial (complete or rejected): those ``trials`` counts.
FINISHED = ("COMPLETE", "PRUNED")


def load_optuna():
    """Optuna, imported, with its logging at WARNING."""
    import optuna
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna
