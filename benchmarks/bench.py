"""Benchmark of the vectorized engine and repair on the bundled sketches.

For each bundled sketch and grids of about 10^3 .. 10^6 points (each numeric
hole re-gridded to ``b`` evenly spaced values of its declared range, bool and
categorical holes kept), on synthetic 60-second sessions (600 ticks), it
measures one Bayes update (engine run + overlap + posterior) and search over 1
to 5 traces. Every measurement runs in a fresh subprocess, so the reported
peak memory (``resource.getrusage(RUSAGE_SELF).ru_maxrss``: the whole
process's peak RSS, interpreter and numpy included) belongs to it alone.
The scalar interpreter is timed on a few grid points in the same subprocess
and extrapolated to the whole grid (``scalar_s_extrapolated``).

Usage: ``python benchmarks/bench.py [--quick] [--out FILE.json]``.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import subprocess
import sys
import time
from typing import Any

import numpy as np

from sortsketch.engine.interpreter import run_trace
from sortsketch.engine.vectorized import HoleGrid, VectorizedEngine
from sortsketch.language import Program, load
from sortsketch.repair import Example, bayes_update, joint_prior, search

SKETCHES = ("qa", "storytelling", "neck")
SIZES = (10**3, 10**4, 10**5, 10**6)
N_TICKS = 600
SCALAR_SAMPLE = 5


def regrid(program: Program, target: int) -> HoleGrid:
    """A grid of about ``target`` points: numeric holes get ``b`` values over their range."""
    numeric = [h for h in program.holes if h.type == "number" and h.low is not None]
    fixed = math.prod(len(h.grid) for h in program.holes if h not in numeric)
    b0 = max(2, math.floor((target / fixed) ** (1 / len(numeric)))) if numeric else 0
    bins = {h.name: b0 for h in numeric}
    for h in numeric:  # one more value per hole until the grid reaches the target
        if fixed * math.prod(bins.values()) >= target:
            break
        bins[h.name] += 1
    values = []
    for h in program.holes:
        if h in numeric:
            assert h.low is not None and h.high is not None
            values.append(tuple(float(v) for v in np.linspace(h.low, h.high, bins[h.name])))
        else:
            values.append(h.grid)
    return HoleGrid(tuple(h.name for h in program.holes), tuple(values))


def _regimes(rng: np.random.Generator, n: int, levels: list[float], noise: float) -> np.ndarray:
    out = np.empty(n)
    t = 0
    while t < n:
        length = int(rng.integers(5, 60))
        out[t : t + length] = rng.choice(levels)
        t += length
    return out + rng.normal(0, noise, n)


def session(program: Program, seed: int) -> dict[str, np.ndarray]:
    """A synthetic session: gaze/tilt/voice regimes with noise, sparse taps and sayFinished."""
    rng = np.random.default_rng(seed)
    n = N_TICKS
    makers = {
        "faceYawAngle": lambda: _regimes(rng, n, [0, 3, 8, 25, 40, 60], 2.0),
        "voiceLevel": lambda: _regimes(rng, n, [-95, -80, -65, -55, -45, -35], 3.0),
        "headTiltAngle": lambda: _regimes(rng, n, [-40, -25, -10, 0, 10, 25, 40], 3.0),
        "sayFinished": lambda: rng.random(n) < 0.03,
        "goBackTapped": lambda: rng.random(n) < 0.01,
        "nextTapped": lambda: rng.random(n) < 0.015,
    }
    return {name: makers[name]() for name in program.inputs}


def examples(program: Program, count: int) -> list[Example]:
    """Sessions with targets: the initial-hole trace with its state held 1 s longer at changes."""
    out = []
    for i in range(count):
        inputs = session(program, 1000 + i)
        states = run_trace(program, inputs, N_TICKS).states
        target = list(states)
        for t in range(1, N_TICKS):
            if states[t] != states[t - 1]:
                for j in range(t, min(t + 10, N_TICKS)):
                    target[j] = states[t - 1]
        out.append(Example(inputs, N_TICKS, target))
    return out


def measure(sketch: str, size: int, kind: str, n_traces: int) -> dict[str, Any]:
    """One measurement (run in its own process)."""
    program = load(sketch)
    grid = regrid(program, size)
    exs = examples(program, n_traces)
    prior = joint_prior(program, grid)
    base_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    started = time.perf_counter()
    engine = VectorizedEngine(program, grid)
    iterations: list[float] = []
    if kind == "bayes":
        run = engine.run(exs[0].inputs, N_TICKS)
        post = bayes_update(prior, run.overlap(exs[0].target))
        distinct = run.n_distinct
        best = int(np.argmax(post))
        seconds = time.perf_counter() - started
        # later iterations of the filter, in the same process (as a session runs them)
        for ex in exs[1:]:
            t0 = time.perf_counter()
            post = bayes_update(post, engine.run(ex.inputs, N_TICKS).overlap(ex.target))
            iterations.append(time.perf_counter() - t0)
    else:
        repaired = search(engine, exs)
        distinct = -1
        best = repaired.index
        seconds = time.perf_counter() - started
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    result: dict[str, Any] = {
        "sketch": sketch, "kind": kind, "traces": n_traces, "grid_points": grid.size,
        "ticks": N_TICKS, "distinct": distinct, "seconds": seconds,
        "peak_rss_mb": peak / 1024, "rss_before_mb": base_rss / 1024, "best": best,
        "later_iterations_s": iterations,
    }
    if kind == "bayes":
        rng = np.random.default_rng(0)
        pts = rng.choice(grid.size, SCALAR_SAMPLE, replace=False)
        t0 = time.perf_counter()
        for p in pts:
            run_trace(program, exs[0].inputs, N_TICKS, grid.point(int(p)))
        per_point = (time.perf_counter() - t0) / SCALAR_SAMPLE
        result["scalar_s_per_point"] = per_point
        result["scalar_s_extrapolated"] = per_point * grid.size
        result["speedup"] = per_point * grid.size / seconds
    return result


def _child(sketch: str, size: int, kind: str, n_traces: int) -> dict[str, Any]:
    out = subprocess.run(
        [sys.executable, __file__, "--one", sketch, str(size), kind, str(n_traces)],
        capture_output=True, text=True, check=True,
    )
    return dict(json.loads(out.stdout.strip().splitlines()[-1]))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--quick", action="store_true", help="grids up to 10^4, search up to 2 traces")
    parser.add_argument("--out", metavar="FILE", help="write the results as JSON")
    parser.add_argument("--one", nargs=4, metavar=("SKETCH", "SIZE", "KIND", "TRACES"),
                        help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.one:
        sketch, size, kind, traces = args.one
        print(json.dumps(measure(sketch, int(size), kind, int(traces))))
        return 0
    sizes = SIZES[:2] if args.quick else SIZES
    max_traces = 2 if args.quick else 5
    rows = []
    print(f"{'sketch':<13}{'points':>9}{'ticks':>6}{'distinct':>9}{'kind':>8}{'traces':>7}"
          f"{'seconds':>9}{'peak MB':>9}{'scalar s (extrap.)':>20}{'speedup':>10}"
          f"  later Bayes updates (s)")
    for sketch in SKETCHES:
        for size in sizes:
            jobs = [("bayes", max_traces)] + [("search", k) for k in range(1, max_traces + 1)]
            for kind, k in jobs:
                r = _child(sketch, size, kind, k)
                rows.append(r)
                scalar = f"{r['scalar_s_extrapolated']:.1f}" if "speedup" in r else ""
                speed = f"{r['speedup']:.0f}x" if "speedup" in r else ""
                distinct = str(r["distinct"]) if r["distinct"] >= 0 else ""
                print(f"{sketch:<13}{r['grid_points']:>9}{N_TICKS:>6}{distinct:>9}{kind:>8}{k:>7}"
                      f"{r['seconds']:>9.3f}{r['peak_rss_mb']:>9.0f}{scalar:>20}{speed:>10}"
                      f"  {' '.join(f'{x:.3f}' for x in r['later_iterations_s'])}",
                      flush=True)
    if args.out:
        with open(args.out, "w", encoding="utf-8") as f:
            json.dump({"memory": "peak RSS of a fresh process (ru_maxrss)", "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
