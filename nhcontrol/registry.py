"""Registries of the controllers, estimators, references, systems and actuators of a loop.

One registry per kind, like SciPy's ``solve_ivp`` ``METHODS`` dict: every
place that offers a choice (:func:`nhcontrol.simulate`,
:func:`nhcontrol.montecarlo`, :func:`nhcontrol.analyze`, the command line's
choices and help) reads it from here, so a new block is one new module plus
one registration. Users register at run time with the checked functions of
:mod:`nhcontrol.plugins`:

.. code-block:: python

    import nhcontrol

    nhcontrol.register_estimator("mine", build=lambda spec: my_estimator(...),
                                 gains=lambda kind, eps: {...}, help="my observer")
    nhcontrol.simulate("circle", estimator="mine")

Names are Python identifiers (``--estimator NAME`` takes them). Each
registry is complete when first read: it imports the modules of its
built-in entries first, then registers the installed packages' blocks,
entry points in the groups ``nhcontrol.controllers``,
``nhcontrol.estimators``, ``nhcontrol.references``, ``nhcontrol.systems``
and ``nhcontrol.actuators``. Each entry point names an entry object (or a
function returning one); one that cannot be registered (its module missing,
not an entry, an entry of another group, a factory that raises, a name
taken) is skipped with one :class:`~nhcontrol.exceptions.PluginWarning`
naming its distribution and entry point, and the rest work.
:meth:`Registry.origin` tells where an entry came from and
:attr:`Registry.failures` what was skipped; ``nhcontrol plugins`` lists both.

Each entry carries its block factory, its defaults (the ones the scenarios
use), its gain validation (the blocks apply it to ``params=`` overrides
too), its command-line name and help, and, through its blocks
(:mod:`nhcontrol.blocks.compiled`), its compiled kernels for the fast path.
An estimator's entry carries all its forms too: its discrete-time forms,
its linear equivalent for the analysis (:class:`LinearForm`), its
trade-off chains (:class:`TradeoffForm`) and what it needs of the system,
so outside its own module nothing tests its name.
"""

from __future__ import annotations

import importlib
import re
import sys
import threading
import warnings
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

from .exceptions import PluginWarning, RegistryError

__all__ = ["Registry", "PluginFailure", "ControllerEntry", "EstimatorEntry", "LinearForm",
           "TradeoffForm", "ESTIMATOR_NEEDS", "ReferenceEntry",
           "SystemEntry", "ActuatorEntry", "CONTROLLERS", "ESTIMATORS", "REFERENCES", "SYSTEMS",
           "ACTUATORS", "REGISTRIES"]

E = TypeVar("E")


@dataclass(frozen=True)
class ControllerEntry:
    """A registered controller.

    Attributes
    ----------
    name, help : str
        Its name (``simulate(controller=name)``, ``--controller name``) and one line of help.
    build : callable
        ``build(spec) -> NonlinearIOSystem`` from a resolved
        :class:`~nhcontrol.spec.LoopSpec` (its ``gains`` and ``nominal``).
    gains : callable
        ``gains(kind) -> gains``: the defaults for ``kind`` ``"tracking"`` or
        ``"posture"``, the ones the paper's scenarios use.
    coerce : callable
        ``coerce(gains) -> gains``: a user's gains to this controller's type
        (and checked); default: as given.
    check : callable or None
        ``check(spec)``: the controller's own conditions on a run (the
        BSMC's C1–C3); raises ``ValueError`` or warns.
    """

    name: str
    build: Callable[[Any], Any]
    gains: Callable[[str], Any]
    coerce: Callable[[Any], Any] = field(default=lambda g: g)
    check: Callable[[Any], None] | None = None
    help: str = ""


@dataclass(frozen=True)
class LinearForm:
    """What the linear analysis (:mod:`nhcontrol.analysis`) knows of an observer.

    Its linearization at e = 0 as a high-gain observer: per output channel
    the error chain of a polynomial over εi, and −Lη.

    Attributes
    ----------
    equivalent : callable
        ``equivalent(gains) -> dict``: the gains of the high-gain observer
        this observer equals near e = 0, in that observer's names:
        ``h11, h12, h21, h22`` (a pair per channel) or ``a11 … a23`` (a
        cubic), then ``eps1, eps2, L_eta``. Its analytic error poles are −Lη
        and the roots of each channel's polynomial divided by εi.
    exact : bool
        The injection is linear, so the observer *is* that high-gain
        observer (central differences linearize it exactly; the HGO's pole
        checks and ε sweeps apply, with ``equivalent`` the identity). False:
        near e = 0 only (the analysis linearizes with Richardson's
        extrapolation and reports the rule).
    rule : str
        The equivalence in words, for the report (``exact``: unused).
    """

    equivalent: Callable[[Mapping[str, float]], dict]
    exact: bool = False
    rule: str = ""


