"""Where a compiled run spends its time: ``perf`` with names for numba's functions.

numba writes no perf map with this llvmlite (``NUMBA_ENABLE_PROFILING`` has no
effect), so ``perf report`` shows compiled code as bare addresses. This script
runs the output-feedback circle many times and writes ``/tmp/perf-<pid>.map``
itself: the entry address of every compiled overload in the process
(``library.get_pointer_to_function``) and of numba's reference counting
(``NRT_incref``, ``NRT_decref``). Each function's size is taken to reach the
next known address, which is exact for the functions themselves; inlined
helpers count in their caller. Run from the repository root::

    perf record -F 4000 -o /tmp/perf.data python benchmarks/perf_profile.py --runs 500
    perf report -i /tmp/perf.data --stdio --no-children --sort symbol --percent-limit 0.5

Options: ``--reference``, ``--estimator`` (the loop), ``--runs``.
"""

from __future__ import annotations

import argparse
import gc
import os
import sys
import time

_MAX_SIZE = 1 << 16  # an upper bound on one function's code [bytes]


def compiled_functions() -> dict[int, str]:
    """Entry address -> name of every compiled numba function in this process."""
    from numba.core.registry import CPUDispatcher
    from numba.core.runtime import nrt

    names = {}
    for obj in gc.get_objects():
        if isinstance(obj, CPUDispatcher):
            for cres in obj.overloads.values():
                try:
                    addr = cres.library.get_pointer_to_function(cres.fndesc.mangled_name)
                except Exception:  # noqa: BLE001 - a symbol the library does not export
                    continue
                if addr:
                    names[addr] = f"{obj.py_func.__module__}.{obj.py_func.__qualname__}"
    for name in ("NRT_incref", "NRT_decref"):
        names[nrt.rtsys.library.get_pointer_to_function(name)] = name
    return names


def write_perf_map(names: dict[int, str]) -> str:
    """The perf map of this process (``/tmp/perf-<pid>.map``) for ``names``."""
    path = f"/tmp/perf-{os.getpid()}.map"
    addrs = sorted(names)
    with open(path, "w") as f:
        for a, b in zip(addrs, addrs[1:] + [addrs[-1] + _MAX_SIZE]):
            f.write(f"{a:x} {min(b - a, _MAX_SIZE):x} {names[a]}\n")
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reference", default="circle")
    p.add_argument("--estimator", default="hgo")
    p.add_argument("--runs", type=int, default=200)
    args = p.parse_args(argv)
    if args.runs < 1:
        p.error(f"--runs must be at least 1, got {args.runs}")

    import numpy as np

    from nhcontrol import fast
    from nhcontrol.simulate import build

    setup = build(args.reference, estimator=args.estimator)
    fl = fast.fast_loop(setup)
    t = np.arange(0.0, float(setup.spec.t_final) + 0.005, 0.01)
    fast.integrate(fl, t, progress=False)  # compiled (or loaded) before the map is written
    path = write_perf_map(compiled_functions())
    start = time.perf_counter()
    for _ in range(args.runs):
        fast.integrate(fl, t, progress=False)
    wall = (time.perf_counter() - start) / args.runs
    print(f"{args.runs} runs of {args.reference} {args.estimator}: {1e3 * wall:.1f} ms each; "
          f"perf map {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
