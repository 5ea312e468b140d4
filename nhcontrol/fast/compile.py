"""Compile a python-control interconnection of kernel blocks into one numba module.

Every block of a loop built from :func:`nhcontrol.blocks.compiled.compiled_block`
carries its kernels ``out(t, x, u, p)`` and ``rhs(t, x, u, p)``. This module
reads the interconnection exactly as python-control does (``syslist``,
``connect_map``, ``output_map``, ``state_offset``) and writes the Python
source of one function that evaluates every block's outputs in dependency
order, gathers each block's inputs from them, and returns the state
derivative; plus the loop's outputs at an instant. numba compiles that
source once (the blocks' kernels, the same functions the python-control
blocks call, are inlined into it), and the integrator of
:mod:`nhcontrol.fast.bdf`, compiled once for all loops, calls it as a
first-class function. The loop's parameters travel as one flat vector, each
block's kernel vector a slice of it.

Caching: when every kernel is importable from a module file and a cache
directory exists (:func:`nhcontrol.kernel.cache_dir`), the source is written
to ``<cache>/loops/nhcontrol_loop_<digest>.py`` and numba caches it there.
The digest covers the generated text, the whole package's sources, numba's
version and the code the kernels reach in other modules
(:func:`nhcontrol.kernel.sources_digest`: the kernels' files and those of
every function they call, transitively), so a changed kernel or helper
always gets a new file: a cached loop is never stale. The module is run from
the text generated in the process, never from the file (a damaged file is
written again, with a warning). Kernels defined in a notebook or a function
(``__main__``, ``<locals>``) are compiled in memory, uncached.
"""

from __future__ import annotations

import hashlib
import importlib
import os
import sys
import tempfile
import types
import warnings
import weakref
from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np

from .. import kernel as _kernel
from ..blocks.compiled import block_kernels
from ..exceptions import KernelError

__all__ = ["LoopModule", "compile_loop", "compile_ode", "loop_layout", "pack_parameters",
           "substeps_of"]


@dataclass(frozen=True)
class LoopModule:
    """A compiled loop: its numba functions, and how to load them again in another process.

    Attributes
    ----------
    module : module
        Has ``rhs(t, y, prm, dy)``, ``box(y)`` (signatures of
        :mod:`nhcontrol.fast.bdf`), ``write_outputs(t, y, prm, out, k)``
        (column ``k`` of ``out``) and ``outputs_series(times, states, prm)``;
        ``prm`` is the flat parameter vector (``N_PARAMS`` values) followed by
        a workspace of ``N_WORK`` entries for the blocks' inputs.
    path : str or None
        The module's file (None: compiled in memory, cannot be shipped to
        another process).
    text : str
        The module's source, as generated (what runs, in every process).
    """

    module: types.ModuleType
    path: str | None
    text: str

    def __reduce__(self):
        if self.path is None:
            raise KernelError("this loop has kernels defined in a notebook or a function "
                              "(compiled in memory): run it on threads, not processes, or "
                              "define the kernels in an importable module")
        return (_reload, (self.path, self.module.__name__, self.text))


@dataclass(frozen=True)
class _Block:
    name: str
    kernels: object
    nstates: int
    ninputs: int
    noutputs: int
    x0: int  # offset in the loop's state
    u0: int  # offset in the loop's stacked inputs
    y0: int  # offset in the loop's stacked outputs
    reads: tuple  # the inputs its output reads
    table: bool = False  # its kernel vector carries fixed data of a run's length


