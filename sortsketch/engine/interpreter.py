"""The scalar interpreter: the executable definition of SoRTSketch's semantics.

A program bound to one hole assignment is compiled to Python closures once
(names resolved, holes and durations folded in), then stepped one tick at a
time (:class:`Interpreter`, which the live robot uses) or over a whole trace
(:func:`run_trace`). Faster engines are tested against this one, so it is
written for clarity of semantics first:

- Ticks t = 0, 1, ...; before tick 0 the vars take their initial values, the
  state is the first declared state, and ``init`` runs.
- Each tick: the inputs are sampled; every temporal operator's argument is
  evaluated and pushed to its history (whatever the control flow); the lets are
  evaluated once, from the tick's starting vars and ``curState``; then the
  ``transition`` statements run in order. ``return`` ends the tick with the
  next state; otherwise the state is kept.
- Arithmetic is IEEE-754 double: ``x/0`` is ±inf or NaN, ``%`` is C ``fmod``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from sortsketch.errors import SketchRuntimeError, UsageError
from sortsketch.language import ast
from sortsketch.language.checker import duration_problem
from sortsketch.language.program import Program, TemporalOp

NAN = float("nan")

Value = ast.Value


class _Env:
    """The mutable state of one running program."""

    __slots__ = ("inputs", "vars", "state", "lets", "temporal", "outputs", "t", "trail")

    def __init__(self) -> None:
        self.inputs: Mapping[str, Value] = {}
        self.vars: dict[str, Value] = {}
        self.state = ""
        self.lets: dict[str, Value] = {}
        self.temporal: list[Value] = []
        self.outputs: list[tuple[str, Value]] = []
        self.t = -1
        self.trail: list[tuple[ast.If, int]] | None = None


Fn = Callable[[_Env], Value]
Exec = Callable[[_Env], "str | None"]


def fdiv(a: float, b: float) -> float:
    """IEEE-754 division: ``x/0`` is ±inf, ``0/0`` and ``nan/0`` are NaN."""
    try:
        return a / b
    except ZeroDivisionError:
        if a == 0 or math.isnan(a):
            return NAN
        return math.copysign(math.inf, a) * math.copysign(1.0, b)


def fmod(a: float, b: float) -> float:
    """C ``fmod``: NaN when ``b`` is 0 or ``a`` is infinite, ``a`` when ``b`` is infinite."""
    if b == 0 or math.isinf(a) or math.isnan(a) or math.isnan(b):
        return NAN
    if math.isinf(b):
        return a
    return math.fmod(a, b)


def fmin(a: float, b: float) -> float:
    """``min`` propagating NaN; on a tie the first argument."""
    if math.isnan(a) or math.isnan(b):
        return NAN
    return b if b < a else a


def fmax(a: float, b: float) -> float:
    """``max`` propagating NaN; on a tie the first argument."""
    if math.isnan(a) or math.isnan(b):
        return NAN
    return b if b > a else a


_BINARY: dict[str, Callable[[Value, Value], Value]] = {
    "+": lambda a, b: a + b,  # type: ignore[operator]
    "-": lambda a, b: a - b,  # type: ignore[operator]
    "*": lambda a, b: a * b,  # type: ignore[operator]
    "/": fdiv,  # type: ignore[dict-item]
    "%": fmod,  # type: ignore[dict-item]
    "<": lambda a, b: a < b,  # type: ignore[operator]
    "<=": lambda a, b: a <= b,  # type: ignore[operator]
    ">": lambda a, b: a > b,  # type: ignore[operator]
    ">=": lambda a, b: a >= b,  # type: ignore[operator]
    "==": lambda a, b: a == b,
    "!=": lambda a, b: a != b,
}


def window_ticks(
    duration_ms: float, tick_ms: float, what: str = "a temporal operator", *, clamp: bool = True
) -> int:
    """A window in ticks: ``floor(duration_ms / tick_ms + 0.5)`` (round half up).

    The one rounding of milliseconds to ticks: a temporal operator's window, and
    the implicit correction's (:func:`sortsketch.repair.corrections.window_ticks`).
    A negative duration is a window of 0 ticks when ``clamp``, else refused.

    Raises:
        UsageError: a tick that is not positive; a duration that is not finite,
            or longer than :data:`~sortsketch.language.limits.MAX_WINDOW_TICKS`
            ticks (the checker reports the ones it can evaluate); a negative one
            unless ``clamp``.
    """
    if not tick_ms > 0:
        raise UsageError(f"the tick must be a positive number of ms, got {tick_ms}")
    if not clamp and duration_ms < 0:
        raise UsageError(f"{what} must be >= 0 ms, got {duration_ms:g}")
    problem = duration_problem(what, duration_ms, tick_ms)
    if problem is not None:
        raise UsageError(problem)
    return max(0, math.floor(duration_ms / tick_ms + 0.5))


def window_at(program: Program, call: ast.Call, duration_ms: float) -> int:
    """:func:`window_ticks` for one call site, its error located at the duration."""
    try:
        return window_ticks(duration_ms, program.tick_ms, f"'{call.func}'")
    except UsageError as e:
        span = ast.caret(call.args[1])
        raise SketchRuntimeError(
            f"{program.filename}:{span.line}:{span.column}: error: {e}"
        ) from None


def static_value(expr: ast.Expr, program: Program, holes: Mapping[str, Value]) -> float:
    """Evaluate a static expression (literals, consts, holes, arithmetic)."""
    compiled = _Compiler(program, holes).expr(expr)
    value = compiled(_Env())
    assert isinstance(value, float)
    return value


@dataclass(frozen=True)
class TickResult:
    """What one tick produced: the state after it, the outputs emitted, vars and lets."""

    t: int
    state: str
    outputs: tuple[tuple[str, Value], ...]
    vars: Mapping[str, Value]
    lets: Mapping[str, Value]
    branches: tuple[tuple[ast.If, int], ...] = ()


class _Temporal:
    """History of one temporal operator's argument, with its window of k ticks."""

    __slots__ = ("op", "k", "window", "first")

    def __init__(self, op: str, k: int):
        self.op = op
        self.k = k
        self.window: deque[Value] = deque(maxlen=k + 1)
        self.first: Value | None = None

    def push(self, t: int, x: Value) -> Value:
        if t == 0:
            self.first = x
        self.window.append(x)
        k = self.k
        if self.op == "average":
            total = -0.0  # the additive identity: a window of one -0.0 averages to -0.0
            for v in self.window:
                total += v  # type: ignore[operator]
            return total / len(self.window)
        if self.op == "delay":
            return self.window[0] if t >= k else self.first  # type: ignore[return-value]
        # debounce
        if isinstance(x, bool):
            return t >= k and all(self.window)
        if t < k:
            return NAN
        low = math.inf
        for v in self.window:
            if math.isnan(v):  # type: ignore[arg-type]
                return NAN
            if v < low:  # type: ignore[operator]
                low = v  # type: ignore[assignment]
        return low


