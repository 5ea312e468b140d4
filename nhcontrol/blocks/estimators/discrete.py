"""Discrete-time forms of the high-gain, extended high-gain and super-twisting observers.

A digital controller runs its observer once a sample: x̂[k+1] = Φ(x̂[k], u[k])
with the pose sample and the torques u[k] held over [t_k, t_k + Ts). How Φ
is made from the continuous observer decides the largest usable Ts, because
the observers' error poles are fast: the paper's HGO at ε = 0.0025 has
|λ| ≈ 1330 rad/s, so |λ| Ts ≈ 1.3 at Ts = 1 ms. Each method below discretizes
the continuous block's own model (its kernels, or its nominal model
:func:`~nhcontrol.systems.wmr.nf_derivative` and gains), written once:

``"euler"``
    Forward Euler, x̂⁺ = x̂ + Ts f(x̂, u): stable only while |1 + Ts λ| < 1 for
    every error pole λ.
``"rk4"``
    One RK4 step with the inputs held: what :func:`nhcontrol.sampled.sampled`
    does to a continuous block (equal to it to rounding); stable while
    |1 + z + z²/2 + z³/6 + z⁴/24| < 1, z = Ts λ.
``"zoh"`` (HGO, extended HGO; recommended)
    Exact (zero-order-hold) discretization of the observer's linear part,
    the output injection and the integrator chain of each channel, with the
    nominal model's nonlinear terms (ξ̇i,2's ᾱ + Γ̄0 + β̄0 τ and η̇'s ξ1,2 ξ2,1)
    held over the sample: an exponential Euler step. The error poles map to
    e^{λ Ts}, inside the unit circle at every Ts.
``"implicit"`` (super-twisting; recommended)
    The injection taken at the end of the sample (backward Euler in the new
    error, as in the implicit discretizations of the super-twisting algorithm
    of Brogliato, Polyakov and Efimov, IEEE TAC 65(8), 2020), the model term
    explicit: per channel e⁺ + Ts k1 φ1(e⁺) + Ts² k2 φ2(e⁺) = e_pred, whose
    left side is odd and increasing, so e⁺ is unique (safeguarded Newton).
    Linearized it is backward Euler, z = 1/(1 − Ts λ): stable at every Ts.

Every block has the continuous observer's inputs plus ``meas_fresh`` (1
when a new pose measurement arrived this sample, else 0): at 0 the step is
the nominal model alone (the injection gains set to zero), so the observer
predicts through a dropout. See ``docs/estimators.md``, "Discrete-time forms".
"""

from __future__ import annotations

import math

import control as ct
import numpy as np
from scipy.linalg import expm

from ...kernel import kernel
from ...systems.wmr import nf_derivative, pose_coordinates
from ..compiled import BlockKernels, compiled_block
from ..signals import ESTIMATE_SIGNALS
from .common import ESTIMATOR_INPUTS, finite, observer_output_tuple
from .ehgo import ehgo_block_rhs_tuple, ehgo_estimator
from .hgo import hgo_block_rhs_tuple, hgo_estimator
from .sta import sta_block_rhs, sta_block_rhs_tuple, sta_estimator, sta_smooth

__all__ = ["DISCRETE_INPUTS", "METHODS", "discretize", "discrete_form", "form_of", "hgo_discrete",
           "ehgo_discrete", "sta_discrete", "sta_implicit_error", "zoh_chain"]

DISCRETE_INPUTS = ESTIMATOR_INPUTS + ("meas_fresh",)
#: The methods of each observer, the recommended one first.
METHODS = {"hgo": ("zoh", "rk4", "euler"), "ehgo": ("zoh", "rk4", "euler"),
           "sta": ("implicit", "rk4", "euler")}
#: A continuous block's kind, by its state kernel.
_KINDS = {hgo_block_rhs_tuple: "hgo", ehgo_block_rhs_tuple: "ehgo", sta_block_rhs: "sta"}
#: Gains kept in the predicting copy (the others, the injection's, are zeroed).
_KEPT_IN_PREDICTION = ("eps1", "eps2", "delta")

