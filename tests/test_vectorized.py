"""The vectorized engine against the scalar interpreter (the executable spec).

For every grid point the vectorized engine must give exactly the interpreter's
state trace. Checked on randomly generated, well-typed sketches (hypothesis
builds their source text), random inputs with NaN, random small grids; and on
the three bundled sketches over their full default grids on realistic inputs
(a seeded sample of points). ``GridRun.overlap`` is checked against
:func:`sortsketch.repair.corrections.overlap` point by point.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sortsketch.engine.interpreter import run_trace
from sortsketch.engine.vectorized import GridRun, HoleGrid, VectorizedEngine
from sortsketch.errors import SketchRuntimeError, SortsketchError
from sortsketch.language import Program, ast, compile_source, load
from sortsketch.repair.corrections import overlap

# generated sketches compile kernels of their own: keep them out of the user's cache
os.environ.setdefault("SORTSKETCH_CACHE", tempfile.mkdtemp(prefix="sortsketch-test-cache-"))

TICK_MS = 100.0
LIST_LEN = 3

# ---------------------------------------------------------------------------
# A generator of well-typed sketches, as source text.
# ---------------------------------------------------------------------------


@dataclass
class _Ctx:
    """What names a generated expression may use, by type."""

    draw: st.DrawFn
    states: list[str]
    inputs: dict[str, str]  # name -> number | bool | event
    holes: dict[str, str]  # name -> number | bool | string
    duration_holes: list[str]
    vars: dict[str, str] = field(default_factory=dict)  # name -> type
    static_lets: dict[str, str] = field(default_factory=dict)
    dynamic_lets: dict[str, str] = field(default_factory=dict)
    num_lists: list[str] = field(default_factory=list)
    str_lists: list[str] = field(default_factory=list)
    safe_index: str | None = None


NUM_LITERALS = ["0", "1", "2", "3", "0.5", "10", "100", "-1", "1e308"]
DURATIONS = ["0", "50", "100", "149", "150", "250", "400", "1000"]
STRINGS = ['"a"', '"b"', '"c"']


def _pick(ctx: _Ctx, options: list[str]) -> str:
    return str(ctx.draw(st.sampled_from(options)))


def _duration(ctx: _Ctx) -> str:
    """A static duration: literals and holes, sometimes with arithmetic."""
    kind = ctx.draw(st.integers(0, 4))
    if kind == 0 or not ctx.duration_holes:
        return _pick(ctx, DURATIONS)
    h = _pick(ctx, ctx.duration_holes)
    if kind == 1:
        return h
    if kind == 2:
        return f"{h} * 2"
    if kind == 3:
        return f"{h} + 100"
    return f"min({h}, 300)"


def _names(ctx: _Ctx, t: str, dynamic: bool) -> list[str]:
    out: list[str] = []
    if t == "number":
        out += [n for n, k in ctx.inputs.items() if k == "number"]
    if t == "bool":
        out += [n for n, k in ctx.inputs.items() if k in ("bool", "event")]
    out += [n for n, k in ctx.holes.items() if k == t]
    out += [n for n, k in ctx.static_lets.items() if k == t]
    if dynamic:
        out += [n for n, k in ctx.vars.items() if k == t]
        out += [n for n, k in ctx.dynamic_lets.items() if k == t]
    return out


def _index(ctx: _Ctx, dynamic: bool) -> str:
    """A list index: a literal, the safe counter var, or (rarely) anything."""
    kind = ctx.draw(st.integers(0, 9))
    if kind <= 3 or (kind <= 8 and not (dynamic and ctx.safe_index)):
        return str(ctx.draw(st.integers(0, LIST_LEN - 1)))
    if kind <= 8:
        assert ctx.safe_index is not None
        return ctx.safe_index
    return _expr(ctx, "number", 1, dynamic, temporal=False)


def _expr(ctx: _Ctx, t: str, depth: int, dynamic: bool, temporal: bool = True) -> str:
    """A well-typed expression of type ``t``.

    ``dynamic``: may read vars, curState and dynamic lets. ``temporal``: may use
    average/delay/debounce (their argument is always static).
    """
    leaves = _names(ctx, t, dynamic)
    if depth <= 0 or ctx.draw(st.integers(0, 3)) == 0:
        if t == "number":
            leaves = leaves + [_pick(ctx, NUM_LITERALS)]
        elif t == "bool":
            leaves = leaves + ["true", "false"]
            if dynamic:
                leaves.append(f'curState == "{_pick(ctx, ctx.states)}"')
        else:
            leaves = leaves + [_pick(ctx, STRINGS)]
        return _pick(ctx, leaves)
    d = depth - 1
    if t == "number":
        kind = ctx.draw(st.integers(0, 9))
        if kind == 0:
            return f"-({_expr(ctx, 'number', d, dynamic, temporal)})"
        if kind in (1, 2):
            op = _pick(ctx, ["+", "-", "*", "/", "%"])
            a = _expr(ctx, "number", d, dynamic, temporal)
            b = _expr(ctx, "number", d, dynamic, temporal)
            return f"({a} {op} {b})"
        if kind == 3:
            return f"abs({_expr(ctx, 'number', d, dynamic, temporal)})"
        if kind == 4:
            f = _pick(ctx, ["min", "max"])
            a = _expr(ctx, "number", d, dynamic, temporal)
            b = _expr(ctx, "number", d, dynamic, temporal)
            return f"{f}({a}, {b})"
        if kind == 5:
            c = _expr(ctx, "bool", d, dynamic, temporal)
            a = _expr(ctx, "number", d, dynamic, temporal)
            b = _expr(ctx, "number", d, dynamic, temporal)
            return f"({c} ? {a} : {b})"
        if kind == 6 and ctx.num_lists:
            return f"{_pick(ctx, ctx.num_lists)}[{_index(ctx, dynamic)}]"
        if kind in (7, 8) and temporal:
            op = _pick(ctx, ["average", "delay", "debounce"])
            arg = _expr(ctx, "number", d, False, temporal)
            return f"{op}({arg}, {_duration(ctx)})"
        return _expr(ctx, "number", 0, dynamic, temporal)
    if t == "bool":
        kind = ctx.draw(st.integers(0, 9))
        if kind == 0:
            return f"!({_expr(ctx, 'bool', d, dynamic, temporal)})"
        if kind in (1, 2):
            op = _pick(ctx, ["&&", "||"])
            a = _expr(ctx, "bool", d, dynamic, temporal)
            b = _expr(ctx, "bool", d, dynamic, temporal)
            return f"({a} {op} {b})"
        if kind in (3, 4):
            op = _pick(ctx, ["<", "<=", ">", ">=", "==", "!="])
            a = _expr(ctx, "number", d, dynamic, temporal)
            b = _expr(ctx, "number", d, dynamic, temporal)
            return f"({a} {op} {b})"
        if kind == 5:
            op = _pick(ctx, ["==", "!="])
            a = _expr(ctx, "string", d, dynamic, temporal)
            b = _expr(ctx, "string", d, dynamic, temporal)
            return f"({a} {op} {b})"
        if kind == 6 and dynamic:
            return f'curState {_pick(ctx, ["==", "!="])} "{_pick(ctx, ctx.states)}"'
        if kind == 7:
            c = _expr(ctx, "bool", d, dynamic, temporal)
            a = _expr(ctx, "bool", d, dynamic, temporal)
            b = _expr(ctx, "bool", d, dynamic, temporal)
            return f"({c} ? {a} : {b})"
        if kind in (8, 9) and temporal:
            op = _pick(ctx, ["debounce", "delay"])
            arg = _expr(ctx, "bool", d, False, temporal)
            return f"{op}({arg}, {_duration(ctx)})"
        return _expr(ctx, "bool", 0, dynamic, temporal)
    kind = ctx.draw(st.integers(0, 2))
    if kind == 0:
        c = _expr(ctx, "bool", d, dynamic, temporal)
        a = _expr(ctx, "string", d, dynamic, temporal)
        b = _expr(ctx, "string", d, dynamic, temporal)
        return f"({c} ? {a} : {b})"
    if kind == 1 and ctx.str_lists:
        return f"{_pick(ctx, ctx.str_lists)}[{_index(ctx, dynamic)}]"
    return _expr(ctx, "string", 0, dynamic, temporal)


def _block(ctx: _Ctx, depth: int, n_max: int) -> list[str]:
    """Transition statements: assignments, emits, nested if/else, returns."""
    out: list[str] = []
    for _ in range(ctx.draw(st.integers(1 if depth > 1 else 0, n_max))):
        kind = ctx.draw(st.integers(0, 5))
        if kind == 0 and ctx.vars:
            name = _pick(ctx, sorted(ctx.vars))
            if name == ctx.safe_index:
                value = _pick(ctx, [f"({name} + 1) % {LIST_LEN}", "0", f"{LIST_LEN - 1}"])
            else:
                value = _expr(ctx, ctx.vars[name], 2, True)
            out.append(f"{name} = {value};")
        elif kind == 1:
            out.append(f"out({_expr(ctx, 'number', 1, True)});")
        elif kind in (2, 3) and depth > 0:
            cond = _expr(ctx, "bool", 2, True)
            then = " ".join(_block(ctx, depth - 1, 3))
            text = f"if ({cond}) {{ {then} }}"
            more = ctx.draw(st.integers(0, 2))
            if more == 1:
                text += " else { " + " ".join(_block(ctx, depth - 1, 3)) + " }"
            elif more == 2:
                cond2 = _expr(ctx, "bool", 2, True)
                text += f" else if ({cond2}) {{ " + " ".join(_block(ctx, depth - 1, 2)) + " }"
            out.append(text)
        elif kind == 4:
            out.append(f'return "{_pick(ctx, ctx.states)}";')
        else:
            state = _pick(ctx, ctx.states)
            body = " ".join(_block(ctx, max(depth - 1, 0), 2))
            out.append(f'if (curState == "{state}") {{ {body} }}')
    return out


def _hole_decl(draw: st.DrawFn, name: str, kind: str) -> str:
    """A hole of one of the distribution kinds, with a small grid."""
    if kind == "duration":
        step = draw(st.sampled_from([100, 150, 250]))
        hi = step * draw(st.integers(1, 3))
        return f"hole {name} ~ uniform(0, {hi}, step={step});"
    if kind == "number":
        form = draw(st.integers(0, 3))
        if form == 0:
            return f"hole {name} ~ uniform(-1, 2, step={draw(st.sampled_from(['1', '1.5']))});"
        if form == 1:
            return f"hole {name} ~ normal(0, 2, -2, 2, bins={draw(st.integers(2, 4))});"
        if form == 2:
            return f"hole {name} ~ categorical(0, 0.5, -3) = 0.5;"
        return f"hole {name} ~ categorical(1: 1, 10: 3);"
    if kind == "bool":
        if draw(st.booleans()):
            return f"hole {name} ~ bernoulli({draw(st.sampled_from(['0.5', '0.2', '1']))});"
        return f"hole {name} ~ categorical(true, false);"
    if draw(st.booleans()):
        return f'hole {name} ~ categorical("a", "c");'
    return f'hole {name} ~ categorical("b": 1, "a": 2);'


@st.composite
def sketches(draw: st.DrawFn) -> str:
    """Source text of a random, well-typed SoRTSketch program."""
    n_states = int(draw(st.integers(2, 4)))
    states = [f"s{i}" for i in range(n_states)]
    input_kinds = draw(st.lists(st.sampled_from(["number", "bool", "event"]), min_size=1, max_size=3))
    inputs = {f"in{i}": k for i, k in enumerate(input_kinds)}
    hole_kinds = draw(
        st.lists(st.sampled_from(["duration", "number", "bool", "string"]), min_size=1, max_size=4)
    )
    holes: dict[str, str] = {}
    lines = ["program gen;", "tick 100;", "states " + ", ".join(f'"{s}"' for s in states) + ";"]
    lines += [f"input {n}: {k};" for n, k in inputs.items()]
    lines += ["output out: number;", "const nums = [1, -2.5, 0];", 'const words = ["a", "b", "c"];']
    duration_holes: list[str] = []
    for i, k in enumerate(hole_kinds):
        name = f"h{i}"
        lines.append(_hole_decl(draw, name, str(k)))
        holes[name] = "number" if k == "duration" else str(k)
        if k in ("duration", "number"):
            duration_holes.append(name)
    ctx = _Ctx(draw, states, inputs, holes, duration_holes)
    ctx.num_lists, ctx.str_lists = ["nums"], ["words"]
    # vars: a number, a bool, a string and the safe list index
    ctx.vars = {"vn": "number", "vb": "bool", "vs": "string", "vi": "number"}
    ctx.safe_index = "vi"
    lines += ["var vn = 0;", "var vb = false;", 'var vs = "a";', "var vi = 0;"]
    for i in range(int(draw(st.integers(0, 3)))):
        t = str(draw(st.sampled_from(["number", "bool"])))
        lines.append(f"let st{i} = {_expr(ctx, t, 3, False)};")
        ctx.static_lets[f"st{i}"] = t
    for i in range(int(draw(st.integers(0, 2)))):
        t = str(draw(st.sampled_from(["number", "bool", "string"])))
        lines.append(f"let dy{i} = {_expr(ctx, t, 2, True)};")
        ctx.dynamic_lets[f"dy{i}"] = t
    init_hole = next((n for n, k in holes.items() if k == "number"), None)
    lines.append("init { vn = " + (init_hole or "1") + "; out(2); }")
    lines.append("transition { " + " ".join(_block(ctx, 3, 5)) + " }")
    return "\n".join(lines)


@st.composite
def input_traces(draw: st.DrawFn, program: Program) -> tuple[dict[str, np.ndarray], int]:
    """Random inputs for ``program``: numbers with NaN and inf, sparse events."""
    n_ticks = int(draw(st.integers(1, 40)))
    arrays: dict[str, np.ndarray] = {}
    for name, kind in program.inputs.items():
        if kind == "number":
            values = st.one_of(
                st.sampled_from([0.0, 1.0, -1.0, 2.0, 0.5, float("nan"), float("inf"), -3.0]),
                st.floats(-5, 5, allow_nan=False),
            )
            arrays[name] = np.array(draw(st.lists(values, min_size=n_ticks, max_size=n_ticks)))
        else:
            p = 0.15 if kind == "event" else 0.5
            seed = int(draw(st.integers(0, 2**32 - 1)))
            arrays[name] = np.random.default_rng(seed).random(n_ticks) < p
    return arrays, n_ticks


# ---------------------------------------------------------------------------
# Comparison helpers
# ---------------------------------------------------------------------------


def _scalar_states(program: Program, grid: HoleGrid, inputs: dict[str, np.ndarray], n: int,
                   point: int) -> list[str] | None:
    """The interpreter's trace at one grid point, or None if it raises a runtime error."""
    try:
        return run_trace(program, inputs, n, grid.point(point)).states
    except SketchRuntimeError:
        return None


