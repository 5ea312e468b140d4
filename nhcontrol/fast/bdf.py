"""A compiled port of SciPy's variable-order BDF that knows nothing of the problem.

:func:`solve` takes the problem as two compiled functions of fixed
signatures (numba first-class functions): ``rhs(t, y, prm, dy) -> status`` (the
derivative written into ``dy``: nothing is allocated per evaluation; a
nonzero status, a kernel that raised, ends the run at once) and
``box(y) -> size`` (the size whose reaching ``bound`` ends the run, for a
loop its position). So it is compiled once, cached with the package, and
runs every loop (:mod:`nhcontrol.fast.compile`) and any ODE of that
signature; it is tested on its own against SciPy.

What it is: ``solve_ivp(method="BDF")`` - NDF formulas of orders 1-5,
quasi-constant step, Newton with a reused finite-difference Jacobian, the
same error norm and step control, and its dense output for the sample
times - so ``rtol``, ``atol`` and ``max_step`` mean what they mean on the
python-control path. Two departures below the tolerances: the Newton matrix
is inverted where SciPy factors it, and a step held at ``max_step`` is not
rescaled for one ulp of rounding. Why BDF, and why those:
``docs/performance.md``.
"""

import math
import weakref

import numpy as np
from numba import njit, types
from numba.core.dispatcher import Dispatcher
from numba.core.types import CompileResultWAP

from .. import kernel as _kernel
from . import ahead
from .views import borrowed

# nogil: a thread pool runs draws in parallel; error_model as in nhcontrol.kernel.
_jit = njit(cache=_kernel.CACHE, nogil=True, error_model="numpy")

_VEC = types.float64[::1]
#: ``rhs(t, y, prm, dy) -> status`` of :func:`solve`: the derivative at (t, y) into ``dy``;
#: 0, or nonzero when it could not be evaluated (the run then ends with status 6).
RHS_SIGNATURE = types.int64(types.float64, _VEC, _VEC, _VEC)
#: ``box(y) -> size`` of :func:`solve`.
BOX_SIGNATURE = types.float64(_VEC)

# The status codes of ``solve`` and ``advance`` are those of nhcontrol.outcomes.Outcome
# (0 ok, 1 step size too small, 2 left the box, 3 NaN, 4 work budget, 5 wall time, 6 a
# right-hand side failed), which maps them to words; -1: not done yet.

_MAX_ORDER = 5
#: Rows of advance's scratch: vectors (y_predict, psi, scale, y_new, d, dy, f), then
#: the Jacobian's work (_JAC_ROWS), then the rescaled differences of _change_d.
_SCRATCH_ROWS = 7
_JAC_ROWS = 6
_NEWTON_MAXITER = 4
_MIN_FACTOR = 0.2
_MAX_FACTOR = 10.0
_EPS = float(np.finfo(np.float64).eps)
_KAPPA = np.array([0.0, -0.1850, -1.0 / 9.0, -0.0823, -0.0415, 0.0])
_GAMMA = np.concatenate(([0.0], np.cumsum(1.0 / np.arange(1, _MAX_ORDER + 1))))
_ALPHA = (1.0 - _KAPPA) * _GAMMA
_ERROR_CONST = _KAPPA * _GAMMA + 1.0 / np.arange(1, _MAX_ORDER + 2)
# num_jac's step-size adaptation constants (scipy.integrate._ivp.common)
_JAC_DIFF_REJECT = _EPS ** 0.875
_JAC_DIFF_SMALL = _EPS ** 0.75
_JAC_DIFF_BIG = _EPS ** 0.25
_JAC_MIN_FACTOR = 1e3 * _EPS


# Hot loops are written element by element into preallocated buffers: every
# NumPy temporary or row view costs an allocation or an atomic reference
# count, and together they cost more than the closed loop itself.

@_jit
def _rms_ratio(a, scale, k):
    """RMS norm of ``k * a / scale`` without temporaries."""
    acc = 0.0
    for i in range(a.shape[0]):
        v = k * a[i] / scale[i]
        acc += v * v
    return math.sqrt(acc / a.shape[0])


