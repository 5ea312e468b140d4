"""The toolbox's errors and warnings, at the bottom of the import graph.

Every user mistake is a :class:`ValueError` (the command line turns it into
one line and exit status 2); a run that fails is a :class:`SimulationError`.
"""

__all__ = ["SimulationError", "ConditionWarning", "RegistryError", "ParameterError",
           "KernelError", "PluginWarning"]


class SimulationError(RuntimeError):
    """A run that diverged, hit a singularity or that the solver gave up on.

    Attributes
    ----------
    outcome : nhcontrol.outcomes.Outcome or None
        Why it ended (:mod:`nhcontrol.outcomes`); read it, not the message.
    t : float or None
        When it stopped [s].
    state : array or None
        The loop's state there.
    """

    def __init__(self, message: str = "", *, outcome=None, t=None, state=None):
        super().__init__(message)
        self.outcome, self.t, self.state = outcome, t, state

    def __reduce__(self):  # keeps its attributes through pickling (process workers)
        return (_rebuild, (type(self), str(self), self.outcome, self.t, self.state))


def _rebuild(cls, message, outcome, t, state):
    return cls(message, outcome=outcome, t=t, state=state)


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
