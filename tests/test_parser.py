"""The parser: source text to the typed AST, construct by construct.

Whole syntax-error messages are pinned in ``tests/corpus/syntax.json``; here
each construct's AST shape, precedence, associativity and source spans.
"""

from __future__ import annotations

import pytest

from sortsketch.errors import SketchError, SortsketchError, Span
from sortsketch.language import ast
from sortsketch.language.parser import parse

HEAD = 'states "a";\n'


def decls(source: str) -> tuple[ast.Decl, ...]:
    return parse(source, "p.sks").decls


def let_expr(expr: str) -> ast.Expr:
    """The AST of ``expr`` as the only let of a sketch."""
    (decl,) = decls(f"let e = {expr};")
    assert isinstance(decl, ast.LetDecl)
    return decl.expr


def show(e: ast.Expr) -> str:
    """A fully parenthesized rendering of an expression, to pin its shape."""
    if isinstance(e, ast.Number):
        return f"{e.value:g}"
    if isinstance(e, ast.String):
        return repr(e.value)
    if isinstance(e, ast.Bool):
        return "true" if e.value else "false"
    if isinstance(e, ast.Name):
        return e.id
    if isinstance(e, ast.Unary):
        return f"({e.op}{show(e.operand)})"
    if isinstance(e, ast.Binary):
        return f"({show(e.left)} {e.op} {show(e.right)})"
    if isinstance(e, ast.Ternary):
        return f"({show(e.cond)} ? {show(e.then)} : {show(e.orelse)})"
    if isinstance(e, ast.Index):
        return f"{show(e.target)}[{show(e.index)}]"
    assert isinstance(e, ast.Call)
    return f"{e.func}({', '.join(show(a) for a in e.args)})"


@pytest.mark.parametrize(
    ("source", "shape"),
    [
        ("a || b && c", "(a || (b && c))"),
        ("a && b || c", "((a && b) || c)"),
        ("a == b < c", "(a == (b < c))"),
        ("a != b == c", "((a != b) == c)"),
        ("a < b + c", "(a < (b + c))"),
        ("a + b * c", "(a + (b * c))"),
        ("a - b - c", "((a - b) - c)"),
        ("a / b % c", "((a / b) % c)"),
        ("-a * b", "((-a) * b)"),
        ("!a && b", "((!a) && b)"),
        ("- -a", "(-(-a))"),
        ("!!a", "(!(!a))"),
        ("a - -b", "(a - (-b))"),
        ("-L[0]", "(-L[0])"),
        ("L[i][j]", "L[i][j]"),
        ("(a + b) * c", "((a + b) * c)"),
        ("a ? b : c ? d : e", "(a ? b : (c ? d : e))"),
        ("a ? b ? c : d : e", "(a ? (b ? c : d) : e)"),
        ("a || b ? c + 1 : d", "((a || b) ? (c + 1) : d)"),
        ("min(a, b + 1)", "min(a, (b + 1))"),
        ("abs(-a)", "abs((-a))"),
        ("delay(average(x, 100), 200)", "delay(average(x, 100), 200)"),
        ('curState == "a"', "(curState == 'a')"),
        ("true && false", "(true && false)"),
    ],
)
def test_precedence_and_associativity(source: str, shape: str) -> None:
    assert show(let_expr(source)) == shape


@pytest.mark.parametrize(
    ("text", "value"),
    [("3", 3.0), ("0.25", 0.25), ("1e3", 1000.0), ("2.5E-1", 0.25), (".5", 0.5), ("7.", 7.0)],
)
def test_numbers_are_float64(text: str, value: float) -> None:
    e = let_expr(text)
    assert isinstance(e, ast.Number) and e.value == value and isinstance(e.value, float)


@pytest.mark.parametrize(
    ("text", "value"),
    [
        (r'"plain"', "plain"),
        (r'"say \"hi\""', 'say "hi"'),
        (r'"a\\b\/c"', "a\\b/c"),
        (r'"\n\t"', "\n\t"),
        (r'"\u00e9t\u00E9"', "été"),
        ('"été"', "été"),
    ],
)
def test_strings_are_json_strings(text: str, value: str) -> None:
    e = let_expr(text)
    assert isinstance(e, ast.String) and e.value == value


