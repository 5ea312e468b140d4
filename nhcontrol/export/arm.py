"""Cross builds of an exported module: a Cortex-M4F object and an ARM Linux example.

:func:`cortex_m4` compiles ``nhcontrol_ctrl.c`` with ``arm-none-eabi-gcc`` for a
Cortex-M4F (``-mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard -Os``, the
host build's warnings as errors), links it into a bare image against newlib's libm
(so every function it calls resolves), and reads ``arm-none-eabi-size`` and the
stack: ``-fstack-usage`` gives each function's frame, ``-fcallgraph-info=su`` the
calls, so the worst case of ``nhc_step`` is its frame plus the deepest chain of the
module's functions it calls (the C library's frames are not known: named apart).
:func:`arm_linux_example` builds ``main.c`` static with ``arm-linux-gnueabihf-gcc`` and
runs it under ``qemu-arm`` on the stored sequence.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

from .pil import CFLAGS, FLOAT_FLAGS

__all__ = ["M4_FLAGS", "cortex_m4", "arm_linux_example", "arm_linux_build", "stack_usage",
           "image_stack", "tools_missing", "ServedFirmware"]

M4_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-Os")
_WARN = tuple(f for f in CFLAGS if f != "-O2")


def tools_missing(*tools) -> list[str]:
    """The tools of ``tools`` not on the PATH."""
    return [t for t in tools if shutil.which(t) is None]


def _run(cmd, **kw):
    done = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, **kw)
    if done.returncode:
        raise RuntimeError(f"{' '.join(map(str, cmd))} failed:\n{done.stderr}")
    return done


def stack_usage(ci_text: str, root: str = "nhc_step") -> dict:
    r"""The worst-case stack of ``root`` from a ``-fcallgraph-info=su`` file.

    Returns ``frame`` (root's own), ``worst`` (the deepest chain of known frames),
    ``path`` (its functions) and ``external`` (called functions of unknown frame:
    the C library's).

    Examples
    --------
    >>> from nhcontrol.export.arm import stack_usage
    >>> ci = ('node: { title: "a.c:nhc_step" label: "nhc_step\\n40 bytes (static)" }\n'
    ...       'node: { title: "a.c:f" label: "f\\n24 bytes (static)" }\n'
    ...       'edge: { sourcename: "a.c:nhc_step" targetname: "a.c:f" label: "" }\n'
    ...       'edge: { sourcename: "a.c:f" targetname: "sinf" label: "" }\n')
    >>> stack_usage(ci)
    {'frame': 40, 'worst': 64, 'path': ['nhc_step', 'f'], 'external': ['sinf']}
    """
    frames, edges, external = {}, {}, set()
    for m in re.finditer(r'node: \{ title: "([^"]+)" label: "([^"]*)"', ci_text):
        title, label = m.groups()
        size = re.search(r"(\d+) bytes \((static|dynamic)", label)
        if size:
            frames[title] = int(size.group(1))
    for m in re.finditer(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', ci_text):
        edges.setdefault(m.group(1), set()).add(m.group(2))
    roots = [t for t in frames if t == root or t.endswith(":" + root)]
    if not roots:
        raise ValueError(f"{root} is not in the call graph")

    def deepest(node, seen):
        best, path = 0, []
        for callee in edges.get(node, ()):
            if callee in seen:
                continue
            if callee not in frames:
                external.add(callee)
                continue
            d, p = deepest(callee, seen | {callee})
            if d > best:
                best, path = d, p
        return frames[node] + best, [node, *path]

    worst, path = deepest(roots[0], {roots[0]})
    return {"frame": frames[roots[0]], "worst": worst,
            "path": [p.split(":")[-1] for p in path], "external": sorted(external)}


def image_stack(disassembly: str, root: str = "nhc_step") -> dict:
    """The worst-case stack of ``root`` in a linked image, the C library included.

    From ``arm-none-eabi-objdump -d``: each function's frame is what its prologue
    reserves (``push``/``stmdb sp!``, ``vpush``, ``sub sp, #N``: the code allocates nothing
    else), its callees are its ``bl`` and tail ``b`` targets; the worst case is the
    deepest chain. An estimate from the prologues, where gcc's ``-fstack-usage`` does
    not reach (newlib's libm is not built with it).

    Returns ``frame`` (root's own), ``worst`` [bytes] and ``path`` (its functions).
    """
    frames, calls = {}, {}
    for chunk in re.split(r"\n(?=[0-9a-f]{8} <)", disassembly):
        m = re.match(r"[0-9a-f]{8} <([^>]+)>:", chunk)
        if not m:
            continue
        name, frame = m.group(1), 0
        for line in chunk.splitlines()[1:16]:
            p = re.search(r"\t(?:push(?:\.w)?|stmdb(?:\.w)?\s+sp!,)\s+\{([^}]*)\}", line)
            if p:
                frame += 4 * len([r for r in p.group(1).split(",") if r.strip()])
            v = re.search(r"\tvpush\s+\{([^}]*)\}", line)
            if v:
                for kind, a, b in re.findall(r"([sd])(\d+)(?:-[sd](\d+))?", v.group(1)):
                    n = int(b) - int(a) + 1 if b else 1
                    frame += 4 * n * (2 if kind == "d" else 1)
            sub = re.search(r"\tsub(?:\.w)?\s+sp, (?:sp, )?#(\d+)", line)
            if sub:
                frame += int(sub.group(1))
        frames[name] = frame
        calls[name] = (set(re.findall(r"\tbl\s+[0-9a-f]+ <([^>+]+)>", chunk))
                       | set(re.findall(r"\tb(?:\.w)?\s+[0-9a-f]+ <([^>+]+)>", chunk))) - {name}

    def deepest(node, seen):
        best, path = 0, []
        for callee in calls.get(node, ()):
            if callee in seen or callee not in frames:
                continue
            d, p = deepest(callee, seen | {callee})
            if d > best:
                best, path = d, p
        return frames[node] + best, [node, *path]

    if root not in frames:
        raise ValueError(f"{root} is not in the image")
    worst, path = deepest(root, {root})
    return {"frame": frames[root], "worst": worst, "path": path}


def _size(tool, obj) -> dict:
    out = _run([tool, obj]).stdout.splitlines()[-1].split()
    return {"text": int(out[0]), "data": int(out[1]), "bss": int(out[2])}


_STUB = """#include "nhcontrol_ctrl.h"
int main(void);
int main(void)
{
    static nhc_ctx ctx;
    nhc_real pose[3] = {0, 0, 0}, ref[NHC_N_REF], cmd[2];
    nhc_init(&ctx, pose);
    nhc_reference(0, ref);
    nhc_step(&ctx, 0, pose, 1, ref, cmd);
    return cmd[0] > 0;
}
"""


def cortex_m4(folder, work=None) -> dict:
    """Build ``folder``'s module (a float export) for a Cortex-M4F; sizes and stack.

    Returns
    -------
    dict
        ``object``: text, data, bss of ``nhcontrol_ctrl.o``; ``image``: those of a
        bare image (a stub main calling every function, newlib's libm linked);
        ``stack``: :func:`stack_usage` of ``nhc_step``; ``image_stack``:
        :func:`image_stack` of the image (newlib's functions included); ``command``:
        the compile line.
    """
    folder = Path(folder)
    work = Path(work) if work is not None else folder / "m4"
    work.mkdir(parents=True, exist_ok=True)
    obj = work / "nhcontrol_ctrl.o"
    cmd = ["arm-none-eabi-gcc", *_WARN, *FLOAT_FLAGS, *M4_FLAGS, "-fstack-usage",
           "-fcallgraph-info=su", "-c", folder / "nhcontrol_ctrl.c", "-o", obj]
    _run(cmd, cwd=work)
    ci = next(work.glob("*.ci")).read_text()
    stub = work / "stub.c"
    stub.write_text(_STUB)
    image = work / "image.elf"
    _run(["arm-none-eabi-gcc", *_WARN, *FLOAT_FLAGS, *M4_FLAGS, "--specs=nosys.specs",
          f"-I{folder}", stub, folder / "nhcontrol_ctrl.c", "-o", image, "-lm"], cwd=work)
    dis = _run(["arm-none-eabi-objdump", "-d", image]).stdout
    return {"object": _size("arm-none-eabi-size", obj),
            "image": _size("arm-none-eabi-size", image),
            "stack": stack_usage(ci), "image_stack": image_stack(dis),
            "command": " ".join(str(c) for c in cmd[:-4]) + " -c nhcontrol_ctrl.c"}


def arm_linux_build(folder, work=None) -> Path:
    """``main.c`` built static for ARM Linux (hard float) with the host build's flags."""
    folder = Path(folder)
    work = Path(work) if work is not None else folder / "armhf"
    work.mkdir(parents=True, exist_ok=True)
    exe = work / "nhc_example"
    _run(["arm-linux-gnueabihf-gcc", *CFLAGS, *FLOAT_FLAGS, "-static", folder / "main.c",
          folder / "nhcontrol_ctrl.c", "-o", exe, "-lm"])
    return exe


def arm_linux_example(folder, sequence=None, work=None) -> str:
    """:func:`arm_linux_build`, run under ``qemu-arm`` on the stored sequence; its output
    (the commands)."""
    exe = arm_linux_build(folder, work)
    seq = Path(sequence) if sequence is not None else Path(folder) / "sequence.csv"
    return _run(["qemu-arm", exe, seq]).stdout


class _Status:
    c1_margin = 0.0
    saturated = 0


class ServedFirmware:
    """The example built for ARM Linux, run under ``qemu-arm --serve``, one step a line.

    The interface of :class:`nhcontrol.export.pil.Firmware` (``init``, ``step``,
    ``drive``, ``ctx.c1_margin``, ``ctx.saturated``), so
    :func:`~nhcontrol.export.pil.closed_loop` closes the loop around the toolbox's plant
    with the emulated ARM processor as the controller. The numbers travel as text of 17
    digits (exact for both precisions).

    Parameters
    ----------
    folder : path
        An exported module (``main.c``, ``nhcontrol_ctrl.c``).
    export : CExport
        What it was generated from.
    runner : sequence of str
        The emulator's command (default ``("qemu-arm",)``); empty: run natively.
    exe : path, optional
        A built example (default: :func:`arm_linux_build`).
    """

    def __init__(self, folder, export, runner=("qemu-arm",), exe=None):
        import ctypes
        self.info = export.info
        self.real = ctypes.c_float if self.info["precision"] == "float" else ctypes.c_double
        exe = arm_linux_build(folder) if exe is None else exe
        self.proc = subprocess.Popen([*runner, str(exe), "--serve"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True, bufsize=1)
        self.ctx = _Status()
        self._volts = (0.0, 0.0)
        self.speeds = (0.0, 0.0)

    def _ask(self, line: str) -> str:
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        reply = self.proc.stdout.readline()
        if not reply:
            raise RuntimeError("the served example stopped")
        return reply

    def init(self, pose_hat0):
        self._ask("init " + " ".join(repr(float(v)) for v in pose_hat0))

    def step(self, t, pose, fresh, ref):
        values = [t, *pose, 1.0 if fresh else 0.0, *self.speeds, *ref]
        out = self._ask("step " + " ".join(repr(float(v)) for v in values)).split()
        tau = float(out[0]), float(out[1])
        self._volts = float(out[2]), float(out[3])
        self.ctx.c1_margin, self.ctx.saturated = float(out[4]), int(out[5])
        return tau

    def drive(self, tau, wheel_speed):
        return self._volts

    def close(self):
        if self.proc.poll() is None:
            self.proc.stdin.close()
            self.proc.wait(timeout=10)
