"""Processor-in-the-loop: the exported C step closes the loop around the toolbox's plant.

:func:`compile_shared` builds a module with the system's C compiler into a shared
library, :class:`Firmware` loads it with :mod:`ctypes`, and :func:`closed_loop` steps
the loop's plant side (plant, disturbance, reference, sensor, actuator) with their own
kernels, sample by sample as the compiled sampled-data loop does
(:mod:`nhcontrol.fast.compile`: outputs in evaluation order, inputs held, RK4 substeps
of the continuous blocks, updates of the discrete ones), while the C's ``nhc_step``
is the controller and the observer. :func:`python_commands` runs the same loop in
Python (the toolbox's sampled-data loop), for comparison.
"""

from __future__ import annotations

import ctypes
import hashlib
import shutil
import subprocess
from pathlib import Path

import numpy as np

from ..blocks.compiled import kernel_vector
from .module import FIRMWARE_BLOCKS

__all__ = ["CFLAGS", "FLOAT_FLAGS", "FLOAT_TOLERANCE", "compile_shared", "Firmware", "closed_loop",
           "python_commands", "compiler", "float_deviation"]

#: The flags of the processor-in-the-loop builds (the issue's).
CFLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2")
#: The stated tolerance of a float build: the largest |Δτ| between its commands and the
#: Python (double) loop's, relative to the torque bound. Float rounding (6e-8 relative)
#: is amplified by the high-gain observer (its injection gains h/ε² ~ 3e4 on a channel)
#: and by the sliding term's boundary layer (slope γ/μ = 1000 s⁻¹) where a command
#: crosses it; docs/export.md has the figures measured against it.
FLOAT_TOLERANCE = 5e-3
#: Added for a float build: every promotion to double and every narrowing is an error.
FLOAT_FLAGS = ("-Wdouble-promotion", "-Wfloat-conversion")


def compiler(name: str = "gcc") -> str | None:
    """The path of a C compiler, or None."""
    return shutil.which(name)


def compile_shared(folder, precision: str, out=None, cc: str = "gcc") -> Path:
    """``nhcontrol_ctrl.c`` of ``folder`` as a shared library (the PIL flags).

    Raises
    ------
    RuntimeError
        The compiler's diagnostics, when it refuses the module.
    """
    folder = Path(folder)
    source = folder / "nhcontrol_ctrl.c"
    if out is None:  # named after the content: dlopen keeps a path's first library
        digest = hashlib.sha256(source.read_bytes()).hexdigest()[:12]
        out = folder / f"libnhc_{precision}_{digest}.so"
    out = Path(out)
    flags = [*CFLAGS, *(FLOAT_FLAGS if precision == "float" else ()), "-shared", "-fPIC"]
    cmd = [cc, *flags, str(source), "-o", str(out), "-lm"]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{done.stderr}")
    return out


