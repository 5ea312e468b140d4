"""Discrete-time forms of the estimators: the generic steppers and the machinery.

A digital controller runs its observer once a sample: x̂[k+1] = Φ(x̂[k], u[k])
with the pose sample and the torques u[k] held over [t_k, t_k + Ts). How Φ
is made from the continuous observer decides the largest usable Ts, because
the observers' error poles are fast: the paper's HGO at ε = 0.0025 has
|λ| ≈ 1330 rad/s, so |λ| Ts ≈ 1.3 at Ts = 1 ms.

Each estimator owns its forms: its registry entry's
:attr:`~nhcontrol.registry.EstimatorEntry.forms`, ``{method: form}`` with
the recommended one first, ``form(block, Ts, name)`` making the discrete
block from the continuous one (the HGO's and the extended HGO's ``"zoh"`` update
kernels live in their modules, the super-twisting observer's
``"implicit"`` form in its). This module has what is generic:

``"euler"`` (:func:`explicit_form`)
    Forward Euler of the block's continuous kernel f, x̂⁺ = x̂ + Ts f(x̂, u):
    stable only while |1 + Ts λ| < 1 for every error pole λ.
``"rk4"`` (:func:`explicit_form`)
    One RK4 step with the inputs held: what :func:`nhcontrol.sampled.sampled`
    does to a continuous block (equal to it to rounding); stable while
    |1 + z + z²/2 + z³/6 + z⁴/24| < 1, z = Ts λ.

Both are built from any block with continuous kernels
(:mod:`nhcontrol.blocks.compiled`), so an estimator registered with
:func:`nhcontrol.register_estimator` gets them without writing them
(:data:`GENERIC_FORMS`). Then the zero-order-hold maps (:func:`zoh_map`,
:func:`zoh_chain`) that exact forms use, the one "zoh" form of both
high-gain observers (:func:`zoh_form`, their coefficients
:func:`zoh_coefficients`), :func:`discrete_block` (a form's
block from its update kernel and what that kernel reads after the
continuous block's params) and :func:`discretize`, which picks the form.

Every block has the continuous block's inputs plus ``meas_fresh`` (1 when
a new pose measurement arrived this sample, else 0): at 0 the step uses
the *predicting* params (``predict(q)``, the observer's injection gains set
to zero), so the observer predicts through a dropout. See
``docs/estimators.md``, "Discrete-time forms".
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping

import control as ct
import numpy as np
from numba import njit
from scipy.linalg import expm

from ...registry import ESTIMATORS
from ..compiled import BlockKernels, compiled_block
from .common import ESTIMATOR_INPUTS, finite

__all__ = ["DISCRETE_INPUTS", "GENERIC_FORMS", "discretize", "discrete_form", "form_of",
           "forms_of", "discrete_block", "explicit_form", "explicit_update", "zeroing",
           "zoh_chain", "zoh_coefficients", "zoh_form", "zoh_map", "zoh_set"]

DISCRETE_INPUTS = ESTIMATOR_INPUTS + ("meas_fresh",)


# ----------------------------------------------------- the generic steppers

#: Update kernels made so far, by (state kernel, states, params, inputs, method).
_STEPPERS: dict = {}
_SERIAL = itertools.count()


def _tuple(items) -> str:
    items = list(items)
    return "(" + ", ".join(items) + ("," if len(items) == 1 else "") + ")"


def _stepper_source(nstates: int, nparams: int, ninputs: int, method: str) -> str:
    """The text of ``update(t, x, u, p)``: one Euler or RK4 step of ``F(t, x, u, q)``.

    ``q`` is ``p[:n]`` when ``u[ninputs]`` (``meas_fresh``) is set, else
    ``p[n:2n]`` (the predicting copy), and ``p[2n]`` is Ts: the layout of
    :func:`explicit_form`. The arithmetic is written out per state (no
    array allocated).
    """
    n, rng = nparams, range(nstates)
    lines = ["def update(t, x, u, p):",
             f"    q = p[:{n}] if u[{ninputs}] > 0.5 else p[{n}:{2 * n}]",
             f"    h = p[{2 * n}]"]
    if method == "euler":
        lines += ["    d = F(t, x, u, q)",
                  "    return " + _tuple(f"x[{i}] + h * d[{i}]" for i in rng)]
    else:
        lines += ["    a = 0.5 * h",
                  "    k1 = F(t, x, u, q)",
                  "    k2 = F(t + a, " + _tuple(f"x[{i}] + a * k1[{i}]" for i in rng) + ", u, q)",
                  "    k3 = F(t + a, " + _tuple(f"x[{i}] + a * k2[{i}]" for i in rng) + ", u, q)",
                  "    k4 = F(t + h, " + _tuple(f"x[{i}] + h * k3[{i}]" for i in rng) + ", u, q)",
                  "    b = h / 6.0",
                  "    return " + _tuple(f"x[{i}] + b * (k1[{i}] + 2.0 * k2[{i}] + 2.0 * k3[{i}]"
                                         f" + k4[{i}])" for i in rng)]
    return "\n".join(lines) + "\n"


def explicit_update(rhs: Callable, nstates: int, nparams: int, ninputs: int, method: str, *,
                    call: Callable | None = None, module: str | None = None,
                    name: str | None = None) -> Callable:
    """The update kernel of the ``method`` (``"euler"`` or ``"rk4"``) form of a state kernel.

    Made once per ``(rhs, nstates, nparams, ninputs, method)`` and kept: a
    form built later for a block with that kernel reuses it.

    Parameters
    ----------
    rhs : numba function
        The continuous block's state kernel ``rhs(t, x, u, q)`` (the key).
    nstates, nparams, ninputs : int
        Its block's states, kernel-vector length and inputs (``meas_fresh``
        is input ``ninputs`` of the discrete block).
    method : {"euler", "rk4"}
    call : numba function, optional
        The kernel the step calls, if not ``rhs`` (its tuple-returning twin,
        which allocates nothing).
    module, name : str, optional
        Make the kernel importable as ``module.name`` (the module assigns it
        to that name): the fast path then caches the loops that call it and
        ships them to other processes. Default: a kernel made at run time,
        compiled in memory.
    """
    if method not in ("euler", "rk4"):
        raise ValueError(f"explicit steppers are 'euler' and 'rk4', got {method!r}")
    key = (rhs, int(nstates), int(nparams), int(ninputs), method)
    if key not in _STEPPERS:
        space = {"F": call or rhs}
        label = name or f"{method}_update_{next(_SERIAL)}"
        code = compile(_stepper_source(nstates, nparams, ninputs, method),
                       f"<nhcontrol {method} step of {getattr(rhs, '__name__', rhs)}>", "exec")
        exec(code, space)  # noqa: S102 - our own generated text
        fn = space["update"]
        fn.__name__ = label
        fn.__qualname__ = label if module else f"explicit_update.<locals>.{label}"
        fn.__module__ = module or __name__
        _STEPPERS[key] = njit(error_model="numpy")(fn)
    return _STEPPERS[key]


def zeroing(positions) -> Callable[[np.ndarray], np.ndarray]:
    """``predict(q)``: the kernel vector ``q`` with the entries at ``positions`` set to 0.

    The predicting params of a form: an observer's injection gains zeroed,
    its model and widths kept.
    """
    positions = tuple(int(i) for i in positions)

    def predict(q):
        mask = np.zeros(len(q), bool)
        mask[list(positions)] = True
        return np.where(mask, 0.0, q)
    return predict


def explicit_form(method: str, predict: Callable[[np.ndarray], np.ndarray] | None = None
                  ) -> Callable:
    """The ``"euler"`` or ``"rk4"`` form of any block with a continuous state kernel.

    Parameters
    ----------
    method : {"euler", "rk4"}
    predict : callable, optional
        ``predict(q) -> q``: the params of a step without a fresh measurement
        (:func:`zeroing` of the injection gains). Default: the same params
        (the step reads the held, stale measurement).

    Returns
    -------
    callable
        ``form(block, Ts, name) -> NonlinearIOSystem``; the block's kernel
        vector is ``[q, predict(q), Ts]`` after the continuous block's params.
    """
    if method not in ("euler", "rk4"):
        raise ValueError(f"explicit forms are 'euler' and 'rk4', got {method!r}")

    def form(block, Ts, name=None):
        kernels = getattr(block, "kernels", None)
        if getattr(kernels, "rhs", None) is None:
            raise ValueError(f"block {getattr(block, 'name', block)!r} has no continuous "
                             f"state kernel (sys.kernels.rhs): it has no {method} form")
        q0 = block.kernel_params({})
        update = explicit_update(kernels.rhs, block.nstates, len(q0), block.ninputs, method)
        return discrete_block(block, Ts, update,
                              lambda q: np.concatenate([q if predict is None else predict(q),
                                                        [Ts]]),
                              method, name)
    form.__name__ = f"{method}_form"
    form.__doc__ = f"The {method} form of a block with continuous kernels (:func:`explicit_form`)."
    return form


#: The forms every block with a continuous state kernel has, stepping it as it is.
GENERIC_FORMS = {"rk4": explicit_form("rk4"), "euler": explicit_form("euler")}


# ------------------------------------------------------------ zero-order hold

def zoh_map(A, B, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact one-sample map (Φ, Γ) of ẋ = A x + B u with u held: the exponential of
    the augmented matrix [[A, B], [0, 0]] Ts."""
    A, B = np.asarray(A, float), np.asarray(B, float)
    n, m = B.shape
    Z = np.zeros((n + m, n + m))
    Z[:n, :n], Z[:n, n:] = A, B
    E = expm(Z * Ts)
    return E[:n, :n], E[:n, n:]


