"""The robot's speaker inside the re-run: ``sayFinished`` from a candidate's own ``say``.

Repair re-runs every candidate on the recorded inputs. Most inputs come from
the world and are the same whatever the robot does, but ``sayFinished`` comes
from the robot's own speech: replayed as recorded, a candidate that pauses or
moves on where the recorded robot did not still hears the recorded robot's
sentence ends (README, "choices the paper leaves open"). The speaker model
puts the speaker into the program instead: a source rewrite of the sketch in
its own language, so the scalar interpreter, the numpy engine and the numba
kernel all run it by their one definition of the language.

The speaker is the runtime's: utterances are queued in the order said and
never cut short, each firing ``sayFinished`` on the tick it ends. In ticks: an
utterance said on tick ``e`` (``-1`` for ``init``) starts at ``max(e, the
previous utterance's end)`` and ends ``d`` ticks later, ``d >= 1`` its
duration. The rewritten sketch keeps a clock var, the ends of up to
:data:`QUEUE` queued utterances (a further one is folded into the last, losing
its event), and ``let sayFinished`` in place of the input. Each ``say(E)``
also looks up ``E``'s duration, from one number input per text the sketch can
say; so ``E`` must be a string literal, a string const or hole, an element of
a const list, or a choice (``?:``) between those.

The durations come from the recording (:func:`durations_of`), one number
input per text, per tick: the recorded sketch re-run under the recorded holes
gives each ``say`` its tick, the recorded ``sayFinished`` inputs its end. On a
tick the recorded robot said a text, that text's input holds how long that
utterance took; on every other tick, the median of its recorded ones (a text
the recording never finished: the recording's mean ticks per character, or
the simulator's speaking rate when nothing finished at all). So the recorded
holes reproduce the recorded ``sayFinished`` and states exactly (tests check
this on simulated sessions, initial and repaired holes), and a candidate that
says what the recorded robot said when it said it hears it end when the
recorded robot did. ``init`` cannot read inputs: its utterances wait in their
slots until the first tick times them.
"""

from __future__ import annotations

import json
import math
import statistics
import threading
from collections import OrderedDict
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np

from sortsketch.engine.interpreter import run_trace
from sortsketch.errors import SketchError, SketchErrors, UsageError
from sortsketch.language import ast, compile_source
from sortsketch.language.parser import parse
from sortsketch.language.program import Program

__all__ = [
    "FINISHED",
    "MIN_SPEECH_MS",
    "MS_PER_CHAR",
    "QUEUE",
    "SAY",
    "SPEECH_MODELS",
    "Speaker",
    "Speech",
    "check_speech",
    "durations_of",
    "speaker_for",
    "speaks",
]

SAY = "say"
"""The output that speaks its text."""
FINISHED = "sayFinished"
"""The event input the speaker fires when an utterance ends."""
QUEUE = 16
"""Queued utterances the rewritten sketch keeps apart; a further one folds into the last."""
Speech = Literal["recorded", "model"]
SPEECH_MODELS: tuple[Speech, ...] = ("recorded", "model")
"""How a re-run hears ``sayFinished``: as recorded, or from the candidate's own speech."""

_SPEAKERS: OrderedDict[tuple[str, str], Speaker] = OrderedDict()
_SPEAKERS_LOCK = threading.Lock()
_SPEAKERS_KEPT = 32

MS_PER_CHAR = 60.0
"""The speaking rate a scenario's ``[speech]`` defaults to, and the model's with no
utterance finished to read one from."""
MIN_SPEECH_MS = 800.0
"""The shortest utterance, likewise."""


