"""Recursive integral backstepping: the comparison controller of the paper's [1].

**A reconstruction.** The paper compares its BSMC with "the backstepping
controller in reference [1]", most likely M. J. Rabbani and A. Y. Memon,
*Trajectory Tracking and Stabilization of Nonholonomic Wheeled Mobile Robot
Using Recursive Integral Backstepping Control*, Electronics 2021, 10(16),
1992, whose full text is not available here. Its published description: the
same MIMO nontriangular normal form, a standard integral backstepping
controller for the orientation, then recursive integral backstepping driving
the position error to zero, from nominal parameters, Lyapunov-based. We
rebuild that on our normal form: the BSMC's virtual-control chain
(:mod:`nhcontrol.blocks.bsmc`), with an integrator at the first step of each
chain and linear damping where the BSMC has ``γ sat(s/μ)``; no robustifying
switching term. Full derivation and Lyapunov argument: ``docs/backstepping.md``.

Errors as in the BSMC (e1,1 = wrap(θ − θr), e1,2 = ω − ωr, ηe = η − ηr,
e2,1, e2,2); block states χ1 = ∫ e1,1 dt, χ2 = ∫ ηe dt, both starting at 0.

Heading loop Σ1::

    φ1 = −k1 e1,1 − λ1 χ1,   s1 = e1,2 − φ1
    u1 = ω̇r + φ̇1 − e1,1 − c1 s1 = ω̇r − k1 e1,2 − (1 + λ1) e1,1 − c1 s1

Position loop Σ2 through the internal state::

    D  = ωr + φ1                   the heading rate on s1 = 0
    G  = D / (D² + δ²)             the BSMC's damped inverse of D
    N  = k3 ηe + λ2 χ2
    φ2 = −N G,   z = e2,1 − φ2
    φ3 = φ̇2 − ηe ω − k4 z,   s2 = e2,2 − φ3
    u2 = ξ̇2,2r + φ̇3 − z − c2 s2

τ = β̄0⁻¹(u − ᾱ − Γ̄0) (Eq. 20). With λ1 = λ2 = 0 and c = γ/μ this is the
BSMC's law inside its boundary layers; the integrators and the missing
saturation are the differences.

Derivatives kept: φ̇1, φ̇2, φ̈2 (inside φ̇3) and φ̇3 are exact time
derivatives along the nominal feedback-linearized model (ω̇ = u1,
ξ̇2,2 = u2, ξ̇2,1 = ξ2,2, η̇ = ω ξ2,1, χ̇ = [e1,1, ηe]) and the reference's
own derivatives; nothing is dropped. ``tests/test_backstepping.py`` checks
them against central differences along the nominal closed loop.

Gain rule (:meth:`BacksteppingGains.from_bsmc`): k1, k3, k4, δ and the torque
bound are the BSMC's; the damping c_i = γ_i/μ_i is the BSMC's boundary-layer
slope, so both controllers have the same small-signal loop; the integral
gains λ1 = k1²/4, λ2 = k3²/4 make each first step s² + k s + λ critically
damped (real poles, the spirit of the paper's C2), the fastest integral
action that adds no oscillation to the BSMC's pole at −k. Not tuned on
simulations.

On a posture the heading integrator makes D cross zero (near 4/k1 = 1.6 s
from the scenario's start), where G peaks at 1/(2δ): the run warns
(:func:`check_backstepping_posture`); measured consequences in
``docs/backstepping.md``.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass, fields

import control as ct
import numpy as np

from ..kernel import kernel, wrap_angle
from ..registry import CONTROLLERS, ControllerEntry
from ..systems.model import bind_kernels, nominal_of
from ..systems.wmr import WMRParameters, linearizing_torque
from .bsmc import (
    CONTROLLER_INPUTS,
    CONTROLLER_OUTPUTS,
    POSTURE_GAINS,
    TRACKING_GAINS,
    BSMCGains,
    clip_torque,
    coerce_gains,
    controller_check,
    controller_params,
    estimate_to_normal,
    position_chain,
)
from .compiled import BlockKernels, compiled_block

__all__ = ["BacksteppingGains", "backstepping_controller", "backstepping_law",
           "backstepping_terms", "backstepping_rhs", "backstepping_output", "BS_TERM_NAMES",
           "BS_STATES", "BS_PREFIX", "heading_rate_sign_change", "check_backstepping_posture"]

#: Intermediate quantities returned by :func:`backstepping_terms`, in order.
BS_TERM_NAMES = ("s1", "z", "s2", "D", "phi1", "dphi1", "phi2", "dphi2", "phi3", "dphi3",
                 "u1", "u2", "c1_margin")
#: The block's states: the integrals of the heading error and of ηe.
BS_STATES = ("chi_theta", "chi_eta")
#: Parameter-name prefix of the block's gains (python-control merges params).
BS_PREFIX = "ibs_"


@dataclass(frozen=True)
class BacksteppingGains:
    """Integral-backstepping design parameters.

    Defaults are :meth:`from_bsmc` of the paper's tracking BSMC gains
    (``BSMCGains()``): k1 = 3.5, k3 = 4, k4 = 20, c1 = 100, c2 = 1000,
    λ1 = k1²/4, λ2 = k3²/4, δ = 0, no torque bound.

    Parameters
    ----------
    k1, k3, k4 : float
        Backstepping gains of the virtual controls φ1, φ2, φ3, finite > 0.
    c1, c2 : float
        Linear damping of the last step of each chain (s1, s2), finite > 0.
    lam1, lam2 : float
        Integral gains on ∫e1,1 and ∫ηe, finite >= 0 (0: plain backstepping).
    delta : float
        Damping of the inverse of D, finite >= 0 (0: 1/D).
    tau_max : float
        Per-wheel torque bound in N·m, > 0 (``inf``: none).

    Raises
    ------
    ValueError
        If a value is not a number or out of its range; the message names it.

    See Also
    --------
    backstepping_controller : the controller block these gains parametrize.

    Examples
    --------
    >>> from nhcontrol.blocks import BacksteppingGains, BSMCGains
    >>> BacksteppingGains()  # doctest: +NORMALIZE_WHITESPACE
    BacksteppingGains(k1=3.5, k3=4.0, k4=20.0, c1=100.0, c2=1000.0, lam1=3.0625, lam2=4.0,
                      delta=0.0, tau_max=inf)
    >>> gains = BacksteppingGains.from_bsmc(BSMCGains(gamma1=20.0, mu1=0.5))
    >>> gains.c1  # gamma1 / mu1
    40.0
    """

    k1: float = 3.5
    k3: float = 4.0
    k4: float = 20.0
    c1: float = 100.0
    c2: float = 1000.0
    lam1: float = 3.5 ** 2 / 4
    lam2: float = 4.0
    delta: float = 0.0
    tau_max: float = math.inf

    def __post_init__(self):
        coerce_gains(self, "backstepping")
        for name in ("k1", "k3", "k4", "c1", "c2"):
            _check(name, getattr(self, name), "finite and > 0", lambda v: 0 < v < math.inf)
        for name in ("lam1", "lam2", "delta"):
            _check(name, getattr(self, name), "finite and >= 0", lambda v: 0 <= v < math.inf)
        _check("tau_max", self.tau_max, "> 0 (inf: no bound)", lambda v: v > 0)

    @classmethod
    def from_bsmc(cls, gains: BSMCGains, **overrides) -> BacksteppingGains:
        """The documented gain rule: the same loop as the BSMC inside its boundary layers.

        k1, k3, k4, δ, τmax are copied; c_i = γ_i/μ_i; λ1 = k1²/4, λ2 = k3²/4
        (critically damped first steps). ``overrides`` replace single values.
        """
        base = dict(k1=gains.k1, k3=gains.k3, k4=gains.k4, c1=gains.gamma1 / gains.mu1,
                    c2=gains.gamma2 / gains.mu2, lam1=gains.k1 ** 2 / 4, lam2=gains.k3 ** 2 / 4,
                    delta=gains.delta, tau_max=gains.tau_max)
        base.update(overrides)
        return cls(**base)

    @classmethod
    def posture(cls, **overrides) -> BacksteppingGains:
        """:meth:`from_bsmc` of the paper's posture BSMC gains (``BSMCGains.posture()``)."""
        return cls.from_bsmc(BSMCGains.posture(), **overrides)

    @property
    def array(self) -> np.ndarray:
        """Kernel gain vector, in field order."""
        return np.array([getattr(self, f.name) for f in fields(self)])

    def to_params(self, prefix: str = BS_PREFIX) -> dict[str, float]:
        return {f"{prefix}{k}": v for k, v in asdict(self).items()}


