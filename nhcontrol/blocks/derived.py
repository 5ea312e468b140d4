"""Systems of the class from their J, S, Q, M, V, B, registered like the WMR.

:func:`derived_system` makes a :class:`~nhcontrol.registry.SystemEntry` from
a :class:`~nhcontrol.systems.nonholonomic.NonholonomicSystem` description:
the plant of Eq. 10, and the BSMC, state pass-through and HGO on the
*derived* normal form (:mod:`nhcontrol.blocks.generic`) in place of the
WMR's closed forms. ``simulate(system=name)``, ``montecarlo`` and
``nhcontrol simulate --system name`` then run it, on the fast path: the
blocks carry numba kernels generated from the sympy expressions (compiled in
memory once per process, so a Monte Carlo runs them on threads). Two are registered: ``wmr_derived`` (the
paper's WMR from its matrices, a check of the closed forms) and
``inertial_ddr`` (a differential drive with wheel and rotor spin inertia,
:func:`~nhcontrol.systems.examples.inertial_ddr_description`).

The symbolic derivation and the kernels' compilation cost seconds, so they run on first use.
"""

from __future__ import annotations

import functools
from typing import Callable

from ..registry import SYSTEMS, SystemEntry
from ..systems.model import DerivedParameters

__all__ = ["DerivedParameters", "derived_system"]


def derived_system(name: str, describe: Callable, help: str = "",
                   ofb_tau_max: float | None = None) -> SystemEntry:
    """A system entry for the description ``describe()`` (a NonholonomicSystem).

    ``ofb_tau_max``: its torque bound under output feedback [N·m] (default
    the scenario's 40).
    """

    @functools.cache
    def model():
        from .generic import (
            DerivedModel,  # sympy: a second to import, seconds to derive
        )
        return DerivedModel(describe())

    def nominal():
        return model().parameters()

    def plant(true):
        from .generic import derived_plant
        return derived_plant(model().system, true.array)

    return SystemEntry(name, plant=plant, nominal=nominal,
                       initial_state=lambda pose, true: model().pose_state(pose),
                       ofb_tau_max=ofb_tau_max, help=help, model=model)


def _wmr():
    from ..systems.wmr_symbolic import wmr_description
    return wmr_description()


def _inertial():
    from ..systems.examples import inertial_ddr_description
    return inertial_ddr_description()


SYSTEMS.register(derived_system("wmr_derived", _wmr,
                                help="the WMR derived from its J, S, Q, M, V, B"))
# 60 N m: its state-feedback posture peak is 49.5 N m (its mass matrix is 49 % heavier)
SYSTEMS.register(derived_system("inertial_ddr", _inertial, ofb_tau_max=60.0,
                                help="a differential drive with wheel and rotor spin inertia"))
