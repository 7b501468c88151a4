"""The state diagram of a sketch: states, transitions labelled with their guards, holes marked.

:func:`transitions` reads the edges off the checked program's ``transition``
block (one traversal of its statements): a ``return "s"`` reached under
``curState == "a"`` tests is an edge ``a -> s``, labelled with the other
conditions on its path (``else`` branches negated), in source order: a state's
edges are numbered in the order they are tried (an edge's guard holds only if
the earlier ones' did not), as statecharts number transition priorities. :func:`to_dot` writes Graphviz DOT:
the start state double-circled, each edge labelled with its guard, every hole
and every ``let`` that depends on a hole in red with the hole's current value,
and a table of the holes. :func:`render_svg` runs Graphviz's ``dot`` (Debian
package ``graphviz``) on it: the layout is Graphviz's, not ours.
"""

from __future__ import annotations

import html
import shutil
import subprocess
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass

from sortsketch.errors import SortsketchError
from sortsketch.language import Program, ast

__all__ = [
    "Edge",
    "GraphvizMissingError",
    "Step",
    "expr_text",
    "fired_edge",
    "render_svg",
    "to_dot",
    "transitions",
]


class GraphvizMissingError(SortsketchError):
    """Graphviz's ``dot`` is not installed: the diagram cannot be drawn (the review
    server answers 503, the page shows a note instead of the diagram)."""

_PRECEDENCE = {"||": 1, "&&": 2, "==": 3, "!=": 3, "<": 4, "<=": 4, ">": 4, ">=": 4,
               "+": 5, "-": 5, "*": 6, "/": 6, "%": 6}


@dataclass(frozen=True)
class Edge:
    """A transition: from a state to another under ``guards`` (all must hold)."""

    source: str
    target: str
    guards: tuple[ast.Expr, ...]


Step = tuple[int, int, int]
"""One ``if`` on the way to a ``return``: its source ``(line, column)`` and the branch
taken, 0 for ``then`` and 1 for ``else``, as the interpreter's explained branches
(``TickResult.branches``) report it. The ``if``'s position is what is stable across
rewrites of the program (hole bindings re-make nodes, never move them)."""


def _value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return str(int(v)) if v.is_integer() else f"{v:g}"
    if isinstance(v, str):
        return f'"{v}"'
    return str(v)


def expr_text(e: ast.Expr, parent: int = 0) -> str:
    """An expression as sketch source, with the parentheses its precedence needs."""
    if isinstance(e, ast.Number):
        return _value(float(e.value))
    if isinstance(e, ast.String):
        return f'"{e.value}"'
    if isinstance(e, ast.Bool):
        return _value(e.value)
    if isinstance(e, ast.Name):
        return e.id
    if isinstance(e, ast.Unary):
        return e.op + expr_text(e.operand, 7)
    if isinstance(e, ast.Binary):
        p = _PRECEDENCE[e.op]
        text = f"{expr_text(e.left, p)} {e.op} {expr_text(e.right, p + 1)}"
        return f"({text})" if p < parent else text
    if isinstance(e, ast.Ternary):
        text = f"{expr_text(e.cond, 1)} ? {expr_text(e.then)} : {expr_text(e.orelse)}"
        return f"({text})" if parent > 0 else text
    if isinstance(e, ast.Call):
        return f"{e.func}({', '.join(expr_text(a) for a in e.args)})"
    if isinstance(e, ast.Index):
        return f"{expr_text(e.target, 8)}[{expr_text(e.index)}]"
    raise TypeError(f"not an expression: {e!r}")


def _state_test(e: ast.Expr) -> tuple[str, set[str]] | None:
    """``curState == "a"`` (or ``||`` of such) -> ("==", {"a"}); ``!=`` -> ("!=", ...)."""
    if isinstance(e, ast.Binary) and e.op in ("==", "!="):
        sides = (e.left, e.right)
        names = [s for s in sides if isinstance(s, ast.Name) and s.id == "curState"]
        strings = [s for s in sides if isinstance(s, ast.String)]
        if names and strings:
            return e.op, {strings[0].value}
    if isinstance(e, ast.Binary) and e.op == "||":
        left, right = _state_test(e.left), _state_test(e.right)
        if left and right and left[0] == right[0] == "==":
            return "==", left[1] | right[1]
    return None