# Kernel vector of a block whose continuous form has N params (gains, then the
# nominal model): p[:N] those params, p[N:2N] the same with the injection gains
# zeroed (the prediction), p[2N] = Ts, then the method's coefficients ("zoh":
# per set, correcting then predicting, the η map (φ, γζ, γq) and each channel's
# Φ then Γ, row-major), and last (1 for rk4, else 0) and the kind's code.
_N = {"hgo": 12, "ehgo": 14, "sta": 11}


# ----------------------------------------------------------------- kernels

@kernel
def _active(p, u, n):
    """The correcting params when this sample brought a measurement, else the predicting ones."""
    return p[:n] if u[5] > 0.5 else p[n:2 * n]


@kernel
def _add7(x, a, k):
    return (x[0] + a * k[0], x[1] + a * k[1], x[2] + a * k[2], x[3] + a * k[3], x[4] + a * k[4],
            x[5] + a * k[5], x[6] + a * k[6])


@kernel
def _rk4_sum7(k1, k2, k3, k4):
    return (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0], k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1],
            k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2], k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3],
            k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4], k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5],
            k1[6] + 2.0 * k2[6] + 2.0 * k3[6] + k4[6])


@kernel
def _state7(x):
    """The state as a 7-tuple (a 5-state observer's padded with two zeros)."""
    if len(x) == 7:
        return x[0], x[1], x[2], x[3], x[4], x[5], x[6]
    return x[0], x[1], x[2], x[3], x[4], 0.0, 0.0


@kernel
def _first5(x):
    return x[0], x[1], x[2], x[3], x[4]


@kernel
def _derivative(kind, t, x, u, q):
    """The continuous block's state kernel as a 7-tuple: 0 HGO, 1 super-twisting, 2 extended HGO.

    (A constant selects the kernel: numba functions passed as arguments
    would make the callers uncachable.)"""
    if kind == 2:
        return ehgo_block_rhs_tuple(t, x, u, q)
    if kind == 1:
        d = sta_block_rhs_tuple(t, x, u, q)
    else:
        d = hgo_block_rhs_tuple(t, x, u, q)
    return d + (0.0, 0.0)


@kernel
def _euler(kind, t, x, u, p, n):
    """x + Ts f(t, x, u): forward Euler of the continuous block's kernel f."""
    return _add7(_state7(x), p[2 * n], _derivative(kind, t, x, u, _active(p, u, n)))


@kernel
def _rk4(kind, t, x, u, p, n):
    """One RK4 step of the continuous kernel with u held, as :func:`nhcontrol.sampled.sampled`."""
    q, h, x = _active(p, u, n), p[2 * n], _state7(x)
    k1 = _derivative(kind, t, x, u, q)
    k2 = _derivative(kind, t + 0.5 * h, _add7(x, 0.5 * h, k1), u, q)
    k3 = _derivative(kind, t + 0.5 * h, _add7(x, 0.5 * h, k2), u, q)
    k4 = _derivative(kind, t + h, _add7(x, h, k3), u, q)
    return _add7(x, h / 6.0, _rk4_sum7(k1, k2, k3, k4))


@kernel
def explicit_update5(t, x, u, p):
    """Block kernel of the "euler" and "rk4" HGO and STA (``p[-2]``: 1 rk4; ``p[-1]``: the kind)."""
    kind = int(p[-1])
    n = 12 if kind == 0 else 11
    return _first5(_rk4(kind, t, x, u, p, n) if p[-2] > 0.5 else _euler(kind, t, x, u, p, n))


@kernel
def explicit_update7(t, x, u, p):
    """Block kernel of the "euler" and "rk4" extended HGO (``p[-2]``: 1 rk4)."""
    return _rk4(2, t, x, u, p, 14) if p[-2] > 0.5 else _euler(2, t, x, u, p, 14)


@kernel
def _chain2(c, o, x1, x2, y, f):
    """Φ (x1, x2) + Γ (y, f): one HGO channel, Φ then Γ row-major at ``c[o:o + 8]``."""
    return (c[o] * x1 + c[o + 1] * x2 + c[o + 4] * y + c[o + 5] * f,
            c[o + 2] * x1 + c[o + 3] * x2 + c[o + 6] * y + c[o + 7] * f)