class Firmware:
    """The exported module loaded with :mod:`ctypes`.

    Parameters
    ----------
    library : path
        The shared library (:func:`compile_shared`).
    export : CExport
        What it was generated from (sizes of the context, precision, drive).

    Examples
    --------
    >>> import tempfile
    >>> import nhcontrol
    >>> from nhcontrol.export.pil import Firmware, compile_shared
    >>> out = tempfile.mkdtemp()
    >>> mod = nhcontrol.export_c(out=out, sequence_seconds=0)
    >>> fw = Firmware(compile_shared(out, "double"), mod)
    >>> fw.init(mod.spec.xhat0)
    >>> ref = fw.reference(0.0)
    >>> tau = fw.step(0.0, mod.spec.x0, True, ref)
    >>> abs(tau[0]) <= 40.0 and fw.ctx.steps == 1
    True
    """

    def __init__(self, library, export):
        self.info = export.info
        self.real = ctypes.c_float if self.info["precision"] == "float" else ctypes.c_double
        self.lib = ctypes.CDLL(str(library))
        real, ptr = self.real, ctypes.POINTER(self.real)
        fields = [(f"x_{name}", real * b["states"]) for name, b in self.info["blocks"].items()
                  if b["states"]]
        fields += [("tau_cmd", real * 2), ("c1_margin", real), ("saturated", ctypes.c_int),
                   ("fault", ctypes.c_int), ("steps", ctypes.c_ulong)]
        self.Ctx = type("nhc_ctx", (ctypes.Structure,), {"_fields_": fields})
        self.ctx = self.Ctx()
        lib = self.lib
        lib.nhc_init.argtypes = [ctypes.POINTER(self.Ctx), ptr]
        lib.nhc_step.argtypes = [ctypes.POINTER(self.Ctx), real, ptr, ctypes.c_int, ptr, ptr]
        lib.nhc_reference.argtypes = [real, ptr]
        if self.info["drive"]:
            lib.nhc_drive.argtypes = [ptr, ptr, ptr]
        self.n_ref = len(self.info["reference"])
        self._pose, self._ref = (real * 3)(), (real * self.n_ref)()
        self._cmd, self._two, self._volts = (real * 2)(), (real * 2)(), (real * 2)()

    def init(self, pose_hat0):
        self.lib.nhc_init(ctypes.byref(self.ctx), (self.real * 3)(*pose_hat0))

    def reference(self, t) -> np.ndarray:
        self.lib.nhc_reference(t, self._ref)
        return np.array(self._ref[:])

    def step(self, t, pose, fresh, ref) -> tuple[float, float]:
        self._pose[:] = [float(v) for v in pose]
        self._ref[:] = [float(v) for v in ref]
        self.lib.nhc_step(ctypes.byref(self.ctx), t, self._pose, int(fresh), self._ref,
                          self._cmd)
        return self._cmd[0], self._cmd[1]

    def drive(self, tau, wheel_speed) -> tuple[float, float]:
        self._cmd[:] = [float(v) for v in tau]
        self._two[:] = [float(v) for v in wheel_speed]
        self.lib.nhc_drive(self._cmd, self._two, self._volts)
        return self._volts[0], self._volts[1]


def _sources(cmap, layout, n_out):
    """Per loop input: its (output column, coefficient) terms, as compile._sources reads."""
    rows = []
    for r in range(cmap.shape[0]):
        cols = np.flatnonzero(cmap[r])
        if np.any(cols >= n_out):
            raise ValueError("the PIL loop takes blocks fed by block outputs only")
        rows.append([(int(c), float(cmap[r, c])) for c in cols])
    return rows


def _value(terms, Y):
    total = None
    for c, coef in terms:
        v = Y[c] if coef == 1.0 else coef * Y[c]
        total = v if total is None else total + v
    return 0.0 if total is None else total


