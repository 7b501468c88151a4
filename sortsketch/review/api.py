"""The review logic behind the web page, free of HTTP: one object for the server to call.

A :class:`ReviewSession` is built from the recordings the programmer named (files
or folders) and answers the page's requests by putting together the modules that
hold each concept:

* :mod:`~sortsketch.review.recordings`: finding the recordings, known by name only
  (no request can reach a file that was not listed at start-up), their sketches,
  traces, holes and evidence;
* :mod:`~sortsketch.review.corrections`: the programmer's corrections, checked
  and saved beside each recording;
* :mod:`~sortsketch.review.plots`: bands and decimated streams for the plots;
* :mod:`~sortsketch.review.explain`: a recording re-run with explanations, per tick;
* :mod:`~sortsketch.review.diagrams`: the state diagrams, rendered once;
* :mod:`~sortsketch.review.repair`: Repair over recordings, and Save.

Everything returned is plain JSON-ready data; every bad request raises
:class:`ReviewRequestError` (HTTP 400) or :class:`NotFoundError` (HTTP 404) with
a message for the programmer.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from sortsketch.behaviour.folder import Behaviour
from sortsketch.errors import SortsketchError
from sortsketch.jsonvalues import json_value
from sortsketch.language import Program
from sortsketch.repair.corrections import DEFAULT_WINDOW_MS
from sortsketch.repair.evidence import correct
from sortsketch.review import corrections as corrections_io
from sortsketch.review import repair as page_repair
from sortsketch.review.corrections import CORRECTIONS_SUFFIX, parse_corrections
from sortsketch.review.diagrams import DIAGRAM_CACHE, Diagrams
from sortsketch.review.errors import NotFoundError, ReviewRequestError
from sortsketch.review.explain import EXPLAINED_CACHE, ExplainedRuns, explain_tick, guard_text
from sortsketch.review.plots import DEFAULT_MAX_POINTS, decimate, input_plots, segments
from sortsketch.review.recordings import (
    Entry,
    Recordings,
    behaviour_folder,
    evidence,
    recorded_holes,
    trace_of,
)
from sortsketch.review.repair import REPLACED_POSTERIOR, RepairResult
from sortsketch.traces import Trace, read_recording

DIAGRAM_HOLES = ("recorded", "repaired")
"""Which holes a diagram shows: those the recording ran with, or the last Repair's."""

