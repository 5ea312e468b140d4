"""The sensors of issue 16: noisy pose, pose at its own rate (latency, dropouts), encoders,
and the odometry estimator that reads them.

``python tests/test_sensors.py`` prints the table of docs/sensors.md.
"""

import math
import warnings

import control as ct
import numpy as np
import pytest

from nhcontrol.blocks.estimators import odometry_estimator
from nhcontrol.blocks.estimators.discrete import form_of
from nhcontrol.blocks.sensors import (
    ENCODER_OUTPUTS,
    NoiseSequence,
    dropout_table,
    encoders,
    pose_sensor,
    sensor,
    wheel_angles,
)
from nhcontrol.exceptions import ParameterError, SimulationError
from nhcontrol.loop import LOOP_OUTPUTS
from nhcontrol.sampled import sampled
from nhcontrol.simulate import LoopSetup, blocks_of, run_loop
from nhcontrol.spec import initial_state, resolve

TS = 1e-3


def sensor_loop(reference="circle", estimator="hgo", pose=None, counts=None, Ts=TS,
                sensor_block=None, discrete=None, **kw):
    """A sampled loop of the registered blocks with the issue's sensors wired by hand.

    ``pose``: settings of :func:`pose_sensor` (period, latency, dropout) that
    replace the plain sensor; ``counts``: add wheel encoders; ``sensor_block``:
    this block as the sensor; ``discrete``: the estimator's discrete form,
    stepped by this method.
    """
    spec = resolve(reference, estimator=estimator, sample_time=Ts, **kw)
    blocks = blocks_of(spec)
    if discrete is not None:
        blocks["estimator"] = form_of(spec.estimator)(spec, Ts, discrete)
    if sensor_block is not None:
        blocks["sensor"] = sensor_block
    if pose is not None:
        blocks["sensor"] = pose_sensor(Ts, noise_std=spec.noise, seed=spec.seed,
                                       t_final=spec.t_final, pose0=spec.xhat0, **pose)
    if counts:
        blocks["others"] = [wheel_angles(), encoders(counts, Ts)]
    parts = [b for v in blocks.values() for b in (v if isinstance(v, list) else [v])]
    parts = [sampled(b, Ts) for b in parts]
    provided = {s for b in parts for s in b.output_labels}
    outs = [s for s in LOOP_OUTPUTS if s in provided]
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "Unused output", UserWarning)
        loop = ct.interconnect(parts, inplist=[], outlist=outs, outputs=outs, name="closed_loop")
    x0 = initial_state(loop, plant=spec.system.initial_state(spec.x0, spec.true))
    return LoopSetup(loop, x0, spec)


def run(setup, dt=0.01, method="LSODA"):
    """python-control's stepping of the sampled loop (method names its solver, unused)."""
    t = np.arange(0.0, setup.spec.t_final + 0.5 * dt, dt)
    return run_loop(setup, t, method=method)


def ramp(t):
    return np.vstack([t, 2 * t, 3 * t])


def step_block(block, t, u):
    return ct.input_output_response(block, t, u, getattr(block, "initial_state", 0)).outputs


# ---------------------------------------------------------------- noisy pose sensor

def test_noisy_sensor_reads_the_cells_of_noise_sequence():
    s = sensor([0.01, 0.02, 0.003], seed=7, Ts=TS, t_final=3.0)
    assert s.kernels is not None and s.kernels.rhs is None
    seq = NoiseSequence([0.01, 0.02, 0.003], TS, 7)
    u = np.array([1.0, -2.0, 0.5])
    times = np.concatenate([np.random.default_rng(1).uniform(0, 3.0, 400),
                            np.arange(0, 3.0, TS)[::97], [0.0049, 0.005, 3.0]])
    for t in times:
        np.testing.assert_array_equal(s.output(t, [], u), u + seq(t))
    assert np.all(np.isnan(s.output(3.0 + 20 * TS, [], u)))  # past the table, not reused
    # σ is a param that scales the same draws
    scaled = s.output(1.2345, [], u, params=dict(sensor_std_x=0.1, sensor_std_y=0.02,
                                                  sensor_std_theta=0.003))
    assert scaled[0] - u[0] == pytest.approx(10 * (seq(1.2345)[0]), rel=1e-12)
    with pytest.raises(ParameterError, match="sensor_std"):
        s.output(0.0, [], u, params=dict(sensor_std_y=-1.0))
    with pytest.raises(ValueError, match="t_final"):
        sensor(0.01, t_final=-1.0)


