"""The study's sampler, seeded so that a study is a function of its settings and seed.

- **Sampler.** One objective: Optuna's TPE (tree-structured Parzen
  estimator) with ``multivariate=True`` (a joint density over the gains: the
  BSMC's gains act together, k1 against γ1/μ1 in C2, ε against the
  controller's bandwidth) and ``constant_liar=True`` (parallel workers do not
  all sample the same point). TPE is sample-efficient on a budget of tens to
  hundreds of trials, takes pruned (rejected) trials as bad ones, and needs no
  gradient of a noisy, non-smooth percentile. The first 10 trials are random
  (its start-up), the first of all is the baseline (the paper's, or the
  preset's, gains) when it lies within the bounds. ``sampler="random"`` is
  plain random search (a check on TPE). Several objectives: NSGA-II
  (population 20), the standard for a Pareto front.
- **Reproducibility.** The sampler of trial k is seeded with
  ``SeedSequence((seed, k)).generate_state(1)[0]``, k the number of trials
  finished before it, so a study on one worker is a function of its
  settings and seed alone: the same again gives the same trials, and a study
  interrupted and resumed gives the trials the uninterrupted one would.
"""

from __future__ import annotations

import numpy as np

from .common import FINISHED, load_optuna

__all__ = ["SAMPLERS", "SAMPLER_WHY", "STARTUP_TRIALS", "POPULATION", "reseeded_sampler"]

#: Single-objective samplers.
SAMPLERS = ("tpe", "random")
#: Trials of TPE's random start-up; NSGA-II's population.
STARTUP_TRIALS = 10
POPULATION = 20
#: Why each sampler (``summary.json``'s ``sampler_why``).
SAMPLER_WHY = {
    "tpe": "TPE (multivariate, seeded): sample-efficient for tens to hundreds of noisy, "
           "non-smooth evaluations; rejected trials count as bad ones",
    "random": "random search: the baseline sampler TPE should beat",
    "nsga2": "NSGA-II (seeded): the standard evolutionary sampler for a Pareto front"}


def _make_sampler(kind: str, seed: int):
    optuna = load_optuna()
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        if kind == "tpe":
            return optuna.samplers.TPESampler(seed=seed, multivariate=True, constant_liar=True,
                                              n_startup_trials=STARTUP_TRIALS)
        if kind == "random":
            return optuna.samplers.RandomSampler(seed=seed)
        return optuna.samplers.NSGAIISampler(seed=seed, population_size=POPULATION)


def reseeded_sampler(kind: str, seed: int):
    """A sampler that is ``kind``'s, seeded afresh for each trial by how many have finished."""
    optuna = load_optuna()

    class Reseeded(optuna.samplers.BaseSampler):
        def __init__(self):
            self._inner = _make_sampler(kind, seed)

        def before_trial(self, study, trial):
            done = sum(1 for t in study.get_trials(deepcopy=False)
                       if t.state.name in FINISHED)
            state = np.random.SeedSequence((seed, done)).generate_state(1)[0]
            self._inner = _make_sampler(kind, int(state))
            self._inner.before_trial(study, trial)

        def infer_relative_search_space(self, study, trial):
            return self._inner.infer_relative_search_space(study, trial)

        def sample_relative(self, study, trial, search_space):
            return self._inner.sample_relative(study, trial, search_space)

        def sample_independent(self, study, trial, param_name, param_distribution):
            return self._inner.sample_independent(study, trial, param_name, param_distribution)

        def after_trial(self, study, trial, state, values):
            self._inner.after_trial(study, trial, state, values)

        def reseed_rng(self):
            self._inner.reseed_rng()

    return Reseeded()
