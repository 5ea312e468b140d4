"""The integrator on its own: SciPy's BDF, step for step, on problems it knows nothing of."""

import numpy as np
import pytest
from numba import njit
from scipy.integrate import solve_ivp

from nhcontrol.fast.bdf import integrator
from nhcontrol.fast.compile import compile_ode
from nhcontrol.outcomes import Outcome, outcome


@njit
def van_der_pol(t, y, prm):
    out = np.empty(2)
    out[0] = y[1]
    out[1] = prm[0] * (1.0 - y[0] * y[0]) * y[1] - y[0]
    return out


@njit
def robertson(t, y, prm):  # the classic stiff chemistry problem
    out = np.empty(3)
    out[0] = -0.04 * y[0] + 1e4 * y[1] * y[2]
    out[1] = 0.04 * y[0] - 1e4 * y[1] * y[2] - 3e7 * y[1] * y[1]
    out[2] = 3e7 * y[1] * y[1]
    return out


def _solve(fun, prm, y0, t, rtol=1e-6, atol=1e-8, max_step=np.inf, budget=10**9):
    m = compile_ode(fun).module
    return integrator()(m.rhs, m.box, np.asarray(prm, float), np.asarray(y0, float),
                        np.asarray(t, float), rtol, atol, max_step, 1e300, budget)


@pytest.mark.parametrize("fun, prm, y0, t_end, max_step", [
    (van_der_pol, [10.0], [2.0, 0.0], 3.0, 0.1),
    (van_der_pol, [1000.0], [2.0, 0.0], 100.0, np.inf),
    (robertson, [0.0], [1.0, 0.0, 0.0], 40.0, np.inf)])
def test_same_steps_and_solution_as_scipy(fun, prm, y0, t_end, max_step):
    t = np.linspace(0.0, t_end, 21)
    states, status, t_stop, counts = _solve(fun, prm, y0, t, max_step=max_step)
    ref = solve_ivp(lambda s, y: fun(s, y, np.asarray(prm, float)), (0.0, t_end), y0,
                    method="BDF", rtol=1e-6, atol=1e-8, max_step=max_step, t_eval=t)
    assert status == 0 and t_stop == t_end
    assert (counts[1], counts[2]) == (ref.njev, ref.nlu)  # Jacobians, LU factorizations
    np.testing.assert_allclose(states, ref.y.T, rtol=1e-9, atol=1e-12)


def test_work_budget_stops_a_run_and_says_so():
    t = np.linspace(0.0, 100.0, 11)
    full = _solve(van_der_pol, [1000.0], [2.0, 0.0], t)[3][0]  # 155 right-hand sides
    states, status, t_stop, counts = _solve(van_der_pol, [1000.0], [2.0, 0.0], t,
                                            budget=full // 3)
    assert outcome(status) is Outcome.WORK_SPENT
    assert full // 3 < counts[0] < full // 3 + 10 and 0 < t_stop < 100
    assert np.isnan(states[-1]).all()
