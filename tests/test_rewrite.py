"""The rewrites: debounced comparisons against constants become window bounds (engine);
repaired hole values written into the source (language, for ``sortsketch apply``)."""

from __future__ import annotations

import pytest

from sortsketch.engine.rewrite import with_window_bounds
from sortsketch.language import Program, ast, compile_source
from sortsketch.language.checker import retype
from sortsketch.language.rewrite import with_hole_values

HEAD = (
    'program p; tick 100; states "a", "b"; input x: number; input y: number;\n'
    "hole c ~ uniform(0, 4, step=1); hole d ~ uniform(0, 500, step=100);\n"
)


def let_expr(body: str) -> ast.Expr:
    program = compile_source(HEAD + f"let s = {body};\ntransition {{ }}", "p.sks")
    return with_window_bounds(program).lets["s"].expr


def test_below_a_constant_for_a_while_becomes_the_window_maximum_below_it():
    e = let_expr("debounce(x < c + 1, d)")
    assert isinstance(e, ast.Binary) and e.op == "<"
    assert isinstance(e.left, ast.Unary) and e.left.op == "-"
    inner = e.left.operand
    assert isinstance(inner, ast.Call) and inner.func == "debounce"
    assert isinstance(inner.args[0], ast.Unary) and inner.args[0].operand == ast.Name(
        inner.args[0].operand.span, "x"
    )


def test_above_a_constant_becomes_the_window_minimum_and_a_constant_on_the_left_flips():
    e = let_expr("debounce(c >= x, d)")
    assert isinstance(e, ast.Binary) and e.op == "<="
    assert isinstance(e.left, ast.Unary)  # the window maximum of x, compared below c
    e = let_expr("debounce(x > c, d)")
    assert isinstance(e, ast.Binary) and e.op == ">"
    assert isinstance(e.left, ast.Call) and e.left.func == "debounce"


def test_equalities_and_two_varying_sides_are_left_alone():
    for body in ("debounce(x == c, d)", "debounce(x < y, d)", "debounce(c < 2, d)"):
        e = let_expr(body)
        assert isinstance(e, ast.Call) and e.func == "debounce", body


def all_nodes(program: Program) -> list[ast.Expr]:
    roots = [info.expr for info in program.lets.values()]
    roots += ast.stmt_exprs(program.init) + ast.stmt_exprs(program.transition)
    return [node for root in roots for node in ast.subexprs(root)]


def test_synthetic_nodes_never_share_a_key_with_the_source():
    program = compile_source(
        HEAD + "let s = debounce(x < c, d) && debounce(-y > c, d) && debounce(-x < -c, d);\n"
        'transition { if (debounce(debounce(x, d) <= c, d)) { return "b"; } }',
        "p.sks",
    )
    rewritten = with_window_bounds(program)
    keys = [ast.node_key(e) for e in all_nodes(rewritten)]
    assert len(keys) == len(set(keys))
    assert all(start >= 0 for start, _, _ in keys)  # real spans, no made-up positions


def test_the_rewritten_program_is_checked_every_node_typed_its_operators_its_own():
    program = compile_source(
        HEAD + "let s = debounce(x < c + 1, d) || debounce(x > c, d);\n"
        'transition { if (s && debounce(y >= 2, d)) { return "b"; } }',
        "p.sks",
    )
    rewritten = with_window_bounds(program)
    nodes = all_nodes(rewritten)
    assert {ast.node_key(e) for e in nodes} <= set(rewritten.types)  # no type to guess
    s = rewritten.lets["s"].expr
    assert rewritten.type_of(s) == "bool"
    assert isinstance(s, ast.Binary) and isinstance(s.left, ast.Binary)
    bound = s.left.left
    assert rewritten.type_of(bound) == "number" and rewritten.type_of(s.left) == "bool"
    # each made node spans the source it stands for
    assert ast.source_text(s.left, rewritten.source) == "debounce(x < c + 1, d)"
    assert ast.source_text(bound, rewritten.source) == "debounce(x < c + 1, d)"
    assert isinstance(bound, ast.Unary) and isinstance(bound.operand, ast.Call)
    negated = bound.operand.args[0]
    assert ast.source_text(negated, rewritten.source) == "x < c + 1"
    assert ast.caret(s.left) == ast.caret(program.lets["s"].expr.left.args[0])  # its operator
    # the temporal operators are the ones the rewritten program runs
    calls = [e for e in nodes if isinstance(e, ast.Call) and e.func == "debounce"]
    assert len(calls) == len(rewritten.temporal) == 3
    assert {ast.node_key(c) for c in calls} == set(rewritten.temporal_index)
    assert all(t.arg_type == "number" for t in rewritten.temporal[:2])
    assert rewritten.lets["s"].holes == program.lets["s"].holes == frozenset({"c", "d"})


def test_a_program_with_nothing_to_rewrite_is_returned_as_it_is():
    program = compile_source(HEAD + "let s = debounce(x < y, d);\ntransition { }", "p.sks")
    assert with_window_bounds(program) is program


def test_a_rewrite_that_breaks_a_rule_is_a_bug_not_a_program():
    program = compile_source(HEAD + "let s = x < c;\ntransition { }", "p.sks")
    bad = ast.Binary(program.lets["s"].expr.span, "&&", ast.Name(program.lets["s"].expr.span, "x"),
                     program.lets["s"].expr)
    with pytest.raises(AssertionError, match="a rewrite broke p.sks"):
        retype(program, {"s": bad}, program.init, program.transition)


def test_hole_values_are_written_past_comments_and_strings_that_hold_semicolons() -> None:
    source = (
        'states "a";\n'
        'hole h ~ uniform(0, 10, step=1) /* ; */ // ;\n'
        "  = 2;\n"
        'hole s ~ categorical("x;", "y") /* ";" */ = "y";\n'
        "hole g ~ uniform(0, 10, step=1);\n"
        "transition { }\n"
    )
    program = compile_source(source, "p.sks")
    rewritten = with_hole_values(program, {"h": 7.0, "s": "x;", "g": 2.5})
    assert rewritten.splitlines()[1:4] == [
        "hole h ~ uniform(0, 10, step=1) = 7;",
        'hole s ~ categorical("x;", "y") = "x;";',
        "hole g ~ uniform(0, 10, step=1) = 2.5;",
    ]
    again = compile_source(rewritten, "p.sks")  # the reader of the writer
    assert again.initial_holes() == {"h": 7.0, "s": "x;", "g": 2.5}
