"""The language compliance corpus: sketches with expected traces or expected errors.

Each ``tests/corpus/*.json`` file is one topic, ``{"description", "cases": [...]}``;
a case has a ``name`` and a ``source`` (a string or a list of lines, compiled as
``case.sks``) and exactly one of these expectations:

- ``error``: the whole message of the syntax error or checker errors raised by
  ``compile_source`` (``case.sks:LINE:COL: error: ...``, source line, caret);
- ``states`` (and optionally ``outputs`` ``[[tick, output, value], ...]`` and
  ``init_outputs`` ``[[output, value], ...]``): the state after every tick of a
  run on ``inputs`` (``{input: [value per tick]}``; an input left out is 0 or
  false on every one of ``ticks`` ticks) under ``holes`` (overrides of the
  initial values);
- ``runtime_error``: the message of the :class:`SketchRuntimeError` of that run;
- ``holes_expected``: ``{hole: {"grid": [...], "prior": [...], "init": v}}``.

Non-finite numbers are written as strings (``"nan"``, ``"inf"``, ``"-inf"``,
``"-0"``) wherever a number input or output is expected; number outputs are
compared bit for bit up to NaN (so the sign of zero counts). The format follows
jmespath's compliance tests: the data says what the language does, this file
only runs it.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pytest

from sortsketch.engine.grid import HoleGrid
from sortsketch.engine.interpreter import run_trace
from sortsketch.engine.vectorized import VectorizedEngine
from sortsketch.errors import SketchRuntimeError, SortsketchError
from sortsketch.language import Program, compile_source

# the corpus's kernels (the compiled-kernel test) stay out of the user's cache
os.environ.setdefault("SORTSKETCH_CACHE", tempfile.mkdtemp(prefix="sortsketch-test-cache-"))

CORPUS = Path(__file__).parent / "corpus"
FILENAME = "case.sks"


def corpus_cases() -> list[Any]:
    """Every case of every topic file, as pytest params with ``topic/name`` ids."""
    params = []
    for path in sorted(CORPUS.glob("*.json")):
        topic = json.loads(path.read_text(encoding="utf-8"))
        for case in topic["cases"]:
            params.append(pytest.param(case, id=f"{path.stem}/{case['name']}"))
    return params


def source_of(case: dict[str, Any]) -> str:
    """The case's sketch text: a string, or lines joined with newlines."""
    source = case["source"]
    return source if isinstance(source, str) else "\n".join(source) + "\n"


def number(value: Any) -> float:
    """A corpus number: a JSON number or one of the strings nan, inf, -inf, -0."""
    if isinstance(value, str):
        return float(value)
    assert not isinstance(value, bool), value
    return float(value)


def decode(value: Any, kind: str) -> Any:
    """A corpus value of type ``kind`` (number, bool, event, string) as a runtime value."""
    if kind == "number":
        return number(value)
    if kind in ("bool", "event"):
        assert isinstance(value, bool) or value in (0, 1), value
        return bool(value)
    assert isinstance(value, str), value
    return value


def same_value(got: Any, want: Any) -> bool:
    """Equality of runtime values where NaN equals NaN and the sign of zero counts."""
    if isinstance(want, float) and not isinstance(got, bool):
        if not isinstance(got, float):
            return False
        if math.isnan(want):
            return math.isnan(got)
        return got == want and math.copysign(1, got) == math.copysign(1, want)
    return type(got) is type(want) and got == want


def run_case(program: Program, case: dict[str, Any]) -> Any:
    """Run the case's inputs through the scalar interpreter."""
    inputs, n_ticks = inputs_of(program, case)
    return run_trace(program, inputs, n_ticks, case_holes(program, case))


def case_holes(program: Program, case: dict[str, Any]) -> dict[str, Any]:
    """The case's hole overrides as runtime values."""
    return {name: _hole_value(program, name, v) for name, v in case.get("holes", {}).items()}


def inputs_of(program: Program, case: dict[str, Any]) -> tuple[dict[str, np.ndarray], int]:
    """The case's inputs as arrays of shape ``(n_ticks,)``, and ``n_ticks``."""
    raw = case.get("inputs", {})
    assert set(raw) <= set(program.inputs), "the case gives a value for an undeclared input"
    lengths = {len(v) for v in raw.values()} | ({case["ticks"]} if "ticks" in case else set())
    assert len(lengths) == 1, "every input needs one value per tick"
    n_ticks = lengths.pop()
    inputs = {
        name: np.array(
            [decode(v, kind) for v in raw.get(name, [0] * n_ticks)],
            dtype=np.float64 if kind == "number" else bool,
        )
        for name, kind in program.inputs.items()
    }
    return inputs, n_ticks


def _hole_value(program: Program, name: str, value: Any) -> Any:
    return number(value) if program.hole(name).type == "number" else value


