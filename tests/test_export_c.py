"""The C99 export: the translator against numba, and processor-in-the-loop on the host.

The host builds use the system gcc with the issue's flags (``-std=c99 -Wall -Wextra
-Werror -pedantic -O2``, plus ``-Wdouble-promotion -Wfloat-conversion`` for float),
load the module with ctypes and close the loop around the toolbox's plant
(:func:`nhcontrol.export.pil.closed_loop`); the commands are compared with the
toolbox's sampled-data loop on the same samples.
"""

from __future__ import annotations

import ctypes
import math
import shutil
import subprocess

import numpy as np
import pytest
from numba import njit

from nhcontrol.export import ExportError, export_c
from nhcontrol.export.cgen import INT, REAL, Arr, CModule, TranslationError
from nhcontrol.export.pil import (
    CFLAGS,
    FLOAT_FLAGS,
    FLOAT_TOLERANCE,
    Firmware,
    closed_loop,
    compile_shared,
    float_deviation,
    python_commands,
)
from nhcontrol.simulate import build

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None,
                                reason="no C compiler (gcc) on this machine")

#: Double: the same operations in the same order as numba, so the commands agree to
#: rounding (they agree bit for bit on this machine).
DOUBLE_TOLERANCE = 1e-9

# --- the translator ---------------------------------------------------------------

SCALE = 2.5
STEPS = 3


@njit
def _helper(a, b):
    return a * b - SCALE, max(a, b)


@njit
def _constructs(x, y, v):
    """One of each construct the kernels use."""
    p, q = _helper(x, y)
    r = min(p, q, 1.5) + abs(x - y) ** 2 - x ** 3 + y ** -2
    if x > y and not y > 0.5:
        s = math.sin(x) * math.exp(-abs(y))
    elif 0.1 < x < 0.9:
        s = math.atan2(y, x) + math.sqrt(abs(x) + 1.0)
    else:
        s = math.tanh(x) - math.log1p(abs(y)) + math.pi
    t = s if r > 0.0 else -s
    acc = 0.0
    for i in range(STEPS):
        acc += v[i] * (i + 1)
    w = v[1:]
    k = 0
    while k < 10:
        k += 3
        if k > 6:
            break
    n = 7 // 2 - 7 % 3
    out = np.empty(3)
    out[0], out[1] = t + acc, w[0] + w[1] * n
    out[2] = float(k) + math.floor(x * 3.0) + math.copysign(1.0, y) + r
    return p, q, out


@njit
def _raises(x):
    if x > 1.0:
        raise ValueError("too big")
    return 2.0 * x, x


def _c_wrapper(mod, fn, argtypes, name="entry"):
    """An extern function ``name(const double *in, double *out)`` around ``fn``'s C."""
    cname, result = mod.function(fn, argtypes)
    args, pos, pre = [], 0, []
    for t in argtypes:
        if t == REAL:
            args.append(f"in[{pos}]")
            pos += 1
        elif t == INT:
            args.append(f"(long)in[{pos}]")
            pos += 1
        else:
            args.append(f"in + {pos}")
            pos += t.n
    n = mod.size(result) if not isinstance(result, str) else 1
    body = (f"{cname}({', '.join(args)}, out);" if not isinstance(result, str)
            else f"out[0] = {cname}({', '.join(args)});")
    text = ("#include <math.h>\ntypedef double nhc_real;\n" + mod.text()
            + f"void {name}(const double *in, double *out);\n"
            f"void {name}(const double *in, double *out) {{ {' '.join(pre)}{body} }}\n")
    return text, pos, n


