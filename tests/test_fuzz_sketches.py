"""Fuzzing the sketch pipeline (issue #11): any text gives a program or a SortsketchError.

Four generators, from least to most likely to compile: token soups from the
grammar's terminals, mutations of the bundled sketches, deep nestings of every
construct around the depth limit, and small well-typed programs built from a
grammar of their own. Every case must compile or raise a
:class:`~sortsketch.errors.SortsketchError` (never another exception, never a
RecursionError), within :data:`CASE_SECONDS`; a program that compiles runs a
short trace on random inputs and hole values through the interpreter, which
may raise only :class:`~sortsketch.errors.SortsketchError`, and, when its grid
is small, through the vectorized engine, which must agree with the
interpreter tick for tick.
"""

from __future__ import annotations

import time
from importlib import resources

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sortsketch.engine.grid import HoleGrid
from sortsketch.engine.interpreter import run_trace
from sortsketch.engine.vectorized import VectorizedEngine
from sortsketch.errors import SortsketchError
from sortsketch.language import Program, bundled_sketches, compile_source
from sortsketch.language.limits import MAX_DEPTH

CASE_SECONDS = 60
"""The most one case may take (compile, run, compare): generous, for a loaded machine."""

N_TICKS = 12



def fuzz(examples: int) -> settings:
    """Hypothesis settings for ``examples`` fuzz cases, the same ones on every run."""
    return settings(
        max_examples=examples,
        deadline=None,  # hypothesis' 200 ms flakes beside other processes: _check bounds it
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
        derandomize=True,  # a failure reproduces
    )


def _compile(source: str) -> Program | None:
    """The program, or None for a user error; anything else propagates and fails the test."""
    try:
        return compile_source(source, "fuzz.sks")
    except SortsketchError as e:
        message = str(e)
        assert message.startswith("fuzz.sks"), message
        assert "Traceback" not in message
        return None


def _random_inputs(program: Program, rng: np.random.Generator) -> dict[str, np.ndarray]:
    inputs: dict[str, np.ndarray] = {}
    for name, kind in program.inputs.items():
        if kind == "number":
            pool = np.array([0.0, -0.0, 1.0, -1.0, 2.5, 100.0, np.inf, -np.inf, np.nan, 1e308])
            inputs[name] = rng.choice(pool, size=N_TICKS)
        else:
            inputs[name] = rng.random(N_TICKS) < 0.5
    return inputs


def _run(program: Program, seed: int) -> None:
    """A short trace at a random grid point; and, on a small grid, the engine against it."""
    rng = np.random.default_rng(seed)
    inputs = _random_inputs(program, rng)
    grid = HoleGrid.of(program)
    point = int(rng.integers(grid.size))
    try:
        want = run_trace(program, inputs, N_TICKS, grid.point(point)).states
    except SortsketchError:
        return
    if grid.size > 256:
        return
    try:
        run = VectorizedEngine(program, fsm="numpy").run(inputs, N_TICKS)
    except SortsketchError:
        # the grid holds a point the interpreter fails on: find it, or the engine is wrong
        failures = 0
        for i in range(grid.size):
            try:
                run_trace(program, inputs, N_TICKS, grid.point(i))
            except SortsketchError:
                failures += 1
        assert failures, "the engine raised where the interpreter runs every point"
        return
    assert run.states_of(point) == want


def _check(source: str, seed: int = 0) -> None:
    """Compile (and run) one case; a case that takes too long fails like a wrong one.

    A case that never ends is stopped by pytest-timeout (``timeout`` in
    pyproject.toml); the bound here catches the merely slow.
    """
    start = time.perf_counter()
    program = _compile(source)
    if program is not None:
        _run(program, seed)
    elapsed = time.perf_counter() - start
    assert elapsed < CASE_SECONDS, f"a case took {elapsed:.0f} s"


# token soups ---------------------------------------------------------------

KEYWORDS = [
    "program", "tick", "const", "states", "var", "input", "output", "feedback", "hole",
    "let", "init", "transition", "if", "else", "return", "true", "false", "curState",
    "number", "bool", "event", "string", "back", "next", "uniform", "normal", "bernoulli",
    "categorical", "step", "bins", "abs", "min", "max", "average", "delay", "debounce",
]  # fmt: skip
PUNCTUATION = [
    ";", ",", ":", "=", "~", "(", ")", "{", "}", "[", "]", "?", "||", "&&", "==", "!=",
    "<", "<=", ">", ">=", "+", "-", "*", "/", "%", "!", "//", "/*", "*/", "\n",
]  # fmt: skip
NUMBERS = ["0", "1", "2.5", ".5", "1e3", "1e400", "1e308", "1e-400", "100", "-1", "9" * 400]
STRINGS = ['"a"', '"b"', '""', '"\\u0041"', '"\\x"', '"unterminated', '"é"', '"\t\0"', '"\\ud800"']
NAMES = ["x", "y", "a", "b", "h", "s", "o", "go", "_", "a1"]
ODD = ["\0", "\x0c", "\r", "\t", "\u2028", "é", "#", "@", "\\", "\ufeff"]

