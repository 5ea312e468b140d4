"""Linear analysis: HGO poles, error coordinates, Hurwitz checks, margins, `nhcontrol analyze`."""

import json
import math
import re
from pathlib import Path

import control as ct
import numpy as np
import pytest

from nhcontrol.analysis import AnalysisConfig, analysis_loop, analyze, linearize, write_analysis
from nhcontrol.analysis.frames import error_plant, reference_rate, reference_state
from nhcontrol.analysis.loops import (
    aux_law,
    close_loop,
    linearizing_layer,
    operating_point,
    rescaled_loop,
)
from nhcontrol.analysis.margins import (
    _mu_2x2,
    _mu_upper,
    frequency_grid,
    is_hurwitz,
    mimo_disk_margin,
    siso_loop,
    siso_margins,
    stable_gain_interval,
)
from nhcontrol.analysis.observer import analytic_hgo_poles, eps_sweep, hgo_pole_check
from nhcontrol.analysis.posture import heading_analysis
from nhcontrol.blocks.bsmc import BSMCGains, bsmc_controller, c2_margin
from nhcontrol.blocks.estimators import HGO_POSTURE, HGO_TRACKING
from nhcontrol.blocks.plant import wmr_plant
from nhcontrol.blocks.references import circle
from nhcontrol.cli import main
from nhcontrol.systems.wmr import WMRParameters, normal_form, normal_form_inverse

OMEGA = frequency_grid(400)  # coarse grid: margins to ~1e-4, tests stay short
DOCS = Path(__file__).resolve().parents[1] / "docs" / "analysis.md"


@pytest.fixture(scope="module")
def tracking():
    """The nominal circle with the HGO: operating point (the origin) and loops."""
    cfg = AnalysisConfig("tracking", "hgo")
    loop = analysis_loop(cfg)
    return cfg, loop, operating_point(loop, cfg)


@pytest.fixture(scope="module")
def tracking_report(tmp_path_factory):
    cfg = AnalysisConfig("tracking", "hgo")
    analysis = analyze(cfg, eps_values=(0.003, 0.01), omega=OMEGA)
    out = tmp_path_factory.mktemp("analyze")
    return analysis, write_analysis(analysis, out), out


def _channel_loop(cfg, brk, j, x_op):
    bl = analysis_loop(cfg, brk, (j,))
    return linearize(bl, x_op, bl.output(0.0, x_op, np.zeros(1)))


# ------------------------------------------------------------------ HGO poles

@pytest.mark.parametrize("gains", [
    HGO_TRACKING, HGO_POSTURE,
    dict(h11=2.0, h12=3.0, h21=6.0, h22=11.0, eps1=0.01, eps2=0.03, L_eta=7.0)])
def test_hgo_error_poles_match_the_analytic_roots(gains):
    """Linearized estimation-error poles = −Lη and roots(s² + hi1 s + hi2)/εi, to 1e-6."""
    check = hgo_pole_check(gains)
    assert check["max_relative_error"] < 1e-6
    np.testing.assert_allclose(check["poles"], analytic_hgo_poles(gains), rtol=1e-6)
    assert check["decoupling"] < 1e-8  # the error coordinates really decouple from δx
    assert check["hurwitz"]
    assert check["margin_to_axis"] == pytest.approx(gains["L_eta"], rel=1e-6)


def test_hgo_poles_scale_as_one_over_eps():
    rows = eps_sweep(HGO_TRACKING, (0.001, 0.01, 0.1))
    base = np.concatenate([np.roots([1, 2, 3]), np.roots([1, 6, 11])])
    for row in rows:
        got = sorted(row["scaled_poles"], key=lambda s: (round(s.real, 6), s.imag))
        np.testing.assert_allclose(got, sorted(base, key=lambda s: (round(s.real, 6), s.imag)),
                                   rtol=1e-6)
        assert row["poles"][0] == pytest.approx(-HGO_TRACKING["L_eta"], rel=1e-6)