def old_sensor(std, seed, Ts):
    """The closure sensor this module replaced: u + NoiseSequence(t)."""
    noise = NoiseSequence(np.full(3, std), Ts, seed)
    return ct.nlsys(None, lambda t, x, u, prm: u[:3] + noise(t), name="sensor",
                    inputs=["x", "y", "theta"], outputs=["x_meas", "y_meas", "theta_meas"])


def hgo_noise_run(sensor_block=None):
    return run(sensor_loop(estimator="hgo", noise=1e-3, t_final=0.4, sensor_block=sensor_block))


def test_noisy_run_is_the_run_of_the_closure_sensor():
    """The compiled sensor changes no number of a noisy run (python-control's path)."""
    new = hgo_noise_run()
    old = hgo_noise_run(old_sensor(1e-3, 0, TS))
    assert new.params["method"] == old.params["method"] == "sampled"
    np.testing.assert_array_equal(new.states, old.states)
    np.testing.assert_array_equal(new.outputs, old.outputs)


@pytest.mark.slow
def test_noisy_run_on_the_default_path_is_unchanged():
    """``nhcontrol.simulate`` with noise, on whichever path it picks, as the closure sensor."""
    import nhcontrol
    new = nhcontrol.simulate("circle", estimator="hgo", noise=1e-3, t_final=0.4)
    old = hgo_noise_run(old_sensor(1e-3, 0, TS))
    np.testing.assert_allclose(new.states, old.states, rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------- pose sensor with a rate

def test_pose_sensor_delivery_times_and_values():
    """Period 3 samples, latency 5: the pose of sample k appears at k + 5, then is held."""
    t = np.arange(0, 0.04, TS)
    ps = pose_sensor(TS, period=3 * TS, latency=5 * TS, pose0=(9.0, 8.0, 7.0))
    assert ps.dt == TS and ps.nstates == 3 + 3 * 2  # ceil(5/3) slots in the delay line
    assert ps.kernels.feedthrough is False
    y = step_block(ps, t, ramp(t))
    j = np.arange(t.size)
    fresh = (j >= 5) & ((j - 5) % 3 == 0)
    np.testing.assert_array_equal(y[3], fresh.astype(float))
    np.testing.assert_allclose(y[:3, :5], np.tile([[9.0], [8.0], [7.0]], 5))
    last = np.maximum.accumulate(np.where(fresh, j, 0))  # the sample of the last delivery
    taken = (last - 5) * TS
    np.testing.assert_allclose(y[:3, 5:], ramp(taken)[:, 5:], rtol=1e-12, atol=1e-15)


def test_pose_sensor_without_latency_reads_the_input_and_adds_the_noise_cells():
    t = np.arange(0, 0.05, TS)
    u = ramp(t)
    plain = step_block(sampled(sensor(0.01, seed=4, Ts=TS, t_final=0.05), TS), t, u)
    every = pose_sensor(TS, noise_std=0.01, seed=4, t_final=0.05)
    assert every.kernels.feedthrough is True and every.nstates == 3
    y = step_block(every, t, u)
    np.testing.assert_array_equal(y[:3], plain)
    assert np.all(y[3] == 1.0)
    # every 2nd sample, latency 3: value at j is the pose at j - 3 plus its cell
    seq = NoiseSequence([0.01] * 3, TS, 4)
    y = step_block(pose_sensor(TS, period=2 * TS, latency=3 * TS, noise_std=0.01, seed=4,
                               t_final=0.05), t, u)
    for j in range(3, t.size, 2):
        np.testing.assert_allclose(y[:3, j], u[:, j - 3] + seq(t[j - 3]), rtol=1e-13)
        np.testing.assert_array_equal(y[:3, j + 1] if j + 1 < t.size else y[:3, j], y[:3, j])


def test_pose_sensor_dropouts_hold_and_are_reproducible():
    t = np.arange(0, 2.0, TS)
    u = ramp(t)
    y = step_block(pose_sensor(TS, period=2 * TS, dropout=0.3, seed=11, t_final=2.0), t, u)
    again = step_block(pose_sensor(TS, period=2 * TS, dropout=0.3, seed=11, t_final=2.0), t, u)
    other = step_block(pose_sensor(TS, period=2 * TS, dropout=0.3, seed=12, t_final=2.0), t, u)
    np.testing.assert_array_equal(y, again)
    assert not np.array_equal(y[3], other[3])
    taken = np.arange(0, t.size, 2)
    lost = y[3, taken] == 0.0
    assert np.all(y[3, 1::2] == 0.0)  # no measurement between the instants
    # about 30 % of 1000 measurements lost: binomial sd 14.5, bracket of 4 sd
    assert abs(lost.sum() - 300) < 60
    # a lost measurement leaves the previous delivered value on the output
    for k in taken[1:][lost[1:]]:
        np.testing.assert_array_equal(y[:3, k], y[:3, k - 1])
    np.testing.assert_allclose(y[:3, taken[~lost]], u[:, taken[~lost]])
    # the probability is a param over the same draws: more loss loses a superset
    more = ct.input_output_response(
        pose_sensor(TS, period=2 * TS, dropout=0.3, seed=11, t_final=2.0), t, u,
        params=dict(sensor_dropout=0.6)).outputs
    assert np.all(more[3, taken] <= y[3, taken]) and (more[3, taken] == 0).sum() > 500
    draws = dropout_table(11, 10)
    assert draws[0] == 10 and np.all((0 <= draws[1:]) & (draws[1:] < 1))


def test_pose_sensor_bad_values():
    with pytest.raises(ValueError, match="period 0.0015 s is not a whole number >= 1"):
        pose_sensor(TS, period=1.5e-3)
    with pytest.raises(ValueError, match="period 1e-12 s"):
        pose_sensor(TS, period=1e-12)
    with pytest.raises(ValueError, match="latency"):
        pose_sensor(TS, latency=2.5e-3)
    with pytest.raises(ValueError, match="latency"):
        pose_sensor(TS, latency=-1e-3)
    with pytest.raises(ValueError, match="period"):
        pose_sensor(TS, period=0.0)
    with pytest.raises(ValueError, match="Ts"):
        pose_sensor(0.0)
    with pytest.raises(ValueError, match="dropout"):
        pose_sensor(TS, dropout=1.0)
    with pytest.raises(ValueError, match="noise_std"):
        pose_sensor(TS, noise_std=-0.1)
    with pytest.raises(ValueError, match="pose0"):
        pose_sensor(TS, pose0=(0.0, 1.0))
    ps = pose_sensor(TS)
    with pytest.raises(ParameterError, match="sensor_dropout"):
        ps.output(0.0, ps.initial_state, [0, 0, 0], params=dict(sensor_dropout=1.5))


# ---------------------------------------------------------------- encoders

def encoder_run(omega, counts, T=0.5):
    t = np.arange(0, T, TS)
    chain = ct.interconnect([sampled(wheel_angles(), TS), encoders(counts, TS)],
                            inplist=["omega_r", "omega_l"], outlist=list(ENCODER_OUTPUTS))
    u = np.vstack([np.full_like(t, omega[0]), np.full_like(t, omega[1])])
    return t, ct.input_output_response(chain, t, u, 0).outputs


def test_encoders_quantize_and_difference():
    counts = 1000
    step = 2 * math.pi / counts
    omega = (7.3, -2.1)
    t, y = encoder_run(omega, counts)
    for i, w in enumerate(omega):
        phi = w * t  # the held constant speed integrates exactly
        q = y[2 + i]
        np.testing.assert_allclose(q / step, np.round(q / step), atol=1e-9)  # whole counts
        assert np.all((phi - q > -1e-12) & (phi - q < step))
        speed = y[i]
        assert np.all(np.abs(speed[1:] - w) < step / TS + 1e-9)  # within one count a sample
        # exact on average: the sum telescopes to the last count
        assert abs(speed[1:].mean() - w) < step / t[-1]
        assert len(np.unique(np.round(speed[1:] / (step / TS)))) == 2  # two count levels
    with pytest.raises(ValueError, match="counts"):
        encoders(0, TS)
    with pytest.raises(ValueError, match="counts"):
        encoders(10.5, TS)
    with pytest.raises(ParameterError, match="enc_counts"):
        encoders(10, TS).output(0.0, [0, 0], [0, 0], params=dict(enc_counts=-3))


# ---------------------------------------------------------------- odometry

def test_odometry_dead_reckons_an_arc_between_fixes():
    Ts, v, w = TS, 0.8, 1.5
    odo = odometry_estimator(Ts, xhat0=(0.0, 0.0, 0.0))
    r, L = odo.params["odo_r"], odo.params["odo_L"]
    wr, wl = (v + L * w) / r, (v - L * w) / r
    t = np.arange(0, 1.0, Ts)
    n = t.size
    fresh = np.zeros(n)
    fresh[0] = 1.0  # one fix at the start (the pose 0), dead reckoning after it
    u = np.vstack([np.zeros((3, n)), fresh, np.full(n, wr), np.full(n, wl)])
    y = step_block(odo, t, u)
    np.testing.assert_allclose(y[3], v, rtol=1e-12)
    np.testing.assert_allclose(y[4], w, rtol=1e-12)
    th = w * t  # sample k has moved k steps from the fix at sample 0
    arc = np.vstack([v / w * np.sin(th), v / w * (1 - np.cos(th)), th])
    # second order: each step errs by v Ts (ω Ts)² / 24, n steps by n times that
    assert np.abs(y[:2] - arc[:2]).max() < 1.1 * n * v * Ts * (w * Ts) ** 2 / 24
    np.testing.assert_allclose(y[2], arc[2], atol=1e-12)
    # a fix replaces the pose
    fix = odo.output(0.0, [5.0, 5.0, 1.0], [1.0, 2.0, 3.0, 1.0, wr, wl])
    np.testing.assert_allclose(fix, [1.0, 2.0, 3.0, v, w])
    with pytest.raises(ValueError, match="Ts"):
        odometry_estimator(0.0)


def signal(resp, name):
    return resp.outputs[resp.output_labels.index(name)]


def tracking_error(resp, after):
    """Largest position error |p − p_ref| [m] after ``after`` seconds."""
    e = np.hypot(signal(resp, "x") - signal(resp, "x_ref"),
                 signal(resp, "y") - signal(resp, "y_ref"))
    return float(e[resp.time >= after].max())


def test_odometry_closes_the_loop_on_a_slow_late_pose_sensor():
    """Circle, BSMC on odometry: pose at 50 Hz with 10 ms latency, 4096-count encoders.

    Measured (4 s): pose estimate within 1.7 mm (the 20 ms between fixes plus
    the latency at the robot's speed), v̂ rms 0.12 m/s (one count a sample is
    r Δ / Ts = 0.077 m/s), tracking error 2.2 cm after 2 s, 1 cm after 3 s
    (state feedback's transient lasts to 2 s as well).
    """
    setup = sensor_loop(estimator="odometry", pose=dict(period=0.02, latency=0.01),
                        counts=4096, t_final=2.5)
    resp = run(setup)
    assert resp.params["method"] == "sampled"
    late = resp.time > 0.5
    assert np.abs(signal(resp, "x_hat") - signal(resp, "x"))[late].max() < 5e-3
    ev = (signal(resp, "v_hat") - signal(resp, "v"))[late]
    assert np.sqrt(np.mean(ev ** 2)) < 0.2
    assert tracking_error(resp, 2.0) < 0.04


# ---------------------------------------------------------------- the doc's measurement

#: label: estimator, pose-sensor settings, encoder counts, discrete form's method
CASES = {"HGO, pose at 1 kHz": ("hgo", {}, None, None),
         "HGO, 10 ms latency": ("hgo", dict(latency=0.01), None, None),
         "HGO, 20 ms latency": ("hgo", dict(latency=0.02), None, None),
         "HGO, 1 kHz, 10 % dropouts": ("hgo", dict(dropout=0.1), None, None),
         "HGO, 100 Hz": ("hgo", dict(period=0.01), None, None),
         "HGO, 50 Hz": ("hgo", dict(period=0.02), None, None),
         "HGO, 33 Hz": ("hgo", dict(period=0.03), None, None),
         "HGO, 20 Hz": ("hgo", dict(period=0.05), None, None),
         "discrete HGO (zoh), pose at 1 kHz": ("hgo", {}, None, "zoh"),
         "discrete HGO (zoh), 10 ms latency": ("hgo", dict(latency=0.01), None, "zoh"),
         "discrete HGO (zoh), 50 Hz": ("hgo", dict(period=0.02), None, "zoh"),
         "discrete HGO (zoh), 20 Hz": ("hgo", dict(period=0.05), None, "zoh"),
         "odometry, 20 Hz, 10 ms latency, 4096 counts": ("odometry",
                                                         dict(period=0.05, latency=0.01),
                                                         4096, None)}


def measure(t_final=10.0, after=5.0, cases=CASES):
    """Circle, BSMC at Ts = 1 ms: tracking and v̂ errors per estimator and sensor setting
    (None: the run diverged)."""
    rows = {}
    for label, (estimator, pose, counts, discrete) in cases.items():
        setup = sensor_loop(estimator=estimator, pose=pose, counts=counts, discrete=discrete,
                            t_final=t_final)
        try:
            resp = run(setup)
        except SimulationError:
            rows[label] = None
            continue
        ev = (signal(resp, "v_hat") - signal(resp, "v"))[resp.time >= after]
        rows[label] = (tracking_error(resp, after), float(np.sqrt(np.mean(ev ** 2))))
    return rows


@pytest.mark.slow
def test_latency_and_rate_degrade_the_hgo_loop():
    """The doc's claims on a shorter run: latency costs accuracy, a 20 Hz hold breaks the
    continuous HGO (not the odometry), predicting between 20 Hz fixes does not save it."""
    names = ("HGO, pose at 1 kHz", "HGO, 10 ms latency", "HGO, 20 Hz",
             "discrete HGO (zoh), 20 Hz", "odometry, 20 Hz, 10 ms latency, 4096 counts")
    rows = measure(t_final=6.0, after=3.0, cases={k: CASES[k] for k in names})
    base = rows[names[0]][0]
    assert rows[names[1]][0] > 1.3 * base
    assert rows[names[2]][0] > 10 * base
    assert rows[names[3]] is None or rows[names[3]][0] > 10 * base
    assert rows[names[4]][0] < 0.03


if __name__ == "__main__":
    for label, row in measure().items():
        print(f"| {label} | " + ("diverges | – |" if row is None else
                                 f"{1e3 * row[0]:.2f} | {row[1]:.3f} |"))
