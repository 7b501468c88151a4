"""Repair from the review page, and Save: what was shown is what is written.

:func:`repair_recordings` runs the one repair pipeline
(:mod:`sortsketch.repair.pipeline`) over the recordings the page names, their
targets being their corrected bands, and keeps the outcome as a
:class:`RepairResult`; :func:`save_repair` writes exactly that result.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sortsketch.behaviour.folder import Behaviour, write_holes
from sortsketch.jsonvalues import json_value
from sortsketch.language import Program
from sortsketch.repair.evidence import Evidence
from sortsketch.repair.outcome import Method, Outcome, Verdict
from sortsketch.review.errors import ReviewRequestError
from sortsketch.review.plots import segments
from sortsketch.review.recordings import Entry, Recordings, evidence

REPLACED_POSTERIOR = "posterior.replaced.npz"
"""Where a behaviour folder's posterior goes when Save writes holes without one
(after a search repair): kept, but no longer what ``run``/``session`` start from."""


@dataclass
class RepairResult:
    """The last repair run, kept so that "Save" writes exactly what was shown."""

    program: Program
    holes: dict[str, Any]
    posterior: Any  # Posterior | None (search keeps none)
    summary: dict[str, Any]


def selected_entries(recordings: Recordings, names: Any) -> list[Entry]:
    """The recordings a repair request names, checked.

    Raises:
        ReviewRequestError: not a non-empty list of names.
        NotFoundError: a name the session does not know.
    """
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise ReviewRequestError("recordings must be a non-empty array of recording names")
    return [recordings.entry(n) for n in names]


def repair_recordings(
    recordings: Recordings,
    names: Any,
    method: Any,
    window_ms: float,
    settings_from: Path | None = None,
) -> RepairResult:
    """Repair the holes over the named recordings, targets being their corrected bands.

    The old holes are those of the last recording named (the newest when the
    page lists a session's iterations in order). Search (Alg. 2) scores every
    recording at once. Bayes counts them one at a time in the order named, as
    ``session`` counted its interactions (:func:`_bayes_in_turn`), so that over a
    session's untouched recordings it gives the session's own posterior and
    holes, and over corrected ones what the session would have learnt from
    those corrections. Either starts from the sketch's prior, since the named
    recordings are all its evidence, but goes on with the settings (λ, ε, the
    decision and β) that the posterior file ``settings_from`` records, when it
    exists (a behaviour folder's ``posterior.npz``: what ``session`` would go on
    with), so that Save does not quietly turn them back to the paper's. The
    summary gives the holes before and after, the verdict, the settings,
    overlap before/after per recording, each hole's marginal (posterior for
    Bayes, normalized summed overlap for search) and the state band the
    repaired program produces on each.

    Raises:
        ReviewRequestError: an unknown method, a bad list of names, or
            recordings of different sketches.
        SortsketchError: ``settings_from`` exists and is not a posterior file.
    """
    from sortsketch.repair.outcome import METHODS
    from sortsketch.repair.pipeline import repair as repair_holes

    if method not in METHODS:
        raise ReviewRequestError(f"method must be 'bayes' or 'search', not {method!r}")
    entries = selected_entries(recordings, names)
    programs = {recordings.program_for(e).content_hash: recordings.program_for(e)
                for e in entries}
    if len(programs) != 1:
        raise ReviewRequestError("the selected recordings are for different sketches")
    program = next(iter(programs.values()))
    found = [evidence(e, program, window_ms) for e in entries]
    settings = _settings(program, settings_from, method)
    if method == "bayes":
        outcome = _bayes_in_turn(program, found, settings)
    else:
        outcome = repair_holes(
            program,
            [ev.example for ev in found],
            method=method,
            current=found[-1].holes,
            history={"inputs": [e.name for e in entries], "method": method},
            **settings,
        )
    summary = {
        "program": program.name,
        "method": method,
        "verdict": outcome.verdict,
        "settings": settings,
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
        "recordings": _per_recording(program, found, outcome),
        "grid_size": outcome.grid_size,
        "seconds": outcome.seconds,
    }
    posterior = outcome.posterior if outcome.verdict != "nothing to repair" else None
    return RepairResult(program, dict(outcome.holes), posterior, summary)


def _bayes_in_turn(
    program: Program, found: Sequence[Evidence], settings: dict[str, Any]
) -> Outcome:
    """Bayes over ``found`` one recording at a time, as ``session`` counts interactions:
    each update starts from the last one's posterior and holes (the first from the
    sketch's prior and the first recording's holes), and a recording the running holes
    already reproduce is no evidence (*no evidence, no change*). The outcome: the last
    recording's holes as the old ones, the holes and posterior the turns end with, and
    both hole settings' overlap on every recording."""
    from sortsketch.repair.outcome import trace_overlaps
    from sortsketch.repair.pipeline import engine_for
    from sortsketch.repair.pipeline import repair as repair_holes

    engine = engine_for(program)
    posterior = None
    holes = found[0].holes
    seconds = 0.0
    turns = []
    for ev in found:
        turn = repair_holes(
            program, [ev.example], method="bayes", current=holes, prior=posterior,
            engine=engine, history={"recording": ev.label, "method": "bayes"}, **settings,
        )
        seconds += turn.seconds
        holes, posterior = turn.holes, turn.posterior  # unchanged when nothing to repair
        if turn.verdict != "nothing to repair":
            turns.append(turn)
    last = found[-1].holes
    old = program.bind_recorded(last) if last is not None else program.initial_holes()
    new = dict(turns[-1].holes) if turns else old
    changed = [n for n in new if new[n] != old[n]]
    verdict: Verdict = "nothing to repair" if not turns else "repaired" if changed else "kept"
    examples = [ev.example for ev in found]
    return Outcome(
        "bayes", verdict, old, new, turns[-1].index if turns else None,
        trace_overlaps(program, examples, old), trace_overlaps(program, examples, new),
        None, posterior, program.grid_size, seconds, changed,
    )


