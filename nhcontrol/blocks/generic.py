"""Plant, BSMC and HGO blocks for any system of the class, from its derived normal form.

:class:`~nhcontrol.systems.nonholonomic.NonholonomicSystem` derives the
reduced model (Eq. 10) and :class:`~nhcontrol.systems.nonholonomic.NormalForm`
the terms ᾱ, Γ̄, β̄ (Eq. 14) from J, S, Q, M, V, B. This module turns them
into blocks with the signal contract of ``docs/design.md``, so that a new
robot of the class runs in the same loops as the paper's WMR:

* :func:`derived_plant` - any system of the class (Eq. 10); states and
  outputs named after ``system.x``, inputs ``tau_r, tau_l, taud_r, taud_l``.
* :class:`DerivedModel` - the derived normal form in the coordinates the
  BSMC of :mod:`~nhcontrol.blocks.bsmc` works in; checks that the system
  fits that controller (see below).
* :func:`derived_bsmc_controller`, :func:`derived_hgo_estimator` - the
  BSMC (the existing
  :func:`~nhcontrol.blocks.bsmc.bsmc_terms` kernel for u, then
  τ = β̄0⁻¹ (u − ᾱ − Γ̄0) with the *derived* nominal terms) and the HGO of
  Eq. 72 (the injection terms of
  :func:`~nhcontrol.blocks.estimators.hgo_injection`, its model part derived).

:mod:`nhcontrol.blocks.derived` registers such a system, so that
``simulate(system=name)`` and every other path run it.

The BSMC of ``bsmc.py`` reads the estimate ``[x, y, θ, v, ω]`` and assumes
outputs ``y1 = θ``, ``y2 = x cos θ + y sin θ``, internal coordinate
``η1 = x sin θ − y cos θ`` with ``η̇1 = ξ1,2 ξ2,1`` (no side slip at
(x, y)), and nominal terms that do not depend on coordinates the estimate
does not carry (here the wheel angles of an inertial drive).
:class:`DerivedModel` checks all of this symbolically and says which
condition fails; Eqs. 10–19 themselves (relative degree, β̄ singular,
T not a diffeomorphism) are checked by ``nonholonomic.py``.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import control as ct
import numpy as np
import sympy as sp
from numba import njit
from sympy.printing.pycode import PythonCodePrinter

from ..exceptions import KernelError, ParameterError
from ..kernel import kernel

from ..systems.nonholonomic import NonholonomicSystem, NormalForm, NormalFormTerms
from ..systems.wmr import WMRParameters, nf_coefficients as wmr_nf_coefficients
from .bsmc import (ESTIMATE_SIGNALS, GAIN_NAMES, BSMCGains, bsmc_terms, clip_torque,
                   estimate_to_normal)
from .compiled import BlockKernels, compiled_block
from .estimators import (ESTIMATOR_INPUTS, HGO_GAIN_NAMES, HGO_PREFIX, HGO_STATES,
                         estimate_output, hgo_initial_state, hgo_injection,
                         validate_hgo_gains)
from .plant import BODY_SPEEDS
from .references import REF_SIGNALS

__all__ = ["DerivedModel", "derived_plant", "output_kernel", "pose_index",
           "derived_bsmc_controller", "derived_hgo_estimator", "system_params",
           "CONTROLLER_OUTPUTS", "generate_kernel", "plant_kernels"]

#: Outputs of :func:`derived_bsmc_controller` (those of ``bsmc_controller``).
CONTROLLER_OUTPUTS = ("tau_r", "tau_l", "s1", "z", "s2", "D", "c1_margin")
_DIAGNOSTICS = [0, 1, 2, 3, 10]  # s1, z, s2, D, c1_margin in bsmc.TERM_NAMES
# β̄0 counts as singular where |det β̄0| <= this times max|β̄0 ij|² (scale-free).
_BETA_RCOND = 1e-12
# estimate_output maps ẑ to [x̂, ŷ, θ̂, v̂, ω̂] through wheel speeds and back, so
# the parameters cancel; any valid WMR vector serves.
_ANY_WMR = WMRParameters().array


def _zero(expr) -> bool:
    return sp.simplify(sp.expand(expr)) == 0


def system_params(system: NonholonomicSystem, values, prefix: str) -> dict[str, float]:
    """A python-control ``params`` dict ``{prefix + name: value}`` in ``system.params`` order."""
    values = np.asarray(system.nominal if values is None else values, dtype=float)
    if values.shape != (len(system.params),) or not np.all(np.isfinite(values)):
        raise ValueError(f"{system.name}: need {len(system.params)} finite parameter values "
                         f"({', '.join(map(str, system.params))}), got {values!r}")
    return {prefix + str(s): float(v) for s, v in zip(system.params, values)}


def _vector(prm: Mapping[str, float], names: Sequence[str], default: np.ndarray) -> np.ndarray:
    """Block parameter vector from the params dict python-control passes (hot path)."""
    if not prm:
        return default
    return np.array([prm.get(n, default[i]) for i, n in enumerate(names)])


# --------------------------------------------------------------------------
# numba kernels generated from the sympy expressions
# --------------------------------------------------------------------------

class _Printer(PythonCodePrinter):
    """Scalar Python (``math.*``) that numba compiles."""

    def __init__(self):
        super().__init__({"fully_qualified_modules": True, "standard": "python3"})


def _flat(exprs) -> list:
    out = []
    for e in exprs:
        if isinstance(e, sp.MatrixBase):
            out.extend(e[i, j] for i in range(e.rows) for j in range(e.cols))
        else:
            out.append(sp.sympify(e))
    return out


def generate_source(name: str, args, exprs) -> str:
    """Python source of ``def name(a, b, ...)`` returning ``exprs`` as one flat float array.

    ``args``: ``[(argname, symbols), ...]``, each argument a 1-D array whose
    entries are those symbols; ``exprs``: sympy scalars or matrices
    (row-major), common subexpressions eliminated once for all of them.
    """
    printer = _Printer()
    rename, lines = {}, []
    for a, (argname, symbols) in enumerate(args):
        for i, s in enumerate(symbols):
            new = sp.Symbol(f"a{a}_{i}")
            rename[s] = new
            lines.append(f"    {new} = {argname}[{i}]")
    flat = [e.xreplace(rename) for e in _flat(exprs)]
    unknown = set().union(*(e.free_symbols for e in flat)) - set(rename.values()) if flat else set()
    if unknown:
        raise KernelError(f"{name}: expressions depend on {sorted(map(str, unknown))}, "
                          "which are not arguments")
    subs, reduced = sp.cse(flat, symbols=sp.numbered_symbols("c"), optimizations="basic")
    for s, e in subs:
        lines.append(f"    {s} = {printer.doprint(e)}")
    lines.append(f"    out = np.empty({len(reduced)})")
    for i, e in enumerate(reduced):
        lines.append(f"    out[{i}] = {printer.doprint(sp.Float(e) if e.is_number else e)}")
    body = "\n".join(lines)
    if "Not supported" in body:
        raise KernelError(f"{name}: sympy cannot print some expression as Python:\n{body}")
    argnames = ", ".join(a for a, _ in args)
    return f"def {name}({argnames}):\n{body}\n    return out\n"


def generate_kernel(name: str, args, exprs):
    """:func:`generate_source`, executed and compiled with numba (in memory, uncached)."""
    namespace = {"math": math, "np": np, "__name__": "nhcontrol.blocks.generic.<generated>"}
    exec(compile(generate_source(name, args, exprs), f"<{name}>", "exec"), namespace)
    fn = namespace[name]
    fn.__qualname__ = f"<generated>.{name}"
    return njit(error_model="numpy")(fn)


@kernel
def solve_small(a, b):
    """``a⁻¹ b`` by Gaussian elimination with partial pivoting (a k×k system, k small)."""
    k = b.shape[0]
    m = a.copy()
    x = b.copy()
    for c in range(k):
        piv = c
        for r in range(c + 1, k):
            if abs(m[r, c]) > abs(m[piv, c]):
                piv = r
        if piv != c:
            for j in range(k):
                m[c, j], m[piv, j] = m[piv, j], m[c, j]
            x[c], x[piv] = x[piv], x[c]
        for r in range(c + 1, k):
            f = m[r, c] / m[c, c]
            for j in range(c, k):
                m[r, j] -= f * m[c, j]
            x[r] -= f * x[c]
    for c in range(k - 1, -1, -1):
        s = x[c]
        for j in range(c + 1, k):
            s -= m[c, j] * x[j]
        x[c] = s / m[c, c]
    return x




@kernel
def _hgo_out(t, x, u, p):
    """Output kernel of the derived HGO: ``estimate_output`` (parameters cancel)."""
    return estimate_output(x[:5], _ANY_WMR)


def plant_kernels(system: NonholonomicSystem) -> BlockKernels:
    """The kernels of :func:`derived_plant` for ``system`` (generated once per system).

    ``rhs(t, x, u, p)``: ``[q̇, N⁻¹ (B̄ (τ − τd) − F ϖ)]`` (Eq. 10), ``u = [τ, τd]``,
    ``p`` in ``system.params`` order.
    """
    cached = system.__dict__.get("_nhcontrol_plant_rhs")
    if cached is None:
        n, k = system.n, system.k
        reduced = generate_kernel("derived_reduced", [("x", list(system.x)),
                                                      ("p", list(system.params))],
                                  [system.qdot_expr, system.N, system.F * sp.Matrix(system.varpi),
                                   system.Bbar])
        i_n, i_f, i_b = n, n + k * k, n + k * k + k

        @kernel_inline
        def rhs(t, x, u, p):
            r = reduced(x, p)
            a = np.empty((k, k))
            b = np.empty(k)
            for i in range(k):
                s = -r[i_f + i]
                for j in range(k):
                    a[i, j] = r[i_n + i * k + j]
                    s += r[i_b + i * k + j] * (u[j] - u[k + j])
                b[i] = s
            acc = solve_small(a, b)
            out = np.empty(n + k)
            for i in range(n):
                out[i] = r[i]
            for i in range(k):
                out[n + i] = acc[i]
            return out

        cached = system.__dict__["_nhcontrol_plant_rhs"] = rhs
    return cached


#: Block kernels made inside a function: compiled in memory (not cached on disk).
kernel_inline = njit(error_model="numpy")


def pose_index(system: NonholonomicSystem, pose=None) -> list[int]:
    """Positions of the pose ``(x, y, θ)`` in ``system.q`` (default its first three)."""
    pose = tuple(system.q[:3] if pose is None else pose)
    if len(pose) != 3 or not set(pose) <= set(system.q):
        raise ValueError(f"pose must be three of the coordinates {system.q}, got {pose}")
    return [system.q.index(s) for s in pose]


def body_speed_names(system: NonholonomicSystem) -> list[str]:
    """The body speeds a plant outputs beside its state: ``v, omega``, except where a
    state of that name is the body speed itself (checked by :func:`derived_plant`)."""
    states = {str(s) for s in system.x}
    return [n for n in BODY_SPEEDS if n not in states]


def output_kernel(system: NonholonomicSystem, pose=None):
    """A plant's output kernel: its state, then ``v = ẋ cos θ + ẏ sin θ`` and ``ω = θ̇``
    (q̇ = C ϖ at the true parameters) where the state does not carry them; made once."""
    ix, iy, ith = pose_index(system, pose)
    cache = system.__dict__.setdefault("_nhcontrol_output_kernels", {})
    if (ix, iy, ith) in cache:
        return cache[ix, iy, ith]
    n_x = system.n + system.k
    states = [str(s) for s in system.x]
    extra = [n for n in BODY_SPEEDS if n not in states]
    want_v, want_w = "v" in extra, "omega" in extra
    n_out = n_x + len(extra)
    qdot = generate_kernel("derived_qdot", [("x", list(system.x)), ("p", list(system.params))],
                           [system.qdot_expr])

    @kernel_inline
    def out(t, x, u, p):
        y = np.empty(n_out)
        for i in range(n_x):
            y[i] = x[i]
        qd = qdot(x, p)
        th = x[ith]
        k = n_x
        if want_v:
            y[k] = qd[ix] * math.cos(th) + qd[iy] * math.sin(th)
            k += 1
        if want_w:
            y[k] = qd[ith]
        return y
    cache[ix, iy, ith] = out
    return out


def _finite_check(label: str, names: Sequence[str]):
    def check(p):
        for n, v in zip(names, p):
            if not np.isfinite(v):
                raise ParameterError(f"{label} parameter {n} must be finite, got {v!r}")
        return p
    return check


# --------------------------------------------------------------------------
# the derived model in the BSMC's coordinates
# --------------------------------------------------------------------------

class DerivedModel:
    """A derived normal form seen through the BSMC's estimate ``[x, y, θ, v, ω]``.

    Parameters
    ----------
    system : NonholonomicSystem
        Two inputs (n − m = 2).
    normal_form : NormalForm, optional
        Default ``system.normal_form()``. Must have ``h = [θ, x cos θ +
        y sin θ]`` and ``ψ1 = x sin θ − y cos θ``; further internal
        coordinates (ψ2 …) are the BSMC's unobserved zero dynamics.
    pose : (x, y, theta) symbols of ``system.q``, optional
        Default the first three coordinates.

    Raises
    ------
    ValueError
        If the system does not fit the BSMC: wrong number of inputs, other
        outputs, η̇1 ≠ ξ1,2 ξ2,1 (side slip at (x, y)), or nominal terms
        depending on coordinates outside the pose.

    Notes
    -----
    The reduced normal-form state is ``z = [η1, ξ1,1, ξ1,2, ξ2,1, ξ2,2]``
    (that of ``wmr.py``). A plant state is rebuilt from it with the pose
    ``x = ξ2,1 cos θ + η1 sin θ``, ``y = ξ2,1 sin θ − η1 cos θ``, the other
    coordinates 0 (checked not to matter) and ``ϖ = Φ(q)⁻¹ [ξ1,2, ξ2,2]``
    (Φ is invertible wherever β̄ is, since β̄ = Φ N⁻¹ B̄). ᾱ, Γ̄ and β̄ are
    substituted into these z-coordinates symbolically (2×2 inverses only,
    no simplification) and lambdified once: one numpy call per evaluation,
    equal to :meth:`NormalForm.terms` to rounding.
    """

    def __init__(self, system: NonholonomicSystem, normal_form: NormalForm | None = None,
                 pose: Sequence[sp.Symbol] | None = None):
        if system.k != 2:
            raise ValueError(f"{system.name} has {system.k} inputs; the BSMC drives two "
                             "(heading and forward channels)")
        self.system = system
        self.nf = system.normal_form() if normal_form is None else normal_form
        pose = tuple(system.q[:3] if pose is None else pose)
        if len(pose) != 3 or not set(pose) <= set(system.q):
            raise ValueError(f"pose must be three of the coordinates {system.q}, got {pose}")
        self.pose = pose
        self._index = [system.q.index(s) for s in pose]
        self._check_structure()
        self._build_numerics()

    def __repr__(self) -> str:
        return f"DerivedModel({self.system.name!r})"

    def _check_structure(self) -> None:
        x, y, th = self.pose
        c, s = sp.cos(th), sp.sin(th)
        nf, name = self.nf, self.system.name
        wanted = [("output y1", nf.h[0], th), ("output y2", nf.h[1], x * c + y * s),
                  ("internal coordinate eta1", nf.psi[0], x * s - y * c)]
        for what, got, want in wanted:
            if not _zero(got - want):
                raise ValueError(f"{name}: {what} is {got}, the BSMC needs {want}")
        # The BSMC's position loop differentiates η1 as ω ξ2,1: the
        # no-side-slip constraint at (x, y). A sleigh or an off-axle point fails.
        if not _zero(nf.eta_dot[0] - nf.xi2[0] * nf.h[1]):
            raise ValueError(f"{name}: d(eta1)/dt = {sp.simplify(nf.eta_dot[0])} is not "
                             "xi12 * xi21 (the point (x, y) may slip sideways); the BSMC's "
                             "internal dynamics do not apply")
        hidden = set(self.system.q) - set(self.pose)
        used = set()
        for expr in (nf.alpha, nf.Phi, self.system.N, self.system.F, self.system.Bbar):
            used |= expr.free_symbols
        if used & hidden:
            raise ValueError(f"{name}: the normal-form terms depend on "
                             f"{sorted(map(str, used & hidden))}, which the estimate "
                             "[x, y, theta, v, omega] does not carry")

    def _build_numerics(self) -> None:
        system, nf = self.system, self.nf
        # Dummies: cannot clash with a user's symbol of the same name
        z = self.z = sp.Matrix(sp.symbols("eta1 xi11 xi12 xi21 xi22", cls=sp.Dummy, real=True))
        eta, th, w, xi21, xi22 = z
        x, y, theta = self.pose
        to_q = {s: sp.Integer(0) for s in system.q}
        to_q.update({x: xi21 * sp.cos(th) + eta * sp.sin(th),
                     y: xi21 * sp.sin(th) - eta * sp.cos(th), theta: th})
        phi = nf.Phi.xreplace(to_q)
        varpi = (phi.adjugate() / phi.det()) * sp.Matrix([w, xi22])  # ϖ = Φ⁻¹ [ξ12, ξ22]
        to_x = {**to_q, **dict(zip(system.varpi, varpi))}
        terms = nf.symbolic_terms(simplify=False)
        args = [list(z), list(system.params)]
        self._terms_exprs = tuple(t.xreplace(to_x) for t in terms)
        self._state_fn = sp.lambdify(args, sp.Matrix([*[to_q[s] for s in system.q], *varpi]),
                                     modules="numpy", cse=True)
        self._terms_fn = sp.lambdify(args, self._terms_exprs, modules="numpy", cse=True)
        self._compiled = None

    # --- compiled form ---------------------------------------------------

    def compiled(self) -> dict:
        """The numba functions of the model (generated once, compiled in memory).

        ``terms(z, p)``: ``[ᾱ1, ᾱ2, Γ̄1, Γ̄2, β̄11, β̄12, β̄21, β̄22]`` at the
        reduced normal-form state ``z`` (the expressions of :meth:`terms`);
        ``qdot(x, p)``: q̇ = C ϖ at the plant state ``x``.
        """
        if self._compiled is None:
            system = self.system
            self._compiled = dict(
                terms=generate_kernel("derived_terms", [("z", list(self.z)),
                                                        ("p", list(system.params))],
                                      self._terms_exprs),
                qdot=generate_kernel("derived_qdot", [("x", list(system.x)),
                                                      ("p", list(system.params))],
                                     [system.qdot_expr]))
        return self._compiled

    def primitives(self) -> dict:
        """What this model substitutes in the blocks' kernels (:mod:`nhcontrol.systems.model`):
        the WMR's :func:`~nhcontrol.systems.wmr.nf_coefficients` by the derived terms."""
        if "coefficients" not in self.compiled():
            terms = self.compiled()["terms"]

            @kernel_inline
            def coefficients(eta, th, w, xi21, xi22, p):
                tm = terms(np.array((eta, th, w, xi21, xi22)), p)
                return tm[0], tm[1], tm[2], tm[3], tm[4], tm[5], tm[6], tm[7]
            self._compiled["coefficients"] = coefficients
        return {wmr_nf_coefficients: self._compiled["coefficients"]}

    def parameters(self):
        """The system's nominal parameters (a :class:`~nhcontrol.blocks.derived.DerivedParameters`)."""
        from .derived import DerivedParameters
        return DerivedParameters(tuple(map(str, self.system.params)), tuple(self.system.nominal))

    # --- coordinates -----------------------------------------------------

    def state_from_normal(self, z, p) -> np.ndarray:
        """Plant state ``[q, ϖ]`` from ``z = [η1, ξ11, ξ12, ξ21, ξ22]`` (see Notes)."""
        return np.asarray(self._state_fn(z, p), float).ravel()

    def state_from_estimate(self, est, p) -> np.ndarray:
        """Plant state from ``[x, y, θ, v, ω]`` (through the BSMC's own map to z)."""
        return self.state_from_normal(estimate_to_normal(np.asarray(est, float)), p)

    def estimate_from_state(self, x, p) -> np.ndarray:
        """``[x, y, θ, v, ω]`` with v = ẋ cos θ + ẏ sin θ, ω = θ̇ from q̇ = C ϖ."""
        qdot = self.system.reduced_terms(x, p)[0]
        ix, iy, ith = self._index
        th = x[ith]
        v = qdot[ix] * math.cos(th) + qdot[iy] * math.sin(th)
        return np.array([x[ix], x[iy], th, v, qdot[ith]])

    @property
    def state_labels(self) -> tuple[str, ...]:
        """The plant state's names ``[q, ϖ]``."""
        return tuple(str(s) for s in self.system.x)

    def normal_from_state(self, x, p) -> np.ndarray:
        """``z = [η1, ξ11, ξ12, ξ21, ξ22]`` of a plant state (through its estimate)."""
        return estimate_to_normal(self.estimate_from_state(np.asarray(x, float), p))

    def pose_state(self, pose) -> np.ndarray:
        """Plant state at rest at ``(x, y, θ)``, every other coordinate 0."""
        x = np.zeros(self.system.n + self.system.k)
        x[self._index] = pose
        return x

    # --- dynamics --------------------------------------------------------

    def terms(self, z, p) -> NormalFormTerms:
        """ᾱ, Γ̄, β̄ (derived, Eq. 14) at the reduced normal-form state ``z``."""
        alpha, gamma, beta = self._terms_fn(z, p)
        return NormalFormTerms(np.asarray(alpha, float).ravel(), np.asarray(gamma, float).ravel(),
                               np.asarray(beta, float))

    def nf_rhs(self, z, tau, taud, p) -> np.ndarray:
        """``ż``: η̇1 = ξ12 ξ21, ξ̇i1 = ξi2, ξ̇i2 = ᾱi + Γ̄i + β̄i (τ − τd)."""
        alpha, gamma, beta = self.terms(z, p)
        acc = alpha + gamma + beta @ (np.asarray(tau, float) - np.asarray(taud, float))
        return np.array([z[2] * z[3], z[2], acc[0], z[4], acc[1]])

    def linearizing_torque(self, u, z, p) -> np.ndarray:
        """τ = β̄⁻¹ (u − ᾱ − Γ̄) (Eq. 20) with the derived terms at parameters ``p``.

        Raises
        ------
        ValueError
            Where β̄ is singular (the state is outside the class there).
        """
        alpha, gamma, beta = self.terms(z, p)
        b = np.asarray(u, float) - alpha - gamma
        # 2×2 by Cramer's rule: numpy's solve and cond cost more than the model
        det = beta[0, 0] * beta[1, 1] - beta[0, 1] * beta[1, 0]
        if abs(det) <= _BETA_RCOND * np.abs(beta).max() ** 2:  # (NaN passes through)
            raise ValueError(f"{self.system.name}: decoupling matrix beta is singular at "
                             f"z = {np.array2string(np.asarray(z), precision=4)}; "
                             "feedback linearization undefined (outside the class here)")
        return np.array([beta[1, 1] * b[0] - beta[0, 1] * b[1],
                         beta[0, 0] * b[1] - beta[1, 0] * b[0]]) / det


