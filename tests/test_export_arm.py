"""Cross builds of the exported module: Cortex-M4F sizes and stack, ARM Linux under qemu
(the stored sequence, and the closed loop around the toolbox's plant).

Each test skips, naming the missing tool, where a cross tool is absent (``.ci/run``
installs them: gcc-arm-none-eabi, libnewlib-arm-none-eabi, gcc-arm-linux-gnueabihf,
qemu-user).
"""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from nhcontrol.export import export_c
from nhcontrol.export.arm import (
    ServedFirmware,
    arm_linux_example,
    cortex_m4,
    stack_usage,
    tools_missing,
)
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


def _need(*tools):
    missing = tools_missing(*tools)
    if missing:
        pytest.skip(f"{', '.join(missing)} not installed (.ci/run installs the cross tools)")


@pytest.fixture(scope="module")
def float_module(tmp_path_factory):
    out = tmp_path_factory.mktemp("arm") / "module"
    mod = export_c(out=out, precision="float", sequence_seconds=0.5)
    return out, mod


def test_cortex_m4_build_sizes_and_stack(float_module):
    _need("arm-none-eabi-gcc", "arm-none-eabi-size")
    out, mod = float_module
    r = cortex_m4(out)
    obj = r["object"]
    # no global mutable state: nothing in .data or .bss; the constants are in flash
    assert obj["data"] == 0 and obj["bss"] == 0
    n_const = sum(b["params"] for b in mod.info["blocks"].values())
    assert obj["text"] > 4 * n_const  # the baked float constants are part of it
    assert r["image"]["text"] > obj["text"]  # newlib's libm linked: every call resolves
    st = r["stack"]
    assert st["path"][0] == "nhc_step" and st["worst"] >= st["frame"] > 0
    assert st["worst"] < 4096  # a small MCU's task stack
    # the image's prologues give gcc's own frame for nhc_step, and with newlib's libm
    # (its argument reduction's buffers) the worst case only grows
    im = r["image_stack"]
    assert im["frame"] == st["frame"] and im["worst"] >= st["worst"]
    assert im["path"][:len(st["path"])] == st["path"] or im["worst"] > st["worst"]
    assert set(st["external"]) <= {"sinf", "cosf", "ceilf", "atan2f", "sqrtf", "tanhf",
                                   "sinhf", "log1pf", "logf", "expf", "fabsf"}


def test_stack_usage_takes_the_deepest_chain():
    ci = """
node: { title: "f.c:nhc_step" label: "nhc_step\\nf.c:1:1\\n100 bytes (static)" }
node: { title: "f.c:a" label: "a\\nf.c:2:1\\n30 bytes (static)" }
node: { title: "f.c:b" label: "b\\nf.c:3:1\\n50 bytes (static)" }
node: { title: "f.c:c" label: "c\\nf.c:4:1\\n10 bytes (static)" }
edge: { sourcename: "f.c:nhc_step" targetname: "f.c:a" label: "" }
edge: { sourcename: "f.c:nhc_step" targetname: "f.c:b" label: "" }
edge: { sourcename: "f.c:a" targetname: "f.c:c" label: "" }
edge: { sourcename: "f.c:b" targetname: "sinf" label: "" }
"""
    r = stack_usage(ci)
    assert r["frame"] == 100 and r["worst"] == 150 and r["path"] == ["nhc_step", "b"]
    assert r["external"] == ["sinf"]


def test_arm_linux_under_qemu_matches_host_float(float_module, tmp_path):
    _need("arm-linux-gnueabihf-gcc", "qemu-arm")
    if shutil.which("gcc") is None:
        pytest.skip("gcc not installed (the host build to compare with)")
    out, mod = float_module
    arm = np.loadtxt(arm_linux_example(out).splitlines(), delimiter=",")
    host_exe = tmp_path / "host"
    subprocess.run(["gcc", *CFLAGS, *FLOAT_FLAGS, str(out / "main.c"),
                    str(out / "nhcontrol_ctrl.c"), "-o", str(host_exe), "-lm"], check=True)
    run = subprocess.run([str(host_exe), str(out / "sequence.csv")], capture_output=True,
                         text=True, check=True)
    host = np.loadtxt(run.stdout.splitlines(), delimiter=",")
    assert arm.shape == host.shape and arm.shape[0] == 501
    bound = mod.info["tau_max"]
    assert np.max(np.abs(arm[:, 1:3] - host[:, 1:3])) / bound < FLOAT_TOLERANCE
    assert np.ptp(arm[:, 1]) > 0.1 * bound  # the commands of a real run


@pytest.mark.parametrize("settings", [dict(), dict(robot="turtlebot3_burger", delay=1e-3)],
                         ids=["circle-hgo", "burger-motors-delay"])
def test_closed_loop_on_emulated_arm(tmp_path, settings):
    """Processor in the loop on the emulated ARM: the example under ``qemu-arm --serve``
    is the controller of the toolbox's plant, step by step; it commands what the host
    float build commands (the motors driven by its voltages), within the tolerance of
    the Python loop."""
    _need("arm-linux-gnueabihf-gcc", "qemu-arm")
    if shutil.which("gcc") is None:
        pytest.skip("gcc not installed (the host build to compare with)")
    mod = export_c(out=tmp_path / "m", precision="float", sequence_seconds=0, **settings)
    setup = build(mod.spec.replace(t_final=1.0))
    arm = ServedFirmware(tmp_path / "m", mod)
    try:
        a = closed_loop(arm, setup, 1000)
    finally:
        arm.close()
    h = closed_loop(Firmware(compile_shared(tmp_path / "m", "float"), mod), setup, 1000)
    bound = mod.info["tau_max"]
    assert np.max(np.abs(a["tau"] - h["tau"])) / bound < FLOAT_TOLERANCE
    if settings:
        assert np.max(np.abs(a["volts"] - h["volts"])) < FLOAT_TOLERANCE * 11.1
    dev = float_deviation(a["tau"], python_commands(setup, 1000)["tau"], bound)
    assert dev["max"] < FLOAT_TOLERANCE and dev["beyond"] == 0
