"""A translator of numba kernels into static C99 functions, that knows nothing of the problem.

The kernels of the toolbox are written in a small subset of Python: float scalars and
their arithmetic, comparisons, ``if``/``else``, ``for`` over ``range``, ``while``,
``min``/``max``/``abs``, the functions of :mod:`math`, tuple returns and tuple
unpacking, indexing of array arguments and their slices, small local arrays
(``np.empty(n)``, ``np.array(tuple)``), calls of other kernels and module-level
number constants. :class:`CModule` reads each kernel's own source
(``inspect.getsource`` of its ``py_func``, parsed with :mod:`ast`), walks the call graph
from the root kernels it is asked for, and writes each function once, in dependency
order, as a ``static`` C99 function on the type ``nhc_real`` (``float`` or ``double``):

* a tuple or array result is written through a last out-pointer argument
  ``nhc_real *nhc_out`` (flattened: a tuple of arrays is one run of numbers);
* an array argument is a pointer (``const`` unless the function writes it), a slice
  ``u[5:]`` a pointer offset ``u + 5``; the length of an array is known where the
  caller knows it (``x.shape[0]`` is then a constant);
* a function is specialized per argument types, as numba does, and specializations
  whose C is the same are written once;
* ``raise`` becomes NaN results (the caller sees a non-finite value, where numba
  would have raised);
* the arithmetic keeps Python's order of operations (every operation parenthesized),
  ``min``/``max`` keep numba's selection, ``x ** n`` for an integer literal ``n``
  numba's unrolled multiplications, so a double build computes what the kernel
  computes, to the rounding of the C library's ``<math.h>``.

Anything outside the subset is refused with one :class:`TranslationError` naming the
function, its file and line.

Examples
--------
>>> from numba import njit
>>> from nhcontrol.export.cgen import CModule, REAL
>>> @njit
... def hypot2(a, b):
...     return a * a + b * b, max(a, b)
>>> mod = CModule("double")
>>> name, result = mod.function(hypot2, (REAL, REAL))
>>> print(mod.text().strip().splitlines()[-4])
    nhc_out[0] = ((a * a) + (b * b));
"""

from __future__ import annotations

import ast
import inspect
import math
import textwrap
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba.core.dispatcher import Dispatcher

from ..exceptions import KernelError

__all__ = ["TranslationError", "CModule", "Arr", "Tup", "REAL", "INT", "BOOL", "c_literal"]


class TranslationError(KernelError):
    """A kernel uses a construct the C translator does not support (one line, with where)."""


REAL, INT, BOOL = "real", "int", "bool"


@dataclass(frozen=True)
class Arr:
    """An array of ``n`` reals (None: length unknown); ``owned``: a local buffer."""

    n: int | None = None
    owned: bool = False


@dataclass(frozen=True)
class Tup:
    """A tuple whose items are reals, arrays of known length or tuples (stored flat)."""

    items: tuple


def _size(t) -> int:
    if t in (REAL, INT, BOOL):
        return 1
    if isinstance(t, Arr):
        return t.n
    return sum(_size(i) for i in t.items)


def _key(t):
    """A type as it selects a specialization (a view and a buffer are both pointers)."""
    return Arr(t.n) if isinstance(t, Arr) else t


def _tuple_of(items) -> Arr | Tup:
    items = tuple(REAL if i in (INT, BOOL) else _key(i) for i in items)
    if all(i == REAL for i in items):
        return Arr(len(items), True)
    for i in items:
        if isinstance(i, Arr) and i.n is None:
            raise ValueError("an array of unknown length inside a tuple")
    return Tup(items)


_MATH = {  # math.<name> and np.<name> of a scalar -> the C99 function
    "sqrt": "sqrt", "exp": "exp", "log": "log", "log1p": "log1p", "expm1": "expm1",
    "log10": "log10", "log2": "log2", "sin": "sin", "cos": "cos", "tan": "tan",
    "asin": "asin", "acos": "acos", "atan": "atan", "atan2": "atan2", "sinh": "sinh",
    "cosh": "cosh", "tanh": "tanh", "asinh": "asinh", "acosh": "acosh", "atanh": "atanh",
    "fabs": "fabs", "floor": "floor", "ceil": "ceil", "trunc": "trunc", "hypot": "hypot",
    "copysign": "copysign", "pow": "pow", "fmod": "fmod", "erf": "erf", "erfc": "erfc",
    "cbrt": "cbrt", "arctan2": "atan2", "arcsin": "asin", "arccos": "acos", "arctan": "atan",
    "arcsinh": "asinh", "arccosh": "acosh", "arctanh": "atanh", "absolute": "fabs",
    "abs": "fabs", "power": "pow",
}
_ARITY = {"atan2": 2, "hypot": 2, "copysign": 2, "pow": 2, "fmod": 2}
_PREDICATES = {"isnan": "isnan", "isinf": "isinf", "isfinite": "isfinite"}
_CONSTANTS = {"pi": math.pi, "e": math.e, "tau": math.tau, "inf": math.inf, "nan": math.nan}
_CMP = {ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">=", ast.Eq: "==", ast.NotEq: "!="}
_BIN = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/"}
_AUG = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/"}

#: Names a C identifier may not take (C99 keywords, <math.h>, this translator's own).
_RESERVED = frozenset("""auto break case char const continue default do double else enum extern
float for goto if inline int long register restrict return short signed sizeof static struct
switch typedef union unsigned void volatile while _Bool _Complex _Imaginary real nhc_real
nhc_out NAN INFINITY HUGE_VAL HUGE_VALF isnan isinf isfinite signbit fpclassify y0 y1 yn j0 j1
jn gamma lgamma tgamma exp exp2 log logb frexp ldexp modf remainder remquo nan nearbyint rint
lrint round lround fdim fmax fmin fma scalbn ilogb errno""".split()) | frozenset(
    list(_MATH.values()) + [v + "f" for v in _MATH.values()])


def c_literal(value, precision: str = "double") -> str:
    """A C literal of the real ``value`` in ``precision`` (infinities and NaN as macros).

    Examples
    --------
    >>> from nhcontrol.export.cgen import c_literal
    >>> c_literal(0.1), c_literal(0.1, "float"), c_literal(2.0), c_literal(float("inf"))
    ('0.1', '0.100000001f', '2.0', 'HUGE_VAL')
    """
    v = float(value)
    if math.isnan(v):
        return "((nhc_real)NAN)"
    if math.isinf(v):
        return ("HUGE_VALF" if precision == "float" else "HUGE_VAL") if v > 0 else (
            "(-HUGE_VALF)" if precision == "float" else "(-HUGE_VAL)")
    if precision == "float":
        text = f"{float(np.float32(v)):.9g}"
        if not any(c in text for c in ".en"):
            text += ".0"
        return text + "f"
    text = repr(v)
    return text if any(c in text for c in ".en") else text + ".0"