# --------------------------------------------------------------------------
# blocks
# --------------------------------------------------------------------------

def derived_plant(system: NonholonomicSystem, params=None, name: str = "plant",
                  inputs: Sequence[str] = ("tau_r", "tau_l"),
                  disturbances: Sequence[str] = ("taud_r", "taud_l"),
                  prefix: str = "plant_", compiled: bool = True,
                  pose: Sequence[sp.Symbol] | None = None) -> ct.NonlinearIOSystem:
    """Any system of the class (Eq. 10) as a ``NonlinearIOSystem``.

    Parameters
    ----------
    system : NonholonomicSystem
    params : array_like, optional
        True parameter values in ``system.params`` order (default
        ``system.nominal``); block params ``plant_<name>``.
    inputs, disturbances : sequence of str
        Names of the n − m control and disturbance torques (τ − τd enters).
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
        If a state named ``v`` or ``omega`` is not the body speed of that name.
    """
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
    """NumPy form of the body-speed outputs of :func:`output_kernel`."""
    ix, iy, ith = pose_index(system, pose)
    extra = body_speed_names(system)

    def speeds(x, p):
        qdot = system.reduced_terms(x, p)[0]
        v = qdot[ix] * math.cos(x[ith]) + qdot[iy] * math.sin(x[ith])
        return np.array([{"v": v, "omega": qdot[ith]}[n] for n in extra], dtype=float)
    return speeds