def zoh_chain(poly, eps: float, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact one-sample map (Φ, Γ) of one channel's linear part, inputs (y, f) held.

    The channel ξ̂̇1 = ξ̂2 + l1 e, ξ̂̇2 = f [+ σ̂] + l2 e [, σ̂̇ = l3 e] with
    e = y − ξ̂1 and lk = ``poly[k-1]`` / ε^k (the HGO's hi,k or the extended
    HGO's ai,k): ċ = A c + B (y, f), A = (the integrator chain) − l e1ᵀ,
    B = [l, e2]. Φ = e^{A Ts}, Γ = ∫₀^Ts e^{A s} ds B (:func:`zoh_map`).
    """
    n = len(poly)
    gains = np.array([c / eps ** (k + 1) for k, c in enumerate(poly)])
    A = np.eye(n, k=1)
    A[:, 0] -= gains
    B = np.zeros((n, 2))
    B[:, 0], B[1, 1] = gains, 1.0
    return zoh_map(A, B, Ts)


def zoh_set(degree: int) -> int:
    """How many coefficients one set of :func:`zoh_coefficients` has: 3 + 2 d (d + 2).

    The η map (φ, γζ, γq), then per channel Φ (d × d) and Γ (d × 2): 19 for
    the HGO (d = 2), 33 for the extended HGO (d = 3).
    """
    return 3 + 2 * degree * (degree + 2)


def zoh_coefficients(gains, degree: int, Ts: float) -> np.ndarray:
    """The "zoh" coefficients of one gain vector: the η map, then each channel's Φ, Γ.

    ``gains``: per channel ``degree`` polynomial coefficients, then ε1, ε2
    and Lη (the HGO's, degree 2, or the extended HGO's, degree 3). The η
    map is that of η̂̇ = q + Lη (ζ − η̂) with (ζ, q) held (:func:`zoh_map`),
    each channel's that of :func:`zoh_chain`; Φ and Γ row-major,
    :func:`zoh_set` coefficients in all.
    """
    l_eta = gains[2 * degree + 2]
    phi, gam = zoh_map(np.array([[-l_eta]]), np.array([[l_eta, 1.0]]), Ts)
    out = [phi.ravel(), gam.ravel()]
    for i in (0, 1):
        phi, gam = zoh_chain(gains[i * degree:(i + 1) * degree], gains[2 * degree + i], Ts)
        out += [phi.ravel(), gam.ravel()]
    return np.concatenate(out)


def zoh_form(update: Callable, degree: int, predict: Callable[[np.ndarray], np.ndarray], *,
             name: str = "zoh_form", doc: str | None = None) -> Callable:
    """The ``"zoh"`` form of a high-gain observer block with channels of order ``degree``.

    One construction for the HGO (degree 2) and the extended HGO (degree 3):
    the kernel vector after the continuous block's params ``q`` is
    ``[predict(q), Ts, zoh_coefficients(q), zoh_coefficients(predict(q))]``
    (:func:`zoh_coefficients`: the correcting set, then the predicting one),
    which ``update`` reads.

    Parameters
    ----------
    update : numba function
        The form's update kernel ``update(t, x, u, p)``, e.g.
        :func:`~nhcontrol.blocks.estimators.hgo.hgo_zoh_update`.
    degree : int
        The order of each output channel's chain (2 or 3).
    predict : callable
        ``predict(q) -> q``: the params of a step without a fresh
        measurement (:func:`zeroing` of the injection gains).
    name, doc : str, optional
        The form's ``__name__`` and ``__doc__``.

    Returns
    -------
    callable
        ``form(block, Ts, name) -> NonlinearIOSystem`` (:func:`discrete_block`).

    Examples
    --------
    The HGO's form (:data:`~nhcontrol.blocks.estimators.hgo.HGO_FORMS`), its
    last two sets the correcting and the predicting coefficients:

    >>> from nhcontrol.blocks.estimators import discrete, hgo
    >>> form = discrete.zoh_form(hgo.hgo_zoh_update, 2, discrete.zeroing([0, 1, 2, 3, 6]))
    >>> blk = form(hgo.hgo_estimator(), 1e-3)
    >>> p, n = blk.kernel_params({}), discrete.zoh_set(2)
    >>> blk.dt, blk.discretization, n
    (0.001, 'zoh', 19)
    >>> bool((p[-2 * n:-n] == discrete.zoh_coefficients(p[:7], 2, 1e-3)).all())
    True
    """
    def form(block, Ts: float, name: str | None = None) -> ct.NonlinearIOSystem:
        def derived(q):
            predicting = predict(q)
            return np.concatenate([predicting, [Ts], zoh_coefficients(q, degree, Ts),
                                   zoh_coefficients(predicting, degree, Ts)])
        return discrete_block(block, Ts, update, derived, "zoh", name)
    form.__name__ = form.__qualname__ = name
    form.__doc__ = doc or (f"The zoh form (:func:`zoh_form`) of a degree-{degree} "
                           f"high-gain observer block.")
    return form


# ------------------------------------------------------------ the blocks

def discrete_block(block, Ts: float, update: Callable, derived: Callable[[np.ndarray], np.ndarray],
                   method: str, name: str | None = None) -> ct.NonlinearIOSystem:
    """A form's discrete-time block: ``update`` over the continuous block's params.

    Parameters
    ----------
    block : control.NonlinearIOSystem
        The continuous block (a :func:`~nhcontrol.blocks.compiled.compiled_block`):
        its output kernel, signals, params, checks and initial state are kept.
    Ts : float
        Sample time [s] (checked by :func:`discretize`).
    update : numba function
        ``update(t, x, u, p) -> x+``; ``u`` ends with ``meas_fresh``.
    derived : callable
        ``derived(q) -> array``: what ``update`` reads after the continuous
        kernel vector ``q`` (recomputed from the checked ``q`` when
        ``params=`` overrides it).
    method : str
        The form's name (``sys.discretization``).
    name : str, optional
        Block name (default the continuous block's).
    """
    names = tuple(block.kernels.params)
    q0 = np.asarray(block.kernel_params({}), float)

    def validate(p):
        # the continuous block's own checks; the derived entries then follow
        q = block.kernel_params(dict(zip(names, p)))
        return np.concatenate([q, derived(q)])

    kernels = BlockKernels(out=block.kernels.out, update=update,
                           feedthrough=block.kernels.feedthrough, params=names)
    sys = compiled_block(kernels, inputs=tuple(block.input_labels) + ("meas_fresh",),
                         outputs=block.output_labels, states=block.state_labels,
                         params=dict(block.params), validate=validate, name=name or block.name,
                         dt=Ts, table=np.concatenate([q0[len(names):], derived(q0)]))
    sys.initial_state = getattr(block, "initial_state", None)
    sys.discretization = method
    return sys


#: Per registered entry: (entry, (state kernel, param names) of its block, or None).
_OWNERS: dict = {}


def _signature(block):
    kernels = getattr(block, "kernels", None)
    return None if kernels is None else (kernels.rhs, tuple(kernels.params))


def forms_of(block) -> tuple[str | None, Mapping[str, Callable]]:
    """The registered estimator whose block ``block`` is, and its forms.

    Matched by the state kernel and the param names of the entry's block
    on the circle (built once per entry). None and ``{}``: no registered
    estimator with forms has that block.
    """
    from ...spec import resolve  # the spec module imports the blocks
    want = _signature(block)
    for name, entry in ESTIMATORS.items():
        if not entry.forms or want is None:
            continue
        cached = _OWNERS.get(name)
        if cached is None or cached[0] is not entry:
            try:
                sig = _signature(entry.build(resolve("circle", estimator=name)))
            except Exception:  # noqa: BLE001 - an entry that cannot be built owns nothing
                sig = None
            cached = _OWNERS[name] = (entry, sig)
        if cached[1] == want:
            return name, entry.forms
    return None, {}


def _method(label: str, forms: Mapping[str, Callable], method) -> str:
    if method in (None, "auto"):
        return next(iter(forms))
    if method not in forms:
        raise ValueError(f"unknown discretization {method!r} for the {label} estimator; choose "
                         f"one of {', '.join(forms)} or 'auto' (= {next(iter(forms))})")
    return method


def discretize(block: ct.NonlinearIOSystem, Ts: float, method: str | None = "auto",
               name: str | None = None, forms: Mapping[str, Callable] | None = None,
               label: str | None = None) -> ct.NonlinearIOSystem:
    """The discrete-time form ``method`` of a continuous estimator block.

    Parameters
    ----------
    block : control.NonlinearIOSystem
        A continuous estimator block, e.g. of
        :func:`~nhcontrol.blocks.estimators.hgo.hgo_estimator`; its gains,
        nominal model, params, checks and initial state are kept.
    Ts : float
        Sample time [s], > 0.
    method : str
        A name of ``forms``; ``"auto"`` or None: the first (the recommended).
    name : str, optional
        Block name (default: the continuous block's).
    forms : mapping, optional
        ``{method: form(block, Ts, name)}``. Default: the forms of the
        registered estimator whose block this is (:func:`forms_of`).
    label : str, optional
        The estimator's name in error messages (default: the registered
        one's, else the block's).

    Returns
    -------
    control.NonlinearIOSystem
        Discrete time with ``dt = Ts``; the continuous block's inputs then
        ``meas_fresh``; its states, outputs and params (overrides through
        ``params=`` are checked as the continuous block checks them, and
        what the form derives from them is recomputed);
        ``sys.kernels.update`` is the step, ``sys.discretization`` the
        method, ``sys.initial_state`` the continuous block's.

    Raises
    ------
    ValueError
        ``Ts`` not a finite number > 0, a discrete block, a block of no
        registered estimator with forms (without ``forms``), or a
        ``method`` it does not have.
    """
    if isinstance(block, ct.InputOutputSystem) and block.isdtime(strict=True):
        raise ValueError(f"block {block.name!r} is discrete already (dt={block.dt!r}); "
                         f"discretize its continuous form")
    owner = None
    if forms is None:
        owner, forms = forms_of(block)
        if not forms:
            raise ValueError(f"block {getattr(block, 'name', block)!r} is the block of no "
                             f"registered estimator with discrete forms (those with forms: "
                             f"{', '.join(n for n, e in ESTIMATORS.items() if e.forms)}); "
                             f"pass forms=, e.g. discrete.GENERIC_FORMS")
    if not forms:
        raise ValueError(f"the {label or getattr(block, 'name', block)} estimator has no "
                         f"discrete-time forms")
    method = _method(label or owner or repr(getattr(block, "name", block)), forms, method)
    if not finite("sample time Ts", Ts) > 0:
        raise ValueError(f"sample time Ts must be > 0, got {Ts!r}")
    sys = forms[method](block, float(Ts), name)
    sys.discretization = method
    return sys


def discrete_form(spec, Ts: float, method: str | None = "auto") -> ct.NonlinearIOSystem:
    """The discrete form of a loop specification's estimator block.

    ``spec.estimator.build(spec)`` is discretized by :func:`discretize`
    with the forms of its entry.
    """
    entry = spec.estimator
    return discretize(entry.build(spec), Ts, method, forms=entry.forms, label=entry.name)


def form_of(entry):
    """``discrete_form`` if the registry entry has discrete-time forms, else None.

    Returns
    -------
    callable or None
        ``form(spec, Ts, method)``; None: the estimator has no discrete form.
    """
    return discrete_form if entry.forms else None
