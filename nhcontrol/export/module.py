"""Assemble the C99 module of a loop's digital controller and observer.

:func:`export_c` resolves the settings into a :class:`~nhcontrol.spec.LoopSpec` and
builds the sampled-data loop exactly as :func:`nhcontrol.simulate` would
(:func:`nhcontrol.simulate.build`). The firmware is the loop's blocks that run on the
robot's processor: the estimator (its discrete form), the controller and, if the spec
has one, the computation delay. Their kernels are translated by
:mod:`nhcontrol.export.cgen`, their kernel vectors (gains, nominal model, Ts, the
discrete forms' coefficients, the torque bound) baked in as ``static const`` arrays,
and ``nhc_step`` calls them in the order of the compiled loop's sample
(:mod:`nhcontrol.fast.compile`): the outputs in evaluation order with the inputs they
read, then every block's remaining inputs, the RK4 substeps of a continuous block
(its inputs held), the updates of the discrete ones. The wiring is read from the
blocks' signal names, as ``control.interconnect`` reads it.
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..blocks.compiled import kernel_vector
from ..blocks.references import REF_SIGNALS
from ..exceptions import ConditionWarning
from .cgen import REAL, Arr, CModule, TranslationError, c_literal

__all__ = ["export_c", "ExportError", "supported_controllers", "supported_estimators",
           "build_module", "CExport", "FIRMWARE_BLOCKS", "MODULE_FILES"]



def supported_controllers() -> tuple[str, ...]:
    """The registered controllers the export takes: every one (its kernels must be in
    the translator's subset, :mod:`nhcontrol.export.cgen`, or the export says where not)."""
    from ..registry import CONTROLLERS
    return tuple(CONTROLLERS)


def supported_estimators() -> tuple[str, ...]:
    """The registered estimators the export takes: those that read the measured pose and
    have discrete-time forms of continuous kernels (``EstimatorEntry.forms``). A block
    discrete by nature (the EKF, odometry) is NumPy code, outside the translator's subset.

    Examples
    --------
    >>> from nhcontrol.export.module import supported_estimators
    >>> supported_estimators()
    ('hgo', 'ehgo', 'sta')
    """
    from ..registry import ESTIMATORS
    return tuple(n for n, e in ESTIMATORS.items() if e.measures and e.forms and not e.discrete)

#: The loop's blocks that run on the robot's processor, in the loop's order.
FIRMWARE_BLOCKS = ("estimator", "controller", "delay")
#: What a module's result set holds.
MODULE_FILES = ("nhcontrol_ctrl.h", "nhcontrol_ctrl.c", "main.c", "README.md",
                "sequence.csv", "export.json")
#: The measured pose's signals and where nhc_step takes them from.
_EXTERNAL = {"x_meas": "pose_meas[0]", "y_meas": "pose_meas[1]",
             "theta_meas": "pose_meas[2]", "meas_fresh": "(nhc_real)(meas_fresh != 0)",
             **{s: f"ref[{i}]" for i, s in enumerate(REF_SIGNALS)}}
_REF_HELP = {"x_ref": "x_r [m]", "y_ref": "y_r [m]", "theta_ref": "theta_r [rad]",
             "v_ref": "v_r [m/s]", "omega_ref": "omega_r [rad/s]",
             "eta_r": "eta_r = x_r sin(theta_r) - y_r cos(theta_r) [m]",
             "xi21_r": "xi21_r = x_r cos(theta_r) + y_r sin(theta_r) [m]",
             "xi22_r": "xi22_r = v_r - omega_r eta_r [m/s]",
             "domega_r": "d omega_r/dt [rad/s^2]", "ddomega_r": "d2 omega_r/dt2 [rad/s^3]",
             "dxi22_r": "d xi22_r/dt [m/s^2]"}


class ExportError(ValueError):
    """Settings the C export cannot take (one line, naming what it supports)."""


@dataclass
class _Block:
    """One firmware block: its python-control block, kernels and C names."""

    name: str
    sys: object
    p: np.ndarray
    x0: np.ndarray
    inputs: tuple
    outputs: tuple
    reads: tuple
    cnames: dict = field(default_factory=dict)

    @property
    def nstates(self):
        return self.sys.nstates


@dataclass
class CExport:
    """A generated module: its files' texts and what it was made from.

    Attributes
    ----------
    header, source : str
        ``nhcontrol_ctrl.h`` and ``nhcontrol_ctrl.c``.
    spec : LoopSpec
        The resolved settings.
    setup : LoopSetup
        The sampled-data loop the module is the firmware of.
    info : dict
        What ``export.json`` records (settings, sizes, the firmware's blocks).
    """

    header: str
    source: str
    spec: object
    setup: object
    info: dict


def _fail(msg):
    raise ExportError(msg)


def _supported_line() -> str:
    return (f"supported: controllers {', '.join(supported_controllers())} with estimators "
            f"{', '.join(supported_estimators())}")


def export_spec(controller="bsmc", estimator="hgo", sample_time=1e-3, discretization=None,
                gains=None, robot=None, system=None, reference="circle", delay=None,
                estimator_gains=None):
    """The resolved :class:`~nhcontrol.spec.LoopSpec` of an export, checked.

    Raises
    ------
    ExportError
        An unsupported controller or estimator, a sample time beyond the largest
        stable one of the discretization, gains that fail the Hurwitz check or the
        paper's conditions C1 to C3, or any setting :func:`nhcontrol.resolve` refuses.

    Examples
    --------
    >>> from nhcontrol.export.module import export_spec
    >>> spec = export_spec(estimator="sta")
    >>> spec.discretization, spec.sample_time
    ('implicit', 0.001)
    >>> export_spec(reference="posture", gains={"gamma1": 0.3})
    Traceback (most recent call last):
    ...
    nhcontrol.export.module.ExportError: condition C2 violated: ...
    """
    from ..spec import resolve
    if controller not in supported_controllers() or estimator not in supported_estimators():
        what = (f"controller {controller!r}" if controller not in supported_controllers()
                else f"estimator {estimator!r}")
        _fail(f"the C export does not support the {what}; {_supported_line()}")
    if sample_time is None:
        _fail("the C export needs a sample time (--sample-time TS)")
    settings = dict(controller=controller, estimator=estimator, sample_time=sample_time,
                    discretization=discretization or "auto", system=system, robot=robot,
                    delay=delay, gains=gains, estimator_gains=estimator_gains)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", ConditionWarning)
            spec = resolve(reference, **{k: v for k, v in settings.items() if v is not None})
            if spec.controller.check is not None:
                spec.controller.check(spec)
    except ConditionWarning as exc:
        _fail(str(exc).splitlines()[0])
    except ValueError as exc:
        if isinstance(exc, ExportError):
            raise
        _fail(str(exc).splitlines()[0])
    if spec.actuator is not None:
        if spec.actuator.name != "dc_motor" or spec.actuator_params.get("drive") != "inversion":
            _fail(f"the C export takes the ideal actuator or the dc_motor with the inversion "
                  f"drive (its voltage law is exported), got {spec.actuator.name!r}"
                  f"{' drive ' + repr(spec.actuator_params.get('drive')) if spec.actuator.name == 'dc_motor' else ''}")  # noqa: E501
    if spec.encoder_counts is not None:
        _fail("the C export takes the pose measurement only (no wheel encoders)")
    check_sample_time(spec)
    return spec


#: Discretization of the estimator -> the analysis's observer stepping
#: (nhcontrol.analysis.digital.DISCRETIZATIONS); the implicit super-twisting step is
#: stable at every Ts (backward Euler), so its bound is the loop's with the exact map.
_ANALYSIS_METHOD = {"zoh": "zoh", "implicit": "zoh", "rk4": "rk4", "euler": "euler"}
_MAX_TS: dict = {}


def max_stable_sample_time(spec) -> float:
    """The largest stable Ts of the spec's estimator form, from the linear analysis.

    :func:`nhcontrol.analysis.digital.max_sample_time` of the circle's linearized
    loop (:func:`~nhcontrol.analysis.digital.split_loop`) with the spec's estimator,
    its gains and the BSMC gains (the backstepping controller: the default tracking
    gains it is made from, whose small-signal loop it shares), the plant under a
    zero-order hold. Memoized per setting.
    """
    from ..analysis.digital import max_sample_time, split_loop
    from ..analysis.loops import AnalysisConfig, analysis_loop, operating_point
    g = spec.gains
    gains = {}
    if spec.controller.name == "bsmc" and not spec.posture:
        gains = {k: float(getattr(g, k)) for k in ("k1", "k3", "k4", "gamma1", "gamma2",
                                                    "mu1", "mu2", "delta", "a1", "a2")}
    observer = dict(spec.estimator_gains or {})
    eps = None
    if spec.estimator.uses_eps and "eps1" in observer:
        eps = observer.pop("eps1")
        observer.pop("eps2", None)
    key = (spec.estimator.name, spec.system.name, spec.discretization,
           tuple(sorted(gains.items())), tuple(sorted(observer.items())), eps)
    if key not in _MAX_TS:
        cfg = AnalysisConfig("tracking", spec.estimator.name, eps=eps, gains=gains,
                             observer=observer, system=spec.system.name)
        x_op = operating_point(analysis_loop(cfg), cfg).states
        parts = split_loop(cfg, x_op)
        method = _ANALYSIS_METHOD.get(spec.discretization, "rk4")
        _MAX_TS[key] = float(max_sample_time(parts, method)["max_sample_time"])
    return _MAX_TS[key]


def check_sample_time(spec) -> float:
    """Refuse a sample time beyond :func:`max_stable_sample_time`; return the bound."""
    bound = max_stable_sample_time(spec)
    if not spec.sample_time < bound:
        _fail(f"sample time {spec.sample_time:g} s is beyond the largest stable sample time "
              f"of the {spec.estimator.name} {spec.discretization} loop, {bound:.4g} s "
              f"(nhcontrol.analysis.digital.max_sample_time)")
    return bound


def _firmware(setup) -> list[_Block]:
    blocks = {b.name: b for b in setup.loop.syslist}
    out = []
    x0 = dict(zip([b.name for b in setup.loop.syslist],
                  np.split(setup.x0, np.cumsum([b.nstates for b in setup.loop.syslist])[:-1])))
    for name in FIRMWARE_BLOCKS:
        b = blocks.get(name)
        if b is None:
            continue
        k = b.kernels
        out.append(_Block(name, b, np.asarray(kernel_vector(b, {}), float),
                          np.asarray(x0[name], float), tuple(b.input_labels),
                          tuple(b.output_labels), tuple(k.reads(list(b.input_labels)))))
    return out


def _order(blocks) -> list[_Block]:
    """Evaluation order: each block after the firmware blocks whose outputs it reads."""
    made = {s: b.name for b in blocks for s in b.outputs}
    done, order = set(), []
    while len(order) < len(blocks):
        ready = [b for b in blocks if b.name not in done
                 and all(made.get(b.inputs[j], b.name) in done | {b.name} for j in b.reads)]
        if not ready:
            _fail("the firmware's blocks form an algebraic loop")
        for b in ready:
            done.add(b.name)
            order.append(b)
    return order


def _source_of(label, blocks, buffers) -> str:
    for b in blocks:
        if label in b.outputs:
            return f"{buffers[b.name]['y']}[{b.outputs.index(label)}]"
    if label in _EXTERNAL:
        return _EXTERNAL[label]
    _fail(f"a firmware block reads {label!r}, which nhc_step does not take (it takes the "
          f"measured pose, meas_fresh and the reference)")


def _array(name, values, prec, labels=()) -> str:
    values = list(values) or [0.0]
    rows = []
    for i, v in enumerate(values):
        note = f"  /* {labels[i]} */" if i < len(labels) and labels[i] else ""
        rows.append(f"    {c_literal(v, prec)},{note}")
    return f"static const nhc_real {name}[{len(values)}] = {{\n" + "\n".join(rows) + "\n};\n"


def build_module(spec, precision: str = "double") -> CExport:
    """The C module of a checked spec (:func:`export_spec`), in memory."""
    from ..simulate import build
    from .drive import drive_voltages
    if precision not in ("double", "float"):
        _fail(f"precision must be 'double' or 'float', got {precision!r}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConditionWarning)
        setup = build(spec)
    blocks = _firmware(setup)
    names = {b.name: b for b in blocks}
    est, ctrl = names["estimator"], names["controller"]
    if est.sys.kernels.update is None:
        _fail("the export needs the estimator's discrete form (a discretization)")
    from ..fast.compile import substeps_of
    substeps = substeps_of(setup.loop)
    mod = CModule(precision, sources=_generated_sources(spec))
    ref_block = {b.name: b for b in setup.loop.syslist}["reference"]
    prec = precision
    try:
        for b in blocks:
            types = (REAL, Arr(b.nstates), Arr(len(b.inputs)), Arr(len(b.p)))
            for role in ("out", "rhs", "update"):
                fn = getattr(b.sys.kernels, role)
                if fn is not None:
                    b.cnames[role], result = mod.function(fn, types)
                    want = b.nstates if role != "out" else len(b.outputs)
                    if not isinstance(result, Arr) or result.n != want:
                        _fail(f"the {b.name}'s {role} kernel returns {result}, not {want} "
                              f"numbers")
        p_ref = np.asarray(kernel_vector(ref_block, {}), float)
        ref_name, ref_result = mod.function(ref_block.kernels.out,
                                            (REAL, Arr(0), Arr(0), Arr(len(p_ref))))
        from ..blocks.bsmc import estimate_coordinates
        init_name, _ = mod.function(estimate_coordinates, (Arr(5),))
        drive = spec.actuator is not None
        if drive:
            drive_name, _ = mod.function(drive_voltages, (Arr(2), Arr(2), Arr(9)))
    except TranslationError as exc:
        _fail(str(exc))
    _check_initial_state(spec, est)
    motor_p = None
    if drive:
        act = {b.name: b for b in setup.loop.syslist}["actuator"]
        motor_p = np.asarray(kernel_vector(act, {}), float)

    order = _order(blocks)
    buffers = {b.name: {"u": f"u_{b.name}", "y": f"y_{b.name}"} for b in blocks}
    tau_src = [_source_of(s, blocks, buffers) for s in ("tau_r", "tau_l")]
    torque_block = next(b for b in blocks if "tau_r" in b.outputs)
    cmd_labels = [s for s in ctrl.outputs if s in ("tau_r", "tau_l", "tau_comp_r", "tau_comp_l")]
    tau_max = float(getattr(spec.gains, "tau_max", math.inf))

    lines = []
    w = lines.append
    w("void nhc_step(nhc_ctx *ctx, nhc_real t, const nhc_real pose_meas[3], int meas_fresh,")
    w("              const nhc_real ref[NHC_N_REF], nhc_real cmd_out[2])")
    w("{")
    for b in blocks:
        w(f"    nhc_real {buffers[b.name]['u']}[{max(len(b.inputs), 1)}];")
        w(f"    nhc_real {buffers[b.name]['y']}[{max(len(b.outputs), 1)}];")
    w("    int m;")
    w("    (void)m;")
    w("    /* the outputs, in evaluation order, from the inputs each reads */")
    for b in order:
        for j in b.reads:
            w(f"    {buffers[b.name]['u']}[{j}] = {_source_of(b.inputs[j], blocks, buffers)};"
              f"  /* {b.inputs[j]} */")
        xs = f"ctx->x_{b.name}" if b.nstates else "0"
        w(f"    {b.cnames['out']}(t, {xs}, {buffers[b.name]['u']}, NHC_P_{b.name}, "
          f"{buffers[b.name]['y']});")
    w("    /* every block's other inputs, held over the sample */")
    for b in blocks:
        for j, label in enumerate(b.inputs):
            if j not in b.reads:
                w(f"    {buffers[b.name]['u']}[{j}] = {_source_of(label, blocks, buffers)};"
                  f"  /* {label} */")
    for b in blocks:
        if b.nstates and b.cnames.get("rhs"):
            w(_rk4(b, buffers[b.name]["u"], substeps, prec))
    for b in blocks:
        if b.nstates and b.cnames.get("update"):
            w("    {")
            w(f"        nhc_real next[{b.nstates}];")
            w(f"        {b.cnames['update']}(t, ctx->x_{b.name}, {buffers[b.name]['u']}, "
              f"NHC_P_{b.name}, next);")
            w(f"        for (m = 0; m < {b.nstates}; m++) ctx->x_{b.name}[m] = next[m];")
            w("    }")
    w("    /* the command and the status */")
    w(f"    cmd_out[0] = {tau_src[0]};")
    w(f"    cmd_out[1] = {tau_src[1]};")
    w("    ctx->fault = !(isfinite(cmd_out[0]) && isfinite(cmd_out[1]));")
    w("    if (ctx->fault) {")
    w("        cmd_out[0] = 0;")
    w("        cmd_out[1] = 0;")
    w("    }")
    yc = buffers["controller"]["y"]
    if "c1_margin" in ctrl.outputs:
        w(f"    ctx->c1_margin = {yc}[{ctrl.outputs.index('c1_margin')}];")
    if math.isfinite(tau_max):
        i0, i1 = (ctrl.outputs.index(s) for s in cmd_labels[:2])
        fab = "fabsf" if prec == "float" else "fabs"
        w(f"    ctx->saturated = ({fab}({yc}[{i0}]) >= NHC_TAU_MAX) "
          f"|| ({fab}({yc}[{i1}]) >= NHC_TAU_MAX);")
    else:
        w("    ctx->saturated = 0;")
    w("    ctx->tau_cmd[0] = cmd_out[0];")
    w("    ctx->tau_cmd[1] = cmd_out[1];")
    w("    ctx->steps += 1;")
    w("}")
    step_text = "\n".join(lines) + "\n"

    info = dict(precision=precision, sample_time=spec.sample_time,
                settings=spec.settings(), substeps=substeps, tau_max=tau_max,
                blocks={b.name: dict(states=b.nstates, inputs=list(b.inputs),
                                     outputs=list(b.outputs), params=len(b.p),
                                     kernels={r: getattr(b.sys.kernels, r).py_func.__name__
                                              for r in ("out", "rhs", "update")
                                              if getattr(b.sys.kernels, r) is not None})
                        for b in blocks},
                torque_block=torque_block.name, drive=bool(drive),
                reference=REF_SIGNALS)
    header = _header(spec, blocks, prec, tau_max, drive, info)
    src = [_preamble(spec, prec), mod.text()]
    for b in blocks:
        labels = list(b.sys.kernels.params) + [""] * (len(b.p) - len(b.sys.kernels.params))
        src.append(f"/* kernel vector of the {b.name} block ({len(b.p)} numbers) */\n"
                   + _array(f"NHC_P_{b.name}", b.p, prec, labels))
        if b.name != "estimator" and b.nstates:
            src.append(_array(f"NHC_X0_{b.name}", b.x0, prec))
    src.append(_array("NHC_P_reference", p_ref, prec))
    if drive:
        from ..blocks.actuators import MOTOR_NAMES
        src.append(_array("NHC_P_motor", motor_p, prec, MOTOR_NAMES))
    src.append(_init(blocks, est, init_name, prec))
    src.append(step_text)
    src.append("void nhc_reference(nhc_real t, nhc_real ref_out[NHC_N_REF])\n{\n"
               f"    {ref_name}(t, 0, 0, NHC_P_reference, ref_out);\n}}\n")
    if drive:
        src.append("void nhc_drive(const nhc_real tau[2], const nhc_real wheel_speed[2],\n"
                   "               nhc_real volts_out[2])\n{\n"
                   f"    {drive_name}(tau, wheel_speed, NHC_P_motor, volts_out);\n}}\n")
    return CExport(header, "\n".join(src), spec, setup, info)


def _generated_sources(spec) -> dict:
    """Sources of the kernels made by ``exec`` (a derived system's terms, the explicit
    steppers), regenerated from the same generators."""
    from ..blocks.estimators import discrete
    out = {}
    for (_rhs, nstates, nparams, ninputs, method), fn in discrete._STEPPERS.items():
        out[fn.py_func] = discrete._stepper_source(nstates, nparams, ninputs, method)
    model = spec.model
    if model is not None and hasattr(model, "compiled") and hasattr(model, "_terms_exprs"):
        from ..systems.derived import generate_source
        terms = model.compiled()["terms"]
        text = generate_source("derived_terms", [("z", list(model.z)),
                                                 ("p", list(model.system.params))],
                               model._terms_exprs)
        out[terms.py_func] = text
    return out


def _check_initial_state(spec, est):
    """nhc_init maps the pose guess as the estimator block does: the normal-form image
    of (x, y, θ) at rest, the extra states zero. Refused where it does not."""
    from ..blocks.bsmc import estimate_coordinates
    guess = np.array([*spec.xhat0, 0.0, 0.0])
    want = np.zeros(est.nstates)
    want[:5] = estimate_coordinates(guess)
    if not np.allclose(est.x0, want, rtol=0, atol=1e-12):
        _fail(f"the {spec.estimator.name} estimator's initial state is not the normal-form "
              f"image of the pose guess; nhc_init cannot make it")


def _rk4(b, u, substeps, prec):
    """RK4 substeps of a continuous firmware block, element by element as
    :func:`nhcontrol.fast.compile._sampled_functions` writes them."""
    n, L = b.nstates, lambda v: c_literal(v, prec)
    f, P, X = b.cnames["rhs"], f"NHC_P_{b.name}", f"ctx->x_{b.name}"
    return "\n".join([
        "    {  /* RK4 substeps, the inputs held */",
        f"        nhc_real x[{n}], k1[{n}], k2[{n}], k3[{n}], k4[{n}], s[{n}];",
        f"        const nhc_real hs = NHC_TS / {substeps};",
        "        int j;",
        f"        for (m = 0; m < {n}; m++) x[m] = {X}[m];",
        f"        for (j = 0; j < {substeps}; j++) {{",
        "            const nhc_real ti = t + j * hs;",
        f"            {f}(ti, x, {u}, {P}, k1);",
        f"            for (m = 0; m < {n}; m++) s[m] = x[m] + {L(0.5)} * hs * k1[m];",
        f"            {f}(ti + {L(0.5)} * hs, s, {u}, {P}, k2);",
        f"            for (m = 0; m < {n}; m++) s[m] = x[m] + {L(0.5)} * hs * k2[m];",
        f"            {f}(ti + {L(0.5)} * hs, s, {u}, {P}, k3);",
        f"            for (m = 0; m < {n}; m++) s[m] = x[m] + hs * k3[m];",
        f"            {f}(ti + hs, s, {u}, {P}, k4);",
        f"            for (m = 0; m < {n}; m++) x[m] = x[m] + (hs / {L(6.0)}) * (k1[m] + "
        f"{L(2.0)} * k2[m] + {L(2.0)} * k3[m] + k4[m]);",
        "        }",
        f"        for (m = 0; m < {n}; m++) {X}[m] = x[m];",
        "    }"])


def _init(blocks, est, init_name, prec) -> str:
    lines = ["void nhc_init(nhc_ctx *ctx, const nhc_real pose_hat0[3])", "{",
             "    nhc_real guess[5];", "    nhc_real z[5];", "    int m;",
             "    guess[0] = pose_hat0[0];", "    guess[1] = pose_hat0[1];",
             "    guess[2] = pose_hat0[2];", "    guess[3] = 0;", "    guess[4] = 0;",
             f"    {init_name}(guess, z);",
             "    for (m = 0; m < 5; m++) ctx->x_estimator[m] = z[m];"]
    if est.nstates > 5:
        lines.append(f"    for (m = 5; m < {est.nstates}; m++) ctx->x_estimator[m] = 0;")
    for b in blocks:
        if b.name != "estimator" and b.nstates:
            lines.append(f"    for (m = 0; m < {b.nstates}; m++) ctx->x_{b.name}[m] = "
                         f"NHC_X0_{b.name}[m];")
    lines += ["    ctx->tau_cmd[0] = 0;", "    ctx->tau_cmd[1] = 0;", "    ctx->c1_margin = 0;",
              "    ctx->saturated = 0;", "    ctx->fault = 0;", "    ctx->steps = 0;", "}", ""]
    return "\n".join(lines)


def _preamble(spec, prec) -> str:
    return ("/* nhcontrol_ctrl.c: generated by nhcontrol export c; do not edit.\n"
            " * The kernels below are translated from the toolbox's own kernels\n"
            " * (nhcontrol.export.cgen); no dynamic memory, no global mutable state. */\n"
            "#include <math.h>\n#include \"nhcontrol_ctrl.h\"\n")


def _header(spec, blocks, prec, tau_max, drive, info) -> str:
    g = "NHCONTROL_CTRL_H"
    ctype = "float" if prec == "float" else "double"
    ctx = []
    for b in blocks:
        if b.nstates:
            ctx.append(f"    nhc_real x_{b.name}[{b.nstates}];  /* {b.name} state: "
                       f"{', '.join(b.sys.state_labels)} */")
    ref = "\n".join(f" *   ref[{i:2d}] {s:10s} {_REF_HELP.get(s, '')}"
                    for i, s in enumerate(REF_SIGNALS))
    tau_line = (f"#define NHC_TAU_MAX {c_literal(tau_max, prec)}  /* torque bound per wheel "
                f"[N m] */" if math.isfinite(tau_max) else "/* no torque bound */")
    robot = f", robot {spec.robot}" if spec.robot else ""
    delay = f", computation delay {spec.delay} sample(s)" if spec.delay else ""
    late = ("" if not spec.delay else
            f"\n *              with the computation delay: those computed {spec.delay} "
            "sample(s) earlier,\n *              ready at the start of the step")
    volts = (" *   nhc_drive  turns them into the motor voltages [V_r, V_l] (V), given the "
             "wheel speeds\n *              [omega_r, omega_l] (rad/s)\n" if drive else "")
    text = f"""/* nhcontrol_ctrl.h: generated by nhcontrol export c; do not edit.
 *
 * {spec.controller.name} controller with the {spec.estimator.name} observer
 * ({spec.discretization} form), system {spec.system.name}{robot},
 * sampled at Ts = {spec.sample_time:g} s{delay}.
 *
 * Call nhc_init once, then nhc_step once per sample, at t = k Ts:
 *   pose_meas  measured pose [x (m), y (m), theta (rad)]; theta continuous (unwrapped)
 *   meas_fresh 1 when a new pose measurement arrived this sample, else 0
 *              (the observer then predicts)
 *   ref        the reference at t, NHC_N_REF numbers (nhc_reference(t, ref) makes the
 *              toolbox's; any other path must give the same layout):
{ref}
 *   cmd_out    the wheel torques [tau_r, tau_l] (N m) to apply from t on{late}
{volts} */
#ifndef {g}
#define {g}

typedef {ctype} nhc_real;

#define NHC_TS {c_literal(spec.sample_time, prec)}  /* sample time [s] */
#define NHC_N_REF {len(REF_SIGNALS)}
{tau_line}
#define NHC_HAS_DRIVE {1 if drive else 0}

typedef struct {{
{chr(10).join(ctx)}
    nhc_real tau_cmd[2];  /* the command of the last step [N m] */
    nhc_real c1_margin;   /* condition C1: |omega_r| - |k1 e11|, > 0 where it holds */
    int saturated;        /* the torque bound was active at the last step */
    int fault;            /* the last command was not finite (then 0 was sent) */
    unsigned long steps;  /* steps since nhc_init */
}} nhc_ctx;

void nhc_init(nhc_ctx *ctx, const nhc_real pose_hat0[3]);
void nhc_step(nhc_ctx *ctx, nhc_real t, const nhc_real pose_meas[3], int meas_fresh,
              const nhc_real ref[NHC_N_REF], nhc_real cmd_out[2]);
void nhc_reference(nhc_real t, nhc_real ref_out[NHC_N_REF]);
"""
    if drive:
        text += ("void nhc_drive(const nhc_real tau[2], const nhc_real wheel_speed[2],\n"
                 "               nhc_real volts_out[2]);\n")
    return text + f"\n#endif /* {g} */\n"


def read_gains(gains):
    """Controller and estimator gains from a dict or a JSON file.

    ``{"k1": 2.0, ...}`` (the controller's), or ``{"controller": {...},
    "estimator": {...}}``.
    """
    if gains is None:
        return None, None
    if not isinstance(gains, Mapping) and hasattr(gains, "__dataclass_fields__"):
        return gains, None
    if isinstance(gains, (str, Path)):
        try:
            gains = json.loads(Path(gains).read_text())
        except (OSError, ValueError) as exc:
            _fail(f"cannot read the gains file {str(gains)!r}: {exc}")
    if not isinstance(gains, Mapping):
        _fail("gains must be a JSON object of gains by name")
    if set(gains) <= {"controller", "estimator"}:
        return gains.get("controller"), gains.get("estimator")
    return dict(gains), None


def export_c(controller: str = "bsmc", estimator: str = "hgo", sample_time: float = 1e-3,
             discretization: str | None = None, gains=None, robot: str | None = None,
             system: str | None = None, precision: str = "double", out=None,
             reference: str = "circle", delay: float | None = None,
             sequence_seconds: float = 1.0) -> CExport:
    """Export the digital controller and observer as a dependency-free C99 module.

    The C is translated from the kernels of the loop's estimator (its discrete form),
    controller and computation delay, in the order of the Python sampled-data loop's
    sample, with their kernel vectors (gains, nominal model, Ts, the discrete form's
    coefficients, the torque bound) as constants (``docs/export.md``).

    Parameters
    ----------
    controller : str
        ``"bsmc"`` (default) or ``"backstepping"``.
    estimator : str
        ``"hgo"`` (default), ``"ehgo"`` or ``"sta"``.
    sample_time : float
        Ts [s]; it must be below the largest stable sample time of the
        discretization that the linear analysis gives
        (``nhcontrol.analysis.digital.max_sample_time``).
    discretization : str, optional
        The estimator's discrete form (default its recommended one: ``"zoh"`` for
        the HGOs, ``"implicit"`` for the super-twisting observer).
    gains : dict, gains object or path, optional
        The controller's gains by name, or ``{"controller": {...}, "estimator":
        {...}}``, or a JSON file of either.
    robot : str, optional
        A robot preset (``nhcontrol.robots``): its parameters, gains, torque bound
        and motors, whose voltage law is exported as ``nhc_drive``.
    system : str, optional
        A registered system of the class (default ``"wmr"``).
    precision : str
        What ``nhc_real`` is: ``"double"`` (default) or ``"float"``.
    out : path, optional
        Write the module there as one result set (a re-export replaces it whole);
        None: in memory only.
    reference : str
        The reference exported as ``nhc_reference`` (a function of t), and whose
        gain set applies (``"posture"``: the posture gains).
    delay : float, optional
        The computation delay [s], a whole number of samples.
    sequence_seconds : float
        Length of the stored measurement sequence ``sequence.csv`` that ``main.c``
        replays (a run of the Python sampled-data loop); 0: none.

    Returns
    -------
    CExport
        The module's texts (``header``, ``source``), its spec and settings (``info``).

    Raises
    ------
    ExportError
        Unsupported settings, a sample time beyond the stable one, gains that fail
        the Hurwitz check or the conditions C1 to C3 (one line; nothing is written).

    Examples
    --------
    >>> import nhcontrol
    >>> mod = nhcontrol.export_c(controller="bsmc", estimator="hgo",
    ...                          sample_time=1e-3, sequence_seconds=0)
    >>> "void nhc_step(nhc_ctx *ctx" in mod.header
    True
    >>> mod.info["blocks"]["estimator"]["kernels"]["update"]
    'hgo_zoh_update'
    >>> nhcontrol.export_c(controller="bsmc", estimator="ekf")
    Traceback (most recent call last):
    ...
    nhcontrol.export.module.ExportError: the C export does not support the estimator 'ekf'; ...
    """
    from .files import write_module
    ctrl_gains, est_gains = read_gains(gains)
    spec = export_spec(controller, estimator, sample_time, discretization, ctrl_gains, robot,
                       system, reference, delay, est_gains)
    result = build_module(spec, precision)
    if out is not None:
        write_module(result, out, sequence_seconds)
    return result