tokens = st.sampled_from(KEYWORDS + PUNCTUATION + NUMBERS + STRINGS + NAMES + ODD)


@fuzz(400)
@given(st.lists(tokens, max_size=60), st.sampled_from([" ", "", "\n"]))
def test_a_token_soup_compiles_or_is_one_user_error(soup: list[str], sep: str) -> None:
    _check(sep.join(soup))


PLAUSIBLE_HEAD = 'states "a", "b";\ninput x: number;\ninput go: event;\noutput o: number;\n'


@fuzz(300)
@given(st.lists(tokens, max_size=30))
def test_a_token_soup_in_a_transition_compiles_or_is_one_user_error(soup: list[str]) -> None:
    _check(PLAUSIBLE_HEAD + "transition { " + " ".join(soup) + " }\n")


# mutated bundled sketches -----------------------------------------------------

SKETCHES = {
    name: resources.files("sortsketch.sketches").joinpath(f"{name}.sks").read_text(encoding="utf-8")
    for name in bundled_sketches()
}
HOSTILE = ["1e400", "0", "-1", "1e308", "1e-308", "0 / 0", "1 / 0", "-0", "1e9", "999999999"]


@st.composite
def mutated_sketches(draw: st.DrawFn) -> str:
    source = SKETCHES[draw(st.sampled_from(sorted(SKETCHES)))]
    for _ in range(draw(st.integers(1, 4))):
        n = len(source)
        at = draw(st.integers(0, n))
        kind = draw(st.sampled_from(["delete", "insert", "duplicate", "number", "swap"]))
        if kind == "delete":
            source = source[:at] + source[at + draw(st.integers(1, 40)) :]
        elif kind == "insert":
            source = source[:at] + " " + draw(tokens) + " " + source[at:]
        elif kind == "duplicate":
            end = min(n, at + draw(st.integers(1, 200)))
            source = source[:end] + source[at:end] + source[end:]
        elif kind == "number":
            digits = [i for i, c in enumerate(source) if c.isdigit()]
            if digits:
                i = draw(st.sampled_from(digits))
                source = source[:i] + draw(st.sampled_from(HOSTILE)) + source[i + 1 :]
        else:
            lines = source.split("\n")
            i, j = draw(st.integers(0, len(lines) - 1)), draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
            source = "\n".join(lines)
    return source


@fuzz(300)
@given(mutated_sketches(), st.integers(0, 2**31))
def test_a_mutated_bundled_sketch_compiles_or_is_one_user_error(source: str, seed: int) -> None:
    _check(source, seed)


def test_every_bundled_sketch_compiles_and_runs_in_the_fuzz_harness() -> None:
    for source in SKETCHES.values():
        program = _compile(source)
        assert program is not None
        _run(program, 0)


# declarations with hostile literals ---------------------------------------------

LITERALS = [
    "0", "-0", "1", "-1", "0.5", "1e308", "-1e308", "1e-308", "5e-324", "1e400", "1e9",
    "1000000", "true", "false", '"a"', '""', "[]", "[1, 2]", "[[1], [2, 3]]", '["a", 1]',
    "c", "nope",
]  # fmt: skip
DECLARATIONS = [
    "tick {0};", "const c = {0};", "var v = {0};", "hole h ~ uniform({0}, {1}, step={2});",
    "hole h ~ uniform({0}, {1}, bins={2});", "hole h ~ normal({0}, {1}, {2}, {3}, step={4});",
    "hole h ~ bernoulli({0});", "hole h ~ categorical({0}, {1});",
    "hole h ~ categorical({0}: {1}, {2}: {3});", "hole h ~ uniform(0, 10, step=1) = {0};",
    "let y = delay(x, {0});", "let y = debounce(x > {0}, {1});", "let y = average(x, h * {0});",
    "let y = x / {0} % {1};", "let z = c[{0}];",
]  # fmt: skip


@st.composite
def hostile_declarations(draw: st.DrawFn) -> str:
    lines = ['states "a", "b";', "input x: number;", "output o: number;"]
    for template in draw(st.lists(st.sampled_from(DECLARATIONS), min_size=1, max_size=6)):
        lines.append(template.format(*draw(st.lists(st.sampled_from(LITERALS), min_size=5, max_size=5))))
    lines.append('transition { if (x > 0) { o(x); return "b"; } }')
    return "\n".join(lines) + "\n"