GAIN_NAMES = tuple(f.name for f in fields(BacksteppingGains))


def _check(name, value, what, ok):
    if not ok(value):
        raise ValueError(f"backstepping gain {name} must be {what}, got {value!r}")


@kernel
def backstepping_terms(chi, est, ref, g):
    """Auxiliary inputs, integrator rates and intermediate signals.

    Parameters
    ----------
    chi : array (2,)
        Integrator states ``[∫e1,1, ∫ηe]``.
    est : array (5,)
        Estimate ``[x, y, θ, v, ω]``.
    ref : array (11,)
        Reference vector (order of ``REF_SIGNALS``).
    g : array
        ``BacksteppingGains.array``.

    Returns
    -------
    terms : array (13,)
        Values in the order of :data:`BS_TERM_NAMES`.
    dchi : array (2,)
        ``[e1,1, ηe]``, the integrator rates.
    """
    k1, k3, k4, c1, c2, lam1, lam2, delta = g[0], g[1], g[2], g[3], g[4], g[5], g[6], g[7]
    zs = estimate_to_normal(est)
    eta, w, xi21, xi22 = zs[0], zs[2], zs[3], zs[4]
    wr, eta_r, xi21r, xi22r = ref[4], ref[5], ref[6], ref[7]
    dwr, ddwr, dxi22r = ref[8], ref[9], ref[10]

    # Σ1: integral backstepping on the heading (χ̇1 = e11)
    e11 = wrap_angle(zs[1] - ref[2])
    e12 = w - wr
    phi1 = -k1 * e11 - lam1 * chi[0]
    dphi1 = -k1 * e12 - lam1 * e11
    s1 = e12 - phi1
    u1 = dwr + dphi1 - e11 - c1 * s1

    # Σ2: derivatives along the nominal model (ω̇ = u1, ξ̇21 = ξ22, χ̇2 = ηe)
    ee = eta - eta_r
    dee = w * xi21 - wr * xi21r
    ddee = u1 * xi21 + w * xi22 - dwr * xi21r - wr * xi22r
    D = wr + phi1
    dD = dwr + dphi1
    ddD = ddwr - k1 * (u1 - dwr) - lam1 * e12
    e22 = xi22 - xi22r
    phi2, dphi2, z, phi3, dphi3 = position_chain(
        k3 * ee + lam2 * chi[1], k3 * dee + lam2 * ee, k3 * ddee + lam2 * dee,
        D, dD, ddD, delta, ee, dee, xi21 - xi21r, e22, w, u1, k4)
    s2 = e22 - phi3
    u2 = dxi22r + dphi3 - z - c2 * s2

    out = np.empty(13)
    out[0], out[1], out[2], out[3] = s1, z, s2, D
    out[4], out[5], out[6], out[7], out[8], out[9] = phi1, dphi1, phi2, dphi2, phi3, dphi3
    out[10], out[11] = u1, u2
    out[12] = abs(wr) - abs(wr - D)  # C1 analogue: D keeps the sign of ωr while > 0
    dchi = np.empty(2)
    dchi[0], dchi[1] = e11, ee
    return out, dchi


