"""The toolbox's errors and warnings, at the bottom of the import graph.

Every user mistake is a :class:`ValueError` (the command line turns it into
one line and exit status 2); a run that fails is a :class:`SimulationError`.
"""

__all__ = ["SimulationError", "ConditionWarning", "RegistryError", "ParameterError",
           "KernelError", "PluginWarning"]


class SimulationError(RuntimeError):
    """A run that diverged, hit a singularity or that the solver gave up on.

    Parameters
    ----------
    message : str, optional
        What happened, in words (:func:`nhcontrol.outcomes.error` writes it).
    outcome : nhcontrol.outcomes.Outcome, optional
        Why it ended (:mod:`nhcontrol.outcomes`); read it, not the message.
    t : float, optional
        When it stopped [s].
    state : array_like, optional
        The loop's state there.

    Attributes
    ----------
    outcome : nhcontrol.outcomes.Outcome or None
        Why it ended (:mod:`nhcontrol.outcomes`); read it, not the message.
    t : float or None
        When it stopped [s].
    state : array or None
        The loop's state there.

    Notes
    -----
    It is a :class:`RuntimeError`, not a :class:`ValueError`: the settings
    were valid, the run failed. The attributes survive pickling, so a
    process worker's failure reaches the parent whole.

    Examples
    --------
    >>> from nhcontrol import SimulationError, Outcome
    >>> err = SimulationError("position left the box", outcome=Outcome.LEFT_BOX, t=1.5)
    >>> err.outcome.label, err.t
    ('position left the box', 1.5)
    >>> import pickle
    >>> pickle.loads(pickle.dumps(err)).outcome
    <Outcome.LEFT_BOX: 2>
    """

    def __init__(self, message: str = "", *, outcome=None, t=None, state=None):
        super().__init__(message)
        self.outcome, self.t, self.state = outcome, t, state

    def __reduce__(self):  # keeps its attributes through pickling (process workers)
        return (_rebuild, (type(self), str(self), self.outcome, self.t, self.state))


def _rebuild(cls, message, outcome, t, state):
    return cls(message, outcome=outcome, t=t, state=state)


class ConditionWarning(UserWarning):
    """A condition of the paper (C1–C3) does not hold for this run.

    A :class:`UserWarning`: the run goes on, but the paper's guarantee does
    not cover it.

    Examples
    --------
    >>> import warnings
    >>> from nhcontrol import ConditionWarning
    >>> with warnings.catch_warnings(record=True) as caught:
    ...     warnings.simplefilter("always")
    ...     warnings.warn("C1 fails: k1 <= 0", ConditionWarning)
    >>> caught[0].category.__name__
    'ConditionWarning'
    """


class RegistryError(ValueError):
    """An unknown block or system name, or a name registered twice.

    A :class:`ValueError`: the command line prints its one line and exits
    with status 2.

    Examples
    --------
    >>> import nhcontrol
    >>> try:
    ...     nhcontrol.robot("no_such_robot")
    ... except nhcontrol.RegistryError as exc:
    ...     print(exc)
    unknown robot 'no_such_robot'; presets: turtlebot3_burger
    >>> issubclass(nhcontrol.RegistryError, ValueError)
    True
    """


class ParameterError(ValueError):
    """A gain or parameter with a wrong sign, a NaN, or an unknown name.

    A :class:`ValueError`: the command line prints its one line and exits
    with status 2.

    Examples
    --------
    >>> import nhcontrol
    >>> try:
    ...     nhcontrol.resolve(gains={"k9": 1.0})
    ... except ValueError as exc:
    ...     print(type(exc).__name__)
    ParameterError
    """


class KernelError(ValueError):
    """A compiled kernel whose signature does not fit its block kind, or a block without one.

    A :class:`ValueError`: ``simulate(method="fast")`` raises it for a loop
    with a block that has no kernels, naming the block.

    Examples
    --------
    >>> from nhcontrol import KernelError
    >>> issubclass(KernelError, ValueError)
    True
    """


class PluginWarning(RuntimeWarning):
    """An installed plugin (an entry point) that could not be registered, and was skipped.

    A :class:`RuntimeWarning`, issued when a registry first loads the entry
    points of its group (``nhcontrol.controllers``, ``nhcontrol.estimators``,
    …; :mod:`nhcontrol.registry`): the other entries work without the plugin.

    Examples
    --------
    >>> import warnings
    >>> from nhcontrol import PluginWarning
    >>> with warnings.catch_warnings(record=True) as caught:
    ...     warnings.simplefilter("always")
    ...     warnings.warn("plugin 'mine' skipped", PluginWarning)
    >>> issubclass(caught[0].category, RuntimeWarning)
    True
    """
