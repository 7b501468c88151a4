"""``check`` and ``trace``: a sketch summarized, a sketch run on an input trace."""

from __future__ import annotations

import argparse
import warnings
from typing import Any

from sortsketch.cli.behaviour import load_sketch
from sortsketch.cli.flags import (
    add_set_flag,
    add_without_flag,
    fmt_ms,
    fmt_value,
    parse_sets,
    print_json,
    print_timeline,
)
from sortsketch.jsonvalues import json_number, json_value

__all__ = ["cmd_check", "cmd_trace", "register"]


def cmd_check(args: argparse.Namespace) -> int:
    """Check a sketch; print a one-line summary (a warning if its grid is too big to enumerate)."""
    program = load_sketch(args.sketch)
    holes = ", ".join(f"{h.name}={fmt_value(h.init)} ({len(h.grid)} values)" for h in program.holes)
    print(
        f"{program.filename}: ok: program {program.name}, {len(program.states)} states, "
        f"{len(program.inputs)} inputs, {len(program.holes)} holes"
        + (f" [{holes}]" if holes else "")
        + f", grid {program.grid_size} points, tick {fmt_ms(program.tick_ms)} ms"
    )
    from sortsketch.repair.algorithm import DEFAULT_MAX_GRID

    if program.grid_size > DEFAULT_MAX_GRID:
        warnings.warn(
            f"{program.filename}: the hole grid has {program.grid_size:.3g} points, more than "
            f"repair enumerates by default ({DEFAULT_MAX_GRID}); it will search for a local "
            "optimum (--algorithm coordinate), or raise --max-grid",
            stacklevel=1,
        )
    return 0


def cmd_trace(args: argparse.Namespace) -> int:
    """Run a sketch on an input trace; print its state timeline (CSV, or JSON)."""
    from sortsketch.engine.interpreter import run_trace
    from sortsketch.traces import load_trace

    program = load_sketch(args.sketch)
    holes = program.bind(parse_sets(program, args.sets))
    trace = load_trace(args.input, program.inputs, program.tick_ms, without=args.without)
    states = run_trace(program, trace.inputs, trace.n_ticks, holes).states
    if args.json:
        print_json(
            {
                "tick_ms": json_number(program.tick_ms),
                "holes": {k: json_value(v) for k, v in holes.items()},
                "states": states,
            }
        )
    else:
        print_timeline(program, states)
    return 0


def register(sub: Any) -> None:
    """Register ``check`` and ``trace`` on the CLI's sub-parsers."""
    p = sub.add_parser("check", help="check a sketch and summarize it")
    p.add_argument("sketch", metavar="SKETCH", help="a .sks file or a bundled sketch's name")
    p.set_defaults(run=cmd_check)

    p = sub.add_parser("trace", help="run a sketch on an input trace; print its state timeline")
    p.add_argument("sketch", metavar="SKETCH")
    p.add_argument("input", metavar="INPUT", help="a .csv tick table or .jsonl recording")
    add_set_flag(p)
    add_without_flag(p)
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(run=cmd_trace)
