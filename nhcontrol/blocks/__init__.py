"""python-control ``NonlinearIOSystem`` factories, one module per block kind."""

from .estimators import ekf_estimator, hgo_estimator, state_estimator
from .plant import wmr_plant
from .sensors import sensor

__all__ = ["wmr_plant", "state_estimator", "hgo_estimator", "ekf_estimator", "sensor"]
