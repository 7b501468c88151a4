"""The ``sortsketch`` command line.

Each sub-command is a small function over the library; this module only parses
arguments, prints results and maps every user error (:class:`SortsketchError`)
to one line on stderr and exit status 2. Sketch errors keep their source line
and caret.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import warnings
from collections.abc import Callable, Sequence
from typing import Any, NoReturn

import numpy as np

from sortsketch.errors import SortsketchError, UsageError
from sortsketch.language import Program, load

EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    """argparse that reports a bad flag in one line (exit 2), without the usage block."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{self.prog}: error: {message} (see --help)\n")
        raise SystemExit(EXIT_USAGE)


def _show_warning(
    message: Warning | str,
    category: type[Warning],
    filename: str,
    lineno: int,
    file: Any = None,
    line: str | None = None,
) -> None:
    sys.stderr.write(f"sortsketch: warning: {message}\n")


def fmt_value(v: object) -> str:
    """A hole or signal value as it is written in a sketch."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return str(int(v)) if v.is_integer() and abs(v) < 1e15 else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    return str(v)


def fmt_ms(t: float) -> str:
    return str(int(t)) if float(t).is_integer() else f"{t:g}"


def json_value(v: Any) -> Any:
    """A value as JSON: NaN/inf become null; numpy scalars become Python ones."""
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def print_json(obj: Any) -> None:
    sys.stdout.write(json.dumps(obj, separators=(",", ":"), allow_nan=False) + "\n")


# shared argument handling -------------------------------------------------------


def add_set_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="set a hole (repeatable), e.g. --set useAvgOp=true --set maxEngagedAngle=30",
    )


def add_without_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--without",
        action="append",
        default=[],
        metavar="INPUT",
        help="run as if this input never fired / were absent (repeatable)",
    )


def parse_sets(program: Program, sets: Sequence[str]) -> dict[str, Any]:
    """``--set NAME=VALUE`` flags → checked hole values, in declaration order."""
    overrides: dict[str, Any] = {}
    for item in sets:
        name, eq, text = item.partition("=")
        if not eq or not name:
            raise UsageError(f"--set takes NAME=VALUE, not '{item}'")
        overrides[name.strip()] = program.hole(name.strip()).parse_value(text.strip())
    return program.bind(overrides)


def load_input(program: Program, path: str, without: Sequence[str] = ()) -> Any:
    from sortsketch.traces import load_trace

    return load_trace(path, program.inputs, program.tick_ms, without=without)


def states_of(program: Program, trace: Any, holes: dict[str, Any]) -> list[str]:
    from sortsketch.engine.interpreter import run_trace

    return run_trace(program, trace.inputs, trace.n_ticks, holes).states


def print_timeline(program: Program, states: Sequence[str]) -> None:
    out = sys.stdout
    for t, s in enumerate(states):
        out.write(f"{fmt_ms(t * program.tick_ms)},{s}\n")


# commands ----------------------------------------------------------------------


def cmd_check(args: argparse.Namespace) -> int:
    program = load(args.sketch)
    holes = ", ".join(f"{h.name}={fmt_value(h.init)} ({len(h.grid)} values)" for h in program.holes)
    print(
        f"{program.filename}: ok: program {program.name}, {len(program.states)} states, "
        f"{len(program.inputs)} inputs, {len(program.holes)} holes"
        + (f" [{holes}]" if holes else "")
        + f", grid {program.grid_size} points, tick {fmt_ms(program.tick_ms)} ms"
    )
    return 0


def cmd_trace(args: argparse.Namespace) -> int:
    program = load(args.sketch)
    holes = parse_sets(program, args.sets)
    trace = load_input(program, args.input, args.without)
    states = states_of(program, trace, holes)
    if args.json:
        print_json(
            {
                "tick_ms": program.tick_ms,
                "holes": {k: json_value(v) for k, v in holes.items()},
                "states": states,
            }
        )
    else:
        print_timeline(program, states)
    return 0


def corrected_trace(
    program: Program,
    trace: Any,
    holes: dict[str, Any],
    window_ms: float,
    corrections_path: str | None,
) -> tuple[list[str], list[str]]:
    """``(states, corrected)``: the trace to correct and its correction.

    The trace to correct is the input's recorded ``state`` if it has one, else
    the sketch's own trace on it. Implicit correction comes first, then the
    programmer's corrections file (if any) on top.
    """
    from sortsketch.corrections import (
        apply_corrections,
        implicit_correction,
        load_corrections,
        window_ticks,
    )

    if trace.states is not None:
        unknown = sorted(set(trace.states) - set(program.states))
        if unknown:
            raise SortsketchError(
                f"{trace.path}: recorded state \"{unknown[0]}\" is not a state of {program.name}"
            )
        states = list(trace.states)
    else:
        states = states_of(program, trace, holes)
    feedback = [(kind, trace.inputs[name]) for name, kind in program.feedback]
    corrected = implicit_correction(states, feedback, window_ticks(window_ms, program.tick_ms))
    if corrections_path is not None:
        corrected = apply_corrections(
            corrected, load_corrections(corrections_path), program.tick_ms, program.states
        )
    return states, corrected


def cmd_correct(args: argparse.Namespace) -> int:
    program = load(args.sketch)
    holes = parse_sets(program, args.sets)
    trace = load_input(program, args.input, args.without)
    states, corrected = corrected_trace(program, trace, holes, args.window_ms, args.corrections)
    if args.json:
        print_json({"tick_ms": program.tick_ms, "states": states, "corrected": corrected})
    else:
        print_timeline(program, corrected)
    return 0


# parser ------------------------------------------------------------------------

Command = Callable[[argparse.Namespace], int]


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="sortsketch",
        description="Write social-robot behaviours as sketches; repair them from user feedback.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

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

    p = sub.add_parser("correct", help="derive the corrected state trace from feedback taps")
    p.add_argument("sketch", metavar="SKETCH")
    p.add_argument("input", metavar="INPUT")
    p.add_argument("--window-ms", type=float, default=2000.0, metavar="MS")
    p.add_argument("--corrections", metavar="FILE", help="programmer corrections (JSON)")
    add_set_flag(p)
    add_without_flag(p)
    p.add_argument("--json", action="store_true")
    p.set_defaults(run=cmd_correct)

    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``sortsketch`` console script."""
    warnings.showwarning = _show_warning
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.run(args))
    except SortsketchError as e:
        message = str(e)
        if "error:" not in message.split("\n", 1)[0]:
            message = f"sortsketch: error: {message}"
        sys.stderr.write(message + "\n")
        return EXIT_USAGE
    except KeyboardInterrupt:
        sys.stderr.write("sortsketch: interrupted\n")
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())