def _check_named_speeds(system: NonholonomicSystem, pose, p) -> None:
    """A state named ``v`` or ``omega`` must equal that body speed (at generic states)."""
    states = [str(s) for s in system.x]
    named = [n for n in BODY_SPEEDS if n in states]
    if not named:
        return
    ix, iy, ith = pose_index(system, pose)
    rng = np.random.default_rng(0)
    for x in rng.uniform(-1.0, 1.0, (4, len(states))):
        qdot = system.reduced_terms(x, p)[0]
        speed = {"v": qdot[ix] * math.cos(x[ith]) + qdot[iy] * math.sin(x[ith]),
                 "omega": qdot[ith]}
        for n in named:
            if not np.isclose(x[states.index(n)], speed[n], rtol=1e-9, atol=1e-12):
                raise ValueError(f"{system.name}: its state {n!r} is not the body speed "
                                 f"{n} (plants output v and omega); rename that coordinate")


def _model_kernel(model: DerivedModel, what: str):
    """The block kernels of a model, made (and compiled) once per model."""
    fns = model.compiled()
    if what in fns:
        return fns[what]
    terms, qdot = fns["terms"], fns["qdot"]
    if what == "state_out":
        ix, iy, ith = model._index

        @kernel_inline
        def state_out(t, x, u, p):
            qd = qdot(u, p)
            th = u[ith]
            out = np.empty(5)
            out[0], out[1], out[2] = u[ix], u[iy], th
            out[3] = qd[ix] * math.cos(th) + qd[iy] * math.sin(th)
            out[4] = qd[ith]
            return out
        fn = state_out
    elif what == "ctrl_out":
        ng = len(GAIN_NAMES)

        @kernel_inline
        def ctrl_out(t, x, u, p):
            est = u[:5]
            g = p[:ng]
            bt = bsmc_terms(est, u[5:], g)
            tau = derived_torque(bt[8], bt[9], terms(estimate_to_normal(est), p[ng:]))
            clip_torque(tau, g[10])
            out = np.empty(7)
            out[0], out[1] = tau[0], tau[1]
            out[2], out[3], out[4], out[5], out[6] = bt[0], bt[1], bt[2], bt[3], bt[10]
            return out
        fn = ctrl_out
    elif what == "hgo_rhs":
        ng = len(HGO_GAIN_NAMES)

        @kernel_inline
        def hgo_rhs(t, x, u, p):
            tm = terms(x, p[ng:])
            inj = hgo_injection(x, u[:3], p[:ng])
            # ξ̇i2 = ᾱi + Γ̄i + β̄i τ (τd = 0 in the nominal model)
            out = np.empty(5)
            out[0] = x[2] * x[3] + inj[0]
            out[1] = x[2] + inj[1]
            out[2] = tm[0] + tm[2] + tm[4] * u[3] + tm[5] * u[4] + inj[2]
            out[3] = x[4] + inj[3]
            out[4] = tm[1] + tm[3] + tm[6] * u[3] + tm[7] * u[4] + inj[4]
            return out
        fn = hgo_rhs
    else:
        raise KeyError(what)
    fns[what] = fn
    return fn


