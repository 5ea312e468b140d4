"""How a run ends: one vocabulary for every path, and the error that says so.

Every runner (the compiled integrator, the compiled sampled-data stepper,
python-control's continuous and sampled runs, a Monte Carlo draw) reports its
end as an :class:`Outcome`; a failed run raises a
:class:`~nhcontrol.exceptions.SimulationError` made by :func:`error`, which
carries the outcome, the time and the state, so nothing downstream reads the
message text. The compiled integrator's status codes (``nhcontrol.fast.bdf``
returns ints) are the values of the first members: :func:`outcome` maps a
code to its member, the one place they are translated. The layout follows
SciPy's ``MESSAGES`` of ``scipy/integrate/_ivp/ivp.py``: a code, its message.
"""

from __future__ import annotations

import enum

import numpy as np

from .exceptions import SimulationError

__all__ = ["Outcome", "MESSAGES", "LABELS", "outcome", "error", "describe_state"]


class Outcome(enum.IntEnum):
    """Why a run ended. The values 0–6 are the compiled integrator's status codes.

    Attributes
    ----------
    label : str
        A few words (:data:`LABELS`), as in a Monte Carlo summary's
        ``outcomes`` and ``draws.csv``.
    failed : bool
        Every member but ``OK``.

    See Also
    --------
    nhcontrol.SimulationError : carries the outcome of a failed run.

    Examples
    --------
    >>> from nhcontrol import Outcome
    >>> Outcome(2), Outcome(2).label
    (<Outcome.LEFT_BOX: 2>, 'position left the box')
    >>> Outcome.OK.failed, Outcome.NAN.failed
    (False, True)
    """

    OK = 0
    STEP_TOO_SMALL = 1
    LEFT_BOX = 2
    NAN = 3
    WORK_SPENT = 4
    WALL_SPENT = 5
    FAULTED = 6
    SOLVER_FAILED = 7
    OVERFLOW = 8
    EXCEPTION = 9
    LOST = 10

    @property
    def label(self) -> str:
        """A few words for tables and counts (``draws.csv``'s ``status`` in words)."""
        return LABELS[self]

    @property
    def failed(self) -> bool:
        """True for every outcome but ``OK``."""
        return self is not Outcome.OK


#: Each outcome in a few words (the keys of a Monte Carlo summary's ``outcomes``).
LABELS = {
    Outcome.OK: "ok",
    Outcome.STEP_TOO_SMALL: "step size too small",
    Outcome.LEFT_BOX: "position left the box",
    Outcome.NAN: "NaN in the state",
    Outcome.WORK_SPENT: "work budget spent",
    Outcome.WALL_SPENT: "wall-time budget spent",
    Outcome.FAULTED: "a block failed",
    Outcome.SOLVER_FAILED: "solver failed",
    Outcome.OVERFLOW: "state overflowed",
    Outcome.EXCEPTION: "exception",
    Outcome.LOST: "worker died",
}

#: Each outcome's message, ``"what: why"``; :func:`error` puts the time between the two
#: parts. Fields: ``bound`` [m], ``nfev``, ``max_wall`` [s], ``detail`` (a solver's or a
#: kernel's own words).
MESSAGES = {
    Outcome.OK: "run finished: it reached the end of the horizon",
    Outcome.STEP_TOO_SMALL: "solver failed: step size too small",
    Outcome.LEFT_BOX: "run diverged: position left the {bound:g} m box",
    Outcome.NAN: "run diverged: NaN in the state",
    Outcome.WORK_SPENT: "solver gave up: {nfev} right-hand sides spent, the step size "
                        "collapsed or the work budget (max_nfev) is spent",
    Outcome.WALL_SPENT: "run stopped: the wall-time budget max_wall = {max_wall:g} s is spent",
    Outcome.FAULTED: "a block failed: {detail}",
    Outcome.SOLVER_FAILED: "solver failed: {detail}",
    Outcome.OVERFLOW: "sampled-data run failed: the state overflowed ({detail})",
    Outcome.EXCEPTION: "the run raised: {detail}",
    Outcome.LOST: "the run was lost with its worker: {detail}",
}


def outcome(code) -> Outcome:
    """The :class:`Outcome` of a status code (an integrator's int, a table's float)."""
    return Outcome(int(code))


def describe_state(labels, x, count: int = 8) -> str:
    """``name=value`` of the first ``count`` states, for error messages."""
    return ", ".join(f"{n}={v:.4g}" for n, v in zip(labels, np.asarray(x)[:count]))


def error(what: Outcome, t: float | None = None, t_end: float | None = None, state=None,
          labels=(), **fields) -> SimulationError:
    """The :class:`~nhcontrol.exceptions.SimulationError` of a run that ended with ``what``.

    Parameters
    ----------
    what : Outcome
    t : float, optional
        When the run stopped [s] (None: not known).
    t_end : float, optional
        The horizon it was to reach [s].
    state, labels : array and names, optional
        The state where it stopped, named in the message.
    **fields
        The fields of the outcome's :data:`MESSAGES` template.

    Returns
    -------
    SimulationError
        Its ``outcome``, ``t`` and ``state`` attributes carry what the message says.
    """
    what = Outcome(what)
    head, _, tail = MESSAGES[what].format(**{"detail": "", **fields}).partition(": ")
    if t is not None:
        head += f" at t = {t:.4g} s" + (f" of {t_end:.4g} s" if t_end is not None else "")
    text = f"{head}: {tail}" if tail else head
    if state is not None and len(labels):
        text += f"; state {describe_state(labels, state)}"
    return SimulationError(text, outcome=what, t=t, state=state)