# ------------------------------------------------------- error coordinates

def test_error_plant_is_the_plant_block_in_error_coordinates(rng):
    """ė of the error block = d/dt [T(x) − zr(t)] along the plant block (central differences)."""
    p = WMRParameters().scaled(1.1)
    plant, ep, path = wmr_plant(p), error_plant(p), circle()
    for _ in range(20):
        t = rng.uniform(0, 100)
        ref = path(t)
        e = rng.normal(0, [0.1, 0.2, 0.1, 0.1, 0.05])
        tau = rng.uniform(-1, 1, 2)
        x = normal_form_inverse(reference_state(ref) + e, p.array)
        xdot = plant.dynamics(t, x, np.concatenate([tau, [0, 0]]))
        h = 1e-6
        zdot = (normal_form(x + h * xdot, p.array) - normal_form(x - h * xdot, p.array)) / (2 * h)
        got = ep.dynamics(t, e, np.concatenate([tau, ref]))
        np.testing.assert_allclose(got, zdot - reference_rate(ref), rtol=1e-6, atol=1e-7)


def test_circle_error_loop_is_time_invariant_with_the_origin_as_equilibrium(tracking):
    cfg, loop, op = tracking
    assert op.found_by == "origin" and op.distance == 0.0
    # the reference's rounding (its zeros come out as ~1e-17) times the loop's largest
    # gain (max |A| = 1.5e6 s^-1): round-off is eps * max|A| = 3.4e-10
    A = linearize(loop, np.zeros(loop.nstates), []).A
    assert op.newton_step < 1e-12
    assert op.time_invariance < np.finfo(float).eps * np.max(np.abs(A))
    x = np.random.default_rng(1).normal(0, 1e-3, loop.nstates)
    f0 = loop.dynamics(0.0, x, [])
    for t in (3.0, 40.0, 125.0):  # the reference itself moves on: θr(t) = 0.05 t + π/2
        np.testing.assert_allclose(loop.dynamics(t, x, []), f0, rtol=1e-9, atol=1e-9)


# ---------------------------------------------------- closed-loop Hurwitz

def test_state_feedback_poles_contain_the_heading_design():
    """Σ1 inside the boundary layer: s² + (k1 + γ1/μ1) s + (1 + k1 γ1/μ1)."""
    cfg = AnalysisConfig("tracking", "state")
    loop = analysis_loop(cfg)
    op = operating_point(loop, cfg)
    ev = np.linalg.eigvals(linearize(loop, op.states, []).A)
    g = cfg.bsmc_gains
    G = g.gamma1 / g.mu1
    for root in np.roots([1, g.k1 + G, 1 + g.k1 * G]):
        assert np.min(np.abs(ev - root)) < 1e-6 * abs(root)
    assert is_hurwitz(linearize(loop, op.states, []).A)[0]


def test_hgo_loop_obeys_separation_and_is_hurwitz(tracking_report):
    cl = tracking_report[0].report["closed_loop"]
    assert cl["hurwitz"] and cl["max_real"] < -3.5
    assert cl["separation_residual"] < 1e-6
    assert cl["operating_point"]["inside_boundary_layers"]


def test_operating_point_under_parameter_mismatch_is_found_not_assumed():
    cfg = AnalysisConfig("tracking", "hgo", uncertainty=0.2)
    loop = analysis_loop(cfg)
    op = operating_point(loop, cfg)
    assert op.found_by == "control.find_operating_point"
    assert 0 < op.distance < 1e-4 and op.newton_step < 1e-9
    assert max(op.boundary_layer.values()) < 1e-3  # deep inside: sat is linear there
    assert is_hurwitz(linearize(loop, op.states, []).A)[0]