def loop_layout(loop) -> list[_Block]:
    """The loop's blocks with their kernels and offsets; refuses a block without kernels.

    A continuous loop takes continuous blocks only. A sampled-data loop (every
    block at one ``dt``) takes continuous kernels made discrete by
    :func:`nhcontrol.sampled.sampled` (RK4, inputs held) and blocks discrete by
    nature (an ``update`` kernel).
    """
    sampled = loop.isdtime(strict=True)
    out = []
    for i, b in enumerate(loop.syslist):
        k = block_kernels(b)
        if k is None:
            raise KernelError(f"block {b.name!r} has no compiled kernel (method='fast' needs "
                              f"one for every block; see nhcontrol.blocks.compiled)")
        if not sampled and (b.isdtime(strict=True) or k.update is not None):
            raise KernelError(f"block {b.name!r} is discrete time: it runs in sampled-data "
                              f"loops only")
        out.append(_Block(b.name, k, b.nstates, b.ninputs, b.noutputs, loop.state_offset[i],
                          loop.input_offset[i], loop.output_offset[i],
                          tuple(k.reads(list(b.input_labels))),
                          bool(getattr(b, "has_table", False))))
    if loop.ninputs and np.any(loop.input_map):
        raise KernelError("the fast path runs closed loops without external inputs")
    return out


def pack_parameters(module, values) -> np.ndarray:
    """The flat vector ``prm`` of a compiled loop from its blocks' kernel vectors.

    The fixed-size vectors in block order, the workspace of the blocks'
    inputs, the fault record (``FAULT``), then for the blocks with a table
    (``TABLE_BLOCKS``) a header of
    (start, end) pairs and their vectors: a run's noise table does not change
    the generated code, so one compile serves every horizon.
    """
    tables = getattr(module, "TABLE_BLOCKS", ())
    head = [np.asarray(v, float) for i, v in enumerate(values) if i not in tables]
    head.append(np.zeros(module.N_WORK + module.N_FAULT))  # the workspace, the fault record
    pos = sum(v.size for v in head) + 2 * len(tables)
    bounds, data = [], []
    for i in tables:
        v = np.asarray(values[i], float)
        bounds += [pos, pos + v.size]
        data.append(v)
        pos += v.size
    return np.concatenate([*head, np.asarray(bounds, float), *data])


def substeps_of(loop) -> int:
    """RK4 substeps of a sampled loop's continuous blocks (one number for all of them)."""
    steps = {getattr(b, "substeps", 1) for b in loop.syslist
             if b.nstates and block_kernels(b) is not None and block_kernels(b).update is None}
    if len(steps) > 1:
        raise KernelError(f"the fast path steps every continuous block with the same RK4 "
                          f"substeps; this loop mixes {sorted(steps)}")
    return steps.pop() if steps else 1


def _term(coef: float, ref: str) -> str:
    return ref if coef == 1.0 else f"{coef!r} * {ref}"


def _sources(row, blocks, n_out_total):
    """``(coefficient, "Yb[k]")`` terms of one row of a connect or output map."""
    terms = []
    for col in np.flatnonzero(row):
        c = float(row[col])
        if col < n_out_total:
            b = max(i for i, blk in enumerate(blocks) if blk.y0 <= col)
            terms.append(_term(c, f"Y{b}[{col - blocks[b].y0}]"))
        else:  # a loop output that is a block input
            col -= n_out_total
            b = max(i for i, blk in enumerate(blocks) if blk.u0 <= col)
            terms.append(_term(c, f"U{b}[{col - blocks[b].u0}]"))
    return " + ".join(terms) if terms else "0.0"


def _evaluation_order(blocks, cmap) -> list[int]:
    """Blocks in an order where each feedthrough block comes after its sources."""
    feeds = []
    for b in blocks:
        rows = cmap[[b.u0 + j for j in b.reads]] if b.reads else np.zeros((0, cmap.shape[1]))
        cols = np.flatnonzero(np.any(rows != 0, axis=0))
        feeds.append({max(j for j, o in enumerate(blocks) if o.y0 <= c) for c in cols})
    done, order = set(), []
    while len(order) < len(blocks):
        ready = [i for i in range(len(blocks)) if i not in done and feeds[i] <= done]
        if not ready:
            cycle = [blocks[i].name for i in range(len(blocks)) if i not in done]
            raise KernelError(f"algebraic loop through the feedthrough blocks {cycle}: a block "
                              f"in it must have no direct feedthrough (feedthrough=False)")
        for i in ready:
            done.add(i)
            order.append(i)
    return order