@kernel
def backstepping_law(chi, est, ref, g, p0):
    """Wheel torques ``[τr, τl]`` (saturated at ``g[8]``) and integrator rates.

    Parameters
    ----------
    chi, est, ref, g
        As in :func:`backstepping_terms`.
    p0 : array (5,)
        Nominal parameters ``[r, m, L, d, I]``.

    Returns
    -------
    tau : array (2,)
    dchi : array (2,)
    """
    terms, dchi = backstepping_terms(chi, est, ref, g)
    tau = linearizing_torque(terms[10:12], estimate_to_normal(est), p0)
    return clip_torque(tau, g[8]), dchi


@kernel
def backstepping_rhs(t, x, u, p):
    """Block kernel: the integrator rates; u = [estimate (5), reference (11)],
    p = [gains (9), nominal (5)]."""
    _, dchi = backstepping_terms(x, u[:5], u[5:], p[:9])
    return dchi


@kernel
def backstepping_output(t, x, u, p):
    """Block kernel: ``[τr, τl, s1, z, s2, D, c1_margin]``; u, p as :func:`backstepping_rhs`."""
    est, g = u[:5], p[:9]
    terms, _ = backstepping_terms(x, est, u[5:], g)
    tau = clip_torque(linearizing_torque(terms[10:12], estimate_to_normal(est), p[9:]), g[8])
    out = np.empty(7)
    out[0], out[1] = tau[0], tau[1]
    out[2], out[3], out[4], out[5], out[6] = terms[0], terms[1], terms[2], terms[3], terms[12]
    return out


