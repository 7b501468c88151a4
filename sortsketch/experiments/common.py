"""What every experiment shares: its shape, its jobs on an executor, its output files.

Every experiment is a module with one shape (:class:`Experiment`): a frozen
``Config`` dataclass (its fields are the command line's flags), ``quick``
(a CI-sized config), ``run(config, executor, progress)`` returning the
``results.json`` structure, ``table`` (Markdown) and ``figures`` (PNGs);
:func:`write` writes ``OUT/results.json``, ``OUT/results.md`` and
``OUT/NAME.png`` per figure, each atomically.

An experiment is a set of independent jobs (one run, one simulated person);
:func:`run_jobs` sends them through a ``concurrent.futures`` executor (a
process pool by default, a Dask cluster's executor with ``--dask``) and
returns their results in the order they were given, whatever order they end
in, so that a seed fixes the results (:func:`timeless`: all but the timings).
"""

from __future__ import annotations

import io
import json
import os
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, TypeVar

import numpy as np

from sortsketch.atomic import write_bytes_atomic, write_text_atomic
from sortsketch.engine.vectorized import GridRun, SignalMemo, VectorizedEngine
from sortsketch.errors import UsageError

if TYPE_CHECKING:
    from matplotlib.figure import Figure

T = TypeVar("T")


class Experiment(Protocol):
    """What an experiment module provides (``sortsketch.cli.experiment`` lists them).

    ``Config``'s fields become flags (``test_traces`` → ``--test-traces``); a
    field's ``metadata`` may give ``help`` and, for numbers, ``low`` and ``high``
    (ints default to 1-100000, ``seed`` to any 32-bit value). ``Config()`` is
    the paper-scale run; its ``__post_init__`` rejects bad values with a
    :class:`~sortsketch.errors.UsageError`.
    """

    Config: type[Any]

    def quick(self, config: Any) -> Any:
        """``config`` made small enough for CI (same code, fewer runs)."""

    def run(
        self, config: Any, executor: Executor | None = None, progress: bool = False
    ) -> dict[str, Any]:
        """Run the experiment; the ``results.json`` structure (with a ``config`` key)."""

    def table(self, results: dict[str, Any]) -> str:
        """The results as Markdown (``results.md``, and what the command prints)."""

    def figures(self, results: dict[str, Any]) -> dict[str, Figure]:
        """The results' figures by file stem (``OUT/STEM.png``)."""


class TraceMemoEngine(VectorizedEngine):
    """A vectorized engine that keeps the grid run of every input trace it has run.

    An experiment scores one trace many times: ``search`` re-scores every kept
    trace each iteration (Alg. 2), and the algorithms compared see the same
    inputs with other targets. A grid run depends only on the inputs (the
    target is scored afterwards, :meth:`GridRun.overlap`), so one run per trace
    serves them all, with the same results. Traces are known by identity (the
    same ``inputs`` mapping object): give it the traces a job makes, and let it
    go with the job (it holds every run it has made).

    Sharing saves the experiment time but must not flatter a repair's time: a
    repair served a kept run did not pay for it. :attr:`reused_seconds` adds up
    what each kept run cost (as ``clock`` read it) every time it is served, so
    a caller adds its growth during a repair to the repair's ``seconds`` and
    reports what that repair would take on its own.
    """

    def __init__(self, *args: Any, clock: Callable[[], float] = time.perf_counter,
                 **kwargs: Any) -> None:
        """As :class:`VectorizedEngine`'s, with no run kept yet; ``clock`` times the runs."""
        super().__init__(*args, **kwargs)
        self._clock = clock
        self._runs: dict[tuple[int, int], tuple[Mapping[str, np.ndarray], GridRun, float]] = {}
        self.reused_seconds = 0.0

    def run(
        self, inputs: Mapping[str, np.ndarray], n_ticks: int, memo: SignalMemo | None = None
    ) -> GridRun:
        """:meth:`VectorizedEngine.run`, once per trace (``inputs`` object and tick count)."""
        key = (id(inputs), n_ticks)
        kept = self._runs.get(key)
        if kept is not None and kept[0] is inputs:
            self.reused_seconds += kept[2]
            return kept[1]
        started = self._clock()
        run = super().run(inputs, n_ticks, memo)
        self._runs[key] = (inputs, run, self._clock() - started)
        return run


def write(experiment: Experiment, results: dict[str, Any], out: Path) -> list[Path]:
    """``experiment``'s ``results.json``, ``results.md`` and PNGs in ``out`` (atomically)."""
    return write_outputs(out, results, experiment.table(results), experiment.figures(results))


