"""Sensors: the pose sensor (noise; its own rate, latency and dropouts) and wheel encoders.

Every sensor is a compiled block (:mod:`nhcontrol.blocks.compiled`), so the
fast path runs loops with them:

* :func:`sensor` - the pose, optionally with white noise read from a
  pre-drawn table (the cells of :class:`NoiseSequence`); static, any loop.
* :func:`pose_sensor` - motion capture or localization at a sample time:
  a measurement every ``period``, delivered ``latency`` later, each lost
  with probability ``dropout``, the last delivered value held; output flag
  ``meas_fresh``. Discrete time (a sampled-data loop).
* :func:`wheel_angles` (continuous: the wheel angles as the integral of the
  wheel speeds) feeding :func:`encoders` (discrete: quantized angles, speed
  by differencing at the sample time).

Timing and the estimators' reaction: ``docs/sensors.md``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import control as ct
import numpy as np

from ..exceptions import ParameterError
from ..kernel import kernel
from .compiled import BlockKernels, compiled_block
from .signals import MEAS_SIGNALS

__all__ = ["sensor", "pose_sensor", "wheel_angles", "encoders", "SENSOR_INPUTS",
           "SENSOR_OUTPUTS", "POSE_SENSOR_OUTPUTS", "WHEEL_SPEEDS", "WHEEL_ANGLES",
           "ENCODER_OUTPUTS", "SENSOR_PREFIX", "ENCODER_PREFIX", "DEFAULT_CELLS",
           "NoiseSequence", "noise_table", "dropout_table", "pose_passthrough",
           "pose_passthrough_tuple", "noisy_pose_tuple", "pose_sensor_output_tuple",
           "pose_sensor_update", "wheel_angles_rhs_tuple", "wheel_angles_output_tuple",
           "encoder_output_tuple", "encoder_update_tuple"]

SENSOR_INPUTS = ("x", "y", "theta")
SENSOR_OUTPUTS = MEAS_SIGNALS
#: The pose sensor's outputs: the held measurement and whether it is new this sample.
POSE_SENSOR_OUTPUTS = MEAS_SIGNALS + ("meas_fresh",)
WHEEL_SPEEDS = ("omega_r", "omega_l")
WHEEL_ANGLES = ("phi_r", "phi_l")
ENCODER_OUTPUTS = ("omega_r_enc", "omega_l_enc", "phi_r_enc", "phi_l_enc")
SENSOR_PREFIX = "sensor_"
ENCODER_PREFIX = "enc_"
_STD_NAMES = tuple(SENSOR_PREFIX + n for n in ("std_x", "std_y", "std_theta"))
#: Cells a table holds beyond t_final / Ts (a solver's last evaluation at t_final, round-off).
_MARGIN = 16
#: Cells of a table made without t_final: 262 144, beyond every scenario's horizon at 1 ms.
DEFAULT_CELLS = 1 << 18


@kernel
def pose_passthrough_tuple(t, x, u, p):
    """Block kernel of the noise-free sensor: the measured pose is the pose."""
    return u[0], u[1], u[2]


@kernel
def pose_passthrough(t, x, u, p):
    """:func:`pose_passthrough_tuple` as an array (the block itself calls the tuple form)."""
    return np.array(pose_passthrough_tuple(t, x, u, p))


class NoiseSequence:
    """Piecewise-constant white noise n(t) = σ w[floor(t / Ts)], w ~ N(0, I).

    A deterministic function of time: cell k always holds the same sample for
    a given seed, whatever order (or how often) a solver asks for times, so
    adaptive and fixed-step runs see the same signal. Cells are drawn from
    ``numpy.random.default_rng(seed)`` in fixed-size chunks, in order, the
    first chunk up front and later ones on demand.

    Parameters
    ----------
    std : sequence of float
        Standard deviation per channel.
    Ts : float
        Cell width [s]; the discrete-time equivalent of white noise with
        power spectral density σ² Ts.
    seed : int
        Seed of the generator.
    """

    _CHUNK = 1 << 16  # 65 s of cells at 1 ms

    def __init__(self, std: Sequence[float], Ts: float, seed: int):
        self.std = np.asarray(std, dtype=float)
        self.Ts = float(Ts)
        self._rng = np.random.default_rng(seed)
        self._cells = np.empty((0, self.std.size))
        self._grow(1)

    def _grow(self, n: int):
        while self._cells.shape[0] < n:
            chunk = self._rng.standard_normal((self._CHUNK, self.std.size))
            self._cells = np.vstack([self._cells, chunk])

    def index(self, t: float) -> int:
        """Cell of time t; the 1e-9 guard puts sample instants k Ts in cell k."""
        return max(0, math.floor(t / self.Ts + 1e-9))

    def unit_cells(self, n: int) -> np.ndarray:
        """The first ``n`` cells of w (unit variance), shape ``(n, channels)``."""
        self._grow(n)
        return self._cells[:n]

    def __call__(self, t: float) -> np.ndarray:
        k = self.index(t)
        if k >= self._cells.shape[0]:
            self._grow(k + 1)
        return self.std * self._cells[k]


def _cells_for(t_final: float | None, Ts: float, per: int = 1) -> int:
    """Table length covering [0, t_final] in cells of ``per`` samples (None: DEFAULT_CELLS)."""
    if t_final is None:
        return DEFAULT_CELLS
    return math.floor(t_final / (per * Ts) + 1e-9) + 1 + _MARGIN


def noise_table(Ts: float, seed: int, t_final: float | None = None) -> np.ndarray:
    """The unit cells of :class:`NoiseSequence` (3 channels) as a kernel table.

    Returns ``[n, w0x, w0y, w0θ, w1x, …]``: the first n cells, n covering
    ``t_final`` plus a margin (:data:`_MARGIN` cells), :data:`DEFAULT_CELLS`
    without ``t_final``.
    """
    cells = NoiseSequence(np.ones(3), Ts, seed).unit_cells(_cells_for(t_final, Ts))
    return np.concatenate([[cells.shape[0]], cells.ravel()])


def sensor_table(Ts: float, t_final: float | None, seed: int) -> np.ndarray:
    """The table of :func:`sensor` for ``seed``: ``[Ts]`` and its noise table."""
    return np.concatenate([[Ts], noise_table(Ts, seed, t_final)])


def pose_sensor_table(Ts: float, m: int, lag: int, slots: int, t_final: float | None,
                      seed: int) -> np.ndarray:
    """The table of :func:`pose_sensor` for ``seed``: its header, noise and dropout tables."""
    return np.concatenate([[Ts, m, lag, slots], noise_table(Ts, seed, t_final),
                           dropout_table(seed, _cells_for(t_final, Ts, m))])


def dropout_table(seed: int, count: int) -> np.ndarray:
    """``[n, u0, u1, …]``: one uniform draw in [0, 1) per measurement; measurement i is
    lost when u_i < the dropout probability. The draws come from the seed's first
    spawned child sequence, independent of the noise's ``default_rng(seed)``."""
    child = np.random.SeedSequence(seed).spawn(1)[0]
    return np.concatenate([[count], np.random.default_rng(child).random(count)])