def _negated(e: ast.Expr) -> ast.Expr:
    if isinstance(e, ast.Unary) and e.op == "!":
        return e.operand
    return ast.Unary(e.span, "!", e)


def _walk(stmts: tuple[ast.Stmt, ...], states: frozenset[str],
          guards: tuple[ast.Expr, ...],
          path: tuple[Step, ...] = ()) -> Iterator[tuple[Edge, tuple[Step, ...]]]:
    """Each ``return`` reached, per source state, with the ``if`` branches on its way."""
    for stmt in stmts:
        if isinstance(stmt, ast.Return):
            for source in sorted(states):
                yield Edge(source, stmt.state, guards), path
            return  # what follows a return is not reached on this path
        if isinstance(stmt, ast.If):
            at = (stmt.span.line, stmt.span.column)
            then_path, else_path = (*path, (*at, 0)), (*path, (*at, 1))
            test = _state_test(stmt.cond)
            if test is not None:
                op, named = test
                inside = states & named if op == "==" else states - named
                outside = states - named if op == "==" else states & named
                yield from _walk(stmt.then, frozenset(inside), guards, then_path)
                yield from _walk(stmt.orelse, frozenset(outside), guards, else_path)
                if _returns(stmt.then) and not stmt.orelse:
                    states = frozenset(outside)  # the rest runs only outside
            else:
                yield from _walk(stmt.then, states, (*guards, stmt.cond), then_path)
                yield from _walk(stmt.orelse, states, (*guards, _negated(stmt.cond)),
                                 else_path)


def _returns(stmts: tuple[ast.Stmt, ...]) -> bool:
    """Whether every path through ``stmts`` ends in a ``return``."""
    for stmt in stmts:
        if isinstance(stmt, ast.Return):
            return True
        if isinstance(stmt, ast.If) and stmt.orelse and _returns(stmt.then) and _returns(stmt.orelse):
            return True
    return False


def transitions(program: Program) -> list[Edge]:
    """Every ``return`` of the transition block as edges, in source order."""
    seen: list[Edge] = []
    for edge, _ in _walk(program.transition, frozenset(program.states), ()):
        if edge not in seen:
            seen.append(edge)
    order = {s: k for k, s in enumerate(program.states)}
    return sorted(seen, key=lambda e: order[e.source])


def fired_edge(program: Program, before: str, after: str,
               branches: Iterable[Step]) -> int | None:
    """The index in :func:`transitions` (the diagram's ``edge-K``) of the transition that
    fired on a tick, or None if no ``return`` was reached.

    ``branches`` are the ``if`` branches the interpreter took that tick (see
    :data:`Step`). A ``return`` was reached if every ``if`` on its way took the
    branch leading to it and no earlier ``return`` (in source order, the order
    they are tried) was reached first; its target must be the state after the tick.
    """
    taken = set(branches)
    edges = transitions(program)
    for edge, path in _walk(program.transition, frozenset(program.states), ()):
        if edge.source == before and all(step in taken for step in path):
            # the first return reached is the one that ran; a different target means
            # the trail does not belong to this program
            return edges.index(edge) if edge.target == after else None
    return None


def _label(program: Program, edge: Edge, holes: Mapping[str, object]) -> str:
    """An HTML-like Graphviz label: the guard, holes and hole-dependent lets in red."""
    if not edge.guards:
        return "<i>always</i>"
    parent = 2 if len(edge.guards) > 1 else 0
    text = html.escape(" && ".join(expr_text(g, parent) for g in edge.guards))
    marked = {name for g in edge.guards for name in ast.names(g)
              if name in holes or (name in program.lets and program.lets[name].holes)}
    for name in sorted(marked, key=len, reverse=True):
        shown = f"{name}={_value(holes[name])}" if name in holes else name
        text = _replace_word(text, name, f'<font color="#c0392b"><b>{html.escape(shown)}</b></font>')
    return text