@kernel
def _chain3(c, o, x1, x2, x3, y, f):
    """Φ (x1, x2, x3) + Γ (y, f): one extended-HGO channel, at ``c[o:o + 15]``."""
    return (c[o] * x1 + c[o + 1] * x2 + c[o + 2] * x3 + c[o + 9] * y + c[o + 10] * f,
            c[o + 3] * x1 + c[o + 4] * x2 + c[o + 5] * x3 + c[o + 11] * y + c[o + 12] * f,
            c[o + 6] * x1 + c[o + 7] * x2 + c[o + 8] * x3 + c[o + 13] * y + c[o + 14] * f)


@kernel
def _held_terms(x, u, p0):
    """What the exact step holds: the measurements ζ, y2 and the model's q, f1, f2."""
    m = nf_derivative(x, u[3], u[4], p0)
    zeta, y2 = pose_coordinates(u[0], u[1], u[2])
    return zeta, y2, m[0], m[2], m[4]


@kernel
def hgo_zoh_update(t, x, u, p):
    """Block kernel of the "zoh" HGO: the exact channel maps of the kernel vector."""
    zeta, y2, q, f1, f2 = _held_terms(x, u, p[7:12])
    o = 25 if u[5] > 0.5 else 44
    a1, b1 = _chain2(p, o + 3, x[1], x[2], u[2], f1)
    a2, b2 = _chain2(p, o + 11, x[3], x[4], y2, f2)
    return p[o] * x[0] + p[o + 1] * zeta + p[o + 2] * q, a1, b1, a2, b2


@kernel
def ehgo_zoh_update(t, x, u, p):
    """Block kernel of the "zoh" extended HGO (σ̂i the third state of channel i)."""
    zeta, y2, q, f1, f2 = _held_terms(x, u, p[9:14])
    o = 29 if u[5] > 0.5 else 62
    a1, b1, c1 = _chain3(p, o + 3, x[1], x[2], x[5], u[2], f1)
    a2, b2, c2 = _chain3(p, o + 18, x[3], x[4], x[6], y2, f2)
    return p[o] * x[0] + p[o + 1] * zeta + p[o + 2] * q, a1, b1, a2, b2, c1, c2


@kernel
def sta_implicit_error(target, a, b, delta):
    """The e with e + a φ1(e) + b φ2(e) = target (a, b ≥ 0; φ of :func:`sta_smooth`).

    The left side is odd and strictly increasing, so the root is unique and
    lies between 0 and ``target``: Newton's method from the root of the
    linearization at 0, kept inside that bracket by bisection. φ1' = φ2 / (2 φ1)
    (φ1² is the integral of φ2), 1/√(2δ) at 0; φ2' = (1 − φ2²)/δ.
    """
    if target == 0.0 or (a == 0.0 and b == 0.0):
        return target
    lo, hi = min(0.0, target), max(0.0, target)
    e = target / (1.0 + a / math.sqrt(2.0 * delta) + b / delta)
    for _ in range(200):
        r, s = sta_smooth(e, delta)
        g = e + a * r + b * s - target
        if g == 0.0:
            return e
        if g > 0.0:
            hi = e
        else:
            lo = e
        d1 = 1.0 / math.sqrt(2.0 * delta) if r == 0.0 else s / (2.0 * r)
        nxt = e - g / (1.0 + a * d1 + b * (1.0 - s * s) / delta)
        if not lo < nxt < hi:
            nxt = 0.5 * (lo + hi)
        if abs(nxt - e) <= 1e-15 * abs(nxt) or hi - lo <= 1e-15 * abs(nxt):
            return nxt
        e = nxt
    return e


@kernel
def _sta_implicit_channel(x1, x2, y, f, k1, k2, delta, h):
    """One channel: the injection at the new error e⁺, the model term f held."""
    target = y - x1 - h * x2 - h * h * f  # the error the model alone would leave
    r, s = sta_smooth(sta_implicit_error(target, h * k1, h * h * k2, delta), delta)
    x2n = x2 + h * (f + k2 * s)
    return x1 + h * (x2n + k1 * r), x2n