#: ``outputs_series(times, states, prm) -> outputs`` as :func:`nhcontrol.fast.signals` calls it.
_SERIES_SIGNATURE = "float64[:, ::1](float64[::1], float64[:, ::1], float64[::1])"


def _decorator(cache: bool, signature: str | None = None) -> str:
    """The ``@njit(...)`` line of a generated function (eager with a ``signature``)."""
    sig = f"{signature}, " if signature else ""
    return f'@njit({sig}cache={cache}, nogil=True, error_model="numpy")'


def _generate(loop, blocks, refs, position, cache: bool, sampled: bool = False) -> str:
    cmap = np.asarray(loop.connect_map, float)
    omap = np.asarray(loop.output_map, float)
    n_out_total = sum(b.noutputs for b in blocks)
    n_prm = sum(len(b.kernels.params) for b in blocks if not b.table)
    n_work = sum(b.ninputs for b in blocks)
    n = sum(b.nstates for b in blocks)
    tables = [i for i, b in enumerate(blocks) if b.table]
    # A block with a table (its length is the run's) comes after the workspace and
    # the fault record, found through a header of (start, end) pairs: see pack_parameters
    fault = n_prm + n_work
    header = fault + 2 + n
    views, p_range = _views(blocks, n_prm, header, tables)
    sites = [(b.name, role, f"K{i}_{role}", b.x0, b.nstates, n_prm + b.u0, b.ninputs,
              *p_range[i]) for i, b in enumerate(blocks) for role in _ROLES
             if getattr(b.kernels, role) is not None]
    site = {(s[2]): k + 1 for k, s in enumerate(sites)}
    lines = ['"""A closed loop, generated by nhcontrol.fast.compile: do not edit."""', "",
             "import numpy as np", "from numba import njit", "",
             "from nhcontrol.fast.bdf import BOX_SIGNATURE, RHS_SIGNATURE",
             "from nhcontrol.fast.views import borrowed", ""]
    lines += refs + ["", f"SAMPLED = {sampled}", f"N_PARAMS = {n_prm}", f"N_WORK = {n_work}",
                     f"TABLE_BLOCKS = {tuple(tables)}",
                     "#: prm[FAULT]: the site (1-based, in SITES) of a kernel that raised, then",
                     "#: the time and the state it raised at (nhcontrol.fast.fault_error)",
                     f"FAULT = {fault}", f"N_FAULT = {2 + n}",
                     "#: (block, kernel role, kernel, state start, states, input start in prm,",
                     "#:  inputs, parameter start, end (-1, -1: a table), table header)",
                     f"SITES = {tuple(sites)!r}", "", "",
                     _decorator(cache), "def record_fault(prm, site, t, y):",
                     '    """Keep the first fault of a run: where, when and in which state."""',
                     "    if prm[FAULT] == 0.0:",
                     "        prm[FAULT] = site", "        prm[FAULT + 1] = t",
                     "        for m in range(y.shape[0]):", "            prm[FAULT + 2 + m] = y[m]",
                     "    return 1", "", ""]
    # Allocation-free: the blocks' inputs live in the workspace at the end of prm
    # (FastLoop.prm), the kernels' results are tuples or arrays indexed in place;
    # the evaluation is written into each function (no arrays handed back and forth).
    # Guarded: a kernel that raises (numba cannot pass an exception out of a
    # first-class function) records its site and the function returns 1.
    evaluate = []
    for i in _evaluation_order(blocks, cmap):
        b = blocks[i]
        evaluate += _inputs(i, b, cmap, blocks, n_out_total, b.reads)
        evaluate += [f"site = {site[f'K{i}_out']}", f"Y{i} = K{i}_out(t, X{i}, U{i}, P{i})"]
    for i, b in enumerate(blocks):
        evaluate += _inputs(i, b, cmap, blocks, n_out_total,
                            [j for j in range(b.ninputs) if j not in b.reads])

    lines += (_sampled_functions(blocks, views, evaluate, site, n, cache) if sampled else
              _continuous_rhs(blocks, views, evaluate, site, cache))

    outputs = [f"out[{r}, k] = {_sources(omap[r], blocks, n_out_total)}"
               for r in range(omap.shape[0])]
    lines += ["", _decorator(cache),
              "def write_outputs(t, y, prm, out, k):",
              '    """The loop\'s outputs at (t, y) into column k of out; 1: a kernel raised."""',
              *_guarded(views, evaluate + outputs, "record_fault(prm, site, t, y)")]
    # eager on a continuous loop, so it compiles while a helper compiles the integrator
    # (nhcontrol.fast.ahead) rather than after it
    lines += ["", "", _decorator(cache, None if sampled else f'"{_SERIES_SIGNATURE}"'),
              "def outputs_series(times, states, prm):",
              '    """The outputs at every time (NaN from a sample whose kernel raised)."""',
              f"    res = np.full(({omap.shape[0]}, times.shape[0]), np.nan)",
              "    for k in range(times.shape[0]):",
              "        if write_outputs(times[k], states[k], prm, res, k):",
              "            break", "    return res", ""]
    ix, iy = position
    body = "0.0" if ix is None else f"max(abs(y[{ix}]), abs(y[{iy}]))"
    lines += ["", _decorator(cache, "BOX_SIGNATURE"), "def box(y):",
              '    """The size whose reaching ``bound`` ends a run: the position."""',
              f"    return {body}", ""]
    return "\n".join(lines)