@dataclass(frozen=True)
class TradeoffForm:
    """How the ε–noise trade-off (:mod:`nhcontrol.analysis.tradeoff`) sets and reads an observer.

    Attributes
    ----------
    settings : callable
        ``settings(eps) -> dict``: the :func:`nhcontrol.simulate` keywords
        that give the observer the trade-off's ε (``{"eps": eps}``, or a
        ``params`` override of the parameter ε stands for).
    gains : callable
        ``gains(gains, eps) -> dict``: its gains at that ε.
    chains : callable
        ``chains(gains) -> [(c1, c2, …), (c1, c2, …)]``: per output channel
        the coefficients of its linear error chain near e = 0, the injection
        gains being cj / ε^j.
    bias : callable
        ``bias(gains, eps, d, frequency) -> float``: the steady amplitude of
        its velocity error [m/s] under an unknown input of amplitude ``d``
        [m/s²] and ``frequency`` [rad/s] in ξ̇2,2 (``inf``: it does not hold).
    label : str
        Its name in the trade-off charts.
    """

    settings: Callable[[float], dict]
    gains: Callable[[Mapping[str, float], float], dict]
    chains: Callable[[Mapping[str, float]], Any]
    bias: Callable[[Mapping[str, float], float, float, float], float]
    label: str = ""


@dataclass(frozen=True)
class EstimatorEntry:
    """A registered estimator.

    Attributes
    ----------
    name, help : str
    build : callable
        ``build(spec) -> NonlinearIOSystem``; the block's
        ``initial_state`` (if any) is its initial state in the loop.
    gains : callable or None
        ``gains(kind, eps) -> dict``: default gains for ``kind`` at
        high-gain parameter ``eps`` (None: the scenario's); None for an
        estimator without gains.
    validate : callable or None
        ``validate(gains_dict)``: raises ``ValueError`` naming a bad gain.
    measures : bool
        It reads the measured pose (needs a sensor; takes an initial
        estimate). False: it reads the plant state (state feedback).
    discrete : bool
        A discrete-time block: the whole loop runs sampled.
    uses_eps : bool
        ``eps`` (the high-gain parameter) applies to it.
    forms : mapping
        Its discrete-time forms, ``{method: form}``, the recommended one
        first; ``form(block, Ts, name) -> NonlinearIOSystem`` makes the
        discrete-time block at sample time ``Ts`` from the continuous block,
        with the extra last input ``meas_fresh``
        (:mod:`nhcontrol.blocks.estimators.discrete`, which has the generic
        ``euler`` and ``rk4`` forms of any block with continuous kernels).
        Empty: none (a sampled loop steps the continuous block by RK4).
    linear : LinearForm or None
        Its linear equivalent for :mod:`nhcontrol.analysis` (None: the
        analysis reports its computed poles alone).
    tradeoff : TradeoffForm or None
        How :mod:`nhcontrol.analysis.tradeoff` sweeps it (None: it does not).
    needs : tuple of str
        What it needs of the system and the loop, checked when a loop is
        resolved: ``"wheels"`` (wheel encoders: a system with wheels; the
        loop gets encoders).
    """

    name: str
    build: Callable[[Any], Any]
    gains: Callable[[str, float | None], dict] | None = None
    validate: Callable[[Mapping[str, float]], Any] | None = None
    measures: bool = True
    discrete: bool = False
    uses_eps: bool = False
    help: str = ""
    forms: Mapping[str, Callable[[Any, float, str], Any]] = field(default_factory=dict)
    linear: LinearForm | None = None
    tradeoff: TradeoffForm | None = None
    needs: tuple[str, ...] = ()


#: What an estimator may need (:attr:`EstimatorEntry.needs`), and what that means.
ESTIMATOR_NEEDS = {"wheels": "wheel encoders (a system with wheels)",
                   "wmr_dynamics": "the WMR's five-state model and its Jacobian"}


@dataclass(frozen=True)
class ReferenceEntry:
    """A registered reference.

    Attributes
    ----------
    name, help : str
    path : callable
        ``path() -> Path`` (:class:`nhcontrol.blocks.references.Path`).
    scenario : Scenario
        Initial pose and estimate, horizon and gain kind of its runs
        (:mod:`nhcontrol.scenarios`).
    """

    name: str
    path: Callable[[], Any]
    scenario: Any
    help: str = ""


