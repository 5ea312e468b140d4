"""The discrete-time observers (nhcontrol.blocks.estimators.discrete): the mathematics.

As a script it prints the measured table of ``docs/estimators.md``,
"Discrete-time forms" (a few minutes)::

    python tests/test_discrete_observers.py
"""

import math
import warnings

import control as ct
import numpy as np
import pytest
from scipy.linalg import expm
from scipy.optimize import brentq
from scipy.signal import cont2discrete

from nhcontrol.analysis.digital import block_step
from nhcontrol.blocks.compiled import kernel_vector
from nhcontrol.blocks.estimators import discrete, ehgo, hgo, sta
from nhcontrol.blocks.estimators.common import held_terms
from nhcontrol.blocks.estimators.discrete import discretize
from nhcontrol.blocks.plant import wmr_plant
from nhcontrol.exceptions import ParameterError
from nhcontrol.registry import ESTIMATORS
from nhcontrol.sampled import sampled
from nhcontrol.systems.wmr import WMRParameters, nf_derivative

XHAT0 = (0.02, -0.01, 0.45)  # near the first measured pose: a transient, no huge peaking
FACTORIES = {"hgo": hgo.hgo_estimator, "ehgo": ehgo.ehgo_estimator, "sta": sta.sta_estimator}
#: Each observer's forms, the recommended first: its registry entry's.
METHODS = {kind: tuple(ESTIMATORS[kind].forms) for kind in FACTORIES}
CASES = [(kind, m) for kind in METHODS for m in METHODS[kind]]


def continuous(kind, **settings):
    return FACTORIES[kind](xhat0=XHAT0, **settings)


def inputs(t, fresh=1.0):
    """An open-loop sequence: a pose that moves and turns, smooth torques, and meas_fresh."""
    return np.array([0.5 * math.sin(2 * t) + 0.1 * t, 0.3 * (1 - math.cos(2 * t)), 0.4 + 1.5 * t,
                     0.3 * math.sin(3 * t), 0.2 * math.cos(2 * t), fresh])


def trajectory(block, Ts, t_end, substeps=1):
    """States at k Ts with the inputs held at inputs(k Ts), ``substeps`` block steps a sample."""
    step, p = block.kernels.update, kernel_vector(block, {})
    x, out = np.array(block.initial_state, float), []
    for k in range(round(t_end / Ts)):
        out.append(x)
        u = inputs(k * Ts)
        for j in range(substeps):
            x = np.asarray(step(k * Ts + j * Ts / substeps, x, u, p))
    return np.array(out + [x])


# ------------------------------------------------------- convergence, rk4

@pytest.mark.parametrize("kind, method", CASES)
def test_discrete_form_converges_to_the_continuous_observer_at_its_order(kind, method):
    """Against the continuous observer under the same held inputs (its flow, by 32 RK4
    substeps a sample): first order for euler, zoh and implicit, fourth for rk4.
    Measured over 0.05 s (ratios at Ts = 2e-4 → 1e-4): hgo zoh 2.02, euler 2.05,
    rk4 16.4; ehgo 1.99, 2.08, 16.5; sta implicit 2.09, euler 2.13, rk4 (at 1e-4 →
    5e-5: the smoothed sign of width δ = 1e-4 is resolved only there) 14.5."""
    cont = continuous(kind)
    steps = (1e-4, 5e-5) if (kind, method) == ("sta", "rk4") else (2e-4, 1e-4)
    errs = []
    for Ts in steps:
        got = trajectory(discretize(cont, Ts, method), Ts, 0.05)
        ref = trajectory(discretize(cont, Ts / 32, "rk4"), Ts, 0.05, substeps=32)
        errs.append(np.max(np.abs(got - ref) / np.max(np.abs(ref), axis=0)))
    ratio = errs[0] / errs[1]
    if method == "rk4":
        assert 12 < ratio < 20, errs
    else:
        assert 1.8 < ratio < 2.4, errs
    assert errs[1] < (0.05 if method in ("euler", "implicit") else 1e-3)


def test_exact_step_is_far_more_accurate_than_euler_at_the_same_order():
    """Both first order, but the zoh step's error constant is the slow model's, Euler's the
    fast error poles': at ε = 0.01 and 0.2 ms, 5.9e-5 against 8.7e-2 (largest state error)."""
    cont, Ts = continuous("hgo"), 2e-4
    ref = trajectory(discretize(cont, Ts / 32, "rk4"), Ts, 0.05, substeps=32)
    err = {m: np.max(np.abs(trajectory(discretize(cont, Ts, m), Ts, 0.05) - ref))
           for m in ("zoh", "euler")}
    assert err["zoh"] < err["euler"] / 50


