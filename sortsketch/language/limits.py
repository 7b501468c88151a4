"""Every size limit of the language, in one table, and the checks that need no names.

A sketch is input, and input can be hostile: a file of gigabytes, a line of
ten megabytes, ten thousand nested parentheses, a million states. Each stage
of the pipeline (checker, rewrites, both engines, the kernel's generated
Python) walks expressions recursively, so rather than make every walk
iterative we bound what they can meet, once, right after parsing, with loops
that do not recurse (:func:`check_sketch_limits`). Each limit is far above any
real behaviour and far below what breaks a stage (the bundled sketches nest
11 to 25 levels deep, counting lets as below, have at most 7 states and 7
holes, and are under 6 KB); a sketch over a limit gets one positioned error
(``FILE:LINE:COL: error: ...``), never a traceback.

Depth (:data:`MAX_DEPTH`) counts every level on the way from a statement or
a ``let`` down to a leaf: each ``if`` around a statement, each operator, call,
index and ternary, the leaf itself, and a name that refers to a ``let`` counts
one plus that let's own depth (the checker and the engines follow such names
into the let's expression, so depths add up). A sum ``x + x + ... + x`` of n
terms is n levels deep: a let of 198 terms compared in an ``if`` is exactly
200 levels and accepted, a 250-term sum is refused.

Why 200 and no flattening of same-operator chains: the checker needs about
four Python frames per level and Python's default recursion limit is 1000
frames (measured: every stage works to 240 levels on a shallow stack; at
300, sums, calls and temporal operators fail), and Python's own parser, which reads the numba kernel generated
from a program, accepts at most 200 nested brackets and 100 indents (deeper
programs use numpy masks instead). Flattening chains would let sums grow
longer but needs every walk, in every stage, to special-case them, for
programs no one writes by hand. Threads: the deepest program runs in a thread
with a 512 KiB stack (the numba compile fails at 256 KiB); Linux threads get
8 MiB.
"""

from __future__ import annotations

from collections.abc import Iterator

from sortsketch.errors import SketchError, SketchErrors, Span
from sortsketch.language import ast
from sortsketch.limits import MAX_GRID_POINTS

MAX_SOURCE_BYTES = 1 << 18
"""The largest sketch file, in bytes (256 KiB; the bundled sketches are under 6 KB).

lark parses about 100 KB a second here, so the largest sketch takes ~3 s."""

MAX_ERRORS = 50
"""The most errors reported for one sketch; the next is replaced by a note that
more follow (as compilers stop after a screenful)."""

MAX_LINE_CHARS = 10_000
"""The longest source line, in characters (so also the longest string literal)."""

MAX_DEPTH = 200
"""The deepest nesting of ifs, expressions and lets through the names that use them."""

MAX_EXPANDED_NODES = 2_000_000
"""The most expression nodes of the whole program with every let written out
in full where it is named (the kernel's generated source, for one, inlines
lets): bounds lets that name lets twice over, whose size doubles per step."""

MAX_LIST_DEPTH = 32
"""The deepest nesting of list literals (``[[...]]``)."""

MAX_LIST_ITEMS = 100_000
"""The most items in one list literal."""

MAX_STATES = 1_000
"""The most states (the vectorized engine stores a state per grid point and tick)."""

MAX_INPUTS = 1_000
"""The most inputs (and, separately, outputs)."""

MAX_HOLES = 32
"""The most holes (the engine gives each hole an array axis; numpy allows 64)."""

MAX_DECLS = 10_000
"""The most ``const``, ``var`` or ``let`` declarations (each kind separately)."""

MAX_STATEMENTS = 10_000
"""The most statements in ``init`` and ``transition`` together (measured: the
interpreter steps 25,000 ``if``/``else`` statements in about 0.2 s a tick)."""

MAX_TOTAL_GRID_VALUES = 2_000_000
"""The most grid values of all holes together (each hole has at most
:data:`sortsketch.language.distributions.MAX_GRID_VALUES`); the joint grid is
their product and is never allocated by the checker."""

MAX_WINDOW_TICKS = 1_000_000_000
"""The longest temporal window, in ticks (at 100 ms a tick, about three years)."""

MAX_GRID_POINT_TICKS = MAX_GRID_POINTS * 1000
"""The largest ``grid_size * n_ticks`` of one engine run (about 8.5 GB, see below).

:data:`MAX_GRID_POINTS` (:mod:`sortsketch.limits`, which bounds saved
posteriors by it too) is the largest joint hole grid (``Program.grid_size``)
the vectorized engine is asked to evaluate: ``sortsketch check`` warns above
it and ``repair`` refuses.

Measured (2026-12, this 24 GB machine) on the qa sketch with its holes' grids
refined, on 1000 ticks of realistic inputs, one ``run`` and ``overlap``:

=========== ============= ======= ===========
grid points distinct keys time    peak memory
=========== ============= ======= ===========
173,250     33,294        2.2 s   0.26 GB
1,386,000   243,969       5.2 s   0.62 GB
5,544,000   1,972,432     33 s    2.42 GB
11,088,000  3,930,724     59 s    4.64 GB
=========== ============= ======= ===========

About 0.42 GB per million points per 1000 ticks, most of it the ``(U, T)``
state codes of the distinct keys: 2e7 points take about 8.5 GB on 1000 ticks.
Memory grows with the trace length too, hence this second limit."""


