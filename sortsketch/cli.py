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
from sortsketch.jsonvalues import json_number, json_value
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


def print_json(obj: Any) -> None:
    sys.stdout.write(json.dumps(obj, separators=(",", ":"), allow_nan=False) + "\n")


# shared argument handling -------------------------------------------------------


def bounded(
    kind: type[int] | type[float], low: float, high: float, *, above: bool = False
) -> Callable[[str], Any]:
    """An argparse ``type=``: a finite ``kind`` number in ``[low, high]`` (``(low, high]``
    with ``above``); anything else is a one-line usage error naming the range."""
    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        finite = not isinstance(value, float) or math.isfinite(value)
        if not finite or not (value > low if above else value >= low) or value > high:
            opening = "(" if above else "["
            raise argparse.ArgumentTypeError(
                f"{text} is outside {opening}{fmt_value(float(low))}, {fmt_value(float(high))}]"
            )
        return value

    parse.__name__ = kind.__name__  # argparse names the type in its messages
    return parse


SEED = bounded(int, 0, 2**32 - 1)
"""A random seed: numpy's generators take any non-negative integer; 32 bits is plenty."""
COUNT = bounded(int, 1, 100_000)
"""How many runs, iterations or traces."""
SECONDS = bounded(float, 0, 24 * 3600, above=True)
"""A duration in seconds: positive, at most a day."""
WINDOW_MS = bounded(float, 0, 3600 * 1000)
"""The correction window in ms: from 0 to an hour."""


def add_set_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="set a hole (repeatable), e.g. --set useAvgOp=true --set maxEngagedAngle=30",
    )