@kernel
def derived_torque(u1, u2, tm):
    """τ = β̄⁻¹ (u − ᾱ − Γ̄) from ``tm = [ᾱ, Γ̄, β̄ row-major]`` (Cramer's rule, 2×2).

    Raises ValueError where β̄ is singular (the test of
    :meth:`DerivedModel.linearizing_torque`).
    """
    b0 = u1 - tm[0] - tm[2]
    b1 = u2 - tm[1] - tm[3]
    det = tm[4] * tm[7] - tm[5] * tm[6]
    big = max(max(abs(tm[4]), abs(tm[5])), max(abs(tm[6]), abs(tm[7])))
    if abs(det) <= _BETA_RCOND * big * big:  # (NaN passes through)
        raise ValueError("derived model: decoupling matrix beta is singular; feedback "
                         "linearization undefined (outside the class here)")
    tau = np.empty(2)
    tau[0] = (tm[7] * b0 - tm[5] * b1) / det
    tau[1] = (tm[4] * b1 - tm[6] * b0) / det
    return tau


def derived_bsmc_controller(model: DerivedModel, gains: BSMCGains | None = None, nominal=None,
                            name: str = "controller",
                            compiled: bool = True) -> ct.NonlinearIOSystem:
    """The BSMC of ``bsmc.py`` on a derived model.

    u = ``bsmc_terms(est, ref, g)[u1, u2]`` (the same kernel as
    :func:`~nhcontrol.blocks.bsmc.bsmc_controller`), then
    τ = β̄0⁻¹ (u − ᾱ − Γ̄0) with the derived nominal terms, saturated per
    wheel at ``gains.tau_max``.

    Parameters
    ----------
    model : DerivedModel
    gains : BSMCGains, optional
        Default the paper's tracking gains; params ``bsmc_k1`` ….
    nominal : array_like, optional
        The nominal parameters (default ``system.nominal``); params ``ctrl_<name>``.
    compiled : bool
        True (default): one numba kernel (``bsmc_terms``, then the generated
        terms); False: the lambdified NumPy form, for reference.

    Returns
    -------
    control.NonlinearIOSystem
        Inputs ``x_hat … omega_hat`` and :data:`REF_SIGNALS`; outputs
        :data:`CONTROLLER_OUTPUTS`.
    """
    gains = gains or BSMCGains()
    g0 = gains.array
    prm0 = system_params(model.system, nominal, "ctrl_")
    names, default = list(prm0), np.array(list(prm0.values()))
    gain_names = ["bsmc_" + n for n in GAIN_NAMES]
    n_est = len(ESTIMATE_SIGNALS)
    params = {**gains.to_params(), **prm0}
    inputs = list(ESTIMATE_SIGNALS + REF_SIGNALS)
    if compiled:
        ng, finite = len(gain_names), _finite_check(f"block {name!r}", names)

        def check(p):
            return np.concatenate([BSMCGains(*p[:ng]).array, finite(p[ng:])])
        kernels = BlockKernels(out=_model_kernel(model, "ctrl_out"),
                               params=(*gain_names, *names))
        return compiled_block(kernels, inputs=inputs, outputs=CONTROLLER_OUTPUTS,
                              params=params, validate=check, name=name)

    def outfcn(t, x, u, prm):
        g = _vector(prm, gain_names, g0)
        est = np.ascontiguousarray(u[:n_est], dtype=float)
        terms = bsmc_terms(est, np.ascontiguousarray(u[n_est:], dtype=float), g)
        tau = model.linearizing_torque(terms[8:10], estimate_to_normal(est),
                                       _vector(prm, names, default))
        return np.concatenate((np.clip(tau, -g[10], g[10]), terms[_DIAGNOSTICS]))

    return ct.nlsys(None, outfcn, name=name, inputs=inputs,
                    outputs=list(CONTROLLER_OUTPUTS), params=params)


