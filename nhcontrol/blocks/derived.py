"""Systems of the class from their J, S, Q, M, V, B, registered like the WMR.

:func:`derived_system` makes a :class:`~nhcontrol.registry.SystemEntry` from
a :class:`~nhcontrol.systems.nonholonomic.NonholonomicSystem` description:
the plant of Eq. 10, and the BSMC, state pass-through and HGO on the
*derived* normal form (:mod:`nhcontrol.systems.derived`) in place of the
WMR's closed forms. ``simulate(system=name)``, ``montecarlo`` and
``nhcontrol simulate --system name`` then run it, on the fast path: the
blocks carry numba kernels generated from the sympy expressions (compiled in
memory once per process, so a Monte Carlo runs them on threads). Two are
registered: ``wmr_derived`` (the
paper's WMR from its matrices, a check of the closed forms) and
``inertial_ddr`` (a differential drive with wheel and rotor spin inertia,
:func:`~nhcontrol.systems.examples.inertial_ddr_description`).

The symbolic derivation and the kernels' compilation cost seconds, so they run on first use.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import control as ct
import numpy as np

from ..registry import SYSTEMS, SystemEntry
from ..systems.model import BODY_SPEEDS, DerivedParameters
from .compiled import BlockKernels, compiled_block

if TYPE_CHECKING:  # the derivation imports sympy: a second, on first use only
    import sympy as sp

    from ..systems.nonholonomic import NonholonomicSystem

__all__ = ["DerivedParameters", "derived_plant", "derived_system"]


def derived_plant(system: NonholonomicSystem, params=None, name: str = "plant",
                  inputs: Sequence[str] = ("tau_r", "tau_l"),
                  disturbances: Sequence[str] = ("taud_r", "taud_l"),
                  prefix: str = "plant_", compiled: bool = True,
                  pose: Sequence[sp.Symbol] | None = None) -> ct.NonlinearIOSystem:
    """Any system of the class (Eq. 10) as a ``NonlinearIOSystem``.

    Parameters
    ----------
    system : NonholonomicSystem
        The symbolic description (J, S, Q, M, V, B) of the system.
    params : array_like, optional
        True parameter values in ``system.params`` order (default
        ``system.nominal``); block params ``plant_<name>``.
    name : str
        Block name.
    inputs, disturbances : sequence of str
        Names of the n − m control and disturbance torques (τ − τd enters).
    prefix : str
        Prefix of the block's param names (``plant_r`` …).
    compiled : bool
        True (default): the block carries numba kernels generated from the
        sympy expressions (:func:`plant_kernels`), so it runs on the fast
        path; False: the lambdified NumPy model (``system.rhs()``), for
        reference.
    pose : three symbols of ``system.q``, optional
        The pose ``(x, y, θ)`` (default the first three coordinates).

    Returns
    -------
    control.NonlinearIOSystem
        States named after ``system.x``; outputs the states, then the body
        speeds ``v = ẋ cos θ + ẏ sin θ`` and ``ω = θ̇`` at the true
        parameters (a state named ``v`` or ``omega`` must be that speed).

    Raises
    ------
    ValueError
        If a state named ``v`` or ``omega`` is not the body speed of that name,
        or the number of input or disturbance names is not ``system.k``.

    See Also
    --------
    wmr_plant : the paper's WMR with hand-written kernels.

    Examples
    --------
    The paper's WMR from its description, as the NumPy (uncompiled) block;
    it is :func:`wmr_plant` to rounding:

    >>> import numpy as np
    >>> from nhcontrol.blocks import derived_plant
    >>> from nhcontrol.systems.wmr_symbolic import wmr_description
    >>> plant = derived_plant(wmr_description(), compiled=False)
    >>> plant.state_labels
    ['x', 'y', 'theta', 'omega_r', 'omega_l']
    >>> plant.input_labels
    ['tau_r', 'tau_l', 'taud_r', 'taud_l']
    >>> plant.params
    {'plant_r': 0.05, 'plant_m': 4.0, 'plant_L': 0.135, 'plant_d': 0.05, 'plant_I': 2.5}
    >>> x = [0.0, 0.0, 0.0, 1.0, 1.0]  # both wheels at 1 rad/s
    >>> print(np.round(plant.output(0.0, x, np.zeros(4))[-2:], 12))  # v, omega
    [0.05 0.  ]
    """
    from ..systems.derived import (
        _finite_check,
        _vector,
        body_speed_names,
        output_kernel,
        plant_kernels,
        system_params,
    )
    if len(inputs) != system.k or len(disturbances) != system.k:
        raise ValueError(f"{system.name} has {system.k} inputs: give {system.k} input and "
                         f"disturbance names, got {list(inputs)}, {list(disturbances)}")
    prm0 = system_params(system, params, prefix)
    names, default = list(prm0), np.array(list(prm0.values()))
    states = [str(s) for s in system.x]
    outputs = states + body_speed_names(system)
    _check_named_speeds(system, pose, default)
    if compiled:
        kernels = BlockKernels(out=output_kernel(system, pose), rhs=plant_kernels(system),
                               params=tuple(names), feedthrough=False)
        return compiled_block(kernels, inputs=[*inputs, *disturbances], outputs=outputs,
                              states=states, params=prm0, name=name,
                              validate=_finite_check(f"block {name!r}", names))
    f, k = system.rhs(), system.k
    speeds = _speeds_fn(system, pose)

    def updfcn(t, x, u, prm):
        return f(x, u[:k], u[k:], _vector(prm, names, default))

    def outfcn(t, x, u, prm):
        return np.concatenate([x, speeds(x, _vector(prm, names, default))])

    return ct.nlsys(updfcn, outfcn, name=name, states=states, outputs=outputs,
                    inputs=[*inputs, *disturbances], params=prm0)


def _speeds_fn(system: NonholonomicSystem, pose=None):
    """NumPy form of the body-speed outputs of :func:`~nhcontrol.systems.derived.output_kernel`."""
    from ..systems.derived import body_speed_names, body_speeds, pose_index
    index, extra = pose_index(system, pose), body_speed_names(system)

    def speeds(x, p):
        speed = body_speeds(system, x, p, index)
        return np.array([speed[n] for n in extra], dtype=float)
    return speeds


def _check_named_speeds(system: NonholonomicSystem, pose, p) -> None:
    """A state named ``v`` or ``omega`` must equal that body speed (at generic states)."""
    from ..systems.derived import body_speeds, pose_index
    states = [str(s) for s in system.x]
    named = [n for n in BODY_SPEEDS if n in states]
    if not named:
        return
    index = pose_index(system, pose)
    rng = np.random.default_rng(0)
    for x in rng.uniform(-1.0, 1.0, (4, len(states))):
        speed = body_speeds(system, x, p, index)
        for n in named:
            if not np.isclose(x[states.index(n)], speed[n], rtol=1e-9, atol=1e-12):
                raise ValueError(f"{system.name}: its state {n!r} is not the body speed "
                                 f"{n} (plants output v and omega); rename that coordinate")


def derived_system(name: str, describe: Callable, help: str = "",
                   ofb_tau_max: float | None = None) -> SystemEntry:
    """A system entry for the description ``describe()`` (a NonholonomicSystem).

    The entry derives the model lazily: ``describe()`` and the sympy
    derivation (seconds) run on the first use of ``entry.model()``, once
    per process. Register it with ``SYSTEMS.register(entry)`` to make
    ``simulate(system=name)`` use it.

    Parameters
    ----------
    name : str
        The system's name in the registry.
    describe : callable
        ``describe() -> NonholonomicSystem``, the system's symbolic
        description.
    help : str
        One-line description shown by the registry.
    ofb_tau_max : float, optional
        Its torque bound under output feedback [N·m] (default the
        scenario's 40).

    Returns
    -------
    SystemEntry
        With ``plant(true)`` (a compiled :func:`derived_plant`), ``nominal()``
        (the description's nominal :class:`DerivedParameters`),
        ``initial_state`` (at rest at the pose) and ``model()`` (a cached
        :class:`~nhcontrol.systems.derived.DerivedModel`).

    Examples
    --------
    >>> from nhcontrol.blocks import derived_system
    >>> from nhcontrol.systems.wmr_symbolic import wmr_description
    >>> entry = derived_system("my_wmr", wmr_description, help="the WMR, derived",
    ...                        ofb_tau_max=50.0)
    >>> entry.name, entry.ofb_tau_max, entry.help
    ('my_wmr', 50.0, 'the WMR, derived')
    >>> entry.nominal().names
    ('r', 'm', 'L', 'd', 'I')
    """

    @functools.cache
    def model():
        from ..systems.derived import DerivedModel  # sympy: a second, seconds to derive
        return DerivedModel(describe())

    def nominal():
        return model().parameters()

    def plant(true):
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