def _settings(program: Program, path: Path | None, method: Method) -> dict[str, Any]:
    """The repair settings a posterior file records (the defaults without one), as
    :func:`sortsketch.repair.pipeline.repair`'s keywords; the decision is Bayes' only."""
    from sortsketch.repair.pipeline import resolved_decision
    from sortsketch.repair.posterior_files import (
        decision_for,
        load_any_posterior,
        settings_for,
    )

    recorded = load_any_posterior(path) if path is not None and path.exists() else None
    forget, feedback_error = settings_for(recorded)
    out: dict[str, Any] = {"forget": forget, "feedback_error": feedback_error}
    if method == "bayes":
        rule, out["sharpness"] = decision_for(recorded)
        out["decision"] = resolved_decision(program, method, rule)
    return out


def _per_recording(
    program: Program, found: Sequence[Evidence], outcome: Outcome
) -> list[dict[str, Any]]:
    """Per recording: overlap before and after, and the band the repaired holes give."""
    from sortsketch.engine.interpreter import run_trace

    out = []
    for ev, before, after in zip(found, outcome.overlap_before, outcome.overlap_after,
                                 strict=True):
        ex = ev.example
        new = run_trace(
            program.admitting(outcome.holes), ex.inputs, ex.n_ticks, outcome.holes
        ).states
        out.append(
            {
                "name": ev.label,
                "overlap_before": before,
                "overlap_after": after,
                "repaired": segments(new),
            }
        )
    return out


def save_repair(
    result: RepairResult, out_dir: Path, behaviour: Behaviour | None = None
) -> dict[str, Any]:
    """Write a repair's holes and, after Bayes, its posterior, atomically.

    In a behaviour folder: its ``holes.json`` (the folder's ``{"holes": {...}}``)
    and ``posterior.npz``. An older ``posterior.npz`` is kept as
    :data:`REPLACED_POSTERIOR`, never lost: it may count interactions this
    repair did not see (a session's, from recordings not ticked). After Bayes
    it is copied there before the new one replaces it (the folder always has
    a posterior); after search it is moved there, since the folder's latest
    holes are the posterior's when there is one. Else ``PROGRAM.holes.json``
    (``{NAME: VALUE}``) and ``PROGRAM.posterior.npz`` in ``out_dir``.

    Returns:
        ``{"holes": path, "posterior": path or None}``, and
        ``"replaced_posterior"`` when an older one was kept aside.

    Raises:
        SortsketchError: the folder's ``holes.json``, ``posterior.npz`` or
            :data:`REPLACED_POSTERIOR` is there but not a regular file (before
            anything is written).
    """
    from sortsketch.atomic import check_replaceable, write_bytes_atomic, write_text_atomic
    from sortsketch.limits import read_input_bytes
    from sortsketch.repair.posterior import save_posterior

    saved: dict[str, Any] = {"holes": None, "posterior": None}
    b = behaviour
    if b is not None:
        replaced = b.folder / REPLACED_POSTERIOR
        for target in (b.holes, replaced):
            check_replaceable(target)
        older = check_replaceable(b.posterior) is not None
        kept = read_input_bytes(b.posterior, "posterior file") if older else None
        write_holes(b.holes, result.holes)
        saved["holes"] = str(b.holes)
        if kept is not None:
            write_bytes_atomic(replaced, kept)
            saved["replaced_posterior"] = str(replaced)
        if result.posterior is not None:
            save_posterior(b.posterior, result.posterior)
            saved["posterior"] = str(b.posterior)
        elif older:
            b.posterior.unlink()
        return saved
    holes_path = out_dir / f"{result.program.name}.holes.json"
    text = json.dumps({k: json_value(v) for k, v in result.holes.items()}, indent=2) + "\n"
    write_text_atomic(holes_path, text)
    saved["holes"] = str(holes_path)
    if result.posterior is not None:
        post_path = out_dir / f"{result.program.name}.posterior.npz"
        save_posterior(post_path, result.posterior)
        saved["posterior"] = str(post_path)
    return saved


__all__ = ["REPLACED_POSTERIOR", "RepairResult", "repair_recordings", "save_repair",
           "selected_entries"]
