"""The rewrites: debounced comparisons against constants become window bounds (engine);
repaired hole values written into the source (language, for ``sortsketch apply``)."""

from __future__ import annotations

from sortsketch.engine.rewrite import with_window_bounds
from sortsketch.language import ast, compile_source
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


def test_synthetic_nodes_never_share_a_key_with_the_source():
    program = compile_source(
        HEAD + "let s = debounce(x < c, d) && debounce(y > c, d);\ntransition { }", "p.sks"
    )
    rewritten = with_window_bounds(program)
    keys: list[ast.NodeKey] = []

    def walk(e: ast.Expr) -> None:
        keys.append(ast.node_key(e))
        for child in (
            getattr(e, "operand", None),
            getattr(e, "left", None),
            getattr(e, "right", None),
            *getattr(e, "args", ()),
        ):
            if isinstance(child, ast.Expr):
                walk(child)

    walk(rewritten.lets["s"].expr)
    assert len(keys) == len(set(keys))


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