@_jit
def _all_finite(a):
    for i in range(a.shape[0]):
        if not math.isfinite(a[i]):
            return False
    return True


@_jit
def _compute_r(order, factor, m):
    """Matrix that changes the differences array for a step-size ratio, into ``m``."""
    for j in range(order + 1):
        m[0, j] = 1.0
    for i in range(1, order + 1):
        m[i, 0] = 0.0
        for j in range(1, order + 1):
            m[i, j] = (i - 1 - factor * j) / i
    for i in range(1, order + 1):
        for j in range(order + 1):
            m[i, j] *= m[i - 1, j]


def _unit_r():
    """U = R(order, 1) for each order: the same every time, so computed once."""
    u = np.zeros((_MAX_ORDER + 1, _MAX_ORDER + 1, _MAX_ORDER + 1))
    for order in range(_MAX_ORDER + 1):
        _compute_r.py_func(order, 1.0, u[order])
    return u


_U = _unit_r()


@_jit
def _change_d(D, order, factor, w, new):
    """Rescale the differences in place to a step ``factor`` times as long.

    ``D[:order+1] = (R U)^T D[:order+1]``, as loops: numba's ``@`` calls
    BLAS, which costs seconds of compile time and a call per 6 x 6 product.
    The innermost loops run along rows, over independent sums (each sum adds
    its terms in the order of the textbook product, so the result is the
    same to the bit); ``w`` (2, 6, 6) and ``new`` (6, n) are scratch.
    """
    r, ru, u = w[0], w[1], _U[order]
    _compute_r(order, factor, r)
    k = order + 1
    for i in range(k):
        for j in range(k):
            ru[i, j] = 0.0
        for m in range(k):
            r_im = r[i, m]
            for j in range(k):
                ru[i, j] += r_im * u[m, j]
    n = D.shape[1]
    for j in range(k):
        for c in range(n):
            new[j, c] = 0.0
    for i in range(k):
        for j in range(k):
            coef = ru[i, j]
            for c in range(n):
                new[j, c] += coef * D[i, c]
    for j in range(k):
        for c in range(n):
            D[j, c] = new[j, c]


@_jit
def _invert(a, piv):
    """Invert ``a`` in place: Gauss-Jordan with partial pivoting (``piv``: scratch).

    The Newton matrix changes a few hundred times a run and is solved with
    thousands of times: as its inverse each solve is ten independent dot
    products, where LU's substitutions are one chain of dependent
    subtractions and divisions (in isolation at n = 10: 80-125 ns against
    350-510 ns).
    """
    n = a.shape[0]
    for k in range(n):
        p = k
        for i in range(k + 1, n):
            if abs(a[i, k]) > abs(a[p, k]):
                p = i
        piv[k] = p
        if p != k:
            for j in range(n):
                a[k, j], a[p, j] = a[p, j], a[k, j]
        pivot = a[k, k]
        a[k, k] = 1.0
        for j in range(n):
            a[k, j] /= pivot
        for i in range(n):
            if i != k:
                f = a[i, k]
                a[i, k] = 0.0
                for j in range(n):
                    a[i, j] -= f * a[k, j]
    for k in range(n - 1, -1, -1):  # the row swaps, undone on the columns
        p = piv[k]
        if p != k:
            for i in range(n):
                a[i, k], a[i, p] = a[i, p], a[i, k]


@_jit
def _column_difference(rhs, t, yj, f, j, step, prm, f_new, df):
    """f(y + step e_j) − f(y) into ``df``; its largest entry and that entry's scale (SciPy's test).

    ``yj`` holds y and is restored; ``f_new`` is scratch. A failed right-hand
    side gives a negative difference.
    """
    y_j = yj[j]
    yj[j] = y_j + step
    failed = rhs(t, yj, prm, f_new)
    yj[j] = y_j
    if failed:
        return -1.0, 1.0
    k = 0
    for i in range(df.shape[0]):
        df[i] = f_new[i] - f[i]
        if abs(df[i]) > abs(df[k]):
            k = i
    return abs(df[k]), max(abs(f[k]), abs(f_new[k]))