def test_comments_are_ignored_anywhere() -> None:
    source = (
        "// leading\n"
        "program /* inline */ p; // trailing\n"
        "/* multi\n   line */ tick 50;\n"
        'states "a" /* between */, "b";\n'
        "transition { /* empty */ }\n"
    )
    kinds = [type(d).__name__ for d in decls(source)]
    assert kinds == ["ProgramDecl", "TickDecl", "StatesDecl", "BlockDecl"]


def test_every_declaration_form() -> None:
    source = (
        "program demo;\n"
        "tick 50;\n"
        "const k = -2;\n"
        'const names = ["x", "y"];\n'
        'states "s1", "s2";\n'
        "var v = true;\n"
        "input x: number;\n"
        "output o: string;\n"
        "feedback x: back;\n"
        "hole h ~ uniform(0, 1, step=0.5) = 0.5;\n"
        "hole c ~ categorical(1: 2, 3: 4);\n"
        "let l = x + 1;\n"
        "m = l * 2;\n"
        "init { }\n"
        "transition { }\n"
    )
    d = decls(source)
    assert isinstance(d[0], ast.ProgramDecl) and d[0].name == "demo"
    assert ast.caret(d[0]) == Span(1, 9)  # messages point at the name
    assert d[0].span == Span(1, 1, 1, 14, 0, 13)  # the declaration, 'program' to ';'
    assert isinstance(d[1], ast.TickDecl) and (d[1].ms, d[1].ms_span.point) == (50.0, Span(2, 6))
    assert isinstance(d[2], ast.ConstDecl) and d[2].value.value == -2.0
    assert isinstance(d[3], ast.ConstDecl) and d[3].value.value == ("x", "y")
    assert isinstance(d[4], ast.StatesDecl)
    assert [s for s, _ in d[4].states] == ["s1", "s2"]
    assert d[4].states[1][1].point == Span(5, 14)
    assert isinstance(d[5], ast.VarDecl) and d[5].init.value is True
    for decl, kind, name_at, kind_at in [
        (d[6], ast.InputDecl, Span(7, 7), Span(7, 10)),
        (d[7], ast.OutputDecl, Span(8, 8), Span(8, 11)),
        (d[8], ast.FeedbackDecl, Span(9, 10), Span(9, 13)),
    ]:
        assert isinstance(decl, kind)
        assert (ast.caret(decl), decl.kind_span.point) == (name_at, kind_at)
    assert [ast.source_text(x, source) for x in d[6:9]] == [
        "input x: number;",
        "output o: string;",
        "feedback x: back;",
    ]
    hole = d[9]
    assert isinstance(hole, ast.HoleDecl) and hole.name == "h"
    assert hole.dist.kind == "uniform"
    assert [(a.value.value, a.keyword) for a in hole.dist.args] == [
        (0.0, None),
        (1.0, None),
        (0.5, "step"),
    ]
    assert hole.init is not None and hole.init.value == 0.5
    assert ast.source_text(hole, source) == "hole h ~ uniform(0, 1, step=0.5) = 0.5;"
    assert ast.source_text(hole.dist, source) == "uniform(0, 1, step=0.5)"
    assert [ast.source_text(a, source) for a in hole.dist.args] == ["0", "1", "step=0.5"]
    weighted = d[10]
    assert isinstance(weighted, ast.HoleDecl) and weighted.init is None
    assert [(a.value.value, a.weight.value if a.weight else None) for a in weighted.dist.args] == [
        (1.0, 2.0),
        (3.0, 4.0),
    ]
    assert isinstance(d[11], ast.LetDecl) and d[11].name == "l"
    assert isinstance(d[12], ast.LetDecl) and d[12].name == "m"  # NAME = EXPR at top level
    assert [b.keyword for b in d[13:] if isinstance(b, ast.BlockDecl)] == ["init", "transition"]


def test_a_const_name_as_a_literal_is_kept_for_the_checker() -> None:
    (decl,) = decls("var v = start;")
    assert isinstance(decl, ast.VarDecl)
    assert decl.init == ast.Literal(Span(1, 9, 1, 14, 8, 13), None, const_name="start")


