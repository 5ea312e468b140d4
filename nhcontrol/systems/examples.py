"""A second system of the class, derived from its kinetic energy: an inertial differential drive.

The paper's WMR (``wmr_symbolic.py``) lumps the robot into a mass ``m`` and
an inertia ``I`` and drops the wheels' spin. Here the generalized
coordinates keep the wheel angles, ``q = [x, y, θ, φr, φl]`` (n = 5), so
that the wheel and motor-rotor spin inertia stays in ``M`` where it belongs,
and the chassis' centre of mass sits anywhere in the body frame: ``d``
ahead of the axle mid-point P = (x, y) and ``e`` to its left.

Three constraints (m = 3, two inputs, state dimension 2n − m = 7)::

    ẋ sin θ − ẏ cos θ = 0                  (no side slip at P)
    ẋ cos θ + ẏ sin θ + L θ̇ − r φ̇r = 0     (right wheel rolls)
    ẋ cos θ + ẏ sin θ − L θ̇ − r φ̇l = 0     (left wheel rolls)

``M`` is the Hessian of the kinetic energy (:func:`kinetic_energy`, bodies:
chassis m_c, I_c; two wheels m_w with inertia I_d about a diameter and
I_s about the axle, I_s including the gearbox-reflected rotor, n_g² I_rotor)
and ``V`` its Christoffel matrix (:func:`coriolis_matrix`), so nothing but
the geometry is typed by hand. Reduced to (v, ω) the kinetic energy is
``½ m̄ v² − m_c e v ω + ½ Ī ω²`` with::

    m̄ = m_c + 2 m_w + 2 I_s / r²
    Ī = I_c + m_c (d² + e²) + 2 m_w L² + 2 I_d + 2 L² I_s / r²

For e = 0 the reduced model is the paper's WMR with r, L unchanged and
m → m̄, I → Ī, d → −m_c d / m̄ (:func:`equivalent_wmr_parameters`; the
paper's d is measured backwards, see ``docs/generic.md``). For e ≠ 0 the
forward and heading channels are inertially coupled: β̄ and Γ̄ are no
longer the WMR's.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import sympy as sp

from .nonholonomic import NonholonomicSystem

__all__ = ["kinetic_energy", "mass_matrix", "coriolis_matrix", "inertial_ddr_description",
           "INERTIAL_DDR_PARAMETERS", "INERTIAL_DDR_NOMINAL", "reduced_inertia",
           "equivalent_wmr_parameters"]

#: Parameter order of :func:`inertial_ddr_description`.
INERTIAL_DDR_PARAMETERS = ("r", "L", "d", "e", "m_c", "m_w", "I_c", "I_d", "I_s")
#: Nominal values: the paper's robot (r, L, d, m = m_c + 2 m_w = 4 kg and the
#: yaw inertia about P without spin, I = 2.5 kg m², as in Section 8) with
#: geared wheels kept in the model: I_s = ½ m_w r² + 30² · 2e-6 kg m² (wheel
#: disc + reflected rotor) = 2.425e-3 kg m² adds 1.94 kg (49 %) to the
#: forward mass m̄ and 1.4 % to the yaw inertia Ī. The chassis CoM is 5 cm
#: *ahead* of the axle (the paper's d = 5 cm points backwards), on the
#: centre line (e = 0; ``docs/generic.md`` reports what e = 1 cm changes).
INERTIAL_DDR_NOMINAL = np.array([0.05, 0.135, 0.05, 0.0, 3.0, 0.5, 2.47365, 3.125e-4, 2.425e-3])


def kinetic_energy(q: Sequence[sp.Symbol], qdot: Sequence[sp.Symbol], bodies) -> sp.Expr:
    """Kinetic energy of planar rigid bodies, ``Σ ½ m |ṗ|² + ½ ωᵀ I ω``.

    Parameters
    ----------
    q, qdot : sequence of sympy.Symbol
        Coordinates and their velocity symbols.
    bodies : iterable of (mass, position, rotational)
        ``position`` the centre of mass as a 2-vector in ``q``;
        ``rotational`` a list of (inertia, rate) pairs about principal axes,
        ``rate`` linear in ``qdot`` (e.g. ``(I_s, φ̇r)`` for a wheel's spin).
    """
    qv, qdv = sp.Matrix(q), sp.Matrix(qdot)
    energy = sp.Integer(0)
    for mass, position, rotational in bodies:
        vel = sp.Matrix(position).jacobian(qv) * qdv
        energy += sp.Rational(1, 2) * mass * (vel.T * vel)[0]
        energy += sum((sp.Rational(1, 2) * inertia * rate ** 2 for inertia, rate in rotational),
                      sp.Integer(0))
    return energy


def mass_matrix(energy: sp.Expr, qdot: Sequence[sp.Symbol]) -> sp.Matrix:
    """``M = ∂²T/∂q̇²`` (T quadratic in q̇), simplified entry by entry."""
    return sp.hessian(sp.expand(energy), list(qdot)).applyfunc(sp.simplify)


def coriolis_matrix(M: sp.Matrix, q: Sequence[sp.Symbol], qdot: Sequence[sp.Symbol]) -> sp.Matrix:
    """The Christoffel-symbol Coriolis matrix: ``Vkj = Σi Γkij q̇i``.

    ``Γkij = ½ (∂Mkj/∂qi + ∂Mki/∂qj − ∂Mij/∂qk)``; with it
    ``M q̈ + V q̇`` is the Euler–Lagrange ``d/dt ∂T/∂q̇ − ∂T/∂q`` and
    ``Ṁ − 2V`` is skew. Any V with the same ``V q̇`` gives the same model.
    """
    n = len(q)
    V = sp.zeros(n, n)
    for k in range(n):
        for j in range(n):
            V[k, j] = sum(sp.Rational(1, 2) * (M[k, j].diff(q[i]) + M[k, i].diff(q[j])
                                               - M[i, j].diff(q[k])) * qdot[i]
                          for i in range(n))
    return V.applyfunc(sp.simplify)


def inertial_ddr_description(name: str = "inertial differential drive") -> NonholonomicSystem:
    """The differential drive with wheel angles in q, derived from its kinetic energy.

    ``q = [x, y, θ, φr, φl]``, ϖ = wheel speeds ``[ωr, ωl]`` (= [φ̇r, φ̇l]),
    params :data:`INERTIAL_DDR_PARAMETERS`, torques on the wheel axles
    (``B = [0; I₂]``, so ``B̄ = Cᵀ B = I`` as for the WMR). Outputs
    ``y1 = θ``, ``y2 = x cos θ + y sin θ`` and internal coordinates
    ``η = J(q) q`` (Eq. 17; η1 = x sin θ − y cos θ as for the WMR, η2, η3
    the wheels' rolling "phases", which nothing depends on).

    Returns
    -------
    NonholonomicSystem
        State ``[x, y, theta, phi_r, phi_l, omega_r, omega_l]``.
    """
    q = x, y, th, phr, phl = sp.symbols("x y theta phi_r phi_l", real=True)
    qdot = sp.symbols("x_dot y_dot theta_dot phi_r_dot phi_l_dot", real=True)
    r, L, m_c, m_w, I_c, I_d, I_s = sp.symbols("r L m_c m_w I_c I_d I_s", positive=True)
    d, e = sp.symbols("d e", real=True)  # the CoM may sit behind or to the right
    params = (r, L, d, e, m_c, m_w, I_c, I_d, I_s)
    c, s = sp.cos(th), sp.sin(th)
    ahead, left = sp.Matrix([c, s]), sp.Matrix([-s, c])
    P = sp.Matrix([x, y])
    bodies = [(m_c, P + d * ahead + e * left, [(I_c, qdot[2])]),
              (m_w, P - L * left, [(I_d, qdot[2]), (I_s, qdot[3])]),
              (m_w, P + L * left, [(I_d, qdot[2]), (I_s, qdot[4])])]
    M = mass_matrix(kinetic_energy(q, qdot, bodies), qdot)
    return NonholonomicSystem(
        q=q, qdot=qdot,
        J=[[s, -c, 0, 0, 0], [c, s, L, -r, 0], [c, s, -L, 0, -r]],
        # columns: q̇ per unit forward speed v and per unit heading rate ω
        S=[[c, 0], [s, 0], [0, 1], [1 / r, L / r], [1 / r, -L / r]],
        Q=sp.Rational(1, 2) * sp.Matrix([[r, r], [r / L, -r / L]]),  # (v, ω) from wheel speeds
        M=M, V=coriolis_matrix(M, q, qdot),
        B=[[0, 0], [0, 0], [0, 0], [1, 0], [0, 1]],
        params=params, varpi=sp.symbols("omega_r omega_l", real=True),
        outputs=[th, x * c + y * s],
        nominal=INERTIAL_DDR_NOMINAL, name=name)


def reduced_inertia(p) -> tuple[float, float, float]:
    """(m̄, Ī, m_c e): the (v, ω) kinetic-energy matrix is [[m̄, −m_c e], [−m_c e, Ī]]."""
    r, L, d, e, m_c, m_w, I_c, I_d, I_s = np.asarray(p, float)
    m_bar = m_c + 2 * m_w + 2 * I_s / r ** 2
    i_bar = I_c + m_c * (d ** 2 + e ** 2) + 2 * m_w * L ** 2 + 2 * I_d + 2 * L ** 2 * I_s / r ** 2
    return m_bar, i_bar, m_c * e


def equivalent_wmr_parameters(p) -> np.ndarray:
    """The paper's WMR vector ``[r, m, L, d, I]`` with the same reduced dynamics (needs e = 0).

    Raises
    ------
    ValueError
        For e ≠ 0: the lateral offset couples v and ω, which the WMR cannot.
    """
    p = np.asarray(p, float)
    if p[3] != 0:
        raise ValueError(f"no equivalent WMR for e = {p[3]!r} != 0: a lateral centre-of-mass "
                         "offset couples the forward and heading channels")
    m_bar, i_bar, _ = reduced_inertia(p)
    return np.array([p[0], m_bar, p[1], -p[4] * p[2] / m_bar, i_bar])