@kernel
def sta_implicit_update(t, x, u, p):
    """Block kernel of the "implicit" super-twisting observer."""
    g, h = _active(p, u, 11), p[22]
    zeta, y2, q, f1, f2 = _held_terms(x, u, p[6:11])
    eta = (x[0] + h * (q + g[5] * zeta)) / (1.0 + h * g[5])  # backward Euler, Lη at the end
    a1, b1 = _sta_implicit_channel(x[1], x[2], u[2], f1, g[0], g[1], g[4], h)
    a2, b2 = _sta_implicit_channel(x[3], x[4], y2, f2, g[2], g[3], g[4], h)
    return eta, a1, b1, a2, b2


#: The kind's code in :func:`_derivative` and the kernel vector.
_CODE = {"hgo": 0, "sta": 1, "ehgo": 2}
#: Block kernel of each observer's recommended method.
_RECOMMENDED = {"hgo": hgo_zoh_update, "ehgo": ehgo_zoh_update, "sta": sta_implicit_update}


# ------------------------------------------------------- build-time maps

def zoh_chain(poly, eps: float, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact one-sample map (Φ, Γ) of one channel's linear part, inputs (y, f) held.

    The channel ξ̂̇1 = ξ̂2 + l1 e, ξ̂̇2 = f [+ σ̂] + l2 e [, σ̂̇ = l3 e] with
    e = y − ξ̂1 and lk = ``poly[k-1]`` / ε^k (the HGO's hi,k or the extended
    HGO's ai,k): ċ = A c + B (y, f), A = (the integrator chain) − l e1ᵀ,
    B = [l, e2]. Φ = e^{A Ts}, Γ = ∫₀^Ts e^{A s} ds B, from the exponential of
    the augmented matrix [[A, B], [0, 0]] Ts.
    """
    n = len(poly)
    gains = np.array([c / eps ** (k + 1) for k, c in enumerate(poly)])
    A = np.eye(n, k=1)
    A[:, 0] -= gains
    B = np.zeros((n, 2))
    B[:, 0], B[1, 1] = gains, 1.0
    return _zoh(A, B, Ts)


def _zoh(A, B, Ts):
    n, m = B.shape
    Z = np.zeros((n + m, n + m))
    Z[:n, :n], Z[:n, n:] = A, B
    E = expm(Z * Ts)
    return E[:n, :n], E[:n, n:]


def _zoh_set(gains, degree, Ts):
    """The "zoh" coefficients of one gain vector: the η map, then each channel's Φ, Γ."""
    l_eta = gains[2 * degree + 2]
    phi, gam = _zoh(np.array([[-l_eta]]), np.array([[l_eta, 1.0]]), Ts)
    out = [phi.ravel(), gam.ravel()]
    for i in (0, 1):
        phi, gam = zoh_chain(gains[i * degree:(i + 1) * degree], gains[2 * degree + i], Ts)
        out += [phi.ravel(), gam.ravel()]
    return np.concatenate(out)


# ------------------------------------------------------------ the blocks

def _kind(block) -> str:
    if isinstance(block, ct.InputOutputSystem) and block.isdtime(strict=True):
        raise ValueError(f"block {block.name!r} is discrete already (dt={block.dt!r}); "
                         f"discretize its continuous form")
    kernels = getattr(block, "kernels", None)
    kind = _KINDS.get(getattr(kernels, "rhs", None))
    if kind is None:
        raise ValueError(f"block {getattr(block, 'name', block)!r} is not the HGO, the extended "
                         f"HGO or the super-twisting observer: it has no discrete form")
    return kind


def _method(kind: str, method) -> str:
    if method in (None, "auto"):
        return METHODS[kind][0]
    if method not in METHODS[kind]:
        raise ValueError(f"unknown discretization {method!r} for the {kind} observer; choose one "
                         f"of {', '.join(METHODS[kind])} or 'auto' (= {METHODS[kind][0]})")
    return method


def discretize(block: ct.NonlinearIOSystem, Ts: float, method: str | None = "auto",
               name: str | None = None) -> ct.NonlinearIOSystem:
    """The discrete-time form of a continuous HGO, extended HGO or super-twisting block.

    Parameters
    ----------
    block : control.NonlinearIOSystem
        A block of :func:`~nhcontrol.blocks.estimators.hgo.hgo_estimator`,
        :func:`~nhcontrol.blocks.estimators.ehgo.ehgo_estimator` or
        :func:`~nhcontrol.blocks.estimators.sta.sta_estimator`; its gains,
        nominal model, params, checks and initial state are kept.
    Ts : float
        Sample time [s], > 0.
    method : str
        ``"euler"``, ``"rk4"``, ``"zoh"`` (HGO and extended HGO) or
        ``"implicit"`` (super-twisting); ``"auto"`` or None: the recommended
        one (:data:`METHODS`, first), ``"zoh"`` or ``"implicit"``.
    name : str, optional
        Block name (default: the continuous block's).

    Returns
    -------
    control.NonlinearIOSystem
        Discrete time with ``dt = Ts``; inputs ``x_meas, y_meas, theta_meas,
        tau_r, tau_l, meas_fresh`` (:data:`DISCRETE_INPUTS`); the continuous
        block's states, outputs and params (overrides through ``params=`` are
        checked as the continuous block checks them, and the exact maps are
        recomputed from them); ``sys.kernels.update`` is the allocation-free
        step, ``sys.initial_state`` the continuous block's.

    Raises
    ------
    ValueError
        ``Ts`` not a finite number > 0, an unknown ``method``, or a block
        that is none of the three observers.
    """
    kind = _kind(block)
    method = _method(kind, method)
    if not finite("sample time Ts", Ts) > 0:
        raise ValueError(f"sample time Ts must be > 0, got {Ts!r}")
    Ts = float(Ts)
    names = tuple(block.kernels.params)
    n = _N[kind]
    degree = 3 if kind == "ehgo" else 2
    zeroed = np.array([k.split("_", 1)[1] not in _KEPT_IN_PREDICTION for k in names[:n - 5]]
                      + [False] * 5)

    def derived(q):  # what the kernel reads after the named params
        predicting = np.where(zeroed, 0.0, q)
        exact = ([_zoh_set(q, degree, Ts), _zoh_set(predicting, degree, Ts)]
                 if method == "zoh" else [])
        return np.concatenate([predicting, [Ts], *exact, [method == "rk4", _CODE[kind]]])

    def validate(p):
        # the continuous block's own checks; the derived entries then follow the
        # named ones (compiled_block appends its table after them: unread)
        q = block.kernel_params(dict(zip(names, p)))
        return np.concatenate([q, derived(q)])

    update = (_RECOMMENDED[kind] if method == METHODS[kind][0] else
              explicit_update7 if kind == "ehgo" else explicit_update5)
    kernels = BlockKernels(out=observer_output_tuple, update=update,
                           feedthrough=False, params=names)
    sys = compiled_block(kernels, inputs=DISCRETE_INPUTS, outputs=ESTIMATE_SIGNALS,
                         states=block.state_labels, params=dict(block.params),
                         validate=validate, name=name or block.name, dt=Ts,
                         table=derived(block.kernel_params({})))
    sys.initial_state = block.initial_state
    sys.discretization = method
    return sys


def hgo_discrete(Ts: float, method: str = "zoh", **settings) -> ct.NonlinearIOSystem:
    """:func:`discretize` of ``hgo_estimator(**settings)`` (gains, ``p0``, ``xhat0``, ``name``)."""
    return discretize(hgo_estimator(**settings), Ts, method)


def ehgo_discrete(Ts: float, method: str = "zoh", **settings) -> ct.NonlinearIOSystem:
    """:func:`discretize` of ``ehgo_estimator(**settings)``."""
    return discretize(ehgo_estimator(**settings), Ts, method)


def sta_discrete(Ts: float, method: str = "implicit", **settings) -> ct.NonlinearIOSystem:
    """:func:`discretize` of ``sta_estimator(**settings)``."""
    return discretize(sta_estimator(**settings), Ts, method)


def form_of(entry):
    """The discrete-form builder of a registry entry: its own hook, or this module's.

    Returns
    -------
    callable or None
        ``form(spec, Ts, method)``; None: the estimator has no discrete form.
    """
    if entry.discrete_form is not None:
        return entry.discrete_form
    return discrete_form if entry.name in METHODS else None


def discrete_form(spec, Ts: float, method: str | None = "auto") -> ct.NonlinearIOSystem:
    """The discrete form of a loop specification's estimator block (the registry's hook).

    ``spec.estimator.build(spec)`` is discretized by :func:`discretize`.
    """
    return discretize(spec.estimator.build(spec), Ts, method)
