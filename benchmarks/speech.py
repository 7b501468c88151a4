"""What the speaker model costs a grid run (``repair --speech model``).

For each bundled sketch that hears its own speech, on closed-loop simulated
sessions from the sketch's initial holes: one engine run over the whole grid
of the sketch as written (``sayFinished`` replayed) and of its speaking
rewrite (:mod:`sortsketch.repair.speech`), with numpy masks and with the
numba kernel (compiled before the timer: the kernel cache makes that a
once-per-machine cost). Median wall time over the sessions; each run is
checked to give the same state traces as the scalar interpreter at 5 grid
points, so a fast wrong answer does not count.

``.venv/bin/python benchmarks/speech.py [--quick] [--out FILE.json]``
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from sortsketch.engine import kernel
from sortsketch.engine.interpreter import run_trace
from sortsketch.engine.vectorized import VectorizedEngine
from sortsketch.language import Program, load
from sortsketch.repair.speech import durations_of, speaker_for
from sortsketch.simulation import run_closed_loop, user_for_task

TASKS = ("storytelling", "qa")


def sessions(task: str, count: int) -> list[tuple[dict[str, np.ndarray], int]]:
    """``count`` closed-loop sessions of ``task`` from its initial holes: inputs, ticks."""
    program = load(task)
    out = []
    for seed in range(count):
        run = run_closed_loop(program, user_for_task(task, np.random.default_rng(seed)))
        out.append((run.inputs, run.n_ticks))
    return out


def timed(program: Program, fsm: str, traces: list[tuple[dict[str, np.ndarray], int]]
          ) -> dict[str, Any]:
    """Median seconds of one grid run of ``program`` over ``traces``, checked."""
    engine = VectorizedEngine(program, fsm=fsm)  # type: ignore[arg-type]
    engine.run(*traces[0])  # compile (numba) and warm up outside the timer
    seconds = []
    for inputs, n_ticks in traces:
        started = time.perf_counter()
        grid_run = engine.run(inputs, n_ticks)
        seconds.append(time.perf_counter() - started)
        for k in np.random.default_rng(0).choice(engine.grid.size, 5, replace=False).tolist():
            want = run_trace(program, inputs, n_ticks, engine.grid.point(k)).states
            assert grid_run.states_of(k) == want, (program.name, fsm, k)
    return {"seconds": statistics.median(seconds), "grid": engine.grid.size,
            "distinct": grid_run.n_distinct}


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print a Markdown table and write the JSON results."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--quick", action="store_true", help="2 sessions, numpy only")
    parser.add_argument("--out", type=Path, default=None, help="write results as JSON")
    args = parser.parse_args(argv)
    fsms = ["numpy"] + (["numba"] if kernel.available() and not args.quick else [])
    rows = []
    for task in TASKS:
        program = load(task)
        traces = sessions(task, 2 if args.quick else 8)
        speaker = speaker_for(program)
        speaking = [(speaker.inputs(inputs, durations_of(program, speaker, inputs, n)), n)
                    for inputs, n in traces]
        for fsm in fsms:
            plain = timed(program, fsm, traces)
            model = timed(speaker.program, fsm, speaking)
            rows.append({"task": task, "fsm": fsm, "grid": plain["grid"],
                         "distinct": plain["distinct"], "recorded_s": plain["seconds"],
                         "model_s": model["seconds"]})
    print("| task | FSM | grid | distinct keys | replayed (s) | speaker model (s) |")
    print("| --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['task']} | {r['fsm']} | {r['grid']} | {r['distinct']} | "
              f"{r['recorded_s']:.3f} | {r['model_s']:.3f} |")
    if args.out is not None:
        args.out.write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