@pytest.mark.parametrize("kind", sorted(METHODS))
def test_rk4_form_is_the_sampled_continuous_block(kind):
    """The "rk4" block equals nhcontrol.sampled.sampled(block, Ts) (one RK4 step, inputs
    held) through python-control, over 150 samples of a transient."""
    cont, Ts = continuous(kind, **({"eps1": 0.0025, "eps2": 0.0025} if kind != "sta" else {})), 1e-3
    t = np.arange(150) * Ts
    u = np.column_stack([inputs(tk) for tk in t])
    got = ct.input_output_response(discretize(cont, Ts, "rk4"), t, u, cont.initial_state)
    ref = ct.input_output_response(sampled(cont, Ts), t, u[:5], cont.initial_state)
    assert np.ptp(ref.states[2]) > 0.5  # a real transient (ω̂ moves)
    scale = np.max(np.abs(ref.states), axis=1, keepdims=True)
    np.testing.assert_allclose(got.states / scale, ref.states / scale, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.outputs, ref.outputs, rtol=1e-12, atol=1e-12)


# ----------------------------------------------- linearization, stability

REST_U = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.0])  # measured pose at the origin, no torque


def jacobians(fn, n, h=1e-8):
    """Central differences of fn(x, u) at the rest origin: ∂/∂x and ∂/∂u (the 5 continuous
    inputs)."""
    def col(i, which):
        x, u = np.zeros(n), REST_U.copy()
        (x if which == "x" else u)[i] += h
        plus = np.asarray(fn(x, u))
        (x if which == "x" else u)[i] -= 2 * h
        return (plus - np.asarray(fn(x, u))) / (2 * h)
    return (np.column_stack([col(i, "x") for i in range(n)]),
            np.column_stack([col(i, "u") for i in range(5)]))


def continuous_jacobians(block):
    return jacobians(lambda x, u: block.updfcn(0.0, x, u[:5], {}), block.nstates)


def discrete_jacobians(block):
    return jacobians(lambda x, u: block.updfcn(0.0, x, u, {}), block.nstates)


@pytest.mark.parametrize("kind, method", [c for c in CASES if c[1] != "implicit"])
def test_block_linearization_is_block_step_of_the_continuous_linearization(kind, method):
    """At rest (an equilibrium, where the model's products of velocities vanish) the discrete
    block's (Φ, Γ) are nhcontrol.analysis.digital.block_step of the continuous block's (A, B)."""
    cont, Ts = continuous(kind), 1e-3
    A, B = continuous_jacobians(cont)
    Phi, Gam = discrete_jacobians(discretize(cont, Ts, method))
    want_phi, want_gam = block_step(A, B, Ts, method)
    np.testing.assert_allclose(Phi, want_phi, rtol=0, atol=2e-6 * np.max(np.abs(want_phi)))
    np.testing.assert_allclose(Gam, want_gam, rtol=0, atol=2e-6 * np.max(np.abs(want_gam)))


def test_implicit_sta_linearization_is_backward_euler():
    """Linearized at rest the implicit STA step is x⁺ = (I − Ts A)⁻¹ (x + Ts B u)."""
    cont, Ts = continuous("sta"), 1e-3
    A, B = continuous_jacobians(cont)
    Phi, Gam = discrete_jacobians(discretize(cont, Ts, "implicit"))
    inv = np.linalg.inv(np.eye(5) - Ts * A)
    np.testing.assert_allclose(Phi, inv, rtol=0, atol=1e-6)
    np.testing.assert_allclose(Gam, inv @ (Ts * B), rtol=0, atol=1e-6)


