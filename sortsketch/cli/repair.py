"""``correct``, ``repair`` and ``apply``: feedback taps to a corrected trace, to new holes,
to a sketch with those holes as its initial values."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from sortsketch.cli.behaviour import load_sketch
from sortsketch.cli.flags import (
    add_robust_flags,
    add_set_flag,
    add_window_flag,
    add_without_flag,
    bounded,
    fmt_value,
    parse_sets,
    print_json,
    print_timeline,
)
from sortsketch.errors import UsageError
from sortsketch.jsonvalues import json_number, json_value
from sortsketch.language import Program

__all__ = ["cmd_apply", "cmd_correct", "cmd_repair", "register"]


def _evidence_args(program: Program, args: argparse.Namespace) -> list[Any]:
    """Each INPUT's evidence (see :mod:`sortsketch.repair.evidence`), with its
    ``--target`` or ``--corrections`` file when given (once per INPUT)."""
    from sortsketch.repair.evidence import load_evidence

    inputs = args.inputs if hasattr(args, "inputs") else [args.input]
    per_input: dict[str, list[str | None]] = {}
    for flag in ("target", "corrections"):
        given = getattr(args, flag, None) or []
        if isinstance(given, str):
            given = [given]
        if given and len(given) != len(inputs):
            raise UsageError(
                f"give --{flag} once per INPUT ({len(inputs)} inputs, {len(given)} {flag} files)"
            )
        per_input[flag] = list(given) or [None] * len(inputs)
    overrides = parse_sets(program, args.sets)
    return [
        load_evidence(
            program,
            path,
            target_path=per_input["target"][i],
            corrections_path=per_input["corrections"][i],
            window_ms=args.window_ms,
            without=args.without,
            keep_feedback=getattr(args, "keep_feedback", False),
            holes=overrides or None,
            feedback_model=getattr(args, "feedback_model", "window"),
            delays=getattr(args, "delay_prior", None),
            speech=getattr(args, "speech", "recorded"),
        )
        for i, path in enumerate(inputs)
    ]


def cmd_correct(args: argparse.Namespace) -> int:
    """Print the corrected state trace that a recording's feedback taps ask for."""
    program = load_sketch(args.sketch)
    (evidence,) = _evidence_args(program, args)
    corrected = list(evidence.example.target)
    if args.json:
        print_json(
            {
                "tick_ms": json_number(program.tick_ms),
                "states": evidence.recorded,
                "corrected": corrected,
            }
        )
    else:
        print_timeline(program, corrected)
    return 0


def _count(n: int) -> str:
    """A grid size: in full up to a billion, else as ``4.12e+21``."""
    return str(n) if n < 10**9 else f"{n:.3g}"


def cmd_repair(args: argparse.Namespace) -> int:
    """Repair the holes from the inputs' desired traces; print the old and new values."""
    from sortsketch.repair.pipeline import repair_files

    program = load_sketch(args.sketch)
    args.delay_prior = _delay_prior(program, args)
    evidence = _evidence_args(program, args)
    outcome = repair_files(
        program,
        evidence,
        method=args.method,
        prior_path=args.prior,
        save_path=args.save_posterior,
        algorithm=args.algorithm,
        max_grid=args.max_grid,
        forget=args.forget,
        feedback_error=args.feedback_error,
        speech=args.speech,
        decision=args.decision,
        sharpness=args.sharpness,
    )
    delays_saved = _save_delays(program, args, evidence, outcome)
    if args.json:
        print_json(
            {
                "method": outcome.method,
                "algorithm": outcome.algorithm,
                "guarantee": outcome.guarantee,
                "verdict": outcome.verdict,
                "decision": outcome.decision,
                "holes": {k: json_value(v) for k, v in outcome.holes.items()},
                "old_holes": {k: json_value(v) for k, v in outcome.old.items()},
                "changed": outcome.changed_names,
                "overlap": outcome.overlap_after,
                "overlap_before": outcome.overlap_before,
                "grid_size": outcome.grid_size,
                "seconds": outcome.seconds,
            }
        )
        return 0
    if outcome.verdict == "nothing to repair":
        print(f"nothing to repair in {program.name}: the current holes already give the desired "
              "trace on every input (no taps or corrections ask for a change); holes"
              + (" and posterior" if args.save_posterior else "") + " unchanged")
    elif outcome.verdict == "kept":
        print(f"kept the holes of {program.name}: they are among the best of "
              f"{_count(outcome.grid_size)} grid points by {args.method} ({outcome.algorithm}, "
              f"{outcome.seconds:.3f} s)")
    else:
        print(f"repaired {program.name} by {args.method} over {_count(outcome.grid_size)} grid "
              f"points ({outcome.algorithm}) in {outcome.seconds:.3f} s")
    if outcome.verdict != "nothing to repair":
        print(f"  algorithm: {outcome.algorithm}: {outcome.guarantee}")
    if outcome.decision is not None:
        assert outcome.posterior is not None  # a Bayes repair that chose
        beta = outcome.posterior.settings.get("expected_sharpness")
        print("  decision: " + ("the posterior's mode (MAP)" if beta is None else
                                f"the best expected overlap of the most probable points (β = {beta:g})"))
    width = max([len(h.name) for h in program.holes] + [4])
    for name, value in outcome.holes.items():
        mark = "   (changed)" if name in outcome.changed_names else ""
        print(f"  {name:<{width}}  {fmt_value(outcome.old[name]):>8} -> {fmt_value(value):<8}{mark}")
    for ev, b, a in zip(evidence, outcome.overlap_before, outcome.overlap_after, strict=True):
        print(f"  overlap {ev.label}: {b:.3f} -> {a:.3f}")
    if delays_saved is not None:
        print(f"  delays: median {delays_saved[0].median_ms():g} ms over "
              f"{delays_saved[0].taps} taps, saved to {delays_saved[1]}")
    return 0