class _Compiler:
    """Compiles expressions and statements of one program under one hole binding."""

    def __init__(self, program: Program, holes: Mapping[str, Value]):
        self.program = program
        self.holes = holes
        # one closure per let, however often it is named: lets that name a let
        # twice over would otherwise compile in time exponential in their chain
        self.let_fns: dict[str, Fn] = {}

    def expr(self, e: ast.Expr) -> Fn:
        if isinstance(e, ast.Number | ast.String | ast.Bool):
            value = e.value
            return lambda env: value
        if isinstance(e, ast.Name):
            return self.name(e.id)
        if isinstance(e, ast.Unary):
            operand = self.expr(e.operand)
            if e.op == "!":
                return lambda env: not operand(env)
            return lambda env: -operand(env)  # type: ignore[operator]
        if isinstance(e, ast.Binary):
            left, right = self.expr(e.left), self.expr(e.right)
            if e.op == "&&":
                return lambda env: bool(left(env)) and bool(right(env))
            if e.op == "||":
                return lambda env: bool(left(env)) or bool(right(env))
            fn = _BINARY[e.op]
            return lambda env: fn(left(env), right(env))
        if isinstance(e, ast.Ternary):
            cond, then, orelse = self.expr(e.cond), self.expr(e.then), self.expr(e.orelse)
            return lambda env: then(env) if cond(env) else orelse(env)
        if isinstance(e, ast.Index):
            return self.index(e)
        if isinstance(e, ast.Call):
            if e.func in ("average", "delay", "debounce"):
                i = self.program.temporal_index[ast.node_key(e)]
                return lambda env: env.temporal[i]
            args = [self.expr(a) for a in e.args]
            if e.func == "abs":
                (a,) = args
                return lambda env: abs(a(env))  # type: ignore[arg-type]
            f = fmin if e.func == "min" else fmax
            a, b = args
            return lambda env: f(a(env), b(env))  # type: ignore[arg-type]
        raise AssertionError(f"unknown expression {e!r}")

    def name(self, n: str) -> Fn:
        p = self.program
        if n == "curState":
            return lambda env: env.state
        if n in p.consts:
            value = p.consts[n]
            return lambda env: value  # type: ignore[return-value]
        if n in self.holes:
            hv = self.holes[n]
            return lambda env: hv
        if n in p.vars:
            return lambda env: env.vars[n]
        if n in p.inputs:
            return lambda env: env.inputs[n]
        if n in p.lets:
            if n in self.let_fns:
                return self.let_fns[n]
            expr = self.expr(p.lets[n].expr)

            def let(env: _Env) -> Value:
                lets = env.lets
                if n not in lets:
                    lets[n] = expr(env)
                return lets[n]

            self.let_fns[n] = let
            return let
        raise AssertionError(f"unresolved name {n!r}")

    def index(self, e: ast.Index) -> Fn:
        target, idx = self.expr(e.target), self.expr(e.index)
        where = f"{self.program.filename}:{ast.caret(e).line}:{ast.caret(e).column}"

        def index(env: _Env) -> Value:
            seq = target(env)
            i = idx(env)
            assert isinstance(seq, tuple) and isinstance(i, float)
            if not (i == math.floor(i) if math.isfinite(i) else False) or not 0 <= i < len(seq):
                raise SketchRuntimeError(
                    f"{where}: error: at tick {env.t}: list index {i:g} is not a whole number "
                    f"in 0..{len(seq) - 1}"
                )
            return seq[int(i)]

        return index

    def block(self, stmts: Sequence[ast.Stmt]) -> Exec:
        compiled = [self.stmt(s) for s in stmts]

        def run(env: _Env) -> str | None:
            for s in compiled:
                r = s(env)
                if r is not None:
                    return r
            return None

        return run

    def stmt(self, s: ast.Stmt) -> Exec:
        if isinstance(s, ast.Assign):
            value, name = self.expr(s.expr), s.name

            def assign(env: _Env) -> None:
                env.vars[name] = value(env)

            return assign
        if isinstance(s, ast.Emit):
            value, out = self.expr(s.expr), s.output

            def emit(env: _Env) -> None:
                env.outputs.append((out, value(env)))

            return emit
        if isinstance(s, ast.Return):
            state = s.state
            return lambda env: state
        assert isinstance(s, ast.If)
        cond, then, orelse = self.expr(s.cond), self.block(s.then), self.block(s.orelse)

        def if_(env: _Env) -> str | None:
            taken = bool(cond(env))
            if env.trail is not None:
                env.trail.append((s, 0 if taken else 1))
            return then(env) if taken else orelse(env)

        return if_