def error_poles(kind, eps=0.01):
    """The continuous observer's linear error poles, analytically: per channel the roots of
    its polynomial over ε (the STA's s² + k1/√(2δ) s + k2/δ), and −Lη."""
    if kind == "sta":
        g = sta.STA_TRACKING
        polys = [[1, g[f"k{i}1"] / math.sqrt(2 * g["delta"]), g[f"k{i}2"] / g["delta"]]
                 for i in (1, 2)]
        l_eta = g["L_eta"]
    else:
        g = hgo.hgo_gains("tracking", eps) if kind == "hgo" else ehgo.extend_hgo_gains(
            hgo.hgo_gains("tracking", eps))
        n = 2 if kind == "hgo" else 3
        letter = "h" if kind == "hgo" else "a"
        polys = [[1] + [g[f"{letter}{i}{k}"] / eps ** k for k in range(1, n + 1)] for i in (1, 2)]
        l_eta = g["L_eta"]
    return np.concatenate([np.roots(p) for p in polys] + [[-l_eta]])


#: One-step amplification of each method on ż = λ z (z = Ts λ).
AMPLIFICATION = {"euler": lambda z: 1 + z, "rk4": lambda z: 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24,
                 "zoh": np.exp, "implicit": lambda z: 1 / (1 - z)}


def block_eigenvalues(kind, method, Ts, eps=0.01):
    gains = {} if kind == "sta" else {"eps1": eps, "eps2": eps}
    Phi, _ = discrete_jacobians(discretize(continuous(kind, **gains), Ts, method))
    return np.linalg.eigvals(Phi)


def assert_same_spectrum(got, want, tol):
    for w in want:
        assert np.min(np.abs(got - w)) < tol * max(1.0, abs(w)), (w, got)


@pytest.mark.parametrize("kind, method", CASES)
def test_block_eigenvalues_are_the_methods_map_of_the_analytic_error_poles(kind, method):
    """Eigenvalues of the block's Φ at rest = R(Ts λ) for the analytic poles λ: 1 + z, the
    RK4 polynomial, e^z, 1/(1 − z). (ξ̂ at rest is an equilibrium of the model, so the
    model adds no eigenvalue of its own: only the injection's error poles.)"""
    Ts, eps = 1e-3, 0.0025
    lam = error_poles(kind, eps)
    assert_same_spectrum(block_eigenvalues(kind, method, Ts, eps),
                         AMPLIFICATION[method](Ts * lam), 1e-6)


def euler_limit(lam):
    """Forward Euler is stable while |1 + Ts λ| < 1: Ts < 2 |Re λ| / |λ|² for every λ."""
    return float(np.min(2 * np.abs(lam.real) / np.abs(lam) ** 2))


def rk4_limit(lam):
    """The Ts at which |R4(Ts λ)| first reaches 1 along the ray of each λ."""
    def crossing(l):
        def f(ts):
            return abs(AMPLIFICATION["rk4"](ts * l)) - 1
        hi = 1e-6
        while f(hi) < 0:
            hi *= 1.1
        return brentq(f, hi / 1.1, hi, xtol=1e-14)
    return min(crossing(l) for l in lam)


def radius(kind, method, Ts, eps):
    """The spectral radius of the block's channels (the slow η̂ mode, 1 − Ts Lη for Euler,
    left out: it is the radius at small Ts, and stable up to Ts = 2/Lη = 0.4 s)."""
    z = block_eigenvalues(kind, method, Ts, eps)
    l_eta = (sta.STA_TRACKING if kind == "sta" else hgo.HGO_TRACKING)["L_eta"]
    eta = np.argmin(np.abs(z - AMPLIFICATION[method](-Ts * l_eta)))
    return float(np.max(np.abs(np.delete(z, eta))))


def test_hgo_euler_limit_is_h1_eps_over_h2_and_the_exact_step_has_none():
    """The HGO's pairs are complex: |1 + Ts λ| < 1 iff Ts < hi,1 εi / hi,2, so 6ε/11 (channel 2)
    = 1.364 ms at ε = 0.0025; the block's spectral radius crosses 1 there. At Ts = 1 ms Euler
    runs at 73 % of it: channel 1's 1 + Ts λ = 0.6 ± 0.566j (radius 0.82, where the exact map
    has e^{−0.4} = 0.67), channel 2's −0.2 ± 0.566j (a sign flip a sample). The zoh step keeps
    the exact radius at any Ts."""
    eps = 0.0025
    limit = euler_limit(error_poles("hgo", eps))
    assert limit == pytest.approx(6 * eps / 11, rel=1e-12)
    assert (radius("hgo", "euler", 0.995 * limit, eps) < 1
            < radius("hgo", "euler", 1.005 * limit, eps))
    assert radius("hgo", "euler", 1e-3, eps) == pytest.approx(abs(0.6 + 0.4 * math.sqrt(2) * 1j),
                                                              rel=1e-6)
    assert radius("hgo", "zoh", 1e-3, eps) == pytest.approx(math.exp(-0.4), rel=1e-6)
    assert radius("hgo", "zoh", 0.1, eps) < 1e-10