_ROLES = ("out", "rhs", "update")


def _views(blocks, n_prm, header, tables):
    """The lines that borrow ``y`` and ``prm`` and take each block's P_i, X_i, U_i from them;
    and each block's parameter range (start, end, table header)."""
    # Borrowed: the views count no references (nhcontrol.fast.views).
    lines, ranges, start = ["y = borrowed(y)", "prm = borrowed(prm)"], [], 0
    for i, b in enumerate(blocks):
        n = len(b.kernels.params)
        if b.table:
            h = header + 2 * tables.index(i)
            lines.append(f"P{i} = prm[int(prm[{h}]):int(prm[{h + 1}])]")
            ranges.append((-1, -1, h))
            n = 0
        else:
            lines.append(f"P{i} = prm[{start}:{start + n}]")
            ranges.append((start, start + n, -1))
        lines.append(f"X{i} = y[{b.x0}:{b.x0 + b.nstates}]")
        lines.append(f"U{i} = prm[{n_prm + b.u0}:{n_prm + b.u0 + b.ninputs}]")
        start += n
    return lines, ranges


def _guarded(views, body, on_fault, result="0") -> list[str]:
    """A function body: the views, then ``body`` in a try whose except returns ``on_fault``."""
    return ([f"    {ln}" for ln in views] + ["    site = 0", "    try:"]
            + ([f"        {ln}" for ln in body] or ["        pass"])  # a loop without states
            + ["    except Exception:  # a kernel raised", f"        return {on_fault}",
               f"    return {result}"])


def _state_lines(blocks, role: str, target: str, site: dict, time: str = "t") -> list[str]:
    """``target[...] = K_role(...)`` for every block with states and a ``role`` kernel."""
    lines = []
    for i, b in enumerate(blocks):
        if b.nstates and getattr(b.kernels, role) is not None:
            lines += [f"site = {site[f'K{i}_{role}']}",
                      f"d = K{i}_{role}({time}, X{i}, U{i}, P{i})"]
            lines += [f"{target}[{b.x0 + k}] = d[{k}]" for k in range(b.nstates)]
    return lines