def _delay_prior(program: Program, args: argparse.Namespace) -> Any:
    """``--feedback-model credit``'s delay prior: ``--delays FILE``, else the one beside
    ``--prior`` if there is one, else ``None`` (the broad prior)."""
    if args.feedback_model != "credit":
        if args.delays is not None:
            raise UsageError("--delays needs --feedback-model credit")
        return None
    import os

    from sortsketch.repair.credit import delay_path, load_delay_prior

    path = args.delays
    if path is None and args.prior is not None and os.path.lexists(delay_path(args.prior)):
        path = delay_path(args.prior)
    return None if path is None else load_delay_prior(path, program.tick_ms)


def _save_delays(program: Program, args: argparse.Namespace, evidence: list[Any],
                 outcome: Any) -> Any:
    """With credit and ``--save-posterior FILE``, the delay prior refined by the repaired
    holes, saved beside it (``FILE.delays.json``); ``(prior, path)`` or ``None``."""
    if args.feedback_model != "credit" or args.save_posterior is None:
        return None
    if outcome.verdict == "nothing to repair":
        return None
    from sortsketch.repair.credit import delay_path, save_delay_prior
    from sortsketch.repair.evidence import refine_delays
    from sortsketch.repair.speech import speaker_for

    # the delays are read off the repaired holes' traces as repair scored them
    scored = speaker_for(program).program if args.speech == "model" else program
    refined = refine_delays(scored, evidence, outcome.holes, args.delay_prior)
    path = delay_path(args.save_posterior)
    save_delay_prior(path, refined)
    return refined, path


def cmd_apply(args: argparse.Namespace) -> int:
    """Write the sketch with the given hole values as its initial ones (stdout or ``--out``)."""
    from sortsketch.language.rewrite import with_hole_values
    from sortsketch.repair.holes import read_holes_file

    program = load_sketch(args.sketch)
    values = read_holes_file(program, args.holes)
    text = with_hole_values(program, values)
    if args.out:
        from sortsketch.atomic import write_text_atomic

        write_text_atomic(args.out, text)
    else:
        sys.stdout.write(text)
    return 0


def register(sub: Any) -> None:
    """Register ``correct``, ``repair`` and ``apply`` on the CLI's sub-parsers."""
    p = sub.add_parser("correct", help="derive the corrected state trace from feedback taps")
    p.add_argument("sketch", metavar="SKETCH")
    p.add_argument("input", metavar="INPUT")
    add_window_flag(p)
    p.add_argument("--corrections", metavar="FILE", help="programmer corrections (JSON)")
    add_set_flag(p)
    add_without_flag(p)
    p.add_argument("--json", action="store_true")
    p.set_defaults(run=cmd_correct)

    p = sub.add_parser("repair", help="repair the holes from desired state traces")
    p.add_argument("sketch", metavar="SKETCH")
    p.add_argument("inputs", metavar="INPUT", nargs="+", help=".csv or .jsonl traces")
    p.add_argument("--method", choices=("bayes", "search"), default="bayes")
    p.add_argument("--target", action="append", default=[], metavar="FILE",
                   help="desired trace per INPUT (CSV t,state; JSON list; .jsonl state stream)")
    add_window_flag(p)
    p.add_argument("--corrections", action="append", default=[], metavar="FILE",
                   help="programmer corrections (JSON) per INPUT, on top of the implicit ones")
    p.add_argument("--prior", metavar="FILE", help="a saved posterior to start from")
    p.add_argument("--save-posterior", metavar="FILE")
    p.add_argument("--feedback-model", choices=("window", "credit"), default="window",
                   help="how a Next tap becomes a desired trace: Alg. 1's --window-ms "
                   "(default), or credit assignment over the person's delay")
    p.add_argument("--delays", metavar="FILE", help="credit: the delay prior to start from "
                   "(default: the one beside --prior, else uniform over 0.5-4 s); the refined "
                   "one is saved beside --save-posterior as FILE.delays.json")
    p.add_argument("--speech", choices=("recorded", "model"), default="recorded",
                   help="how a re-run candidate hears sayFinished: as recorded (default), or "
                   "from its own say outputs, timed as the recording's (an enumerated grid)")
    p.add_argument("--algorithm", choices=("auto", "exhaustive", "coordinate"), default="auto",
                   help="exhaustive (exact) up to --max-grid points, coordinate ascent beyond "
                   "(auto, the default), or either one forced")
    from sortsketch.language.limits import MAX_GRID_POINTS

    p.add_argument("--max-grid", type=bounded(int, 1, MAX_GRID_POINTS), default=None,
                   metavar="N", help="largest grid enumerated exactly (default 300000)")
    p.add_argument(
        "--keep-feedback",
        action="store_true",
        help="score candidates with the feedback taps still in the inputs (default: removed "
        "when the target is the implicit correction)",
    )
    add_robust_flags(p)
    add_set_flag(p)
    add_without_flag(p)
    p.add_argument("--json", action="store_true")
    p.set_defaults(run=cmd_repair)

    p = sub.add_parser("apply", help="write the sketch with repaired holes as initial values")
    p.add_argument("sketch", metavar="SKETCH")
    p.add_argument("--holes", required=True, metavar="FILE",
                   help="JSON {NAME: VALUE}, repair --json output, or a posterior .npz")
    p.add_argument("--out", metavar="FILE", help="write here (default: stdout)")
    p.set_defaults(run=cmd_apply)
