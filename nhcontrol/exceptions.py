"""The toolbox's errors and warnings, at the bottom of the import graph.

Every user mistake is a :class:`ValueError` (the command line turns it into
one line and exit status 2); a run that fails is a :class:`SimulationError`.
"""

__all__ = ["SimulationError", "ConditionWarning", "RegistryError", "ParameterError",
           "KernelError", "PluginWarning"]


class SimulationError(RuntimeError):
    """A run that diverged, hit a singularity or that the solver gave up on."""


class ConditionWarning(UserWarning):
    """A condition of the paper (C1–C3) does not hold for this run."""


class RegistryError(ValueError):
    """An unknown block or system name, or a name registered twice."""


class ParameterError(ValueError):
    """A gain or parameter with a wrong sign, a NaN, or an unknown name."""


class KernelError(ValueError):
    """A compiled kernel whose signature does not fit its block kind, or a block without one."""


class PluginWarning(RuntimeWarning):
    """An installed plugin (an entry point) that could not be registered, and was skipped."""