@pytest.mark.parametrize("brk", ["torque", "aux"])
def test_broken_loops_close_back_to_the_closed_loop(tracking, brk):
    cfg, loop, op = tracking
    closed = np.sort_complex(np.linalg.eigvals(linearize(loop, op.states, []).A))
    bl = analysis_loop(cfg, brk)
    G = linearize(bl, op.states, bl.output(0.0, op.states, np.zeros(2)))
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(close_loop(G))), closed,
                               rtol=1e-6)


def test_split_bsmc_gives_the_blocks_torque(rng):
    gains, p0 = BSMCGains(delta=0.01), WMRParameters()
    ctrl, law, layer = bsmc_controller(gains, p0), aux_law(gains), linearizing_layer(gains, p0)
    path = circle()
    for _ in range(20):
        ref = path(rng.uniform(0, 100))
        est = np.concatenate([ref[:3] + rng.normal(0, 0.05, 3), ref[3:5] + rng.normal(0, 0.1, 2)])
        u = law.output(0, [], np.concatenate([est, ref]))[:2]
        tau = layer.output(0, [], np.concatenate([est, u]))
        np.testing.assert_allclose(tau, ctrl.output(0, [], np.concatenate([est, ref]))[:2],
                                   rtol=1e-12, atol=1e-12)


# --------------------------------------------------------------- posture

def test_posture_heading_poles_and_c2_are_computed():
    h = heading_analysis(AnalysisConfig("posture", "state"))
    g = BSMCGains.posture()
    G = g.gamma1 / g.mu1
    np.testing.assert_allclose(sorted(np.real(h["poles"])),
                               sorted(np.roots([1, g.k1 + G, 1 + g.k1 * G])), rtol=1e-6)
    assert h["decoupling"] < 1e-9 and h["hurwitz"]
    assert h["c2"]["margin_linearized"] == pytest.approx(c2_margin(g), rel=1e-6)
    assert h["c2"]["holds"]


def test_c2_violation_is_reported():
    """γ1/μ1 = 5 ± 70 %: the band contains k1 = 2.5, where the heading poles are complex."""
    h = heading_analysis(AnalysisConfig("posture", "state", gains={"gamma1": 0.5}), n_band=5)
    assert not h["c2"]["holds"]
    assert h["c2"]["margin_linearized"] == pytest.approx(-4.0, abs=1e-6)
    assert h["c2"]["margin_c2_function"] == pytest.approx(-4.0)


# --------------------------------------------------------------- margins

def test_gain_margin_is_where_the_loop_goes_unstable(tracking):
    """The reported margins, checked in the time domain on both sides."""
    cfg, loop, op = tracking
    G = _channel_loop(cfg, "torque", 0, op.states)
    m = siso_margins(-G, OMEGA)
    up, low = m["gain_margin_upper"], m["gain_margin_lower"]
    assert 10 < up < 30 and 0 < low < 1e-3  # HGO at ε = 0.01: about 25.6 dB and −85 dB
    # the eigenvalue bisection lands on the frequency-domain margins
    np.testing.assert_allclose(stable_gain_interval(G), (low, up), rtol=1e-6)
    for k, stable in ((0.98 * up, True), (1.02 * up, False),
                      (1.02 * low, True), (0.98 * low, False)):
        # the nonlinear loop re-closed with the scaled gain, then linearized
        A = rescaled_loop(cfg, "torque", (0,), k, op.states).A
        assert is_hurwitz(A)[0] == stable, k
    # and the linear closed loop's response decays inside, grows outside
    for k, grows in ((0.98 * up, False), (1.02 * up, True)):
        sys = ct.ss(close_loop(G, k), np.zeros((G.nstates, 1)), np.eye(G.nstates), 0)
        resp = ct.initial_response(sys, np.linspace(0, 3, 3001), np.full(G.nstates, 1e-3))
        ratio = np.linalg.norm(resp.states[:, -1]) / np.linalg.norm(resp.states[:, 0])
        assert (ratio > 10) == grows and (ratio < 0.1) != grows