@dataclass(frozen=True)
class SystemEntry:
    """A registered system of the class.

    Attributes
    ----------
    name, help : str
    plant : callable
        ``plant(true_params) -> NonlinearIOSystem`` (states first the pose).
    nominal : callable
        ``nominal() -> params``: the nominal parameter object (with
        ``scaled``, ``sample``, ``array`` and ``to_params`` as
        :class:`~nhcontrol.systems.wmr.WMRParameters`).
    blocks : mapping
        ``{(kind, name): build}``: blocks this system needs instead of the
        registered ones (a derived normal form's controller and observers);
        ``kind`` is ``"controller"`` or ``"estimator"``.
    initial_state : callable
        ``initial_state(pose, true_params) -> array``: the plant at rest at ``pose``.
    ofb_tau_max : float or None
        This robot's per-wheel torque bound under output feedback [N·m];
        None: the reference scenario's (40, sized for the paper's robot).
    model : callable or None
        ``model() ->`` the system's normal form, numerically, for the linear
        analysis (:mod:`nhcontrol.analysis`): ``state_labels``,
        ``nf_rhs(z, tau, taud, p)``, ``state_from_normal(z, p)``,
        ``normal_from_state(x, p)``, ``linearizing_torque(u, z, p)`` and
        ``pose_state(pose)``, as :class:`~nhcontrol.systems.wmr.WMRModel` and
        :class:`~nhcontrol.systems.derived.DerivedModel`. None: not analysable.
        Its ``primitives()``, if any, replace the WMR's normal-form kernel in
        every block (:mod:`nhcontrol.systems.model`).
    provides : tuple of str
        What the system offers beyond its normal form, against an entry's
        ``needs``: ``"wheels"`` (wheel speeds ``omega_r, omega_l`` and the
        geometry ``r, L``: odometry), ``"wmr_dynamics"`` (the WMR's
        five-state model: the EKF). A loop that needs what the system lacks
        is refused when it is resolved, naming what is missing.
    """

    name: str
    plant: Callable[[Any], Any]
    nominal: Callable[[], Any]
    initial_state: Callable[[Any, Any], Any]
    blocks: Mapping[tuple[str, str], Callable[[Any], Any]] = field(default_factory=dict)
    ofb_tau_max: float | None = None
    help: str = ""
    model: Callable[[], Any] | None = None
    provides: tuple[str, ...] = ()


@dataclass(frozen=True)
class PluginFailure:
    """An entry point that was not registered (:attr:`Registry.failures`).

    Attributes
    ----------
    group : str
        Its entry-point group.
    entry_point : str
        ``name = value`` as its distribution declares it; empty when the
        distribution's entry points could not be read at all.
    distribution : str
        The distribution's name and version.
    reason : str
        One line: the error loading it, or why its object is not an entry.
    """

    group: str
    entry_point: str
    distribution: str
    reason: str

    def __str__(self) -> str:
        what = f"entry point {self.entry_point}" if self.entry_point else "the entry points"
        return f"{what} of {self.distribution} (group {self.group}): {self.reason}"


