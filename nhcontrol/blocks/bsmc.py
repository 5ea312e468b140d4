"""Backstepping sliding-mode control (BSMC) for tracking and posture stabilization.

The paper's Sections 4, 5, 7.2 and 7.3 on the WMR normal form, with the
feedback-linearizing layer of Eq. 20 on nominal parameters. Errors
e1,1 = wrap(θ − θr), e1,2 = ω − ωr, e2,1 = ξ2,1 − ξ2,1r, e2,2 = ξ2,2 − ξ2,2r,
ηe = η − ηr. Posture stabilization is the zero reference.

Heading loop Σ1 (Eqs. 32–33, 62a)::

    s1 = e1,2 + k1 e1,1
    u1 = ω̇r − k1 e1,2 − e1,1 − γ1 sat(s1/μ1)      (u1,eq = ω̇r − k1 s1 + k1² e1,1 − e1,1)

Position loop Σ2 through the internal state (Eqs. 34–39, 62b–c)::

    D  = ωr − k1 e1,1                 the heading rate on s1 = 0
    G  = D / (D² + δ²)                damped inverse of D (G = 1/D for δ = 0)
    φ2 = −k3 ηe G,   z = e2,1 − φ2
    φ3 = φ̇2 − ηe ω − k4 z,   s2 = e2,2 − φ3
    u2 = ξ̇2,2r + φ̇3 − z − γ2 sat(s2/μ2)

With V2 = ½e1,1² + ½s1² and V5 = ½ηe² + ½z² + ½s2² this gives, on the
nominal model (η̇e = ω e2,1 + e1,2 ξ2,1r, ω = D + s1)::

    V̇2 = −k1 e1,1² − γ1 s1 sat(s1/μ1)
    V̇5 = −k3 D G ηe² − k4 z² − γ2 s2 sat(s2/μ2) + ηe (s1 φ2 + e1,2 ξ2,1r)

where D G = D²/(D² + δ²) (1 for δ = 0), and the last term is the coupling
from Σ1, which vanishes as e1,1, s1 → 0 (the cascade argument of the paper).

Reading of the printed Eq. 32: we use Khalil's form u = u_eq − γ sat(s/μ),
with γ ≥ σ/(1 − a) + γ0; the factor (1 − a) is the worst-case shrink of
the switching gain under the input uncertainty |Δu| ≤ a|u|, and enters the C2
check, not the law.

Derivatives kept: φ̇2 and φ̇3 are the *exact* time derivatives along the
nominal feedback-linearized model (ω̇ = u1, ξ̇2,2 = u2, ξ̇2,1 = ξ2,2,
η̇ = ω ξ2,1) and the reference's own derivatives, which is why the
reference carries ω̈r. Nothing is dropped (the paper's Eq. 66 drops part of
φ̈2); what the nominal model does not know (parameter error, τd) is left to
the sliding terms. ``tests/test_bsmc.py`` checks φ̇2 and φ̇3 against central
differences along the nominal closed loop.

The damped inverse G is the remedy for condition C1 (Eq. 65): where
ωr → 0 (a lemniscate's inflection points, or the end of a posture
manoeuvre, where D = −k1 θ → 0) the paper's 1/D is singular; G keeps φ2
bounded by k3|ηe|/(2δ) and leaves the paper's law unchanged where |D| ≫ δ.
δ = 0 is the paper's law exactly.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass, fields

import control as ct
import numpy as np

from ..exceptions import ConditionWarning
from ..kernel import kernel, wrap_angle
from ..registry import CONTROLLERS, ControllerEntry
from ..systems.model import bind_kernels, nominal_of, parameter_check
from ..systems.wmr import WMRParameters, decoupling_torque, pose_coordinates
from .compiled import BlockKernels, compiled_block
from .references import REF_SIGNALS
from .signals import ESTIMATE_SIGNALS

__all__ = ["BSMCGains", "TRACKING_GAINS", "POSTURE_GAINS", "check_bsmc_conditions",
           "bsmc_controller", "bsmc_law", "bsmc_terms", "bsmc_output", "bsmc_output_tuple",
           "ESTIMATE_SIGNALS", "TERM_NAMES", "CONTROLLER_OUTPUTS", "CONTROLLER_INPUTS",
           "clip_torque", "wrap_angle", "check_c1", "c2_margin", "damped_inverse",
           "position_chain", "bsmc_values", "bsmc_torque", "estimate_coordinates", "clip"]

#: Outputs of every controller block: the torques, then diagnostics.
CONTROLLER_OUTPUTS = ("tau_r", "tau_l", "s1", "z", "s2", "D", "c1_margin")
#: Inputs of every controller block: the estimate, then the reference.
CONTROLLER_INPUTS = ESTIMATE_SIGNALS + REF_SIGNALS
#: Intermediate quantities returned by :func:`bsmc_terms`, in order.
TERM_NAMES = ("s1", "z", "s2", "D", "phi2", "dphi2", "phi3", "dphi3", "u1", "u2", "c1_margin")


def coerce_gains(gains, what: str) -> None:
    """Every field of a frozen gains dataclass to float; a non-number or NaN raises."""
    for f in fields(gains):
        v = getattr(gains, f.name)
        try:
            v = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"{what} gain {f.name} must be a number, got {v!r}") from None
        if math.isnan(v):
            raise ValueError(f"{what} gain {f.name} is NaN")
        object.__setattr__(gains, f.name, v)


@dataclass(frozen=True)
class BSMCGains:
    """BSMC design parameters (defaults: the paper's tracking set, Section 8).

    Parameters
    ----------
    k1, k3, k4 : float
        Backstepping gains, > 0.
    a1, a2 : float
        Bounds on the relative input uncertainty, 0 <= a < 1.
    gamma1, gamma2 : float
        Switching gains, > 0.
    mu1, mu2 : float
        Boundary-layer widths of sat(s/μ), > 0.
    delta : float
        Damping of the inverse of D (>= 0; 0 is the paper's 1/D).
    tau_max : float
        Per-wheel torque bound in N·m (``inf``: no saturation). A bounded
        control is Khalil's remedy for the peaking of a high-gain observer.

    Raises
    ------
    ValueError
        If a value is not a number or out of its range; the message names it.

    See Also
    --------
    bsmc_controller : the controller block these gains parametrize.

    Examples
    --------
    >>> from nhcontrol.blocks import BSMCGains
    >>> gains = BSMCGains(tau_max=40.0)
    >>> gains.k1, gains.gamma2, gains.tau_max
    (3.5, 100.0, 40.0)
    >>> BSMCGains.posture().a1  # the paper's posture set
    0.7
    >>> gains.to_params("bsmc_")["bsmc_mu1"]
    0.1
    """

    k1: float = 3.5
    k3: float = 4.0
    k4: float = 20.0
    a1: float = 0.2
    a2: float = 0.2
    gamma1: float = 10.0
    gamma2: float = 100.0
    mu1: float = 0.1
    mu2: float = 0.1
    delta: float = 0.0
    tau_max: float = math.inf

    def __post_init__(self):
        coerce_gains(self, "BSMC")
        for name in ("k1", "k3", "k4", "gamma1", "gamma2", "mu1", "mu2", "tau_max"):
            value = getattr(self, name)
            if not value > 0 or (name != "tau_max" and math.isinf(value)):
                raise ValueError(f"BSMC gain {name} must be finite and > 0, got {value!r}")
        for name in ("a1", "a2"):
            if not 0 <= getattr(self, name) < 1:
                raise ValueError(f"BSMC gain {name} must satisfy 0 <= {name} < 1, "
                                 f"got {getattr(self, name)!r}")
        if not (0 <= self.delta < math.inf):
            raise ValueError(f"BSMC gain delta must be finite and >= 0, got {self.delta!r}")

    @property
    def array(self) -> np.ndarray:
        """Kernel gain vector, in field order."""
        return np.array([getattr(self, f.name) for f in fields(self)])

    def to_params(self, prefix: str = "bsmc_") -> dict[str, float]:
        return {f"{prefix}{k}": v for k, v in asdict(self).items()}

    @classmethod
    def posture(cls, **overrides) -> BSMCGains:
        """The paper's posture-stabilization gains (Section 8), with a small
        damping δ as the end-of-manoeuvre guard (see module docstring)."""
        base = dict(k1=2.5, k3=8.0, k4=7.0, a1=0.7, a2=0.7, gamma1=12.0, gamma2=150.0,
                    mu1=0.1, mu2=0.1, delta=1e-3)
        base.update(overrides)
        return cls(**base)


GAIN_NAMES = tuple(f.name for f in fields(BSMCGains))


@kernel
def sat(s):
    return min(1.0, max(-1.0, s))


@kernel
def estimate_coordinates(est):
    """Core of :func:`estimate_to_normal`: ``(η, ξ11, ξ12, ξ21, ξ22)`` as a tuple."""
    th, v, w = est[2], est[3], est[4]
    eta, xi21 = pose_coordinates(est[0], est[1], th)
    return eta, th, w, xi21, v - w * eta


@kernel
def estimate_to_normal(est):
    """``[x, y, θ, v, ω]`` to the normal-form state ``[η, ξ11, ξ12, ξ21, ξ22]``."""
    return np.array(estimate_coordinates(est))


@kernel
def damped_inverse(D, delta):
    """G = D/(D² + δ²) and its first two derivatives with respect to D.

    Returns zeros where D = δ = 0 (no value; C1 violated): python-control
    probes static blocks with zero inputs, and one NaN would poison the loop.
    """
    den = D * D + delta * delta
    if not den > 0.0:
        return 0.0, 0.0, 0.0
    G = D / den
    dG = (delta * delta - D * D) / (den * den)
    d2G = 2.0 * D * (D * D - 3.0 * delta * delta) / (den * den * den)
    return G, dG, d2G


@kernel
def position_chain(N, dN, ddN, D, dD, ddD, delta, ee, dee, e21, e22, w, u1, k4):
    """The position loop's virtual controls and their exact derivatives.

    φ2 = −N G(D) with the damped inverse G, z = e2,1 − φ2,
    φ3 = φ̇2 − ηe ω − k4 z, given N (k3 ηe, plus an integral term for the
    backstepping controller), D and their first two time derivatives along
    the nominal model, and ηe, η̇e, e2,1, e2,2, ω, u1 (= ω̇).

    Returns
    -------
    phi2, dphi2, z, phi3, dphi3 : float
    """
    G, G1, G2 = damped_inverse(D, delta)
    dG = G1 * dD
    ddG = G2 * dD * dD + G1 * ddD
    phi2 = -N * G
    dphi2 = -(dN * G + N * dG)
    ddphi2 = -(ddN * G + 2.0 * dN * dG + N * ddG)
    z = e21 - phi2
    dz = e22 - dphi2
    phi3 = dphi2 - ee * w - k4 * z
    dphi3 = ddphi2 - dee * w - ee * u1 - k4 * dz
    return phi2, dphi2, z, phi3, dphi3


@kernel
def bsmc_values(est, ref, g):
    """Core of :func:`bsmc_terms`: the values of :data:`TERM_NAMES` as an 11-tuple."""
    k1, k3, k4, g1, g2, mu1, mu2, delta = g[0], g[1], g[2], g[5], g[6], g[7], g[8], g[9]
    eta, th, w, xi21, xi22 = estimate_coordinates(est)
    wr, eta_r, xi21r, xi22r = ref[4], ref[5], ref[6], ref[7]
    dwr, ddwr, dxi22r = ref[8], ref[9], ref[10]

    # Σ1: heading
    e11 = wrap_angle(th - ref[2])
    e12 = w - wr
    s1 = e12 + k1 * e11
    u1 = dwr - k1 * e12 - e11 - g1 * sat(s1 / mu1)

    # Σ2: position through η; time derivatives along the nominal model (ω̇ = u1)
    ee = eta - eta_r
    dee = w * xi21 - wr * xi21r
    ddee = u1 * xi21 + w * xi22 - dwr * xi21r - wr * xi22r
    D = wr - k1 * e11
    dD = dwr - k1 * e12
    ddD = ddwr - k1 * (u1 - dwr)
    e22 = xi22 - xi22r
    phi2, dphi2, z, phi3, dphi3 = position_chain(
        k3 * ee, k3 * dee, k3 * ddee, D, dD, ddD, delta, ee, dee, xi21 - xi21r, e22, w, u1, k4)
    s2 = e22 - phi3
    u2 = dxi22r + dphi3 - z - g2 * sat(s2 / mu2)
    c1_margin = abs(wr) - abs(k1 * e11)  # C1 (Eq. 65): must stay > 0 for δ = 0
    return s1, z, s2, D, phi2, dphi2, phi3, dphi3, u1, u2, c1_margin


@kernel
def bsmc_terms(est, ref, g):
    """The BSMC's auxiliary inputs and intermediate signals (see module docstring).

    Parameters
    ----------
    est : array (5,)
        Estimate ``[x, y, θ, v, ω]``.
    ref : array (11,)
        Reference vector (order of ``REF_SIGNALS``).
    g : array
        ``BSMCGains.array``.

    Returns
    -------
    array (11,)
        Values in the order of :data:`TERM_NAMES`.
    """
    return np.array(bsmc_values(est, ref, g))


@kernel
def clip(v, vmax):
    """``v`` saturated at ±``vmax``."""
    return min(vmax, max(-vmax, v))


@kernel
def clip_torque(tau, tmax):
    """Saturate both wheel torques at ±``tmax`` in place; returns ``tau``."""
    tau[0] = clip(tau[0], tmax)
    tau[1] = clip(tau[1], tmax)
    return tau


@kernel
def bsmc_torque(est, ref, g, p0):
    """Core of :func:`bsmc_law`: ``(τr, τl, terms)``, the torques saturated at ``g[10]``."""
    terms = bsmc_values(est, ref, g)
    eta, th, w, xi21, xi22 = estimate_coordinates(est)
    tr, tl = decoupling_torque(terms[8], terms[9], eta, th, w, xi21, xi22, p0)
    return clip(tr, g[10]), clip(tl, g[10]), terms


@kernel
def bsmc_law(est, ref, g, p0):
    """Wheel torques ``[τr, τl]`` of the BSMC, saturated at ``g[10]`` per wheel."""
    tr, tl, _ = bsmc_torque(est, ref, g, p0)
    return np.array((tr, tl))


@kernel
def bsmc_output_tuple(t, x, u, p):
    """Block kernel: u = [estimate (5), reference (11)], p = [gains (11), nominal (5)].

    Returns ``(τr, τl, s1, z, s2, D, c1_margin)`` (:data:`CONTROLLER_OUTPUTS`).
    """
    tr, tl, terms = bsmc_torque(u, u[5:], p, p[11:])
    return tr, tl, terms[0], terms[1], terms[2], terms[3], terms[10]


@kernel
def bsmc_output(t, x, u, p):
    """:func:`bsmc_output_tuple` as an array (the block itself calls the tuple form)."""
    return np.array(bsmc_output_tuple(t, x, u, p))


def controller_params(gains, prefix: str, nominal: WMRParameters) -> dict[str, float]:
    """A controller block's params: its gains, then the nominal model ``ctrl_r … ctrl_I``."""
    return {**gains.to_params(prefix), **nominal.to_params("ctrl_")}


def controller_check(gains_class, nominal):
    """Override check of a controller's kernel vector: the gains class, then the nominal
    model's own class."""
    n = len(fields(gains_class))
    nominal_check = parameter_check(nominal)

    def check(p):
        return np.concatenate([gains_class(*p[:n]).array, nominal_check(p[n:])])
    return check


def bsmc_controller(gains: BSMCGains | None = None, nominal: WMRParameters | None = None,
                    name: str = "controller", model=None) -> ct.NonlinearIOSystem:
    """The BSMC as a static ``NonlinearIOSystem``.

    Parameters
    ----------
    gains : BSMCGains, optional
        Defaults to the paper's tracking gains with the damped inverse
        δ = 0.01 (the scenarios' gains; ``BSMCGains()`` has the paper's δ = 0).
        Becomes params ``bsmc_k1`` …
    nominal : WMRParameters, optional
        The nominal model the controller believes in (params ``ctrl_r`` …).
    name : str
        Block name.
    model : WMRModel or DerivedModel, optional
        The system the kernels run on (``SystemEntry.model()``; default the
        WMR), ``nominal`` its parameters: see :doc:`/generic`.

    Returns
    -------
    control.NonlinearIOSystem
        Inputs ``x_hat, y_hat, theta_hat, v_hat, omega_hat`` and the reference
        signals; outputs ``tau_r, tau_l`` and the diagnostics ``s1, z, s2, D,
        c1_margin``; its compiled form is ``sys.kernels`` (:func:`bsmc_output`).

    Raises
    ------
    ValueError
        If a gain or nominal parameter overridden through ``params=`` is out
        of its range.

    Examples
    --------
    >>> import numpy as np
    >>> from nhcontrol.blocks import BSMCGains, bsmc_controller, circle
    >>> ctrl = bsmc_controller(BSMCGains(delta=0.01, tau_max=5.0))
    >>> ctrl.nstates, ctrl.input_labels[:5]
    (0, ['x_hat', 'y_hat', 'theta_hat', 'v_hat', 'omega_hat'])
    >>> ctrl.output_labels
    ['tau_r', 'tau_l', 's1', 'z', 's2', 'D', 'c1_margin']
    >>> ctrl.params["bsmc_tau_max"], ctrl.params["ctrl_m"]
    (5.0, 4.0)

    On the circle's reference at t = 0 the torques are its small
    feed-forward; 10 cm ahead of it the BSMC brakes both wheels, here at
    the bound:

    >>> ref = circle()(0.0)
    >>> est = ref[:5].copy()  # x, y, theta, v, omega on the reference
    >>> bool(np.all(np.abs(ctrl.output(0.0, [], np.concatenate([est, ref]))[:2]) < 1e-3))
    True
    >>> est[0] += 0.1
    >>> print(ctrl.output(0.0, [], np.concatenate([est, ref]))[:2])
    [-5. -5.]
    """
    gains = gains or TRACKING_GAINS
    nominal = nominal or nominal_of(model)
    params = controller_params(gains, "bsmc_", nominal)
    kernels = bind_kernels(BlockKernels(out=bsmc_output_tuple, params=tuple(params)), model)
    return compiled_block(kernels, inputs=CONTROLLER_INPUTS, outputs=CONTROLLER_OUTPUTS,
                          params=params, validate=controller_check(BSMCGains, nominal),
                          name=name)


# --- conditions C1–C3 -----------------------------------------------------------

def check_c1(gains: BSMCGains, omega_ref: float, heading_error: float) -> float:
    """Margin of condition C1 (Eq. 65), |ωr| − |k1 e1,1|, at one instant.

    Returns the margin; a run whose reference has ωr → 0 somewhere violates C1
    wherever the margin is <= 0 (monitored as the ``c1_margin`` output).
    """
    return abs(omega_ref) - abs(gains.k1 * wrap_angle(heading_error))


def c2_margin(gains: BSMCGains) -> float:
    """Smallest K2² − 4K1 of condition C2 (Proposition 3) over the uncertainty band.

    Inside the boundary layer the heading loop is ξ̈1,1 = −K1 ξ1,1 − K2 ξ̇1,1
    with K1 = 1 + k1 G, K2 = k1 + G, where the effective switching slope
    G = γ1/μ1 times a factor in [1 − a1, 1 + a1]. K2² − 4K1 = (G − k1)² − 4,
    so C2 (real poles: ξ1,1 never crosses zero) holds over the band iff
    the interval of G misses [k1 − 2, k1 + 2].
    """
    lo = (1 - gains.a1) * gains.gamma1 / gains.mu1
    hi = (1 + gains.a1) * gains.gamma1 / gains.mu1
    worst = min(max(lo, min(hi, gains.k1)), hi)  # G in [lo, hi] nearest to k1
    return (worst - gains.k1) ** 2 - 4.0


def check_posture_conditions(gains: BSMCGains, theta0: float) -> None:
    """Raise ``ValueError`` if C2 or C3 (Proposition 3) is violated."""
    m = c2_margin(gains)
    if not m > 0:
        raise ValueError(f"condition C2 violated: K2^2 - 4 K1 = {m:.4g} <= 0 somewhere in the "
                         f"uncertainty band (k1={gains.k1}, gamma1={gains.gamma1}, "
                         f"mu1={gains.mu1}, a1={gains.a1}): the heading may cross zero")
    if wrap_angle(theta0) == 0.0:
        raise ValueError("condition C3 violated: theta(0) = 0, phi2 = k3 eta / (k1 theta) "
                         "is singular at the start; turn the robot first")


def check_bsmc_conditions(spec) -> None:
    """The paper's conditions on a run: C2 and C3 for posture, C1 at t = 0 for tracking.

    Raises ``ValueError`` for C2/C3; warns (:class:`ConditionWarning`) for C1
    with the paper's δ = 0, where φ2 = −k3 ηe / D may be singular.
    """
    gains, pose0 = spec.gains, spec.x0
    if spec.posture:
        check_posture_conditions(gains, pose0[2])
        return
    ref0 = spec.path(0.0)
    if check_c1(gains, ref0[4], pose0[2] - ref0[2]) <= 0 and gains.delta == 0:
        warnings.warn(
            f"condition C1 violated at t = 0: |omega_r| = {abs(ref0[4]):.3g} <= "
            f"|k1 e11| = {abs(gains.k1 * (pose0[2] - ref0[2])):.3g}; phi2 = -k3 eta_e / D "
            "may be singular (use delta > 0, the damped inverse)", ConditionWarning,
            stacklevel=4)


#: The scenarios' gains: the paper's tracking set with the damped inverse
#: δ = 0.01 (the C1 remedy; δ = 0 is the paper's law exactly), and its posture set.
TRACKING_GAINS = BSMCGains(delta=0.01)
POSTURE_GAINS = BSMCGains.posture()


def _bsmc_gains(gains):
    if not isinstance(gains, BSMCGains):
        raise ValueError(f"the bsmc controller needs BSMCGains, got {type(gains).__name__}")
    return gains


CONTROLLERS.register(ControllerEntry(
    "bsmc", build=lambda spec: bsmc_controller(spec.gains, spec.nominal, model=spec.model),
    gains=lambda kind: POSTURE_GAINS if kind == "posture" else TRACKING_GAINS,
    coerce=_bsmc_gains, check=check_bsmc_conditions,
    help="the paper's backstepping sliding-mode controller"))
