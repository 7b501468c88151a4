"""``correct``, ``repair`` and ``apply``: feedback taps to a corrected trace, to new holes,
to a sketch with those holes as its initial values."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from sortsketch.cli.flags import (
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
from sortsketch.language import Program, load

__all__ = ["cmd_apply", "cmd_correct", "cmd_repair", "register"]


def _evidence_args(program: Program, args: argparse.Namespace) -> list[Any]:
    """Each INPUT's evidence (see :mod:`sortsketch.repair.pipeline`), with its
    ``--target`` or ``--corrections`` file when given (once per INPUT)."""
    from sortsketch.repair.pipeline import load_evidence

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
        )
        for i, path in enumerate(inputs)
    ]


def cmd_correct(args: argparse.Namespace) -> int:
    """Print the corrected state trace that a recording's feedback taps ask for."""
    program = load(args.sketch)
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

    program = load(args.sketch)
    evidence = _evidence_args(program, args)
    outcome = repair_files(
        program,
        evidence,
        method=args.method,
        prior_path=args.prior,
        save_path=args.save_posterior,
        algorithm=args.algorithm,
        max_grid=args.max_grid,
    )
    if args.json:
        print_json(
            {
                "method": outcome.method,
                "algorithm": outcome.algorithm,
                "guarantee": outcome.guarantee,
                "verdict": outcome.verdict,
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
    width = max([len(h.name) for h in program.holes] + [4])
    for name, value in outcome.holes.items():
        mark = "   (changed)" if name in outcome.changed_names else ""
        print(f"  {name:<{width}}  {fmt_value(outcome.old[name]):>8} -> {fmt_value(value):<8}{mark}")
    for ev, b, a in zip(evidence, outcome.overlap_before, outcome.overlap_after, strict=True):
        print(f"  overlap {ev.label}: {b:.3f} -> {a:.3f}")
    return 0


def cmd_apply(args: argparse.Namespace) -> int:
    """Write the sketch with the given hole values as its initial ones (stdout or ``--out``)."""
    from sortsketch.language.rewrite import with_hole_values
    from sortsketch.repair.holes import read_holes_file

    program = load(args.sketch)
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