__all__ = [
    "CORRECTIONS_SUFFIX",
    "DIAGRAM_HOLES",
    "DEFAULT_MAX_POINTS",
    "DIAGRAM_CACHE",
    "EXPLAINED_CACHE",
    "REPLACED_POSTERIOR",
    "NotFoundError",
    "RepairResult",
    "ReviewRequestError",
    "ReviewSession",
    "behaviour_folder",
    "decimate",
    "guard_text",
    "parse_corrections",
    "segments",
]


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
        """Store the configuration; nothing is read until :meth:`setup`."""
        self.recordings = Recordings(paths, sketch, out_dir)
        self.window_ms = window_ms
        self.behaviour = behaviour
        self.diagrams = Diagrams(dot)
        self.explained = ExplainedRuns()
        self.last_repair: RepairResult | None = None

    @classmethod
    def for_behaviour(
        cls, behaviour: Behaviour, window_ms: float = DEFAULT_WINDOW_MS, dot: str = "dot"
    ) -> ReviewSession:
        """A review of a behaviour folder.

        Its ``recordings/*.jsonl`` with its sketch (the headers' program name is
        not looked up), "Save" writing the folder's ``holes.json`` and
        ``posterior.npz``, which ``run`` and ``session`` start from.
        """
        return cls([behaviour.recordings], sketch=str(behaviour.sketch), window_ms=window_ms,
                   out_dir=behaviour.folder, behaviour=behaviour, dot=dot)

    @property
    def sketch(self) -> str | None:
        """The sketch given for every recording, or None (each header names its own)."""
        return self.recordings.sketch

    @property
    def entries(self) -> dict[str, Entry]:
        """The recordings found by :meth:`setup`, by name."""
        return self.recordings.entries

    @property
    def out_dir(self) -> Path | None:
        """Where "Save" writes outside a behaviour folder (known after :meth:`setup`)."""
        return self.recordings.out_dir

    def setup(self) -> None:
        """Find the recordings. Symlinks in a folder that lead outside it are skipped.

        Raises:
            SortsketchError: a path does not exist or is not a recording.
        """
        self.recordings.scan()

    def entry(self, name: str) -> Entry:
        """The recording called ``name``; :class:`NotFoundError` for any other string."""
        return self.recordings.entry(name)

    def program_for(self, entry: Entry) -> Program:
        """The sketch of a recording (see :meth:`Recordings.program_for`)."""
        return self.recordings.program_for(entry)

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
                    "has_corrections": corrections_io.corrections_path(e.path).exists(),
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
        trace = trace_of(entry, program)
        holes = recorded_holes(program, trace)
        corrections = corrections_io.read_corrections(entry.path)
        states = evidence(entry, program, self.window_ms, corrections).recorded
        implicit, corrected = correct(program, states, trace.inputs, self.window_ms, corrections)
        tick = program.tick_ms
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
            "inputs": input_plots(program.inputs, trace.inputs, tick, max_points),
            "states": segments(states),
            "implicit": segments(implicit),
            "corrected": segments(corrected),
            "corrections": corrections_io.as_json(corrections),
            "outputs": _outputs(entry, program, trace, holes),
        }

    def explain_tick(self, name: str, tick: int) -> dict[str, Any]:
        """One tick under the cursor: inputs, lets, the branches taken and their guards.

        See :func:`sortsketch.review.explain.explain_tick`; the recording's
        explained run is kept between requests.
        """
        entry = self.entry(name)
        program = self.program_for(entry)
        return explain_tick(program, self.explained.run(entry, program), tick)

    def diagram(self, name: str, holes: str = "recorded") -> str:
        """The state diagram (SVG) of a recording's sketch with the holes it ran with.

        With ``holes="repaired"``, the holes of the last Repair instead, which
        must have been over this recording's sketch. Rendered by Graphviz once
        per sketch and hole values (recordings of one session share it). Node
        ids are ``state-NAME``, edge ids ``edge-K`` as :meth:`explain_tick`
        reports the transition that fired.

        Raises:
            ReviewRequestError: ``holes`` is neither ``"recorded"`` nor
                ``"repaired"``, or no Repair over this sketch was run.
            GraphvizMissingError: Graphviz is not installed (the server answers 503).
        """
        if holes not in DIAGRAM_HOLES:
            raise ReviewRequestError(f"holes must be 'recorded' or 'repaired', not {holes!r}")
        entry = self.entry(name)
        program = self.program_for(entry)
        if holes == "recorded":
            return self.diagrams.svg(program, recorded_holes(program, trace_of(entry, program)))
        last = self.last_repair
        if last is None or last.program.content_hash != program.content_hash:
            raise ReviewRequestError(
                f"no repaired holes for {entry.name}: run Repair over its sketch first"
            )
        return self.diagrams.svg(program, last.holes, recorded=False)

    def get_corrections(self, name: str) -> list[dict[str, Any]]:
        """The programmer's corrections saved for a recording (``[]`` if none)."""
        return corrections_io.as_json(corrections_io.read_corrections(self.entry(name).path))

    def put_corrections(self, name: str, data: Any) -> dict[str, Any]:
        """Check and save a recording's corrections atomically; return the new corrected band."""
        entry = self.entry(name)
        program = self.program_for(entry)
        corrections = parse_corrections(data, program.states)
        path = corrections_io.write_corrections(entry.path, corrections)
        corrected = evidence(entry, program, self.window_ms, corrections).example.target
        return {
            "file": path.name,
            "corrections": corrections_io.as_json(corrections),
            "corrected": segments(corrected),
        }

    def repair(self, names: Any, method: Any = "bayes") -> dict[str, Any]:
        """Repair the holes over the named recordings, targets being their corrected bands.

        See :func:`sortsketch.review.repair.repair_recordings`; the result is
        kept for :meth:`save_repair`. In a behaviour folder the repair goes on with
        the settings its ``posterior.npz`` records (λ, ε, the decision).
        """
        settings_from = self.behaviour.posterior if self.behaviour is not None else None
        result = page_repair.repair_recordings(
            self.recordings, names, method, self.window_ms, settings_from)
        self.last_repair = result
        return result.summary

    def save_repair(self) -> dict[str, Any]:
        """Write the last repair's holes and, after Bayes, its posterior, atomically.

        See :func:`sortsketch.review.repair.save_repair`: a behaviour folder's
        ``holes.json`` and ``posterior.npz`` (:meth:`for_behaviour`), else
        ``PROGRAM.holes.json`` and ``PROGRAM.posterior.npz`` in the output folder.
        """
        if self.last_repair is None:
            raise ReviewRequestError("nothing to save: run Repair first")
        assert self.out_dir is not None
        return page_repair.save_repair(self.last_repair, self.out_dir, self.behaviour)


def _outputs(
    entry: Entry, program: Program, trace: Trace, holes: Mapping[str, Any]
) -> list[dict[str, Any]]:
    """What the robot said and did.

    The recorded output streams, or, if the recording has none, what the sketch
    emits on the recorded inputs.
    """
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
