"""Posture stabilization: the heading subsystem Σ1 and condition C2.

The posture BSMC is a discontinuous (σ-process) stabilizer: the origin is
not an equilibrium it can be linearized at (φ2 = k3 η / (k1 ξ1,1) is
singular there, as Brockett's condition demands). What *can* be linearized
is the heading loop: with the nominal model the feedback-linearizing layer
makes ξ̇1,2 = u1 exactly, and u1 reads only (ξ1,1, ξ1,2), so Σ1 is an
invariant subsystem whatever the position loop does. :func:`heading_analysis`
linearizes the whole error loop (broken at the auxiliary inputs) at a pose
with the heading at rest, checks that the rest of the loop does not feed Σ1
(``decoupling``), and reads the heading poles off the Σ1 block.

Condition C2 (Proposition 3): real heading poles, K2² − 4K1 > 0, over the
uncertainty band of the switching slope γ1/μ1 × [1 − a1, 1 + a1]. The
discriminant is computed from the linearized 2×2 heading block (trace² −
4 det) at points across the band and compared with
:func:`nhcontrol.blocks.bsmc.c2_margin`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..blocks.bsmc import c2_margin
from .loops import AnalysisConfig, analysis_loop, linearize
from .margins import siso_margins
from .observer import match_poles

__all__ = ["heading_analysis", "heading_block", "POSTURE_POINT"]

#: Linearization pose (x, y, θ): the paper's start position with the heading
#: already at the target (θ = 0, ω = v = 0), i.e. η = −5, ξ2,1 = 5.
POSTURE_POINT = (5.0, 5.0, 0.0)


def _error_state(cfg: AnalysisConfig, loop, pose):
    """Loop state at ``pose`` at rest: e = T(x) (the reference is zero), ê = e, σ̂ = 0."""
    p = cfg.true_params.array
    z = cfg.model.normal_from_state(cfg.model.pose_state(pose), p)
    x = np.zeros(loop.nstates)
    x[:5] = z
    if loop.nstates > 5:
        x[5:10] = z
    return x


def _heading_indices(labels):
    names = ["plant_e11", "plant_e12", "estimator_xi11_hat_e", "estimator_xi12_hat_e",
             "estimator_sigma1_hat_e"]
    return [labels.index(n) for n in names if n in labels]


def heading_block(cfg: AnalysisConfig, pose: Sequence[float] = POSTURE_POINT):
    """Σ1 block of the linearized closed loop at ``pose`` at rest.

    Returns
    -------
    A : ndarray
        The closed-loop matrix restricted to Σ1: ``plant_e11, plant_e12``
        (+ the observer's ``estimator_xi11_hat_e, estimator_xi12_hat_e`` and
        the extended HGO's ``estimator_sigma1_hat_e``).
    decoupling : float
        max |∂(Σ1 rates)/∂(other states)| relative to max |A|: 0 when the
        position loop does not feed the heading loop.
    """
    loop = analysis_loop(cfg)
    x0 = _error_state(cfg, loop, pose)
    full = linearize(loop, x0, [], richardson=cfg.linearize_richardson).A
    idx = _heading_indices(loop.state_labels)
    rest = [k for k in range(loop.nstates) if k not in idx]
    A = full[np.ix_(idx, idx)]
    return A, float(np.max(np.abs(full[np.ix_(idx, rest)])) / np.max(np.abs(A)))


def heading_loop(cfg: AnalysisConfig, pose: Sequence[float] = POSTURE_POINT):
    """The Σ1 loop broken at u1 (u2 closed), restricted to the Σ1 states.

    Only u1 is broken, so the position loop's gain - of order 1/δ² through
    the damped inverse - never multiplies a finite-difference error.
    """
    import control as ct
    loop = analysis_loop(cfg, "aux", channels=(0,))
    x0 = _error_state(cfg, loop, pose)
    G = linearize(loop, x0, loop.output(0.0, x0, np.zeros(1)),
                  richardson=cfg.linearize_richardson)
    idx = _heading_indices(G.state_labels)
    return -ct.ss(G.A[np.ix_(idx, idx)], G.B[idx], G.C[:, idx], G.D)


def heading_analysis(cfg: AnalysisConfig, pose: Sequence[float] = POSTURE_POINT,
                     n_band: int = 21) -> dict:
    """Heading poles, C2 over the uncertainty band and the u1-loop margins.

    Returns
    -------
    dict
        ``poles`` (Σ1 closed loop with ``cfg.estimator``; with an observer
        also its channel-1 error poles), ``analytic`` (roots of s² + K2 s + K1,
        K1 = 1 + k1 γ1/μ1, K2 = k1 + γ1/μ1, then the observer's channel-1
        roots: the HGO's, or those of the HGO an observer such as the STA
        equals near e = 0; an observer without a known HGO equivalent: the
        design roots only, its own poles listed after them), ``max_relative_error``,
        ``hurwitz``, ``decoupling``, ``c2`` (``margin_linearized``: min of
        trace² − 4 det over the band, ``margin_c2_function``: ``c2_margin``,
        ``holds``, ``band`` of slopes with the poles at each end) and
        ``margins_u1`` (:func:`~nhcontrol.analysis.margins.siso_margins` of the
        Σ1 loop broken at u1).
    """
    g = cfg.bsmc_gains
    A, decoupling = heading_block(cfg, pose)
    slope = g.gamma1 / g.mu1
    analytic = np.roots([1.0, g.k1 + slope, 1.0 + g.k1 * slope]).astype(complex)
    poles = np.linalg.eigvals(A).astype(complex)
    hg = cfg.hgo_gains if cfg.entry.measures else None
    if hg is not None:
        from .observer import analytic_hgo_poles
        observer = analytic_hgo_poles(hg)[1:]
        n1 = len(observer) // 2  # channel 1's error poles: 2 (HGO), 3 (extended HGO)
        analytic = np.concatenate([analytic, observer[:n1]])
    if len(poles) == len(analytic):
        poles, rel = match_poles(poles, analytic)
    else:  # an observer without analytic poles: match the design's, list the rest after
        from scipy.optimize import linear_sum_assignment
        rows, cols = linear_sum_assignment(np.abs(poles[:, None] - analytic[None, :]))
        paired = rows[np.argsort(cols)]
        rest = np.setdiff1d(np.arange(len(poles)), paired)
        rel = float(np.max(np.abs(poles[paired] - analytic) / np.abs(analytic)))
        poles = np.concatenate([poles[paired], poles[rest]])

    return {"pose": list(pose), "poles": poles, "analytic": analytic,
            "max_relative_error": rel, "hurwitz": bool(np.max(poles.real) < 0),
            "margin_to_axis": float(-np.max(poles.real)), "decoupling": decoupling,
            "c2": c2_band(cfg, pose, n_band), "margins_u1": siso_margins(heading_loop(cfg, pose))}


def c2_band(cfg: AnalysisConfig, pose: Sequence[float] = POSTURE_POINT, n: int = 21) -> dict:
    """C2 from linearizations across the band γ1 × [1 − a1, 1 + a1] (state feedback).

    The slope nearest k1 (where K2² − 4K1 = (G − k1)² − 4 is smallest) is
    added to the grid when it lies inside the band.
    """
    from dataclasses import replace
    g = cfg.bsmc_gains
    factors = np.linspace(1 - g.a1, 1 + g.a1, n)
    inside = g.k1 * g.mu1 / g.gamma1
    if factors[0] < inside < factors[-1]:
        factors = np.sort(np.append(factors, inside))
    sf = cfg.state_feedback()
    rows = []
    for f in factors:
        cfg_f = replace(sf, gains={**cfg.gains, "gamma1": g.gamma1 * f})
        A = heading_block(cfg_f, pose)[0]
        disc = float(np.trace(A) ** 2 - 4 * np.linalg.det(A))
        rows.append((f * g.gamma1 / g.mu1, disc, np.linalg.eigvals(A).astype(complex)))
    k = int(np.argmin([r[1] for r in rows]))
    return {"margin_linearized": rows[k][1], "worst_slope": rows[k][0],
            "margin_c2_function": c2_margin(g), "holds": bool(rows[k][1] > 0),
            "band": [{"slope": s, "discriminant": d, "poles": p}
                     for s, d, p in (rows[0], rows[-1])]}