@fuzz(300)
@given(hostile_declarations(), st.integers(0, 2**31))
def test_declarations_with_hostile_literals_compile_or_are_one_user_error(
    source: str, seed: int
) -> None:
    _check(source, seed)


# deep nestings --------------------------------------------------------------------

DEEP_HEAD = (
    'states "a", "b";\ninput x: number;\nvar v = 0;\n'
    "hole h ~ uniform(0, 2, step=1);\nhole g ~ bernoulli(0.5);\n"
)


def _nested(kind: str, depth: int) -> str:
    """An expression or statement ``depth`` levels deep, of one construct."""
    if kind == "sum":
        return "let y = " + " + ".join(["x"] * (depth + 1)) + ";\ntransition { o(y); }"
    if kind == "right":
        return "let y = " + "x * (" * depth + "x" + ")" * depth + ";\ntransition { o(y); }"
    if kind == "neg":
        return "let y = " + "-" * depth + "x;\ntransition { o(y); }"
    if kind == "not":
        return 'transition { if (' + "!" * depth + '(x > h)) { return "b"; } }'
    if kind == "call":
        return "let y = " + "max(h, " * depth + "x" + ")" * depth + ";\ntransition { o(y); }"
    if kind == "ternary":
        return "let y = " + "g ? (" * depth + "x" + ") : h" * depth + ";\ntransition { o(y); }"
    if kind == "index":
        return "const l = [0, 1];\nlet y = " + "l[" * depth + "0" + "]" * depth + ";\ntransition { o(y); }"
    if kind == "var":
        return "transition { v = " + "(v - " * depth + "x" + ")" * depth + "; o(v); }"
    if kind == "ifs":
        return "transition { " + "if (x > h) { " * depth + 'return "b"; ' + "} " * depth + "}"
    if kind == "else":
        return "transition { " + "if (x > h) { o(1); } else " * depth + "{ o(2); } }"
    if kind == "lets":
        lets = "".join(f"let y{i} = {'x' if i == 0 else f'-y{i - 1}'};\n" for i in range(depth))
        return lets + f"transition {{ o(y{depth - 1}); }}"
    if kind == "temporal":
        return "let y = " + "delay(" * depth + "x" + ", h * 100)" * depth + ";\ntransition { o(y); }"
    if kind == "lists":
        return "const l = " + "[" * depth + "1" + "]" * depth + ";\ntransition { }"
    if kind == "parens":
        return "let y = " + "(" * depth + "x" + ")" * depth + ";\ntransition { o(y); }"
    raise AssertionError(kind)


KINDS = [
    "sum", "right", "neg", "not", "call", "ternary", "index", "var", "ifs", "else", "lets",
    "temporal", "lists", "parens",
]  # fmt: skip


@fuzz(120)
@given(
    st.sampled_from(KINDS),
    st.one_of(
        st.integers(1, 8), st.integers(MAX_DEPTH - 10, MAX_DEPTH + 10), st.integers(300, 3000)
    ),
)
def test_a_deep_nesting_compiles_or_is_one_user_error(kind: str, depth: int) -> None:
    _check(DEEP_HEAD + "output o: number;\n" + _nested(kind, depth) + "\n")


@pytest.mark.parametrize("kind", KINDS)
def test_nesting_far_past_the_limit_is_an_error_for_every_construct(kind: str) -> None:
    assert _compile(DEEP_HEAD + "output o: number;\n" + _nested(kind, 5000) + "\n") is None or (
        kind == "parens"  # parentheses make no node: (((x))) is x
    )


# small well-typed programs -----------------------------------------------------


@st.composite
def number_exprs(draw: st.DrawFn, depth: int = 3, lets: bool = True) -> str:
    """A number expression; without ``lets``, one that names no let (to define a let)."""
    leaves = ["x", "h", "w", "v", "0", "1", "2.5", "-1", "1e308", "l[i]"]
    leaves += ["y", "k"] if lets else []
    if depth == 0 or draw(st.integers(0, 3)) == 0:
        return draw(st.sampled_from(leaves)).replace("l[i]", f"l[{draw(st.integers(-1, 3))}]")
    form = draw(st.integers(0, 5))
    a = draw(number_exprs(depth - 1, lets))
    if form == 0:
        return f"({a} {draw(st.sampled_from(['+', '-', '*', '/', '%']))} {draw(number_exprs(depth - 1, lets))})"
    if form == 1:
        return f"-{a}"
    if form == 2:
        return f"{draw(st.sampled_from(['min', 'max']))}({a}, {draw(number_exprs(depth - 1, lets))})"
    if form == 3:
        return f"abs({a})"
    if form == 4:
        return f"({draw(bool_exprs(depth - 1, lets))} ? {a} : {draw(number_exprs(depth - 1, lets))})"
    return f"l[{a}]"