@pytest.mark.parametrize("kind", sorted(METHODS))
def test_rk4_and_euler_limits_of_the_blocks_are_the_analytic_ones(kind):
    """Each block's spectral radius crosses 1 at the analytic limit of its method."""
    eps = 0.0025
    lam = error_poles(kind, eps)
    for method, limit in (("euler", euler_limit(lam)), ("rk4", rk4_limit(lam))):
        assert (radius(kind, method, 0.995 * limit, eps) < 1
                < radius(kind, method, 1.005 * limit, eps))
    recommended = METHODS[kind][0]
    assert radius(kind, recommended, 20 * rk4_limit(lam), eps) < 1


def test_sta_euler_at_1ms_is_at_its_limit_and_implicit_is_not():
    """The STA's poles at e = 0: −119 ± 203j (channel 1), −474 ± 809j (channel 2). Euler's
    limit is 1.08 ms, and at 1 ms its radius is 0.965 (channel 2); the implicit step's
    1/|1 − Ts λ| is 0.88 (channel 1; the exact e^{Ts Re λ} = 0.89) and 0.59 (channel 2)."""
    lam = error_poles("sta")
    assert euler_limit(lam) == pytest.approx(1.078e-3, rel=2e-3)
    assert radius("sta", "euler", 1e-3, None) == pytest.approx(0.965, abs=2e-3)
    assert radius("sta", "implicit", 1e-3, None) == pytest.approx(0.880, abs=2e-3)
    assert radius("sta", "implicit", 1.0, None) < 0.01


# ------------------------------------------------------------ the STA solve

@pytest.mark.parametrize("target", [3e-9, -2e-5, 1e-4, -7e-3, 0.4, -5.0])
@pytest.mark.parametrize("a, b", [(0.0134, 8.8e-5), (0.134, 8.8e-3), (1.3, 0.88)])
def test_implicit_sta_equation_is_solved_to_rounding(target, a, b):
    """e + a φ1(e) + b φ2(e) = target: the residual is at rounding and the root has the
    target's sign and a smaller size (the left side is odd and increasing)."""
    delta = 1e-4
    e = sta.sta_implicit_error(target, a, b, delta)
    r, s = sta.sta_smooth(e, delta)
    assert abs(e + a * r + b * s - target) < 1e-14 * (abs(target) + a * math.sqrt(delta) + b)
    assert 0 < e / target <= 1


def test_implicit_sta_converges_from_a_large_error_at_five_times_eulers_limit():
    """Nonlinear, not linearized: the robot at rest at the origin, the estimate 0.3 m and
    0.5 rad off, Ts = 5 ms. The implicit step settles on the measurement (the error
    decays at the backward-Euler rates); forward Euler, 4.6× over its limit, does not:
    the bounded injection keeps it from diverging, in a limit cycle (it chatters)."""
    Ts, x0 = 5e-3, hgo.hgo_initial_state((0.3, -0.2, 0.5))
    final = {}
    for method in ("implicit", "euler"):
        blk, x = discretize(continuous("sta"), Ts, method), x0
        for k in range(400):
            x = blk.updfcn(k * Ts, x, REST_U, {})
        final[method] = np.max(np.abs(x))
    assert final["implicit"] < 1e-4
    assert final["euler"] > 1e-3


# ------------------------------------------------------- the zoh maps

#: (gain names, chain order, the chain kernel of the zoh update) of the two HGOs.
ZOH = {"hgo": (hgo.HGO_GAIN_NAMES, 2, hgo.zoh_chain2), "ehgo": (ehgo.EHGO_GAIN_NAMES, 3,
                                                               ehgo.zoh_chain3)}
ZOH_SETTINGS = [(0.01, 1e-3), (0.0025, 1e-3), (0.02, 5e-3)]