@dataclass
class _Spec:
    """One specialization: its C name, result type, written array parameters and text."""

    name: str
    result: object
    written: frozenset
    text: str


class _Local:
    """A local variable: its type, C name, and for a pointer local whether it is writable."""

    def __init__(self, ctype, cname, writable=False, origin=None):
        self.type, self.cname, self.writable, self.origin = ctype, cname, writable, origin


class CModule:
    """C99 functions translated from kernels, each written once, in dependency order.

    Parameters
    ----------
    precision : {"double", "float"}
        What ``nhc_real`` is; float builds call the ``f`` functions of ``<math.h>``
        and write literals with the ``f`` suffix.
    prefix : str
        Prefix of the C names of the translated functions.
    sources : dict, optional
        ``{python function: source text}`` for kernels whose source
        :func:`inspect.getsource` cannot find (made by ``exec`` of generated text).

    Examples
    --------
    >>> from numba import njit
    >>> from nhcontrol.export.cgen import CModule, Arr, REAL
    >>> @njit
    ... def dot3(a, b):
    ...     s = 0.0
    ...     for i in range(3):
    ...         s += a[i] * b[i]
    ...     return s
    >>> mod = CModule("float")
    >>> mod.function(dot3, (Arr(3), Arr(3)))[0]
    'nhk_cgen_dot3'
    >>> "static nhc_real nhk_cgen_dot3(const nhc_real *a, const nhc_real *b)" in mod.text()
    True
    """

    def __init__(self, precision: str = "double", prefix: str = "nhk_", sources=None):
        if precision not in ("double", "float"):
            raise ValueError(f"precision must be 'double' or 'float', got {precision!r}")
        self.precision, self.prefix = precision, prefix
        self.sources = dict(sources or {})
        self._specs: dict = {}       # (py function, key types) -> _Spec
        self._texts: dict = {}       # (py function, body text) -> _Spec (dedupe)
        self._order: list = []       # the texts, callees first
        self._names: set = set()
        self._busy: set = set()
        self.helpers: set = set()

    # --- public ---------------------------------------------------------------

    def function(self, fn, argtypes) -> tuple[str, object]:
        """Translate ``fn`` (a numba dispatcher or Python function) for ``argtypes``.

        Returns the C name and the result type (``REAL``, ``INT``, ``BOOL``, an
        :class:`Arr` or :class:`Tup`: then the C function's last argument is
        ``nhc_real *nhc_out``, of ``size(result)`` numbers).
        """
        spec = self._specialize(_py(fn), tuple(argtypes), None)
        return spec.name, spec.result

    def written(self, fn, argtypes) -> frozenset:
        """Indices of the array arguments the C function of ``fn`` writes."""
        return self._specs[(_py(fn), tuple(_key(a) for a in argtypes))].written

    @staticmethod
    def size(result) -> int:
        """How many numbers a result type is (its out-array's length)."""
        return _size(result)

    def text(self) -> str:
        """The helpers and every function translated so far, callees first."""
        return "\n".join([*self._helper_text(), *self._order])

    # --- specialization -------------------------------------------------------

    def _specialize(self, py, argtypes, where) -> _Spec:
        key = (py, tuple(_key(a) for a in argtypes))
        if key in self._specs:
            return self._specs[key]
        if key in self._busy:
            raise TranslationError(f"{_label(py)}: recursion is not supported")
        self._busy.add(key)
        try:
            node, lineno, filename = self._parse(py, where)
            seeds = {}
            for _ in range(3):  # again with the unified types of locals (int then float)
                gen = _FunctionGen(self, py, node, lineno, filename, argtypes, seeds)
                try:
                    gen.run()
                except _Retype as again:
                    seeds = again.types
                    continue
                break
            else:
                raise TranslationError(f"{_label(py)}: the types of its locals do not settle")
            body = gen.body_text()
            dedupe = (py, gen.signature_text("@"), body)
            spec = self._texts.get(dedupe)
            if spec is None:
                cname = self._cname(py)
                spec = _Spec(cname, gen.result, frozenset(gen.written), "")
                where = (f"{Path(filename).name}:{lineno + node.lineno}"
                         if py not in self.sources else "generated source")
                spec.text = (f"/* {_label(py)} ({where}) */\n"
                             + gen.signature_text(cname) + " {\n" + body + "}\n")
                self._texts[dedupe] = spec
                self._order.append(spec.text)
            self._specs[key] = spec
            return spec
        finally:
            self._busy.discard(key)

    def _cname(self, py) -> str:
        module = (py.__module__ or "m").replace("<", "").replace(">", "").split(".")[-1]
        base = f"{self.prefix}{module}_{py.__name__}".replace("<", "").replace(">", "")
        base = "".join(c if c.isalnum() or c == "_" else "_" for c in base)
        name, k = base, 2
        while name in self._names:
            name, k = f"{base}_{k}", k + 1
        self._names.add(name)
        return name

    def _parse(self, py, where):
        text = self.sources.get(py)
        filename = py.__code__.co_filename
        lineno = py.__code__.co_firstlineno
        if text is None:
            try:
                text = inspect.getsource(py)
            except (OSError, TypeError):
                raise TranslationError(
                    f"{_label(py)}: its source is not available (a function made by exec "
                    f"of generated text: pass its text in sources=){where or ''}") from None
        else:
            lineno = 1
        tree = ast.parse(textwrap.dedent(text))
        funcs = [n for n in tree.body if isinstance(n, ast.FunctionDef)]
        if not funcs:
            raise TranslationError(f"{_label(py)}: no function definition in its source")
        node = funcs[0]
        if node.name != py.__name__ and py.__name__ not in ("<lambda>",):
            named = [n for n in funcs if n.name == py.__name__]
            node = named[0] if named else node
        return node, lineno - 1, filename  # co_firstlineno: the source's first line

    def _helper_text(self) -> list[str]:
        out = []
        if "min" in self.helpers:
            out.append("static nhc_real nhc__min(nhc_real a, nhc_real b) "
                       "{ return (b < a) ? b : a; }\n")
        if "max" in self.helpers:
            out.append("static nhc_real nhc__max(nhc_real a, nhc_real b) "
                       "{ return (b > a) ? b : a; }\n")
        if "imin" in self.helpers:
            out.append("static long nhc__imin(long a, long b) { return (b < a) ? b : a; }\n")
        if "imax" in self.helpers:
            out.append("static long nhc__imax(long a, long b) { return (b > a) ? b : a; }\n")
        if "floordiv" in self.helpers:
            out.append("static long nhc__floordiv(long a, long b) {\n"
                       "    long q = a / b;\n"
                       "    return (q * b != a && ((a < 0) != (b < 0))) ? q - 1 : q;\n}\n")
        if "mod" in self.helpers:
            out.append("static long nhc__mod(long a, long b) {\n"
                       "    long r = a % b;\n"
                       "    return (r != 0 && ((r < 0) != (b < 0))) ? r + b : r;\n}\n")
        return out

    def math(self, name: str) -> str:
        """The C name of a ``<math.h>`` function in this precision."""
        return name + "f" if self.precision == "float" else name

    def lit(self, value) -> str:
        return c_literal(value, self.precision)


