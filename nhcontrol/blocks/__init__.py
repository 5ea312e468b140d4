"""python-control ``NonlinearIOSystem`` factories, one module per block kind."""

from .backstepping import backstepping_controller
from .estimators import ekf_estimator, hgo_estimator, state_estimator
from .plant import wmr_plant
from .sensors import sensor

#: From :mod:`.generic` (blocks of a derived normal form), imported lazily.
_GENERIC = ("DerivedModel", "derived_plant", "derived_bsmc_controller", "derived_hgo_estimator",
            "derived_state_estimator", "simulate_derived")

__all__ = ["wmr_plant", "state_estimator", "hgo_estimator", "ekf_estimator", "sensor",
           "backstepping_controller",
           *_GENERIC]


def __getattr__(name):
    # generic.py imports sympy (about a second): load it on first use only
    if name in _GENERIC:
        from . import generic
        return getattr(generic, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
