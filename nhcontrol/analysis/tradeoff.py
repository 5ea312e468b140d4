"""The ε–noise trade-off: steady tracking error against ε and the pose noise σ.

A high-gain observer's ε sets two errors that pull opposite ways. The model
miss d (the disturbance the observer does not know) leaves a velocity bias
that grows with ε, ε (h21/h22) d for the HGO (``docs/estimators.md``); the
pose noise reaches the velocity estimate through the injection gains
h2/ε², and grows as ε shrinks. This module measures the result in the
closed loop (:func:`tradeoff_sweep`: the BSMC with the HGO, the extended HGO
and the super-twisting observer on the circle and the posture, a grid of ε
and σ), picks the best ε per σ (:func:`best_eps`), and predicts both errors
from the observers' gains alone (:func:`velocity_bias`,
:func:`velocity_noise_std`, :func:`predicted_best_eps`; nothing is fitted).

Definitions
-----------
steady tracking error
    RMS of the position error ‖(x, y) − (x_ref, y_ref)‖ over the last half
    of the run (``window`` = 0.5), the loop sampled at Ts = 1 ms for every
    σ (σ = 0 too, so the grid's rows differ by the noise only).
ε of the super-twisting observer
    It has no ε; near e = 0 it is the HGO with ε = √(2δ), h1 = k1,
    h2 = 2 k2 (:func:`~nhcontrol.blocks.estimators.sta.sta_equivalent_hgo`), so its
    ε axis sets δ = ε²/2 (its default δ = 1e-4 is ε = 0.0141).
diverged
    A run that stops with :class:`~nhcontrol.exceptions.SimulationError`:
    a result (``diverged`` True, error None; the charts' top contour).
"""

from __future__ import annotations

import math
from concurrent.futures import Executor
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from ..exceptions import SimulationError
from ..metrics import metrics
from ..registry import ESTIMATORS
from ..spec import DEFAULT_SAMPLE_TIME, resolve
from .observer import DISTURBANCE_FREQUENCY

__all__ = ["TRADEOFF_EPS", "TRADEOFF_NOISE", "tradeoff_estimators", "TRADEOFF_REFERENCES",
           "TradeoffResult", "observer_chains", "chain_matrices", "discretize", "steady_covariance",
           "velocity_noise_std", "white_noise_velocity_std", "velocity_bias",
           "predicted_velocity_rms", "predicted_best_eps", "best_eps", "run_point",
           "tradeoff_sweep", "plot_tradeoff", "tradeoff_csv"]

#: ε grid: five a decade from 0.001 to 0.063 (the paper's 0.01 on it).
TRADEOFF_EPS = tuple(float(f"{1e-3 * 10 ** (k / 5):.3g}") for k in range(10))
#: Pose-noise σ grid [m and rad]: 0, 0.03, 0.1, 0.3, 1, 3 mm.
TRADEOFF_NOISE = (0.0, 3e-5, 1e-4, 3e-4, 1e-3, 3e-3)
TRADEOFF_REFERENCES = ("circle", "posture")
#: η where the steady noise gain is taken: the circle's ηr = 1, the posture's goal 0.
_STEADY_ETA = {"circle": 1.0, "posture": 0.0}


def tradeoff_estimators() -> tuple[str, ...]:
    """The registered estimators the trade-off sweeps: those with a trade-off form
    (:attr:`~nhcontrol.registry.EstimatorEntry.tradeoff`: the HGO, the extended HGO, the
    super-twisting observer, …), in the registry's order."""
    return tuple(n for n, e in ESTIMATORS.items() if e.tradeoff is not None)


def _form(estimator: str):
    form = ESTIMATORS[estimator].tradeoff
    if form is None:
        raise ValueError(f"the {estimator!r} estimator has no trade-off form; the trade-off "
                         f"takes {', '.join(tradeoff_estimators())}")
    return form


# ---------------------------------------------------------------------------
# Theory: the observers' linear error chains

