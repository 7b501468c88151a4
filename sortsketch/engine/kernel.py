"""A compiled FSM kernel for the vectorized engine (numba).

When a grid has many distinct behaviours, stepping the transition function
with numpy masks costs one array operation per syntax node per tick. This
module instead generates, for one program and one choice of guards, a plain
Python function that loops over distinct keys and ticks with scalar locals,
and compiles it with numba (IEEE semantics: ``error_model="numpy"``, no
fastmath). The generated source is written once to a cache folder and
imported from there, so numba's on-disk cache spares later processes the
compile.

Semantics are the interpreter's, node for node: ``&&``/``||``/``?:`` are
lazy, ``min``/``max`` propagate NaN and keep the first argument on ties, ``%``
is C ``fmod``; a bad list index marks the key and its tick in ``err`` (the
engine then re-runs the interpreter on that grid point to raise the
interpreter's own error).

Python's own parser limits what the generated source may nest (100 levels of
indentation, 200 of brackets), and numba's compile time grows faster than the
source (measured: a 400-line kernel 18 s, 1600 lines 210 s); a program nested
deeper (the language allows 200 levels, see :mod:`sortsketch.language.limits`)
or longer than :data:`MAX_LINES` raises :class:`KernelTooLargeError` and the
engine steps it with numpy masks instead.
"""

from __future__ import annotations

import hashlib
import importlib.util
import math
import os
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from types import ModuleType

from sortsketch.language import ast
from sortsketch.language.ast import children
from sortsketch.language.program import Program

_SUPPORT = '''
import math
import numpy as np
from numba import njit

@njit(cache=True, error_model="numpy")
def _fmod(a, b):
    if b == 0 or math.isinf(a) or math.isnan(a) or math.isnan(b):
        return np.nan
    if math.isinf(b):
        return a
    return np.fmod(a, b)

@njit(cache=True, error_model="numpy")
def _fmin(a, b):
    if math.isnan(a) or math.isnan(b):
        return np.nan
    return b if b < a else a

@njit(cache=True, error_model="numpy")
def _fmax(a, b):
    if math.isnan(a) or math.isnan(b):
        return np.nan
    return b if b > a else a

@njit(cache=True, error_model="numpy")
def _take(arr, i, err, u, t):
    if math.isfinite(i) and math.floor(i) == i and 0 <= i < arr.shape[0]:
        return arr[int(i)]
    if err[u] == 0:
        err[u] = t + 2
    return arr[0]
'''


def available() -> bool:
    """Whether numba can be imported here."""
    return importlib.util.find_spec("numba") is not None


def loaded() -> bool:
    """Whether numba is already imported in this process (so a kernel costs no import)."""
    return "numba" in sys.modules


def _literal(v: ast.Value, codes: Mapping[str, int]) -> str:
    if isinstance(v, bool):
        return "True" if v else "False"
    if isinstance(v, str):
        return str(codes[v])
    if math.isnan(v):
        return "np.nan"
    if math.isinf(v):
        return "np.inf" if v > 0 else "-np.inf"
    return repr(float(v))


