"""Delay margins and the largest stable sample time of the circle's error loop.

Two questions a digital implementation asks of the continuous design:

* **How much loop delay does it tolerate?** The loop broken at the wheel
  torques (:func:`~nhcontrol.analysis.loops.analysis_loop` with
  ``brk="torque"``), linearized at the operating point as
  :func:`~nhcontrol.analysis.report.break_margins` does, gives L = −G. Per
  loop (one wheel's channel broken, the other closed inside the loop) and for
  a common delay on both wheels, :func:`delay_margin` finds the smallest
  delay that puts closed-loop poles on the imaginary axis. Two independent
  checks: the linear loop closed through a Padé approximant of the delay
  (:func:`pade_delay_check`), and the *nonlinear* broken loop re-closed
  through a pure delay and integrated by the method of steps
  (:func:`nonlinear_delay_check`).
* **How slowly may it be sampled?** The loop's plant and its
  estimator/controller are linearized separately (:func:`split_loop`), the
  plant discretized with a zero-order hold, the estimator the way the
  sampled-data loop integrates it (:mod:`nhcontrol.sampled`: RK4 with its
  inputs held), or by forward Euler or exactly, for comparison
  (:func:`discrete_closed_loop`). :func:`max_sample_time` bisects the
  spectral radius; :func:`sampled_run_check` runs
  ``nhcontrol.simulate(..., sample_time=Ts)`` on either side.

Timing of the sampled loop (python-control's discrete convention, as in
:mod:`nhcontrol.sampled`): at t_k the sensor reads the pose, the controller
computes τ_k from the estimate x̂_k (no computation delay), τ_k is held over
[t_k, t_k + Ts) on the plant *and* on the estimator's torque input, and the
estimator integrates with the pose sample held.

:func:`delay_margins` and :func:`sample_time_margins` return JSON-ready
dicts (``analysis.json``'s ``delay_margin`` and ``max_sample_time``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import replace

import control as ct
import numpy as np
from scipy.optimize import brentq

from .loops import AnalysisConfig, analysis_estimators, analysis_loop, linearize, operating_point
from .margins import frequency_grid

__all__ = ["delay_margin", "delayed_loop_poles", "pade_delay_check", "delayed_response",
           "nonlinear_delay_check", "delay_margins", "split_loop", "block_step",
           "discrete_closed_loop", "max_sample_time", "sampled_run_check",
           "sample_time_margins", "sample_time_table", "DISCRETIZATIONS"]

#: How the estimator's linear block is stepped over one sample (inputs held):
#: name -> Taylor order of the one-step map (None: exact, the matrix exponential).
DISCRETIZATIONS = {"zoh": None, "rk4": 4, "euler": 1}
_TWO_PI = 2.0 * math.pi


def _plant_states(loop) -> int:
    """How many of the loop's states are the plant's (they come first: ``plant_*``)."""
    return sum(1 for label in loop.state_labels if label.startswith("plant_"))


# ------------------------------------------------------------ delay margins

def _eigs_on_grid(L: ct.StateSpace, omega: np.ndarray) -> np.ndarray:
    """Eigenvalues of L(jω) for each ω: shape (len(omega), n)."""
    n = L.ninputs
    resp = np.asarray(L(1j * np.asarray(omega, float))).reshape(n, n, -1)
    return np.linalg.eigvals(np.moveaxis(resp, -1, 0))


def _unit_gap(L, w):
    """Π(|λ_i(L(jω))| − 1): changes sign where an eigenvalue crosses the unit circle."""
    return float(np.prod(np.abs(_eigs_on_grid(L, [w])[0]) - 1.0))


def delay_margin(L: ct.StateSpace, omega: np.ndarray | None = None) -> dict:
    """Delay margin of a loop transfer function: the same delay in every channel.

    A SISO loop L loses stability at the smallest delay τ that rotates a
    gain crossover ω_c onto −1:

    .. math::

        \\tau_{\\max} = \\min_{\\omega_c:\\,|L(j\\omega_c)| = 1}
            \\frac{\\mathrm{PM}(\\omega_c)}{\\omega_c}, \\qquad
        \\mathrm{PM}(\\omega_c) = \\left(\\angle L(j\\omega_c) - \\pi\\right) \\bmod 2\\pi .

    A square MIMO loop with a common delay e^{−sτ} I loses stability where
    det(I + L(jω) e^{−jωτ}) = 0, i.e. where an eigenvalue λ_i(jω) of L(jω)
    equals −e^{jωτ}: it has unit modulus, and

    .. math::

        \\tau_{\\max} = \\min_{i,\\,\\omega_c:\\,|\\lambda_i(j\\omega_c)| = 1}
            \\frac{\\left(\\angle \\lambda_i(j\\omega_c) - \\pi\\right) \\bmod 2\\pi}{\\omega_c}

    (for n = 1 this is the SISO formula). Crossings are located on the grid
    by the sign of Π_i(|λ_i| − 1) (no eigenvalue tracking needed) and refined
    by Brent's method in log ω.

    Parameters
    ----------
    L : control.StateSpace
        Loop transfer function, negative-feedback convention (L = −G of a
        broken loop G, as in :mod:`nhcontrol.analysis.margins`); the
        nominal closed loop must be stable.
    omega : array, optional
        Frequency grid [rad/s] (default
        :func:`~nhcontrol.analysis.margins.frequency_grid`).

    Returns
    -------
    dict
        ``delay_margin`` [s] (inf: no crossover), ``w_crossover`` [rad/s]
        and ``phase_margin_deg`` of the critical crossover, and
        ``crossovers``: every crossover as ``{"w", "phase_margin_deg",
        "delay"}``.
    """
    omega = frequency_grid() if omega is None else np.asarray(omega, float)
    gap = np.prod(np.abs(_eigs_on_grid(L, omega)) - 1.0, axis=1)
    crossings = []
    for k in np.flatnonzero(np.sign(gap[:-1]) * np.sign(gap[1:]) < 0):
        lw = brentq(lambda v: _unit_gap(L, math.exp(v)), math.log(omega[k]),
                    math.log(omega[k + 1]), xtol=1e-13)
        w = math.exp(lw)
        lam = _eigs_on_grid(L, [w])[0]
        lam = lam[np.argmin(np.abs(np.abs(lam) - 1.0))]
        pm = (np.angle(lam) - math.pi) % _TWO_PI
        crossings.append({"w": w, "phase_margin_deg": math.degrees(pm), "delay": pm / w})
    if not crossings:
        return {"delay_margin": math.inf, "w_crossover": None, "phase_margin_deg": None,
                "crossovers": []}
    worst = min(crossings, key=lambda c: c["delay"])
    return {"delay_margin": worst["delay"], "w_crossover": worst["w"],
            "phase_margin_deg": worst["phase_margin_deg"], "crossovers": crossings}


def delayed_loop_poles(G: ct.StateSpace, tau: float, order: int = 10) -> np.ndarray:
    """Poles of the broken loop ``G`` closed by w = e^{−sτ} y in every channel.

    The delay is the Padé approximant of ``order`` (``control.pade``), one per
    channel; the loop closes with unit positive feedback, as the physical
    loop does (w = y).
    """
    num, den = ct.pade(float(tau), int(order))
    pade = ct.ss(ct.tf(num, den))
    delays = ct.append(*[pade] * G.ninputs) if G.ninputs > 1 else pade
    return np.linalg.eigvals(ct.feedback(G, delays, sign=1).A)


def pade_delay_check(G: ct.StateSpace, margin: float, rel: float = 0.05,
                     order: int = 10) -> dict:
    """The linear loop with delay margin × (1 ∓ ``rel``): Hurwitz inside, not outside.

    Returns
    -------
    dict
        ``delay_inside``, ``max_real_inside``, ``delay_outside``,
        ``max_real_outside``, ``pade_order`` and ``consistent`` (None when
        the margin is not finite).
    """
    if not (math.isfinite(margin) and margin > 0):
        return {"consistent": None}
    top = {side: float(np.max(delayed_loop_poles(G, margin * f, order).real))
           for side, f in (("inside", 1 - rel), ("outside", 1 + rel))}
    return {"delay_inside": margin * (1 - rel), "max_real_inside": top["inside"],
            "delay_outside": margin * (1 + rel), "max_real_outside": top["outside"],
            "pade_order": int(order), "consistent": bool(top["inside"] < 0 <= top["outside"])}


def _ordered_evaluator(sys: ct.InterconnectedSystem):
    """f(x, w) -> (ẋ, y) of a time-invariant interconnection, one ordered sweep per call.

    python-control resolves the signals by up to n + 1 Jacobi sweeps over all
    blocks; with the blocks taken in dependency order (sources first) one
    Gauss-Seidel sweep gives the same signals when no block's output reads a
    signal computed later (the estimators' outputs do not read the torque).
    Everything is evaluated at t = 0 and the source blocks (the reference)
    once: the error loop is time-invariant
    (:func:`~nhcontrol.analysis.frames.time_invariance_residual`).
    :func:`delayed_response` checks the result against python-control's
    ``dynamics``/``output`` before it trusts it.
    """
    blocks = list(sys.syslist)
    offsets, s = [], [0, 0, 0]  # state, input, output offsets per block
    for b in blocks:
        offsets.append(tuple(s))
        s = [s[0] + b.nstates, s[1] + b.ninputs, s[2] + b.noutputs]
    sources = [k for k, b in enumerate(blocks) if b.ninputs == 0 and b.nstates == 0]
    rest = [k for k in range(len(blocks)) if k not in sources]
    M, In, Out = sys.connect_map, sys.input_map, sys.output_map
    y_src = np.zeros(s[2])
    for k in sources:
        y_src[offsets[k][2]:offsets[k][2] + blocks[k].noutputs] = blocks[k]._out(
            0.0, np.zeros(0), np.zeros(0))

    def f(x, w):
        y = y_src.copy()
        u = In @ w
        for k in rest:
            b, (xs, us, ys) = blocks[k], offsets[k]
            u_k = M[us:us + b.ninputs] @ y + u[us:us + b.ninputs]
            y[ys:ys + b.noutputs] = b._out(0.0, x[xs:xs + b.nstates], u_k)
        u = M @ y + u
        dx = [b._rhs(0.0, x[xs:xs + b.nstates], u[us:us + b.ninputs])
              for b, (xs, us, _) in zip(blocks, offsets) if b.nstates]
        return np.concatenate(dx), Out @ np.concatenate([y, u])  # Out reads [outputs; inputs]

    return f


def _exact_evaluator(sys):
    return lambda x, w: (sys.dynamics(0.0, x, w), sys.output(0.0, x, w))


def delayed_response(broken: ct.InterconnectedSystem, x0: np.ndarray, tau: float,
                     t_final: float, h: float, y_past: np.ndarray | None = None):
    """The broken loop re-closed through a pure delay, w(t) = y(t − τ), by RK4.

    Method of steps: fixed RK4 steps of size ``h`` (≤ τ, so every delayed
    value is already known), the returned signal y stored at every step and
    linearly interpolated at the stage times t + {0, h/2, h} − τ. The broken
    loop's returned signal must not depend on the break input w (the
    torques' do not: see :func:`~nhcontrol.analysis.loops.rescaled_loop`),
    and the loop must be time-invariant (the circle's error loop is).

    Parameters
    ----------
    broken : control.InterconnectedSystem
        A loop of :func:`~nhcontrol.analysis.loops.analysis_loop` broken at
        the torques (any channels).
    x0 : array
        Initial state.
    tau : float
        Delay [s], > 0.
    t_final, h : float
        Horizon and step [s].
    y_past : array, optional
        The returned signal before t = 0 (default y(x0), as if the loop had
        rested there).

    Returns
    -------
    t, x : ndarray
        Times (n + 1,) and states (n + 1, nstates); cut short where the state
        stops being finite.
    """
    if not (tau > 0 and 0 < h <= tau):
        raise ValueError(f"need a delay tau > 0 and a step 0 < h <= tau, got tau={tau!r}, h={h!r}")
    f = _ordered_evaluator(broken)
    x = np.asarray(x0, float)
    w0 = np.zeros(broken.ninputs)
    exact = _exact_evaluator(broken)
    for probe in (x, x + 1e-3):  # the ordered sweep must give python-control's signals
        fast, slow = f(probe, w0), exact(probe, w0)
        if not all(np.allclose(a, b, rtol=1e-10, atol=1e-12) for a, b in zip(fast, slow)):
            f = exact
            break
    n = int(math.ceil(t_final / h))
    lag = tau / h
    ys = np.empty((n + 1, broken.noutputs))
    xs = np.empty((n + 1, x.size))
    xs[0] = x
    before = f(x, w0)[1] if y_past is None else np.asarray(y_past, float)

    def delayed(pos):  # y at the (fractional) step index pos; the past before 0
        if pos < 0:
            return before
        i = int(pos)
        frac = pos - i
        return ys[i] if frac == 0 else (1 - frac) * ys[i] + frac * ys[i + 1]

    for k in range(n):
        k1, ys[k] = f(x, delayed(k - lag))
        w2 = delayed(k + 0.5 - lag)
        k2, _ = f(x + h / 2 * k1, w2)
        k3, _ = f(x + h / 2 * k2, w2)
        k4, _ = f(x + h * k3, delayed(k + 1 - lag))
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        xs[k + 1] = x
        if not np.all(np.isfinite(x)):
            n = k + 1
            break
    return np.arange(n + 1) * h, xs[:n + 1]


def _growth(t, dev):
    """max deviation over the last quarter / max over the first quarter (after t = 0)."""
    q = t[-1] / 4
    first = dev[(t > 0) & (t <= q)]
    last = dev[t >= 3 * q]
    return float(np.max(last) / np.max(first)) if np.all(np.isfinite(last)) else math.inf


def nonlinear_delay_check(cfg: AnalysisConfig, x_op: np.ndarray, channels: Sequence[int],
                          margin: float, w_crossover: float, rel: float = 0.1,
                          periods: float = 10.0, perturbation: float = 1e-5,
                          steps_per_margin: int = 50, G: ct.StateSpace | None = None) -> dict:
    """The nonlinear loop through a pure delay margin × (1 ∓ ``rel``): stable, then not.

    The loop of ``cfg`` broken at the torques of ``channels`` is re-closed
    through the delay by :func:`delayed_response`, from the operating point
    with every plant error shifted by ``perturbation`` (small: the loop stays
    inside the boundary layers, where the linearization holds). The step is
    the smaller of margin / ``steps_per_margin`` and 1 / |λ|max of the
    linearized closed loop (RK4 is accurate there), the horizon ``periods``
    periods of the crossover frequency. Stability is judged by the growth of
    the state's deviation: its maximum over the last quarter of the horizon
    against the first quarter (< 1: decaying). ``G``, the broken loop's
    linearization if already at hand, saves linearizing it again.

    Returns
    -------
    dict
        ``delay_inside``/``delay_outside`` [s], ``growth_inside``/
        ``growth_outside``, ``step`` and ``horizon`` [s], ``seconds`` (run
        time of both runs) and ``consistent`` (growth < 1 inside, > 1
        outside).
    """
    if not (math.isfinite(margin) and margin > 0):
        return {"consistent": None}
    broken = analysis_loop(cfg, "torque", tuple(channels))
    y_op = broken.output(0.0, x_op, np.zeros(broken.ninputs))
    if G is None:
        G = linearize(broken, x_op, y_op, richardson=cfg.linearize_richardson)
    fastest = float(np.max(np.abs(np.linalg.eigvals(ct.feedback(G, np.eye(G.ninputs),
                                                                 sign=1).A))))
    h = min(margin / steps_per_margin, 1.0 / fastest)
    horizon = periods * _TWO_PI / w_crossover
    x0 = np.array(x_op, float)
    x0[:_plant_states(broken)] += perturbation
    out = {"step": h, "horizon": horizon, "perturbation": perturbation}
    start = time.perf_counter()
    for side, f in (("inside", 1 - rel), ("outside", 1 + rel)):
        t, xs = delayed_response(broken, x0, margin * f, horizon, h, y_past=y_op)
        out[f"delay_{side}"] = margin * f
        out[f"growth_{side}"] = _growth(t, np.max(np.abs(xs - x_op), axis=1))
    out["seconds"] = time.perf_counter() - start
    out["consistent"] = bool(out["growth_inside"] < 1 < out["growth_outside"])
    return out


def _channel_loops(cfg: AnalysisConfig, x_op: np.ndarray):
    """(name, channels, linearized broken loop) per wheel, then both wheels together."""
    names = ("tau_r", "tau_l", "common")
    for name, channels in zip(names, ((0,), (1,), (0, 1))):
        bl = analysis_loop(cfg, "torque", channels)
        G = linearize(bl, x_op, bl.output(0.0, x_op, np.zeros(len(channels))),
                      richardson=cfg.linearize_richardson)
        yield name, channels, G


def delay_margins(cfg: AnalysisConfig, x_op: np.ndarray | None = None,
                  omega: np.ndarray | None = None, rel_pade: float = 0.05,
                  nonlinear: bool = False, rel_nonlinear: float = 0.1) -> dict:
    """Delay margins at the torque break: each wheel alone, and a common delay on both.

    Parameters
    ----------
    cfg : AnalysisConfig
        A tracking configuration (the circle's time-invariant error loop).
    x_op : array, optional
        Operating point of the closed error loop (default: found by
        :func:`~nhcontrol.analysis.loops.operating_point`).
    omega : array, optional
        Frequency grid [rad/s].
    rel_pade : float
        Relative bracket of the Padé check (:func:`pade_delay_check`).
    nonlinear : bool
        Also run :func:`nonlinear_delay_check` (10 to 60 s per loop).
    rel_nonlinear : float
        Its relative bracket.

    Returns
    -------
    dict
        ``tau_r``, ``tau_l`` (one wheel's loop broken, the other closed) and
        ``common`` (the same delay on both wheels), each the dict of
        :func:`delay_margin` plus ``pade_check`` (and ``nonlinear_check``);
        ``min_delay_margin`` [s], the smallest of the three.

    Raises
    ------
    ValueError
        For a posture configuration, or a closed loop that is not Hurwitz
        (no margins).
    """
    if cfg.scenario != "tracking":
        raise ValueError(f"delay margins are computed on the tracking loop (the circle's "
                         f"time-invariant error loop), got scenario {cfg.scenario!r}")
    if x_op is None:
        loop = analysis_loop(cfg)
        x_op = operating_point(loop, cfg).states
    out = {}
    for name, channels, G in _channel_loops(cfg, x_op):
        top = float(np.max(np.linalg.eigvals(ct.feedback(G, np.eye(G.ninputs), sign=1).A).real))
        if top >= 0:
            raise ValueError(f"the closed loop is not Hurwitz (max Re = {top:.4g}): no delay "
                             f"margins")
        dm = delay_margin(-G, omega)
        dm["pade_check"] = pade_delay_check(G, dm["delay_margin"], rel_pade)
        if nonlinear:
            dm["nonlinear_check"] = nonlinear_delay_check(
                cfg, x_op, channels, dm["delay_margin"], dm["w_crossover"], rel_nonlinear, G=G)
        out[name] = dm
    out["min_delay_margin"] = min(out[k]["delay_margin"] for k in ("tau_r", "tau_l", "common"))
    return out


# ------------------------------------------------------ largest sample time

def split_loop(cfg: AnalysisConfig, x_op: np.ndarray) -> dict:
    """The linearized loop split into plant, estimator and static controller.

    The loop of :func:`~nhcontrol.analysis.loops.analysis_loop` broken at
    the plant's torques *and* at the estimator's torque inputs (``v_tau_r,
    v_tau_l``), linearized at ``x_op``: with plant errors e (the ``plant_*``
    states, first) and estimator states ê,

    .. math::

        \\dot e = A_p e + B_p w, \\qquad
        \\dot{\\hat e} = A_o \\hat e + B_{oy} e + B_{o\\tau} v, \\qquad
        \\tau = K_p e + K_o \\hat e ,

    where B_oy e is the estimator's reading of the sensor. Closing w = v = τ
    gives back the closed loop (``A_closed``).

    Returns
    -------
    dict
        Arrays ``Ap, Bp, Ao, Boy, Bot, Kp, Ko, A_closed``.
    """
    broken = analysis_loop(cfg, "torque")
    blocks = []
    for b in broken.syslist:
        if b.name == "estimator" and "tau_r" in b.input_labels:
            b = ct.nlsys(b.updfcn, b.outfcn, name=b.name, states=b.state_labels,
                         inputs=[f"v_{s}" if s in ("tau_r", "tau_l") else s
                                 for s in b.input_labels],
                         outputs=b.output_labels, params=b.params)
        blocks.append(b)
    w, v = ["w_tau_r", "w_tau_l"], ["v_tau_r", "v_tau_l"]
    inputs = w + [s for s in v if any(s in b.input_labels for b in blocks)]
    split = ct.interconnect(blocks, inplist=inputs, outlist=["tau_r", "tau_l"], inputs=inputs,
                            outputs=["tau_r", "tau_l"], check_unused=False, name="split")
    tau_op = split.output(0.0, x_op, np.zeros(len(inputs)))  # no feedthrough from w, v
    G = linearize(split, x_op, np.resize(tau_op, len(inputs)),
                  richardson=cfg.linearize_richardson)
    A, B, C = G.A, G.B, G.C
    n = _plant_states(split)
    Bot = B[n:, 2:] if len(inputs) > 2 else np.zeros((A.shape[0] - n, 2))
    parts = {"Ap": A[:n, :n], "Bp": B[:n, :2], "Ao": A[n:, n:], "Boy": A[n:, :n], "Bot": Bot,
             "Kp": C[:, :n], "Ko": C[:, n:]}
    stray = max(np.max(np.abs(A[:n, n:]), initial=0), np.max(np.abs(B[n:, :2]), initial=0),
                np.max(np.abs(B[:n, 2:]), initial=0), np.max(np.abs(G.D)))
    if stray > 1e-8 * max(1.0, np.max(np.abs(A))):
        raise ValueError(f"the loop does not split into plant and estimator (coupling {stray:.3g})")
    parts["A_closed"] = A + B[:, :2] @ C + (B[:, 2:] @ C if len(inputs) > 2 else 0)
    return parts


def block_step(A: np.ndarray, B: np.ndarray, Ts: float, method: str = "zoh",
               substeps: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """One-sample map x⁺ = Φ x + Γ u of ẋ = A x + B u with u held over ``Ts``.

    ``zoh``: exact, the zero-order hold of ``control.c2d`` (the exponential
    of the augmented matrix [[A, B], [0, 0]] Ts, by Taylor series after
    scaling and squaring: small matrix products only, which stay fast when
    BLAS threads compete on a loaded machine); ``rk4`` and
    ``euler``: ``substeps`` steps of RK4 or forward Euler of size Ts /
    ``substeps``, which on a linear block with held input are the Taylor
    polynomials of order 4 and 1 of the exact map's exponential
    exp([[A, B], [0, 0]] h) (what :func:`nhcontrol.sampled.sampled` does to
    a block, linearized).
    """
    if method not in DISCRETIZATIONS:
        raise ValueError(f"unknown discretization {method!r}; choose one of "
                         f"{', '.join(DISCRETIZATIONS)}")
    n, m = B.shape
    order, steps = DISCRETIZATIONS[method], int(substeps)
    h = Ts / substeps
    if order is None:  # exact: Taylor to round-off after scaling, then squaring
        scale = np.max(np.sum(np.abs(A), axis=1)) * Ts
        steps = 2 ** max(0, math.ceil(math.log2(max(scale, 1e-300) / 0.25)))
        h, order = Ts / steps, 14
    Z = np.zeros((n + m, n + m))
    Z[:n, :n], Z[:n, n:] = A * h, B * h
    step, term = np.eye(n + m), np.eye(n + m)
    for k in range(1, order + 1):
        term = term @ Z / k
        step = step + term
    step = np.linalg.matrix_power(step, steps)
    return step[:n, :n], step[:n, n:]


def discrete_closed_loop(parts: dict, Ts: float, observer: str = "rk4", plant: str = "zoh",
                         substeps: int = 1) -> np.ndarray:
    """The sampled loop's one-step matrix on [e; ê] at sample time ``Ts``.

    τ_k = K_p e_k + K_o ê_k is held over the sample on the plant (discretized
    by ``plant``) and on the estimator's torque input, the pose sample B_oy
    e_k held on the estimator (stepped by ``observer``, with ``substeps``).
    """
    Phi_p, Gam_p = block_step(parts["Ap"], parts["Bp"], Ts, plant, substeps)
    Kp, Ko = parts["Kp"], parts["Ko"]
    if parts["Ao"].size == 0:  # state feedback: τ_k = K_p e_k
        return Phi_p + Gam_p @ Kp
    Phi_o, Gam_o = block_step(parts["Ao"], np.hstack([parts["Boy"], parts["Bot"]]), Ts,
                              observer, substeps)
    n = Kp.shape[1]
    Gam_oy, Gam_ot = Gam_o[:, :n], Gam_o[:, n:]
    return np.block([[Phi_p + Gam_p @ Kp, Gam_p @ Ko],
                     [Gam_oy + Gam_ot @ Kp, Phi_o + Gam_ot @ Ko]])


def _radius(parts, Ts, observer, plant):
    return float(np.max(np.abs(np.linalg.eigvals(discrete_closed_loop(parts, Ts, observer,
                                                                       plant)))))


def max_sample_time(parts: dict, observer: str = "rk4", plant: str = "zoh",
                    ts_min: float = 1e-6, ts_max: float = 0.5, rtol: float = 1e-4) -> dict:
    """The largest Ts below which the linearized sampled loop is stable.

    The spectral radius ρ(Ts) of :func:`discrete_closed_loop` is scanned on a
    log grid from ``ts_min`` up to its first value ≥ 1, then the crossing is
    bisected (Brent) to ``rtol``: the first loss of stability as Ts grows.

    Returns
    -------
    dict
        ``max_sample_time`` [s] (inf: stable up to ``ts_max``),
        ``observer``, ``plant``, and the unstable eigenvalue just beyond it
        (``critical_eigenvalue`` [re, im]; a real −1 crossing is the sampled
        fast mode's oscillation from step to step).
    """
    grid = np.geomspace(ts_min, ts_max, 120)
    if _radius(parts, grid[0], observer, plant) >= 1:
        raise ValueError(f"the sampled loop is unstable already at Ts = {ts_min:g} s")
    for lo, hi in zip(grid[:-1], grid[1:]):  # noqa: B007 (lo: the bracket after the break)
        if _radius(parts, hi, observer, plant) >= 1:
            break
    else:
        return {"max_sample_time": math.inf, "observer": observer, "plant": plant,
                "critical_eigenvalue": None}
    ts = brentq(lambda v: _radius(parts, math.exp(v), observer, plant) - 1, math.log(lo),
                math.log(hi), xtol=rtol)
    ts = math.exp(ts)
    ev = np.linalg.eigvals(discrete_closed_loop(parts, ts * (1 + rtol), observer, plant))
    z = ev[np.argmax(np.abs(ev))]
    return {"max_sample_time": ts, "observer": observer, "plant": plant,
            "critical_eigenvalue": [float(z.real), float(abs(z.imag))]}


def sampled_run_check(cfg: AnalysisConfig, ts_max: float,
                      factors: Sequence[float] = (0.8, 1.25), t_final: float = 1.0,
                      offset: float = 1e-3) -> dict:
    """``nhcontrol.simulate("circle", sample_time=f × Ts_max)`` for each factor ``f``.

    The sampled-data loop of :func:`nhcontrol.simulate` (every block held and
    stepped by one RK4 step per sample, :mod:`nhcontrol.sampled`) of ``cfg``
    (its estimator, ε, BSMC gains, uncertainty and system; the observer's
    default gains otherwise) without disturbance, the linearization's loop,
    started on
    the reference with the pose and its estimate ``offset`` metres aside
    (and at rest, so the run starts with a transient). A run is stable when
    it settles inside the BSMC's boundary layers: max |s_i| / μ_i over the
    last quarter of ``t_final`` below 1. An unstable linearization cannot
    stay inside them (there the loop *is* linear and its motion grows), so a
    run that does not settle is either diverging or caught in a limit cycle
    at the layers' edge, the sampled sliding mode's chattering from step to
    step (``torque_chatter``: max |τ_k − τ_{k−1}| over the same window).

    Returns
    -------
    dict
        ``runs``: per factor ``factor``, ``sample_time``, ``boundary_layer``
        (max |s|/μ, late), ``torque_chatter`` [N m], ``stable``, ``seconds``
        (inf values and ``diverged`` when the run stopped);
        ``consistent``: stable below 1 and unstable above.
    """
    from .. import simulate
    from ..exceptions import SimulationError
    g = cfg.bsmc_gains
    pose = tuple(np.asarray(cfg.path(0.0)[:3], float) + [offset, 0.0, 0.0])
    runs = []
    for f in factors:
        ts = float(f) * ts_max
        n = max(4, round(t_final / ts))
        kwargs = dict(estimator=cfg.estimator, uncertainty=cfg.uncertainty, disturbance=False,
                      gains=g, sample_time=ts, t_final=n * ts, dt=ts, x0=pose,
                      system=getattr(cfg, "system", "wmr"))
        if cfg.entry.measures:
            kwargs.update(xhat0=pose, eps=cfg.eps if cfg.entry.uses_eps else None)
        start = time.perf_counter()
        row = {"factor": float(f), "sample_time": ts, "diverged": False}
        try:
            resp = simulate("circle", **kwargs)
            sig = dict(zip(resp.output_labels, resp.outputs))
            late = slice(3 * n // 4, None)
            row["boundary_layer"] = float(max(np.max(np.abs(sig["s1"][late])) / g.mu1,
                                              np.max(np.abs(sig["s2"][late])) / g.mu2))
            row["torque_chatter"] = float(np.max(np.abs(np.diff(sig["tau_r"][late]))))
        except SimulationError:
            row.update(diverged=True, boundary_layer=math.inf, torque_chatter=math.inf)
        row["stable"] = bool(row["boundary_layer"] < 1)
        row["seconds"] = time.perf_counter() - start
        runs.append(row)
    ok = all(r["stable"] == (r["factor"] < 1) for r in runs if r["factor"] != 1)
    return {"runs": runs, "consistent": bool(ok)}


def sample_time_margins(cfg: AnalysisConfig, x_op: np.ndarray | None = None,
                        methods: Sequence[str] = ("rk4", "euler", "zoh"),
                        check: bool = False) -> dict:
    """The largest stable sample time of the circle's loop of ``cfg``.

    Parameters
    ----------
    cfg : AnalysisConfig
        A tracking configuration (estimator, ε, gains, uncertainty).
    x_op : array, optional
        Operating point of the closed error loop (default: found).
    methods : sequence of str
        Discretizations of the estimator (:data:`DISCRETIZATIONS`), the plant
        under a zero-order hold. ``rk4`` steps the estimator as the sampled
        loop does.
    check : bool
        Also run :func:`sampled_run_check` at 0.8 and 1.25 × the
        ``sampled_loop`` value (a few seconds).

    Returns
    -------
    dict
        ``estimator``, ``eps`` (None without one), ``methods``: the dict of
        :func:`max_sample_time` per estimator discretization (state
        feedback: ``zoh`` only, it has no estimator to step);
        ``sampled_loop``: the same with the plant stepped by RK4 too, the
        discretization of ``simulate(..., sample_time=Ts)``; with ``check``,
        ``sampled_run``.
    """
    if cfg.scenario != "tracking":
        raise ValueError(f"sample-time margins are computed on the tracking loop (the circle's "
                         f"time-invariant error loop), got scenario {cfg.scenario!r}")
    if x_op is None:
        x_op = operating_point(analysis_loop(cfg), cfg).states
    parts = split_loop(cfg, x_op)
    own = methods if parts["Ao"].size else ("zoh",)
    eps = (cfg.observer_gains or {}).get("eps1") if cfg.entry.measures else None
    out = {"estimator": cfg.estimator, "eps": eps,
           "methods": {m: max_sample_time(parts, m) for m in own},
           "sampled_loop": max_sample_time(parts, "rk4", plant="rk4")}
    if check:
        out["sampled_run"] = sampled_run_check(cfg, out["sampled_loop"]["max_sample_time"])
    return out


def sample_time_table(estimators: Sequence[str] | None = None, eps: float | None = None,
                      check: bool = False) -> dict:
    """:func:`sample_time_margins` of the nominal circle for each estimator.

    ``estimators`` defaults to
    :func:`~nhcontrol.analysis.loops.analysis_estimators` (``state``,
    ``hgo``, ``ehgo``, ``sta``, …); ``eps`` (default the paper's 0.01)
    applies to the observers that have one.
    """
    out = {}
    for est in estimators or analysis_estimators():
        cfg = AnalysisConfig("tracking", est)
        if eps is not None and cfg.entry.measures and cfg.entry.uses_eps:
            cfg = replace(cfg, eps=float(eps))
        out[est] = sample_time_margins(cfg, check=check)
    return out