def _py(fn):
    if isinstance(fn, Dispatcher):
        return fn.py_func
    if hasattr(fn, "py_func"):
        return fn.py_func
    if inspect.isfunction(fn):
        return fn
    raise TranslationError(f"{fn!r} is not a kernel (a numba function or a Python function)")


def _label(py) -> str:
    return f"{py.__module__}.{py.__name__}"


class _Retype(Exception):
    def __init__(self, types):
        self.types = types


@dataclass
class _Value:
    """A translated expression: its type and C text (for arrays and tuples: a pointer)."""

    type: object
    text: str
    writable: bool = False
    origin: object = None  # the parameter index a pointer comes from


class _FunctionGen:
    """The C of one specialization of one kernel."""

    def __init__(self, mod: CModule, py, node, line0, filename, argtypes, seeds):
        self.mod, self.py, self.node = mod, py, node
        self.line0, self.filename = line0, filename
        self.argtypes = argtypes
        self.seeds = dict(seeds)
        self.lines: list[str] = []
        self.indent = 1
        self.locals: dict[str, _Local] = {}
        self.params: list[tuple[str, object, str]] = []
        self.used: set[str] = set()
        self.written: set[int] = set()
        self.result = None
        self.temps = 0
        self.conflicts: dict = {}
        self.cnames: set[str] = set()

    # --- errors and names --------------------------------------------------------

    def fail(self, node, what: str):
        line = self.line0 + getattr(node, "lineno", self.node.lineno)
        raise TranslationError(f"{_label(self.py)} ({self.filename}:{line}): {what}")

    def _cname(self, name: str) -> str:
        c = name if name not in _RESERVED and not name.startswith("nhc") else name + "_"
        c = "v" + c if c.startswith("_") else c
        base, k = c, 2
        while c in self.cnames:
            c, k = f"{base}_{k}", k + 1
        self.cnames.add(c)
        return c

    def temp(self) -> str:
        self.temps += 1
        return f"nhc_t{self.temps}"

    def emit(self, line: str):
        self.lines.append("    " * self.indent + line)

    # --- the function ------------------------------------------------------------

    def run(self):
        args = self.node.args
        if (args.vararg or args.kwarg or args.kwonlyargs or args.posonlyargs
                or args.defaults):
            self.fail(self.node, "only plain positional parameters are supported")
        names = [a.arg for a in args.args]
        if len(names) != len(self.argtypes):
            self.fail(self.node, f"takes {len(names)} arguments, called with "
                                 f"{len(self.argtypes)}")
        for i, (name, t) in enumerate(zip(names, self.argtypes)):
            cname = self._cname(name)
            self.params.append((name, t, cname))
            if isinstance(t, Tup):
                self.fail(self.node, f"parameter {name} is a nested tuple: pass arrays")
            self.locals[name] = _Local(_key(t) if isinstance(t, Arr) else t, cname,
                                       writable=False, origin=i)
        self.assigned = _assigned_names(self.node)
        self.stores = _store_counts(self.node)
        self.known = {}
        body = self.node.body
        if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
            body = body[1:]  # the docstring
        self.block(body)
        if self.result is None:
            self.fail(self.node, "returns nothing (a kernel returns a number or a tuple)")
        if self.conflicts:
            raise _Retype({**self.seeds, **self.conflicts})

    def signature_text(self, cname: str) -> str:
        parts = []
        for i, (_name, t, c) in enumerate(self.params):
            if isinstance(t, Arr):
                const = "" if i in self.written else "const "
                parts.append(f"{const}nhc_real *{c}")
            elif t == REAL:
                parts.append(f"nhc_real {c}")
            else:
                parts.append(f"long {c}")
        r = self.result
        if isinstance(r, (Arr, Tup)):
            parts.append("nhc_real *nhc_out")
            ret = "void"
        else:
            ret = "nhc_real" if r == REAL else "long"
        return f"static {ret} {cname}({', '.join(parts) or 'void'})"

    def body_text(self) -> str:
        decls = []
        for name, loc in self.locals.items():
            if loc.origin is not None and any(p[0] == name for p in self.params):
                continue
            t = loc.type
            if isinstance(t, Arr) and t.owned:
                decls.append(f"nhc_real {loc.cname}[{max(t.n, 1)}];")
            elif isinstance(t, Arr):
                const = "" if loc.writable else "const "
                decls.append(f"{const}nhc_real *{loc.cname} = 0;")
            elif t == REAL:
                decls.append(f"nhc_real {loc.cname} = 0;")
            else:
                decls.append(f"long {loc.cname} = 0;")
        import re
        text = "\n".join(self.lines)
        unused = [c for (_, _, c) in self.params if not re.search(rf"\b{c}\b", text)]
        unused += [loc.cname for n, loc in self.locals.items()
                   if loc.cname not in self.used and not any(p[0] == n for p in self.params)]
        out = ["    " + d for d in decls] + [f"    (void){c};" for c in unused] + self.lines
        return "\n".join(out) + "\n"

    # --- statements --------------------------------------------------------------

    def block(self, stmts):
        for s in stmts:
            self.statement(s)

    def statement(self, s):
        if isinstance(s, ast.Assign):
            if len(s.targets) != 1:
                self.fail(s, "chained assignment a = b = ... is not supported")
            self.assign(s.targets[0], s.value, s)
        elif isinstance(s, ast.AugAssign):
            if type(s.op) not in _AUG:
                self.fail(s, f"augmented assignment {type(s.op).__name__} is not supported")
            target = s.target
            fake = ast.BinOp(left=_load(target), op=s.op, right=s.value)
            ast.copy_location(fake, s)
            self.assign(target, fake, s)
        elif isinstance(s, ast.Return):
            self.ret(s)
        elif isinstance(s, ast.If):
            test = self.condition(s.test)
            self.emit(f"if ({test}) {{")
            self.nested(s.body)
            if s.orelse:
                self.emit("} else {")
                self.nested(s.orelse)
            self.emit("}")
        elif isinstance(s, ast.For):
            self.loop(s)
        elif isinstance(s, ast.While):
            if s.orelse:
                self.fail(s, "while ... else is not supported")
            mark = len(self.lines)
            test = self.condition(s.test)
            if len(self.lines) != mark:
                self.fail(s, "a while condition that calls a tuple-valued kernel")
            self.emit(f"while ({test}) {{")
            self.nested(s.body)
            self.emit("}")
        elif isinstance(s, ast.Raise):
            self.raise_(s)
        elif isinstance(s, ast.Pass):
            pass
        elif isinstance(s, ast.Break):
            self.emit("break;")
        elif isinstance(s, ast.Continue):
            self.emit("continue;")
        elif isinstance(s, ast.Expr):
            if isinstance(s.value, ast.Constant):
                return  # a string in the body
            if not isinstance(s.value, ast.Call):
                self.fail(s, "an expression statement that is not a call")
            v = self.expr(s.value)
            if v.type in (REAL, INT, BOOL):
                self.emit(f"(void)({v.text});")
        else:
            self.fail(s, f"the statement {type(s).__name__} is not supported")

    def nested(self, body):
        self.indent += 1
        self.block(body)
        self.indent -= 1

    def loop(self, s):
        if s.orelse:
            self.fail(s, "for ... else is not supported")
        it = s.iter
        if not (isinstance(it, ast.Call) and isinstance(it.func, ast.Name)
                and it.func.id == "range" and not it.keywords and 1 <= len(it.args) <= 3):
            self.fail(s, "a for loop runs over range(...) only")
        if not isinstance(s.target, ast.Name):
            self.fail(s, "a for loop's target is one name")
        args = [self.expr(a) for a in it.args]
        for a, node in zip(args, it.args):
            if a.type not in (INT, BOOL):
                self.fail(node, "range() takes integers")
        start, stop, step = ("0", args[0].text, "1") if len(args) == 1 else (
            args[0].text, args[1].text, "1" if len(args) == 2 else args[2].text)
        if len(args) == 3:
            value = _const_int(it.args[2])
            if value is None or value == 0:
                self.fail(s, "range()'s step must be a nonzero integer literal")
            cmp = "<" if value > 0 else ">"
        else:
            cmp = "<"
        var = self.bind(s.target.id, INT, s)
        end = self.temp()
        self.emit(f"{{ long {end} = {stop};")
        self.emit(f"for ({var} = {start}; {var} {cmp} {end}; {var} += {step}) {{")
        self.used.add(var)
        self.nested(s.body)
        self.emit("} }")

    def raise_(self, s):
        """``raise``: NaN results (the caller sees a non-finite value) and return."""
        r = self.result
        self.emit("/* raise: NaN results */")
        self._nan_return(r, s)

    def _nan_return(self, r, s):
        if r is None:
            # the result type is not known yet: decided by the function's returns
            self.lines.append(("__NAN_RETURN__", self.indent, s))
            return
        if isinstance(r, (Arr, Tup)):
            t = self.temp()
            self.emit(f"{{ int {t}; for ({t} = 0; {t} < {_size(r)}; {t}++) "
                      f"nhc_out[{t}] = (nhc_real)NAN; return; }}")
        else:
            self.emit("return (nhc_real)NAN;" if r == REAL else "return 0;")

    def ret(self, s):
        if s.value is None:
            self.fail(s, "a bare return (a kernel returns a value)")
        value = s.value
        if isinstance(value, ast.Tuple):
            items = [self.expr(e) for e in value.elts]
            rtype = _tuple_of([v.type for v in items]) if self._tuple_ok(items, s) else None
            self.set_result(rtype, s)
            off = 0
            for v in items:
                off = self.store_flat("nhc_out", off, v, s)
            self.emit("return;")
            return
        v = self.expr(value)
        if isinstance(v.type, (Arr, Tup)):
            if isinstance(v.type, Arr) and v.type.n is None:
                self.fail(s, "returns an array of unknown length")
            rtype = _key(v.type) if isinstance(v.type, Tup) else Arr(v.type.n, True)
            self.set_result(rtype, s)
            self.store_flat("nhc_out", 0, v, s)
            self.emit("return;")
        else:
            t = REAL if v.type == REAL else INT
            if self.result == REAL and t == INT:
                t = REAL
            self.set_result(t, s)
            text = f"(nhc_real)({v.text})" if t == REAL and v.type != REAL else v.text
            self.emit(f"return {text};")

    def _tuple_ok(self, items, s):
        for v in items:
            if isinstance(v.type, Arr) and v.type.n is None:
                self.fail(s, "returns an array of unknown length in a tuple")
        return True

    def set_result(self, rtype, s):
        if self.result is None:
            self.result = rtype
            self._fix_raises()
        elif self.result != rtype:
            if {self.result, rtype} == {REAL, INT}:
                self.result = REAL
            elif isinstance(self.result, Arr) and isinstance(rtype, Arr) \
                    and self.result.n == rtype.n:
                pass
            else:
                self.fail(s, f"returns {_show(rtype)} here and {_show(self.result)} elsewhere")

    def _fix_raises(self):
        fixed = []
        for ln in self.lines:
            if isinstance(ln, tuple):
                _, indent, s = ln
                keep, was = self.lines, self.indent
                self.lines, self.indent = [], indent
                self._nan_return(self.result, s)
                fixed += self.lines
                self.lines, self.indent = keep, was
            else:
                fixed.append(ln)
        self.lines = fixed

    def store_flat(self, base: str, off: int, v: _Value, s) -> int:
        """Write value ``v`` at ``base[off...]``; the next offset."""
        if v.type in (REAL, INT, BOOL):
            text = v.text if v.type == REAL else f"(nhc_real)({v.text})"
            self.emit(f"{base}[{off}] = {text};")
            return off + 1
        n = _size(v.type)
        if n is None:
            self.fail(s, "an array of unknown length")
        t = self.temp()
        self.emit(f"{{ int {t}; for ({t} = 0; {t} < {n}; {t}++) "
                  f"{base}[{off} + {t}] = ({v.text})[{t}]; }}")
        return off + n

    # --- assignment -------------------------------------------------------------

    def assign(self, target, value, s):
        if isinstance(target, ast.Name):
            v = self.expr(value)
            self.bind_value(target.id, v, s)
        elif isinstance(target, ast.Subscript):
            v = self.expr(value)
            self.store_item(target, v, s)
        elif isinstance(target, (ast.Tuple, ast.List)):
            elts = target.elts
            if any(isinstance(e, ast.Starred) for e in elts):
                self.fail(s, "starred unpacking is not supported")
            if isinstance(value, (ast.Tuple, ast.List)):
                if len(value.elts) != len(elts):
                    self.fail(s, "unpacking a tuple of another length")
                vals = [self.expr(e) for e in value.elts]
                held = []
                for v in vals:  # all right-hand sides first, as Python does
                    if v.type in (REAL, INT, BOOL):
                        t = self.temp()
                        ctype = "nhc_real" if v.type == REAL else "long"
                        self.emit(f"{ctype} {t} = {v.text};")
                        held.append(_Value(v.type, t))
                    else:
                        held.append(v)
                for e, v in zip(elts, held):
                    self.assign_value(e, v, s)
            else:
                v = self.expr(value)
                parts = self.unpack(v, len(elts), s)
                for e, p in zip(elts, parts):
                    self.assign_value(e, p, s)
        else:
            self.fail(s, f"assignment to {type(target).__name__} is not supported")

    def assign_value(self, target, v, s):
        if isinstance(target, ast.Name):
            if target.id == "_":
                return
            self.bind_value(target.id, v, s)
        elif isinstance(target, ast.Subscript):
            self.store_item(target, v, s)
        else:
            self.fail(s, "nested unpacking targets are not supported")

    def unpack(self, v: _Value, n: int, s) -> list[_Value]:
        t = v.type
        if isinstance(t, Arr):
            if t.n is not None and t.n != n:
                self.fail(s, f"unpacks {n} names from an array of {t.n}")
            return [_Value(REAL, f"({v.text})[{i}]") for i in range(n)]
        if isinstance(t, Tup):
            if len(t.items) != n:
                self.fail(s, f"unpacks {n} names from a tuple of {len(t.items)}")
            return [self.item(v, i) for i in range(n)]
        self.fail(s, "unpacks a number")

    def item(self, v: _Value, i: int) -> _Value:
        off = sum(_size(x) for x in v.type.items[:i])
        it = v.type.items[i]
        if it == REAL:
            return _Value(REAL, f"({v.text})[{off}]")
        buffer = v.writable and v.origin is None  # a local buffer: bound by copying
        t = Arr(it.n, buffer) if isinstance(it, Arr) else it
        return _Value(t, f"({v.text}) + {off}" if off else v.text, v.writable, v.origin)

    def bind(self, name, ctype, s) -> str:
        loc = self.locals.get(name)
        ctype = self.seeds.get(name, ctype)
        if loc is None:
            loc = self.locals[name] = _Local(ctype, self._cname(name))
        elif loc.type != ctype:
            if {loc.type, ctype} <= {REAL, INT, BOOL}:
                unified = REAL if REAL in (loc.type, ctype) else INT
                if unified != loc.type:
                    self.conflicts[name] = unified
            else:
                self.fail(s, f"{name} is {_show(loc.type)} and {_show(ctype)}")
        return loc.cname

    def bind_value(self, name, v: _Value, s):
        loc = self.locals.get(name)
        if loc is not None and loc.origin is not None and \
                any(p[0] == name for p in self.params):
            self.fail(s, f"assigns to its parameter {name}")
        if v.type in (REAL, INT, BOOL):
            if (v.type == INT and _int_text(v) is not None and self.indent == 1
                    and self.stores.get(name) == 1 and name not in self.seeds):
                self.known[name] = _int_text(v)  # assigned once, a constant: folded
            cname = self.bind(name, INT if v.type == BOOL else v.type, s)
            final = self.locals[name].type
            text = f"(nhc_real)({v.text})" if final == REAL and v.type != REAL else v.text
            self.emit(f"{cname} = {text};")
            return
        t = v.type
        if isinstance(t, Tup) or (isinstance(t, Arr) and t.owned):
            n = _size(t)
            ctype = Arr(n, True) if isinstance(t, Arr) else Tup(t.items)
            if loc is None:
                if isinstance(ctype, Tup):
                    loc = self.locals[name] = _Local(Arr(n, True), self._cname(name))
                    loc.tup = ctype
                else:
                    loc = self.locals[name] = _Local(ctype, self._cname(name))
            elif not (isinstance(loc.type, Arr) and loc.type.owned and loc.type.n == n):
                self.fail(s, f"{name} is rebound to a value of another kind or size")
            if v.text != loc.cname:
                self.store_flat(loc.cname, 0, v, s)
            return
        # a view of an argument (a slice, or an argument itself): a pointer local
        if loc is None:
            loc = self.locals[name] = _Local(t, self._cname(name), v.writable, v.origin)
            loc.view = True
        elif not isinstance(loc.type, Arr) or loc.type.owned:
            self.fail(s, f"{name} is rebound to a value of another kind")
        self.emit(f"{loc.cname} = {v.text};")
        if loc.type.n != t.n:
            loc.type = Arr(None)

    def store_item(self, target, v: _Value, s):
        base = self.expr(target.value)
        if not isinstance(base.type, Arr):
            self.fail(s, "item assignment into something that is not an array")
        if isinstance(target.slice, ast.Slice):
            self.fail(s, "slice assignment is not supported")
        idx = self.expr(target.slice)
        if idx.type not in (INT, BOOL):
            self.fail(s, "an array index must be an integer")
        if not base.type.owned:
            if base.origin is None:
                self.fail(s, "writes into an array it cannot write")
            self.written.add(base.origin)
            self._writable_view(target.value)
        if v.type not in (REAL, INT, BOOL):
            self.fail(s, "stores an array into an array item")
        text = v.text if v.type == REAL else f"(nhc_real)({v.text})"
        self.emit(f"({base.text})[{idx.text}] = {text};")

    def _writable_view(self, node):
        if isinstance(node, ast.Name) and node.id in self.locals:
            self.locals[node.id].writable = True

    # --- expressions ------------------------------------------------------------

    def condition(self, node) -> str:
        v = self.expr(node)
        if v.type in (BOOL, INT):
            return v.text
        if v.type == REAL:
            return f"({v.text} != 0)"
        self.fail(node, "an array used as a condition")

    def expr(self, node) -> _Value:
        meth = getattr(self, "x_" + type(node).__name__, None)
        if meth is None:
            self.fail(node, f"the expression {type(node).__name__} is not supported")
        return meth(node)

    def x_Constant(self, node):
        v = node.value
        if isinstance(v, bool):
            return _Value(BOOL, "1" if v else "0")
        if isinstance(v, int):
            return _Value(INT, f"{v}L" if abs(v) > 2**31 - 1 else str(v))
        if isinstance(v, float):
            return _Value(REAL, self.mod.lit(v))
        self.fail(node, f"the constant {v!r} is not a number")

    def x_Name(self, node):
        name = node.id
        if name in self.known:
            return _Value(INT, str(self.known[name]))
        loc = self.locals.get(name)
        if loc is not None:
            self.used.add(loc.cname)
            t = loc.type
            if isinstance(t, Arr) and getattr(loc, "tup", None) is not None:
                return _Value(loc.tup, loc.cname, True, None)
            return _Value(t, loc.cname, loc.writable or (isinstance(t, Arr) and t.owned),
                          loc.origin)
        if name in self.assigned:
            self.fail(node, f"{name} is read before it is assigned")
        value = self.lookup(name, node)
        return self.constant(value, name, node)

    def lookup(self, name, node):
        code = self.py.__code__
        if name in code.co_freevars and self.py.__closure__:
            cell = self.py.__closure__[code.co_freevars.index(name)]
            return cell.cell_contents
        if name in self.py.__globals__:
            return self.py.__globals__[name]
        import builtins
        if hasattr(builtins, name):
            return getattr(builtins, name)
        self.fail(node, f"the name {name} is not defined")

    def constant(self, value, name, node):
        if isinstance(value, bool):
            return _Value(BOOL, "1" if value else "0")
        if isinstance(value, (int, np.integer)):
            return _Value(INT, str(int(value)))
        if isinstance(value, (float, np.floating)):
            return _Value(REAL, self.mod.lit(float(value)))
        self.fail(node, f"{name} is not a number, an array argument or a local "
                        f"({type(value).__name__}); only number constants are read from "
                        f"the module")

    def x_Attribute(self, node):
        if isinstance(node.value, ast.Name) and node.value.id not in self.locals:
            owner = self.lookup(node.value.id, node)
            if getattr(owner, "__name__", None) in ("math", "numpy") \
                    and node.attr in _CONSTANTS:
                return _Value(REAL, self.mod.lit(_CONSTANTS[node.attr]))
            if inspect.ismodule(owner):
                value = getattr(owner, node.attr, None)
                if isinstance(value, (int, float, np.integer, np.floating)):
                    return self.constant(value, f"{node.value.id}.{node.attr}", node)
        self.fail(node, f"the attribute {ast.unparse(node)} is not supported")

    def x_UnaryOp(self, node):
        v = self.expr(node.operand)
        if isinstance(node.op, ast.USub):
            self._scalar(v, node)
            return _Value(v.type if v.type != BOOL else INT, f"(-{v.text})")
        if isinstance(node.op, ast.UAdd):
            self._scalar(v, node)
            return v
        if isinstance(node.op, ast.Not):
            return _Value(BOOL, f"(!{self._truth(v, node)})")
        self.fail(node, "the unary operator ~ is not supported")

    def _scalar(self, v, node):
        if v.type not in (REAL, INT, BOOL):
            self.fail(node, "arithmetic on an array (write it element by element)")

    def _truth(self, v, node):
        self._scalar(v, node)
        return v.text if v.type != REAL else f"({v.text} != 0)"

    def x_BinOp(self, node):
        a, b = self.expr(node.left), self.expr(node.right)
        self._scalar(a, node)
        self._scalar(b, node)
        real = REAL in (a.type, b.type)
        op = type(node.op)
        folded = _fold(a, b, op)
        if folded is not None:
            return folded
        if op in _BIN:
            if op is ast.Div and not real:
                return _Value(REAL, f"((nhc_real)({a.text}) / (nhc_real)({b.text}))")
            return _Value(REAL if real else INT, f"({a.text} {_BIN[op]} {b.text})")
        if op is ast.Pow:
            return self.power(a, b, node)
        if op in (ast.FloorDiv, ast.Mod):
            if real:
                self.fail(node, "// and % on floats are not supported (use math.floor, "
                                "math.fmod)")
            helper = "floordiv" if op is ast.FloorDiv else "mod"
            self.mod.helpers.add(helper)
            return _Value(INT, f"nhc__{helper}({a.text}, {b.text})")
        self.fail(node, f"the operator {op.__name__} is not supported")

    def power(self, a, b, node):
        n = _const_int(node.right)
        if n is not None and abs(n) <= 64:
            # numba's unrolled power of an integer literal exponent
            if a.type != REAL:
                if n < 0:
                    self.fail(node, "an integer to a negative power")
                res, val = "1", a.text
            else:
                res, val = None, a.text
            e = abs(n)
            if e == 0:
                return _Value(a.type if a.type != BOOL else INT,
                              self.mod.lit(1.0) if a.type == REAL else "1")
            while e:
                if e & 1:
                    res = val if res is None else f"({res} * {val})"
                e >>= 1
                if e:
                    val = f"({val} * {val})"
            if n < 0:
                res = f"({self.mod.lit(1.0)} / {res})"
            return _Value(a.type if a.type != BOOL else INT, res)
        fa = a.text if a.type == REAL else f"(nhc_real)({a.text})"
        fb = b.text if b.type == REAL else f"(nhc_real)({b.text})"
        return _Value(REAL, f"{self.mod.math('pow')}({fa}, {fb})")

    def x_BoolOp(self, node):
        op = " && " if isinstance(node.op, ast.And) else " || "
        parts = [self._truth(self.expr(v), node) for v in node.values]
        return _Value(BOOL, "(" + op.join(parts) + ")")

    def x_Compare(self, node):
        items = [node.left, *node.comparators]
        vals = [self.expr(v) for v in items]
        parts = []
        for (a, b), op in zip(zip(vals, vals[1:]), node.ops):
            if type(op) not in _CMP:
                self.fail(node, f"the comparison {type(op).__name__} is not supported")
            self._scalar(a, node)
            self._scalar(b, node)
            parts.append(f"({a.text} {_CMP[type(op)]} {b.text})")
        return _Value(BOOL, parts[0] if len(parts) == 1 else "(" + " && ".join(parts) + ")")

    def x_IfExp(self, node):
        test = self.condition(node.test)
        a, b = self.expr(node.body), self.expr(node.orelse)
        if a.type in (REAL, INT, BOOL) and b.type in (REAL, INT, BOOL):
            t = REAL if REAL in (a.type, b.type) else INT
            return _Value(t, f"({test} ? {a.text} : {b.text})")
        if isinstance(a.type, Arr) and isinstance(b.type, Arr) and not (
                a.type.owned or b.type.owned):
            n = a.type.n if a.type.n == b.type.n else None
            return _Value(Arr(n), f"({test} ? {a.text} : {b.text})",
                          a.writable and b.writable, a.origin if a.origin == b.origin else None)
        self.fail(node, "a conditional expression of tuples or local arrays")

    def x_Tuple(self, node):
        vals = [self.expr(e) for e in node.elts]
        t = _tuple_of([v.type for v in vals])
        buf = self.temp()
        self.emit(f"nhc_real {buf}[{max(_size(t), 1)}];")
        off = 0
        for v in vals:
            off = self.store_flat(buf, off, v, node)
        return _Value(t, buf, True)

    x_List = x_Tuple

    def x_Subscript(self, node):
        if isinstance(node.value, ast.Attribute) and node.value.attr == "shape":
            return self.shape(node)
        base = self.expr(node.value)
        sl = node.slice
        if isinstance(base.type, Tup):
            i = _const_int(sl)
            if i is None:
                self.fail(node, "a tuple of arrays is indexed by an integer literal")
            n = len(base.type.items)
            if not -n <= i < n:
                self.fail(node, f"index {i} out of a tuple of {n}")
            return self.item(base, i % n)
        if not isinstance(base.type, Arr):
            self.fail(node, "indexing a number")
        if isinstance(sl, ast.Slice):
            return self.slice(base, sl, node)
        if isinstance(sl, ast.Tuple):
            self.fail(node, "multi-dimensional indexing is not supported (1-D arrays only)")
        idx = self.expr(sl)
        if idx.type not in (INT, BOOL):
            self.fail(node, "an array index must be an integer")
        k = _const_int(sl)
        if k is not None and k < 0:
            if base.type.n is None:
                self.fail(node, "a negative index into an array of unknown length")
            return _Value(REAL, f"({base.text})[{base.type.n + k}]")
        return _Value(REAL, f"({base.text})[{idx.text}]")

    def slice(self, base, sl, node):
        if sl.step is not None:
            self.fail(node, "a slice with a step is not supported")
        lo = 0 if sl.lower is None else self._static_int(sl.lower, node)
        hi = self._static_int(sl.upper, node) if sl.upper is not None else None
        n = base.type.n
        if (lo is not None and lo < 0) or (hi is not None and hi < 0):
            if n is None:
                self.fail(node, "a negative slice bound into an array of unknown length")
            lo = lo + n if lo is not None and lo < 0 else lo
            hi = hi + n if hi is not None and hi < 0 else hi
        if lo is None:
            start = self.expr(sl.lower)
            text = f"({base.text}) + {start.text}"
            length = None
        else:
            text = base.text if lo == 0 else f"({base.text}) + {lo}"
            if hi is None and sl.upper is None:
                length = None if n is None else max(n - lo, 0)
            elif hi is not None:
                length = max(hi - lo, 0)
                if n is not None and hi > n:
                    length = max(n - lo, 0)
            else:
                length = None
        return _Value(Arr(length), text, base.writable, base.origin)

    def _static_int(self, node, where):
        """An integer known when translating (literals, constants, lengths), else None."""
        k = _const_int(node)
        if k is not None:
            return k
        try:
            v = self.expr(node)
        except TranslationError:
            return None
        if v.type != INT:
            self.fail(where, "a slice bound must be an integer")
        try:
            return int(v.text)
        except ValueError:
            pass
        try:
            return int(eval(v.text.replace("L", ""), {"__builtins__": {}}))  # noqa: S307
        except Exception:  # noqa: BLE001 - not a constant expression
            return None

    def shape(self, node):
        arr = node.value.value
        if _const_int(node.slice) != 0:
            self.fail(node, "only .shape[0] of a 1-D array")
        v = self.expr(arr)
        if not isinstance(v.type, Arr) or v.type.n is None:
            self.fail(node, "the length of an array not known when translating")
        return _Value(INT, str(v.type.n))

    def x_Call(self, node):
        if node.keywords:
            self.fail(node, "keyword arguments are not supported")
        f = node.func
        if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) \
                and f.value.id not in self.locals:
            owner = self.lookup(f.value.id, node)
            oname = getattr(owner, "__name__", "")
            if oname in ("math", "numpy"):
                return self.math_call(f.attr, node, numpy=oname == "numpy")
            fn = getattr(owner, f.attr, None)
            return self.kernel_call(fn, node, ast.unparse(f))
        if not isinstance(f, ast.Name):
            self.fail(node, f"the call of {ast.unparse(f)} is not supported")
        if f.id in self.locals:
            self.fail(node, f"calls the local {f.id}")
        fn = self.lookup(f.id, node)
        import builtins
        if fn is getattr(builtins, f.id, None):
            return self.builtin(f.id, node)
        return self.kernel_call(fn, node, f.id)

    def builtin(self, name, node):
        if name == "len" and len(node.args) == 1:
            v = self.expr(node.args[0])
            if isinstance(v.type, Arr) and v.type.n is not None:
                return _Value(INT, str(v.type.n))
            if isinstance(v.type, Tup):
                return _Value(INT, str(len(v.type.items)))
            self.fail(node, "len() of an array not known when translating")
        args = [self.expr(a) for a in node.args]
        for a in args:
            self._scalar(a, node)
        if name in ("min", "max"):
            if len(args) < 2:
                self.fail(node, f"{name}() of one argument (an iterable) is not supported")
            real = any(a.type == REAL for a in args)
            helper = name if real else "i" + name
            self.mod.helpers.add(helper)
            acc = args[0].text
            for a in args[1:]:
                acc = f"nhc__{helper}({acc}, {a.text})"
            return _Value(REAL if real else INT, acc)
        if name == "abs" and len(args) == 1:
            if args[0].type == REAL:
                return _Value(REAL, f"{self.mod.math('fabs')}({args[0].text})")
            return _Value(INT, f"labs({args[0].text})")
        if name == "float" and len(args) == 1:
            return _Value(REAL, f"((nhc_real)({args[0].text}))")
        if name == "int" and len(args) == 1:
            return _Value(INT, f"((long)({args[0].text}))")
        if name == "bool" and len(args) == 1:
            return _Value(BOOL, f"({self._truth(args[0], node)} != 0)")
        if name == "len":
            self.fail(node, "len() of a number")
        self.fail(node, f"the builtin {name}() is not supported")

    def math_call(self, name, node, numpy=False):
        if numpy and name in ("empty", "zeros"):
            return self.new_array(node, name)
        if numpy and name == "array":
            if len(node.args) != 1:
                self.fail(node, "np.array(...) of one tuple")
            v = self.expr(node.args[0])
            if v.type in (REAL, INT, BOOL) or isinstance(v.type, Tup):
                self.fail(node, "np.array of something that is not a flat tuple of numbers")
            if v.type.n is None:
                self.fail(node, "np.array of an array of unknown length")
            if v.type.owned:
                return v
            buf = self.temp()
            self.emit(f"nhc_real {buf}[{max(v.type.n, 1)}];")
            self.store_flat(buf, 0, v, node)
            return _Value(Arr(v.type.n, True), buf, True)
        args = [self.expr(a) for a in node.args]
        for a in args:
            self._scalar(a, node)
        texts = [a.text if a.type == REAL else f"(nhc_real)({a.text})" for a in args]
        if name in _PREDICATES:
            if len(args) != 1:
                self.fail(node, f"{name}() takes one argument")
            return _Value(BOOL, f"({_PREDICATES[name]}({texts[0]}) != 0)")
        if name in _MATH:
            c = _MATH[name]
            want = _ARITY.get(c, 1)
            if len(args) != want:
                self.fail(node, f"{name}() takes {want} argument(s)")
            return _Value(REAL, f"{self.mod.math(c)}({', '.join(texts)})")
        self.fail(node, f"{'np' if numpy else 'math'}.{name} is not supported")

    def new_array(self, node, name):
        if len(node.args) != 1:
            self.fail(node, f"np.{name}(n) of one length")
        n = self._static_int(node.args[0], node)
        if n is None or n < 0:
            self.fail(node, f"np.{name}(n) needs a length known when translating "
                            "(1-D arrays only)")
        buf = self.temp()
        self.emit(f"nhc_real {buf}[{max(n, 1)}] = {{0}};")
        return _Value(Arr(n, True), buf, True)

    def kernel_call(self, fn, node, label):
        if not (isinstance(fn, Dispatcher) or inspect.isfunction(fn)):
            self.fail(node, f"{label} is not a kernel (a numba function)")
        py = _py(fn)
        args = [self.expr(a) for a in node.args]
        types = []
        for a in args:
            if isinstance(a.type, Tup):
                types.append(Arr(_size(a.type)))  # a tuple passed on: its flat numbers
            else:
                types.append(INT if a.type == BOOL else a.type)
        where = f" (called from {_label(self.py)}, line {self.line0 + node.lineno})"
        spec = self.mod._specialize(py, tuple(types), where)
        texts = []
        for i, a in enumerate(args):
            if i in spec.written:
                if not a.writable:
                    if a.origin is None:
                        self.fail(node, f"passes a read-only array to {label}, which writes it")
                    self.written.add(a.origin)
                self._writable_view(node.args[i])
            texts.append(a.text)
        call = f"{spec.name}({', '.join(texts)}"
        r = spec.result
        if isinstance(r, (Arr, Tup)):
            buf = self.temp()
            self.emit(f"nhc_real {buf}[{max(_size(r), 1)}];")
            self.emit(f"{call}{', ' if texts else ''}{buf});")
            t = Arr(r.n, True) if isinstance(r, Arr) else r
            return _Value(t, buf, True)
        return _Value(r, call + ")")


