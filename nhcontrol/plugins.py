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

from collections.abc import Callable, Mapping, Sequence
from typing import Any

from .blocks.signals import ESTIMATE_SIGNALS
from .exceptions import KernelError, RegistryError
from .registry import (
    CONTROLLERS,
    ESTIMATOR_NEEDS,
    ESTIMATORS,
    REFERENCES,
    SYSTEMS,
    ControllerEntry,
    EstimatorEntry,
    LinearForm,
    ReferenceEntry,
    SystemEntry,
    TradeoffForm,
)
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

    Returns
    -------
    ControllerEntry
        The entry registered in :data:`nhcontrol.CONTROLLERS`.

    Raises
    ------
    RegistryError, KernelError
        A name taken, or a block that cannot be built or whose kernels do not fit.

    See Also
    --------
    register_estimator, register_reference, register_system

    Notes
    -----
    The block is built once on the circle when registered; a failure there
    undoes the registration. ``CONTROLLERS.unregister(name)`` removes it.

    Examples
    --------
    The BSMC under a second name:

    >>> import nhcontrol
    >>> bsmc = nhcontrol.CONTROLLERS["bsmc"]
    >>> entry = nhcontrol.register_controller(
    ...     "my_bsmc", bsmc.build, bsmc.gains, coerce=bsmc.coerce, check=bsmc.check,
    ...     help="the BSMC, again")
    >>> nhcontrol.resolve(controller="my_bsmc").controller.help
    'the BSMC, again'
    >>> nhcontrol.register_controller("bsmc", bsmc.build, bsmc.gains)
    Traceback (most recent call last):
    ...
    nhcontrol.exceptions.RegistryError: controller 'bsmc' is already registered; ...
    >>> nhcontrol.CONTROLLERS.unregister("my_bsmc")
    >>> "my_bsmc" in nhcontrol.CONTROLLERS
    False
    """
    entry = ControllerEntry(name, build, gains, coerce or (lambda g: g), check, help)

    def probe():
        _signals(build(resolve("circle", controller=name)), ("tau_r", "tau_l"), "controller",
                 name)
    return _checked(CONTROLLERS, entry, replace, probe)


def register_estimator(name: str, build: Callable, *, gains: Callable | None = None,
                       validate: Callable | None = None, measures: bool = True,
                       discrete: bool = False, uses_eps: bool = False,
                       help: str = "",
                       forms: Mapping[str, Callable] | None = None,
                       linear: LinearForm | None = None, tradeoff: TradeoffForm | None = None,
                       needs: Sequence[str] = (), replace: bool = False) -> EstimatorEntry:
    """Register an estimator.

    Parameters
    ----------
    name : str
        Its name in ``simulate(estimator=name)`` and ``--estimator``.
    build : callable
        ``build(spec) -> NonlinearIOSystem`` with outputs ``x_hat, y_hat,
        theta_hat, v_hat, omega_hat`` and inputs ``x_meas, y_meas,
        theta_meas, tau_r, tau_l`` (or the plant's ``x, y, theta, v, omega``,
        ``measures=False``);
        its ``initial_state`` attribute, if any, is its initial state.
    gains, validate : callable, optional
        See :class:`~nhcontrol.registry.EstimatorEntry`.
    measures, discrete, uses_eps : bool
        See :class:`~nhcontrol.registry.EstimatorEntry`.
    help : str
        One line for ``--help``.
    forms : mapping, optional
        Its own discrete-time forms, ``{method: form(block, Ts, name)}``, the
        recommended first (see :attr:`~nhcontrol.registry.EstimatorEntry.forms`).
        A continuous block with compiled kernels (``sys.kernels.rhs``) also
        gets ``rk4`` and ``euler`` after them
        (:data:`~nhcontrol.blocks.estimators.discrete.GENERIC_FORMS`), unless
        named here. Each form given here is built once at 1 ms when registered.
    linear : LinearForm, optional
        Its linear equivalent for :mod:`nhcontrol.analysis`.
    tradeoff : TradeoffForm, optional
        How :mod:`nhcontrol.analysis.tradeoff` sweeps it.
    needs : sequence of str
        What it needs of the system (:data:`~nhcontrol.registry.ESTIMATOR_NEEDS`).
    replace : bool
        Replace an entry of the same name instead of refusing.

    Returns
    -------
    EstimatorEntry
        The entry registered in :data:`nhcontrol.ESTIMATORS`, with the
        generic discrete-time forms added if its block has kernels.

    Raises
    ------
    RegistryError, KernelError
        Bad fields, a block that cannot be built, or a form that cannot.

    See Also
    --------
    register_controller, register_reference, register_system

    Notes
    -----
    The block is built once on the circle when registered; a failure there
    undoes the registration. ``ESTIMATORS.unregister(name)`` removes it.

    Examples
    --------
    The high-gain observer under a second name; its compiled kernels give
    it the generic discrete-time forms:

    >>> import nhcontrol
    >>> hgo = nhcontrol.ESTIMATORS["hgo"]
    >>> entry = nhcontrol.register_estimator(
    ...     "my_hgo", hgo.build, gains=hgo.gains, validate=hgo.validate, uses_eps=True,
    ...     help="the HGO, again")
    >>> list(entry.forms), entry.uses_eps
    (['rk4', 'euler'], True)
    >>> nhcontrol.resolve(estimator="my_hgo").estimator.name
    'my_hgo'
    >>> nhcontrol.ESTIMATORS.unregister("my_hgo")
    """
    own = _estimator_fields(name, forms, linear, tradeoff, needs)
    entry = EstimatorEntry(name, build, gains, validate, measures, discrete, uses_eps,
                           help, dict(own), linear, tradeoff,
                           tuple(needs))
    done = [entry]

    def probe():
        from dataclasses import replace as changed

        from .blocks.estimators.discrete import GENERIC_FORMS, discretize
        block = build(resolve("circle", estimator=name))
        _signals(block, ESTIMATE_SIGNALS, "estimator", name)
        kernels = getattr(block, "kernels", None)
        if (not discrete and getattr(kernels, "rhs", None) is not None
                and getattr(block, "isctime", lambda: False)()):
            full = {**own, **{k: f for k, f in GENERIC_FORMS.items() if k not in own}}
            if list(full) != list(own):
                done[0] = ESTIMATORS.register(changed(entry, forms=full), replace=True)
        for method in own:  # the generic forms step the kernel checked above: trusted
            try:
                sys = discretize(block, 1e-3, method, forms=done[0].forms, label=repr(name))
            except (KernelError, RegistryError):
                raise
            except Exception as exc:  # noqa: BLE001 - whatever the user's form raised
                raise RegistryError(f"estimator {name!r} refused: its {method!r} form failed at "
                                    f"Ts = 1 ms: {type(exc).__name__}: {exc}") from exc
            if not (sys.isdtime(strict=True) and sys.dt == 1e-3):
                raise RegistryError(f"estimator {name!r} refused: its {method!r} form is not a "
                                    f"discrete-time block with dt = Ts")
            _signals(sys, ESTIMATE_SIGNALS, "estimator", name)
    _checked(ESTIMATORS, entry, replace, probe)
    return done[0]


def _estimator_fields(name, forms, linear, tradeoff, needs) -> dict:
    """Check the form fields of :func:`register_estimator`; its own forms as a dict."""
    if forms is None:
        forms = {}
    if not isinstance(forms, Mapping):
        raise RegistryError(f"estimator {name!r}: forms must be a mapping {{method: form}}, "
                            f"got {type(forms).__name__}")
    for method, form in forms.items():
        if not (isinstance(method, str) and method.isidentifier() and method != "auto"):
            raise RegistryError(f"estimator {name!r}: form name {method!r} must be a Python "
                                f"identifier other than 'auto'")
        if not callable(form):
            raise RegistryError(f"estimator {name!r}: form {method!r} must be callable "
                                f"form(block, Ts, name), got {type(form).__name__}")
    if linear is not None and not isinstance(linear, LinearForm):
        raise RegistryError(f"estimator {name!r}: linear must be a LinearForm, got "
                            f"{type(linear).__name__}")
    if tradeoff is not None and not isinstance(tradeoff, TradeoffForm):
        raise RegistryError(f"estimator {name!r}: tradeoff must be a TradeoffForm, got "
                            f"{type(tradeoff).__name__}")
    if isinstance(needs, str):
        raise RegistryError(f"estimator {name!r}: needs must be a sequence of names, got the "
                            f"string {needs!r}")
    unknown = [n for n in needs if n not in ESTIMATOR_NEEDS]
    if unknown:
        raise RegistryError(f"estimator {name!r}: unknown need(s) {unknown}; known: "
                            f"{', '.join(ESTIMATOR_NEEDS)}")
    return dict(forms)


def register_reference(name: str, path, *, scenario: Any = None, help: str = "",
                       replace: bool = False) -> ReferenceEntry:
    """Register a reference.

    Parameters
    ----------
    name : str
        Its name in ``simulate(name)`` and ``--reference``.
    path : Path or callable
        A :class:`~nhcontrol.blocks.references.Path` or ``path() -> Path``; a
        path whose kernel is a numba function runs on the fast path.
    scenario : Scenario, optional
        Initial conditions, horizon and the torque bound of its runs; default
        the circle's (tracking gains and start).
    help : str
        One line for ``--help``.
    replace : bool
        Replace an entry of the same name instead of refusing.

    Returns
    -------
    ReferenceEntry
        The entry registered in :data:`nhcontrol.REFERENCES`.

    Raises
    ------
    RegistryError
        A name taken, or a path whose block cannot be built.

    See Also
    --------
    register_controller, register_estimator, register_system

    Examples
    --------
    >>> import nhcontrol
    >>> entry = nhcontrol.register_reference("big_circle", nhcontrol.circle(radius=2.0),
    ...                                      help="a circle of 2 m")
    >>> spec = nhcontrol.resolve("big_circle")
    >>> spec.reference.name, spec.kind
    ('big_circle', 'tracking')
    >>> nhcontrol.REFERENCES.unregister("big_circle")
    """
    make = (lambda: path) if hasattr(path, "pp") else path  # a Path, or a factory of one
    scenario = REFERENCES["circle"].scenario if scenario is None else scenario
    entry = ReferenceEntry(name, make, scenario, help)

    def probe():
        blocks_of(resolve(name))["reference"]
    return _checked(REFERENCES, entry, replace, probe)


def register_system(entry: SystemEntry, replace: bool = False) -> SystemEntry:
    """Register a system of the class.

    Parameters
    ----------
    entry : SystemEntry
        The system: its plant, nominal parameters, initial state and model
        (:class:`~nhcontrol.registry.SystemEntry`).
    replace : bool
        Replace an entry of the same name instead of refusing.

    Returns
    -------
    SystemEntry
        ``entry``, registered in :data:`nhcontrol.SYSTEMS`.

    Raises
    ------
    RegistryError, KernelError
        A name taken, or a loop on the circle that cannot be built.

    See Also
    --------
    register_controller, register_estimator, register_reference

    Examples
    --------
    The WMR under a second name:

    >>> from dataclasses import replace
    >>> import nhcontrol
    >>> wmr = nhcontrol.SYSTEMS["wmr"]
    >>> entry = nhcontrol.register_system(replace(wmr, name="my_wmr", help="the WMR, again"))
    >>> nhcontrol.resolve(system="my_wmr").system.help
    'the WMR, again'
    >>> nhcontrol.SYSTEMS.unregister("my_wmr")
    """
    def probe():
        blocks_of(resolve("circle", system=entry.name))
    return _checked(SYSTEMS, entry, replace, probe)
