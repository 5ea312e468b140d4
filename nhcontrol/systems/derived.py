"""Any system of the class from its J, S, Q, M, V, B: the derived model the blocks run on.

:class:`~nhcontrol.systems.nonholonomic.NonholonomicSystem` derives the
reduced model (Eq. 10) and :class:`~nhcontrol.systems.nonholonomic.NormalForm`
the terms ᾱ, Γ̄, β̄ (Eq. 14). This module compiles them:

* :class:`DerivedModel` - the derived normal form in the coordinates of the
  blocks (z = [η1, θ, ξ1,2, ξ2,1, ξ2,2], the WMR's); it checks that the system
  fits them, and its :meth:`~DerivedModel.primitives` replace the WMR's
  normal-form kernel in every block (:mod:`nhcontrol.systems.model`), so the
  HGO, the extended HGO, the super-twisting observer, the BSMC and the
  backstepping controller run on it unchanged;
* :func:`plant_kernels` and :func:`output_kernel` - the numba kernels of its
  plant block (:func:`nhcontrol.blocks.derived.derived_plant`): Eq. 10, and
  the state with the body speeds ``v, omega``.

The blocks assume outputs ``y1 = θ``, ``y2 = x cos θ + y sin θ``, internal
coordinate ``η1 = x sin θ − y cos θ`` with ``η̇1 = ξ1,2 ξ2,1`` (no side slip at
(x, y)), and nominal terms that do not depend on coordinates the estimate
does not carry (here the wheel angles of an inertial drive).
:class:`DerivedModel` checks all of this symbolically and says which
condition fails; Eqs. 10–19 themselves (relative degree, β̄ singular,
T not a diffeomorphism) are checked by ``nonholonomic.py``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import sympy as sp
from numba import njit
from sympy.printing.pycode import PythonCodePrinter

from ..exceptions import KernelError, ParameterError
from ..kernel import kernel
from .model import BODY_SPEEDS, DerivedParameters
from .nonholonomic import NonholonomicSystem, NormalForm, NormalFormTerms
from .wmr import nf_coefficients as wmr_nf_coefficients
from .wmr import pose_coordinates

__all__ = ["DerivedModel", "plant_kernels", "output_kernel", "pose_index", "body_speed_names",
           "body_speeds", "system_params", "generate_kernel", "kernel_inline"]

# β̄0 counts as singular where |det β̄0| <= this times max|β̄0 ij|² (scale-free).
_BETA_RCOND = 1e-12


def estimate_to_normal(est) -> np.ndarray:
    """``[x, y, θ, v, ω]`` to ``z = [η1, θ, ξ1,2, ξ2,1, ξ2,2]`` (for every system of the class)."""
    x, y, th, v, w = (float(e) for e in est[:5])
    eta, xi21 = pose_coordinates(x, y, th)
    return np.array((eta, th, w, xi21, v - w * eta))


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
    namespace = {"math": math, "np": np, "__name__": "nhcontrol.systems.derived.<generated>"}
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




def plant_kernels(system: NonholonomicSystem):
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


def body_speeds(system: NonholonomicSystem, x, p, index) -> dict[str, float]:
    """``{"v": ẋ cos θ + ẏ sin θ, "omega": θ̇}`` at the plant state ``x`` (q̇ = C ϖ, NumPy);
    ``index``: :func:`pose_index`. The reference of :func:`output_kernel`'s speeds."""
    ix, iy, ith = index
    qdot = system.reduced_terms(x, p)[0]
    return {"v": qdot[ix] * math.cos(x[ith]) + qdot[iy] * math.sin(x[ith]),
            "omega": qdot[ith]}


def output_kernel(system: NonholonomicSystem, pose=None):
    """A plant's output kernel: its state, then ``v = ẋ cos θ + ẏ sin θ`` and ``ω = θ̇``
    (q̇ = C ϖ at the true parameters) where the state does not carry them; made once."""
    ix, iy, ith = pose_index(system, pose)
    cache = system.__dict__.setdefault("_nhcontrol_output_kernels", {})
    if (ix, iy, ith) in cache:
        return cache[ix, iy, ith]
    n_x = system.n + system.k
    extra = body_speed_names(system)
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

    Examples
    --------
    The paper's WMR derived from its description (sympy: a few seconds):

    >>> import numpy as np
    >>> from nhcontrol.systems.derived import DerivedModel
    >>> from nhcontrol.systems.wmr_symbolic import wmr_description
    >>> model = DerivedModel(wmr_description())
    >>> model
    DerivedModel('WMR (2,0)')
    >>> model.state_labels
    ('x', 'y', 'theta', 'omega_r', 'omega_l')
    >>> p = model.parameters().array
    >>> x = np.array([1.0, 2.0, 0.5, 1.0, 3.0])  # pose, wheel speeds 1 and 3 rad/s
    >>> est = model.estimate_from_state(x, p)  # x, y, theta, v, omega
    >>> print(np.round(est, 6))
    [ 1.       2.       0.5      0.1     -0.37037]
    >>> print(np.round(model.state_from_estimate(est, p), 12))
    [1.  2.  0.5 1.  3. ]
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
        """The system's nominal parameters (a
        :class:`~nhcontrol.systems.model.DerivedParameters`)."""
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
        ix, iy, ith = self._index
        speed = body_speeds(self.system, x, p, self._index)
        return np.array([x[ix], x[iy], x[ith], speed["v"], speed["omega"]])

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
