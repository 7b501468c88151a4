"""The review logic behind the web page, free of HTTP: recordings, traces, corrections, repair.

A :class:`ReviewSession` is built from the recordings the programmer named (files
or folders). Each recording is known by a short *name* (its file name); the page
asks for recordings by name only, so no request can reach a file that was not
listed at start-up. Everything returned is plain JSON-ready data; every bad
request raises :class:`ReviewRequestError` (HTTP 400) or :class:`NotFoundError`
(HTTP 404) with a message for the programmer.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sortsketch.behaviour.folder import Behaviour, open_behaviour, write_holes
from sortsketch.errors import SortsketchError
from sortsketch.jsonvalues import json_value
from sortsketch.language import Program, ast, load
from sortsketch.repair.corrections import (
    DEFAULT_WINDOW_MS,
    Correction,
    load_corrections,
    save_corrections,
)
from sortsketch.repair.pipeline import Evidence, correct, evidence_of
from sortsketch.sketches import load_program_name, resolve_program_name
from sortsketch.traces import Trace, load_trace, read_recording

DEFAULT_MAX_POINTS = 2000
CORRECTIONS_SUFFIX = ".corrections.json"


class ReviewRequestError(SortsketchError):
    """A malformed request from the page (HTTP 400)."""


class NotFoundError(SortsketchError):
    """A request for a recording the session does not know (HTTP 404)."""


EXPLAINED_CACHE = 8
"""Recordings whose explained runs the review server keeps in memory."""
DIAGRAM_CACHE = 16
"""State diagrams (one per sketch and hole values) the review server keeps rendered."""
REPLACED_POSTERIOR = "posterior.replaced.npz"
"""Where a behaviour folder's posterior goes when Save writes holes without one
(after a search repair): kept, but no longer what ``run``/``session`` start from."""


def behaviour_folder(path: str | Path) -> Behaviour | None:
    """``path`` as a behaviour folder (a folder with a ``recordings/`` folder and its
    sketch), else None: a plain folder of recordings is reviewed as before.

    Raises:
        SortsketchError: a folder with ``recordings/`` but no ``.sks``, or several.
    """
    folder = Path(path)
    if not (folder / "recordings").is_dir():
        return None
    return open_behaviour(folder)


@dataclass(frozen=True)
class _Explained:
    """A recording run with explanations: per tick (state before, vars before, inputs, result)."""

    holes: dict[str, Any]
    ticks: list[tuple[str, dict[str, Any], dict[str, Any], Any]]


def segments(states: Sequence[str]) -> list[dict[str, Any]]:
    """Run-length encoding of a state trace: ``[{"from", "to", "state"}]`` in ticks, ``to``
    exclusive. A band of an hour at 10 Hz is a few dozen segments, not 36 000 labels."""
    out: list[dict[str, Any]] = []
    for t, s in enumerate(states):
        if out and out[-1]["state"] == s:
            out[-1]["to"] = t + 1
        else:
            out.append({"from": t, "to": t + 1, "state": s})
    return out


def decimate(values: np.ndarray, tick_ms: float, max_points: int) -> dict[str, list[Any]]:
    """A number stream for plotting, at most ``max_points`` points.

    Short streams are returned per tick. Longer ones are cut into
    ``max_points // 2`` buckets, each giving its minimum and its maximum (in time
    order), so spikes survive the decimation as they would on a full plot.

    Args:
        values: shape ``(n_ticks,)`` float64, NaN where unknown.

    Returns:
        ``{"t": [ms...], "v": [value or null...]}``.
    """
    n = len(values)
    ticks = np.arange(n)
    if n <= max_points:
        return {"t": (ticks * tick_ms).tolist(), "v": [json_value(x) for x in values.tolist()]}
    n_buckets = max(1, max_points // 2)
    edges = np.linspace(0, n, n_buckets + 1).astype(np.int64)
    t_out: list[float] = []
    v_out: list[Any] = []
    for lo, hi in zip(edges[:-1].tolist(), edges[1:].tolist(), strict=True):
        chunk = values[lo:hi]
        finite = np.flatnonzero(~np.isnan(chunk))
        if finite.size == 0:
            t_out.append(lo * tick_ms)
            v_out.append(None)
            continue
        i_min = lo + int(finite[np.argmin(chunk[finite])])
        i_max = lo + int(finite[np.argmax(chunk[finite])])
        for i in sorted({i_min, i_max}):
            t_out.append(i * tick_ms)
            v_out.append(float(values[i]))
    return {"t": t_out, "v": v_out}


def parse_corrections(data: Any, states: Sequence[str]) -> list[Correction]:
    """Corrections sent by the page (``[{"from_ms", "to_ms", "state"}]``), checked.

    Raises:
        ReviewRequestError: not a list, an item with missing/unknown keys, a
            non-number time, ``from_ms > to_ms``, or a state the program lacks.
    """
    if not isinstance(data, list):
        raise ReviewRequestError("corrections must be a JSON array of {from_ms, to_ms, state}")
    out = []
    for i, item in enumerate(data):
        if not isinstance(item, dict) or set(item) != {"from_ms", "to_ms", "state"}:
            raise ReviewRequestError(
                f"correction {i}: expected an object with exactly from_ms, to_ms and state"
            )
        lo, hi, state = item["from_ms"], item["to_ms"], item["state"]
        for key, v in (("from_ms", lo), ("to_ms", hi)):
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ReviewRequestError(f"correction {i}: '{key}' must be a finite number")
        if lo > hi:
            raise ReviewRequestError(f"correction {i}: from_ms ({lo}) is after to_ms ({hi})")
        if state not in states:
            raise ReviewRequestError(
                f"correction {i}: unknown state {state!r} (states: {', '.join(states)})"
            )
        out.append(Correction(float(lo), float(hi), state))
    return out


def _names_in(e: ast.Expr) -> list[str]:
    """The names an expression reads, in source order, each once."""
    found: list[str] = []

    def walk(x: ast.Expr) -> None:
        if isinstance(x, ast.Name):
            if x.id not in found:
                found.append(x.id)
        elif isinstance(x, ast.Unary):
            walk(x.operand)
        elif isinstance(x, ast.Binary):
            walk(x.left)
            walk(x.right)
        elif isinstance(x, ast.Ternary):
            walk(x.cond)
            walk(x.then)
            walk(x.orelse)
        elif isinstance(x, ast.Call):
            for a in x.args:
                walk(a)
        elif isinstance(x, ast.Index):
            walk(x.target)
            walk(x.index)

    walk(e)
    return found


def _leftmost(e: ast.Expr) -> tuple[int, int]:
    """The source position of an expression's first character (a binary node's span
    is its operator, so look through to its leftmost operand)."""
    spots = [(e.span.line, e.span.column)]
    if isinstance(e, ast.Binary | ast.Index):
        spots.append(_leftmost(e.left if isinstance(e, ast.Binary) else e.target))
    elif isinstance(e, ast.Ternary):
        spots.append(_leftmost(e.cond))
    return min(spots)


def guard_text(program: Program, node: ast.If) -> str:
    """The guard of an ``if`` as written: the source between ``if (`` and its matching ``)``."""
    lines = program.source.splitlines()
    line, column = _leftmost(node.cond)
    offsets = [0]
    for text in lines:
        offsets.append(offsets[-1] + len(text) + 1)
    source = "\n".join(lines)
    pos = offsets[line - 1] + column - 1
    # Back over the parentheses and blanks that open the guard, to the "if".
    while pos > 0 and source[pos - 1] in " \t\n(":
        pos -= 1
    start = source.index("(", pos) + 1
    depth = 0
    for i in range(start, len(source)):
        if source[i] == "(":
            depth += 1
        elif source[i] == ")":
            if depth == 0:
                return " ".join(source[start:i].split())
            depth -= 1
    return " ".join(source[start:].split())


@dataclass
class _Entry:
    name: str
    path: Path


@dataclass
class RepairResult:
    """The last repair run, kept so that "Save" writes exactly what was shown."""

    program: Program
    holes: dict[str, Any]
    posterior: Any  # Posterior | None (search keeps none)
    summary: dict[str, Any]


class ReviewSession:
    """The recordings under review and the operations the page performs on them.

    Args:
        paths: recording files (``.jsonl``) and/or folders holding them.
        sketch: a sketch (bundled name or path) for every recording, instead of
            each recording header's ``"program"``.
        window_ms: the implicit-correction window.
        out_dir: where "Save" writes holes and posteriors (default: the folder
            of the first recording, or the first folder given).
        behaviour: a behaviour folder whose ``holes.json`` and ``posterior.npz``
            "Save" writes (see :meth:`for_behaviour`), instead of ``out_dir``.
        dot: Graphviz's ``dot`` (name or path) for the state diagram.

    The constructor only stores configuration; :meth:`setup` scans the paths.
    """

    def __init__(
        self,
        paths: Sequence[str | Path],
        sketch: str | None = None,
        window_ms: float = DEFAULT_WINDOW_MS,
        out_dir: str | Path | None = None,
        behaviour: Behaviour | None = None,
        dot: str = "dot",
    ):
        self.paths = [Path(p) for p in paths]
        self.sketch = sketch
        self.window_ms = window_ms
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.behaviour = behaviour
        self.dot = dot
        self._diagrams: dict[tuple[str, str], str] = {}
        self._diagrams_lock = threading.Lock()
        self.entries: dict[str, _Entry] = {}
        self.last_repair: RepairResult | None = None
        self._programs: dict[tuple[str, object], Program] = {}
        self._explained: dict[str, tuple[tuple[int, int], _Explained]] = {}
        self._explained_lock = threading.Lock()

    @classmethod
    def for_behaviour(
        cls, behaviour: Behaviour, window_ms: float = DEFAULT_WINDOW_MS, dot: str = "dot"
    ) -> ReviewSession:
        """A review of a behaviour folder: its ``recordings/*.jsonl`` with its sketch
        (the headers' program name is not looked up), "Save" writing the folder's
        ``holes.json`` and ``posterior.npz``, which ``run`` and ``session`` start from."""
        return cls([behaviour.recordings], sketch=str(behaviour.sketch), window_ms=window_ms,
                   out_dir=behaviour.folder, behaviour=behaviour, dot=dot)

    # setup -------------------------------------------------------------------

    def setup(self) -> None:
        """Find the recordings. Symlinks in a folder that lead outside it are skipped.

        Raises:
            SortsketchError: a path does not exist or is not a recording.
        """
        self.entries = {}
        for p in self.paths:
            if p.is_dir():
                root = p.resolve()
                for f in sorted(p.glob("*.jsonl")):
                    real = f.resolve()
                    if real.parent != root or not real.is_file():
                        continue
                    self._add(f.name, real)
                if self.out_dir is None:
                    self.out_dir = root
            elif p.is_file():
                if p.suffix != ".jsonl":
                    raise SortsketchError(f"{p}: not a .jsonl recording")
                self._add(p.name, p.resolve())
                if self.out_dir is None:
                    self.out_dir = p.resolve().parent
            else:
                raise SortsketchError(f"{p}: no such recording or folder")
        if self.out_dir is None:
            self.out_dir = Path.cwd()

    def _add(self, name: str, path: Path) -> None:
        if name in self.entries and self.entries[name].path != path:
            stem, n = Path(name).stem, 2
            while f"{stem}-{n}.jsonl" in self.entries:
                n += 1
            name = f"{stem}-{n}.jsonl"
        self.entries[name] = _Entry(name, path)

    # lookups ----------------------------------------------------------------

    def entry(self, name: str) -> _Entry:
        """The recording called ``name``; :class:`NotFoundError` for any other string."""
        found = self.entries.get(name)
        if found is None:
            raise NotFoundError(f"no recording named {name!r} in this review session")
        return found

    def program_for(self, entry: _Entry) -> Program:
        """The sketch of a recording: ``--sketch``, else the one its header names (a
        bundled sketch or a ``NAME.sks`` beside it, never a path: see
        :func:`sortsketch.sketches.resolve_program_name`)."""
        if self.sketch is not None:
            key = ("sketch", self.sketch)
            if key not in self._programs:
                self._programs[key] = load(self.sketch)
            return self._programs[key]
        name = read_recording(entry.path).header.get("program")
        if not name:
            raise ReviewRequestError(
                f"{entry.name}: the header names no program; start the review with --sketch"
            )
        try:
            key = (str(entry.path.parent), str(resolve_program_name(name, entry.path.parent)))
        except SortsketchError as e:
            raise ReviewRequestError(f"{entry.name}: {e}") from None
        if key not in self._programs:
            try:
                self._programs[key] = load_program_name(name, entry.path.parent)
            except SortsketchError as e:
                raise ReviewRequestError(f"{entry.name}: {e}") from None
        return self._programs[key]

    def corrections_path(self, entry: _Entry) -> Path:
        """``REC.corrections.json`` next to ``REC.jsonl``."""
        return entry.path.with_name(entry.path.stem + CORRECTIONS_SUFFIX)

    def _trace(self, entry: _Entry, program: Program) -> Trace:
        return load_trace(entry.path, program.inputs, program.tick_ms)

    def _holes(self, program: Program, trace: Trace) -> dict[str, Any]:
        """The holes the recording ran with (read leniently: what ran, even off the grid)."""
        recorded = (trace.header or {}).get("holes")
        return program.bind_recorded(recorded if isinstance(recorded, dict) else {})

    def _corrections(self, entry: _Entry) -> list[Correction]:
        path = self.corrections_path(entry)
        return load_corrections(path) if path.exists() else []

    def _evidence(
        self, entry: _Entry, program: Program, corrections: Sequence[Correction] | None = None
    ) -> Evidence:
        """The recording as repair sees it: recorded states, the corrected target, taps
        removed from the scoring inputs (see :mod:`sortsketch.repair.pipeline`)."""
        trace = self._trace(entry, program)
        return evidence_of(
            program,
            trace.inputs,
            trace.n_ticks,
            label=entry.name,
            states=trace.states,
            holes=self._holes(program, trace),
            window_ms=self.window_ms,
            corrections=self._corrections(entry) if corrections is None else corrections,
        )

    # operations --------------------------------------------------------------

    def list_recordings(self) -> list[dict[str, Any]]:
        """Every recording: name, program named in its header, corrections file present."""
        out = []
        for e in self.entries.values():
            try:
                header = read_recording(e.path).header
                shown = self.behaviour.name if self.behaviour is not None else self.sketch
                program, error = shown or header.get("program"), None
            except SortsketchError as err:
                program, error = None, str(err)
            out.append(
                {
                    "name": e.name,
                    "program": program,
                    "has_corrections": self.corrections_path(e).exists(),
                    "error": error,
                }
            )
        return out

    def recording(self, name: str, max_points: int = DEFAULT_MAX_POINTS) -> dict[str, Any]:
        """Everything the page draws for one recording, decimated to ``max_points``."""
        if max_points < 10:
            raise ReviewRequestError("max_points must be at least 10")
        entry = self.entry(name)
        program = self.program_for(entry)
        trace = self._trace(entry, program)
        holes = self._holes(program, trace)
        corrections = self._corrections(entry)
        states = self._evidence(entry, program, corrections).recorded
        implicit, corrected = correct(program, states, trace.inputs, self.window_ms, corrections)
        tick = program.tick_ms
        inputs: dict[str, Any] = {}
        for input_name, kind in program.inputs.items():
            arr = trace.inputs[input_name]
            if kind == "number":
                inputs[input_name] = {"kind": kind, **decimate(arr, tick, max_points)}
            elif kind == "bool":
                inputs[input_name] = {
                    "kind": kind,
                    "segments": [s for s in segments([str(bool(x)) for x in arr.tolist()])],
                }
            else:
                inputs[input_name] = {
                    "kind": kind,
                    "t": (np.flatnonzero(arr) * tick).tolist(),
                }
        return {
            "name": entry.name,
            "program": program.name,
            "tick_ms": tick,
            "n_ticks": trace.n_ticks,
            "duration_ms": trace.n_ticks * tick,
            "states_declared": list(program.states),
            "feedback": [{"input": n, "kind": k} for n, k in program.feedback],
            "holes": [
                {
                    "name": h.name,
                    "value": json_value(holes[h.name]),
                    "grid": [json_value(v) for v in h.grid],
                }
                for h in program.holes
            ],
            "lets": list(program.let_order),
            "inputs": inputs,
            "states": segments(states),
            "implicit": segments(implicit),
            "corrected": segments(corrected),
            "corrections": [vars(c) for c in corrections],
            "outputs": self._outputs(entry, program, trace, holes),
        }

    def _outputs(
        self, entry: _Entry, program: Program, trace: Trace, holes: Mapping[str, Any]
    ) -> list[dict[str, Any]]:
        """What the robot said and did: the recorded output streams, or, if the
        recording has none, what the sketch emits on the recorded inputs."""
        rec = read_recording(entry.path)
        recorded = [
            {"t_ms": r.t, "output": r.stream, "value": json_value(r.value)}
            for r in rec.records
            if r.stream in program.outputs
        ]
        if recorded:
            return recorded
        from sortsketch.engine.interpreter import run_trace

        result = run_trace(program.admitting(holes), trace.inputs, trace.n_ticks, holes)
        return [
            {"t_ms": t * program.tick_ms, "output": n, "value": json_value(v)}
            for t, n, v in result.outputs
        ]

    def explain_tick(self, name: str, tick: int) -> dict[str, Any]:
        """One tick under the cursor: inputs, lets, the branches taken and their guards.

        Each branch lists the guard's text, whether it held, and every name it
        reads with its value this tick (input, let, hole, var, const or
        ``curState``), so the programmer can see why a transition fired.
        """
        entry = self.entry(name)
        program = self.program_for(entry)
        run = self._explained_run(entry, program)
        if not 0 <= tick < len(run.ticks):
            raise ReviewRequestError(f"tick {tick} is outside 0..{len(run.ticks) - 1}")
        holes = run.holes
        before, vars_before, row, result = run.ticks[tick]

        def lookup(n: str) -> tuple[str, Any]:
            if n == "curState":
                return "state", before
            if n in result.lets:
                return "let", result.lets[n]
            if n in row:
                return "input", row[n]
            if n in holes:
                return "hole", holes[n]
            if n in vars_before:
                return "var", vars_before[n]
            if n in program.consts:
                return "const", program.consts[n]
            return "name", None

        branches = []
        for node, taken in result.branches:
            terms = []
            for n in _names_in(node.cond):
                kind, value = lookup(n)
                terms.append({"name": n, "kind": kind, "value": _plain(value)})
            branches.append(
                {
                    "line": node.span.line,
                    "guard": guard_text(program, node),
                    "held": taken == 0,
                    "terms": terms,
                }
            )
        from sortsketch.behaviour.diagram import fired_edge

        fired = fired_edge(program, before, result.state,
                           [(n.span.line, n.span.column, taken) for n, taken in result.branches])
        return {
            "tick": tick,
            "t_ms": tick * program.tick_ms,
            "state_before": before,
            "state": result.state,
            "edge": None if fired is None else f"edge-{fired}",
            "inputs": {k: _plain(v) for k, v in row.items()},
            "lets": {k: _plain(result.lets.get(k)) for k in program.let_order},
            "holes": {k: _plain(v) for k, v in holes.items()},
            "branches": branches,
            "outputs": [{"output": n, "value": _plain(v)} for n, v in result.outputs],
        }

    def diagram(self, name: str) -> str:
        """The state diagram (SVG) of a recording's sketch with the holes it ran with.

        Rendered by Graphviz once per sketch and hole values (recordings of one
        session share it). Node ids are ``state-NAME``, edge ids ``edge-K`` as
        :meth:`explain_tick` reports the transition that fired.

        Raises:
            GraphvizMissingError: Graphviz is not installed (the server answers 503).
        """
        import json

        from sortsketch.behaviour.diagram import render_svg, to_dot

        entry = self.entry(name)
        program = self.program_for(entry)
        holes = self._holes(program, self._trace(entry, program))
        key = (program.content_hash,
               json.dumps({k: json_value(v) for k, v in holes.items()}, sort_keys=True))
        with self._diagrams_lock:
            svg = self._diagrams.get(key)
        if svg is None:
            svg = render_svg(to_dot(program, holes, recorded=True), executable=self.dot)
            with self._diagrams_lock:
                if len(self._diagrams) >= DIAGRAM_CACHE:
                    self._diagrams.pop(next(iter(self._diagrams)), None)
                self._diagrams[key] = svg
        return svg

    def _explained_run(self, entry: _Entry, program: Program) -> _Explained:
        """The recording's run with every tick explained, computed once per file version.

        Hovering asks for one tick after another; re-running from tick 0 for
        each would cost O(t) per request. The run is redone only when the file
        changes (a recording still being written grows).
        """
        from sortsketch.engine.interpreter import Interpreter, tick_inputs

        stat = entry.path.stat()
        version = (stat.st_mtime_ns, stat.st_size)
        with self._explained_lock:
            cached = self._explained.get(entry.name)
        if cached is not None and cached[0] == version:
            return cached[1]
        trace = self._trace(entry, program)
        holes = self._holes(program, trace)
        interp = Interpreter(program.admitting(holes), holes, explain=True)
        interp.reset()
        vars_before: dict[str, Any] = {n: v for n, (_, v) in program.vars.items()}
        ticks = []
        for row in tick_inputs(program, trace.inputs, trace.n_ticks):
            before = interp.state
            result = interp.step(row)
            ticks.append((before, vars_before, row, result))
            vars_before = dict(result.vars)
        run = _Explained(holes, ticks)
        with self._explained_lock:  # reads run side by side in the server's workers
            if entry.name not in self._explained and len(self._explained) >= EXPLAINED_CACHE:
                self._explained.pop(next(iter(self._explained)), None)
            self._explained[entry.name] = (version, run)
        return run

    def get_corrections(self, name: str) -> list[dict[str, Any]]:
        """The programmer's corrections saved for a recording (``[]`` if none)."""
        return [vars(c) for c in self._corrections(self.entry(name))]

    def put_corrections(self, name: str, data: Any) -> dict[str, Any]:
        """Check and save a recording's corrections atomically; return the new corrected band."""
        entry = self.entry(name)
        program = self.program_for(entry)
        corrections = parse_corrections(data, program.states)
        path = self.corrections_path(entry)
        save_corrections(path, corrections)
        corrected = self._evidence(entry, program, corrections).example.target
        return {
            "file": path.name,
            "corrections": [vars(c) for c in corrections],
            "corrected": segments(corrected),
        }

    def repair(self, names: Any, method: Any = "bayes") -> dict[str, Any]:
        """Repair the holes over the named recordings, targets being their corrected bands.

        The current holes are those of the last recording named (the newest
        when the page lists a session's iterations in order); they stay when
        nothing asks for a change or they tie with the best. Returns the holes
        before and after, the verdict, overlap before/after per recording, each
        hole's marginal (posterior for Bayes, normalized summed overlap for
        search) and the state band the repaired program produces on each.
        """
        from sortsketch.engine.interpreter import run_trace
        from sortsketch.repair.pipeline import METHODS
        from sortsketch.repair.pipeline import repair as repair_holes

        if method not in METHODS:
            raise ReviewRequestError(f"method must be 'bayes' or 'search', not {method!r}")
        if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
            raise ReviewRequestError("recordings must be a non-empty array of recording names")
        entries = [self.entry(n) for n in names]
        programs = {self.program_for(e).content_hash: self.program_for(e) for e in entries}
        if len(programs) != 1:
            raise ReviewRequestError("the selected recordings are for different sketches")
        program = next(iter(programs.values()))
        evidence = [self._evidence(e, program) for e in entries]
        outcome = repair_holes(
            program,
            [ev.example for ev in evidence],
            method=method,
            current=evidence[-1].holes,
            history={"inputs": [e.name for e in entries], "method": method},
        )
        per_recording = []
        for ev, before, after in zip(
            evidence, outcome.overlap_before, outcome.overlap_after, strict=True
        ):
            ex = ev.example
            new = run_trace(
                program.admitting(outcome.holes), ex.inputs, ex.n_ticks, outcome.holes
            ).states
            per_recording.append(
                {
                    "name": ev.label,
                    "overlap_before": before,
                    "overlap_after": after,
                    "repaired": segments(new),
                }
            )
        summary = {
            "program": program.name,
            "method": method,
            "verdict": outcome.verdict,
            "holes": [
                {
                    "name": h.name,
                    "old": json_value(outcome.old[h.name]),
                    "new": json_value(outcome.holes[h.name]),
                    "changed": h.name in outcome.changed_names,
                }
                for h in program.holes
            ],
            "marginals": outcome.marginals(program),
            "recordings": per_recording,
            "grid_size": outcome.grid_size,
            "seconds": outcome.seconds,
        }
        posterior = outcome.posterior if outcome.verdict != "nothing to repair" else None
        self.last_repair = RepairResult(program, dict(outcome.holes), posterior, summary)
        return summary

    def save_repair(self) -> dict[str, Any]:
        """Write the last repair's holes and, after Bayes, its posterior, atomically.

        In a behaviour folder (:meth:`for_behaviour`): its ``holes.json`` (the
        folder's ``{"holes": {...}}``) and ``posterior.npz``; a repair without a
        posterior (search) moves an older ``posterior.npz`` aside to
        :data:`REPLACED_POSTERIOR`, since the folder's latest holes are the
        posterior's when there is one. Else ``PROGRAM.holes.json`` (``{NAME: VALUE}``)
        and ``PROGRAM.posterior.npz`` in the output folder.
        """
        import json
        import os

        from sortsketch.atomic import write_text_atomic
        from sortsketch.repair.posterior import save_posterior

        if self.last_repair is None:
            raise ReviewRequestError("nothing to save: run Repair first")
        assert self.out_dir is not None
        r = self.last_repair
        b = self.behaviour
        saved: dict[str, Any] = {"holes": None, "posterior": None}
        if b is not None:
            write_holes(b.holes, r.holes)
            saved["holes"] = str(b.holes)
            if r.posterior is not None:
                save_posterior(b.posterior, r.posterior)
                saved["posterior"] = str(b.posterior)
            elif b.posterior.exists():
                os.replace(b.posterior, b.folder / REPLACED_POSTERIOR)
                saved["replaced_posterior"] = str(b.folder / REPLACED_POSTERIOR)
            return saved
        holes_path = self.out_dir / f"{r.program.name}.holes.json"
        text = json.dumps({k: json_value(v) for k, v in r.holes.items()}, indent=2) + "\n"
        write_text_atomic(holes_path, text)
        saved["holes"] = str(holes_path)
        if r.posterior is not None:
            post_path = self.out_dir / f"{r.program.name}.posterior.npz"
            save_posterior(post_path, r.posterior)
            saved["posterior"] = str(post_path)
        return saved


def _plain(v: Any) -> Any:
    """A tick value as JSON (lists of constants too)."""
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    return json_value(v)
