"""``import-js`` and ``simulate``: recordings from the authors' JavaScript implementation
and from a simulated user."""

from __future__ import annotations

import argparse
from typing import Any

from sortsketch.cli.flags import SEED

__all__ = ["SENSOR_MODELS", "cmd_import_js", "cmd_simulate", "register"]

SENSOR_MODELS = ("paper", "realistic")
"""``simulate --sensors`` choices: the simulator's own list
(:data:`sortsketch.simulation.scenario.SENSOR_MODELS`, checked equal in the tests), written
out so that building the parser does not import the simulator."""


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
    """Simulate a user for a bundled task; write the recording and summarize it."""
    import numpy as np

    from sortsketch.simulation.humans import simulate, sketch_for, write_simulation

    sim = simulate(args.task, np.random.default_rng(args.seed), sensors=args.sensors)
    write_simulation(sim, args.out, sketch_for(args.task))
    changes = sum(a != b for a, b in zip(sim.truth, sim.truth[1:], strict=False))
    print(
        f"{args.out}: {args.task}, {sim.n_ticks} ticks ({sim.n_ticks * sim.tick_ms / 1000:.1f} s), "
        f"{changes} ground-truth state changes, {sim.sensors} sensors"
    )
    return 0


def register(sub: Any) -> None:
    """Register ``import-js`` and ``simulate`` on the CLI's sub-parsers."""
    p = sub.add_parser("import-js", help="import a recording of the authors' JS implementation")
    p.add_argument("file", metavar="FILE.json", help="a recorded.json or sim.json")
    p.add_argument("--out", required=True, metavar="RECORDING.jsonl", help="the new recording")
    p.set_defaults(run=cmd_import_js)

    p = sub.add_parser("simulate", help="simulate a user for a bundled task; write a recording")
    p.add_argument("task", choices=("storytelling", "neck", "qa"))
    p.add_argument("--seed", type=SEED, default=0)
    p.add_argument("--out", required=True, metavar="FILE.jsonl")
    p.add_argument("--sensors", choices=SENSOR_MODELS, default="paper",
                   help="the sensor model: paper (the default: values drawn per intention, as "
                        "the paper's simulator) or realistic (speech pauses and dropouts too)")
    p.set_defaults(run=cmd_simulate)