def observer_ab(kind, gains):
    """The observer's linear part, written out from Eq. 72 (and its extension): ż = A z + B w,
    z the block's states, w = (ζ, y1, y2, q, f1, f2) the held terms (measurements, then the
    nominal model's η̇ term q and ξ̇i,2 terms fi), so that f(z, u) = A z + B w(z, u)."""
    names, d, _ = ZOH[kind]
    g = dict(zip(names, gains))
    n = 1 + 2 * d
    A, B = np.zeros((n, n)), np.zeros((n, 6))
    A[0, 0], B[0, 0], B[0, 3] = -g["L_eta"], g["L_eta"], 1.0
    letter = "h" if kind == "hgo" else "a"
    for i in (1, 2):
        eps = g[f"eps{i}"]
        rows = [2 * i - 1, 2 * i] + ([4 + i] if d == 3 else [])  # ξ̂i1, ξ̂i2 [, σ̂i]
        A[rows[0], rows[1]] = 1.0
        if d == 3:
            A[rows[1], rows[2]] = 1.0
        B[rows[1], 3 + i] = 1.0
        for k, r in enumerate(rows):
            lk = g[f"{letter}{i}{k + 1}"] / eps ** (k + 1)
            A[r, rows[0]] -= lk
            B[r, i] += lk
    return A, B


def held(kind, x, u, p):
    ng = len(ZOH[kind][0])
    zeta, y2, q, f1, f2 = held_terms(x, u, p[ng:ng + 5])
    return np.array([zeta, u[2], y2, q, f1, f2])


@pytest.mark.parametrize("kind", ZOH)
def test_the_written_out_linear_part_is_the_continuous_observer(kind):
    """f(z, u) = A z + B w(z, u) at random points: observer_ab is the observer the blocks run
    (so the next tests compare the zoh form with the continuous observer itself)."""
    rng = np.random.default_rng(7)
    for eps, _ in ZOH_SETTINGS:
        cont = continuous(kind, eps1=eps, eps2=1.3 * eps)
        p = kernel_vector(cont, {})
        A, B = observer_ab(kind, p[:len(ZOH[kind][0])])
        for _ in range(3):
            x, u = rng.normal(size=cont.nstates), rng.normal(size=5)
            np.testing.assert_allclose(cont.dynamics(0.0, x, u), A @ x + B @ held(kind, x, u, p),
                                       rtol=1e-13, atol=1e-13 * np.abs(A).max())


@pytest.mark.parametrize("kind", ZOH)
@pytest.mark.parametrize("fresh", [1.0, 0.0])
def test_zoh_step_is_cont2discrete_of_the_observers_linear_part(kind, fresh):
    """The block's update kernel is x⁺ = Ad x + Bd w with (Ad, Bd) scipy's cont2discrete(A, B,
    Ts, 'zoh') of the observer's linear part (its injection gains zeroed when meas_fresh = 0),
    i.e. expm([[A, B], [0, 0]] Ts); a wrong coefficient layout or gain power fails it."""
    rng = np.random.default_rng(3)
    names = ZOH[kind][0]
    for eps, Ts in ZOH_SETTINGS:
        cont = continuous(kind, eps1=eps, eps2=0.7 * eps)
        blk = discretize(cont, Ts, "zoh")
        p, q = kernel_vector(blk, {}), kernel_vector(cont, {})
        gains = np.array(q[:len(names)])
        if not fresh:
            gains[[k for k, n in enumerate(names) if not n.startswith("eps")]] = 0.0
        A, B = observer_ab(kind, gains)
        Ad, Bd, *_ = cont2discrete((A, B, np.eye(len(A)), 0), Ts, method="zoh")
        Z = np.zeros((len(A) + 6,) * 2)
        Z[:len(A), :len(A)], Z[:len(A), len(A):] = A, B
        np.testing.assert_allclose(expm(Z * Ts)[:len(A)], np.hstack([Ad, Bd]), rtol=1e-12,
                                   atol=1e-15)
        for _ in range(3):
            x, u = rng.normal(size=cont.nstates), np.append(rng.normal(size=5), fresh)
            want = Ad @ x + Bd @ held(kind, x, u, p)
            got = np.asarray(blk.kernels.update(0.0, x, u, p))
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())


