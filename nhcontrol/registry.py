"""Registries of the controllers, estimators, references and systems a loop is built from.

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

Installed packages contribute blocks through entry points in the groups
``nhcontrol.controllers``, ``nhcontrol.estimators``, ``nhcontrol.references``
and ``nhcontrol.systems``; each entry point names an entry object (or a
function returning one), registered when the registry is first read.

Each entry carries its block factory, its defaults (the ones the scenarios
use), its gain validation (the blocks apply it to ``params=`` overrides
too), its command-line name and help, and, through its blocks
(:mod:`nhcontrol.blocks.compiled`), its compiled kernels for the fast path.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import metadata
from typing import Any, Callable, Generic, Iterator, Mapping, TypeVar

from .exceptions import RegistryError

__all__ = ["Registry", "ControllerEntry", "EstimatorEntry", "ReferenceEntry", "SystemEntry",
           "ActuatorEntry", "CONTROLLERS", "ESTIMATORS", "REFERENCES", "SYSTEMS", "ACTUATORS"]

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
    follows_plant : mapping
        Block params that take the true plant's values (state feedback
        converts wheel speeds with the true r, L): ``{param: plant name}``.
    discrete_form : callable or None
        ``discrete_form(spec, Ts, method) -> NonlinearIOSystem``: the
        estimator as a discrete-time block at sample time ``Ts``, stepped by
        ``method`` ("auto": its recommended one; see
        :mod:`nhcontrol.blocks.estimators.discrete`), with the extra input
        ``meas_fresh``. None: the forms of
        :mod:`nhcontrol.blocks.estimators.discrete` where it knows the
        estimator (the HGO, the extended HGO, the super-twisting observer,
        by name: that module imports theirs, so they cannot name it back),
        else none (a sampled loop steps the continuous block by RK4).
    """

    name: str
    build: Callable[[Any], Any]
    gains: Callable[[str, float | None], dict] | None = None
    validate: Callable[[Mapping[str, float]], Any] | None = None
    measures: bool = True
    discrete: bool = False
    uses_eps: bool = False
    follows_plant: Mapping[str, str] = field(default_factory=dict)
    help: str = ""
    discrete_form: Callable[[Any, float, str], Any] | None = None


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
        :class:`~nhcontrol.blocks.generic.DerivedModel`. None: not analysable.
    """

    name: str
    plant: Callable[[Any], Any]
    nominal: Callable[[], Any]
    initial_state: Callable[[Any, Any], Any]
    blocks: Mapping[tuple[str, str], Callable[[Any], Any]] = field(default_factory=dict)
    ofb_tau_max: float | None = None
    help: str = ""
    model: Callable[[], Any] | None = None


class Registry(Generic[E], Mapping[str, E]):
    """Named entries of one kind; an unknown name is an error listing the registered ones.

    Parameters
    ----------
    kind : str
        ``"controller"``, ``"estimator"``, ``"reference"`` or ``"system"``.
    entry_type : type
        The entry class this registry holds.
    group : str
        Entry-point group read on first use.
    """

    def __init__(self, kind: str, entry_type: type, group: str):
        self.kind, self.entry_type, self.group = kind, entry_type, group
        self._entries: dict[str, E] = {}
        self._plugins_loaded = False

    def register(self, entry: E, replace: bool = False) -> E:
        """Add ``entry``; a name registered before is an error unless ``replace``."""
        if not isinstance(entry, self.entry_type):
            raise RegistryError(f"a {self.kind} registration needs a "
                                f"{self.entry_type.__name__}, got {type(entry).__name__}")
        name = entry.name
        if not (isinstance(name, str) and name.isidentifier() or _is_cli_name(name)):
            raise RegistryError(f"{self.kind} name must be a word (letters, digits, _ or -), "
                                f"got {name!r}")
        if name in self._entries and not replace:
            raise RegistryError(f"{self.kind} {name!r} is already registered; pass "
                                f"replace=True to replace it")
        self._entries[name] = entry
        return entry

    def unregister(self, name: str) -> None:
        """Remove ``name`` (tests and notebooks that register temporary blocks)."""
        self[name]  # noqa: B018 - the error for unknown names
        del self._entries[name]

    def _load_plugins(self) -> None:
        if self._plugins_loaded:
            return
        self._plugins_loaded = True
        for ep in metadata.entry_points(group=self.group):
            obj = ep.load()
            entry = obj() if callable(obj) and not isinstance(obj, self.entry_type) else obj
            if entry.name not in self._entries:
                self.register(entry)

    def __getitem__(self, name: str) -> E:
        self._load_plugins()
        try:
            return self._entries[name]
        except (KeyError, TypeError):
            raise RegistryError(f"unknown {self.kind} {name!r}; registered: "
                                f"{', '.join(self._entries)}") from None

    def __contains__(self, name) -> bool:
        self._load_plugins()
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        self._load_plugins()
        return iter(list(self._entries))

    def __len__(self) -> int:
        self._load_plugins()
        return len(self._entries)

    def help(self) -> str:
        """One clause per entry, for command-line help: ``name (help); ...``."""
        return "; ".join(f"{n}: {e.help}" if e.help else n for n, e in self.items())


def _is_cli_name(name) -> bool:
    return isinstance(name, str) and name != "" and all(c.isalnum() or c in "_-" for c in name)


CONTROLLERS: Registry[ControllerEntry] = Registry("controller", ControllerEntry,
                                                  "nhcontrol.controllers")
ESTIMATORS: Registry[EstimatorEntry] = Registry("estimator", EstimatorEntry,
                                                "nhcontrol.estimators")
REFERENCES: Registry[ReferenceEntry] = Registry("reference", ReferenceEntry,
                                                "nhcontrol.references")
SYSTEMS: Registry[SystemEntry] = Registry("system", SystemEntry, "nhcontrol.systems")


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


ACTUATORS: Registry[ActuatorEntry] = Registry("actuator", ActuatorEntry, "nhcontrol.actuators")