def test_channel_break_equals_closing_the_other_channel_of_the_mimo_break(tracking):
    cfg, loop, op = tracking
    bl = analysis_loop(cfg, "torque")
    G = linearize(bl, op.states, bl.output(0.0, op.states, np.zeros(2)))
    for j in (0, 1):
        a = siso_margins(siso_loop(G, j), OMEGA)
        b = siso_margins(-_channel_loop(cfg, "torque", j, op.states), OMEGA)
        for key in ("gain_margin_upper", "gain_margin_lower", "phase_margin", "stability_margin"):
            assert a[key] == pytest.approx(b[key], rel=1e-5), key


def test_mu_closed_form_equals_the_scaled_minimum(rng):
    from scipy.optimize import minimize_scalar
    for _ in range(50):
        M = rng.normal(size=(2, 2)) + 1j * rng.normal(size=(2, 2))

        def f(v, M=M):
            D = np.diag([math.exp(v), 1.0])
            return np.linalg.norm(D @ M @ np.linalg.inv(D), 2)

        best = minimize_scalar(f, bounds=(-15, 15), method="bounded", options=dict(xatol=1e-12))
        assert _mu_2x2(M) == pytest.approx(min(best.fun, f(0.0)), rel=1e-7)
        assert _mu_upper(M) <= np.linalg.norm(M, 2) * (1 + 1e-12)


def test_mimo_disk_margin_of_decoupled_loops_is_the_worst_siso_one():
    s = ct.tf("s")
    L1, L2 = 4 / (s * (s + 2)), 10 * (s + 1) / (s * (s + 0.5) * (s + 5))
    L = ct.append(ct.ss(L1), ct.ss(L2))
    siso = [ct.disk_margins(Li, OMEGA)[0] for Li in (L1, L2)]
    mimo = mimo_disk_margin(L, OMEGA)
    assert mimo["alpha"] == pytest.approx(min(siso), rel=1e-3)


def test_mimo_disk_margin_slycot_is_primary_and_the_mu_bound_agrees(tracking_report):
    pytest.importorskip("slycot", reason="the analysis extra (slycot) is not installed")
    for report in (tracking_report[0].report["margins"]["torque"]["mimo"]["disk"],
                   mimo_disk_margin(ct.append(ct.ss(4 / (ct.tf("s") * (ct.tf("s") + 2))),
                                              ct.ss(1 / (ct.tf("s") + 0.2))), OMEGA)):
        assert report["method"] == "control.disk_margins (slycot ab13md)"
        assert report["alpha"] == pytest.approx(report["mu_bound_alpha"], rel=1e-6)


def test_mimo_disk_margin_is_below_loop_at_a_time(tracking_report):
    t = tracking_report[0].report["margins"]["torque"]
    alphas = [c["disk"]["alpha"] for c in t["channels"]]
    mimo = t["mimo"]["disk"]
    assert mimo["unstructured_alpha"] <= mimo["alpha"] * (1 + 1e-9)
    assert mimo["alpha"] <= min(alphas) * (1 + 1e-6)


def test_hgo_costs_torque_margin_and_recovers_it_as_eps_shrinks(tracking_report):
    r = tracking_report[0].report
    hgo, state = r["comparison"]["hgo"], r["comparison"]["state"]
    assert math.isinf(state["torque.tau_r"]["gain_margin_upper"])  # no phase crossover
    assert hgo["torque.tau_r"]["gain_margin_upper"] < 30
    assert hgo["torque.tau_r"]["phase_margin"] < state["torque.tau_r"]["phase_margin"]
    # at the auxiliary inputs the observer is fed the applied torque: no difference
    assert hgo["aux.u1"]["phase_margin"] == pytest.approx(state["aux.u1"]["phase_margin"],
                                                          rel=1e-6)
    pm = {row["eps"]: row["tau_r"]["phase_margin"] for row in r["eps_sweep"]}
    assert pm[0.003] > pm[0.01]
    for ch in r["margins"]["torque"]["channels"]:
        assert ch["time_domain"]["upper"]["consistent"] and ch["time_domain"]["lower"]["consistent"]
        assert ch["nyquist"]["closed_loop_unstable_predicted"] == 0