def test_signed_literals_in_declarations() -> None:
    d = decls("const a = -1.5; const b = +2; hole h ~ uniform(-10, -5, step=1) = -7;")
    assert isinstance(d[0], ast.ConstDecl) and d[0].value.value == -1.5
    assert isinstance(d[1], ast.ConstDecl) and d[1].value.value == 2.0
    hole = d[2]
    assert isinstance(hole, ast.HoleDecl)
    assert [a.value.value for a in hole.dist.args[:2]] == [-10.0, -5.0]
    assert hole.init is not None and hole.init.value == -7.0


def test_statements() -> None:
    source = HEAD + (
        "transition {\n"
        "  v = 1;\n"
        '  say("hi");\n'
        '  if (a) { return "x"; } else if (b) { v = 2; } else { v = 3; }\n'
        "  if (c) { }\n"
        "}\n"
    )
    block = decls(source)[1]
    assert isinstance(block, ast.BlockDecl) and block.keyword == "transition"
    assign, emit, chain, lone = block.body
    assert isinstance(assign, ast.Assign) and assign.name == "v"
    assert assign.span.point == Span(3, 3) and ast.source_text(assign, source) == "v = 1;"
    assert isinstance(emit, ast.Emit) and emit.output == "say"
    assert isinstance(emit.expr, ast.String) and emit.expr.value == "hi"
    assert isinstance(chain, ast.If)
    assert isinstance(chain.then[0], ast.Return) and chain.then[0].state == "x"
    assert chain.then[0].state_span.point == Span(5, 19)
    assert ast.caret(chain.then[0]) == Span(5, 19)  # messages about a return: its state
    assert ast.source_text(chain.then[0], source) == 'return "x";'
    assert ast.source_text(chain, source) == (
        'if (a) { return "x"; } else if (b) { v = 2; } else { v = 3; }'
    )
    (inner,) = chain.orelse  # else if is an If nested in the else branch
    assert ast.source_text(inner, source) == "if (b) { v = 2; } else { v = 3; }"
    assert isinstance(inner, ast.If) and show(inner.cond) == "b"
    assert isinstance(inner.orelse[0], ast.Assign)
    assert isinstance(lone, ast.If) and lone.then == () and lone.orelse == ()


def test_messages_point_at_operators_and_names() -> None:
    e = let_expr("a +\n  b * c")
    assert isinstance(e, ast.Binary) and ast.caret(e) == Span(1, 11)
    assert isinstance(e.right, ast.Binary) and ast.caret(e.right) == Span(2, 5)
    assert ast.caret(e.right.left) == Span(2, 3)
    call = let_expr("   min(a, b)")
    assert isinstance(call, ast.Call) and call.func_span.point == Span(1, 12)
    assert ast.caret(call) == Span(1, 12)
    ternary, index = let_expr("a ? b : c"), let_expr("xs[i]")
    assert ast.caret(ternary) == Span(1, 11) and ast.caret(index) == Span(1, 11)


@pytest.mark.parametrize(
    "expr",
    [
        "a +\n  b * c",
        "(a + b) * c",
        "a * (b + c)",
        "((a)) && (b)",
        "-x - -(y)",
        "f(a, (b))",
        "xs[(i) + 1]",
        "(c) ? d : (e ? f : g)",
        "!(a || b)",
        '"s" == curState',
    ],
)
def test_every_node_spans_its_own_text_parentheses_of_an_operand_in_its_parent(
    expr: str,
) -> None:
    source = f"let e = {expr};"
    (decl,) = decls(source)
    assert isinstance(decl, ast.LetDecl)
    assert ast.source_text(decl, source) == source
    assert ast.source_text(decl.expr, source) == expr
    for node in ast.subexprs(decl.expr):
        text = ast.source_text(node, source)
        assert text.count("(") == text.count(")"), (node, text)  # no operand cut in half
        assert not text.startswith(" ") and not text.endswith(" ")
        for child in ast.children(node):
            inner = child.span
            assert node.span.start_pos <= inner.start_pos < inner.end_pos <= node.span.end_pos


def test_a_binary_node_spans_from_its_left_operand_to_its_right_one() -> None:
    source = "let e = (a + b) * c - d;"
    (decl,) = decls(source)
    assert isinstance(decl, ast.LetDecl) and isinstance(decl.expr, ast.Binary)
    outer = decl.expr
    assert ast.source_text(outer, source) == "(a + b) * c - d"
    assert isinstance(outer.left, ast.Binary)
    assert ast.source_text(outer.left, source) == "(a + b) * c"
    assert ast.source_text(outer.left.left, source) == "a + b"  # its own text, no parentheses
    assert outer.span == Span(1, 9, 1, 24, 8, 23)


