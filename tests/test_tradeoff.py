"""The ε–noise trade-off: theory against hand calculations, the picker, the command."""

import json
import math
import re
from pathlib import Path

import control as ct
import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.signal import lfilter, ss2tf

from nhcontrol.analysis.tradeoff import (
    best_eps,
    chain_matrices,
    discretize,
    observer_chains,
    predicted_best_eps,
    predicted_velocity_rms,
    run_point,
    steady_covariance,
    tradeoff_sweep,
    velocity_bias,
    velocity_noise_std,
    white_noise_velocity_std,
)
from nhcontrol.blocks.estimators.sta import STA_TRACKING, sta_smooth
from nhcontrol.cli import main
from nhcontrol.sampled import sampled
from nhcontrol.systems.wmr import pose_coordinates

DOCS = Path(__file__).resolve().parents[1] / "docs" / "analysis.md"
H1, H2 = 6.0, 11.0  # the tracking HGO's channel 2 (h21, h22)


def _chain(eps, Ts, method="rk4"):
    A, b = chain_matrices(np.array([H1 / eps, H2 / eps**2]))
    return discretize(A, b, Ts, method)


def test_rk4_discretization_is_the_sampled_blocks_step():
    A, b = chain_matrices(np.array([H1 / 0.01, H2 / 0.01**2]))
    lin = ct.linearize(sampled(ct.ss(A, b, np.eye(2), 0), 1e-3), np.zeros(2), np.zeros(1))
    phi, gam = discretize(A, b, 1e-3)
    assert np.allclose(lin.A, phi, rtol=0, atol=1e-12 * np.abs(phi).max())
    assert np.allclose(lin.B, gam, rtol=0, atol=1e-12 * np.abs(gam).max())


@pytest.mark.parametrize("method", ["rk4", "zoh"])
def test_lyapunov_noise_gain_tends_to_the_sigma_over_eps_law(method):
    # Ts ≪ ε: the held noise is white (q = σ² Ts) and var ξ̂2 = q h2²/(2 h1 ε³)
    sigma, Ts = 1e-3, 1e-6
    for eps in (0.05, 0.01):
        phi, gam = _chain(eps, Ts, method)
        var = steady_covariance(phi, sigma**2 * gam @ gam.T)[1, 1]
        law = white_noise_velocity_std(sigma, eps, H1, H2, Ts)
        assert math.sqrt(var) == pytest.approx(law, rel=2e-3)
    assert law == pytest.approx(sigma / eps * H2 / math.sqrt(2 * H1) * math.sqrt(Ts / eps))


def test_steady_covariance_against_scipy_and_a_noise_run():
    phi, gam = _chain(0.01, 1e-3)
    P = steady_covariance(phi, gam @ gam.T)
    scale = np.diag([1.0, 0.01])  # scipy's solver is well conditioned once ξ̂2 is scaled by ε
    from scipy.linalg import solve_discrete_lyapunov
    Ps = solve_discrete_lyapunov(scale @ phi @ np.linalg.inv(scale), scale @ gam @ gam.T @ scale)
    assert np.allclose(scale @ P @ scale, Ps, rtol=1e-9)
    # the same recursion driven by unit noise: sample variance of ξ̂2 (5 % at 2e5 samples)
    num, den = ss2tf(phi, gam, np.array([[0.0, 1.0]]), 0)
    y = lfilter(num[0], den, np.random.default_rng(1).standard_normal(200_000))[1000:]
    assert y.var() == pytest.approx(P[1, 1], rel=0.05)


def test_velocity_noise_reads_both_channels_through_eta():
    # circle (η = 1): v̂ = ξ̂22 + η ξ̂12, the chains driven by δθ and δξ21, whose
    # gradient in (x, y, θ) is read off the normal form's own pose_coordinates
    eps, sigma, Ts, th = 0.01, 1e-3, 1e-3, 0.3
    pose = np.array([np.sin(th), -np.cos(th), th])  # η = 1, ξ21 = 0
    eta = pose_coordinates(*pose)[0]
    h = 1e-6
    grad = np.array([(pose_coordinates(*(pose + h * e))[1] - pose_coordinates(*(pose - h * e))[1])
                     / (2 * h) for e in np.eye(3)])
    assert eta == pytest.approx(1.0) and grad == pytest.approx([np.cos(th), np.sin(th), -eta])
    rng = np.random.default_rng(2)
    d = sigma * rng.standard_normal((3, 200_000))
    v = 0.0
    for k, noise in enumerate((d[2], grad @ d)):
        A, b = chain_matrices(observer_chains("circle", "hgo", eps)[k])
        phi, gam = discretize(A, b, Ts)
        num, den = ss2tf(phi, gam, np.array([[0.0, 1.0]]), 0)
        v = v + (eta if k == 0 else 1.0) * lfilter(num[0], den, noise)
    assert v[1000:].std() == pytest.approx(velocity_noise_std("circle", "hgo", eps, sigma, Ts),
                                           rel=0.05)
    # posture (η = 0): channel 2 alone
    phi, gam = discretize(*chain_matrices(observer_chains("posture", "hgo", eps)[1]), Ts)
    alone = math.sqrt(steady_covariance(phi, sigma**2 * gam @ gam.T)[1, 1])
    assert velocity_noise_std("posture", "hgo", eps, sigma, Ts) == pytest.approx(alone)


def test_unstable_sampled_observer_has_infinite_noise_gain():
    # RK4 at Ts = 1 ms: the ε = 0.001 HGO's poles (|λ| = 3317 rad/s) leave its region
    assert velocity_noise_std("circle", "hgo", 0.001, 1e-3) == math.inf
    assert math.isfinite(velocity_noise_std("circle", "hgo", 0.001, 1e-3, method="zoh"))