@pytest.mark.parametrize("kind", ZOH)
def test_sampled_linear_part_on_a_constant_input_is_the_exact_continuous_solution(kind):
    """With the held terms w constant, the zoh form's maps (the block's coefficients, through
    its chain kernels) iterated k times are the continuous observer's exact solution at k Ts,
    z(t) = z* + V e^{Λt} V⁻¹ (z0 − z*), z* = −A⁻¹ B w (eigendecomposition, no expm), to
    1e-12 in the scaled states εi^(k-1) ξ̂i,k (σ̂i itself is O(1/ε²) sensitive to rounding)."""
    names, d, chain = ZOH[kind]
    rng = np.random.default_rng(11)
    for eps, Ts in ZOH_SETTINGS:
        cont = continuous(kind, eps1=eps, eps2=0.7 * eps)
        p = kernel_vector(discretize(cont, Ts, "zoh"), {})
        ncont = len(kernel_vector(cont, {}))
        o = 2 * ncont + 1  # the correcting set (hgo.py's layout)
        A, B = observer_ab(kind, p[:len(names)])
        w = rng.normal(size=6)
        z0 = rng.normal(size=len(A))
        chans = [[1, 2] + ([5] if d == 3 else []), [3, 4] + ([6] if d == 3 else [])]
        # in the scaled states ε^(k-1) ξ̂i,k every entry of A is O(1/ε): V is well conditioned
        scale = np.ones(len(A))
        for i, rows in enumerate(chans):
            scale[rows] = p[len(names) - 3 + i] ** np.arange(d)
        lam, V = np.linalg.eig(scale[:, None] * A / scale)
        star = -np.linalg.solve(A, B @ w)
        c = np.linalg.solve(V, scale * (z0 - star))
        width = d * d + 2 * d
        z = z0.copy()
        for k in range(1, 41):
            new = np.empty_like(z)
            new[0] = p[o] * z[0] + p[o + 1] * w[0] + p[o + 2] * w[3]
            for i, rows in enumerate(chans):
                new[rows] = chain(p, o + 3 + i * width, *z[rows], w[1 + i], w[4 + i])
            z = new
            exact = scale * star + (V @ (np.exp(lam * k * Ts) * c)).real  # scaled
            np.testing.assert_allclose(scale * z, exact, rtol=1e-12,
                                       atol=1e-12 * np.abs(exact).max())


# ------------------------------------------------------------ prediction

@pytest.mark.parametrize("kind, method", CASES)
def test_without_a_fresh_measurement_the_block_predicts_with_its_model(kind, method):
    """meas_fresh = 0: the step ignores the measured pose and is the nominal model alone
    (σ̂ held): ξ̂i,1⁺ = ξ̂i,1 + Ts ξ̂i,2 + Ts² fi/2 exactly (zoh), Euler's and RK4's
    steps of the model, and the implicit form's symplectic Euler."""
    cont, Ts = continuous(kind), 1e-3
    blk = discretize(cont, Ts, method)
    x = np.array(cont.initial_state, float) + np.linspace(0.1, 0.7, cont.nstates)
    u = inputs(0.3, fresh=0.0)
    got = np.asarray(blk.updfcn(0.3, x, u, {}))
    moved = u.copy()
    moved[:3] += (0.5, -0.2, 0.3)
    np.testing.assert_array_equal(blk.updfcn(0.3, x, moved, {}), got)
    p0 = WMRParameters().array

    def model(z):
        m = np.array(nf_derivative(z, u[3], u[4], p0))
        if kind == "ehgo":
            m = np.concatenate([m + [0, 0, z[5], 0, z[6]], [0.0, 0.0]])
        return m

    if method == "euler":
        want = x + Ts * model(x)
    elif method == "rk4":
        k1 = model(x)
        k2 = model(x + Ts / 2 * k1)
        k3 = model(x + Ts / 2 * k2)
        k4 = model(x + Ts * k3)
        want = x + Ts / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    else:
        f = model(x)
        want = x.copy()
        want[0] += Ts * f[0]
        for i1, i2 in ((1, 2), (3, 4)):
            want[i2] = x[i2] + Ts * f[i2]
            want[i1] = x[i1] + Ts * x[i2] + Ts**2 * f[i2] * (0.5 if method == "zoh" else 1.0)
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13)


# ------------------------------------------------------------ the block

def test_params_override_recomputes_the_exact_maps_and_is_checked():
    """params={"hgo_eps2": …} gives the block built with that ε (the zoh coefficients
    recomputed); a bad override is the continuous block's ParameterError."""
    Ts, x = 1e-3, np.array(continuous("hgo").initial_state)
    u = inputs(0.0)
    base = discretize(continuous("hgo"), Ts, "zoh")
    direct = discretize(continuous("hgo", eps2=0.005), Ts, "zoh")
    np.testing.assert_array_equal(base.updfcn(0.0, x, u, {"hgo_eps2": 0.005}),
                                  direct.updfcn(0.0, x, u, {}))
    assert not np.array_equal(base.updfcn(0.0, x, u, {}), direct.updfcn(0.0, x, u, {}))
    with pytest.raises(ParameterError, match="eps2"):
        base.updfcn(0.0, x, u, {"hgo_eps2": -1.0})