@_jit
def _num_jac(rhs, t, y, f, threshold, factor, prm, jac, work):
    """Forward-difference Jacobian into ``jac``, with SciPy's adaptive step ``factor`` (updated
    in place); returns the right-hand sides spent (-1: one failed). ``work``: scratch
    (_JAC_ROWS, n)."""
    n = y.shape[0]
    y_scale, h, yj, f_new, df, df_new = work[0], work[1], work[2], work[3], work[4], work[5]
    for i in range(n):
        yj[i] = y[i]
    for i in range(n):
        sign = 1.0 if f[i] >= 0 else -1.0
        y_scale[i] = sign * max(threshold, abs(y[i]))
        h[i] = (y[i] + factor[i] * y_scale[i]) - y[i]
        while h[i] == 0.0:
            factor[i] *= 10.0
            h[i] = (y[i] + factor[i] * y_scale[i]) - y[i]
    nfev = 0
    for j in range(n):
        max_diff, scale = _column_difference(rhs, t, yj, f, j, h[j], prm, f_new, df)
        nfev += 1
        if max_diff < 0.0:
            return -1
        if max_diff < _JAC_DIFF_REJECT * scale:
            # the difference drowned in round-off: retry with a larger step
            new_factor = 10.0 * factor[j]
            h_new = (y[j] + new_factor * y_scale[j]) - y[j]
            max_new, scale_new = _column_difference(rhs, t, yj, f, j, h_new, prm, f_new, df_new)
            nfev += 1
            if max_new < 0.0:
                return -1
            if max_diff * scale_new < max_new * scale:
                factor[j] = new_factor
                h[j] = h_new
                df, df_new = df_new, df
                max_diff = max_new
                scale = scale_new
        for i in range(n):
            jac[i, j] = df[i] / h[j]
        if max_diff < _JAC_DIFF_SMALL * scale:
            factor[j] *= 10.0
        elif max_diff > _JAC_DIFF_BIG * scale:
            factor[j] *= 0.1
        factor[j] = max(factor[j], _JAC_MIN_FACTOR)
    return nfev


@_jit
def _initial_step(rhs, t0, y0, f0, t_bound, max_step, rtol, atol, prm):
    """Hairer, Norsett & Wanner's starting step (SciPy's select_initial_step, order 1);
    -1 if the right-hand side failed."""
    n = y0.shape[0]
    interval = abs(t_bound - t0)
    scale, y1, f1 = np.empty(n), np.empty(n), np.empty(n)
    for i in range(n):
        scale[i] = atol + abs(y0[i]) * rtol
    d0 = _rms_ratio(y0, scale, 1.0)
    d1 = _rms_ratio(f0, scale, 1.0)
    h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
    h0 = min(h0, interval)
    for i in range(n):
        y1[i] = y0[i] + h0 * f0[i]
    if rhs(t0 + h0, y1, prm, f1):
        return -1.0
    for i in range(n):
        f1[i] -= f0[i]
    d2 = _rms_ratio(f1, scale, 1.0) / h0
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / max(d1, d2)) ** 0.5
    return min(100.0 * h0, h1, interval, max_step)


@_jit
def _newton(rhs, t_new, y_predict, c, psi, inv, scale, tol, prm, y, d, dy, f):
    """Simplified Newton iteration of one BDF step (SciPy's solve_bdf_system).

    Writes the solution into ``y`` and its correction from the prediction into
    ``d``; ``dy`` and ``f`` are scratch. Returns ``(converged, iterations)``;
    iterations -1: the right-hand side failed.
    """
    n = y.shape[0]
    for i in range(n):
        y[i] = y_predict[i]
        d[i] = 0.0
    dy_norm_old = -1.0
    for k in range(_NEWTON_MAXITER):
        if rhs(t_new, y, prm, f):
            return False, -1
        if not _all_finite(f):
            return False, k + 1
        for i in range(n):
            f[i] = c * f[i] - psi[i] - d[i]
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += inv[i, j] * f[j]
            dy[i] = acc
        dy_norm = _rms_ratio(dy, scale, 1.0)
        rate = -1.0
        if dy_norm_old >= 0.0:
            rate = dy_norm / dy_norm_old
            if rate >= 1.0 or rate ** (_NEWTON_MAXITER - k) / (1.0 - rate) * dy_norm > tol:
                return False, k + 1
        for i in range(n):
            y[i] += dy[i]
            d[i] += dy[i]
        if dy_norm == 0.0 or (rate >= 0.0 and rate / (1.0 - rate) * dy_norm < tol):
            return True, k + 1
        dy_norm_old = dy_norm
    return False, _NEWTON_MAXITER