def _continuous_rhs(blocks, views, evaluate, site, cache) -> list[str]:
    return [_decorator(cache, "RHS_SIGNATURE"), "def rhs(t, y, prm, dy):",
            '    """The loop\'s state derivative, into dy; 1: a kernel raised."""',
            *_guarded(views, evaluate + _state_lines(blocks, "rhs", "dy", site),
                      "record_fault(prm, site, t, y)"), ""]


def _sampled_functions(blocks, views, evaluate, site, n, cache) -> list[str]:
    """One sample of a sampled-data loop, as :func:`nhcontrol.sampled.sampled` defines it.

    The inputs are evaluated once at the sample (python-control's discrete
    convention) and held: each continuous block takes RK4 substeps of its own
    rhs, a discrete block takes its update. The RK4 stages are written
    element by element in the order of ``sampled._rk4_update``, so both paths
    round alike. Each function returns 1 where a kernel raised (its site
    recorded), else 0.
    """
    frozen = [b.x0 + k for b in blocks if b.kernels.update is not None for k in range(b.nstates)]
    rk4 = ["for m in range(y.shape[0]):",
           "    x[m] = y[m]",
           "hs = h / substeps",
           "for j in range(substeps):",
           "    ti = t + j * hs",
           "    if held_rhs(ti, x, prm, k1):",
           "        return 1",
           "    for m in range(x.shape[0]):",
           "        s[m] = x[m] + 0.5 * hs * k1[m]",
           "    if held_rhs(ti + 0.5 * hs, s, prm, k2):",
           "        return 1",
           "    for m in range(x.shape[0]):",
           "        s[m] = x[m] + 0.5 * hs * k2[m]",
           "    if held_rhs(ti + 0.5 * hs, s, prm, k3):",
           "        return 1",
           "    for m in range(x.shape[0]):",
           "        s[m] = x[m] + hs * k3[m]",
           "    if held_rhs(ti + hs, s, prm, k4):",
           "        return 1",
           "    for m in range(x.shape[0]):",
           "        x[m] = x[m] + (hs / 6.0) * (k1[m] + 2.0 * k2[m] + 2.0 * k3[m] + k4[m])"]
    return ["", _decorator(cache), "def held_rhs(t, y, prm, dy):",
            '    """Derivative of the continuous blocks, their inputs held in the workspace."""',
            *_guarded(views, _state_lines(blocks, "rhs", "dy", site)
                      + [f"dy[{m}] = 0.0" for m in frozen], "record_fault(prm, site, t, y)"),
            "", "", _decorator(cache),
            "def sample_step(t, y, prm, h, substeps, k1, k2, k3, k4, s, x):",
            '    """The state one sample after (t, y), into x; k1 ... s: work arrays."""',
            # the updates read (t, y) and the held inputs, after the RK4 substeps
            *_guarded(views, evaluate + rk4 + _state_lines(blocks, "update", "x", site),
                      "record_fault(prm, site, t, y)"),
            "", "", _decorator(cache),
            "def run_samples(times, k0, k1_end, y, prm, h, substeps, states, out, bound):",
            '    """Samples k0 .. k1_end - 1: record state and outputs, then step.',
            "",
            "    Returns the first sample whose state is not finite or beyond ``bound``,",
            "    or at which a kernel raised (-1: none); y holds the state at k1_end (or",
            '    at the bad sample)."""',
            "    n = y.shape[0]",
            "    w1, w2, w3, w4 = np.empty(n), np.empty(n), np.empty(n), np.empty(n)",
            "    s, x = np.empty(n), np.empty(n)",
            "    for k in range(k0, k1_end):",
            "        for m in range(n):",
            "            states[k, m] = y[m]",
            "            if not np.isfinite(y[m]):",
            "                return k",
            "        if box(y) > bound:",
            "            return k",
            "        if write_outputs(times[k], y, prm, out, k):",
            "            return k",
            "        if sample_step(times[k], y, prm, h, substeps, w1, w2, w3, w4, s, x):",
            "            return k",
            "        for m in range(n):",
            "            y[m] = x[m]",
            "    return -1",
            ""]