def test_block_signals_and_bad_settings():
    blk = hgo.hgo_discrete(1e-3)
    assert blk.dt == 1e-3 and blk.discretization == "zoh"
    assert blk.input_labels == list(discrete.DISCRETE_INPUTS)
    assert blk.input_labels[-1] == "meas_fresh"
    assert blk.output_labels == ["x_hat", "y_hat", "theta_hat", "v_hat", "omega_hat"]
    assert sta.sta_discrete(1e-3).discretization == "implicit"
    assert ehgo.ehgo_discrete(1e-3, "auto").discretization == "zoh"
    with pytest.raises(ValueError, match="unknown discretization 'implicit' for the hgo "
                                         "estimator; choose one of zoh, rk4, euler"):
        hgo.hgo_discrete(1e-3, "implicit")
    with pytest.raises(ValueError, match="unknown discretization 'zoh' for the sta"):
        discretize(continuous("sta"), 1e-3, "zoh")  # the registered owner found by its kernel
    with pytest.raises(ValueError, match="Ts must be > 0, got -0.001"):
        sta.sta_discrete(-1e-3)
    with pytest.raises(ValueError, match="Ts must be a finite number, got nan"):
        sta.sta_discrete(float("nan"))
    with pytest.raises(ValueError, match="is discrete already"):
        discretize(sampled(continuous("hgo"), 1e-3), 1e-3)
    with pytest.raises(ValueError, match="'plant' is the block of no registered estimator with "
                                         "discrete forms.*pass forms="):
        discretize(wmr_plant(), 1e-3)


def test_registry_hook_builds_the_loops_discrete_estimator():
    from nhcontrol.spec import resolve
    spec = resolve("circle", estimator="ehgo", eps=0.0025, sample_time=1e-3)
    blk = discrete.form_of(ESTIMATORS["ehgo"])(spec, 1e-3, "auto")
    assert blk.dt == 1e-3 and blk.discretization == "zoh" and blk.nstates == 7
    assert blk.params["ehgo_eps1"] == 0.0025
    assert discrete.form_of(ESTIMATORS["state"]) is None
    assert all(discrete.form_of(ESTIMATORS[k]) is discrete.discrete_form for k in METHODS)
    assert METHODS == {"hgo": ("zoh", "rk4", "euler"), "ehgo": ("zoh", "rk4", "euler"),
                       "sta": ("implicit", "rk4", "euler")}


# ------------------------------------------------------------ closed loop

def closed_loop_run(kind, method, Ts=1e-3, eps=0.0025, t_final=8.0, dropout=0.0, late=2.0):
    """The circle's loop sampled at Ts with the discrete observer swapped in (the pose
    sensor's meas_fresh wired to it; ``method="stale"``: the continuous observer stepped by
    RK4, which reads the held last measurement through a dropout). Over the last ``late``
    seconds: ``error``, max
    position error [m]; ``layer``, max |si|/μi (< 1: settled inside the boundary layers);
    ``chatter``, max |Δτr| from sample to sample [N m]; inf when the run diverged."""
    from nhcontrol.blocks.sensors import pose_sensor
    from nhcontrol.loop import closed_loop
    from nhcontrol.simulate import blocks_of
    from nhcontrol.spec import initial_state, resolve
    spec = resolve("circle", estimator=kind, eps=None if kind == "sta" else eps,
                   sample_time=Ts, t_final=t_final)
    blocks = {k: sampled(b, Ts) for k, b in blocks_of(spec).items()}
    blocks["estimator"] = (sampled(spec.estimator.build(spec), Ts) if method == "stale" else
                           discrete.discrete_form(spec, Ts, method))
    blocks["sensor"] = pose_sensor(Ts, dropout=dropout, t_final=t_final, pose0=spec.xhat0)
    loop = closed_loop(**blocks)
    x0 = initial_state(loop, plant=spec.system.initial_state(spec.x0, spec.true))
    diverged = dict(error=math.inf, layer=math.inf, chatter=math.inf)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            resp = ct.input_output_response(loop, np.arange(round(t_final / Ts) + 1) * Ts, 0, x0)
        except (RuntimeError, ValueError, OverflowError):  # NaN: the static solve fails
            return diverged
    sig = {k: v[-round(late / Ts):] for k, v in zip(resp.output_labels, resp.outputs)}
    if not all(np.all(np.isfinite(v)) for v in sig.values()):
        return diverged
    g = spec.gains
    return dict(error=float(np.max(np.hypot(sig["x"] - sig["x_ref"], sig["y"] - sig["y_ref"]))),
                layer=float(max(np.max(np.abs(sig["s1"])) / g.mu1,
                                np.max(np.abs(sig["s2"])) / g.mu2)),
                chatter=float(np.max(np.abs(np.diff(sig["tau_r"])))))


