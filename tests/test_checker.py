"""The checker: what a checked Program holds, and how errors are collected.

Every checker error message, in full, is pinned in the compliance corpus
(``tests/corpus/declarations.json``, ``names_types.json``, ``temporal.json``,
``distributions.json``); here are the tables the engines read (states, vars,
inputs, lets with their dependencies, temporal operators in evaluation order,
expression types) and the shape of a failed check.
"""

from __future__ import annotations

import pytest

from sortsketch.errors import SketchError, SketchErrors, Span
from sortsketch.language import ast, compile_source
from sortsketch.language.program import ListType

SOURCE = """\
program demo;
tick 50;
const names = ["x", "y"];
const limit = 3;
states "idle", "busy";
var count = 0;
var label = "none";
input level: number;
input pressed: bool;
input tap: event;
output say: string;
feedback tap: next;
hole threshold ~ uniform(0, 10, step=1) = 5;
hole window ~ categorical(100: 1, 300: 3);
let loud = level > threshold;
let held = debounce(pressed, window);
let smooth = average(level, 200);
let slow = delay(smooth, window + 100);
let busy = curState == "busy";
let many = count > limit;
transition {
  if (loud && held) { count = count + 1; say(names[0]); return "busy"; }
}
"""


def test_the_program_holds_the_declarations_resolved() -> None:
    p = compile_source(SOURCE, "demo.sks")
    assert (p.name, p.filename, p.tick_ms) == ("demo", "demo.sks", 50.0)
    assert p.states == ("idle", "busy")
    assert p.consts == {"names": ("x", "y"), "limit": 3.0}
    assert p.vars == {"count": ("number", 0.0), "label": ("string", "none")}
    assert p.inputs == {"level": "number", "pressed": "bool", "tap": "event"}
    assert p.outputs == {"say": "string"}
    assert p.feedback == (("tap", "next"),)
    assert [h.name for h in p.holes] == ["threshold", "window"]
    assert p.initial_holes() == {"threshold": 5.0, "window": 300.0}
    assert p.grid_size == 11 * 2
    assert len(p.content_hash) == 64


def test_program_name_and_tick_have_defaults() -> None:
    p = compile_source('states "a";\ntransition {}\n')
    assert (p.name, p.tick_ms) == ("sketch", 100.0)
    assert p.holes == () and p.grid_size == 1


def test_lets_record_their_holes_and_whether_they_are_dynamic() -> None:
    p = compile_source(SOURCE)
    deps = {n: (sorted(i.holes), i.dynamic, i.type) for n, i in p.lets.items()}
    assert deps == {
        "loud": (["threshold"], False, "bool"),
        "held": (["window"], False, "bool"),
        "smooth": ([], False, "number"),
        "slow": (["window"], False, "number"),
        "busy": ([], True, "bool"),
        "many": ([], True, "bool"),
    }
    assert list(p.let_order) == ["loud", "held", "smooth", "slow", "busy", "many"]


def test_temporal_operators_are_listed_after_the_ones_their_argument_uses() -> None:
    p = compile_source(
        'states "a";\ninput x: number;\nhole h ~ uniform(0, 500, step=100);\n'
        "let outer = delay(inner, h);\nlet inner = average(debounce(x, 100), 200);\n"
        "transition {}\n"
    )
    assert [(t.index, t.op) for t in p.temporal] == [(0, "debounce"), (1, "average"), (2, "delay")]
    assert [sorted(t.holes) for t in p.temporal] == [[], [], ["h"]]
    assert {p.temporal_index[ast.node_key(t.call)] for t in p.temporal} == {0, 1, 2}
    assert [t.arg_type for t in p.temporal] == ["number", "number", "number"]


def test_a_temporal_call_used_only_in_a_statement_is_still_listed() -> None:
    p = compile_source(
        'states "a";\ninput e: event;\noutput o: bool;\ntransition { o(debounce(e, 300)); }\n'
    )
    (op,) = p.temporal
    assert op.op == "debounce" and op.arg_type == "bool"


def test_every_expression_has_a_type() -> None:
    p = compile_source(SOURCE)
    (stmt,) = p.transition
    assert isinstance(stmt, ast.If)
    assert p.type_of(stmt.cond) == "bool"
    emit = stmt.then[1]
    assert isinstance(emit, ast.Emit) and isinstance(emit.expr, ast.Index)
    assert p.type_of(emit.expr) == "string"
    assert p.type_of(emit.expr.target) == ListType("string")


def test_errors_are_all_reported_in_source_order() -> None:
    source = (
        'transition { o(1); return "z"; }\n'  # line 1: undeclared output, state
        'states "a";\n'
        "var v = 0;\n"
        "var v = true;\n"  # line 4: duplicate
        "let l = abs(true);\n"  # line 5: type
    )
    with pytest.raises(SketchErrors) as info:
        compile_source(source, "many.sks")
    errors = info.value.errors
    assert [(e.span.line, e.span.column) for e in errors] == [(1, 14), (1, 27), (4, 5), (5, 13)]
    assert all(isinstance(e, SketchError) and e.filename == "many.sks" for e in errors)
    assert [e.message for e in errors] == [
        "call to undeclared output 'o'",
        'return of undeclared state "z"',
        "duplicate declaration of 'v' (first declared as var at 3:5)",
        "the argument of 'abs' must be a number, not a bool",
    ]
    assert str(info.value) == "\n".join(str(e) for e in errors)


def test_a_checker_error_renders_file_line_column_source_and_caret() -> None:
    error = SketchError("bad thing", Span(2, 5), "f.sks", "line one\nline two\n")
    assert str(error) == "f.sks:2:5: error: bad thing\nline two\n    ^"
    assert str(SketchError("no source", Span(9, 1), "f.sks", "")) == "f.sks:9:1: error: no source"


def test_a_let_is_not_static_even_when_its_value_is() -> None:
    # the spec: durations are literals, consts and holes; a let is a signal
    with pytest.raises(SketchErrors, match="the duration of 'delay' must be static"):
        compile_source(
            'states "a";\ninput x: number;\nlet k = 100;\nlet d = delay(x, k);\ntransition {}\n'
        )


def test_a_static_duration_may_compute_with_consts_and_holes() -> None:
    p = compile_source(
        'states "a";\ninput x: number;\nconst w = [100, 200];\nhole h ~ bernoulli(0.5);\n'
        "let d = delay(x, h ? w[1] * 2 : -w[0] + 300);\ntransition {}\n"
    )
    assert sorted(p.temporal[0].holes) == ["h"]
