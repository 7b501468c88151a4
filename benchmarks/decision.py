"""What the expected-overlap decision costs a repair (``repair --decision expected``).

For each bundled task (and storytelling on a finer grid, :data:`FINE`), on
closed-loop simulated sessions from the sketch's
initial holes: one Bayes repair of the session's implicit correction choosing
the posterior's mode, and one choosing the holes of highest expected overlap
(:mod:`sortsketch.repair.decision`), both with a warm engine (compiled before
the timer). Median wall time over the sessions, as the repair's own clock
reads it (scoring and choice; reading the recording is not counted).

``.venv/bin/python benchmarks/decision.py [--quick] [--out FILE.json]``
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path
from typing import Any

import numpy as np

import sortsketch.sketches
from sortsketch.language import Program, compile_source, load
from sortsketch.repair.exhaustive import engine_for
from sortsketch.repair.pipeline import evidence_of, repair
from sortsketch.simulation import run_closed_loop, user_for_task

TASKS = ("storytelling", "neck", "qa")

FINE = "storytelling-fine"
"""Storytelling with its windows in 100 ms and its speaking level in 2.5 dB steps
(222,264 points, the size where an enumerated grid's choice costs most)."""


def sketch(name: str) -> Program:
    """A bundled task's sketch, or :data:`FINE`'s."""
    if name != FINE:
        return load(name)
    text = (Path(sortsketch.sketches.__file__).parent / "storytelling.sks").read_text()
    text = text.replace("uniform(0, 2000, step=200)", "uniform(0, 2000, step=100)")
    text = text.replace("uniform(-90, -40, step=5)", "uniform(-90, -40, step=2.5)")
    return compile_source(text, f"{FINE}.sks")


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print a Markdown table and write the JSON results."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--quick", action="store_true", help="2 sessions per task")
    parser.add_argument("--out", type=Path, default=None, help="write results as JSON")
    args = parser.parse_args(argv)
    rows: list[dict[str, Any]] = []
    for name in (*TASKS, FINE):
        task = "storytelling" if name == FINE else name
        program = sketch(name)
        engine = engine_for(program)
        seconds: dict[str, list[float]] = {"map": [], "expected": []}
        for seed in range(2 if args.quick else 8):
            run = run_closed_loop(program, user_for_task(task, np.random.default_rng(seed)))
            example = evidence_of(program, run.inputs, run.n_ticks, label=f"{task} {seed}",
                                  states=run.states,
                                  holes=program.initial_holes()).example
            repair(program, [example], engine=engine)  # warm the engine outside the timer
            for decision in seconds:
                outcome = repair(program, [example], engine=engine, decision=decision)  # type: ignore[arg-type]
                seconds[decision].append(outcome.seconds)
        row = {"task": name, "grid": engine.grid.size,
               **{k: statistics.median(v) for k, v in seconds.items()}}
        rows.append(row)
    print("| task | grid points | mode (s) | expected overlap (s) |")
    print("| --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['task']} | {r['grid']} | {r['map']:.3f} | {r['expected']:.3f} |")
    if args.out is not None:
        args.out.write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