# --------------------------------------------------------------- output

def test_analysis_json_has_the_documented_keys(tracking_report):
    analysis, written, out = tracking_report
    names = {p.name for p in written}
    assert {"analysis.json", "hgo_poles.png", "closed_loop_poles.png", "bode_torque.png",
            "nyquist_torque.png", "bode_aux.png", "nyquist_aux.png",
            "margins_vs_eps.png"} <= names
    report = json.loads((out / "analysis.json").read_text())
    documented = re.findall(r"^\| `([a-z_0-9.\[\]]+)`", DOCS.read_text(), re.M)
    assert len(documented) > 20
    for key in documented:
        if key.startswith(("heading", "margins_skipped", "tradeoff")):
            continue  # posture / unstable-loop keys; the sweep's (test_tradeoff checks them)
        node = report
        for part in key.replace("[]", "").split("."):
            node = node[0] if isinstance(node, list) else node
            assert part in node, key
            node = node[part]


@pytest.mark.slow  # long; runs with -m slow
def test_cli_posture_writes_json_and_figures(tmp_path, capsys):
    assert main(["analyze", "--reference", "posture", "--estimator", "state",
                 "--eps-sweep", "0.01", "--out", str(tmp_path)]) == 0
    assert "C2 holds" in capsys.readouterr().out
    report = json.loads((tmp_path / "analysis.json").read_text())
    assert report["heading"]["c2"]["holds"] and report["observer"]["hurwitz"]
    for name in ("hgo_poles.png", "heading_poles.png", "bode_heading.png",
                 "nyquist_heading.png"):
        assert (tmp_path / name).stat().st_size > 1000


@pytest.mark.parametrize("argv, message", [
    (["--gain", "k1=0"], "BSMC gain k1 must be finite and > 0"),
    (["--gain", "kk=1"], "unknown BSMC gain"),
    (["--observer", "h22=-1"], "not Hurwitz"),
    (["--eps-sweep", "0.01,-1"], "eps must be a finite number > 0")])