def _inputs(i, b, cmap, blocks, n_out_total, which) -> list[str]:
    """The assignments of block ``i``'s inputs ``which`` (into its workspace ``U_i``)."""
    return [f"U{i}[{j}] = {_sources(cmap[b.u0 + j], blocks, n_out_total)}" for j in which]


def _importable(fn) -> tuple[str, str] | None:
    """``(module, qualname)`` if ``fn`` can be imported back by name, else None."""
    py = getattr(fn, "py_func", None)
    if py is None or "<locals>" in py.__qualname__ or py.__module__ == "__main__":
        return None
    try:
        obj = importlib.import_module(py.__module__)
        for part in py.__qualname__.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError):
        return None
    if obj is not fn or not getattr(sys.modules[py.__module__], "__file__", None):
        return None
    return py.__module__, py.__qualname__


_MEMO: dict[str, LoopModule] = {}
#: Per built loop: the source and digest are not remade on every run.
_BUILT: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def compile_loop(loop, position=("plant_x", "plant_y")) -> tuple[LoopModule, list[_Block]]:
    """The compiled module of ``loop`` (cached per content), and its block layout.

    Parameters
    ----------
    loop : control.InterconnectedSystem
        Every block made by :func:`~nhcontrol.blocks.compiled.compiled_block`
        (or carrying ``sys.kernels``).
    position : pair of str
        State labels of the position watched by ``box`` (``bound``); none
        found: no box.

    Raises
    ------
    KernelError
        A block without kernels, a discrete block in a continuous loop,
        external inputs, or an algebraic loop of feedthrough blocks.
    """
    memo = _BUILT.get(loop)
    if memo is not None and memo[0] == position:
        return memo[1], memo[2]
    blocks = loop_layout(loop)
    labels = list(loop.state_labels)
    pos = tuple(labels.index(p) if p in labels else None for p in position)
    if None in pos:
        pos = (None, None)
    kernels, refs, names = {}, [], {}
    for i, b in enumerate(blocks):
        for role in ("out", "rhs", "update"):
            fn = getattr(b.kernels, role)
            if fn is None:
                continue
            name = f"K{i}_{role}"
            kernels[name] = fn
            where = _importable(fn)
            names[name] = where
            refs.append(f"from {where[0]} import {where[1]} as {name}" if where
                        else f"# {name}: {fn.py_func.__module__}.{fn.py_func.__qualname__} "
                        f"(in memory, id {id(fn)})")
    cacheable = all(names.values()) and _loops_dir() is not None
    wiring = _generate(loop, blocks, refs, pos, cacheable, loop.isdtime(strict=True))
    digest = _digest(wiring, kernels.values())
    if digest not in _MEMO:
        _MEMO[digest] = _module(f"nhcontrol_loop_{digest[:20]}", wiring, kernels, cacheable)
    _BUILT[loop] = (position, _MEMO[digest], blocks)  # a built loop's wiring is fixed
    return _MEMO[digest], blocks


def _module(modname: str, text: str, kernels: dict, cacheable: bool) -> LoopModule:
    """Import ``text`` from the cache directory (numba caches it there), or run it in memory."""
    if cacheable:
        path = _loops_dir() / f"{modname}.py"
        _write(path, text)
        return LoopModule(_load_file(str(path), modname, text), str(path), text)
    return LoopModule(_exec(text, modname, kernels), None, text)


