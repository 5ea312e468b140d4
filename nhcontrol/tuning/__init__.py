"""Robust gain design: :func:`tune` chooses a loop's gains against Monte Carlo percentiles.

* :mod:`~nhcontrol.tuning.space` - which gains, their log-uniform bounds;
* :mod:`~nhcontrol.tuning.cost` - a trial's draws on the toolbox's executors and
  its robust cost (percentiles of error, effort, chattering);
* :mod:`~nhcontrol.tuning.constraints` - the conditions C1-C3, the observer's
  Hurwitz conditions, the analysis' margins and sample time, the torque and
  the motors' limits: a candidate that violates one is rejected by name;
* :mod:`~nhcontrol.tuning.study` - the Optuna study: sampler, storage,
  resume, several workers, held-out validation, the result set.

``nhcontrol tune`` is the command line (``docs/tuning.md``).
"""

from .constraints import CONSTRAINT_NAMES, Constraints, Rejected
from .cost import OBJECTIVES, Evaluation, evaluate, robust_cost
from .space import DEFAULT_GAINS, Bound, SearchSpace, parse_bound, search_space
from .study import ERROR_METRICS, SAMPLERS, TUNE_FILES, TuneResult, tune

__all__ = ["tune", "TuneResult", "search_space", "SearchSpace", "Bound", "parse_bound",
           "DEFAULT_GAINS", "Constraints", "Rejected", "CONSTRAINT_NAMES", "evaluate",
           "Evaluation", "robust_cost", "OBJECTIVES", "ERROR_METRICS", "SAMPLERS",
           "TUNE_FILES"]