@st.composite
def bool_exprs(draw: st.DrawFn, depth: int = 3, lets: bool = True) -> str:
    """A bool expression; without ``lets``, one that names no let."""
    if depth == 0 or draw(st.integers(0, 3)) == 0:
        leaves = ["go", "b", "true", "false", 'curState == "a"', "x > h"] + (["p"] if lets else [])
        return draw(st.sampled_from(leaves))
    form = draw(st.integers(0, 3))
    if form == 0:
        op = draw(st.sampled_from(["<", "<=", ">", ">=", "==", "!="]))
        return f"({draw(number_exprs(depth - 1, lets))} {op} {draw(number_exprs(depth - 1, lets))})"
    if form == 1:
        op = draw(st.sampled_from(["&&", "||"]))
        return f"({draw(bool_exprs(depth - 1, lets))} {op} {draw(bool_exprs(depth - 1, lets))})"
    if form == 2:
        return f"!{draw(bool_exprs(depth - 1, lets))}"
    duration = draw(st.sampled_from(["0", "100", "w", "w", "150", "1e12"]))
    return f"debounce({draw(bool_exprs(depth - 1, lets))}, {duration})"


@st.composite
def temporal_lets(draw: st.DrawFn) -> str:
    op = draw(st.sampled_from(["average", "delay", "debounce"]))
    duration = draw(
        st.sampled_from(["0", "150", "w", "w * 2", "-100", "w", "150", "w / (h - 1)", "1e300"])
    )
    return f"{op}(x, {duration})"


@st.composite
def statements(draw: st.DrawFn, depth: int = 2) -> str:
    form = draw(st.integers(0, 4 if depth > 0 else 3))
    if form == 0:
        return f"o({draw(number_exprs())});"
    if form == 1:
        return f"v = {draw(number_exprs())};"
    if form == 2:
        return f'return "{draw(st.sampled_from(["a", "b", "c"]))}";'
    if form == 3:
        return f"q({draw(bool_exprs())});"
    then = " ".join(draw(st.lists(statements(depth - 1), max_size=3)))
    orelse = " ".join(draw(st.lists(statements(depth - 1), max_size=2)))
    return f"if ({draw(bool_exprs())}) {{ {then} }} else {{ {orelse} }}"


@st.composite
def programs(draw: st.DrawFn) -> str:
    holes = draw(
        st.sampled_from(
            [
                "hole h ~ uniform(0, 2, step=1);\nhole w ~ uniform(0, 300, step=100);\n",
                "hole h ~ categorical(1, 2, 3);\nhole w ~ normal(100, 50, 0, 200, bins=3);\n",
                "hole h ~ uniform(-1, 1, bins=3) = 0;\nhole w ~ categorical(0: 0.2, 100: 0.8);\n",
            ]
        )
    )
    holes += draw(st.sampled_from(["hole b ~ bernoulli(0.5);\n", "hole b ~ bernoulli(1) = true;\n"]))
    lets = f"let y = {draw(temporal_lets())};\nlet p = {draw(bool_exprs(2, lets=False))};\n"
    lets += f"let k = {draw(number_exprs(2, lets=False))};\n"
    body = " ".join(draw(st.lists(statements(), min_size=1, max_size=5)))
    return (
        'tick 100;\nstates "a", "b", "c";\ninput x: number;\ninput go: event;\n'
        "output o: number;\noutput q: bool;\nconst l = [1, 2, 3];\nvar v = 0;\nvar i = 1;\n"
        + holes
        + lets
        + f"transition {{ {body} }}\n"
    )


@fuzz(300)
@given(programs(), st.integers(0, 2**31))
def test_a_generated_program_compiles_or_is_one_user_error_and_runs_like_the_engine(
    source: str, seed: int
) -> None:
    _check(source, seed)


def test_the_program_generator_mostly_makes_programs_that_compile() -> None:
    # the generator is only useful if most of its programs get past the checker
    # (an ill-typed `l[...]` read in a let, say, would make them all fail)
    compiled = 0

    @fuzz(60)
    @given(programs())
    def count(source: str) -> None:
        nonlocal compiled
        compiled += _compile(source) is not None

    count()
    assert compiled >= 30