def _load(text, tmp_path, stem):
    src = tmp_path / f"{stem}.c"
    src.write_text(text)
    lib = tmp_path / f"{stem}.so"
    done = subprocess.run(["gcc", *CFLAGS, "-shared", "-fPIC", str(src), "-o", str(lib),
                           "-lm"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return ctypes.CDLL(str(lib))


def _call(lib, values, n_out):
    d = ctypes.c_double
    out = (d * n_out)()
    lib.entry((d * len(values))(*values), out)
    return np.array(out[:])


def test_translator_constructs_match_numba(tmp_path, rng):
    mod = CModule("double")
    text, n_in, n_out = _c_wrapper(mod, _constructs, (REAL, REAL, Arr(3)))
    assert "nhc_out" in text and "(v) + 1" in text  # a slice is a pointer offset
    lib = _load(text, tmp_path, "constructs")
    for _ in range(300):
        x, y = rng.uniform(-2, 2, 2)
        v = rng.normal(size=3)
        p, q, out = _constructs(x, y, v)
        want = np.array([p, q, *out])
        got = _call(lib, [x, y, *v], n_out)
        np.testing.assert_allclose(got, want, rtol=1e-15, atol=1e-15)


def test_translator_raise_gives_nan(tmp_path):
    mod = CModule("double")
    text, _, n_out = _c_wrapper(mod, _raises, (REAL,))
    lib = _load(text, tmp_path, "raises")
    assert np.array_equal(_call(lib, [0.5], n_out), [1.0, 0.5])
    assert np.all(np.isnan(_call(lib, [2.0], n_out)))


def test_translator_float_build_compiles_clean(tmp_path):
    mod = CModule("float")
    mod.function(_constructs, (REAL, REAL, Arr(3)))
    text = ("#include <math.h>\ntypedef float nhc_real;\n" + mod.text()
            + "void use(float *o);\nvoid use(float *o) { float v[3] = {1, 2, 3}; "
            + "nhk_test_export_c__constructs(0.5f, 0.25f, v, o); }\n")
    src = tmp_path / "f.c"
    src.write_text(text)
    done = subprocess.run(["gcc", *CFLAGS, *FLOAT_FLAGS, "-c", str(src), "-o",
                           str(tmp_path / "f.o")], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "sinf(" in text and "expf(" in text and "2.5f" in text


@njit
def _unsupported(x):
    return [v for v in (x, x)]


@njit
def _string(x):
    s = "a"
    return x, s


def test_translator_refuses_with_function_and_line():
    import inspect
    for fn, what, offset in ((_unsupported, "ListComp", 2), (_string, "not a number", 2)):
        with pytest.raises(TranslationError) as err:
            CModule().function(fn, (REAL,))
        msg = str(err.value)
        line = inspect.getsourcelines(fn.py_func)[1] + offset  # the offending line
        assert fn.__name__ in msg and f"test_export_c.py:{line})" in msg and what in msg
        assert "\n" not in msg


# --- processor in the loop ---------------------------------------------------------

_EXPORTS: dict = {}


def _firmware(tmp_path_factory, precision="double", **settings):
    key = (precision, tuple(sorted(settings.items())))
    if key not in _EXPORTS:
        folder = tmp_path_factory.mktemp("export")
        mod = export_c(sequence_seconds=0, out=folder, precision=precision, **settings)
        _EXPORTS[key] = mod, Firmware(compile_shared(folder, precision), mod)
    return _EXPORTS[key]


def _pil(tmp_path_factory, seconds, precision="double", **settings):
    mod, fw = _firmware(tmp_path_factory, precision, **settings)
    setup = build(mod.spec.replace(t_final=seconds))
    n = int(round(seconds / mod.spec.sample_time))
    c = closed_loop(fw, setup, n)
    p = python_commands(setup, n)
    return c, p, mod


CASES = {
    "circle-hgo": dict(),
    "posture-hgo": dict(reference="posture"),
    "circle-sta": dict(estimator="sta"),
    "circle-ehgo": dict(estimator="ehgo"),
    "circle-backstepping": dict(controller="backstepping"),
    "burger-motors-delay": dict(robot="turtlebot3_burger", delay=1e-3),
    "derived-inertial": dict(system="inertial_ddr"),
    "circle-hgo-rk4": dict(discretization="rk4"),
}
#: In the slow set: each case compiles its own sampled loop once (a quarter of a minute
#: on a fresh cache), and the derived system's kernels compile in memory in every process
#: (its model primitive's translation is tested by default).
SLOW_CASES = ("circle-ehgo", "circle-backstepping", "derived-inertial", "circle-hgo-rk4")


@pytest.mark.parametrize("case", [pytest.param(c, marks=pytest.mark.slow) if c in SLOW_CASES
                                  else c for c in CASES])
def test_pil_double_matches_python_loop(tmp_path_factory, case):
    c, p, mod = _pil(tmp_path_factory, 1.0, **CASES[case])
    assert c["tau"].shape == p["tau"].shape == (1000, 2)
    assert np.all(np.isfinite(c["tau"]))
    # the run is a real one: the commands move, and reach the bound at the start
    assert np.ptp(p["tau"]) > 0.1 * mod.info["tau_max"]
    np.testing.assert_allclose(c["tau"], p["tau"], rtol=0, atol=DOUBLE_TOLERANCE)


#: From where (a fraction of the run) the float build of the backstepping controller is
#: compared: its transient, where the torque switches between the bounds, is sensitive
#: beyond float's precision: in double, moving the start by 1e-7 m moves its commands by
#: 0.19 of the bound there, the BSMC's by 8e-6 (docs/export.md). After it, both agree.
SETTLED = {"circle-backstepping": 0.6}


def _float_ok(c, p, mod, case=None):
    start = int(SETTLED.get(case, 0.0) * len(p["tau"]))
    dev = float_deviation(c["tau"][start:], p["tau"][start:], mod.info["tau_max"])
    assert dev["max"] < FLOAT_TOLERANCE, dev
    assert dev["beyond"] <= 0.01 * dev["samples"], dev  # a switch moved: rare
    assert dev["raw"] > 0  # a float build is not the double one
    return dev


@pytest.mark.parametrize("case", ["circle-hgo", "posture-hgo"])
def test_pil_float_within_stated_tolerance(tmp_path_factory, case):
    c, p, mod = _pil(tmp_path_factory, 1.0, precision="float", **CASES[case])
    _float_ok(c, p, mod)


def test_float_deviation_sets_switches_apart():
    want = np.zeros((50, 2))
    want[:20, 0], want[20:, 0] = -40.0, 40.0  # the loop switches bounds at sample 20
    tau = want.copy()
    tau[19, 0] = 40.0  # the float build one sample earlier
    tau[40, 1] = 0.1
    dev = float_deviation(tau, want, 40.0)
    assert dev["raw"] == 2.0 and dev["max"] == pytest.approx(0.1 / 40)
    assert dev["switches"] == 5 and dev["beyond"] == 1  # samples 17..21 set apart


@pytest.mark.slow
@pytest.mark.parametrize("case", ["circle-hgo", "posture-hgo", "burger-motors-delay",
                                  "circle-ehgo", "circle-sta", "circle-backstepping"])
def test_pil_ten_seconds(tmp_path_factory, case):
    c, p, mod = _pil(tmp_path_factory, 10.0, **CASES[case])
    np.testing.assert_allclose(c["tau"], p["tau"], rtol=0, atol=DOUBLE_TOLERANCE)
    cf, pf, _ = _pil(tmp_path_factory, 10.0, precision="float", **CASES[case])
    _float_ok(cf, pf, mod, case)


def test_status_flags_follow_the_controller(tmp_path_factory):
    c, p, mod = _pil(tmp_path_factory, 1.0)
    sig = p["signals"]
    np.testing.assert_allclose(c["c1_margin"], sig["c1_margin"], rtol=0, atol=1e-9)
    bound = mod.info["tau_max"]
    at_bound = (np.abs(sig["tau_r"]) >= bound) | (np.abs(sig["tau_l"]) >= bound)
    assert np.array_equal(c["saturated"].astype(bool), at_bound) and at_bound.any()


def test_reference_functions_match_the_reference_block(tmp_path_factory):
    mod, fw = _firmware(tmp_path_factory)
    setup = build(mod.spec.replace(t_final=1.0))
    ref_block = {b.name: b for b in setup.loop.syslist}["reference"]
    for t in np.linspace(0.0, 1.0, 7):
        want = ref_block.output(t, [], [])
        np.testing.assert_allclose(fw.reference(t), want, rtol=1e-15, atol=1e-15)


def test_drive_voltage_is_the_closed_form_and_drives_the_armature(rng):
    """The one voltage law (the actuator's, which firmware exports) against its closed form,
    V = sat_Vmax(R sat_imax(τ / (η N kt)) + ke N ϖ), and the armature derivative it drives."""
    from nhcontrol.blocks.actuators import (
        MOTOR_NAMES,
        XL430_W250,
        inversion_voltage,
        motor_inversion_rhs,
    )
    m = XL430_W250
    p = np.array([getattr(m, n) for n in MOTOR_NAMES])
    for _ in range(200):
        x = rng.normal(size=2)
        u = np.concatenate([rng.uniform(-3, 3, 2), rng.uniform(-8, 8, 2)])
        d = motor_inversion_rhs(0.0, x, u, p)
        for j in range(2):
            i_cmd = np.clip(u[j] / (m.eta * m.N * m.kt), -m.i_max, m.i_max)
            want = np.clip(m.R * i_cmd + m.ke * m.N * u[2 + j], -m.V_max, m.V_max)
            v = inversion_voltage(u[j], u[2 + j], p)
            assert v == pytest.approx(want, rel=1e-14, abs=1e-14)
            assert d[j] == pytest.approx((v - m.R * x[j] - m.ke * m.N * u[2 + j]) / m.La,
                                         rel=1e-12)


def test_module_writes_and_replaces_a_result_set(tmp_path):
    out = tmp_path / "mod"
    export_c(out=out, sequence_seconds=0.05)
    names = sorted(f.name for f in out.iterdir())
    assert {"nhcontrol_ctrl.h", "nhcontrol_ctrl.c", "main.c", "README.md", "sequence.csv",
            "export.json"} <= set(names)
    export_c(out=out, sequence_seconds=0)  # a re-export replaces the module whole
    assert not (out / "sequence.csv").exists()
    text = (out / "nhcontrol_ctrl.c").read_text()
    assert "malloc" not in text and "#include <math.h>" in text
    assert "#include" not in text.replace("#include <math.h>", "").replace(
        '#include "nhcontrol_ctrl.h"', "")


def test_example_replays_the_stored_sequence(tmp_path):
    out = tmp_path / "mod"
    export_c(out=out, sequence_seconds=0.3)
    exe = tmp_path / "example"
    done = subprocess.run(["gcc", *CFLAGS, str(out / "main.c"), str(out / "nhcontrol_ctrl.c"),
                           "-o", str(exe), "-lm"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    run = subprocess.run([str(exe), str(out / "sequence.csv")], capture_output=True, text=True)
    got = np.loadtxt(run.stdout.splitlines(), delimiter=",")
    seq = np.loadtxt(out / "sequence.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(got[:, 1:3], seq[:, 7:9], rtol=0, atol=DOUBLE_TOLERANCE)


@pytest.mark.parametrize("settings, words", [
    (dict(estimator="ekf"), ["estimator 'ekf'", "supported:"]),
    (dict(controller="nope"), ["controller 'nope'", "supported:"]),
    (dict(sample_time=0.05), ["beyond the largest stable sample time"]),
    (dict(gains={"k1": -1.0}), ["k1"]),
    (dict(reference="posture", gains={"gamma1": 0.3}), ["C2"]),
    (dict(gains={"delta": 0.0}, reference="lemniscate"), ["C1"]),
])
def test_bad_input_is_one_line_and_writes_nothing(tmp_path, settings, words):
    out = tmp_path / "never"
    with pytest.raises(ExportError) as err:
        export_c(out=out, sequence_seconds=0, **settings)
    msg = str(err.value)
    assert "\n" not in msg and all(w in msg for w in words), msg
    assert not out.exists()


def test_hurwitz_failure_of_observer_gains(tmp_path):
    with pytest.raises(ExportError, match="Hurwitz"):
        export_c(gains={"estimator": {"h11": -2.0}}, out=tmp_path / "x", sequence_seconds=0)
    assert not (tmp_path / "x").exists()


def test_double_literals_round_trip():
    from nhcontrol.export.cgen import c_literal
    for v in (0.1, 1e-12, 2.0 / 3.0, math.pi, 5.0, -3.25e7):
        assert float(c_literal(v)) == v
        assert np.float32(float(c_literal(v, "float")[:-1])) == np.float32(v)
    assert c_literal(math.inf) == "HUGE_VAL" and c_literal(math.inf, "float") == "HUGE_VALF"


def test_derived_system_primitive_translates(tmp_path, rng):
    """A derived system's normal-form primitive: generated source, translated, equal."""
    from nhcontrol.export.module import _generated_sources
    from nhcontrol.registry import SYSTEMS
    from nhcontrol.spec import resolve
    from nhcontrol.systems.wmr import nf_coefficients
    spec = resolve("circle", system="inertial_ddr", estimator="hgo")
    model = SYSTEMS["inertial_ddr"].model()
    prim = model.primitives()[nf_coefficients]
    p = model.parameters().array
    mod = CModule("double", sources=_generated_sources(spec))
    text, n_in, n_out = _c_wrapper(mod, prim, (REAL, REAL, REAL, REAL, REAL, Arr(len(p))))
    lib = _load(text, tmp_path, "derived")
    for _ in range(100):
        z = rng.uniform(-2, 2, 5)
        want = np.array(prim(*z, p))
        got = _call(lib, [*z, *p], n_out)
        np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13)


def test_cli_exports_and_refuses(tmp_path, capsys):
    from nhcontrol.cli import main
    out = tmp_path / "c"
    assert main(["export", "c", "--controller", "bsmc", "--estimator", "sta", "--sample-time",
                 "0.001", "--float", "--sequence", "0", "--out", str(out)]) == 0
    assert "typedef float nhc_real;" in (out / "nhcontrol_ctrl.h").read_text()
    gains = tmp_path / "gains.json"
    gains.write_text('{"k1": 0.0}')
    for argv in (["--estimator", "ekf"], ["--sample-time", "0.05"], ["--gains", str(gains)],
                 ["--gains", str(tmp_path / "missing.json")]):
        bad = tmp_path / "bad"
        assert main(["export", "c", *argv, "--out", str(bad)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("nhcontrol export: error:") and "\n" not in err
        assert not bad.exists()


@pytest.mark.parametrize("name", ["cgen", "module", "pil", "arm", "drive"])
def test_module_examples(name):
    """The Examples of the export's modules run as written."""
    import doctest
    import importlib
    module = importlib.import_module(f"nhcontrol.export.{name}")
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0
