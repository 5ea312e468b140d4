"""python-control ``NonlinearIOSystem`` factories, one module per block kind.

Importing this package registers the built-in blocks (:mod:`nhcontrol.registry`).
"""

from .actuators import dc_motor, rate_limiter, torque_lag
from .backstepping import BacksteppingGains, backstepping_controller
from .bsmc import BSMCGains, bsmc_controller
from .compiled import BlockKernels, compiled_block
from .derived import DerivedParameters, derived_plant, derived_system
from .disturbance import disturbance_source
from .estimators import (
    ehgo_estimator,
    ekf_estimator,
    hgo_estimator,
    observer_estimator,
    sta_estimator,
    state_estimator,
)
from .plant import wmr_plant
from .references import Path, circle, lemniscate, path_from_callable, posture, reference_generator
from .sensors import sensor

#: From :mod:`nhcontrol.systems.derived` (a derived normal form), imported lazily.
_GENERIC = ("DerivedModel",)

__all__ = ["wmr_plant", "reference_generator", "disturbance_source", "sensor",
           "state_estimator", "hgo_estimator", "ehgo_estimator", "ekf_estimator", "sta_estimator",
           "observer_estimator", "bsmc_controller", "backstepping_controller",
           "BSMCGains", "BacksteppingGains", "BlockKernels", "compiled_block",
           "Path", "circle", "lemniscate", "posture", "path_from_callable",
           "DerivedParameters", "derived_system", "derived_plant", "torque_lag", "rate_limiter",
           "dc_motor",
           *_GENERIC]


def __getattr__(name):
    # the derivation imports sympy (about a second): load it on first use only
    if name in _GENERIC:
        from ..systems import derived
        return getattr(derived, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