def test_node_keys_tell_nodes_apart_by_extent_and_kind() -> None:
    e = let_expr("delay(x, 1) + delay(x, 1)")
    assert isinstance(e, ast.Binary)
    assert ast.node_key(e.left) != ast.node_key(e.right)
    assert ast.node_key(e.left) == (8, 19, "Call")
    # a binary node and its left operand start together; their ends tell them apart
    chain = let_expr("a + b + c")
    assert isinstance(chain, ast.Binary) and isinstance(chain.left, ast.Binary)
    assert chain.span.point == chain.left.span.point
    assert ast.node_key(chain) != ast.node_key(chain.left)
    nodes = list(ast.subexprs(let_expr("((a + b) + (c + d)) + -(-x) + f(g(h(1)))")))
    assert len({ast.node_key(n) for n in nodes}) == len(nodes)


def test_names_are_every_name_mentioned_in_source_order() -> None:
    e = let_expr("a + xs[b] * f(c ? a : -d)")
    assert list(ast.names(e)) == ["a", "xs", "b", "c", "a", "d"]


def test_a_syntax_error_is_located_with_file_line_column_and_caret() -> None:
    with pytest.raises(SketchError) as info:
        parse(HEAD + "let x = (1 + 2;\n", "bad.sks")
    error = info.value
    assert (error.filename, error.span) == ("bad.sks", Span(2, 15))
    assert str(error) == (
        "bad.sks:2:15: error: unexpected ';', expected ')'\n"
        "let x = (1 + 2;\n"
        "              ^"
    )


def test_end_of_file_errors_point_past_the_last_character() -> None:
    with pytest.raises(SketchError) as info:
        parse(HEAD + "transition { if (a", "eof.sks")
    assert info.value.span == Span(2, 19)
    assert str(info.value).splitlines()[2] == " " * 18 + "^"


def test_keywords_are_not_names_where_a_declaration_starts() -> None:
    with pytest.raises(SketchError, match="unexpected 'transition', expected"):
        parse(HEAD + "let x = 1\ntransition {}\n")


def test_numbers_that_overflow_a_double_are_errors_but_underflow_to_zero() -> None:
    with pytest.raises(SketchError) as info:
        let_expr("2e308")
    assert info.value.message == (
        "number 2e308 is out of range (a number is a finite double, at most 1.8e308)"
    )
    assert info.value.span == Span(1, 9)
    assert let_expr("1e-400") == ast.Number(Span(1, 9, 1, 15, 8, 14), 0.0)


def test_the_ast_is_built_without_recursion_however_deep_the_source_nests() -> None:
    # 100,000 nested negations (one per line, within the size limit): lark's
    # parser and the AST construction are loops; the depth limit then refuses it
    source = HEAD + "let y =\n" + "-\n" * 100_000 + "1;\ntransition { }\n"
    with pytest.raises(SortsketchError) as info:
        parse(source, "deep.sks")
    assert str(info.value) == (
        "deep.sks:203:1: error: expression nested too deeply (more than 200 levels)\n-\n^"
    )


def test_parentheses_alone_make_no_nodes() -> None:
    e = let_expr("(" * 4000 + "x" + ")" * 4000)
    assert e == ast.Name(Span(1, 4009, 1, 4010, 4008, 4009), "x")


def test_the_parser_runs_on_lark_1_not_the_old_lark_parser_distribution() -> None:
    # ROS's rosidl-parser pulls in "lark-parser" 0.12, which unpacks into the same
    # lark/ package; scripts/setup.sh puts lark 1.x back. Error messages (the
    # expected tokens) differ between the two, and the corpus pins lark 1's.
    import lark

    assert lark.__version__.split(".")[0] == "1", lark.__version__


def test_source_text_needs_a_node_of_that_source() -> None:
    made = ast.Name(Span(1, 1), "x")  # a position alone: no offsets
    with pytest.raises(ValueError, match="node at 1:1 has no offsets in this source"):
        ast.source_text(made, "x")
    source = "let e = abc;"
    (decl,) = decls(source)
    with pytest.raises(ValueError):
        ast.source_text(decl, "short")  # another, shorter source
