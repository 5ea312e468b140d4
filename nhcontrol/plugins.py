"""Register your own blocks and systems: checked when registered, not in the middle of a run.

Each function makes a registry entry (:mod:`nhcontrol.registry`), adds it,
and builds its block once on the circle (posture for a posture reference)
with the other blocks at their defaults. A kernel whose signature does not
fit (:func:`nhcontrol.blocks.compiled.check_kernels`), a factory that fails
or a block without the contract's signals is refused there, with the
registration undone.

.. code-block:: python

    import nhcontrol
    nhcontrol.register_estimator("mine", build=lambda spec: my_block(spec.nominal))
    nhcontrol.simulate("circle", estimator="mine")   # compiled if my_block has kernels

See ``docs/extending.md`` for a worked example (the super-twisting observer).
"""

from __future__ import annotations

from typing import Any, Callable

from .exceptions import KernelError, RegistryError
from .registry import (CONTROLLERS, ESTIMATORS, REFERENCES, SYSTEMS, ControllerEntry,
                       EstimatorEntry, ReferenceEntry, SystemEntry)
from .blocks.signals import ESTIMATE_SIGNALS
from .simulate import blocks_of
from .spec import resolve

__all__ = ["register_controller", "register_estimator", "register_reference",
           "register_system"]


def _checked(registry, entry, replace: bool, probe: Callable[[], None]):
    registry.check_name(entry.name)  # first: "-rf" or "a b" could never be selected
    previous = registry[entry.name] if replace and entry.name in registry else None
    registry.register(entry, replace=replace)
    try:
        probe()
    except (KernelError, RegistryError):
        _undo(registry, entry.name, previous)
        raise
    except Exception as exc:  # noqa: BLE001 - whatever the user's factory raised
        _undo(registry, entry.name, previous)
        raise RegistryError(f"{registry.kind} {entry.name!r} refused: building its block "
                            f"failed: {type(exc).__name__}: {exc}") from exc
    return entry


def _undo(registry, name, previous):
    registry.unregister(name)
    if previous is not None:
        registry.register(previous)


def _signals(block, needs, kind, name):
    missing = [s for s in needs if s not in block.output_labels]
    if missing:
        raise RegistryError(f"{kind} {name!r} refused: its block lacks the output(s) {missing}")


def register_controller(name: str, build: Callable, gains: Callable[[str], Any], *,
                        coerce: Callable | None = None, check: Callable | None = None,
                        help: str = "", replace: bool = False) -> ControllerEntry:
    """Register a controller.

    Parameters
    ----------
    name : str
        Its name in ``simulate(controller=name)`` and ``--controller``.
    build : callable
        ``build(spec) -> NonlinearIOSystem`` with inputs among the estimate
        and reference signals and outputs ``tau_r, tau_l`` (and, if it has
        them, the diagnostics ``s1, z, s2, D, c1_margin``).
    gains : callable
        ``gains(kind) -> gains`` for ``kind`` ``"tracking"``/``"posture"``; a
        dataclass with a ``tau_max`` field takes the output-feedback torque bound.
    coerce, check : callable, optional
        See :class:`~nhcontrol.registry.ControllerEntry`.
    help : str
        One line for ``--help``.
    replace : bool
        Replace an entry of the same name instead of refusing.

    Raises
    ------
    RegistryError, KernelError
        A name taken, or a block that cannot be built or whose kernels do not fit.
    """
    entry = ControllerEntry(name, build, gains, coerce or (lambda g: g), check, help)

    def probe():
        _signals(build(resolve("circle", controller=name)), ("tau_r", "tau_l"), "controller",
                 name)
    return _checked(CONTROLLERS, entry, replace, probe)


def register_estimator(name: str, build: Callable, *, gains: Callable | None = None,
                       validate: Callable | None = None, measures: bool = True,
                       discrete: bool = False, uses_eps: bool = False, help: str = "",
                       replace: bool = False) -> EstimatorEntry:
    """Register an estimator.

    Parameters
    ----------
    name : str
    build : callable
        ``build(spec) -> NonlinearIOSystem`` with outputs ``x_hat, y_hat,
        theta_hat, v_hat, omega_hat`` and inputs ``x_meas, y_meas,
        theta_meas, tau_r, tau_l`` (or the plant's ``x, y, theta, v, omega``,
        ``measures=False``);
        its ``initial_state`` attribute, if any, is its initial state.
    gains, validate, measures, discrete, uses_eps
        See :class:`~nhcontrol.registry.EstimatorEntry`.
    help : str
    replace : bool

    Raises
    ------
    RegistryError, KernelError
    """
    entry = EstimatorEntry(name, build, gains, validate, measures, discrete, uses_eps,
                           help=help)

    def probe():
        _signals(build(resolve("circle", estimator=name)), ESTIMATE_SIGNALS, "estimator", name)
    return _checked(ESTIMATORS, entry, replace, probe)


def register_reference(name: str, path, *, scenario: Any = None, help: str = "",
                       replace: bool = False) -> ReferenceEntry:
    """Register a reference.

    Parameters
    ----------
    name : str
    path : Path or callable
        A :class:`~nhcontrol.blocks.references.Path` or ``path() -> Path``; a
        path whose kernel is a numba function runs on the fast path.
    scenario : Scenario, optional
        Initial conditions, horizon and the torque bound of its runs; default
        the circle's (tracking gains and start).
    help : str
    replace : bool
    """
    make = (lambda: path) if hasattr(path, "pp") else path  # a Path, or a factory of one
    scenario = REFERENCES["circle"].scenario if scenario is None else scenario
    entry = ReferenceEntry(name, make, scenario, help)

    def probe():
        blocks_of(resolve(name))["reference"]
    return _checked(REFERENCES, entry, replace, probe)


def register_system(entry: SystemEntry, replace: bool = False) -> SystemEntry:
    """Register a system of the class (see :class:`~nhcontrol.registry.SystemEntry`)."""
    def probe():
        blocks_of(resolve("circle", system=entry.name))
    return _checked(SYSTEMS, entry, replace, probe)