@_jit
def _dense(t, t_step, h, order, D, out):
    """BDF interpolating polynomial at ``t`` into ``out`` (SciPy's BdfDenseOutput)."""
    for i in range(out.shape[0]):
        out[i] = D[0, i]
    p = 1.0
    for j in range(order):
        p *= (t - (t_step - h * j)) / (h * (1 + j))
        for i in range(out.shape[0]):
            out[i] += D[j + 1, i] * p


@_jit
def _predict(D, order, rtol, atol, y_predict, psi, scale):
    """Predicted state, the ``psi`` term of the BDF equation and the error scale."""
    n = D.shape[1]
    for i in range(n):
        y_predict[i] = D[0, i]
        psi[i] = 0.0
    for j in range(1, order + 1):  # along rows: the sums are independent
        g = _GAMMA[j]
        for i in range(n):
            y_predict[i] += D[j, i]
            psi[i] += D[j, i] * g
    for i in range(n):
        psi[i] = psi[i] / _ALPHA[order]
        scale[i] = atol + rtol * abs(y_predict[i])


@_jit
def _update_differences(D, order, d):
    """D^{j+1} y_n = D^j y_n - D^j y_{n-1}, with d = D^{k+1} y_n (SciPy's update)."""
    n = D.shape[1]
    for i in range(n):
        D[order + 2, i] = d[i] - D[order + 1, i]
        D[order + 1, i] = d[i]
    for j in range(order, -1, -1):  # along rows
        for i in range(n):
            D[j, i] += D[j + 1, i]


@_jit
def _order_change(D, order, error_norm, scale):
    """New order and step factor from the error estimates of orders k-1, k, k+1."""
    error_m = np.inf
    error_p = np.inf
    if order > 1:
        error_m = _rms_ratio(D[order], scale, _ERROR_CONST[order - 1])
    if order < _MAX_ORDER:
        error_p = _rms_ratio(D[order + 2], scale, _ERROR_CONST[order + 1])
    best = -1.0
    delta = 0
    for j, e in enumerate((error_m, error_norm, error_p)):
        fj = e ** (-1.0 / (order + j)) if e > 0 else np.inf
        if fj > best:
            best = fj
            delta = j - 1
    return order + delta, best


@_jit
def start(rhs, prm, y0, t_out, rtol, atol, max_step):
    """The work arrays of a run at ``t_out[0]`` (first step size, first Jacobian).

    Returns ``(states, counts, real, ints, D, J, inv, piv, jac_factor, y,
    scratch, w)``: everything :func:`advance` needs to go on (it allocates
    nothing), so a run can stop and resume
    anywhere with the same arithmetic (``real = [t, h_abs, newton_tol]``,
    ``ints = [order, n_equal_steps, have_inv, i_out, failed]``; failed: a
    right-hand side failed already, and :func:`advance` returns status 6).
    """
    n = y0.shape[0]
    states = np.full((t_out.shape[0], n), np.nan)
    for i in range(n):
        states[0, i] = y0[i]
    counts = np.zeros(4, np.int64)
    t = t_out[0]
    y = y0.copy()
    f = np.empty(n)
    jac_factor = np.full(n, _EPS ** 0.5)
    J = np.zeros((n, n))
    scratch = np.empty((_SCRATCH_ROWS + _JAC_ROWS + _MAX_ORDER + 1, n))
    jac_work = scratch[_SCRATCH_ROWS:_SCRATCH_ROWS + _JAC_ROWS]
    failed = rhs(t, y, prm, f) != 0
    h_abs = -1.0 if failed else _initial_step(rhs, t, y, f, t_out[-1], max_step, rtol, atol,
                                              prm)
    failed = h_abs < 0.0
    if not failed:
        nf = _num_jac(rhs, t, y, f, atol, jac_factor, prm, J, jac_work)
        failed = nf < 0
        counts[0] += 2 + nf  # f, the initial-step probe, the Jacobian's
        counts[1] += 1
    D = np.zeros((_MAX_ORDER + 3, n))
    for i in range(n):
        D[0, i] = y[i]
        D[1, i] = f[i] * h_abs
    real = np.array([t, h_abs, max(10.0 * _EPS / rtol, min(0.03, rtol ** 0.5))])
    ints = np.array([1, 0, 0, 1, 1 if failed else 0], np.int64)
    return states, counts, real, ints, D, J, np.empty((n, n)), np.zeros(n, np.int64), \
        jac_factor, y, scratch, np.empty((2, _MAX_ORDER + 1, _MAX_ORDER + 1))