def _replace_word(text: str, word: str, new: str) -> str:
    import re

    return re.sub(rf"(?<![A-Za-z0-9_>]){re.escape(word)}(?![A-Za-z0-9_<])", lambda _: new, text)


def _quoted(text: str) -> str:
    """``text`` inside a DOT double-quoted string (a state name may hold any character)."""
    return text.replace("\\", "\\\\").replace('"', '\\"')


def to_dot(program: Program, holes: Mapping[str, ast.Value] | None = None,
           recorded: bool = False) -> str:
    """The diagram as Graphviz DOT (``holes``: the values to show; default the initial).

    ``recorded``: the holes are those a recording ran with, read leniently
    (:meth:`Program.bind_recorded`: off the grid or out of range, as they ran).
    """
    values = program.bind_recorded(holes or {}) if recorded else program.bind(holes)
    lines = [
        f'digraph "{program.name}" {{',
        '  rankdir=LR; fontname="Helvetica";',
        '  node [shape=circle, fontname="Helvetica"]; edge [fontname="Helvetica", fontsize=10];',
    ]
    for k, state in enumerate(program.states):
        shape = "doublecircle" if k == 0 else "circle"
        name = _quoted(state)
        lines.append(f'  "{name}" [shape={shape}, id="state-{name}"];')
    edges = transitions(program)
    per_source = {e.source: sum(f.source == e.source for f in edges) for e in edges}
    tried: dict[str, int] = {}
    for k, edge in enumerate(edges):
        label = _label(program, edge, values)
        tried[edge.source] = tried.get(edge.source, 0) + 1
        if per_source[edge.source] > 1:  # the order a state's transitions are tried in
            label = f"{tried[edge.source]}: {label}"
        lines.append(f'  "{_quoted(edge.source)}" -> "{_quoted(edge.target)}" '
                     f'[label=<{label}>, id="edge-{k}"];')
    if values:
        rows = "".join(
            f'<tr><td align="left"><font color="#c0392b"><b>{html.escape(name)}</b></font></td>'
            f'<td align="left">{html.escape(_value(value))}</td>'
            f'<td align="left">{html.escape(program.hole(name).dist_text)}</td></tr>'
            for name, value in values.items()
        )
        lets = [f"{name} uses {', '.join(sorted(info.holes))}"
                for name, info in program.lets.items() if info.holes]
        footer = "".join(f'<tr><td colspan="3" align="left">{html.escape(t)}</td></tr>'
                         for t in lets)
        lines.append(
            '  holes [shape=plaintext, id="holes", label=<<table border="0" cellborder="1" '
            f'cellspacing="0"><tr><td colspan="3"><b>holes</b></td></tr>{rows}{footer}'
            "</table>>];"
        )
    lines.append("}")
    return "\n".join(lines) + "\n"


def render_svg(dot: str, timeout_s: float = 60.0, executable: str = "dot") -> str:
    """Lay ``dot`` out with Graphviz's ``dot -Tsvg`` (``executable``: its name or path).

    Raises:
        GraphvizMissingError: Graphviz is not installed.
        SortsketchError: it failed or took longer than ``timeout_s``.
    """
    exe = shutil.which(executable)
    if exe is None:
        raise GraphvizMissingError("the diagram needs Graphviz's dot: apt-get install graphviz")
    try:
        done = subprocess.run([exe, "-Tsvg"], input=dot, capture_output=True, text=True,
                              timeout=timeout_s, check=False)
    except subprocess.TimeoutExpired:
        raise SortsketchError(f"Graphviz took longer than {timeout_s:g} s") from None
    if done.returncode != 0:
        first = (done.stderr.strip().splitlines() or ["no message"])[0]
        raise SortsketchError(f"Graphviz failed: {first[:200]}")
    return done.stdout