def closed_loop(firmware: Firmware, setup, samples: int, drive: bool | None = None) -> dict:
    """Run ``samples`` samples of ``setup``'s loop with ``firmware`` as its controller.

    Parameters
    ----------
    firmware : Firmware
    setup : LoopSetup
        The sampled-data loop (:func:`nhcontrol.build`) of the export's spec, its
        horizon long enough for ``samples``.
    samples : int
        Samples to run, k = 0 … samples − 1.
    drive : bool, optional
        Drive the DC motors with the C's voltages (``nhc_drive``) instead of the
        actuator's own voltage law (default: when the module has a drive).

    Returns
    -------
    dict
        ``t`` (samples,), ``tau`` (samples, 2) the C's commands, ``volts`` (or None),
        ``c1_margin``, ``saturated`` per sample.
    """
    from ..fast.compile import _evaluation_order, loop_layout, substeps_of
    loop = setup.loop
    layout = loop_layout(loop)
    cmap = np.asarray(loop.connect_map, float)
    n_out = sum(b.noutputs for b in layout)
    src = _sources(cmap, layout, n_out)
    order = _evaluation_order(layout, cmap)
    firm = {i for i, b in enumerate(layout) if b.name in FIRMWARE_BLOCKS}
    plant_side = [i for i in order if i not in firm]
    P = [np.asarray(kernel_vector(b, {}), float) for b in loop.syslist]
    drive = firmware.info["drive"] if drive is None else drive
    names = [b.name for b in layout]
    act = names.index("actuator") if "actuator" in names else None
    # the firmware's torque outputs, as the loop names them
    tau_cols = []
    for label in ("tau_r", "tau_l"):
        cols = [b.y0 + list(loop.syslist[i].output_labels).index(label)
                for i, b in enumerate(layout) if i in firm
                and label in loop.syslist[i].output_labels]
        tau_cols.append(cols[0])
    inputs_of = {i: [(j, src[b.u0 + j]) for j in range(b.ninputs)] for i, b in enumerate(layout)}
    for i in plant_side:
        for j in layout[i].reads:
            if any(c in tau_cols or _is_firm(c, layout, firm) for c, _ in src[layout[i].u0 + j]):
                raise ValueError(f"block {layout[i].name} reads a firmware output at once")
    y = np.array(setup.x0, float)
    Ts = float(loop.dt)
    substeps = substeps_of(loop)
    times = np.arange(0.0, (samples - 1) * Ts + 0.5 * Ts, Ts)[:samples]
    real = float if firmware.real is ctypes.c_double else (lambda v: float(np.float32(v)))
    spec = setup.spec
    firmware.init(spec.xhat0)
    lab = {s: i for i, s in enumerate(loop.output_labels)}  # noqa: F841 (kept for debugging)
    out_t, out_tau, out_v, out_c1, out_sat = [], [], [], [], []
    meas_cols = {}
    for i in plant_side:
        b = loop.syslist[i]
        for k, s in enumerate(b.output_labels):
            meas_cols[s] = layout[i].y0 + k
    motor_p = P[act] if act is not None else None
    for t in times:
        Y = np.full(n_out, np.nan)
        U = [np.zeros(b.ninputs) for b in layout]
        X = [y[b.x0:b.x0 + b.nstates] for b in layout]
        for i in plant_side:
            b = layout[i]
            for j in b.reads:
                U[i][j] = _value(src[b.u0 + j], Y)
            Y[b.y0:b.y0 + b.noutputs] = np.asarray(b.kernels.out(t, X[i], U[i], P[i]), float)
        pose = [Y[meas_cols[s]] for s in ("x_meas", "y_meas", "theta_meas")]
        if act is not None and hasattr(firmware, "speeds"):  # a served firmware drives too
            firmware.speeds = tuple(_value(src[layout[act].u0 + j], Y) for j in (2, 3))
        fresh = Y[meas_cols["meas_fresh"]] if "meas_fresh" in meas_cols else 1.0
        ref = [Y[meas_cols[s]] for s in firmware.info["reference"]]
        tau = firmware.step(real(t), pose, fresh > 0.5, ref)
        Y[tau_cols[0]], Y[tau_cols[1]] = tau
        out_t.append(t)
        out_tau.append(tau)
        out_c1.append(firmware.ctx.c1_margin)
        out_sat.append(firmware.ctx.saturated)
        for i in plant_side:
            b = layout[i]
            for j, terms in inputs_of[i]:
                if j not in b.reads:
                    U[i][j] = _value(terms, Y)
        volts = None
        if drive and act is not None:
            speeds = U[act][2], U[act][3]
            volts = firmware.drive(tau, speeds)
            out_v.append(volts)
        nxt = y.copy()
        # RK4 substeps of the continuous plant-side blocks, inputs held
        h = Ts / substeps
        for i in plant_side:
            b = layout[i]
            if not b.nstates or b.kernels.rhs is None:
                continue
            if volts is not None and i == act:
                f = _voltage_rhs(volts, motor_p)
            else:
                f = b.kernels.rhs
            x = X[i].copy()
            for j in range(substeps):
                ti = t + j * h
                k1 = np.asarray(f(ti, x, U[i], P[i]), float)
                k2 = np.asarray(f(ti + 0.5 * h, x + 0.5 * h * k1, U[i], P[i]), float)
                k3 = np.asarray(f(ti + 0.5 * h, x + 0.5 * h * k2, U[i], P[i]), float)
                k4 = np.asarray(f(ti + h, x + h * k3, U[i], P[i]), float)
                x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            nxt[b.x0:b.x0 + b.nstates] = x
        for i in plant_side:
            b = layout[i]
            if b.nstates and b.kernels.update is not None:
                nxt[b.x0:b.x0 + b.nstates] = np.asarray(
                    b.kernels.update(t, X[i], U[i], P[i]), float)
        y = nxt
    return {"t": np.array(out_t), "tau": np.array(out_tau, float),
            "volts": np.array(out_v, float) if out_v else None,
            "c1_margin": np.array(out_c1, float), "saturated": np.array(out_sat, int)}


