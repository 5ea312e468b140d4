"""python-control ``NonlinearIOSystem`` factories, one module per block kind."""

from .plant import wmr_plant

__all__ = ["wmr_plant"]