def backstepping_controller(gains: BacksteppingGains | BSMCGains | None = None,
                            nominal: WMRParameters | None = None,
                            name: str = "controller", model=None) -> ct.NonlinearIOSystem:
    """The integral backstepping controller as a ``NonlinearIOSystem``.

    Parameters
    ----------
    gains : BacksteppingGains or BSMCGains, optional
        BSMC gains are converted by :meth:`BacksteppingGains.from_bsmc`, so
        ``simulate(controller="backstepping")`` compares like with like.
        Default: ``from_bsmc`` of the scenarios' tracking gains
        (``BSMCGains(delta=0.01)``). Becomes params ``ibs_k1`` …
    nominal : WMRParameters, optional
        The nominal model (params ``ctrl_r`` …).
    name : str
        Block name.
    model : WMRModel or DerivedModel, optional
        The system the kernels run on (``SystemEntry.model()``; default the
        WMR), ``nominal`` its parameters: see :doc:`/generic`.

    Returns
    -------
    control.NonlinearIOSystem
        States ``chi_theta, chi_eta`` (integrals, start at 0); inputs the
        estimate and reference signals; outputs ``tau_r, tau_l`` and the
        diagnostics ``s1, z, s2, D, c1_margin`` (as named by the BSMC; s1, s2
        are the last-step errors here, not sliding variables).

    Raises
    ------
    ValueError
        If a gain or nominal parameter overridden through ``params=`` is out
        of its range.

    Examples
    --------
    >>> import numpy as np
    >>> from nhcontrol.blocks import backstepping_controller, circle
    >>> ctrl = backstepping_controller()
    >>> ctrl.state_labels, ctrl.initial_state
    (['chi_theta', 'chi_eta'], array([0., 0.]))
    >>> ctrl.params["ibs_c1"], ctrl.params["ibs_lam1"]
    (100.0, 3.0625)

    The integrators grow with the heading error and the error in η (the
    lateral coordinate x sin θ − y cos θ): 10 cm ahead on the circle at
    t = 0, where θr = π/2, η is off by 0.1 m:

    >>> ref = circle()(0.0)
    >>> est = ref[:5].copy()
    >>> est[0] += 0.1
    >>> print(np.round(ctrl.dynamics(0.0, ctrl.initial_state, np.concatenate([est, ref])), 12))
    [0.  0.1]
    """
    gains = _backstepping_gains(TRACKING_GAINS if gains is None else gains)
    nominal = nominal or nominal_of(model)
    params = controller_params(gains, BS_PREFIX, nominal)
    kernels = bind_kernels(BlockKernels(out=backstepping_output, rhs=backstepping_rhs,
                                        params=tuple(params)), model)
    sys = compiled_block(kernels, inputs=CONTROLLER_INPUTS, outputs=CONTROLLER_OUTPUTS,
                         states=BS_STATES, params=params,
                         validate=controller_check(BacksteppingGains, nominal), name=name)
    sys.initial_state = np.zeros(len(BS_STATES))
    return sys