def _is_firm(col, layout, firm):
    return any(layout[i].y0 <= col < layout[i].y0 + layout[i].noutputs for i in firm)


def _voltage_rhs(volts, p):
    """The armature currents driven by the given voltages, as motor_inversion_rhs writes
    them: (V − R i − ke N ϖ) / La."""
    def rhs(t, x, u, q):
        out = np.empty(2)
        for j in range(2):
            emf = p[3] * p[4] * u[2 + j]
            out[j] = (volts[j] - p[0] * x[j] - emf) / p[1]
        return out
    return rhs


def float_deviation(tau, want, bound: float, tolerance: float = FLOAT_TOLERANCE) -> dict:
    """How far a float build's commands ``tau`` are from the double loop's ``want``.

    Where a loop's command switches from one torque bound towards the other within a
    sample (|τ_k − τ_(k−1)| > ``bound``: the sliding term's or the backstepping
    damping's bang-bang, in the peaking transient), a rounding can move the switch by a
    sample, and the two commands then differ by up to twice the bound at that sample.
    Those samples, and their neighbours, are set apart.

    Returns
    -------
    dict
        ``max`` (max |Δτ| / bound over the other samples), ``raw`` (over all samples),
        ``switches`` (the samples set apart), ``beyond`` (the samples whose |Δτ| /
        bound exceeds ``tolerance``: all among those set apart when ``max`` is within
        it) and ``samples``.

    Examples
    --------
    >>> import numpy as np
    >>> from nhcontrol.export.pil import float_deviation
    >>> want = np.zeros((6, 2))
    >>> want[3:, 0] = 40.0
    >>> want[:3, 0] = -40.0  # a switch between the bounds at sample 3
    >>> tau = want + 1e-3
    >>> tau[2, 0] = 40.0     # one sample early
    >>> d = float_deviation(tau, want, 40.0)
    >>> d["raw"], d["max"], d["switches"]
    (2.0, 2.5e-05, 5)
    """
    tau, want = np.asarray(tau, float), np.asarray(want, float)
    jump = np.zeros(len(want), bool)
    for series in (tau, want):
        big = np.any(np.abs(np.diff(series, axis=0)) > bound, axis=1)
        jump[1:] |= big
        jump[:-1] |= big
    near = jump.copy()
    near[1:] |= jump[:-1]
    near[:-1] |= jump[1:]
    dev = np.max(np.abs(tau - want), axis=1) / bound
    keep = ~near
    return {"max": float(dev[keep].max()) if keep.any() else 0.0, "raw": float(dev.max()),
            "switches": int(near.sum()), "beyond": int(np.sum(dev > tolerance)),
            "samples": len(dev)}


def python_commands(setup, samples: int) -> dict:
    """The toolbox's sampled-data loop on the same samples: its commands ``tau``."""
    from ..simulate import run_loop
    Ts = float(setup.loop.dt)
    times = np.arange(samples) * Ts
    resp = run_loop(setup, times)
    sig = dict(zip(resp.output_labels, resp.outputs))
    return {"t": resp.time, "tau": np.column_stack([sig["tau_r"], sig["tau_l"]]),
            "signals": sig}