@dataclass(frozen=True)
class Speaker:
    """A sketch with the speaker inside, and the duration input of each text it can say."""

    program: Program
    """The rewritten sketch, checked: the same states, holes and grid as the original."""
    texts: Mapping[str, str]
    """Each duration input's name and the text whose duration in ticks it holds."""

    def inputs(self, inputs: Mapping[str, np.ndarray],
               durations: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """``inputs`` with each duration input's array from ``durations`` (per text,
        see :func:`durations_of`)."""
        out = dict(inputs)
        for name, text in self.texts.items():
            out[name] = durations[text]
        return out


def speaks(program: Program) -> bool:
    """Whether ``program`` says things and hears them end: what the model needs."""
    return program.outputs.get(SAY) == "string" and program.inputs.get(FINISHED) == "event"


def speaker_for(program: Program) -> Speaker:
    """``program`` rewritten so that ``sayFinished`` follows its own ``say`` outputs.

    Raises:
        UsageError: the sketch has no ``say`` output or no ``sayFinished`` event input.
        SketchError: a ``say`` whose text is not one the model can time (located).
    """
    if not speaks(program):
        raise UsageError(
            f"the speech model needs an output '{SAY}: string' and an input "
            f"'{FINISHED}: event'; {program.name} has not both"
        )
    key = (program.content_hash, program.filename)
    with _SPEAKERS_LOCK:
        known = _SPEAKERS.get(key)
    if known is None:
        known = _Rewrite(program).speaker()
    with _SPEAKERS_LOCK:
        _SPEAKERS[key] = known
        _SPEAKERS.move_to_end(key)
        while len(_SPEAKERS) > _SPEAKERS_KEPT:
            _SPEAKERS.popitem(last=False)
    return known


def check_speech(speech: str) -> Speech:
    """``speech`` if it names a speech model, else a one-line :class:`UsageError`."""
    if speech not in SPEECH_MODELS:
        raise UsageError(f"the speech model must be recorded or model, not {speech!r}")
    return speech


def durations_of(
    program: Program,
    speaker: Speaker,
    inputs: Mapping[str, np.ndarray],
    n_ticks: int,
    holes: Mapping[str, ast.Value] | None = None,
) -> dict[str, np.ndarray]:
    """Each of ``speaker``'s texts' duration in ticks on every tick, read off one recorded trace.

    ``inputs`` are the trace's full inputs (taps included: they moved the
    recorded robot); ``holes`` the ones it was recorded with (default the
    sketch's initial holes). On a tick the recorded robot said a text, that
    text's array holds how long that utterance took (``init``'s on tick 0), so
    a candidate that says what the recorded robot said when it said it hears
    it end when the recorded robot did; on every other tick the text's median.
    """
    holes_run = dict(holes) if holes is not None else program.initial_holes()
    run = run_trace(program.admitting(holes_run), dict(inputs), n_ticks, holes_run)
    said = [(-1, v) for name, v in run.init_outputs if name == SAY]
    said += [(t, v) for t, name, v in run.outputs if name == SAY]
    ends = np.flatnonzero(np.asarray(inputs[FINISHED], dtype=bool)).tolist()
    spoken = list(_paired(said, ends))
    chars = sum(len(text) for _, text, _ in spoken)
    if chars:
        per_char, floor = sum(d for _, _, d in spoken) / chars, 1
    else:
        per_char = MS_PER_CHAR / program.tick_ms
        floor = max(1, math.floor(MIN_SPEECH_MS / program.tick_ms))
    durations: dict[str, np.ndarray] = {}
    for text in dict.fromkeys(speaker.texts.values()):
        took = [d for _, said_text, d in spoken if said_text == text]
        typical = round(statistics.median(took)) if took else round(per_char * len(text))
        durations[text] = np.full(n_ticks, float(max(floor, typical)))
    for tick, text, d in reversed(spoken):  # init's first, to win tick 0
        if text in durations:
            durations[text][max(tick, 0)] = d
    return durations


def _paired(said: list[tuple[int, ast.Value]],
            ends: list[int]) -> Iterator[tuple[int, str, int]]:
    """Each finished utterance's tick said, text and duration in ticks: the queue
    walked in order, each utterance ending on the first ``sayFinished`` after it
    started."""
    previous, j = -math.inf, 0
    for tick, text in said:
        start = max(tick, previous)
        while j < len(ends) and ends[j] <= start:
            j += 1
        if j == len(ends):
            return
        previous = ends[j]
        j += 1
        yield tick, str(text), int(previous - start)


class _Rewrite:
    """The source rewrite of one sketch (see the module's docstring)."""

    def __init__(self, program: Program):
        self.p = program
        taken = set(program.consts) | set(program.vars) | set(program.inputs)
        taken |= set(program.outputs) | set(program.lets) | {h.name for h in program.holes}
        prefix = "speech"
        while any(n.startswith(prefix) for n in taken):
            prefix += "_"
        self.prefix = prefix
        self.texts: dict[str, str] = {}

    def name(self, what: str) -> str:
        """A hidden name no name of the sketch starts like."""
        return f"{self.prefix}{what}"

    def duration_input(self, text: str) -> str:
        """The number input holding ``text``'s duration (one per distinct text)."""
        for name, known in self.texts.items():
            if known == text:
                return name
        name = self.name(f"D{len(self.texts)}")
        self.texts[name] = text
        return name

    def duration(self, e: ast.Expr, code: bool = False) -> str:
        """Source of an expression for the duration of the text ``e`` evaluates to
        (``code``: for the text's number, its duration input's place in :attr:`texts`)."""
        p, source = self.p, self.p.source
        if isinstance(e, ast.String):
            return self._leaf(e.value, code)
        if isinstance(e, ast.Name) and isinstance(p.consts.get(e.id), str):
            return self._leaf(str(p.consts[e.id]), code)
        if isinstance(e, ast.Name) and any(h.name == e.id for h in p.holes):
            values = [str(v) for v in p.hole(e.id).grid]
            return self._choice(e.id, [json.dumps(v) for v in values], values, code)
        if isinstance(e, ast.Index) and isinstance(e.target, ast.Name):
            items = p.consts.get(e.target.id)
            if isinstance(items, tuple) and all(isinstance(v, str) for v in items):
                index = f"({ast.source_text(e.index, source)})"
                return self._choice(index, [str(k) for k in range(len(items))],
                                    [str(v) for v in items], code)
        if isinstance(e, ast.Ternary):
            cond = ast.source_text(e.cond, source)
            return f"(({cond}) ? {self.duration(e.then, code)} : {self.duration(e.orelse, code)})"
        raise SketchError(
            "the speech model cannot time this text: say a string, a const, a string "
            "hole, a const list's element or a choice between them",
            ast.caret(e), p.filename, p.source,
        )

    def _leaf(self, text: str, code: bool) -> str:
        name = self.duration_input(text)
        return str(list(self.texts).index(name)) if code else name

    def _choice(self, key: str, cases: list[str], texts: list[str], code: bool) -> str:
        """Source choosing the duration (or number) of ``texts[k]`` where ``key == cases[k]``."""
        leaves = [self._leaf(text, code) for text in texts]
        out = leaves[-1]
        for case, leaf in zip(reversed(cases[:-1]), reversed(leaves[:-1]), strict=True):
            out = f"({key} == {case} ? {leaf} : {out})"
        return out

    def push(self, e: ast.Expr, in_init: bool) -> str:
        """Statements queueing an utterance of the text ``e`` after the clock's tick.

        ``init`` cannot read inputs, so there the utterance waits in its slot as
        ``-2 - n`` (``n`` its text's number) until the first tick times it
        (:meth:`prologue`).
        """
        length, clock = self.name("Length"), self.name("Clock")
        if in_init:
            lines = [f"{length} = -2 - {self.duration(e, code=True)};"]
        else:
            lines = [f"{length} = max(1, {self.duration(e)});"]
        previous = clock
        for k in range(1, QUEUE + 1):
            end = self.name(f"End{k}")
            value = length if in_init else f"{previous} + {length}"
            lines.append(f"{'if' if k == 1 else 'else if'} ({end} == -1) {{ {end} = {value}; }}")
            previous = end
        if not in_init:
            lines.append(f"else {{ {previous} = {previous} + {length}; }}")
        return " ".join(lines)

    def _by_number(self, slot: str) -> str:
        """Source of the duration of the text waiting in ``slot`` as ``-2 - n``."""
        out = "1"
        for n, name in reversed(list(enumerate(self.texts))):
            out = f"(-2 - {slot} == {n} ? {name} : {out})"
        return out

    def prologue(self) -> str:
        """Statements starting each tick: what ``init`` said timed, the clock's tick, the
        utterance ending on it popped."""
        clock = self.name("Clock")
        ends = [self.name(f"End{k}") for k in range(1, QUEUE + 1)]
        timed = " ".join(
            f"if ({end} <= -2) {{ {end} = {previous} + max(1, {self._by_number(end)}); }}"
            for previous, end in zip([clock, *ends], ends, strict=False)
        )
        shift = " ".join(f"{a} = {b};" for a, b in zip(ends, ends[1:], strict=False))
        return (f"if ({clock} == -1) {{ {timed} }} {clock} = {clock} + 1; "
                f"if ({ends[0]} >= 0 && {ends[0]} <= {clock}) {{ {shift} {ends[-1]} = -1; }} ")

    def declarations(self) -> str:
        """The hidden vars, the duration inputs and the let that replaces the input."""
        clock, first = self.name("Clock"), self.name("End1")
        decls = [f"var {clock} = -1;", f"var {self.name('Length')} = 0;"]
        decls += [f"var {self.name(f'End{k}')} = -1;" for k in range(1, QUEUE + 1)]
        decls += [f"input {name}: number;" for name in self.texts]
        # on the first tick, an utterance of init's still waits to be timed: it ends
        # on that tick when its duration is one tick
        decls.append(f"let {FINISHED} = ({first} >= 0 && {first} <= {clock} + 1) || "
                     f"({first} <= -2 && {self._by_number(first)} <= 1);")
        return " ".join(decls)

    def speaker(self) -> Speaker:
        """The rewritten, checked sketch."""
        p = self.p
        sketch = parse(p.source, p.filename)
        edits: list[tuple[int, int, str]] = []
        finished: ast.InputDecl | None = None
        for decl in sketch.decls:
            if isinstance(decl, ast.InputDecl) and decl.name == FINISHED:
                finished = decl
            if not isinstance(decl, ast.BlockDecl):
                continue
            for stmt in ast.walk_stmts(decl.body):
                if isinstance(stmt, ast.Emit) and stmt.output == SAY:
                    end = stmt.span.end_pos
                    in_init = decl.keyword == "init"
                    edits.append((end, end, " " + self.push(stmt.expr, in_init)))
            if decl.keyword == "transition":
                at = decl.body[0].span.start_pos if decl.body else decl.span.end_pos - 1
                edits.append((at, at, self.prologue()))
        assert finished is not None, "a checked sketch declares its inputs"
        if not any(isinstance(d, ast.BlockDecl) and d.keyword == "transition"
                   for d in sketch.decls):
            end = len(p.source)
            edits.append((end, end, f"\ntransition {{ {self.prologue()}}}\n"))
        edits.append((finished.span.start_pos, finished.span.end_pos, self.declarations()))
        source = p.source
        for lo, hi, text in sorted(edits, key=lambda edit: edit[0], reverse=True):
            source = source[:lo] + text + source[hi:]
        try:
            speaking = compile_source(source, p.filename)
        except (SketchError, SketchErrors) as e:  # a size or nesting limit the longer text reaches
            raise UsageError(
                f"{p.filename}: the speech model's rewrite of the sketch breaks a limit: "
                f"{str(e).splitlines()[0]}"
            ) from None
        return Speaker(speaking, dict(self.texts))
