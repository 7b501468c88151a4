"""Benchmark of repair past enumeration, and of small-grid repair speed.

``.venv/bin/python benchmarks/scalable.py [--quick] [--out FILE.json]``

1. **Large grids** (:mod:`museum`: the museum guide with 10, 20 and 30
   holes): targets are the sketch's state traces under the true holes
   (:data:`museum.TRUTH`) on generated visitors (900 ticks = 90 s each);
   repair starts from the sketch's initial holes and goes through the one
   pipeline (:func:`sortsketch.repair.pipeline.repair`, ``--method search``
   and ``bayes``), which picks coordinate ascent on these grids. Reported:
   training overlap (mean over the training traces), held-out overlap against
   the true setting (5 other visitors' traces: the repaired holes' states
   against the true holes'), wall time of the repair, engine evaluations,
   and the peak RSS of the process (each measurement runs in a fresh
   subprocess; ``ru_maxrss`` includes Python, numpy and numba).
2. **Small grids** (``neck-reference``, 3564 points x 153 ticks, the authors'
   recording): the first repair in a fresh process, imports and kernel load
   included, and the warm repair (median of 20) in that process.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RECORDED = ROOT / "tests" / "data" / "traces" / "reference-js" / "recorded.json"
TAPS = ("nextTapped", "goBackTapped", "doneTapped")
N_TICKS = 900
HELD_OUT = 5


def large(n_holes: int, n_traces: int, method: str, n_ticks: int) -> dict[str, Any]:
    """One repair of the museum guide (runs in its own process)."""
    import numpy as np

    sys.path.insert(0, str(HERE))
    from museum import TRUTH, museum_source, visitor_inputs

    from sortsketch.engine.interpreter import run_trace
    from sortsketch.language import compile_source
    from sortsketch.repair import Example
    from sortsketch.repair.corrections import overlap
    from sortsketch.repair.pipeline import repair

    program = compile_source(museum_source(n_holes), f"museum{n_holes}.sks")
    truth = program.bind({h.name: TRUTH[h.name] for h in program.holes})

    def example(seed: int) -> Example:
        inputs = visitor_inputs(np.random.default_rng(seed), n_ticks)
        return Example(inputs, n_ticks, run_trace(program, inputs, n_ticks, truth).states)

    train = [example(seed) for seed in range(n_traces)]
    held = [example(1000 + seed) for seed in range(HELD_OUT)]
    started = time.perf_counter()
    outcome = repair(program, train, method=method)  # type: ignore[arg-type]
    seconds = time.perf_counter() - started
    found = program.bind(outcome.holes)
    held_out = [
        overlap(run_trace(program, ex.inputs, n_ticks, found).states, ex.target) for ex in held
    ]
    return {
        "holes": n_holes,
        "grid_size": float(program.grid_size),
        "traces": n_traces,
        "ticks": n_ticks,
        "method": method,
        "algorithm": outcome.algorithm,
        "train_before": float(np.mean(outcome.overlap_before)),
        "train": float(np.mean(outcome.overlap_after)),
        "train_min": float(np.min(outcome.overlap_after)),
        "held_out": float(np.mean(held_out)),
        "held_out_min": float(np.min(held_out)),
        "seconds": seconds,
        "evaluations": outcome.evaluations,
        "wrong_holes": sum(outcome.holes[n] != truth[n] for n in truth),
    }


def small(repeats: int) -> dict[str, Any]:
    """neck-reference: first repair in this (fresh) process, then warm repairs."""
    started = time.perf_counter()
    import tempfile

    import numpy as np

    from sortsketch.interop.jsimport import import_js_file
    from sortsketch.language import load
    from sortsketch.repair.pipeline import load_evidence, repair

    imported = time.perf_counter()
    program = load("neck-reference")
    with tempfile.TemporaryDirectory() as tmp:
        recording = Path(tmp) / "recorded.jsonl"
        import_js_file(RECORDED, recording)
        evidence = load_evidence(program, recording, target_path=recording, without=TAPS)
    loaded = time.perf_counter()
    first = repair(program, [evidence.example], method="search")
    done = time.perf_counter()
    warm = []
    for _ in range(repeats):
        t = time.perf_counter()
        repair(program, [evidence.example], method="search")
        warm.append(time.perf_counter() - t)
    # once numba is loaded in the process (a long-running review server or session
    # loop that has warmed it), the engine steps even small grids with the kernel
    t = time.perf_counter()
    import numba  # noqa: F401

    repair(program, [evidence.example], method="search")
    warm_up = time.perf_counter() - t
    warm_kernel = []
    for _ in range(repeats):
        t = time.perf_counter()
        repair(program, [evidence.example], method="search")
        warm_kernel.append(time.perf_counter() - t)
    return {
        "sketch": "neck-reference",
        "grid_size": program.grid_size,
        "ticks": evidence.example.n_ticks,
        "holes": first.holes,
        "first_process_seconds": done - started,
        "first_repair_seconds": done - loaded,
        "import_seconds": imported - started,
        "warm_median_seconds": float(np.median(warm)),
        "warm_min_seconds": float(np.min(warm)),
        "kernel_warm_up_seconds": warm_up,
        "warm_kernel_median_seconds": float(np.median(warm_kernel)),
    }


def _child(kind: str, *args: Any) -> dict[str, Any]:
    """Run one measurement in a fresh interpreter; add its peak RSS."""
    code = (
        "import json, resource, sys\n"
        f"sys.path.insert(0, {str(HERE)!r})\n"
        "import scalable\n"
        f"out = scalable.{kind}(*{list(args)!r})\n"
        "out['peak_mb'] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024\n"
        "print(json.dumps(out))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    result: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="20 holes, 5 traces, search only")
    parser.add_argument("--out", metavar="FILE.json")
    args = parser.parse_args(argv)
    rows: list[dict[str, Any]] = []
    small_row = _child("small", 20)
    print(json.dumps(small_row), flush=True)
    plan = (
        [(20, 5, "search")] if args.quick else
        [(n, t, m) for n in (10, 20, 30) for t in (1, 5) for m in ("search", "bayes")]
    )
    for n_holes, n_traces, method in plan:
        row = _child("large", n_holes, n_traces, method, N_TICKS)
        rows.append(row)
        print(json.dumps(row), flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps({"small": small_row, "large": rows}, indent=1) + "\n")
    print(f"peak RSS of this process: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