@lru_cache(maxsize=4096)
def _observer_spec(reference: str, estimator: str, eps: float):
    """The loop spec of the observer at ε (its trade-off form's settings) and its gains."""
    form = _form(estimator)
    given = {k: v for k, v in form.settings(eps).items() if k != "params"}
    spec = resolve(reference, estimator=estimator, **given)
    return spec, form.gains(spec.estimator_gains, eps)


def observer_chains(reference: str, estimator: str, eps: float) -> list[np.ndarray]:
    """Per output channel, the linear injection gains c_j/ε^j near e = 0.

    HGO: (hi1/ε, hi2/ε²); extended HGO: (ai1/ε, ai2/ε², ai3/ε³); STA: the
    equivalent HGO's, (ki1/ε, 2 ki2/ε²) with ε = √(2δ).
    """
    _, g = _observer_spec(reference, estimator, eps)
    raw = _form(estimator).chains(g)
    return [np.array([c / eps ** (j + 1) for j, c in enumerate(ch)]) for ch in raw]


def chain_matrices(gains: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(A, b)`` of one channel's estimate driven by the measurement noise alone.

    ẋ̂1 = x̂2 + g1 (n − x̂1), …, ẋ̂n = gn (n − x̂1): A has −g in its first
    column and ones above the diagonal, b = g.
    """
    n = len(gains)
    A = np.diag(np.ones(n - 1), 1)
    A[:, 0] = -np.asarray(gains)
    return A, np.asarray(gains, float).reshape(n, 1)


def discretize(A: np.ndarray, B: np.ndarray, Ts: float, method: str = "rk4"):
    """``(Φ, Γ)`` of ẋ = A x + B u with u held over Ts.

    ``"rk4"``: one RK4 step, the sampled-data loop's (:func:`nhcontrol.sampled.sampled`):
    Φ = Σ_{k≤4} (Ts A)^k/k!, Γ = Ts Σ_{k≤3} (Ts A)^k/(k+1)! B. ``"zoh"``: the
    exact hold, Φ = e^{A Ts}.
    """
    if method == "zoh":
        from scipy.linalg import expm
        n, m = B.shape
        M = expm(np.block([[A, B], [np.zeros((m, n + m))]]) * Ts)
        return M[:n, :n], M[:n, n:]
    if method != "rk4":
        raise ValueError(f"method must be 'rk4' or 'zoh', got {method!r}")
    hA, term = Ts * A, np.eye(len(A))
    phi, gam = np.eye(len(A)), np.zeros_like(A)
    for k in range(1, 5):
        gam = gam + term / math.factorial(k)
        term = term @ hA
        phi = phi + term / math.factorial(k)
    return phi, Ts * gam @ B


def steady_covariance(phi: np.ndarray, Q: np.ndarray, iterations: int = 64) -> np.ndarray:
    """P = Σₖ Φᵏ Q Φᵏᵀ, the solution of P = Φ P Φᵀ + Q, by doubling (Smith's method).

    The chains' states differ in scale by 1/ε per integrator, which leaves the
    Kronecker form of scipy's solver ill-conditioned (rcond ~1e-20); the
    doubling sums the series 2ᵏ terms at a time and needs no solve.
    """
    P, A = Q.copy(), phi.copy()
    for _ in range(iterations):
        P = P + A @ P @ A.T
        A = A @ A
        if not np.any(np.abs(A) > 1e-300 * (1.0 + np.abs(P).max())):
            break
    return P


def velocity_noise_std(reference: str, estimator: str, eps: float, sigma: float,
                       Ts: float = DEFAULT_SAMPLE_TIME, eta: float | None = None,
                       method: str = "rk4") -> float:
    """Steady std of the noise in v̂ of the sampled linear observer [m/s].

    The sensor adds σ w[k] to x, y and θ (independent, held over Ts). The
    channels read y1 = θ and y2 = ξ21 = x cos θ + y sin θ, so their noises
    are δθ and cos θ δx + sin θ δy − η δθ (∂ξ21/∂θ = −η): covariance
    σ² [[1, −η], [−η, 1 + η²]].
    The two chains (:func:`observer_chains`) are stacked, discretized
    (:func:`discretize`) and the steady covariance P = Φ P Φᵀ + Γ W Γᵀ is
    solved; v̂ = ξ̂22 + η ξ̂12. ``inf`` when the sampled observer is unstable.

    Parameters
    ----------
    reference, estimator : str
        Whose gains (``circle`` or ``posture``; ``hgo``, ``ehgo``, ``sta``).
    eps, sigma : float
        The observer's ε (the STA's √(2δ)) and the noise std [m and rad].
    Ts : float
        Sample time [s].
    eta : float, optional
        The steady η (default: the circle's 1, the posture's 0).
    method : {"rk4", "zoh"}
    """
    eta = _STEADY_ETA[reference] if eta is None else float(eta)
    chains = [chain_matrices(g) for g in observer_chains(reference, estimator, eps)]
    n1 = len(chains[0][0])
    A = np.zeros((2 * n1, 2 * n1))
    B = np.zeros((2 * n1, 2))
    for i, (Ai, bi) in enumerate(chains):
        A[i * n1:(i + 1) * n1, i * n1:(i + 1) * n1] = Ai
        B[i * n1:(i + 1) * n1, i] = bi[:, 0]
    phi, gam = discretize(A, B, Ts, method)
    if np.max(np.abs(np.linalg.eigvals(phi))) >= 1.0:
        return math.inf
    W = sigma**2 * np.array([[1.0, -eta], [-eta, 1.0 + eta**2]])
    P = steady_covariance(phi, gam @ W @ gam.T)
    c = np.zeros(2 * n1)
    c[1], c[n1 + 1] = eta, 1.0  # v̂ = ξ̂22 + η ξ̂12
    return float(math.sqrt(max(c @ P @ c, 0.0)))


def white_noise_velocity_std(sigma: float, eps: float, h1: float, h2: float,
                             Ts: float = DEFAULT_SAMPLE_TIME) -> float:
    r"""The σ/ε law: one HGO channel's velocity noise std when Ts ≪ ε.

    Noise σ held over Ts is white of intensity q = σ² Ts below 1/Ts; the
    continuous Lyapunov equation of the chain (h1/ε, h2/ε²) gives
    var ξ̂2 = q h2²/(2 h1 ε³), so

    .. math::  \operatorname{std} \hat\xi_2 = \frac{\sigma}{\varepsilon}
               \frac{h_2}{\sqrt{2 h_1}} \sqrt{T_s/\varepsilon}.

    Order σ/ε (Khalil's bound for bounded noise) times √(Ts/ε), the share
    of the white noise inside the observer's bandwidth.
    """
    return sigma / eps * h2 / math.sqrt(2.0 * h1) * math.sqrt(Ts / eps)


def velocity_bias(reference: str, estimator: str, eps: float) -> float:
    """Steady amplitude of the velocity bias under τd [m/s] (no noise).

    HGO: ε (h21/h22) d; extended HGO: ε² (a21/a23) ω_d d
    (:func:`~nhcontrol.analysis.observer.velocity_error_bound`), with
    d = 2 P4,0 |τd| = 50 m/s². STA: its smoothed injection holds
    k22 tanh(e/δ) = d at e = δ atanh(d/k22), where the velocity error is
    k21 φ1(e) = k21 √(δ ln cosh(atanh(d/k22))) = k21 √(−½ δ ln(1 − (d/k22)²))
    (≈ ε (h21/h22) d for d ≪ k22, with the equivalent HGO's h); ``inf``
    when d ≥ k22.
    """
    spec, g = _observer_spec(reference, estimator, eps)
    d = 2 * spec.nominal.P4 * spec.disturbance
    return _form(estimator).bias(g, eps, d, DISTURBANCE_FREQUENCY)


def predicted_velocity_rms(reference: str, estimator: str, eps: float, sigma: float,
                           Ts: float = DEFAULT_SAMPLE_TIME, method: str = "rk4") -> float:
    """RMS of v − v̂: the sinusoidal bias (amplitude/√2) and the noise in quadrature."""
    bias = velocity_bias(reference, estimator, eps)
    noise = velocity_noise_std(reference, estimator, eps, sigma, Ts, method=method)
    return math.sqrt(0.5 * bias**2 + noise**2)


def predicted_best_eps(reference: str, estimator: str, sigma: float,
                       bounds: tuple[float, float] = (TRADEOFF_EPS[0], TRADEOFF_EPS[-1]),
                       Ts: float = DEFAULT_SAMPLE_TIME, points: int = 241) -> float:
    """The ε in ``bounds`` with the least :func:`predicted_velocity_rms` (log grid).

    With σ = 0 the bias alone remains, so it is the smallest ε whose
    sampled observer is stable.
    """
    grid = np.geomspace(bounds[0], bounds[1], points)
    rms = [predicted_velocity_rms(reference, estimator, e, sigma, Ts) for e in grid]
    return float(grid[int(np.argmin(rms))])


# ---------------------------------------------------------------------------
# Measurement

def best_eps(eps, errors) -> dict:
    """The grid's ε with the least error, refined by a parabola in (log ε, log error).

    ``errors`` may hold None or non-finite values (diverged runs): they are
    skipped. Returns ``eps``, ``error`` (None when every run diverged),
    ``refined_eps`` (the vertex through the minimum and its two neighbours,
    when it is interior and the three are finite; else the grid's ε) and
    ``at_edge`` (the minimum is the grid's first or last ε: the best may lie
    beyond).
    """
    eps = np.asarray(eps, float)
    err = np.array([np.nan if e is None else e for e in errors], float)
    ok = np.isfinite(err) & (err > 0)
    if not ok.any():
        return {"eps": None, "error": None, "refined_eps": None, "at_edge": False}
    k = int(np.nanargmin(np.where(ok, err, np.nan)))
    refined = eps[k]
    if 0 < k < len(eps) - 1 and ok[k - 1] and ok[k + 1]:
        u, f = np.log(eps[k - 1:k + 2]), np.log(err[k - 1:k + 2])
        a, b, _ = np.polyfit(u, f, 2)
        if a > 0:
            refined = float(np.exp(np.clip(-b / (2 * a), u[0], u[2])))
    return {"eps": float(eps[k]), "error": float(err[k]), "refined_eps": float(refined),
            "at_edge": k in (0, len(eps) - 1)}


def _observer_settings(estimator: str, eps: float) -> dict:
    """``simulate`` keywords that set the observer's ε (its trade-off form's; the STA's
    δ = ε²/2)."""
    return dict(_form(estimator).settings(eps))


def run_point(reference: str, estimator: str, eps: float, noise: float, seed: int = 0,
              t_final: float | None = None, window: float = 0.5,
              sample_time: float = DEFAULT_SAMPLE_TIME) -> dict:
    """One closed-loop run of the grid and its steady errors.

    Returns a row: the settings, ``steady_error`` (RMS position error over
    the last ``window`` of the run [m]), ``v_error_rms`` (RMS of v − v̂ there
    [m/s]), ``final_error`` [m], ``method`` (the path that ran), ``diverged``
    and, for a diverged run, the ``message`` of its
    :class:`~nhcontrol.exceptions.SimulationError` or of the ``ValueError`` a
    kernel raises on a blown-up state (the errors then None). Bad settings
    raise before the run.
    """
    from ..scenarios import get_scenario
    from ..simulate import simulate
    t_final = get_scenario(reference).t_final if t_final is None else float(t_final)
    row = {"reference": reference, "estimator": estimator, "eps": float(eps),
           "noise": float(noise), "seed": int(seed), "t_final": t_final}
    settings = dict(estimator=estimator, noise=noise, seed=seed, t_final=t_final,
                    sample_time=sample_time, **_observer_settings(estimator, eps))
    resolve(reference, **{k: v for k, v in settings.items() if k != "params"})  # bad input raises
    try:
        resp = simulate(reference, **settings)
    except (SimulationError, ValueError) as exc:  # ValueError: a kernel refusing a blown-up state
        return {**row, "steady_error": None, "v_error_rms": None, "final_error": None,
                "diverged": True, "message": str(exc), "method": None}
    start = t_final * (1.0 - window)
    m = metrics(resp, transient=start)
    sig = dict(zip(resp.output_labels, resp.outputs))
    after = resp.time >= start
    v_err = sig["v"][after] - sig["v_hat"][after]
    return {**row, "steady_error": m["rms_position_error"],
            "v_error_rms": float(np.sqrt(np.mean(v_err**2))),
            "final_error": m["final_position_error"], "diverged": False, "message": None,
            "method": resp.params["method"]}


def _run_task(task: tuple) -> dict:
    return run_point(*task)


@dataclass
class TradeoffResult:
    """A finished sweep: the rows, the best ε per (reference, observer, σ), the theory."""

    settings: dict
    rows: list = field(default_factory=list)
    _memo: dict = field(default_factory=dict, repr=False, compare=False)

    def cells(self, reference: str, estimator: str, key: str = "steady_error") -> np.ndarray:
        """``key`` on the grid, shape (len(noise), len(eps)); NaN where diverged."""
        eps, noise = self.settings["eps"], self.settings["noise"]
        out = np.full((len(noise), len(eps)), np.nan)
        for r in self.rows:
            if r["reference"] == reference and r["estimator"] == estimator \
                    and r[key] is not None:
                out[noise.index(r["noise"]), eps.index(r["eps"])] = r[key]
        return out

    def best(self) -> list[dict]:
        """Per reference, observer and σ: the measured best ε and the predicted one."""
        if "best" not in self._memo:  # the prediction costs ~0.25 s a cell
            self._memo["best"] = self._best()
        return self._memo["best"]

    def _best(self) -> list[dict]:
        s = self.settings
        out = []
        for ref in s["references"]:
            for est in s["estimators"]:
                grid = self.cells(ref, est)
                for i, sigma in enumerate(s["noise"]):
                    pick = best_eps(s["eps"], grid[i])
                    out.append({"reference": ref, "estimator": est, "noise": sigma, **pick,
                                "predicted_eps": predicted_best_eps(
                                    ref, est, sigma, (s["eps"][0], s["eps"][-1]),
                                    s["sample_time"])})
        return out

    def theory(self) -> list[dict]:
        """The predictions on the grid: bias, noise std and RMS of v − v̂."""
        if "theory" not in self._memo:
            self._memo["theory"] = self._theory()
        return self._memo["theory"]

    def _theory(self) -> list[dict]:
        s, out = self.settings, []
        for ref in s["references"]:
            for est in s["estimators"]:
                for sigma in s["noise"]:
                    for e in s["eps"]:
                        out.append({"reference": ref, "estimator": est, "noise": sigma,
                                    "eps": e, "v_bias": velocity_bias(ref, est, e),
                                    "v_noise_std": velocity_noise_std(ref, est, e, sigma,
                                                                      s["sample_time"]),
                                    "v_error_rms": predicted_velocity_rms(
                                        ref, est, e, sigma, s["sample_time"])})
        return out

    def table(self) -> dict:
        """The JSON section: settings, the runs, the best ε and the theory."""
        return {"settings": self.settings, "definition": _DEFINITION, "runs": self.rows,
                "best_eps": self.best(), "theory": self.theory()}


_DEFINITION = ("steady_error: RMS position error over the last `window` of each run [m]; "
               "v_error_rms: RMS of v - v_hat there [m/s]; the STA's eps is sqrt(2 delta); "
               "a diverged run has diverged = true and null errors")


def tradeoff_sweep(references=TRADEOFF_REFERENCES, estimators=None,
                   eps=TRADEOFF_EPS, noise=TRADEOFF_NOISE, t_final: float | None = None,
                   seed: int = 0, window: float = 0.5,
                   sample_time: float = DEFAULT_SAMPLE_TIME,
                   executor: Executor | None = None, progress: bool | None = None
                   ) -> TradeoffResult:
    """Run the ε × σ grid for each reference and observer.

    Parameters
    ----------
    references, estimators : sequence of str
        ``circle``/``posture``; estimators with a trade-off form (default
        :func:`tradeoff_estimators`: ``hgo``, ``ehgo``, ``sta``).
    eps, noise : sequence of float
        The grid (default :data:`TRADEOFF_EPS`, :data:`TRADEOFF_NOISE` [m and rad]).
    t_final : float, optional
        Horizon of every run [s] (default: each scenario's, 30 s circle, 10 s posture).
    seed : int
        Seed of the noise (the same draw for every cell of a reference).
    window : float
        The share of the run at its end that the steady error covers (0 < window < 1).
    sample_time : float
        Ts of the sampled-data loop [s].
    executor : concurrent.futures.Executor, optional
        Runs the points (a ``ProcessPoolExecutor`` uses the cores); default
        here, one after the other.
    progress : bool, optional
        tqdm progress bar (default: on when stderr is a terminal).

    Returns
    -------
    TradeoffResult
    """
    from tqdm.auto import tqdm
    eps, noise = _grid("eps", eps, positive=True), _grid("noise", noise, positive=False)
    if not 0.0 < window < 1.0:
        raise ValueError(f"window must lie in (0, 1), got {window!r}")
    estimators = tradeoff_estimators() if estimators is None else estimators
    for name, values, known in (("reference", references, TRADEOFF_REFERENCES),
                                ("estimator", estimators, tradeoff_estimators())):
        bad = [v for v in values if v not in known]
        if bad or not values:
            raise ValueError(f"trade-off {name}s must be among {', '.join(known)}, "
                             f"got {', '.join(map(str, bad)) or 'none'}")
    tasks = [(r, est, e, s, seed, t_final, window, sample_time)
             for r in references for est in estimators for s in noise for e in eps]
    bar = tqdm(total=len(tasks), unit="run", desc="tradeoff",
               disable=None if progress is None else not progress)
    with bar:
        if executor is None:
            rows = []
            for t in tasks:
                rows.append(_run_task(t))
                bar.update()
        else:
            futures = [executor.submit(_run_task, t) for t in tasks]
            for f in futures:
                f.add_done_callback(lambda _: bar.update())
            rows = [f.result() for f in futures]
    settings = {"references": list(references), "estimators": list(estimators), "eps": eps,
                "noise": noise, "t_final": t_final, "seed": seed, "window": window,
                "sample_time": sample_time}
    return TradeoffResult(settings, rows)


def _grid(name: str, values, positive: bool) -> list[float]:
    out = sorted({float(v) for v in values})
    if not out or not all(math.isfinite(v) and (v > 0 if positive else v >= 0) for v in out):
        need = "finite numbers > 0" if positive else "finite numbers >= 0"
        raise ValueError(f"trade-off {name} grid must be {need}, got {list(values)!r}")
    return out


# ---------------------------------------------------------------------------
# Figures

def plot_tradeoff(result: TradeoffResult, reference: str):
    """The chart of one reference: a panel per observer.

    Top row: contours of log10 of the steady tracking error over (ε, σ),
    diverged runs at the top level and crossed; the measured best ε per σ
    (white) and the theory's (black, dashed: least predicted RMS of v − v̂).
    Bottom row: the measured RMS of v − v̂ against ε per σ (markers) beside
    the prediction (lines, same colour).
    """
    import matplotlib.pyplot as plt
    s = result.settings
    eps, noise, ests = np.array(s["eps"]), s["noise"], s["estimators"]
    best = [b for b in result.best() if b["reference"] == reference]
    theory = [t for t in result.theory() if t["reference"] == reference]
    errs = np.log10(np.concatenate([result.cells(reference, e).ravel() for e in ests]))
    finite = errs[np.isfinite(errs)]
    lo, hi = (finite.min(), finite.max()) if finite.size else (-3.0, 0.0)
    levels = np.linspace(np.floor(lo * 4) / 4, max(np.ceil(hi * 4) / 4, lo + 0.25), 13)
    fig, axes = plt.subplots(2, len(ests), figsize=(4.6 * len(ests), 8.4), squeeze=False,
                             constrained_layout=True)
    rows = np.arange(len(noise))
    colours = plt.cm.viridis(np.linspace(0, 0.9, len(noise)))
    for j, est in enumerate(ests):
        ax, bx = axes[0, j], axes[1, j]
        z = np.log10(result.cells(reference, est))
        shown = np.where(np.isfinite(z), z, levels[-1])
        if len(eps) > 1 and len(noise) > 1:
            cs = ax.contourf(eps, rows, shown, levels=levels, extend="both", cmap="magma_r")
        else:
            cs = ax.pcolormesh(eps, rows, shown, vmin=levels[0], vmax=levels[-1],
                               cmap="magma_r", shading="nearest")
        bad = ~np.isfinite(z)
        E, R = np.meshgrid(eps, rows)
        ax.plot(E[bad], R[bad], "x", color="c", ms=8, label="diverged")
        mine = [b for b in best if b["estimator"] == est]
        pts = [(b["refined_eps"], i) for i, b in enumerate(mine) if b["eps"] is not None]
        if pts:
            ax.plot(*zip(*pts), "o-", color="w", mec="k", label="best ε, measured")
        ax.plot([b["predicted_eps"] for b in mine], rows, "k^--", label="best ε, theory")
        ax.set(xscale="log", xlabel="ε", ylabel="pose noise σ [mm]",
               title=f"{reference}: {_form(est).label or est}")
        _eps_ticks(ax, eps)
        ax.set_yticks(rows, [f"{1e3 * v:g}" for v in noise])
        ax.legend(fontsize=7, loc="upper left")
        for i, sigma in enumerate(noise):
            meas = result.cells(reference, est, "v_error_rms")[i]
            pred = [t["v_error_rms"] for t in theory if t["estimator"] == est
                    and t["noise"] == sigma]
            bx.plot(eps, meas, "o", color=colours[i], label=f"σ = {1e3 * sigma:g} mm")
            bx.plot(eps, pred, "-", color=colours[i])
        bx.set(xscale="log", yscale="log", xlabel="ε", ylabel="RMS v − v̂ [m/s]",
               title="markers: measured; lines: theory")
        _eps_ticks(bx, eps)
        bx.grid(True, which="both", alpha=0.3)
        bx.legend(fontsize=7)
    fig.colorbar(cs, ax=axes[0, :].tolist(), label="log10 steady tracking error [m]")
    return fig


def _eps_ticks(ax, eps) -> None:
    """The grid's ε as the x ticks (about five labelled), no log minor ticks."""
    from matplotlib.ticker import NullLocator
    step = max(1, len(eps) // 5)
    ax.set_xticks(eps[::step], [f"{e:g}" for e in eps[::step]])
    ax.xaxis.set_minor_locator(NullLocator())


def tradeoff_csv(result: TradeoffResult) -> str:
    """The runs and the predicted RMS of v − v̂ as CSV text (a diverged run: empty errors)."""
    keys = ("reference", "estimator", "eps", "noise", "steady_error", "v_error_rms",
            "final_error", "diverged")
    pred = {(t["reference"], t["estimator"], t["eps"], t["noise"]): t["v_error_rms"]
            for t in result.theory()}
    lines = [",".join(keys + ("predicted_v_error_rms",))]
    for r in result.rows:
        cells = ["" if r[k] is None else f"{r[k]:.6g}" if isinstance(r[k], float) else
                 str(r[k]) for k in keys]
        p = pred[(r["reference"], r["estimator"], r["eps"], r["noise"])]
        lines.append(",".join(cells + [f"{p:.6g}"]))
    return "\n".join(lines) + "\n"