def add_window_flag(p: argparse.ArgumentParser) -> None:
    from sortsketch.repair.corrections import DEFAULT_WINDOW_MS

    p.add_argument(
        "--window-ms",
        type=WINDOW_MS,
        default=DEFAULT_WINDOW_MS,
        metavar="MS",
        help=f"how far back a Next tap corrects (default {DEFAULT_WINDOW_MS:g}, the paper's)",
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
    """``--set NAME=VALUE`` flags → the checked values of just the holes they name.

    Bind them over a base (``program.bind(...)`` for the sketch's initial holes, or a
    recording's own holes) with ``{**base, **parse_sets(...)}``.
    """
    overrides: dict[str, Any] = {}
    for item in sets:
        name, eq, text = item.partition("=")
        if not eq or not name:
            raise UsageError(f"--set takes NAME=VALUE, not '{item}'")
        overrides[name.strip()] = program.hole(name.strip()).parse_value(text.strip())
    return overrides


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
    from sortsketch.repair.pipeline import DEFAULT_MAX_GRID

    if program.grid_size > DEFAULT_MAX_GRID:
        warnings.warn(
            f"{program.filename}: the hole grid has {program.grid_size:.3g} points, more than "
            f"repair enumerates by default ({DEFAULT_MAX_GRID}); it will search for a local "
            "optimum (--algorithm coordinate), or raise --max-grid",
            stacklevel=1,
        )
    return 0


def cmd_trace(args: argparse.Namespace) -> int:
    from sortsketch.engine.interpreter import run_trace
    from sortsketch.traces import load_trace

    program = load(args.sketch)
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
    from sortsketch.language.rewrite import with_hole_values

    program = load(args.sketch)
    values = read_holes_file(program, args.holes)
    text = with_hole_values(program, values)
    if args.out:
        from sortsketch.atomic import write_text_atomic

        write_text_atomic(args.out, text)
    else:
        sys.stdout.write(text)
    return 0


def read_holes_file(program: Program, path: str) -> dict[str, Any]:
    """Hole values from a JSON file (``{NAME: VALUE}``, or ``repair --json`` output),
    or the MAP of a saved posterior (``.npz``)."""
    if path.endswith(".npz"):
        from sortsketch.repair.pipeline import holes_from_posterior, load_prior

        return holes_from_posterior(program, load_prior(program, path))
    from sortsketch.traces.recording import read_json_file

    data = read_json_file(path, "holes file")
    if isinstance(data, dict) and isinstance(data.get("holes"), dict):
        data = data["holes"]
    if not isinstance(data, dict):
        raise SortsketchError(f"{path}: expected a JSON object of hole values")
    return program.bind(data)


def cmd_import_js(args: argparse.Namespace) -> int:
    """Convert a recording of the authors' JavaScript implementation into our JSONL format."""
    from pathlib import Path

    from sortsketch.interop.jsimport import import_js_file

    summary = import_js_file(Path(args.file), Path(args.out))
    print(
        f"{args.out}: {summary.n_records} records in {len(summary.records_per_stream)} streams, "
        f"{summary.duration_ms / 1000:.1f} s from {args.file} "
        f"({summary.dropped_before_start} records before the start dropped)"
    )
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    from sortsketch.simulation.humans import simulate, sketch_for, write_simulation

    sim = simulate(args.task, np.random.default_rng(args.seed))
    write_simulation(sim, args.out, sketch_for(args.task))
    changes = sum(a != b for a, b in zip(sim.truth, sim.truth[1:], strict=False))
    print(
        f"{args.out}: {args.task}, {sim.n_ticks} ticks ({sim.n_ticks * sim.tick_ms / 1000:.1f} s), "
        f"{changes} ground-truth state changes"
    )
    return 0


def cmd_experiment(args: argparse.Namespace) -> int:
    from pathlib import Path

    from sortsketch import experiments

    out = Path(args.out or ("out/users" if args.which == "users" else "out/experiment"))
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a folder")
    if args.which == "adaptation":
        rows = experiments.adaptation(seed=args.seed)
        out.mkdir(parents=True, exist_ok=True)
        table = (experiments.adaptation_table(rows) + "\nBeside the paper's Table I:\n\n"
                 + experiments.adaptation_paper_table(rows))
        from sortsketch.atomic import write_text_atomic

        write_text_atomic(out / "adaptation.json", json.dumps(rows, indent=2) + "\n")
        write_text_atomic(out / "adaptation.md", table)
        sys.stdout.write(table)
        print(f"wrote {out / 'adaptation.json'}, {out / 'adaptation.md'}")
        return 0
    progress = sys.stderr.isatty()
    run: Callable[..., dict[str, Any]]
    if args.which == "users":
        tasks = experiments.check_user_tasks(args.tasks or experiments.USER_TASKS)
        if args.quick:
            config: Any = experiments.quick_users(tasks, args.seed)
        else:
            config = experiments.UsersConfig(
                tasks, args.people, args.iterations or 4, args.seed
            )
        run, write, render = experiments.run_users, experiments.write_users, experiments.users_table
    else:
        tasks = experiments.check_tasks(args.tasks or ["storytelling", "neck", "qa"])
        if args.quick:
            config = experiments.quick_config(tasks)
        else:
            config = experiments.Config(
                tasks, args.runs, args.iterations or 5, args.test_traces, args.seed
            )
        run = experiments.run_experiment
        write, render = experiments.write_results, experiments.markdown_table
    if args.dask:
        try:
            from distributed import Client
        except ImportError:
            raise UsageError("--dask needs the dask extra: pip install 'sortsketch[dask]'") from None
        try:
            client = Client(args.dask, timeout=10)
        except OSError as e:
            raise UsageError(f"cannot reach the Dask scheduler at {args.dask}: {e}") from None
        with client:
            results = run(config, client.get_executor(), progress)
    else:
        results = run(config, None, progress)
    paths = write(results, out)
    sys.stdout.write(render(results))
    print("wrote " + ", ".join(str(p) for p in paths))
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

    p = sub.add_parser("import-js", help="import a recording of the authors' JS implementation")
    p.add_argument("file", metavar="FILE.json", help="a recorded.json or sim.json")
    p.add_argument("--out", required=True, metavar="RECORDING.jsonl", help="the new recording")
    p.set_defaults(run=cmd_import_js)

    p = sub.add_parser("simulate", help="simulate a user for a bundled task; write a recording")
    p.add_argument("task", choices=("storytelling", "neck", "qa"))
    p.add_argument("--seed", type=SEED, default=0)
    p.add_argument("--out", required=True, metavar="FILE.jsonl")
    p.set_defaults(run=cmd_simulate)

    p = sub.add_parser("experiment", help="the paper's experiments")
    p.add_argument("which", choices=("simulation", "adaptation", "users"))
    p.add_argument("--runs", type=COUNT, default=64)
    p.add_argument("--iterations", type=COUNT, help="simulation: 5; users: 4")
    p.add_argument("--test-traces", type=COUNT, default=100)
    p.add_argument("--people", type=COUNT, default=10, help="users: simulated people per task")
    p.add_argument("--tasks", nargs="+", help="simulation: storytelling neck qa; users: neck qa")
    p.add_argument("--seed", type=SEED, default=0)
    p.add_argument("--out", metavar="DIR", help="default out/experiment (users: out/users)")
    p.add_argument("--quick", action="store_true", help="a small run (CI)")
    p.add_argument("--dask", metavar="ADDRESS", help="run on a Dask cluster")
    p.set_defaults(run=cmd_experiment)

    from sortsketch.review import add_review_command

    add_review_command(sub)
    __import__("sortsketch.runtime.commands").runtime.commands.add_runtime_commands(sub)
    __import__("sortsketch.behaviour.commands").behaviour.commands.add_behaviour_commands(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``sortsketch`` console script."""
    warnings.showwarning = _show_warning
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # a bad flag (one line already written) or --help
        return e.code if isinstance(e.code, int) else EXIT_USAGE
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