@_jit
def advance(rhs, box, prm, t_out, rtol, atol, max_step, bound, max_nfev, chunk_nfev,
            states, counts, real, ints, D, J, inv, piv, jac_factor, y, scratch, w):
    """Integrate on from the work arrays of :func:`start` for about ``chunk_nfev`` right-hand sides.

    Parameters
    ----------
    rhs, box : compiled functions
        ``rhs(t, y, prm, dy)`` (:data:`RHS_SIGNATURE`) and ``box(y) -> size``
        (:data:`BOX_SIGNATURE`), typically a compiled loop's.
    prm : array
        Passed to ``rhs``.
    t_out : array
        Increasing output times; the run ends at ``t_out[-1]``.
    rtol, atol, max_step : float
        As for ``scipy.integrate.solve_ivp``.
    bound : float
        Stop when ``box(y)`` (the size the loop watches: its position)
        reaches ``bound``.
    max_nfev : int
        Stop (status 4) once this many right-hand sides are spent in all: a
        step size that collapses without reaching the floor would otherwise
        grind on (LSODA's ``mxstep`` in spirit).
    chunk_nfev : int
        Return (status -1) once this many more are spent, to be called again
        with the same arrays: the caller gets control back (Ctrl-C, a wall
        budget, progress) without changing a bit of the result.
    states, counts, real, ints, D, J, inv, piv, jac_factor, y, scratch, w : arrays
        From :func:`start`, updated in place. ``states`` rows past the
        stopping time stay NaN; ``counts``: right-hand sides, Jacobians, Newton-matrix
        inversions (SciPy's LU factorizations), steps.

    Returns
    -------
    int
        -1: not done yet; else a code of :class:`nhcontrol.outcomes.Outcome` (0: reached
        ``t_out[-1]``).
    """
    # the arguments, borrowed for the call (the caller holds them; nhcontrol.fast.views):
    # their rows and views count no references
    states, counts, real, ints = borrowed(states), borrowed(counts), borrowed(real), borrowed(ints)
    D, J, inv, piv = borrowed(D), borrowed(J), borrowed(inv), borrowed(piv)
    jac_factor, y, scratch, w = borrowed(jac_factor), borrowed(y), borrowed(scratch), borrowed(w)
    prm, t_out = borrowed(prm), borrowed(t_out)
    y_predict, psi, scale, y_new, d, dy, f = (scratch[0], scratch[1], scratch[2], scratch[3],
                                              scratch[4], scratch[5], scratch[6])
    jac_work = scratch[_SCRATCH_ROWS:_SCRATCH_ROWS + _JAC_ROWS]
    new_d = scratch[_SCRATCH_ROWS + _JAC_ROWS:]
    n = y.shape[0]
    n_out = t_out.shape[0]
    t_bound = t_out[-1]
    t, h_abs, newton_tol = real[0], real[1], real[2]
    order, n_equal_steps, have_inv, i_out = ints[0], ints[1], ints[2] != 0, ints[3]
    chunk_end = counts[0] + chunk_nfev
    status = 6 if ints[4] else 0
    while i_out < n_out and status == 0:
        if counts[0] > max_nfev:
            status = 4
            break
        if counts[0] >= chunk_end:
            status = -1
            break
        min_step = 10.0 * abs(np.nextafter(t, np.inf) - t)
        if h_abs > max_step:
            # t + h - t rounds a step held at max_step one ulp long on about half
            # the steps: SciPy rescales the differences for that ulp, we need not
            if h_abs > max_step * (1.0 + 4.0 * _EPS):
                _change_d(D, order, max_step / h_abs, w, new_d)
            h_abs = max_step
            n_equal_steps = 0
        elif h_abs < min_step:  # (a NaN step size is not clamped: it is too small below)
            _change_d(D, order, min_step / h_abs, w, new_d)
            h_abs = min_step
            n_equal_steps = 0
        current_jac = False
        too_small = False
        failed = False
        while True:  # until a step is accepted
            if not h_abs >= min_step:  # NaN too: a step that cannot progress
                too_small = True
                break
            t_new = t + h_abs
            if t_new - t_bound > 0:
                t_new = t_bound
                _change_d(D, order, abs(t_new - t) / h_abs, w, new_d)
                n_equal_steps = 0
                have_inv = False
            h = t_new - t
            h_abs = abs(h)
            _predict(D, order, rtol, atol, y_predict, psi, scale)
            c = h / _ALPHA[order]
            converged = False
            n_iter = 0
            while not converged:
                if not have_inv:
                    for i in range(n):
                        for j in range(n):
                            inv[i, j] = (1.0 if i == j else 0.0) - c * J[i, j]
                    _invert(inv, piv)
                    counts[2] += 1
                    have_inv = True
                converged, n_iter = _newton(rhs, t_new, y_predict, c, psi, inv, scale,
                                            newton_tol, prm, y_new, d, dy, f)
                if n_iter < 0:
                    failed = True
                    break
                counts[0] += n_iter
                if not converged:
                    if current_jac:
                        break
                    nf = -1 if rhs(t_new, y_predict, prm, f) else _num_jac(
                        rhs, t_new, y_predict, f, atol, jac_factor, prm, J, jac_work)
                    if nf < 0:
                        failed = True
                        break
                    counts[0] += 1 + nf
                    counts[1] += 1
                    have_inv = False
                    current_jac = True
            if failed:
                break
            if not converged:
                h_abs *= 0.5
                _change_d(D, order, 0.5, w, new_d)
                n_equal_steps = 0
                have_inv = False
                continue
            safety = 0.9 * (2 * _NEWTON_MAXITER + 1) / (2 * _NEWTON_MAXITER + n_iter)
            for i in range(n):
                scale[i] = atol + rtol * abs(y_new[i])
            error_norm = _rms_ratio(d, scale, _ERROR_CONST[order])
            if error_norm <= 1.0:
                break
            factor = max(_MIN_FACTOR, safety * error_norm ** (-1.0 / (order + 1)))
            h_abs *= factor
            _change_d(D, order, factor, w, new_d)
            n_equal_steps = 0
        if failed:
            status = 6
            break
        if too_small:
            status = 1
            break

        counts[3] += 1
        n_equal_steps += 1
        t = t_new
        for i in range(n):
            y[i] = y_new[i]
        _update_differences(D, order, d)
        if n_equal_steps >= order + 1:
            order, best = _order_change(D, order, error_norm, scale)
            factor = min(_MAX_FACTOR, safety * best)
            h_abs *= factor
            _change_d(D, order, factor, w, new_d)
            n_equal_steps = 0
            have_inv = False

        # dense output on the samples of this step (polynomial as rescaled above)
        while i_out < n_out and t_out[i_out] <= t:
            _dense(t_out[i_out], t, h_abs, order, D, states[i_out])
            i_out += 1

        if not _all_finite(y):
            status = 3
            break
        if box(y) >= bound:
            status = 2
            break
    real[0], real[1] = t, h_abs
    ints[0], ints[1], ints[2], ints[3] = order, n_equal_steps, 1 if have_inv else 0, i_out
    ints[4] = 1 if status == 6 else 0
    return status