def _too_deep(span: Span) -> SketchError:
    return SketchError(f"expression nested too deeply (more than {MAX_DEPTH} levels)", span)


class _DepthWalk:
    """Heights of lets (through the lets they name) and the first node over the limit.

    Everything here is a loop over an explicit stack: the point is to measure
    nesting that would overflow a recursive walk.
    """

    def __init__(self, lets: dict[str, ast.LetDecl]):
        self.lets = lets
        self.heights: dict[str, int] = {}  # let name -> levels below (and including) its root
        self.sizes: dict[str, int] = {}  # let name -> nodes, the lets it names written out
        self.last_size = 0
        self.total = 0
        self.reported: set[str] = set()  # too deep, or naming a let that is
        self.tainted = False  # the last measured expression names a reported let
        self.errors: list[SketchError] = []

    def let_height(self, name: str) -> int:
        """The height of let ``name``'s expression, lets it names expanded (0 if unknown)."""
        if name not in self.lets:
            return 0
        if name not in self.heights:
            self._settle(name)
        return self.heights[name]

    def _settle(self, root: str) -> None:
        """Compute the heights of ``root`` and the lets it needs, dependencies first."""
        # depth-first over the let graph; a let met again while open is a cycle,
        # which the checker reports: it counts as a leaf here
        open_: set[str] = set()
        stack: list[tuple[str, bool]] = [(root, False)]
        while stack:
            name, done = stack.pop()
            if name in self.heights:
                continue
            if done:
                open_.discard(name)
                height = self._measure(self.lets[name].expr, base=0)
                self.heights[name] = height
                self.sizes[name] = self.last_size
                if height > MAX_DEPTH or self.tainted:
                    self.reported.add(name)
                continue
            if name in open_:
                continue
            open_.add(name)
            stack.append((name, True))
            for ref in ast.names(self.lets[name].expr):
                if ref in self.lets and ref not in self.heights and ref not in open_:
                    stack.append((ref, False))
        for name in open_:
            self.heights.setdefault(name, 1)

    def _measure(self, root: ast.Expr, base: int) -> int:
        """The height of ``root`` under ``base`` levels; report the first node past the limit.

        A let that is too deep was reported at its own declaration; it counts
        as one level where it is named, and so does every let that names it,
        so one mistake gives one error.
        """
        self.tainted = False
        best = 0
        size = 0
        stack = [(root, base + 1)]
        while stack:
            node, depth = stack.pop()
            size += 1
            if isinstance(node, ast.Name) and node.id in self.lets:
                below = self.heights.get(node.id, 1)
                if node.id in self.reported:
                    below = 1
                    self.tainted = True
                reach = depth + below
                size += self.sizes.get(node.id, 0)
            else:
                reach = depth
            if reach > MAX_DEPTH and best <= MAX_DEPTH:
                self.errors.append(_too_deep(ast.caret(node)))
                best = reach
                continue
            best = max(best, reach)
            if best > MAX_DEPTH:
                continue
            stack.extend((c, depth + 1) for c in ast.children(node))
        self.last_size = min(size, MAX_EXPANDED_NODES + 1)
        self.add_size(ast.caret(root))
        return best - base

    def add_size(self, span: Span) -> None:
        """Count the last measured expression towards :data:`MAX_EXPANDED_NODES`."""
        before = self.total
        self.total = min(self.total + self.last_size, MAX_EXPANDED_NODES + 1)
        if before <= MAX_EXPANDED_NODES < self.total:
            self.errors.append(
                SketchError(
                    "the program is too large with its lets written out where they are used "
                    f"(more than {MAX_EXPANDED_NODES} expression nodes)",
                    span,
                )
            )

    def block(self, body: tuple[ast.Stmt, ...]) -> None:
        """Measure every statement's nesting and expressions, in source order."""
        stack: list[tuple[ast.Stmt, int]] = [(s, 0) for s in reversed(body)]
        while stack:
            s, depth = stack.pop()
            if depth + 1 > MAX_DEPTH:
                self.errors.append(_too_deep(ast.caret(s)))
                return
            if isinstance(s, ast.Assign | ast.Emit):
                if self._measure(s.expr, depth) + depth > MAX_DEPTH:
                    return
            elif isinstance(s, ast.If):
                if self._measure(s.cond, depth) + depth > MAX_DEPTH:
                    return
                inner = [*s.then, *s.orelse]
                stack.extend((c, depth + 1) for c in reversed(inner))