def compile_ode(fun) -> LoopModule:
    """``fun(t, y, prm) -> dy`` (a numba function) as a module the integrator runs.

    The module's ``rhs(t, y, prm, dy)`` (``fun``'s result copied into ``dy``;
    an exception in ``fun`` ends the run with status 6)
    and ``box`` (no box: ``bound`` is never reached) go to
    :func:`nhcontrol.fast.bdf.solve`. For tests and benchmarks of the
    integrator on its own.
    """
    where = _importable(fun)
    cacheable = bool(where) and _loops_dir() is not None
    ref = (f"from {where[0]} import {where[1]} as K_rhs" if where else
           f"# K_rhs: {fun.py_func.__qualname__} (in memory, id {id(fun)})")
    text = "\n".join(['"""An ODE, generated by nhcontrol.fast.compile: do not edit."""', "",
                      "from numba import njit", "",
                      "from nhcontrol.fast.bdf import BOX_SIGNATURE, RHS_SIGNATURE", ref, "", "",
                      _decorator(cacheable, "RHS_SIGNATURE"), "def rhs(t, y, prm, dy):",
                      "    try:", "        d = K_rhs(t, y, prm)",
                      "    except Exception:  # the run ends with status 6", "        return 1",
                      "    for i in range(dy.shape[0]):", "        dy[i] = d[i]", "    return 0",
                      "", "",
                      _decorator(cacheable, "BOX_SIGNATURE"), "def box(y):", "    return 0.0", ""])
    digest = _digest(text, [fun])
    if digest not in _MEMO:
        _MEMO[digest] = _module(f"nhcontrol_ode_{digest[:20]}", text, {"K_rhs": fun}, cacheable)
    return _MEMO[digest]


def _digest(text: str, kernels) -> str:
    """A generated module's name: its text, the package, numba and the code the kernels reach."""
    h = hashlib.sha256(text.encode())
    h.update(_kernel.package_stamp().encode())
    h.update(numba.__version__.encode())
    h.update(_kernel.sources_digest(kernels).encode())
    return h.hexdigest()


def _loops_dir() -> Path | None:
    base = _kernel.cache_dir() if hasattr(_kernel, "cache_dir") else None
    if base is None:
        return None
    d = Path(base) / "loops"
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    return d if os.access(d, os.W_OK) else None


def _write(path: Path, text: str) -> Path:
    """Write once, atomically (concurrent processes may race to write the same file).

    A file of that name with other bytes is damaged (its name is the digest
    of its text): it is written again, with a warning.
    """
    data = text.encode()
    try:
        old = path.read_bytes()
    except FileNotFoundError:
        old = None
    except OSError:
        old = b""
    if old == data:
        return path
    if old is not None:
        warnings.warn(f"nhcontrol: the generated module {path} is damaged (not as generated); "
                      "written again", _kernel.CompileCacheWarning, stacklevel=4)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".py")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _reload(path: str, modname: str, text: str) -> LoopModule:
    """A :class:`LoopModule` in another process: its text, written to this process's cache."""
    loops = _loops_dir()
    where = loops / Path(path).name if loops is not None else Path(path)
    _write(where, text)
    return LoopModule(_load_file(str(where), modname, text), str(where), text)


def _load_file(path: str, modname: str, text: str) -> types.ModuleType:
    """Run ``text`` as the module ``modname`` of file ``path`` (numba caches it by that file).

    The text, not the file, is what runs: no bytecode cache, nothing read
    back from the directory.
    """
    if modname in sys.modules:
        return sys.modules[modname]
    mod = types.ModuleType(modname)
    mod.__file__ = path
    sys.modules[modname] = mod
    try:
        exec(compile(text, path, "exec"), mod.__dict__)  # noqa: S102 - our own generated code
    except BaseException:
        del sys.modules[modname]
        raise
    return mod


def _exec(text: str, modname: str, kernels: dict) -> types.ModuleType:
    mod = types.ModuleType(modname)
    mod.__dict__.update(kernels)
    exec(compile(text, f"<{modname}>", "exec"), mod.__dict__)  # noqa: S102 - our own generated code
    return mod