def test_cli_bad_gains_give_one_line_errors(tmp_path, capsys, argv, message):
    assert main(["analyze", "--reference", "posture", *argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err


# ------------------------------------------- any registered observer: the STA

@pytest.fixture(scope="module")
def sta_report(tmp_path_factory):
    """The nominal circle with the super-twisting observer (its linearization at e = 0)."""
    cfg = AnalysisConfig("tracking", "sta")
    analysis = analyze(cfg, omega=OMEGA)
    out = tmp_path_factory.mktemp("analyze_sta")
    return analysis, write_analysis(analysis, out), out


def test_analysis_takes_the_registered_continuous_estimators():
    from nhcontrol.analysis.loops import analysis_estimators
    assert analysis_estimators() == ["state", "hgo", "ehgo", "sta"]  # not the discrete ekf


def test_sta_error_poles_are_the_equivalent_hgo_roots(sta_report):
    """The STA block's own linearized error poles = the analytic roots of its equivalent HGO."""
    from nhcontrol.blocks.estimators import STA_TRACKING
    from nhcontrol.blocks.estimators.sta import sta_equivalent_hgo
    obs = sta_report[0].report["observer"]
    hgo = sta_equivalent_hgo(STA_TRACKING)
    assert hgo["eps1"] == pytest.approx(math.sqrt(2e-4)) and hgo["h22"] == 2 * STA_TRACKING["k22"]
    assert obs["equivalence"]["hgo"] == hgo and "sqrt(2 delta)" in obs["equivalence"]["rule"]
    assert obs["observer_gains"] == STA_TRACKING and obs["richardson"]
    assert obs["max_relative_error"] < 1e-8 and obs["decoupling"] < 1e-8
    np.testing.assert_allclose(_complex(obs["analytic"]), analytic_hgo_poles(hgo), rtol=1e-12)
    assert obs["hurwitz"] and obs["margin_to_axis"] == pytest.approx(5.0, rel=1e-8)
    # ... and the docstring's numbers: about −474 ± 809j and −119 ± 202j rad/s
    assert np.min(np.abs(_complex(obs["poles"]) - (-474.34 + 809.32j))) < 0.01
    assert obs["eps_sweep"] is None and "uses_eps" in obs["eps_sweep_skipped"]


def _complex(pairs):
    """[[re, im], ...] (a JSON-ready report) or a complex array, as a complex array."""
    if np.iscomplexobj(pairs):
        return np.asarray(pairs)
    a = np.asarray(pairs, float).reshape(-1, 2)
    return a[:, 0] + 1j * a[:, 1]


def test_sta_loop_is_hurwitz_separates_and_equals_the_equivalent_hgo_loop(sta_report):
    from nhcontrol.analysis.observer import match_poles
    from nhcontrol.analysis.report import closed_loop_poles
    analysis = sta_report[0]
    r, cfg = analysis.report, analysis.config
    cl = r["closed_loop"]
    assert cl["hurwitz"] and cl["max_real"] < -3.5
    assert cl["operating_point"]["found_by"] == "origin"
    assert cl["separation_residual"] < 1e-8
    assert r["settings"]["eps"] is None and r["settings"]["linearization"] == "richardson"
    assert r["eps_sweep"] is None and r["eps_sweep_skipped"]
    # the linearized STA loop is the loop of the HGO with ε = √(2δ), hi1 = ki1, hi2 = 2 ki2
    hgo = AnalysisConfig("tracking", "hgo", observer=cfg.hgo_gains)
    sec, x_op = closed_loop_poles(hgo)
    assert match_poles(_complex(cl["poles"]), sec["poles"])[1] < 1e-8
    m_hgo = siso_margins(-_channel_loop(hgo, "torque", 0, x_op), OMEGA)
    m_sta = r["margins"]["torque"]["channels"][0]
    for key in ("gain_margin_upper", "phase_margin", "stability_margin"):
        assert m_sta[key] == pytest.approx(m_hgo[key], rel=1e-6), key


def test_sta_margins_are_computed_and_checked(sta_report):
    r = sta_report[0].report
    # (at aux.u1 the open-loop double integrator splits by round-off, ±5e-7 real or
    # imaginary, so its Nyquist count and a ~1e-15 "lower margin" are not results)
    for ch in r["margins"]["torque"]["channels"]:
        assert ch["nyquist"]["closed_loop_unstable_predicted"] == 0
        assert ch["time_domain"]["upper"]["consistent"] and ch["time_domain"]["lower"]["consistent"]
        up = ch["time_domain"]["stable_gain_interval"][1]
        assert up == pytest.approx(ch["gain_margin_upper"], rel=1e-6)
    torque = r["comparison"]["sta"]
    assert 10 < torque["torque.tau_r"]["gain_margin_upper_db"] < 25  # 18.4 dB (HGO: 25.6)
    assert 0.5 < torque["torque.mimo_disk_alpha"] < 1.0  # 0.84 (HGO 1.01, state 1.88)
    assert torque["torque.mimo_disk_alpha"] < r["comparison"]["state"]["torque.mimo_disk_alpha"]
    # at the auxiliary inputs the observer error is uncontrollable: state feedback's margins
    assert torque["aux.u1"]["phase_margin"] == pytest.approx(
        r["comparison"]["state"]["aux.u1"]["phase_margin"], rel=1e-6)
    names = {p.name for p in sta_report[1]}
    assert {"analysis.json", "hgo_poles.png", "bode_torque.png", "nyquist_aux.png"} <= names
    assert "margins_vs_eps.png" not in names  # no ε to sweep


def test_sta_posture_heading_analysis():
    cfg = AnalysisConfig("posture", "sta")
    h = heading_analysis(cfg, n_band=5)
    g = cfg.bsmc_gains
    G = g.gamma1 / g.mu1
    design = np.roots([1, g.k1 + G, 1 + g.k1 * G])
    channel1 = analytic_hgo_poles(cfg.hgo_gains)[1:3]  # the equivalent HGO's, −118.6 ± 202.3j
    np.testing.assert_allclose(_complex(h["analytic"]), np.concatenate([design, channel1]))
    assert h["max_relative_error"] < 1e-8 and h["decoupling"] < 1e-9 and h["hurwitz"]
    assert h["c2"]["holds"] and h["margins_u1"]["phase_margin"] > 80


def test_cli_analyzes_the_sta(tmp_path, capsys):
    assert main(["analyze", "--reference", "posture", "--estimator", "sta",
                 "--observer", "delta=4e-4", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "posture / sta; sta error poles Hurwitz" in out and "C2 holds" in out
    report = json.loads((tmp_path / "analysis.json").read_text())
    assert report["settings"]["estimator"] == "sta"
    assert report["settings"]["observer"]["delta"] == 4e-4
    assert report["observer"]["equivalence"]["hgo"]["eps1"] == pytest.approx(math.sqrt(8e-4))
    assert report["observer"]["max_relative_error"] < 1e-8
    assert report["heading"]["hurwitz"] and report["heading"]["max_relative_error"] < 1e-8
    assert (tmp_path / "hgo_poles.png").stat().st_size > 1000


def test_discrete_estimator_is_refused():
    with pytest.raises(ValueError, match=r"cannot take the 'ekf' estimator: it is discrete-time"
                                         r".*it takes: state, hgo, ehgo, sta$") as err:
        AnalysisConfig("tracking", "ekf")
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match="unknown estimator 'kalman'; registered: state"):
        AnalysisConfig("tracking", "kalman")


def test_cli_refuses_a_discrete_estimator(capsys):
    assert main(["analyze", "--estimator", "ekf"]) == 2
    assert "invalid choice: 'ekf' (choose from 'state', 'hgo', 'ehgo', 'sta')" in \
        capsys.readouterr().err


def test_estimator_that_is_not_a_normal_form_observer_is_refused():
    from nhcontrol import ESTIMATORS
    from nhcontrol.blocks.estimators import ESTIMATE_SIGNALS, ESTIMATOR_INPUTS
    from nhcontrol.registry import EstimatorEntry
    block = ct.nlsys(lambda t, x, u, p: -x, lambda t, x, u, p: np.zeros(5), name="estimator",
                     inputs=list(ESTIMATOR_INPUTS), outputs=list(ESTIMATE_SIGNALS),
                     states=["a", "b", "c", "d", "e"])
    ESTIMATORS.register(EstimatorEntry("lagged", build=lambda spec: block))
    try:
        with pytest.raises(ValueError, match="'lagged' estimator: its block is not a normal-form "
                                             "observer .* it takes: state, hgo, ehgo, sta$"):
            AnalysisConfig("tracking", "lagged")
    finally:
        ESTIMATORS.unregister("lagged")


@pytest.mark.parametrize("kwargs, message", [
    ({"eps": 0.01}, "eps does not apply to the 'sta' estimator"),
    ({"observer": {"h11": 2.0}}, ("unknown observer gain(s) ['h11'] for the 'sta' estimator; "
                                  "known: k11, k12, k21, k22, delta, L_eta")),
    ({"observer": {"delta": 0.0}}, "STA gain delta must be > 0")])
def test_sta_bad_settings_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        AnalysisConfig("tracking", "sta", **kwargs)


def test_cli_refuses_eps_with_the_sta(tmp_path, capsys):
    assert main(["analyze", "--estimator", "sta", "--eps", "0.01", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "eps does not apply to the 'sta' estimator" in err and "\n" not in err