def _list_depth(value: ast.LiteralValue) -> tuple[int, int]:
    """The nesting depth of a literal's lists and its largest list's length."""
    deepest, longest = 0, 0
    stack: list[tuple[ast.LiteralValue, int]] = [(value, 0)]
    while stack:
        v, depth = stack.pop()
        if isinstance(v, tuple):
            deepest = max(deepest, depth + 1)
            longest = max(longest, len(v))
            if deepest > MAX_LIST_DEPTH:
                break
            stack.extend((x, depth + 1) for x in v)
    return deepest, longest


def _literals(d: ast.Decl) -> Iterator[ast.Literal]:
    if isinstance(d, ast.ConstDecl):
        yield d.value
    elif isinstance(d, ast.VarDecl):
        yield d.init
    elif isinstance(d, ast.HoleDecl):
        for arg in d.dist.args:
            yield arg.value
            if arg.weight is not None:
                yield arg.weight
        if d.init is not None:
            yield d.init


def _count_statements(body: tuple[ast.Stmt, ...]) -> int:
    n = 0
    stack = list(body)
    while stack:
        s = stack.pop()
        n += 1
        if isinstance(s, ast.If):
            stack.extend(s.then)
            stack.extend(s.orelse)
    return n


_COUNTED: tuple[tuple[type, str, int], ...] = (
    (ast.InputDecl, "inputs", MAX_INPUTS),
    (ast.OutputDecl, "outputs", MAX_INPUTS),
    (ast.HoleDecl, "holes", MAX_HOLES),
    (ast.ConstDecl, "consts", MAX_DECLS),
    (ast.VarDecl, "vars", MAX_DECLS),
    (ast.LetDecl, "lets", MAX_DECLS),
)


def check_sketch_limits(sketch: ast.Sketch) -> None:
    """Raise :class:`SketchErrors` if the parsed sketch exceeds a limit of this module.

    Runs before the checker, without recursion, so that nothing after it can
    meet a nesting deeper than :data:`MAX_DEPTH` or a list deeper than
    :data:`MAX_LIST_DEPTH`.
    """
    errors: list[SketchError] = []
    counts = {what: 0 for _, what, _ in _COUNTED}
    statements = 0
    for d in sketch.decls:
        for kind, what, limit in _COUNTED:
            if isinstance(d, kind):
                counts[what] += 1
                if counts[what] == limit + 1:
                    errors.append(SketchError(f"too many {what} (more than {limit})", ast.caret(d)))
        if isinstance(d, ast.StatesDecl) and len(d.states) > MAX_STATES:
            errors.append(
                SketchError(f"too many states (more than {MAX_STATES})", d.states[MAX_STATES][1])
            )
        if isinstance(d, ast.BlockDecl):
            statements += _count_statements(d.body)
            if statements > MAX_STATEMENTS:
                errors.append(
                    SketchError(f"too many statements (more than {MAX_STATEMENTS})", ast.caret(d))
                )
        for lit in _literals(d):
            if lit.value is None:
                continue
            deepest, longest = _list_depth(lit.value)
            if deepest > MAX_LIST_DEPTH:
                errors.append(
                    SketchError(f"list nested too deeply (more than {MAX_LIST_DEPTH} levels)", ast.caret(lit))
                )
            elif longest > MAX_LIST_ITEMS:
                errors.append(
                    SketchError(f"list too long (more than {MAX_LIST_ITEMS} items)", ast.caret(lit))
                )
    lets: dict[str, ast.LetDecl] = {}
    for d in sketch.decls:
        if isinstance(d, ast.LetDecl):
            lets.setdefault(d.name, d)
    walk = _DepthWalk(lets)
    for d in sketch.decls:
        if isinstance(d, ast.LetDecl) and lets.get(d.name) is d:
            walk.let_height(d.name)
        elif isinstance(d, ast.BlockDecl):
            walk.block(d.body)
    errors += walk.errors
    if errors:
        located = [e.located(sketch.filename, sketch.source) for e in errors]
        raise SketchErrors(first_errors(located))


def first_errors(errors: list[SketchError]) -> list[SketchError]:
    """``errors`` in source order, at most :data:`MAX_ERRORS` and a note that more follow."""
    errors = sorted(errors, key=lambda e: (e.span.line, e.span.column))
    if len(errors) <= MAX_ERRORS:
        return errors
    more = errors[MAX_ERRORS]
    note = SketchError(
        f"{len(errors) - MAX_ERRORS} more errors from here on are not shown",
        more.span,
        more.filename,
        more.source,
    )
    return [*errors[:MAX_ERRORS], note]