class Registry(Generic[E], Mapping[str, E]):
    """Named entries of one kind; an unknown name is an error listing the registered ones.

    The first read (a look-up, ``in``, iteration, ``len``) imports the
    modules that register the built-in entries (``builtins``), then the
    installed plugins (entry points of ``group``): the registry is complete
    however little of the package was imported. A plugin that cannot be
    registered is skipped with one :class:`~nhcontrol.exceptions.PluginWarning`
    naming its distribution and entry point, and kept in :attr:`failures`.

    Parameters
    ----------
    kind : str
        ``"controller"``, ``"estimator"``, ``"reference"``, ``"system"`` or ``"actuator"``.
    entry_type : type
        The entry class this registry holds.
    group : str
        Entry-point group read on first use.
    builtins : sequence of str
        Modules whose import registers the built-in entries.

    See Also
    --------
    nhcontrol.register_controller, nhcontrol.register_estimator,
    nhcontrol.register_reference, nhcontrol.register_system

    Examples
    --------
    The package's registries (:data:`nhcontrol.CONTROLLERS`,
    :data:`nhcontrol.ESTIMATORS`, :data:`nhcontrol.REFERENCES`,
    :data:`nhcontrol.SYSTEMS`, :data:`nhcontrol.ACTUATORS`) are mappings:

    >>> import nhcontrol
    >>> sorted(nhcontrol.CONTROLLERS)
    ['backstepping', 'bsmc']
    >>> "hgo" in nhcontrol.ESTIMATORS, nhcontrol.ESTIMATORS["hgo"].uses_eps
    (True, True)
    >>> nhcontrol.CONTROLLERS.origin("bsmc")
    'built-in (nhcontrol.blocks.bsmc)'
    >>> nhcontrol.CONTROLLERS["nope"]
    Traceback (most recent call last):
    ...
    nhcontrol.exceptions.RegistryError: unknown controller 'nope'; registered: ...
    """

    def __init__(self, kind: str, entry_type: type, group: str, builtins: tuple[str, ...] = ()):
        self.kind, self.entry_type, self.group = kind, entry_type, group
        self.builtins = tuple(builtins)
        self._entries: dict[str, E] = {}
        self._origins: dict[str, str] = {}
        self._failures: list[PluginFailure] = []
        self._loaded = False

    def register(self, entry: E, replace: bool = False) -> E:
        """Add ``entry``; a name registered before is an error unless ``replace``.

        A registration from outside the package first reads the built-in
        entries and the plugins, so its name is checked against them.

        Raises
        ------
        RegistryError
            ``entry`` is not of this registry's entry type, its name is not a
            Python identifier, or the name is taken.
        """
        module = _registering_module()
        builtin = module.partition(".")[0] == __package__
        if not builtin:
            self._load()
        return self._add(entry, replace, f"built-in ({module})" if builtin
                         else f"registered at run time ({module})")

    def check_name(self, name) -> None:
        """Refuse a name that is not a Python identifier (``--estimator NAME`` could not take
        ``-rf``, nor a keyword argument ``a b``)."""
        if not (isinstance(name, str) and name.isidentifier()):
            raise RegistryError(f"{self.kind} name must be a Python identifier (letters, digits "
                                f"and _, not starting with a digit), got {name!r}")

    def unregister(self, name: str) -> None:
        """Remove ``name`` (tests and notebooks that register temporary blocks)."""
        self[name]  # noqa: B018 - the error for unknown names
        del self._entries[name], self._origins[name]

    def origin(self, name: str) -> str:
        """Where entry ``name`` came from: ``built-in (module)``, ``plugin DIST VERSION (entry
        point NAME = VALUE)`` or ``registered at run time (module)``."""
        self[name]  # noqa: B018 - the error for unknown names
        return self._origins[name]

    @property
    def failures(self) -> tuple[PluginFailure, ...]:
        """The plugins of this registry's group that were skipped, in the order read."""
        self._load()
        return tuple(self._failures)

    def _add(self, entry: E, replace: bool, origin: str) -> E:
        if not isinstance(entry, self.entry_type):
            raise RegistryError(f"a {self.kind} registration needs a "
                                f"{self.entry_type.__name__}, got {type(entry).__name__}")
        self.check_name(entry.name)
        if entry.name in self._entries and not replace:
            raise RegistryError(f"{self.kind} {entry.name!r} is already registered; pass "
                                f"replace=True to replace it")
        self._entries[entry.name] = entry
        self._origins[entry.name] = origin
        return entry

    def _load(self) -> None:
        """Once: import the built-in entries' modules, then register the plugins.

        Reads while a built-in module is being imported (in this thread) see
        the entries so far, so loading never starts from inside an import.
        """
        if self._loaded or getattr(_IMPORTING, "depth", 0):
            return
        with _LOCK:
            if self._loaded:
                return
            _IMPORTING.depth = getattr(_IMPORTING, "depth", 0) + 1
            try:
                for module in self.builtins:
                    importlib.import_module(module)
            finally:
                _IMPORTING.depth -= 1
            self._loaded = True  # before the plugins: their modules may read this registry
            for dist, point, error in _entry_points(self.group):
                try:
                    if error is not None:
                        raise error
                    self._add(self._plugin_entry(point), False,
                              f"plugin {dist} (entry point {point.name} = {point.value})")
                except Exception as exc:  # noqa: BLE001 - whatever a broken package raises
                    self._skip(dist, point, exc)

    def _plugin_entry(self, point) -> E:
        """The entry an entry point names: an entry object, or a function returning one."""
        obj = point.load()
        if callable(obj) and not isinstance(obj, self.entry_type):
            try:
                obj = obj()
            except Exception as exc:  # noqa: BLE001
                raise RegistryError(f"its factory raised {type(exc).__name__}: {exc}") from exc
        if not isinstance(obj, self.entry_type):
            kind = type(obj).__name__
            groups = [r.group for r in REGISTRIES if isinstance(obj, r.entry_type)]
            raise RegistryError(f"its object has type {kind}, not {self.entry_type.__name__}"
                                + (f"; a {kind} belongs in group {groups[0]}" if groups else ""))
        return obj

    def _skip(self, dist: str, point, exc: Exception) -> None:
        reason = str(exc) if isinstance(exc, RegistryError) else f"{type(exc).__name__}: {exc}"
        failure = PluginFailure(self.group, f"{point.name} = {point.value}" if point else "",
                                dist, " ".join(reason.split()))
        self._failures.append(failure)
        _, level = _caller((__name__,))  # the warning points at the code that read
        warnings.warn(f"skipped {failure}", PluginWarning, stacklevel=level)

    def __getitem__(self, name: str) -> E:
        self._load()
        try:
            return self._entries[name]
        except (KeyError, TypeError):
            raise RegistryError(f"unknown {self.kind} {name!r}; registered: "
                                f"{', '.join(self._entries)}") from None

    def __contains__(self, name) -> bool:
        self._load()
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        self._load()
        return iter(list(self._entries))

    def __len__(self) -> int:
        self._load()
        return len(self._entries)

    def help(self) -> str:
        """One clause per entry, for command-line help: ``name (help); ...``."""
        return "; ".join(f"{n}: {e.help}" if e.help else n for n, e in self.items())