def test_velocity_bias_by_hand():
    d = 50.0  # 2 P4,0 |τd| = 2 · 5 · 5 m/s²
    assert velocity_bias("circle", "hgo", 0.01) == pytest.approx(0.01 * 6 / 11 * d)
    assert velocity_bias("circle", "hgo", 0.005) == pytest.approx(0.005 * 6 / 11 * d)
    # STA: its own smoothed injection balances d (k22 φ2(e) = d), then e2 = k21 φ1(e)
    eps = 0.01
    delta = eps**2 / 2
    k21, k22 = STA_TRACKING["k21"], STA_TRACKING["k22"]
    e = brentq(lambda e: k22 * sta_smooth(e, delta)[1] - d, 0.0, 10 * delta)
    assert velocity_bias("circle", "sta", eps) == pytest.approx(k21 * sta_smooth(e, delta)[0],
                                                                 rel=1e-9)


def test_predicted_best_eps_is_the_closed_form_minimum():
    # posture (η = 0), Ts ≪ ε: minimize ε² c²/2 + q h2²/(2 h1 ε³), c = (h1/h2) d:
    # ε*⁵ = 3 σ² Ts h2⁴ / (2 h1³ d²), with the posture's h21 = 2, h22 = 6
    Ts, h1, h2, d = 1e-6, 2.0, 6.0, 50.0
    for sigma in (1e-4, 1e-3):
        closed = (3 * sigma**2 * Ts * h2**4 / (2 * h1**3 * d**2)) ** 0.2
        got = predicted_best_eps("posture", "hgo", sigma, bounds=(1e-4, 0.1), Ts=Ts)
        assert got == pytest.approx(closed, rel=0.03)  # the 241-point grid's spacing


def test_best_eps_on_a_synthetic_surface():
    eps = np.geomspace(1e-3, 0.1, 11)
    for sigma in (1e-4, 1e-3, 3e-3):
        err = 2 * eps + 0.5 * sigma / eps  # minimum at √(σ/4)
        pick = best_eps(eps, err)
        assert pick["eps"] == eps[np.argmin(err)] and not pick["at_edge"]
        assert pick["refined_eps"] == pytest.approx(math.sqrt(sigma / 4), rel=0.1)
    err = list(2 * eps + 0.5e-3 / eps)
    err[np.argmin(err)] = None  # a diverged run is skipped
    assert best_eps(eps, err)["eps"] != eps[np.argmin(2 * eps + 0.5e-3 / eps)]
    assert best_eps(eps, [None] * len(eps))["eps"] is None
    assert best_eps(eps, 2 * eps)["at_edge"]


def test_bad_grids_and_names_are_refused():
    with pytest.raises(ValueError, match="eps grid"):
        tradeoff_sweep(eps=[0.01, -1.0])
    with pytest.raises(ValueError, match="estimators must be among"):
        tradeoff_sweep(estimators=["ekf"])
    with pytest.raises(ValueError, match="window"):
        tradeoff_sweep(window=1.0)


def test_tradeoff_options_need_the_flag(capsys, tmp_path):
    assert main(["analyze", "--tradeoff-eps", "0.01", "--out", str(tmp_path / "a")]) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if "compiling" not in ln]
    assert len(lines) == 1 and "--tradeoff-eps applies only with --tradeoff" in lines[0]


@pytest.mark.slow  # a tiny sweep through the command, ~30 s cold; the API tests cover the rest
def test_analyze_tradeoff_writes_its_files(tmp_path, capsys):
    out = tmp_path / "tr"
    assert main(["analyze", "--reference", "posture", "--tradeoff",
                 "--tradeoff-references", "posture", "--tradeoff-estimators", "hgo",
                 "--tradeoff-eps", "0.001,0.01", "--tradeoff-noise", "0,0.001",
                 "--tradeoff-t-final", "1", "--out", str(out)]) == 0
    assert "trade-off: 4 runs" in capsys.readouterr().out
    table = json.loads((out / "analysis.json").read_text())["tradeoff"]
    runs = table["runs"]
    assert len(runs) == 4 and (out / "tradeoff_posture.png").stat().st_size > 0
    assert len((out / "tradeoff.csv").read_text().splitlines()) == 5
    # ε = 0.001 is beyond RK4's region at 1 ms: diverged, a result; the best is then 0.01
    assert all(r["diverged"] == (r["eps"] == 0.001) for r in runs)
    assert all(b["eps"] == 0.01 for b in table["best_eps"])
    assert len(table["theory"]) == 4
    documented = re.findall(r"^\| `(tradeoff[a-z_0-9.\[\]]*)`", DOCS.read_text(), re.M)
    assert len(documented) >= 5
    for key in documented:  # every documented key of the section is in the file
        node = {"tradeoff": table}
        for part in key.replace("[]", "").split("."):
            node = node[0] if isinstance(node, list) else node
            assert part in node, key
            node = node[part]
    assert {"method", "message", "v_error_rms"} <= set(runs[0])


@pytest.mark.slow
@pytest.mark.parametrize("eps, sigma", [(0.01, 0.0), (0.005, 0.0), (0.01, 1e-3), (0.004, 1e-3)])
def test_measured_velocity_error_matches_theory(eps, sigma):
    # the closed loop on the circle: RMS of v − v̂ over 5-10 s against the bias
    # amplitude/√2 and the sampled observer's noise gain, in quadrature
    # (the full grid: 0.97-1.07 of the prediction for ε ≥ 0.004, docs/analysis.md)
    row = run_point("circle", "hgo", eps, sigma, t_final=10.0)
    assert row["v_error_rms"] == pytest.approx(
        predicted_velocity_rms("circle", "hgo", eps, sigma), rel=0.1)