def assert_exact(
    program: Program,
    grid: HoleGrid,
    inputs: dict[str, np.ndarray],
    n_ticks: int,
    points: np.ndarray,
    fsm: Literal["numpy", "numba"],
) -> GridRun | None:
    """Vectorized == scalar on ``points``; runtime errors must agree too.

    ``fsm`` is always named: ``auto`` picks the compiled kernel once numba is
    imported, so which engine a test checked (and whether each example
    compiled a kernel, ~1 s) would depend on the tests that ran before it.
    """
    scalar = {int(p): _scalar_states(program, grid, inputs, n_ticks, int(p)) for p in points}
    engine = VectorizedEngine(program, grid, fsm=fsm)
    if any(s is None for s in scalar.values()):
        with pytest.raises(SketchRuntimeError):
            engine.run(inputs, n_ticks)
        return None
    try:
        run = engine.run(inputs, n_ticks)
    except SketchRuntimeError:
        if len(points) == grid.size:
            raise
        return None  # an unsampled point fails: the interpreter would fail there too
    for p, states in scalar.items():
        assert run.states_of(p) == states, f"grid point {p} {grid.point(p)}"
    codes = run.state_codes(points)
    assert codes.shape == (len(points), n_ticks)
    return run


def check_generated(data: st.DataObject, fsm: Literal["numpy", "numba"]) -> None:
    """A generated sketch on generated inputs: every grid point, or a sample of 64."""
    source = data.draw(sketches(), label="source")
    program = compile_source(source, "gen.sks")
    inputs, n_ticks = data.draw(input_traces(program), label="inputs")
    grid = HoleGrid.of(program)
    points = np.arange(grid.size)
    if grid.size > 64:
        seed = data.draw(st.integers(0, 2**32 - 1), label="sample seed")
        points = np.sort(np.random.default_rng(seed).choice(grid.size, 64, replace=False))
    assert_exact(program, grid, inputs, n_ticks, points, fsm)