@kernel
def _noise_cell(p, start, k):
    """Cell k (three unit draws) of the noise table at ``p[start:]``; NaN past its end."""
    if k >= p[start]:
        return math.nan, math.nan, math.nan
    i = start + 1 + 3 * k
    return p[i], p[i + 1], p[i + 2]


@kernel
def _noisy(px, py, pth, p, start, k):
    """A pose plus σ (``p[0:3]``) times noise cell k of the table at ``p[start:]``."""
    wx, wy, wth = _noise_cell(p, start, k)
    return px + p[0] * wx, py + p[1] * wy, pth + p[2] * wth


@kernel
def noisy_pose_tuple(t, x, u, p):
    """Block kernel of the noisy sensor: p = [σx, σy, σθ, Ts, noise table]."""
    k = max(0, int(math.floor(t / p[3] + 1e-9)))
    return _noisy(u[0], u[1], u[2], p, 4, k)


def _check_stds(noise_std, label: str) -> np.ndarray:
    std = np.broadcast_to(np.asarray(noise_std, dtype=float), (3,)).copy()
    if not (np.all(np.isfinite(std)) and np.all(std >= 0)):
        raise ValueError(f"{label} noise_std must be finite and >= 0, got {noise_std!r}")
    return std


def _check_time(label: str, value, allow_zero: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if not (math.isfinite(v) and (v > 0 or (allow_zero and v == 0))):
        raise ValueError(f"{label} must be a finite time {'>=' if allow_zero else '>'} 0 [s], "
                         f"got {value!r}")
    return v


def _validate_stds(p):
    if not (np.all(np.isfinite(p[:3])) and np.all(p[:3] >= 0)):
        raise ParameterError(f"sensor noise standard deviations {', '.join(_STD_NAMES)} "
                             f"must be finite and >= 0, got {p[:3].tolist()}")
    return p


def sensor(noise_std: float | Sequence[float] = 0.0, seed: int = 0, Ts: float = 1e-3,
           t_final: float | None = None, name: str = "sensor") -> ct.NonlinearIOSystem:
    """Pose sensor: ``x, y, theta`` in, ``x_meas, y_meas, theta_meas`` out.

    Parameters
    ----------
    noise_std : float or sequence of 3
        White-noise standard deviation (σx, σy, σθ) [m, m, rad]; one number
        for all three. 0 (default) makes the block a pass-through.
    seed : int
        Seed of the noise sequence (:class:`NoiseSequence`).
    Ts : float
        Width of the noise cells [s]. In a sampled-data loop use the loop's
        sample time, so each sample gets a fresh draw. In a continuous-time
        loop the noise is piecewise constant with jumps every Ts: limit the
        solver step (``max_step=Ts``) so it resolves them.
    t_final : float, optional
        Horizon of the run [s]. The noise is a pre-drawn table (the cells of
        ``NoiseSequence(noise_std, Ts, seed)``, bit for bit) covering
        ``t_final / Ts`` cells plus 16; without ``t_final`` it holds
        :data:`DEFAULT_CELLS` = 262 144 cells (262 s at 1 ms, 6 MB). Past
        the table the measurement is NaN, so a run beyond its horizon stops
        with a NaN error instead of reusing noise.
    name : str
        Block name.

    Returns
    -------
    control.NonlinearIOSystem
        Static (no states, continuous time until sampled). With noise its
        params are ``sensor_std_x, sensor_std_y, sensor_std_theta``, which
        scale the table (an override changes σ, not the draws).

    Raises
    ------
    ValueError
        If a standard deviation is not finite and >= 0, or ``Ts`` or
        ``t_final`` is not a finite time > 0.

    Examples
    --------
    >>> import numpy as np
    >>> from nhcontrol.blocks import sensor
    >>> ideal = sensor()
    >>> ideal.input_labels, ideal.output_labels, ideal.params
    (['x', 'y', 'theta'], ['x_meas', 'y_meas', 'theta_meas'], {})
    >>> print(ideal.output(0.0, [], [1.0, 2.0, 0.5]))
    [1.  2.  0.5]

    With noise the draw is constant over a cell of width Ts and the same
    for the same seed:

    >>> noisy = sensor(noise_std=0.01, seed=1, Ts=1e-3, t_final=1.0)
    >>> noisy.params
    {'sensor_std_x': 0.01, 'sensor_std_y': 0.01, 'sensor_std_theta': 0.01}
    >>> y0 = noisy.output(0.0, [], [1.0, 2.0, 0.5])
    >>> bool(np.array_equal(y0, noisy.output(4e-4, [], [1.0, 2.0, 0.5])))
    True
    >>> again = sensor(noise_std=0.01, seed=1, Ts=1e-3, t_final=1.0)
    >>> bool(np.array_equal(y0, again.output(0.0, [], [1.0, 2.0, 0.5])))
    True
    >>> bool(np.array_equal(y0, noisy.output(1.5e-3, [], [1.0, 2.0, 0.5])))
    False
    """
    std = _check_stds(noise_std, "sensor")
    Ts = _check_time("sensor Ts", Ts)
    if t_final is not None:
        t_final = _check_time("sensor t_final", t_final)
    if not np.any(std > 0):
        return compiled_block(BlockKernels(out=pose_passthrough_tuple), inputs=SENSOR_INPUTS,
                              outputs=SENSOR_OUTPUTS, params={}, name=name)
    sys = compiled_block(BlockKernels(out=noisy_pose_tuple, params=_STD_NAMES),
                         inputs=SENSOR_INPUTS, outputs=SENSOR_OUTPUTS,
                         params=dict(zip(_STD_NAMES, std.tolist())), validate=_validate_stds,
                         name=name, table=sensor_table(Ts, t_final, seed))
    sys.table_for_seed = functools.partial(sensor_table, Ts, t_final)  # a draw's own noise
    return sys


# ---------------------------------------------------------------- pose sensor with a rate

#: Kernel vector of :func:`pose_sensor`: named params, then the table's header, then
#: the noise table (at _PS_NOISE) and the dropout table after it.
_PS_NAMES = _STD_NAMES + (SENSOR_PREFIX + "dropout",)
_PS_TS, _PS_M, _PS_L, _PS_SLOTS, _PS_NOISE = 4, 5, 6, 7, 8


@kernel
def _delivery(t, x, u, p):
    """What the pose sensor outputs at the sample of time t: (x, y, θ, fresh).

    The measurement delivered at sample j was taken at k = j − l: one exists
    if k ≥ 0 is a multiple of m and it was not dropped. Its pose is the input
    now (l = 0) or the slot of the delay line it was stored in; its noise is
    cell k of the table. Otherwise the held value (states 0-2).
    """
    j = int(round(t / p[_PS_TS]))
    m, lag, slots = int(p[_PS_M]), int(p[_PS_L]), int(p[_PS_SLOTS])
    k = j - lag
    if k < 0 or k % m != 0:
        return x[0], x[1], x[2], 0.0
    n = k // m
    drops = _PS_NOISE + 1 + 3 * int(p[_PS_NOISE])
    if n >= p[drops]:  # past the table: as the noise, NaN rather than made up
        return math.nan, math.nan, math.nan, 1.0
    if p[drops + 1 + n] < p[3]:
        return x[0], x[1], x[2], 0.0
    if lag == 0:
        px, py, pth = u[0], u[1], u[2]
    else:
        s = 3 + 3 * (n % slots)
        px, py, pth = x[s], x[s + 1], x[s + 2]
    mx, my, mth = _noisy(px, py, pth, p, _PS_NOISE, k)
    return mx, my, mth, 1.0


@kernel
def pose_sensor_output_tuple(t, x, u, p):
    """Block kernel of :func:`pose_sensor`: ``x_meas, y_meas, theta_meas, meas_fresh``."""
    return _delivery(t, x, u, p)


@kernel
def pose_sensor_update(t, x, u, p):
    """Next state of :func:`pose_sensor`: hold what was output; store a pose taken now.

    The delay line's length depends on the latency, so the state is an array
    (one allocation a sample, not a stage: the block is discrete).
    """
    mx, my, mth, _ = _delivery(t, x, u, p)
    nxt = x.copy()
    nxt[0], nxt[1], nxt[2] = mx, my, mth
    j = int(round(t / p[_PS_TS]))
    m, slots = int(p[_PS_M]), int(p[_PS_SLOTS])
    if slots > 0 and j % m == 0:
        s = 3 + 3 * ((j // m) % slots)
        nxt[s], nxt[s + 1], nxt[s + 2] = u[0], u[1], u[2]
    return nxt


def _whole_samples(label: str, value: float, Ts: float, least: int) -> int:
    n = round(value / Ts)
    if n < least or abs(n * Ts - value) > 1e-9 * max(value, Ts):
        raise ValueError(f"pose sensor {label} {value!r} s is not a whole number >= {least} "
                         f"of samples of Ts = {Ts!r} s")
    return n


def _timing(Ts, period, latency) -> tuple[float, int, int]:
    """The sample time, and the period m and latency l in whole samples, checked."""
    Ts = _check_time("pose sensor Ts", Ts)
    period = Ts if period is None else _check_time("pose sensor period", period)
    latency = _check_time("pose sensor latency", latency, allow_zero=True)
    return Ts, _whole_samples("period", period, Ts, 1), _whole_samples("latency", latency, Ts, 0)


def _validate_pose_sensor(p):
    _validate_stds(p)
    if not 0 <= p[3] < 1:
        raise ParameterError(f"pose sensor parameter {_PS_NAMES[3]} must be a probability in "
                             f"[0, 1), got {float(p[3])!r}")
    return p


def pose_sensor(Ts: float, period: float | None = None, latency: float = 0.0,
                noise_std: float | Sequence[float] = 0.0, dropout: float = 0.0, seed: int = 0,
                t_final: float | None = None, pose0: Sequence[float] = (0.0, 0.0, 0.0),
                name: str = "sensor") -> ct.NonlinearIOSystem:
    """A pose sensor with its own rate, a latency, noise and dropouts (discrete time).

    Motion capture or a localization system: the pose is measured every
    ``period`` and each measurement reaches the loop ``latency`` later,
    unless it is lost. Between deliveries the output holds the last one.

    Parameters
    ----------
    Ts : float
        The loop's sample time [s] (the block's ``dt``).
    period : float, optional
        Measurement period [s], a whole number m ≥ 1 of samples (default Ts:
        a measurement every sample).
    latency : float
        Delay from taking a measurement to delivering it [s], a whole number
        l ≥ 0 of samples.
    noise_std : float or sequence of 3
        White-noise standard deviation (σx, σy, σθ) [m, m, rad] of each
        measurement. The measurement taken at sample k carries cell k of
        ``NoiseSequence(noise_std, Ts, seed)``, so with ``period=Ts``,
        ``latency=0`` and no dropouts it equals :func:`sensor` at the samples.
    dropout : float
        Probability in [0, 1) that a measurement is lost (independently,
        from the pre-drawn :func:`dropout_table` of ``seed``).
    seed : int
        Seed of the noise and the dropouts.
    t_final : float, optional
        Horizon [s]: the tables cover it (as :func:`sensor`; 262 144
        samples without it); measurements past them are NaN.
    pose0 : sequence of 3
        The output before the first delivery (at samples 0 … l − 1; use the
        initial pose estimate so an observer is not pulled to the origin).
    name : str
        Block name.

    Returns
    -------
    control.NonlinearIOSystem
        Discrete time with ``dt = Ts``; inputs ``x, y, theta``; outputs
        ``x_meas, y_meas, theta_meas, meas_fresh``; states the held
        measurement ``x_held, y_held, theta_held`` and a delay line of
        ceil(l/m) slots of three; params ``sensor_std_x, sensor_std_y,
        sensor_std_theta, sensor_dropout``. ``sys.initial_state`` holds
        ``pose0``.

    Raises
    ------
    ValueError
        A non-positive Ts or period, a negative latency, a period or a
        latency that is not a whole number of samples, a dropout outside
        [0, 1), a negative or non-finite noise_std.

    Notes
    -----
    Timing at sample j (time j Ts; python-control's discrete convention, the
    output before the update): the measurement taken at sample k (k a
    multiple of m) is ``pose(k Ts) + σ w_k`` and is output, with
    ``meas_fresh = 1``, at sample k + l, unless lost; on every other sample
    ``meas_fresh = 0`` and the output repeats the last delivered value. With
    l = 0 the output reads the input (direct feedthrough); with l ≥ 1 it does
    not.
    """
    Ts, m, lag = _timing(Ts, period, latency)
    std = _check_stds(noise_std, "pose sensor")
    if not 0 <= dropout < 1:
        raise ValueError(f"pose sensor dropout must be a probability in [0, 1), got {dropout!r}")
    if t_final is not None:
        t_final = _check_time("pose sensor t_final", t_final)
    pose0 = np.asarray(pose0, dtype=float).ravel()
    if pose0.shape != (3,) or not np.all(np.isfinite(pose0)):
        raise ValueError(f"pose sensor pose0 must be a finite (x, y, theta), got {pose0!r}")
    slots = -(-lag // m)  # a slot is rewritten m·slots ≥ l samples after it was filled
    table = pose_sensor_table(Ts, m, lag, slots, t_final, seed)
    states = ["x_held", "y_held", "theta_held"] + [
        f"{c}_delay{i}" for i in range(slots) for c in SENSOR_INPUTS]
    kernels = BlockKernels(out=pose_sensor_output_tuple, update=pose_sensor_update,
                           params=_PS_NAMES, feedthrough=lag == 0)
    sys = compiled_block(kernels, inputs=SENSOR_INPUTS, outputs=POSE_SENSOR_OUTPUTS,
                         states=states, params=dict(zip(_PS_NAMES, [*std.tolist(), dropout])),
                         validate=_validate_pose_sensor, name=name, dt=Ts, table=table)
    sys.initial_state = np.concatenate([pose0, np.zeros(3 * slots)])
    sys.table_for_seed = functools.partial(pose_sensor_table, Ts, m, lag, slots, t_final)
    return sys


# ---------------------------------------------------------------- wheel encoders

@kernel
def wheel_angles_rhs_tuple(t, x, u, p):
    """Block kernel: the wheel angles integrate the wheel speeds."""
    return u[0], u[1]


@kernel
def wheel_angles_output_tuple(t, x, u, p):
    """Block kernel: the outputs are the angles."""
    return x[0], x[1]


def wheel_angles(name: str = "wheel_angles") -> ct.NonlinearIOSystem:
    """The wheel angles φr, φl [rad] as the integral of the plant's wheel speeds.

    Returns
    -------
    control.NonlinearIOSystem
        Continuous time; inputs ``omega_r, omega_l``, states and outputs
        ``phi_r, phi_l`` (zero at t = 0, the default initial state). In a
        sampled-data loop :func:`nhcontrol.sampled.sampled` integrates it
        with the wheel speeds held over the sample: φ[k+1] = φ[k] + Ts ϖ[k].
    """
    kernels = BlockKernels(out=wheel_angles_output_tuple, rhs=wheel_angles_rhs_tuple,
                           feedthrough=False)
    return compiled_block(kernels, inputs=WHEEL_SPEEDS, outputs=WHEEL_ANGLES,
                          states=WHEEL_ANGLES, params={}, name=name)


@kernel
def _quantized(phi, counts):
    """The angle an encoder of ``counts`` per revolution reports: whole counts, rounded down."""
    step = 2.0 * math.pi / counts
    return math.floor(phi / step) * step


@kernel
def encoder_output_tuple(t, x, u, p):
    """Block kernel: u = [φr, φl], x = the previous quantized angles, p = [counts, Ts]."""
    qr, ql = _quantized(u[0], p[0]), _quantized(u[1], p[0])
    return (qr - x[0]) / p[1], (ql - x[1]) / p[1], qr, ql


@kernel
def encoder_update_tuple(t, x, u, p):
    """Next state: the quantized angles of this sample."""
    return _quantized(u[0], p[0]), _quantized(u[1], p[0])


def _validate_counts(p):
    if not (p[0] >= 1 and math.isfinite(p[0]) and p[0] == int(p[0])):
        raise ParameterError(f"encoder parameter {ENCODER_PREFIX}counts must be a whole "
                             f"number >= 1, got {float(p[0])!r}")
    return p


def encoders(counts: int, Ts: float, name: str = "encoders") -> ct.NonlinearIOSystem:
    """Incremental wheel encoders read every Ts: quantized angles and differenced speeds.

    Parameters
    ----------
    counts : int
        Counts per wheel revolution (after any quadrature decoding); the
        angle step is Δ = 2π / counts.
    Ts : float
        Sample time [s] (the block's ``dt``).
    name : str
        Block name.

    Returns
    -------
    control.NonlinearIOSystem
        Discrete time with ``dt = Ts``; inputs ``phi_r, phi_l`` (from
        :func:`wheel_angles`); states the previous sample's quantized angles
        ``phi_r_prev, phi_l_prev`` (zero: the wheel angles start at 0);
        outputs ``omega_r_enc, omega_l_enc, phi_r_enc, phi_l_enc``; param
        ``enc_counts``.

    Notes
    -----
    At sample k: φ̃ = Δ floor(φ[k] / Δ) and ϖ̃[k] = (φ̃[k] − φ̃[k−1]) / Ts, the
    mean wheel speed over the last sample to within one count: |ϖ̃ − ϖ̄| < Δ / Ts.
    The errors do not accumulate: a sum of N speeds is (φ̃[k] − φ̃[k−N]) / Ts.
    At 4096 counts and 1 ms one count is 1.53 rad/s of wheel speed.
    """
    try:
        c = float(counts)
    except (TypeError, ValueError):
        c = math.nan
    if not (math.isfinite(c) and c >= 1 and c == int(c)):
        raise ValueError(f"encoder counts must be a whole number >= 1 per revolution, "
                         f"got {counts!r}")
    Ts = _check_time("encoder Ts", Ts)
    names = (ENCODER_PREFIX + "counts",)
    kernels = BlockKernels(out=encoder_output_tuple, update=encoder_update_tuple, params=names)
    return compiled_block(kernels, inputs=WHEEL_ANGLES, outputs=ENCODER_OUTPUTS,
                          states=("phi_r_prev", "phi_l_prev"), params={names[0]: c},
                          validate=_validate_counts, name=name, dt=Ts, table=np.array([Ts]))
