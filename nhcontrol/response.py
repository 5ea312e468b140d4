"""What a run returns: python-control's ``TimeResponseData``, with the true body speeds."""

from __future__ import annotations

import functools
import importlib.metadata

import control as ct

from .outcomes import describe_state

__all__ = ["ClosedLoopResponse", "closed_loop_response", "describe_state", "versions"]


class ClosedLoopResponse(ct.TimeResponseData):
    """python-control's ``TimeResponseData`` of a closed loop, with a readable ``plot()``.

    A closed loop has some 27 outputs; ``plot()`` shows the pose and the
    torques unless asked for other ``signals`` (any of ``output_labels``),
    through python-control's own ``time_response_plot``. Everything else
    (``to_pandas()``, indexing by name, ``params``) is python-control's.
    :func:`nhcontrol.plotting.plot_run` is the summary figure.
    """

    #: What :meth:`plot` shows by default.
    PLOT_SIGNALS = ("x", "y", "theta", "tau_r", "tau_l")

    def plot(self, *args, signals=None, **kwargs):
        """``time_response_plot`` of ``signals`` (default :data:`PLOT_SIGNALS`)."""
        names = list(signals or [s for s in self.PLOT_SIGNALS if s in self.output_labels])
        unknown = [n for n in names if n not in self.output_labels]
        if unknown:
            raise ValueError(f"no output(s) {unknown}; outputs: {', '.join(self.output_labels)}")
        rows = [self.output_labels.index(n) for n in names]
        sub = ct.TimeResponseData(self.time, self.outputs[rows], None, None, issiso=False,
                                  output_labels=names, title=self.title, sysname=self.sysname)
        return sub.plot(*args, **kwargs)


def versions() -> dict[str, str]:
    """The versions of nhcontrol and of what it computes with (a run's record)."""
    return dict(_versions())


@functools.lru_cache(maxsize=1)  # reading the metadata costs milliseconds: once per process
def _versions() -> dict[str, str]:
    out = {}
    for dist in ("nhcontrol", "control", "numpy", "scipy", "numba", "filterpy"):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = None
    return out


def closed_loop_response(resp, setup, extra_params: dict | None = None,
                         params: dict | None = None) -> ct.TimeResponseData:
    """``resp`` as a :class:`ClosedLoopResponse` with the run's record.

    The true forward and angular speed ``v, omega`` are the plant block's own
    outputs (it computes them from its state and true parameters).
    ``resp.params`` holds the loop's settings (:meth:`~nhcontrol.spec.LoopSpec.settings`,
    with the run's ``params`` overrides recorded and folded into the gains and
    parameters they change) and ``extra_params`` (the method that ran it, solver counts).
    """
    spec = setup.spec
    return ClosedLoopResponse(
        resp.time, resp.outputs, resp.states, None, issiso=False,
        output_labels=list(resp.output_labels), state_labels=resp.state_labels,
        title=f"{spec.path.name}: {spec.controller.name} + {spec.estimator.name}",
        sysname=setup.loop.name,
        params={**spec.settings(params, setup.loop), **(extra_params or {}),
                "versions": versions()},
        return_x=True)