@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_vectorized_equals_interpreter_on_generated_sketches(data: st.DataObject) -> None:
    check_generated(data, "numpy")


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_the_compiled_kernel_equals_interpreter_on_generated_sketches(
    data: st.DataObject,
) -> None:
    check_generated(data, "numba")


@st.composite
def regrids(draw: st.DrawFn, program: Program) -> HoleGrid:
    """A random sub-grid of a program's holes: values subsets in shuffled order."""
    base = HoleGrid.of(program)
    values = []
    for vals in base.values:
        chosen = draw(st.lists(st.sampled_from(vals), min_size=1, max_size=len(vals), unique=True))
        values.append(tuple(chosen))
    return HoleGrid(base.names, tuple(values))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_vectorized_equals_interpreter_on_random_grid_orders(data: st.DataObject) -> None:
    source = data.draw(sketches(), label="source")
    program = compile_source(source, "gen.sks")
    inputs, n_ticks = data.draw(input_traces(program), label="inputs")
    grid = data.draw(regrids(program), label="grid")
    points = np.arange(grid.size)
    if grid.size > 64:
        points = np.arange(0, grid.size, grid.size // 64)
    assert_exact(program, grid, inputs, n_ticks, points, "numpy")


def test_a_list_index_out_of_range_fails_in_both_engines() -> None:
    program = compile_source(
        'program p; tick 100; states "a", "b"; input x: number; const l = [1, 2];\n'
        "var i = 0;\n"
        'transition { i = i + 1; if (l[i] > 1) { return "b"; } }',
        "p.sks",
    )
    inputs = {"x": np.zeros(5)}
    with pytest.raises(SketchRuntimeError):
        run_trace(program, inputs, 5)
    for fsm in ("numpy", "numba"):
        with pytest.raises(SketchRuntimeError, match="at tick 1"):
            VectorizedEngine(program, fsm=fsm).run(inputs, 5)


BAD_INDEX_HEAD = (
    'program p; tick 100; states "a", "b"; input x: number; const l = [1, 2];\n'
    "hole h ~ uniform(0, 3, step=1) = 0; var i = 0;\n"
)


@pytest.mark.parametrize("fsm", ["numpy", "numba"])
@pytest.mark.parametrize(
    "body",
    [
        'let e = l[h + x];\ntransition { if (e > 1) { return "b"; } }',  # a let, every tick
        'transition { if (x > 0 && l[h] > 1) { return "b"; } }',  # a guard, when reached
        'transition { i = i + x; if (l[i + h] > 1) { return "b"; } }',  # the state's own
    ],
)
def test_a_bad_list_index_is_worded_by_the_engine_as_by_the_interpreter(
    fsm: Literal["numpy", "numba"], body: str
) -> None:
    program = compile_source(BAD_INDEX_HEAD + body, "p.sks")
    inputs = {"x": np.array([0.0, 0.0, 1.0, 1.0])}
    grid = HoleGrid.of(program)
    worded = set()
    for point in range(grid.size):
        try:
            run_trace(program, inputs, 4, grid.point(point))
        except SketchRuntimeError as e:
            worded.add(str(e))
    assert worded and all("list index" in w and " is not a whole number in 0..1" in w for w in worded)
    with pytest.raises(SketchRuntimeError) as info:
        VectorizedEngine(program, fsm=fsm).run(inputs, 4)
    assert str(info.value) in worded


# ---------------------------------------------------------------------------
# The bundled sketches on realistic inputs
# ---------------------------------------------------------------------------


def regimes(rng: np.random.Generator, n: int, levels: list[float], noise: float,
            min_len: int = 5, max_len: int = 60) -> np.ndarray:
    """Piecewise-constant regimes at random levels, plus Gaussian noise, shape ``(n,)``."""
    out = np.empty(n)
    t = 0
    while t < n:
        length = int(rng.integers(min_len, max_len))
        out[t : t + length] = rng.choice(levels)
        t += length
    return out + rng.normal(0, noise, n)


def events(rng: np.random.Generator, n: int, rate: float) -> np.ndarray:
    """Sparse one-tick events (taps, sayFinished), shape ``(n,)``."""
    return rng.random(n) < rate


def realistic_inputs(program: Program, rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    """Inputs like a session's: gaze and tilt regimes, speech bursts, occasional taps."""
    makers: dict[str, Callable[[], np.ndarray]] = {
        "faceYawAngle": lambda: regimes(rng, n, [0, 3, 8, 25, 40, 60], 2.0),
        "voiceLevel": lambda: regimes(rng, n, [-95, -80, -65, -55, -45, -35], 3.0),
        "headTiltAngle": lambda: regimes(rng, n, [-40, -25, -10, 0, 10, 25, 40], 3.0),
        "sayFinished": lambda: events(rng, n, 0.03),
        "goBackTapped": lambda: events(rng, n, 0.01),
        "nextTapped": lambda: events(rng, n, 0.015),
    }
    out = {name: makers[name]() for name in program.inputs}
    if "faceYawAngle" in out:
        out["faceYawAngle"][rng.random(n) < 0.02] = np.nan  # face lost
    return out


@pytest.mark.parametrize("fsm", ["numpy", "numba"])
@pytest.mark.parametrize("name", ["qa", "neck", "storytelling"])
def test_bundled_sketches_match_the_interpreter_on_realistic_inputs(name: str, fsm: str) -> None:
    rng = np.random.default_rng(20200712)
    program = load(name)
    grid = HoleGrid.of(program)
    n_ticks = 600
    inputs = realistic_inputs(program, rng, n_ticks)
    sample = np.sort(rng.choice(grid.size, min(100, grid.size), replace=False))
    sample = np.union1d(sample, [0, grid.size - 1])
    run = assert_exact(program, grid, inputs, n_ticks, sample, fsm)  # type: ignore[arg-type]
    assert run is not None
    # the engine's behaviours are not trivial: several distinct traces, several states visited
    assert run.n_distinct > 1
    assert len({s for p in sample[:10] for s in run.states_of(int(p))}) > 1


@pytest.mark.parametrize("name", ["qa", "neck", "storytelling"])
def test_grid_overlap_equals_per_point_overlap(name: str) -> None:
    rng = np.random.default_rng(7)
    program = load(name)
    grid = HoleGrid.of(program)
    n_ticks = 300
    inputs = realistic_inputs(program, rng, n_ticks)
    run = VectorizedEngine(program, grid).run(inputs, n_ticks)
    target = [str(s) for s in rng.choice(program.states, n_ticks)]
    # a target close to a real behaviour, so overlaps are spread out
    base = run.states_of(int(rng.integers(grid.size)))
    near = [b if rng.random() < 0.8 else t for b, t in zip(base, target, strict=True)]
    for tgt in (target, near):
        ov = run.overlap(tgt)
        assert ov.shape == (grid.size,)
        for p in rng.choice(grid.size, 40, replace=False):
            assert ov[p] == overlap(run.states_of(int(p)), tgt)
    assert run.overlap(near).max() >= 0.8


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    op=st.sampled_from(["<", "<=", ">", ">=", "==", "!="]),
    flipped=st.booleans(),
    values=st.lists(
        st.one_of(
            st.sampled_from([float("nan"), 0.0, -0.0, 1.0, -1.0, float("inf")]),
            st.floats(-3, 3, allow_nan=False),
        ),
        min_size=1,
        max_size=25,
    ),
    fsm=st.sampled_from(["numpy", "numba"]),
)
def test_debounced_comparisons_rewritten_as_window_bounds_stay_exact(
    op: str, flipped: bool, values: list[float], fsm: str
) -> None:
    comparison = f"(-c * 0.5 {op} x)" if flipped else f"(x {op} -c * 0.5)"
    source = (
        'program p; tick 100; states "lo", "hi"; input x: number;\n'
        "hole c ~ uniform(-4, 4, step=1); hole d ~ uniform(0, 500, step=100);\n"
        f"let held = debounce({comparison}, d);\n"
        'transition { if (held) { return "hi"; } return "lo"; }'
    )
    program = compile_source(source, "p.sks")
    inputs = {"x": np.array(values, dtype=np.float64)}
    grid = HoleGrid.of(program)
    assert_exact(program, grid, inputs, len(values), np.arange(grid.size), fsm)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------
# Hostile programs: the deepest the language accepts, lets that name lets
# twice over, durations that fail for some grid points (issue #11)
# ---------------------------------------------------------------------------

DEEP_HEAD = (
    'states "a", "b";\ninput x: number;\nvar v = 0;\n'
    "hole h ~ uniform(0, 2, step=1);\nhole g ~ bernoulli(0.5);\n"
)


def _deepest(kind: str, extra: int = 0) -> str:
    """A program nesting MAX_DEPTH (+ ``extra``) levels somewhere, of one construct."""
    from sortsketch.language.limits import MAX_DEPTH

    d = MAX_DEPTH + extra
    if_y = 'transition { if (y > h) { return "b"; } }\n'  # '>' and the name: 2 levels
    if kind == "sum":
        return DEEP_HEAD + "let y = " + " + ".join(["x"] * (d - 2)) + ";\n" + if_y
    if kind == "negations":
        return DEEP_HEAD + "let y = " + "-" * (d - 3) + "x;\n" + if_y
    if kind == "ternaries":  # state-dependent: stepped by the FSM, not a guard
        chain = "g ? (" * (d - 2) + "v + x" + ") : h" * (d - 2)
        return DEEP_HEAD + f'transition {{ v = {chain}; if (v > 1) {{ return "b"; }} }}\n'
    if kind == "ifs":
        ifs = "if (x > h) { " * (d - 1) + 'return "b"; ' + "} " * (d - 1)
        return DEEP_HEAD + "transition { " + ifs + "}\n"
    if kind == "lets":  # each let adds its name and a '-': 2n + 1 levels for n lets
        n = (d - 1) // 2
        lets = "".join(f"let y{i} = {'x' if i == 0 else f'-y{i - 1}'};\n" for i in range(n))
        return DEEP_HEAD + lets + f'transition {{ if (y{n - 1} > v) {{ return "b"; }} }}\n'
    raise AssertionError(kind)


DEEP_KINDS = ["sum", "negations", "ternaries", "ifs", "lets"]


@pytest.mark.parametrize("fsm", ["numpy", "numba"])
@pytest.mark.parametrize("kind", DEEP_KINDS)
def test_the_deepest_accepted_programs_run_exactly_in_both_engines(kind: str, fsm: str) -> None:
    from sortsketch.language.limits import MAX_DEPTH

    program = compile_source(_deepest(kind), "deep.sks")
    with pytest.raises(SortsketchError, match="nested too deeply"):
        # one level more is refused: these are the deepest
        compile_source(_deepest(kind, extra=1 if kind != "lets" else 2), "deeper.sks")
    assert MAX_DEPTH == 200
    rng = np.random.default_rng(11)
    inputs = {"x": rng.normal(size=30)}
    grid = HoleGrid.of(program)
    assert assert_exact(program, grid, inputs, 30, np.arange(grid.size), fsm) is not None  # type: ignore[arg-type]


def test_the_deepest_accepted_programs_run_in_a_thread_with_a_512_kib_stack() -> None:
    # threads may get small stacks (musl, macOS: 128-512 KiB); here the default
    # is 8 MiB. The numba compile needs the most C stack: 256 KiB is not enough
    import threading

    failures: list[BaseException] = []

    def work() -> None:
        try:
            for kind in DEEP_KINDS:
                program = compile_source(_deepest(kind), "deep.sks")
                inputs = {"x": np.random.default_rng(5).normal(size=20)}
                grid = HoleGrid.of(program)
                for fsm in ("numpy", "numba"):
                    assert_exact(program, grid, inputs, 20, np.arange(grid.size), fsm)  # type: ignore[arg-type]
        except BaseException as e:  # handed to the test thread
            failures.append(e)

    previous = threading.stack_size(512 * 1024)
    try:
        t = threading.Thread(target=work)
        t.start()
    finally:
        threading.stack_size(previous)
    t.join(600)
    assert not t.is_alive()
    assert not failures, failures[0]


@pytest.mark.parametrize("fsm", ["numpy", "numba"])
def test_lets_that_name_lets_twice_over_are_evaluated_once_each(fsm: str) -> None:
    # two 301-value holes make each let too large to be a guard, so the FSM and
    # the kernel evaluate the lets themselves: once a tick, not once per use
    from sortsketch.engine import kernel

    steps = 12
    lets = "let a0 = x * h + g;\n" + "".join(
        f"let a{i} = a{i - 1} + a{i - 1};\n" for i in range(1, steps)
    )
    program = compile_source(
        'states "a", "b";\ninput x: number;\nvar v = 0;\n'
        "hole h ~ uniform(0, 300, step=1);\nhole g ~ uniform(0, 300, step=1);\n"
        + lets
        + f'transition {{ v = v + 1; if (a{steps - 1} > v * 1000) {{ return "b"; }} }}\n',
        "double.sks",
    )
    rng = np.random.default_rng(3)
    inputs = {"x": rng.normal(size=20)}
    grid = HoleGrid.of(program)
    points = np.sort(rng.choice(grid.size, 40, replace=False))
    assert assert_exact(program, grid, inputs, 20, points, fsm) is not None  # type: ignore[arg-type]
    engine = VectorizedEngine(program, fsm="numba")
    leaves = [(ast.node_key(e), True) for e in engine._guards]
    source = kernel._Writer(engine.program, engine.codes.codes, leaves).source()
    assert len(source) < 20_000  # 2^11 copies of a0 if lets were inlined


def test_a_duration_that_fails_at_one_grid_point_is_located_by_the_engine() -> None:
    program = compile_source(
        'states "a", "b";\ninput x: number;\n'
        "hole a ~ uniform(0, 200, step=1) = 1;\nhole b ~ uniform(0, 200, step=1) = 1;\n"
        'let late = delay(x, 1000 / (a * b));\ntransition { if (late > 2) { return "b"; } }\n',
        "d.sks",
    )
    with pytest.raises(SketchRuntimeError) as info:
        VectorizedEngine(program).run({"x": np.ones(4)}, 4)
    assert str(info.value) == (
        "d.sks:5:26: error: the duration of 'delay' is inf ms, not a finite number"
    )


def test_a_program_too_long_for_a_quick_kernel_compile_is_stepped_with_numpy_masks() -> None:
    from sortsketch.engine import kernel

    statements = "".join(
        f"if (x > h + {i % 7}) {{ v = v + {i}; }} else {{ v = v - 1; }}\n" for i in range(120)
    )
    program = compile_source(
        'states "a", "b";\ninput x: number;\nvar v = 0;\nhole h ~ uniform(0, 9, step=1);\n'
        + "transition {\n" + statements + 'if (v > 3) { return "b"; }\n}\n',
        "long.sks",
    )
    engine = VectorizedEngine(program, fsm="numba")
    leaves = [(ast.node_key(e), True) for e in engine._guards]
    with pytest.raises(kernel.KernelTooLargeError, match="lines"):
        kernel.compile_kernel(engine.program, engine.codes.codes, leaves)
    inputs = {"x": np.random.default_rng(2).normal(size=40) * 5}
    grid = HoleGrid.of(program)
    assert assert_exact(program, grid, inputs, 40, np.arange(grid.size), "numba") is not None