@pytest.mark.parametrize("case", corpus_cases())
def test_corpus_case(case: dict[str, Any]) -> None:
    source = source_of(case)
    if "error" in case:
        with pytest.raises(SortsketchError) as info:
            compile_source(source, FILENAME)
        assert str(info.value) == case["error"]
        return
    program = compile_source(source, FILENAME)
    if "holes_expected" in case:
        for name, want in case["holes_expected"].items():
            hole = program.hole(name)
            kind = hole.type
            assert [decode(v, kind) for v in want["grid"]] == list(hole.grid)
            np.testing.assert_allclose(hole.prior, want["prior"], rtol=1e-12, atol=1e-15)
            assert same_value(hole.init, decode(want["init"], kind))
    if "runtime_error" in case:
        with pytest.raises(SketchRuntimeError) as runtime:
            run_case(program, case)
        assert str(runtime.value) == case["runtime_error"]
        return
    if "states" not in case:
        assert "holes_expected" in case, "a case must expect something"
        return
    result = run_case(program, case)
    assert result.states == case["states"]
    if "outputs" in case:
        want_outputs = [
            (t, name, decode(v, program.outputs[name])) for t, name, v in case["outputs"]
        ]
        assert len(result.outputs) == len(want_outputs), result.outputs
        for got, want in zip(result.outputs, want_outputs, strict=True):
            assert got[:2] == want[:2], (got, want)
            assert same_value(got[2], want[2]), (got, want)
    if "init_outputs" in case:
        want_init = [(name, decode(v, program.outputs[name])) for name, v in case["init_outputs"]]
        assert list(result.init_outputs) == want_init


def test_corpus_has_every_topic() -> None:
    topics = sorted(p.stem for p in CORPUS.glob("*.json"))
    assert topics == [
        "arithmetic",
        "declarations",
        "distributions",
        "holes",
        "hostile",
        "names_types",
        "statements",
        "syntax",
        "temporal",
    ]


def test_corpus_case_names_are_unique_within_a_topic() -> None:
    for path in CORPUS.glob("*.json"):
        names = [c["name"] for c in json.loads(path.read_text(encoding="utf-8"))["cases"]]
        assert len(names) == len(set(names)), path.name


# The same cases through the vectorized engine ------------------------------------

GRID_VALUES_PER_HOLE = 3
"""Values of each hole's grid kept (first, middle, last), besides the case's own."""

MAX_CASE_POINTS = 512


def case_grid(program: Program, case: dict[str, Any]) -> HoleGrid:
    """A grid of the case's holes: a few values of each hole's grid, and the case's values.

    Holes past the first few keep only the case's (or the initial) value, so
    the grid stays under :data:`MAX_CASE_POINTS` points.
    """
    bound = program.bind(case_holes(program, case))
    values: list[tuple[Any, ...]] = []
    size = 1
    for hole in program.holes:
        grid = hole.grid
        if len(grid) > GRID_VALUES_PER_HOLE:
            grid = (grid[0], grid[len(grid) // 2], grid[-1])
        chosen = tuple(dict.fromkeys((bound[hole.name], *grid)))  # the case's value first
        if size * len(chosen) > MAX_CASE_POINTS:
            chosen = (bound[hole.name],)
        size *= len(chosen)
        values.append(chosen)
    return HoleGrid(tuple(h.name for h in program.holes), tuple(values))


def interpreted(
    program: Program, inputs: dict[str, np.ndarray], n_ticks: int, holes: dict[str, Any]
) -> list[str] | str:
    """The interpreter's states at one grid point, or its runtime error's message."""
    try:
        return run_trace(program, inputs, n_ticks, holes).states
    except SketchRuntimeError as e:
        return str(e)


def runnable_cases() -> list[Any]:
    """The corpus cases that run (they expect states or a runtime error)."""
    return [
        p for p in corpus_cases() if {"states", "runtime_error"} & set(p.values[0])
    ]


def grid_cases() -> list[Any]:
    """The runnable cases with holes: their grids have more than the case's own point."""
    return [p for p in runnable_cases() if compile_source(source_of(p.values[0]), FILENAME).holes]


@pytest.mark.parametrize("case", runnable_cases())
def test_corpus_case_on_the_vectorized_engine_matches_the_interpreter_at_every_point(
    case: dict[str, Any],
) -> None:
    check_on_engine(case, "numpy")


@pytest.mark.parametrize("case", grid_cases())
def test_corpus_case_with_holes_on_the_compiled_kernel_matches_the_interpreter(
    case: dict[str, Any],
) -> None:
    check_on_engine(case, "numba")


def check_on_engine(case: dict[str, Any], fsm: Literal["numpy", "numba"]) -> None:
    """The case on :func:`case_grid` through the vectorized engine with ``fsm``, point by
    point against the interpreter (runtime errors too)."""
    program = compile_source(source_of(case), FILENAME)
    inputs, n_ticks = inputs_of(program, case)
    grid = case_grid(program, case)
    want = [interpreted(program, inputs, n_ticks, grid.point(i)) for i in range(grid.size)]
    # the case's own point comes first in the grid: it gives the case's expectation
    assert want[0] == case.get("states", case.get("runtime_error"))
    engine = VectorizedEngine(program, grid, fsm=fsm)
    errors = {w for w in want if isinstance(w, str)}
    if errors:
        # the engine raises the interpreter's own error, for one of the points that fail
        with pytest.raises(SketchRuntimeError) as info:
            engine.run(inputs, n_ticks)
        assert str(info.value) in errors
        return
    run = engine.run(inputs, n_ticks)
    for i, states in enumerate(want):
        assert run.states_of(i) == states, grid.point(i)