@pytest.mark.slow
def test_closed_loop_euler_fails_where_the_exact_step_tracks():
    """The circle at ε = 0.0025, Ts = 1 ms, over Euler's 0.83 ms limit of the linearized loop:
    the zoh HGO settles inside the boundary layers (|s|/μ 0.52, as the RK4 one), the Euler
    HGO chatters at their edge (|s|/μ 3.2, torque jumps of 21 N m a sample)."""
    zoh, euler = (closed_loop_run("hgo", m) for m in ("zoh", "euler"))
    assert zoh["layer"] < 1 < euler["layer"]
    assert euler["chatter"] > 100 * zoh["chatter"]


@pytest.mark.slow
def test_closed_loop_extended_hgo_needs_the_exact_step_at_1ms():
    """The extended HGO at ε = 0.0025, Ts = 1 ms: the RK4 step (what a sampled loop does
    today; 0.91 ms limit of the linearized loop) diverges, the zoh step settles."""
    assert math.isinf(closed_loop_run("ehgo", "rk4")["error"])
    assert closed_loop_run("ehgo", "zoh")["layer"] < 1


@pytest.mark.slow
def test_closed_loop_prediction_through_dropouts_needs_the_disturbance_estimate():
    """30 % of the pose samples lost, ε = 0.0025, Ts = 1 ms: the extended HGO predicts over
    them with σ̂ held and stays inside the boundary layers (|s|/μ 0.58); the HGO's model
    alone drifts by Ts σ (σ ≈ 50 m/s² on the circle) a lost sample and leaves them (6.6)."""
    assert closed_loop_run("ehgo", "zoh", dropout=0.3, t_final=6.0)["layer"] < 1
    assert closed_loop_run("hgo", "zoh", dropout=0.3, t_final=6.0)["layer"] > 2


def table():
    """The measured table of docs/estimators.md (observer alone, linearized loop, closed loop)."""
    from dataclasses import replace

    from nhcontrol.analysis.digital import max_sample_time, split_loop
    from nhcontrol.analysis.loops import AnalysisConfig, analysis_loop, operating_point
    print("largest stable Ts [ms]: observer alone (analytic) | linearized loop (analysis.digital)")
    for kind in METHODS:
        for eps in ((None,) if kind == "sta" else (0.01, 0.0025)):
            lam = error_poles(kind, eps or 0.01)
            cfg = AnalysisConfig("tracking", kind)
            cfg = replace(cfg, eps=eps) if eps else cfg
            parts = split_loop(cfg, operating_point(analysis_loop(cfg), cfg).states)
            loop = {m: max_sample_time(parts, m)["max_sample_time"]
                    for m in ("euler", "rk4", "zoh")}
            print(f"{kind:5s} eps={eps}: euler {1e3 * euler_limit(lam):.3g} | "
                  f"{1e3 * loop['euler']:.3g};"
                  f" rk4 {1e3 * rk4_limit(lam):.3g} | {1e3 * loop['rk4']:.3g};"
                  f" {METHODS[kind][0]} inf | {1e3 * loop['zoh']:.3g} (exact linearized)")
    print("closed loop, circle, eps = 0.0025, Ts = 1 ms, over 6-8 s: max position error [m], "
          "max |s|/mu, max |d tau_r| [N m]")
    for kind in METHODS:
        for m in METHODS[kind]:
            r = closed_loop_run(kind, m)
            print(f"{kind:5s} {m:8s} error {r['error']:.3g}  |s|/mu {r['layer']:.3g}  "
                  f"chatter {r['chatter']:.3g}", flush=True)


if __name__ == "__main__":
    table()
