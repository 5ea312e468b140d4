"""Processor-in-the-loop match of the C export, its ARM sizes and stack: writes export_match.md.

For each supported combination (and the Burger preset with its motors and a one-sample
computation delay), export the module in double and float, close the loop around the
toolbox's plant for 10 s (``nhcontrol.export.pil.closed_loop``, ±20 % parameters and τd,
the defaults) and compare the commands with the Python sampled-data loop on the same
samples. Then the float module of each on a Cortex-M4F (``arm-none-eabi-size``, the
worst-case stack of ``nhc_step``) and its example under ``qemu-arm`` against the host
float build on the stored sequence.

    PYTHONPATH=$PWD python benchmarks/export_match.py [SECONDS]
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from nhcontrol.export import export_c
from nhcontrol.export.arm import ServedFirmware, arm_linux_example, cortex_m4, tools_missing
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

CASES = {
    "circle, bsmc + hgo": dict(),
    "posture, bsmc + hgo": dict(reference="posture"),
    "circle, bsmc + ehgo": dict(estimator="ehgo"),
    "circle, bsmc + sta": dict(estimator="sta"),
    "circle, backstepping + hgo": dict(controller="backstepping"),
    "Burger circle, motors, 1-sample delay": dict(robot="turtlebot3_burger", delay=1e-3),
}


def pil(folder: Path, precision: str, seconds: float, settings: dict) -> dict:
    mod = export_c(out=folder, precision=precision, sequence_seconds=2.0, **settings)
    fw = Firmware(compile_shared(folder, precision), mod)
    setup = build(mod.spec.replace(t_final=seconds))
    n = int(round(seconds / mod.spec.sample_time))
    c = closed_loop(fw, setup, n)
    p = python_commands(setup, n)
    err = float(np.max(np.abs(c["tau"] - p["tau"])))
    dev = float_deviation(c["tau"], p["tau"], mod.info["tau_max"])
    late = float_deviation(c["tau"][int(0.6 * n):], p["tau"][int(0.6 * n):],
                           mod.info["tau_max"])
    return {"mod": mod, "err": err, "dev": dev, "late": late["max"], "py": p["tau"],
            "setup": setup, "tau": c["tau"], "n": n}


def arm_closed_loop(folder: Path, f: dict) -> float:
    """max |Δτ| [N m] of the closed loop with the example under qemu-arm as the
    controller, against the host float build's closed loop."""
    arm = ServedFirmware(folder, f["mod"])
    try:
        a = closed_loop(arm, f["setup"], f["n"])
    finally:
        arm.close()
    return float(np.max(np.abs(a["tau"] - f["tau"])))


def sensitivity(d: dict, seconds: float) -> float:
    """max |Δτ| / bound (switches apart) of the Python loop itself when its start moves
    by 1e-7 m: how far a perturbation of float's size takes the double loop."""
    spec = d["setup"].spec
    x0 = list(spec.x0)
    x0[0] += 1e-7
    n = len(d["py"])
    moved = python_commands(build(spec.replace(x0=tuple(x0))), n)["tau"]
    return float_deviation(moved, d["py"], d["mod"].info["tau_max"])["max"]


def host_float(folder: Path) -> np.ndarray:
    exe = folder / "host_example"
    subprocess.run(["gcc", *CFLAGS, *FLOAT_FLAGS, str(folder / "main.c"),
                    str(folder / "nhcontrol_ctrl.c"), "-o", str(exe), "-lm"], check=True)
    out = subprocess.run([str(exe), str(folder / "sequence.csv")], capture_output=True,
                         text=True, check=True).stdout
    return np.loadtxt(out.splitlines(), delimiter=",")


