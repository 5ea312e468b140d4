"""Robust gain design: :func:`tune` chooses a loop's gains against Monte Carlo percentiles.

* :mod:`~nhcontrol.tuning.space` - which gains, their log-uniform bounds;
* :mod:`~nhcontrol.tuning.cost` - a trial's draws on the toolbox's executors and
  its robust cost (percentiles of error, effort, chattering);
* :mod:`~nhcontrol.tuning.constraints` - the conditions C1-C3, the observer's
  Hurwitz conditions, the analysis' margins and sample time, the torque and
  the motors' limits: a candidate that violates one is rejected by name;
* :mod:`~nhcontrol.tuning.study` - :func:`tune`: the Optuna study's run, its
  trials' objective, the recheck and the held-out validation;
* :mod:`~nhcontrol.tuning.sampler` - the seeded sampler (TPE, random search,
  NSGA-II) and why;
* :mod:`~nhcontrol.tuning.storage` - the study's storage (SQLite under its
  write-ahead log, or any database URL), resume, several workers, and the
  stored settings that refuse a conflicting run;
* :mod:`~nhcontrol.tuning.report` - :class:`TuneResult` and its result set
  (``summary.json``, ``trials.csv``, ``best_gains.json``, ``report.md``);
* :mod:`~nhcontrol.tuning.figures` - ``history.png``, ``importance.png``,
  ``pareto.png``;
* :mod:`~nhcontrol.tuning.common` - what they share (Optuna, loaded on first use).

``nhcontrol tune`` is the command line (``docs/tuning.md``).
"""

from .constraints import CONSTRAINT_NAMES, Constraints, Rejected
from .cost import OBJECTIVES, Evaluation, evaluate, robust_cost
from .report import TUNE_FILES, TuneResult
from .sampler import SAMPLERS
from .space import DEFAULT_GAINS, Bound, SearchSpace, parse_bound, search_space
from .study import ERROR_METRICS, tune

__all__ = ["tune", "TuneResult", "search_space", "SearchSpace", "Bound", "parse_bound",
           "DEFAULT_GAINS", "Constraints", "Rejected", "CONSTRAINT_NAMES", "evaluate",
           "Evaluation", "robust_cost", "OBJECTIVES", "ERROR_METRICS", "SAMPLERS",
           "TUNE_FILES"]