def _backstepping_gains(gains) -> BacksteppingGains:
    """BSMC gains by the gain rule :meth:`BacksteppingGains.from_bsmc`; its own as given."""
    if isinstance(gains, BSMCGains):
        return BacksteppingGains.from_bsmc(gains)
    if not isinstance(gains, BacksteppingGains):
        raise ValueError(f"the backstepping controller needs BacksteppingGains or BSMCGains, "
                         f"got {type(gains).__name__}")
    return gains


def heading_rate_sign_change(gains: BacksteppingGains, e11_0: float, e12_0: float = 0.0,
                             horizon: float = 10.0) -> float | None:
    """First time D = φ1 changes sign along the nominal heading loop of a posture run.

    On a posture (ωr = 0) and the nominal model, Σ1 is linear in
    x = (χ1, e1,1, s1): ẋ = A x with A = [[0, 1, 0], [−λ1, −k1, 1], [0, −1, −c1]],
    x(0) = (0, e1,1(0), e1,2(0) + k1 e1,1(0)), and D = −k1 e1,1 − λ1 χ1. The
    position loop divides by D (φ2 = −(k3ηe + λ2χ2) G, G = D/(D² + δ²)),
    so where D crosses zero G peaks at 1/(2δ). With λ1 > 0 and χ1(0) = 0,
    ∫e1,1 dt must return to 0, the heading overshoots and D ≈ θ̇ crosses
    zero (near 4/k1 when c1 ≫ k1: the double pole at −k1/2).

    Parameters
    ----------
    gains : BacksteppingGains
    e11_0, e12_0 : float
        Initial heading error wrap(θ − θr) [rad] and rate error ω − ωr [rad/s].
    horizon : float
        How far to look [s].

    Returns
    -------
    float or None
        The first sign change of D in (0, horizon] [s], None if D keeps its sign.

    Examples
    --------
    >>> import math
    >>> from nhcontrol.blocks.backstepping import BacksteppingGains, heading_rate_sign_change
    >>> round(heading_rate_sign_change(BacksteppingGains.posture(), math.pi / 2), 3)
    1.604
    >>> print(heading_rate_sign_change(BacksteppingGains.posture(lam1=0.0), math.pi / 2))
    None
    """
    from scipy.linalg import expm
    from scipy.optimize import brentq

    k1, c1, lam1 = gains.k1, gains.c1, gains.lam1
    a = np.array([[0.0, 1.0, 0.0], [-lam1, -k1, 1.0], [0.0, -1.0, -c1]])
    x0 = np.array([0.0, e11_0, e12_0 + k1 * e11_0])
    c = np.array([-lam1, -k1, 0.0])
    # exact samples: a geometric grid over the fast transient (~1/c1), then a uniform one
    n = 20000
    h = horizon / n
    early = np.geomspace(min(h, 1e-3 / (k1 + c1)), h, 60)[:-1]
    step = expm(a * h)
    xs = np.empty((n + early.size + 1, 3))
    xs[0] = x0
    xs[1:early.size + 1] = [expm(a * t) @ x0 for t in early]
    xs[early.size + 1] = step @ x0
    for i in range(early.size + 1, n + early.size):
        xs[i + 1] = step @ xs[i]
    ts = np.concatenate([[0.0], early, h * np.arange(1, n + 1)])
    d = xs @ c
    tiny = 1e-12 * max(abs(d[0]), np.abs(x0).max())  # below: rounding, not a sign
    idx = np.nonzero(np.abs(d) > tiny)[0]
    flips = np.nonzero(d[idx[:-1]] * d[idx[1:]] < 0)[0]
    if flips.size:
        lo, hi = ts[idx[flips[0]]], ts[idx[flips[0] + 1]]
        return float(brentq(lambda t: c @ expm(a * t) @ x0, lo, hi, xtol=1e-12))
    return None