def main(seconds: float = 10.0) -> str:
    rows, arm_rows = [], []
    arm_ok = not tools_missing("arm-none-eabi-gcc", "arm-linux-gnueabihf-gcc", "qemu-arm")
    with tempfile.TemporaryDirectory() as tmp:
        for label, settings in CASES.items():
            start = time.perf_counter()
            d = pil(Path(tmp) / "d", "double", seconds, settings)
            f = pil(Path(tmp) / "f", "float", seconds, settings)
            bound = d["mod"].info["tau_max"]
            fd = f["dev"]
            rows.append(f"| {label} | {bound:g} | {d['err']:.3g} | {f['err']:.3g} | "
                        f"{fd['max']:.2e} | {fd['switches']} | {fd['beyond']} | "
                        f"{f['late']:.2e} | {sensitivity(d, seconds):.2e} | "
                        f"{time.perf_counter() - start:.0f} |")
            if arm_ok:
                folder = Path(tmp) / "f"
                m4 = cortex_m4(folder)
                arm = np.loadtxt(arm_linux_example(folder).splitlines(), delimiter=",")
                host = host_float(folder)
                seq = np.loadtxt(folder / "sequence.csv", delimiter=",", skiprows=1)
                o, im, st = m4["object"], m4["image"], m4["stack"]
                libm = m4["image_stack"]["worst"]
                replay = float_deviation(arm[:, 1:3], seq[:, 7:9], bound, 1.0)
                loop = arm_closed_loop(folder, f)
                arm_rows.append(
                    f"| {label} | {o['text']} | {o['data']} | {o['bss']} | {im['text']} / "
                    f"{im['data']} / {im['bss']} | {st['frame']} | {st['worst']} | {libm} | "
                    f"{np.max(np.abs(arm[:, 1:3] - host[:, 1:3])):.3g} | "
                    f"{replay['max']:.2e} | {loop:.3g} |")
                m4_command = m4["command"]
    text = [
        "# The C export: processor-in-the-loop match, ARM sizes and stack",
        "",
        f"`PYTHONPATH=$PWD python benchmarks/export_match.py {seconds:g}` "
        f"({time.strftime('%Y-%m-%d')}).",
        "",
        f"Closed loop for {seconds:g} s around the toolbox's plant (±20 % parameters, "
        "τd = 5 sin 3t N m), Ts = 1 ms, the C step as the controller and observer; "
        "max |Δτ| [N m] against the Python sampled-data loop's commands on the same samples "
        f"(float: stated tolerance {FLOAT_TOLERANCE:g} of the bound).",
        "",
        "| case | τ bound [N m] | double max Δτ | float max Δτ | float max Δτ / bound, "
        "switches set apart | samples set apart | samples beyond the tolerance | "
        "float, last 40 % | double loop, start + 1e-7 m | s |",
        "|---|---|---|---|---|---|---|---|---|---|", *rows, "",
        "A sample is set apart where either loop's command jumps by more than the bound "
        "within a sample (a switch between the bounds, in the transient), with its "
        "neighbours: a rounding may move such a switch by one sample "
        "(`nhcontrol.export.pil.float_deviation`). The last two columns: the float "
        "build over the last 40 % of the run, and how far the double Python loop's own "
        "commands move when its start moves by 1e-7 m (a perturbation of float's size; "
        "switches set apart, relative to the bound).", ""]
    if arm_rows:
        text += [
            "Float module on a Cortex-M4F (`" + m4_command + "`): `arm-none-eabi-size` of "
            "the module's object [bytes]; of a bare image (a stub main, newlib's libm) "
            "text / data / bss; the stack of `nhc_step` [bytes] (its frame, and the "
            "deepest chain of the module's functions, without libm's). The example "
            "(`arm-linux-gnueabihf-gcc -static`, run under `qemu-arm`) on the stored 2 s "
            "sequence: max |Δτ| [N m] against the host float build, and max |Δτ| / bound "
            "against the Python loop's commands, switches set apart (a replay: the "
            "observer is told its own float commands while the measurements came from the "
            "double ones, so it drifts more than in the closed loop).",
            "",
            "| case | text | data | bss | image | nhc_step frame | worst stack | "
            "worst stack with libm | qemu vs host float | replay vs Python / bound | "
            "qemu closed loop vs host |",
            "|---|---|---|---|---|---|---|---|---|---|---|", *arm_rows, "",
            "Worst stack with libm: the same chain in the linked image, newlib's functions "
            "included, from the prologues of `arm-none-eabi-objdump -d` "
            "(`nhcontrol.export.arm.image_stack`; sinf/cosf's argument reduction, "
            "`__kernel_rem_pio2f`, has the largest frame).", "",
            f"The last column: the {seconds:g} s closed loop with the example under "
            "`qemu-arm --serve` as the controller (`nhcontrol.export.arm.ServedFirmware`), "
            "max |Δτ| [N m] against the host float build's closed loop.", ""]
    else:
        text += ["(ARM tools missing: no cross builds.)", ""]
    return "\n".join(text)


if __name__ == "__main__":
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    md = main(seconds)
    Path(__file__).with_name("export_match.md").write_text(md)
    print(md)