def config_json(config: Any) -> dict[str, Any]:
    """A config dataclass as ``results.json``'s ``config`` (tuples as lists)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in config.__dict__.items()}


def decision_field() -> Any:
    """A ``Config`` field ``decision``: which holes each repair runs. The paper's mode by
    default, since the experiments measure the paper's Alg. 3; ``expected`` (the product's
    own default, :mod:`sortsketch.repair.decision`) shows ours beside it."""
    from dataclasses import field

    from sortsketch.repair.decision import DECISIONS

    return field(default="map", metadata={
        "help": "which holes every repair runs: map (the posterior's mode, the paper's) or "
                "expected (the highest expected overlap, sortsketch.repair.decision)",
        "choices": DECISIONS})


def check_tasks(experiment: str, tasks: Sequence[str], allowed: Sequence[str]) -> tuple[str, ...]:
    """``tasks`` as a tuple if each is one of ``allowed``; else a one-line UsageError."""
    bad = [t for t in tasks if t not in allowed]
    if bad:
        raise UsageError(
            f"unknown task '{bad[0]}' for experiment {experiment} (tasks: {', '.join(allowed)})"
        )
    if not tasks:
        raise UsageError(f"experiment {experiment}: no task (tasks: {', '.join(allowed)})")
    return tuple(tasks)


def timeless(results: Any) -> Any:
    """``results`` without its timings (every key starting ``seconds``): what a seed fixes."""
    if isinstance(results, dict):
        return {k: timeless(v) for k, v in results.items() if not str(k).startswith("seconds")}
    if isinstance(results, list):
        return [timeless(v) for v in results]
    return results


def session_summary(test: np.ndarray, runs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Mean and SD over people of the held-out overlap after each session, and mean taps.

    Args:
        test: ``(n_points,)`` the test overlap of every grid point.
        runs: one person's sessions each, with ``index`` (the repaired point per session)
            and ``taps`` (per session).
    """
    overlaps = np.array([[test[i] for i in r["index"]] for r in runs])
    taps = np.array([r["taps"] for r in runs], dtype=np.float64)
    return {
        "overlap_mean": overlaps.mean(axis=0).tolist(),
        "overlap_sd": overlaps.std(axis=0).tolist(),
        "taps_mean": taps.mean(axis=0).tolist(),
    }


def run_jobs(
    jobs: Sequence[Callable[[], T]],
    executor: Executor | None = None,
    progress: bool = False,
    desc: str = "experiment",
) -> list[T]:
    """Run every job (a picklable callable, e.g. a ``functools.partial`` of a module-level
    function) on ``executor``; their results in the order of ``jobs``.

    Args:
        jobs: the calls to make, independent of each other.
        executor: where to run them; ``None``: a process pool of one worker per
            core, shut down before returning.
        progress: show a tqdm bar on stderr (callers pass ``sys.stderr.isatty()``).
        desc: the bar's label.
    """
    from tqdm import tqdm

    own = executor is None
    pool = executor or ProcessPoolExecutor(max_workers=os.cpu_count() or 1)
    results: list[Any] = [None] * len(jobs)
    try:
        futures: dict[Future[T], int] = {
            pool.submit(_with_kernels, job): i for i, job in enumerate(jobs)
        }
        with tqdm(total=len(jobs), desc=desc, disable=not progress) as bar:
            for future in as_completed(futures):
                results[futures[future]] = future.result()
                bar.update()
    finally:
        if own:
            pool.shutdown(cancel_futures=True)
    return results


def _with_kernels(job: Callable[[], T]) -> T:
    """``job()`` with numba loaded in this worker, so that every engine the job builds
    steps its FSM with the compiled kernel (:mod:`sortsketch.engine.kernel`: the states
    numpy masks give, exactly, several times faster; the load, about a second, is paid
    once per worker process, the kernels' compile once per machine)."""
    from sortsketch.engine import kernel

    if kernel.available() and not kernel.loaded():
        import numba  # noqa: F401 (loading it is the point)
    return job()


def pyplot() -> Any:
    """matplotlib's pyplot on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_png(fig: Figure, path: Path, dpi: int = 100) -> Path:
    """Write ``fig`` to ``path`` as a PNG atomically and close it."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    pyplot().close(fig)
    write_bytes_atomic(path, buffer.getvalue())
    return path


def write_outputs(
    out: Path, results: Any, markdown: str, figures: Mapping[str, Figure] | None = None
) -> list[Path]:
    """``out/results.json``, ``out/results.md`` and ``out/NAME.png`` per figure, atomically.

    Returns the paths written, ``results.json`` first.
    """
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "results.json", json.dumps(results, indent=2) + "\n")
    write_text_atomic(out / "results.md", markdown)
    paths = [out / "results.json", out / "results.md"]
    for name, fig in (figures or {}).items():
        paths.append(save_png(fig, out / f"{name}.png"))
    return paths