#: Right-hand sides per call of :func:`advance` (about 10-30 ms): how often a
#: run returns to Python (Ctrl-C, the wall budget, progress).
CHUNK_NFEV = 20_000

_WORK = (types.float64[:, ::1], types.int64[::1], _VEC, types.int64[::1], types.float64[:, ::1],
         types.float64[:, ::1], types.float64[:, ::1], types.int64[::1], _VEC, _VEC,
         types.float64[:, ::1], types.float64[:, :, ::1])
_RHS, _BOX = types.FunctionType(RHS_SIGNATURE), types.FunctionType(BOX_SIGNATURE)
#: ``start(rhs, prm, y0, t_out, rtol, atol, max_step)``.
START_SIGNATURE = types.Tuple(_WORK)(_RHS, _VEC, _VEC, _VEC, types.float64, types.float64,
                                     types.float64)
#: ``advance(rhs, box, prm, t_out, rtol, atol, max_step, bound, max_nfev, chunk_nfev, *work)``.
ADVANCE_SIGNATURE = types.int64(_RHS, _BOX, _VEC, _VEC, types.float64, types.float64,
                                types.float64, types.float64, types.int64, types.int64, *_WORK)


def solve(rhs, box, prm, y0, t_out, rtol, atol, max_step, bound, max_nfev, between=None,
          chunk_nfev=None):
    """Integrate with BDF; the states at the times ``t_out``.

    Parameters
    ----------
    rhs, box, prm, t_out, rtol, atol, max_step, bound, max_nfev
        As for :func:`advance`.
    y0 : array
        Initial state at ``t_out[0]``.
    between : callable, optional
        ``between(t) -> bool``, called in Python between chunks of
        ``chunk_nfev`` right-hand sides with the time reached; True stops
        the run (status 5). Ctrl-C is answered there too (KeyboardInterrupt).
    chunk_nfev : int, optional
        Right-hand sides per chunk (default :data:`CHUNK_NFEV`); the result
        does not depend on it, bit for bit.

    Returns
    -------
    states : array (len(t_out), n)
        Rows past the stopping time are NaN.
    status : int
        A code of :class:`nhcontrol.outcomes.Outcome` (0: reached ``t_out[-1]``).
    t_stop : float
        Time of the last accepted step.
    counts : int array (4,)
        Right-hand-side evaluations, Jacobians, Newton-matrix inversions, steps.
    """
    _compile()
    chunk_nfev = CHUNK_NFEV if chunk_nfev is None else chunk_nfev
    rhs, box = _pointer(rhs, RHS_SIGNATURE), _pointer(box, BOX_SIGNATURE)
    work = start(rhs, prm, y0, t_out, rtol, atol, max_step)
    while True:
        status = advance(rhs, box, prm, t_out, rtol, atol, max_step, bound, max_nfev,
                         chunk_nfev, *work)
        if status >= 0:
            break
        if between is not None and between(float(work[2][0])):
            status = 5
            break
    states, counts, real = work[0], work[1], work[2]
    return states, status, float(real[0]), counts