class Interpreter:
    """A program bound to one hole assignment, stepped one tick at a time.

    Construction compiles (no I/O); :meth:`reset` starts a run and returns the
    outputs ``init`` emitted; :meth:`step` runs one tick.
    """

    def __init__(
        self,
        program: Program,
        holes: Mapping[str, Value] | None = None,
        *,
        explain: bool = False,
    ):
        self.program = program
        self.holes = program.bind(holes)
        self.explain = explain
        compiler = _Compiler(program, self.holes)
        self._temporal_specs = [
            (op, compiler.expr(op.arg), self._window(op)) for op in program.temporal
        ]
        self._lets = [compiler.name(n) for n in program.let_order]
        self._init = compiler.block(program.init)
        self._transition = compiler.block(program.transition)
        self._env = _Env()
        self._histories: list[_Temporal] = []

    def _window(self, op: TemporalOp) -> int:
        duration = static_value(op.duration, self.program, self.holes)
        return window_at(self.program, op.call, duration)

    @property
    def state(self) -> str:
        """The current state (after the last tick run)."""
        return self._env.state

    @property
    def tick(self) -> int:
        """The index of the last tick run (-1 before the first)."""
        return self._env.t

    def reset(self) -> tuple[tuple[str, Value], ...]:
        """Start a run: vars at their initial values, the start state, ``init`` run."""
        env = self._env = _Env()
        env.vars = {n: v for n, (_, v) in self.program.vars.items()}
        env.state = self.program.states[0]
        self._histories = [_Temporal(op.op, k) for op, _, k in self._temporal_specs]
        self._init(env)
        outputs = tuple(env.outputs)
        env.outputs = []
        return outputs

    def step(self, inputs: Mapping[str, Value]) -> TickResult:
        """Run one tick on ``inputs`` (a value for every declared input)."""
        env = self._env
        env.t += 1
        env.inputs = inputs
        env.lets = {}
        env.outputs = []
        env.trail = [] if self.explain else None
        env.temporal = []
        t = env.t
        for (_, arg, _), hist in zip(self._temporal_specs, self._histories, strict=True):
            env.temporal.append(hist.push(t, arg(env)))
        for let in self._lets:
            let(env)
        nxt = self._transition(env)
        if nxt is not None:
            env.state = nxt
        return TickResult(
            t=t,
            state=env.state,
            outputs=tuple(env.outputs),
            vars=dict(env.vars),
            lets=env.lets,
            branches=tuple(env.trail or ()),
        )


