"""Why the robot did what it did on a tick: a recording re-run with explanations.

Hovering over the page asks for one tick after another; :class:`ExplainedRuns`
re-runs a recording once per file version (a recording still being written
grows) and :func:`explain_tick` answers each tick from that run: inputs, lets,
the ``if`` branches taken with their guards' text and the values they read.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from sortsketch.jsonvalues import json_value
from sortsketch.language import Program, ast
from sortsketch.review.errors import ReviewRequestError
from sortsketch.review.recordings import Entry, recorded_holes, trace_of

EXPLAINED_CACHE = 8
"""Recordings whose explained runs the review server keeps in memory."""


@dataclass(frozen=True)
class ExplainedRun:
    """A recording run with explanations: per tick (state before, vars before, inputs, result)."""

    holes: dict[str, Any]
    ticks: list[tuple[str, dict[str, Any], dict[str, Any], Any]]


class ExplainedRuns:
    """The explained runs of the last :data:`EXPLAINED_CACHE` recordings asked about.

    Safe to use from the server's worker threads side by side.
    """

    def __init__(self) -> None:
        """Start with no run kept."""
        self._runs: dict[str, tuple[tuple[int, int], ExplainedRun]] = {}
        self._lock = threading.Lock()

    def __len__(self) -> int:
        """How many runs are kept."""
        return len(self._runs)

    def cached(self, name: str) -> ExplainedRun | None:
        """The run kept for recording ``name``, if any (whatever its file version)."""
        with self._lock:
            found = self._runs.get(name)
        return None if found is None else found[1]

    def run(self, entry: Entry, program: Program) -> ExplainedRun:
        """The recording's run with every tick explained, computed once per file version.

        Re-running from tick 0 for each hovered tick would cost O(t) per
        request; the run is redone only when the file's mtime or size changes.
        """
        from sortsketch.engine.interpreter import Interpreter, tick_inputs

        stat = entry.path.stat()
        version = (stat.st_mtime_ns, stat.st_size)
        with self._lock:
            cached = self._runs.get(entry.name)
        if cached is not None and cached[0] == version:
            return cached[1]
        trace = trace_of(entry, program)
        holes = recorded_holes(program, trace)
        interp = Interpreter(program.admitting(holes), holes, explain=True)
        interp.reset()
        vars_before: dict[str, Any] = {n: v for n, (_, v) in program.vars.items()}
        ticks = []
        for row in tick_inputs(program, trace.inputs, trace.n_ticks):
            before = interp.state
            result = interp.step(row)
            ticks.append((before, vars_before, row, result))
            vars_before = dict(result.vars)
        run = ExplainedRun(holes, ticks)
        with self._lock:
            if entry.name not in self._runs and len(self._runs) >= EXPLAINED_CACHE:
                self._runs.pop(next(iter(self._runs)), None)
            self._runs[entry.name] = (version, run)
        return run


def explain_tick(program: Program, run: ExplainedRun, tick: int) -> dict[str, Any]:
    """One tick of an explained run: inputs, lets, the branches taken and their guards.

    Each branch lists the guard's text, whether it held, and every name it
    reads with its value this tick (input, let, hole, var, const or
    ``curState``), so the programmer can see why a transition fired.

    Raises:
        ReviewRequestError: ``tick`` is not one of the run's.
    """
    from sortsketch.behaviour.diagram import fired_edge

    if not 0 <= tick < len(run.ticks):
        raise ReviewRequestError(f"tick {tick} is outside 0..{len(run.ticks) - 1}")
    holes = run.holes
    before, vars_before, row, result = run.ticks[tick]
    branches = _branches(program, run, tick)
    fired = fired_edge(program, before, result.state,
                       [(n.span.line, n.span.column, taken) for n, taken in result.branches])
    return {
        "tick": tick,
        "t_ms": tick * program.tick_ms,
        "state_before": before,
        "state": result.state,
        "edge": None if fired is None else f"edge-{fired}",
        "inputs": {k: plain(v) for k, v in row.items()},
        "lets": {k: plain(result.lets.get(k)) for k in program.let_order},
        "holes": {k: plain(v) for k, v in holes.items()},
        "branches": branches,
        "outputs": [{"output": n, "value": plain(v)} for n, v in result.outputs],
    }


def _branches(program: Program, run: ExplainedRun, tick: int) -> list[dict[str, Any]]:
    """The ``if`` branches taken on ``tick``: line, guard text, held, and each name read.

    A name is looked up as the interpreter resolves it: ``curState``, a let, an
    input, a hole, a var (as the tick started), a const.
    """
    before, vars_before, row, result = run.ticks[tick]
    scopes: list[tuple[str, Mapping[str, Any]]] = [
        ("let", result.lets), ("input", row), ("hole", run.holes), ("var", vars_before),
        ("const", program.consts),
    ]

    def term(n: str) -> dict[str, Any]:
        if n == "curState":
            return {"name": n, "kind": "state", "value": plain(before)}
        for kind, values in scopes:
            if n in values:
                return {"name": n, "kind": kind, "value": plain(values[n])}
        return {"name": n, "kind": "name", "value": None}

    return [
        {
            "line": node.span.line,
            "guard": guard_text(program, node),
            "held": taken == 0,
            "terms": [term(n) for n in names_in(node.cond)],
        }
        for node, taken in result.branches
    ]


def names_in(e: ast.Expr) -> list[str]:
    """The names an expression reads, in source order, each once."""
    found: list[str] = []
    for x in ast.subexprs(e):
        if isinstance(x, ast.Name) and x.id not in found:
            found.append(x.id)
    return found


def guard_text(program: Program, node: ast.If) -> str:
    """The guard of an ``if`` as written (cut from the source by its span), blanks collapsed."""
    return " ".join(ast.source_text(node.cond, program.source).split())


def plain(v: Any) -> Any:
    """A tick value as JSON (lists of constants too)."""
    if isinstance(v, list | tuple):
        return [plain(x) for x in v]
    return json_value(v)