#: Built-in loading is serialized; its depth per thread stops reads inside it from loading.
_LOCK = threading.RLock()
_IMPORTING = threading.local()


def _registering_module() -> str:
    """The module registering: the first caller outside this module and ``nhcontrol.plugins``."""
    frame, _ = _caller((__name__, f"{__package__}.plugins"))
    return (frame.f_globals.get("__name__") if frame is not None else None) or "?"


def _caller(skip: tuple[str, ...]):
    """The first frame up the stack outside the modules ``skip``, and its ``stacklevel``
    as seen from the function calling this one."""
    frame, level = sys._getframe(1), 1
    while frame is not None and frame.f_globals.get("__name__") in skip:
        frame, level = frame.f_back, level + 1
    return frame, level


def _entry_points(group: str):
    """``(distribution, entry point, error)`` for ``group``, read per distribution.

    One distribution per name, the first on ``sys.path`` (as
    :func:`importlib.metadata.entry_points`); a distribution whose entry
    points cannot be read is one ``(distribution, None, error)``, and the
    others still count.
    """
    from importlib import metadata  # a tenth of a second: only when a registry is read

    seen = set()
    for dist in metadata.distributions():
        label = "a distribution"
        try:
            name = dist.metadata["Name"] or "?"
            label = f"{name} {dist.version}"
            key = re.sub(r"[-_.]+", "-", name).lower()
            if key in seen:
                continue
            seen.add(key)
            points = list(dist.entry_points.select(group=group))
        except Exception as exc:  # noqa: BLE001 - a malformed METADATA or entry_points.txt
            yield label, None, exc
            continue
        for point in points:
            yield label, point, None


CONTROLLERS: Registry[ControllerEntry] = Registry(
    "controller", ControllerEntry, "nhcontrol.controllers",
    builtins=("nhcontrol.blocks.bsmc", "nhcontrol.blocks.backstepping"))
ESTIMATORS: Registry[EstimatorEntry] = Registry(
    "estimator", EstimatorEntry, "nhcontrol.estimators", builtins=("nhcontrol.blocks.estimators",))
REFERENCES: Registry[ReferenceEntry] = Registry(
    "reference", ReferenceEntry, "nhcontrol.references", builtins=("nhcontrol.scenarios",))
SYSTEMS: Registry[SystemEntry] = Registry(
    "system", SystemEntry, "nhcontrol.systems",
    builtins=("nhcontrol.blocks.plant", "nhcontrol.blocks.derived"))


@dataclass(frozen=True)
class ActuatorEntry:
    """A registered actuator (between the torque command and the plant).

    Attributes
    ----------
    name, help : str
    build : callable or None
        ``build(**settings) -> NonlinearIOSystem`` with inputs ``tau_r,
        tau_l, omega_r, omega_l`` and outputs ``tau_act_r, tau_act_l``; it
        checks every value. None: the ideal actuator (no block at all).
    defaults : mapping
        Every setting ``build`` takes, with its default.
    """

    name: str
    build: Callable[..., Any] | None
    defaults: Mapping[str, Any] = field(default_factory=dict)
    help: str = ""


ACTUATORS: Registry[ActuatorEntry] = Registry("actuator", ActuatorEntry, "nhcontrol.actuators",
                                              builtins=("nhcontrol.blocks.actuators",))

#: Every registry, in the order ``nhcontrol plugins`` lists them.
REGISTRIES = (CONTROLLERS, ESTIMATORS, REFERENCES, SYSTEMS, ACTUATORS)