def derived_hgo_estimator(model: DerivedModel, h11: float = 2.0, h12: float = 3.0,
                          h21: float = 6.0, h22: float = 11.0, eps1: float = 0.01,
                          eps2: float = 0.01, L_eta: float = 5.0, *, p0=None,
                          xhat0: Sequence[float] = (0.0, 0.0, math.radians(57.0)),
                          name: str = "estimator", compiled: bool = True) -> ct.NonlinearIOSystem:
    """The full-order HGO of Eq. 72 with the derived nominal model.

    ``ż̂ = model.nf_rhs(ẑ, τ, 0, p0) + hgo_injection(ẑ, y, gains)``; signals,
    states, gains (params ``hgo_h11 …``), initial state and output map are
    those of :func:`~nhcontrol.blocks.estimators.hgo_estimator`, the nominal
    model travels as params ``hgo_<name>``. ``compiled=True`` (default): one
    numba kernel (the generated terms plus ``hgo_injection``); False: the
    lambdified NumPy form, for reference.

    Returns
    -------
    control.NonlinearIOSystem
        ``sys.initial_state`` holds the normal-form image of ``xhat0``.
    """
    gains = validate_hgo_gains(h11, h12, h21, h22, eps1, eps2, L_eta)
    prm0 = system_params(model.system, p0, HGO_PREFIX)
    names, default = list(prm0), np.array(list(prm0.values()))
    gain_names = [HGO_PREFIX + k for k in HGO_GAIN_NAMES]
    params = {k: float(v) for k, v in zip(gain_names, gains)} | prm0

    if compiled:
        ng, finite = len(gain_names), _finite_check(f"block {name!r}", names)

        def check(p):
            return np.concatenate([validate_hgo_gains(*p[:ng]), finite(p[ng:])])
        kernels = BlockKernels(out=_hgo_out, rhs=_model_kernel(model, "hgo_rhs"),
                               params=tuple(params), feedthrough=False)
        sys = compiled_block(kernels, inputs=ESTIMATOR_INPUTS, outputs=ESTIMATE_SIGNALS,
                             states=HGO_STATES, params=params, validate=check, name=name)
        sys.initial_state = hgo_initial_state(xhat0)
        return sys

    def gains_of(prm):
        g = _vector(prm, gain_names, gains)
        return g if g is gains or np.array_equal(g, gains) else validate_hgo_gains(*g)

    def updfcn(t, zh, u, prm):
        tau = np.asarray(u[3:5], float)
        return (model.nf_rhs(zh, tau, np.zeros(2), _vector(prm, names, default))
                + hgo_injection(zh, u[:3], gains_of(prm)))

    sys = ct.nlsys(updfcn, lambda t, zh, u, prm: estimate_output(
        np.ascontiguousarray(zh, dtype=float), _ANY_WMR), name=name,
        inputs=list(ESTIMATOR_INPUTS), states=list(HGO_STATES),
        outputs=list(ESTIMATE_SIGNALS), params=params)
    # the normal-form image of a pose guess is the same for every compatible
    # system (η1, θ, ξ21 from the pose, ξ12 = ω, ξ22 = v − ω η1)
    sys.initial_state = hgo_initial_state(xhat0)
    return sys