class _Writer:
    """Turns the program's transition into Python source over scalar locals."""

    def __init__(
        self,
        program: Program,
        codes: Mapping[str, int],
        leaves: Sequence[tuple[ast.NodeKey, bool]],
    ):
        self.p = program
        self.codes = codes
        self.leaf_index = {key: i for i, (key, _) in enumerate(leaves)}
        self.leaf_timed = {key: timed for key, timed in leaves}
        self.lists: dict[str, int] = {}
        self.lines: list[str] = []
        self.discarded = 0
        self.needed: set[str] = set()  # lets the generated code reads as locals

    def expr(self, e: ast.Expr) -> str:
        key = ast.node_key(e)
        if key in self.leaf_index:
            i = self.leaf_index[key]
            return f"G{i}[I{i}[u], {'t' if self.leaf_timed[key] else '0'}]"
        if isinstance(e, ast.Number | ast.Bool | ast.String):
            return _literal(e.value, self.codes)
        if isinstance(e, ast.Name):
            p = self.p
            if e.id == "curState":
                return "state"
            if e.id in p.vars:
                return f"v_{e.id}"
            if e.id in p.lets:
                # a local computed at the start of every tick (as the interpreter
                # evaluates every let on every tick), never inlined: lets naming
                # lets twice over would make source exponential in their chain
                self.needed.add(e.id)
                return f"l_{e.id}"
            if e.id in p.consts:
                value = p.consts[e.id]
                assert not isinstance(value, tuple)
                return _literal(value, self.codes)
            raise AssertionError(f"{e.id} should be a guard")
        if isinstance(e, ast.Unary):
            inner = self.expr(e.operand)
            return f"(not {inner})" if e.op == "!" else f"(-{inner})"
        if isinstance(e, ast.Binary):
            a, b = self.expr(e.left), self.expr(e.right)
            if e.op == "&&":
                return f"({a} and {b})"
            if e.op == "||":
                return f"({a} or {b})"
            if e.op == "%":
                return f"_fmod({a}, {b})"
            return f"({a} {e.op} {b})"
        if isinstance(e, ast.Ternary):
            return f"({self.expr(e.then)} if {self.expr(e.cond)} else {self.expr(e.orelse)})"
        if isinstance(e, ast.Index):
            assert isinstance(e.target, ast.Name)
            name = e.target.id
            self.lists.setdefault(name, len(self.lists))
            return f"_take(C{self.lists[name]}, {self.expr(e.index)}, err, u, t)"
        if isinstance(e, ast.Call):
            args = [self.expr(a) for a in e.args]
            if e.func == "abs":
                return f"abs({args[0]})"
            if e.func in ("min", "max"):
                return f"_f{e.func}({args[0]}, {args[1]})"
        raise AssertionError(f"unexpected expression {e!r}")

    def block(self, stmts: Sequence[ast.Stmt], indent: int) -> None:
        pad = "    " * indent
        wrote = False
        for s in stmts:
            if isinstance(s, ast.Assign):
                self.lines.append(f"{pad}v_{s.name} = {self.expr(s.expr)}")
            elif isinstance(s, ast.Emit):
                if not _has_index(s.expr):
                    continue  # outputs do not affect states; only a bad index could show
                self.discarded += 1
                self.lines.append(f"{pad}_e{self.discarded} = {self.expr(s.expr)}")
            elif isinstance(s, ast.Return):
                self.lines.append(f"{pad}nxt = {self.codes[s.state]}")
                self.lines.append(f"{pad}break")
            else:
                assert isinstance(s, ast.If)
                self.lines.append(f"{pad}if {self.expr(s.cond)}:")
                self.block(s.then, indent + 1)
                if s.orelse:
                    self.lines.append(f"{pad}else:")
                    self.block(s.orelse, indent + 1)
            wrote = True
        if not wrote:
            self.lines.append(f"{pad}pass")

    def source(self) -> str:
        p = self.p
        init_vars = []
        for name, (_, value) in p.vars.items():
            init_vars.append(f"        v_{name} = {_literal(value, self.codes)}")
        body_lines = self.lines
        self.lines = []
        self.block(p.init, 2)
        init = self.lines
        self.lines = []
        self.block(p.transition, 4)
        transition = self.lines
        self.lines = body_lines
        for name in p.let_order:
            if p.lets[name].dynamic:
                self.needed.add(name)
        # a let's expression may name earlier lets (let_order has them first),
        # so writing them last to first finds every let needed
        written: dict[str, str] = {}
        for name in reversed(p.let_order):
            if name in self.needed:
                written[name] = self.expr(p.lets[name].expr)
        lets = [f"            l_{name} = {written[name]}" for name in p.let_order if name in written]
        params = [f"G{i}, I{i}" for i in range(len(self.leaf_index))]
        params += [f"C{i}" for i in range(len(self.lists))]
        params += ["out", "err"]
        return "\n".join(
            [
                _SUPPORT,
                "@njit(cache=True, error_model='numpy', nogil=True)",
                f"def run({', '.join(params)}):",
                "    U, T = out.shape",
                "    for u in range(U):",
                "        state = 0",
                *init_vars,
                "        t = -1",
                *init,
                "        for t in range(T):",
                *lets,
                "            nxt = state",
                "            while True:",
                *transition,
                "                break",
                "            state = nxt",
                "            out[u, t] = state",
                "            if err[u] != 0:",
                "                break",
                "",
            ]
        )


def _has_index(e: ast.Expr) -> bool:
    return isinstance(e, ast.Index) or any(_has_index(c) for c in children(e))


def cache_dir() -> Path:
    """Where generated kernels and numba's cache live (``$SORTSKETCH_CACHE``, else the user cache)."""
    base = os.environ.get("SORTSKETCH_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "sortsketch"
    )
    return Path(base) / "kernels"


_LOADED: dict[str, ModuleType] = {}

MAX_INDENT = 99
"""The most indentation levels CPython's tokenizer accepts (its MAXINDENT is 100)."""

MAX_BRACKETS = 199
"""The most nested brackets CPython's tokenizer accepts (its MAXLEVEL is 200)."""


MAX_LINES = 400
"""The longest generated ``run`` function compiled (the bundled sketches' are under 80 lines)."""


class KernelTooLargeError(Exception):
    """The generated source nests deeper than Python parses, or is too long to compile."""


def nesting(source: str) -> tuple[int, int]:
    """``(indentation levels, bracket depth)`` of generated source, the deepest of each.

    The generated code has no string literals, so every bracket counts.
    """
    indent = max((len(line) - len(line.lstrip(" "))) // 4 for line in source.splitlines())
    depth = deepest = 0
    for ch in source:
        if ch in "([{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in ")]}":
            depth -= 1
    return indent, deepest


def compile_kernel(
    program: Program,
    codes: Mapping[str, int],
    leaves: Sequence[tuple[ast.NodeKey, bool]],
) -> tuple[Callable[..., None], list[str]]:
    """The compiled kernel and the names of the const lists it takes, in order.

    Raises :class:`KernelTooLargeError` (before writing or compiling anything) when
    Python could not parse the generated source or numba would take minutes.
    """
    writer = _Writer(program, codes, leaves)
    source = writer.source()
    indent, brackets = nesting(source)
    if indent > MAX_INDENT or brackets > MAX_BRACKETS:
        raise KernelTooLargeError(
            f"the kernel would nest {indent} indentation levels and {brackets} brackets "
            f"(Python accepts {MAX_INDENT} and {MAX_BRACKETS})"
        )
    lines = source.count("\n") - _SUPPORT.count("\n")
    if lines > MAX_LINES:
        raise KernelTooLargeError(f"the kernel would have {lines} lines (at most {MAX_LINES})")
    digest = hashlib.sha256(source.encode()).hexdigest()[:20]
    name = f"sortsketch_kernel_{digest}"
    module = _LOADED.get(name)
    if module is None:
        folder = cache_dir()
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"{name}.py"
        if not path.exists():
            from sortsketch.atomic import write_text_atomic

            write_text_atomic(path, source)
        spec = importlib.util.spec_from_file_location(name, path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
        _LOADED[name] = module
    lists = sorted(writer.lists, key=writer.lists.__getitem__)
    return module.run, lists