@dataclass(frozen=True)
class TraceResult:
    """A whole run: the state after every tick, and the outputs with their tick."""

    states: list[str]
    outputs: list[tuple[int, str, Value]]
    init_outputs: tuple[tuple[str, Value], ...] = ()
    lets: list[Mapping[str, Value]] = field(default_factory=list)


def tick_inputs(
    program: Program, inputs: Mapping[str, np.ndarray], n_ticks: int
) -> list[dict[str, Value]]:
    """Per-tick input dicts from arrays of shape ``(n_ticks,)`` (float64 or bool)."""
    missing = [n for n in program.inputs if n not in inputs]
    if missing:
        raise UsageError(f"no values for input '{missing[0]}'")
    columns: dict[str, list[Value]] = {}
    for name, kind in program.inputs.items():
        arr = np.asarray(inputs[name])
        if arr.shape != (n_ticks,):
            raise UsageError(f"input '{name}' has shape {arr.shape}, expected ({n_ticks},)")
        columns[name] = (arr.astype(np.float64) if kind == "number" else arr.astype(bool)).tolist()
    return [{n: col[t] for n, col in columns.items()} for t in range(n_ticks)]


def run_trace(
    program: Program,
    inputs: Mapping[str, np.ndarray],
    n_ticks: int,
    holes: Mapping[str, Value] | None = None,
    *,
    keep_lets: bool = False,
) -> TraceResult:
    """Run ``program`` over a whole input trace of ``n_ticks`` ticks."""
    interp = Interpreter(program, holes)
    init_outputs = interp.reset()
    states: list[str] = []
    outputs: list[tuple[int, str, Value]] = []
    lets: list[Mapping[str, Value]] = []
    for t, row in enumerate(tick_inputs(program, inputs, n_ticks)):
        r = interp.step(row)
        states.append(r.state)
        outputs.extend((t, name, v) for name, v in r.outputs)
        if keep_lets:
            lets.append(dict(r.lets))
    return TraceResult(states, outputs, init_outputs, lets)