def _int_text(v):
    if v.type not in (INT, BOOL):
        return None
    try:
        return int(v.text)
    except ValueError:
        return None


def _fold(a, b, op):
    """An integer operation on two integers known when translating, done then."""
    x, y = _int_text(a), _int_text(b)
    if x is None or y is None:
        return None
    if op is ast.Add:
        return _Value(INT, str(x + y))
    if op is ast.Sub:
        return _Value(INT, str(x - y))
    if op is ast.Mult:
        return _Value(INT, str(x * y))
    if op is ast.FloorDiv and y:
        return _Value(INT, str(x // y))
    if op is ast.Mod and y:
        return _Value(INT, str(x % y))
    return None


def _const_int(node):
    if isinstance(node, ast.Constant) and isinstance(node.value, int) \
            and not isinstance(node.value, bool):
        return node.value
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        k = _const_int(node.operand)
        return None if k is None else -k
    return None


def _load(target):
    node = ast.Name(id=target.id, ctx=ast.Load()) if isinstance(target, ast.Name) else \
        ast.Subscript(value=target.value, slice=target.slice, ctx=ast.Load())
    return ast.copy_location(node, target)


def _assigned_names(fn) -> set:
    names = set()
    for node in ast.walk(fn):
        if isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            names.add(node.id)
    return names


def _store_counts(fn) -> dict:
    counts = {}
    for node in ast.walk(fn):
        if isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            counts[node.id] = counts.get(node.id, 0) + 1
        elif isinstance(node, (ast.AugAssign, ast.For)):
            t = node.target
            if isinstance(t, ast.Name):
                counts[t.id] = counts.get(t.id, 0) + 1
    return counts


def _show(t) -> str:
    if t in (REAL, INT, BOOL):
        return {"real": "a float", "int": "an integer", "bool": "a bool"}[t]
    if isinstance(t, Arr):
        return f"an array of {t.n if t.n is not None else 'unknown length'}"
    return f"a tuple of {len(t.items)}"
