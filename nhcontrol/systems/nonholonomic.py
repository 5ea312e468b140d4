"""The paper's class of nonholonomic Euler–Lagrange systems, reduced generically.

A system is described symbolically (sympy) by its constraint and dynamic
matrices in the generalized coordinates ``q`` (paper Eqs. 1–6)::

    J(q) q̇ = 0,   J S = 0,   q̇ = S(q) Q ϖ = C(q) ϖ
    M(q) q̈ + V(q, q̇) q̇ + B(q) τd = B(q) τ − Jᵀ(q) λ

:class:`NonholonomicSystem` derives the reduced state-space model of Eq. 10
on ``x = [q, ϖ]`` from these matrices alone::

    q̇ = C ϖ,   ϖ̇ = N⁻¹ (−F ϖ − B̄ τd + B̄ τ)
    N = Cᵀ M C,  F = Cᵀ M Ċ + Cᵀ V C,  B̄ = Cᵀ B,  Ċ = Σk ∂C/∂qk q̇k

and :class:`NormalForm` derives the generalized normal form of Eqs. 11–19 by
Lie derivatives, for outputs ``y = h(q)`` of relative degree two and internal
coordinates ``η = ψ(q)``::

    ξi,1 = hi,  ξi,2 = Lf hi = Φi ϖ  (Φ = ∂h/∂q C)
    ξ̇i,2 = αi(x) + Γi(x) + βi(x) (τ − τd)
    α = Φ̇ ϖ,  Γ = −Φ N⁻¹ F ϖ,  β = Φ N⁻¹ B̄  (the decoupling matrix)

The model equations of a concrete robot live in numba kernels (see
``wmr.py``); this module is the independent derivation those kernels are
tested against, and a way to bring a new system of the class into the
toolbox. Numeric functions are lambdified to numpy once and cached; N⁻¹ is
applied numerically (``numpy.linalg.solve``) so that the symbolic work stays
small for any number of inputs.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cached_property
from typing import NamedTuple

import numpy as np
import sympy as sp

__all__ = ["NonholonomicSystem", "NormalForm", "NormalFormTerms", "ReducedMatrices"]

# Relative singular-value threshold below which a numeric matrix counts as singular.
_RANK_RTOL = 1e-9
# Points used by the "generically" checks (rank of J, C, decoupling matrix).
_GENERIC_POINTS = 8


class ReducedMatrices(NamedTuple):
    """Numeric matrices of the reduced model (Eq. 9) at one state."""

    C: np.ndarray
    N: np.ndarray
    F: np.ndarray
    Bbar: np.ndarray


class NormalFormTerms(NamedTuple):
    """ξ̇i,2 = αi + Γi + βi (τ − τd) at one state (Eq. 14)."""

    alpha: np.ndarray
    gamma: np.ndarray
    beta: np.ndarray


def _symbols(name: str, values, length: int | None = None) -> tuple[sp.Symbol, ...]:
    syms = tuple(values)
    if not all(isinstance(s, sp.Symbol) for s in syms):
        raise ValueError(f"{name} must be a sequence of sympy Symbols, got {values!r}")
    if len(set(syms)) != len(syms):
        raise ValueError(f"{name} contains repeated symbols: {syms}")
    if length is not None and len(syms) != length:
        raise ValueError(f"{name} must have {length} symbols, got {len(syms)}")
    return syms


def _matrix(name: str, value, shape: tuple[int, int], meaning: str) -> sp.Matrix:
    try:
        mat = sp.Matrix(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be convertible to a sympy Matrix, got {value!r}") from exc
    if mat.shape != shape:
        raise ValueError(f"{name} must be {shape[0]}x{shape[1]} ({meaning}), "
                         f"got {mat.shape[0]}x{mat.shape[1]}")
    return mat


def _check_free_symbols(name: str, expr: sp.MatrixBase, allowed: set, hint: str) -> None:
    extra = expr.free_symbols - allowed
    if extra:
        raise ValueError(f"{name} depends on {sorted(map(str, extra))}; {hint}")


def _is_zero(expr) -> bool:
    """Symbolic identity to zero; expand first because it is cheap and usually enough."""
    for e in (expr if isinstance(expr, sp.MatrixBase) else [expr]):
        e = sp.expand(e)
        if e != 0 and sp.simplify(e) != 0:
            return False
    return True


def _lambdify(args, exprs):
    """numpy function of ``args`` (nested lists unpack arrays), shared subexpressions."""
    return sp.lambdify(args, exprs, modules="numpy", cse=True)


def _rank(a: np.ndarray, rtol: float = _RANK_RTOL) -> int:
    """Numeric rank, relative to the largest singular value."""
    s = np.linalg.svd(np.atleast_2d(a), compute_uv=False)
    return int(np.sum(s > rtol * max(s[0], np.finfo(float).tiny)))


class NonholonomicSystem:
    """A nonholonomic Euler–Lagrange system of the paper's class (Eqs. 1–10).

    Parameters
    ----------
    q, qdot : sequence of sympy.Symbol, length n
        Generalized coordinates and the symbols standing for their velocities
        in ``V`` (replaced by ``C ϖ`` in the reduction).
    J : (m, n) matrix in q
        Constraint matrix, ``J(q) q̇ = 0``, 1 <= m < n.
    S : (n, n - m) matrix in q
        Basis of the null space of ``J`` (checked: ``J S = 0`` symbolically).
    Q : (n - m, n - m) constant matrix
        ``q̇ = S Q ϖ``; may depend on parameters only.
    M : (n, n) matrix in q
        Inertia matrix.
    V : (n, n) matrix in q and qdot
        Coriolis and centripetal matrix.
    B : (n, n - m) matrix in q
        Input matrix.
    params : sequence of sympy.Symbol
        Physical parameters; numeric functions take their values ``pvals``
        in this order.
    varpi : sequence of sympy.Symbol, optional
        Names for the reduced velocities ϖ (default ``varpi_1 ...``).
    outputs : sequence of expressions, optional
        Default output functions ``h(q)`` of :meth:`normal_form`
        (default ``Sᵀ(q) q``, Eq. 11).
    internal : sequence of expressions, optional
        Default internal coordinates ``ψ(q)`` of :meth:`normal_form`
        (default ``J(q) q``, Eq. 17).
    nominal : array_like, optional
        Typical parameter values; the generic rank checks sample parameters
        within ±20 % of them (default: uniform in [0.5, 2]).
    simplify : bool, default True
        Simplify N, F and B̄ (small matrices; helps reading, not speed).

    Raises
    ------
    ValueError
        On wrong shapes, unknown symbols, a non-constant Q, ``J S != 0``, or
        ``J`` / ``C`` rank deficient at every sampled point.

    Attributes
    ----------
    x : sympy.Matrix
        The state ``[q, ϖ]`` (2n − m symbols).
    C, Cdot, N, F, Bbar : sympy.Matrix
        The reduction of Eq. 9 (``Cdot`` and ``F`` in terms of ``x``).
    qdot_expr : sympy.Matrix
        ``C ϖ``.
    """

    def __init__(self, q: Sequence[sp.Symbol], qdot: Sequence[sp.Symbol], J, S, Q, M, V, B,
                 params: Sequence[sp.Symbol], *, varpi: Sequence[sp.Symbol] | None = None,
                 outputs=None, internal=None, nominal=None, simplify: bool = True,
                 name: str = "nonholonomic system"):
        self.name = name
        self.q = _symbols("q", q)
        n = self.n = len(self.q)
        self.qdot = _symbols("qdot", qdot, n)
        self.params = _symbols("params", params)
        J = sp.Matrix(J)
        if J.cols != n or not 1 <= J.rows < n:
            raise ValueError(f"J must be m x {n} with 1 <= m < {n} (one row per constraint), "
                             f"got {J.rows}x{J.cols}")
        m = self.m = J.rows
        k = self.k = n - m
        if varpi is None:
            varpi = sp.symbols(f"varpi_1:{k + 1}")
        self.varpi = _symbols("varpi", varpi, k)
        if len(set(self.q + self.qdot + self.params + self.varpi)) != 2 * n + k + len(self.params):
            raise ValueError("q, qdot, varpi and params must be distinct symbols")
        self.J = J
        self.S = _matrix("S", S, (n, k), "null-space basis of J, one column per input")
        self.Q = _matrix("Q", Q, (k, k), "constant velocity transform")
        self.M = _matrix("M", M, (n, n), "inertia matrix")
        self.V = _matrix("V", V, (n, n), "Coriolis/centripetal matrix")
        self.B = _matrix("B", B, (n, k), "input matrix")
        self.x = sp.Matrix(self.q + self.varpi)
        self.nominal = None if nominal is None else np.asarray(nominal, dtype=float)
        if self.nominal is not None and self.nominal.shape != (len(self.params),):
            raise ValueError(f"nominal must have {len(self.params)} values (one per parameter), "
                             f"got shape {self.nominal.shape}")
        self._check_symbols()
        if not _is_zero(self.J * self.S):
            raise ValueError("J(q) S(q) is not identically zero: the columns of S must span "
                             "the null space of the constraint matrix J (Eq. 2)")
        self._reduce(simplify)
        self._check_generic_rank()
        self._default_outputs = self.S.T * sp.Matrix(self.q) if outputs is None else outputs
        self._default_internal = self.J * sp.Matrix(self.q) if internal is None else internal

    def __repr__(self) -> str:
        return f"NonholonomicSystem({self.name!r}, n={self.n}, m={self.m})"

    # --- construction --------------------------------------------------

    def _check_symbols(self) -> None:
        qs, ps = set(self.q), set(self.params)
        hint = "only q and params may appear (add missing parameters to params)"
        for name in ("J", "S", "M", "B"):
            _check_free_symbols(name, getattr(self, name), qs | ps, hint)
        _check_free_symbols("Q", self.Q, ps, "Q must be constant (parameters only, Eq. 4)")
        _check_free_symbols("V", self.V, qs | set(self.qdot) | ps,
                            "only q, qdot and params may appear")

    def _reduce(self, simplify: bool) -> None:
        """Eq. 9: project the Euler–Lagrange equation on the admissible velocities."""
        C = self.C = self.S * self.Q
        self.qdot_expr = C * sp.Matrix(self.varpi)
        self.Cdot = sp.zeros(self.n, self.k)
        for qk, qk_dot in zip(self.q, self.qdot_expr):
            self.Cdot += C.diff(qk) * qk_dot
        V = self.V.subs(dict(zip(self.qdot, self.qdot_expr)), simultaneous=True)
        self.N = C.T * self.M * C
        self.F = C.T * self.M * self.Cdot + C.T * V * C
        self.Bbar = C.T * self.B
        if simplify:
            self.N, self.F, self.Bbar = (a.applyfunc(sp.simplify)
                                         for a in (self.N, self.F, self.Bbar))

    def _check_generic_rank(self) -> None:
        jc = _lambdify([list(self.x), list(self.params)], (self.J, self.C))
        ranks = [tuple(_rank(np.asarray(a, float)) for a in jc(x, p))
                 for x, p in zip(*self.generic_points())]
        if all(rj < self.m for rj, _ in ranks):
            raise ValueError(f"J(q) has rank below m = {self.m} at every sampled point: "
                             "the constraints are not independent")
        if all(rc < self.k for _, rc in ranks):
            raise ValueError(f"C(q) = S(q) Q has rank below n - m = {self.k} at every sampled "
                             "point: S needs independent columns and Q must be nonsingular")

    def generic_points(self, count: int = _GENERIC_POINTS, seed: int = 0):
        """Reproducible pseudo-random states and parameter vectors for generic checks.

        Returns
        -------
        xs : ndarray, shape (count, 2n - m)
        ps : ndarray, shape (count, len(params))
        """
        rng = np.random.default_rng(seed)
        xs = rng.uniform(-1.5, 1.5, (count, self.n + self.k))
        if self.nominal is None:
            ps = rng.uniform(0.5, 2.0, (count, len(self.params)))
        else:
            ps = self.nominal * rng.uniform(0.8, 1.2, (count, len(self.params)))
        return xs, ps

    # --- numerics --------------------------------------------------------

    @cached_property
    def _reduced_fn(self):
        """(q̇, N, F ϖ, B̄) from one lambdified call sharing subexpressions."""
        return _lambdify([list(self.x), list(self.params)],
                         (self.qdot_expr, self.N, self.F * sp.Matrix(self.varpi), self.Bbar))

    @cached_property
    def _matrices_fn(self):
        return _lambdify([list(self.x), list(self.params)], (self.C, self.N, self.F, self.Bbar))

    @cached_property
    def _J_fn(self):
        return _lambdify([list(self.x), list(self.params)], self.J)

    def reduced_terms(self, x, pvals):
        """Numeric ``(q̇, N, F ϖ, B̄)`` at state ``x`` (the pieces of Eq. 10)."""
        qdot, N, Fw, Bbar = self._reduced_fn(x, pvals)
        return (np.asarray(qdot, float).ravel(), np.asarray(N, float),
                np.asarray(Fw, float).ravel(), np.asarray(Bbar, float))

    def matrices(self, x, pvals) -> ReducedMatrices:
        """Numeric C, N, F, B̄ at state ``x = [q, ϖ]`` and parameters ``pvals``."""
        return ReducedMatrices(*(np.asarray(a, float) for a in self._matrices_fn(x, pvals)))

    def rhs(self):
        """The reduced dynamics of Eq. 10 as a numeric function.

        Returns
        -------
        callable
            ``f(x, tau, taud, pvals) -> xdot`` with ``x = [q, ϖ]`` (2n − m),
            ``tau`` and ``taud`` of length n − m (the disturbance enters as
            ``τ − τd``), ``pvals`` in the order of ``params``.
        """
        terms = self.reduced_terms

        def f(x, tau, taud, pvals):
            qdot, N, Fw, Bbar = terms(x, pvals)
            u = np.asarray(tau, float) - np.asarray(taud, float)
            return np.concatenate([qdot, np.linalg.solve(N, Bbar @ u - Fw)])

        return f

    def constraint_residual(self, x, pvals) -> np.ndarray:
        """``J(q) q̇`` along the reduced model (zero by construction; for tests)."""
        qdot = self.reduced_terms(x, pvals)[0]
        return np.asarray(self._J_fn(x, pvals), float) @ qdot

    # --- normal form ---------------------------------------------------------

    def normal_form(self, outputs=None, internal=None) -> NormalForm:
        """The normal form of Eqs. 11–19 for outputs ``h(q)`` and internal ``ψ(q)``.

        Without arguments, the defaults given at construction are used (and
        the result is cached). See :class:`NormalForm`.
        """
        if outputs is None and internal is None:
            return self._default_normal_form
        return NormalForm(self, self._default_outputs if outputs is None else outputs,
                          self._default_internal if internal is None else internal)

    @cached_property
    def _default_normal_form(self) -> NormalForm:
        return NormalForm(self, self._default_outputs, self._default_internal)


class NormalForm:
    """Generalized normal form of a :class:`NonholonomicSystem` (Eqs. 11–19).

    ``Z = T(x) = [η1..ηm, ξ1,1, ξ1,2, ..., ξn−m,1, ξn−m,2]`` with
    ``η = ψ(q)``, ``ξi,1 = hi(q)``, ``ξi,2 = Lf hi`` and::

        η̇ = ∂ψ/∂q C ϖ,   ξ̇i,1 = ξi,2,   ξ̇i,2 = ai(x) + βi(x) (τ − τd),   a = α + Γ

    Parameters
    ----------
    system : NonholonomicSystem
    outputs : sequence of n − m expressions in q (and params)
        Output functions ``hi``; each must have relative degree two.
    internal : sequence of m expressions in q (and params)
        Internal coordinates ``ψ``; ``∂ψ/∂x g = 0`` requires ψ = ψ(q) (Eq. 16).

    Raises
    ------
    ValueError
        "outside the class" when an output or internal coordinate depends on
        ϖ (relative degree one), when ``L_g L_f hi`` vanishes identically
        (relative degree above two) or when the decoupling matrix β(x) is
        singular at every sampled point; also on wrong lengths or symbols.

    Notes
    -----
    Since g = [0; N⁻¹ B̄] with N⁻¹ B̄ nonsingular (Assumption 2),
    ``L_g hi = ∂hi/∂ϖ N⁻¹ B̄`` vanishes identically iff ``∂hi/∂ϖ`` does:
    that is the relative-degree-two test. Diffeomorphism of T is a
    property of a domain, so it is checked at given points by
    :meth:`check_diffeomorphism`, not on construction.
    """

    def __init__(self, system: NonholonomicSystem, outputs, internal):
        self.system = sys_ = system
        self.h = self._vector("outputs", outputs, sys_.k)
        self.psi = self._vector("internal", internal, sys_.m)
        self._check_relative_degree()
        q = sp.Matrix(sys_.q)
        self.Phi = self.h.jacobian(q) * sys_.C               # Eq. 12
        self.xi2 = self.Phi * sp.Matrix(sys_.varpi)          # Lf h
        self.alpha = self.xi2.jacobian(q) * sys_.qdot_expr    # Φ̇ ϖ = Lf² h (Eq. 14)
        self.eta_dot = self.psi.jacobian(q) * sys_.qdot_expr  # Eq. 18a
        xi = [e for pair in zip(self.h, self.xi2) for e in pair]
        self.T = sp.Matrix([*self.psi, *xi])                 # Eq. 15
        self.T_jacobian = self.T.jacobian(sys_.x)
        self._check_decoupling()

    def __repr__(self) -> str:
        return f"NormalForm({self.system.name!r}, h={list(self.h)}, psi={list(self.psi)})"

    # --- construction --------------------------------------------------

    def _vector(self, name: str, value, length: int) -> sp.Matrix:
        vec = sp.Matrix(list(value) if not isinstance(value, sp.MatrixBase) else value)
        if vec.shape != (length, 1):
            raise ValueError(f"{name} must have {length} entries, got {vec.rows * vec.cols}: "
                             f"the class needs n - m = {self.system.k} outputs and m = "
                             f"{self.system.m} internal coordinates")
        sys_ = self.system
        _check_free_symbols(name, vec, set(sys_.q) | set(sys_.varpi) | set(sys_.params),
                            "only q (varpi, params) may appear; write velocities as varpi")
        return vec

    def _check_relative_degree(self) -> None:
        w = sp.Matrix(self.system.varpi)
        for i, hi in enumerate(self.h):
            if not _is_zero(sp.Matrix([hi]).jacobian(w)):
                raise ValueError(f"output y{i + 1} = {hi} depends on the velocities: L_g h "
                                 "!= 0, relative degree one; outside the class (y = h(q), Eq. 11)")
        for i, psi in enumerate(self.psi):
            if not _is_zero(sp.Matrix([psi]).jacobian(w)):
                raise ValueError(f"internal coordinate eta{i + 1} = {psi} depends on the "
                                 "velocities: dpsi/dx g != 0; outside the class (Eq. 16)")

    def _check_decoupling(self) -> None:
        for i in range(self.system.k):
            if _is_zero(self.Phi[i, :]):
                raise ValueError(f"output y{i + 1} = {self.h[i]} has L_g L_f h = 0 "
                                 "identically (relative degree above two); outside the class")
        # β = Φ N⁻¹ B̄ with N invertible: β is singular exactly where Φ or B̄ is.
        fn = _lambdify([list(self.system.x), list(self.system.params)],
                       (self.Phi, self.system.Bbar))
        points = zip(*self.system.generic_points())
        k = self.system.k
        if all(any(_rank(np.asarray(a, float)) < k for a in fn(x, p)) for x, p in points):
            raise ValueError("the decoupling matrix beta(x) = Phi N^-1 Bbar is singular at every "
                             "sampled point (outputs not independent, or Bbar singular); "
                             "outside the class")

    # --- numerics --------------------------------------------------------

    def _args(self):
        return [list(self.system.x), list(self.system.params)]

    @cached_property
    def _T_fn(self):
        return _lambdify(self._args(), self.T)

    @cached_property
    def _T_jacobian_fn(self):
        return _lambdify(self._args(), self.T_jacobian)

    @cached_property
    def _eta_dot_fn(self):
        return _lambdify(self._args(), self.eta_dot)

    @cached_property
    def _terms_fn(self):
        s = self.system
        return _lambdify(self._args(), (self.alpha, self.Phi, s.N,
                                        s.F * sp.Matrix(s.varpi), s.Bbar))

    def transform(self, x, pvals) -> np.ndarray:
        """``Z = T(x) = [η, ξ1,1, ξ1,2, ...]`` (Eq. 15)."""
        return np.asarray(self._T_fn(x, pvals), float).ravel()

    def jacobian(self, x, pvals) -> np.ndarray:
        """``∂T/∂x`` at ``x``, shape (2n − m, 2n − m)."""
        return np.asarray(self._T_jacobian_fn(x, pvals), float)

    def terms(self, x, pvals) -> NormalFormTerms:
        """α(x) = Φ̇ ϖ, Γ(x) = −Φ N⁻¹ F ϖ and β(x) = Φ N⁻¹ B̄ (Eq. 14)."""
        alpha, Phi, N, Fw, Bbar = (np.asarray(a, float) for a in self._terms_fn(x, pvals))
        sol = np.linalg.solve(N, np.column_stack([Fw.ravel(), Bbar]))  # N⁻¹ [F ϖ, B̄]
        return NormalFormTerms(alpha.ravel(), -Phi @ sol[:, 0], Phi @ sol[:, 1:])

    def drift(self, x, pvals) -> np.ndarray:
        """``a(x) = α(x) + Γ(x)``: ξ̇i,2 with τ = τd."""
        alpha, gamma, _ = self.terms(x, pvals)
        return alpha + gamma

    def beta(self, x, pvals) -> np.ndarray:
        """The decoupling matrix β(x) = L_g L_f h (Eq. 14)."""
        return self.terms(x, pvals).beta

    def zdot(self, x, tau, taud, pvals) -> np.ndarray:
        """``Ż`` in normal-form coordinates (Eq. 18) at plant state ``x``."""
        m = self.system.m
        alpha, gamma, beta = self.terms(x, pvals)
        z = self.transform(x, pvals)
        out = np.empty_like(z)
        out[:m] = np.asarray(self._eta_dot_fn(x, pvals), float).ravel()
        out[m::2] = z[m + 1::2]
        out[m + 1::2] = alpha + gamma + beta @ (np.asarray(tau, float) - np.asarray(taud, float))
        return out

    def check_diffeomorphism(self, samples, pvals, rtol: float = _RANK_RTOL) -> None:
        """Check that ∂T/∂x has full rank at every sample (T a local diffeomorphism there).

        Parameters
        ----------
        samples : array_like, shape (count, 2n − m) or (2n − m,)
            Plant states ``x``.
        pvals : array_like
            Parameter values.
        rtol : float
            Singular values below ``rtol`` times the largest count as zero.

        Raises
        ------
        ValueError
            At the first sample where the Jacobian is rank deficient,
            naming its index and state.
        """
        nx = len(self.system.x)
        samples = np.atleast_2d(np.asarray(samples, float))
        if samples.shape[1] != nx:
            raise ValueError(f"samples must have {nx} columns (x = {list(self.system.x)}), "
                             f"got shape {samples.shape}")
        for i, x in enumerate(samples):
            rank = _rank(self.jacobian(x, pvals), rtol)
            if rank < nx:
                raise ValueError(f"T(x) is not a local diffeomorphism at sample {i}, x = "
                                 f"{np.array2string(x, precision=6)}: dT/dx has rank "
                                 f"{rank} < {nx}")

    def symbolic_terms(self, simplify: bool = True) -> NormalFormTerms:
        """α, Γ, β as sympy matrices (inverts N symbolically: small systems only)."""
        s = self.system
        sol = s.N.LUsolve(s.F * sp.Matrix(s.varpi)).row_join(s.N.LUsolve(s.Bbar))
        terms = (self.alpha, -self.Phi * sol[:, 0], self.Phi * sol[:, 1:])
        if simplify:
            terms = tuple(t.applyfunc(sp.simplify) for t in terms)
        return NormalFormTerms(*terms)