_POINTERS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _pointer(fn, signature):
    """``fn`` as numba's first-class function with its address looked up once.

    numba looks a dispatcher's address up again on every call that passes it
    (three per run; a 1 ms run took 1.35 ms with the lookups, 0.86 ms without).
    """
    if not isinstance(fn, Dispatcher):
        return fn
    wap = _POINTERS.get(fn)
    if wap is None:
        wap = _POINTERS[fn] = CompileResultWAP(fn.get_compile_result(signature))
    return wap


def _compile() -> None:
    """Compile (or load from the cache) :func:`start` and :func:`advance` for their signatures.

    At first use rather than at import, which keeps ``import nhcontrol``
    fast. Only these signatures, ever: numba then converts any compiled
    ``rhs`` and ``box`` to function pointers instead of compiling a solver per
    loop (a lazy compile for a loop's dispatcher types would also store that
    loop in the cache index, and every later process would recompile it on
    loading the index).
    """
    ahead.wait()  # a helper compiling them ahead (nhcontrol.fast.ahead): then a cache load
    for fn, sig in ((start, START_SIGNATURE), (advance, ADVANCE_SIGNATURE)):
        if not fn.signatures:
            fn.compile(sig)
            fn.disable_compile()


def integrator():
    """:func:`solve`, with its compiled parts ready."""
    _compile()
    return solve


_kernel.on_first_compile(lambda: ahead.compile_ahead((start, advance)))