def check_backstepping_posture(spec, stacklevel: int = 4) -> None:
    """Warn when a posture run's D = ωr + φ1 will cross zero (:func:`heading_rate_sign_change`).

    The BSMC's condition C2 keeps its heading from crossing zero, so its D =
    −k1θ keeps its sign; the backstepping's heading integrator makes D change
    sign, where its position loop's G = D/(D² + δ²) peaks at 1/(2δ). Not an
    error and not a :class:`~nhcontrol.exceptions.ConditionWarning` (the
    tuner rejects those): other gains survive the crossing. Measured
    figures: ``docs/backstepping.md``. The registered check
    (``simulate``, ``build``) warns once per process.

    Parameters
    ----------
    spec : LoopSpec
        A resolved run (:func:`nhcontrol.resolve`); tracking runs pass.
    stacklevel : int
        Of the warning.

    Warns
    -----
    UserWarning
        One line: when D changes sign, the value G peaks at there.

    Examples
    --------
    >>> import warnings, nhcontrol
    >>> from nhcontrol.blocks.backstepping import check_backstepping_posture
    >>> with warnings.catch_warnings(record=True) as caught:
    ...     warnings.simplefilter("always")
    ...     check_backstepping_posture(nhcontrol.resolve("posture", controller="backstepping"))
    >>> print(str(caught[0].message)[:72])
    backstepping on a posture: D = omega_r + phi1, the heading rate the posi
    """
    message = _posture_crossing(spec)
    if message is not None:
        warnings.warn(message, UserWarning, stacklevel=stacklevel)


def _posture_crossing(spec) -> str | None:
    """The warning of :func:`check_backstepping_posture`, None where it has none."""
    if not spec.posture:
        return None
    gains, pose0, ref0 = spec.gains, spec.x0, spec.path(0.0)
    t = heading_rate_sign_change(gains, wrap_angle(pose0[2] - ref0[2]), -ref0[4], spec.t_final)
    if t is None:
        return None
    peak = "1/D is singular" if gains.delta == 0 else f"G peaks at 1/(2 delta) = " \
        f"{0.5 / gains.delta:.3g}"
    return (f"backstepping on a posture: D = omega_r + phi1, the heading rate the position "
            f"loop divides by, changes sign at t = {t:.3g} s (the heading integrator lam1 = "
            f"{gains.lam1:.3g} makes theta overshoot); there {peak} and the robot may be "
            f"thrown far or diverge (docs/backstepping.md)")


#: Whether this process has warned (:func:`_check_once`).
_WARNED = {"posture": False}


def _check_once(spec) -> None:
    """The registered check: :func:`check_backstepping_posture` once per process, so
    the tuner's and the Monte Carlo's many builds do not repeat the line."""
    if _WARNED["posture"]:
        return
    message = _posture_crossing(spec)
    if message is not None:
        _WARNED["posture"] = True
        warnings.warn(message, UserWarning, stacklevel=4)


CONTROLLERS.register(ControllerEntry(
    "backstepping", build=lambda spec: backstepping_controller(spec.gains, spec.nominal,
                                                               model=spec.model),
    gains=lambda kind: BacksteppingGains.from_bsmc(
        POSTURE_GAINS if kind == "posture" else TRACKING_GAINS),
    coerce=_backstepping_gains, check=_check_once,
    help="integral backstepping of the paper's ref. [1] (reconstruction)"))
