"""What every experiment shares: its jobs on an executor, a progress bar, its output files.

An experiment is a set of independent jobs (one run, one simulated person);
:func:`run_jobs` sends them through a ``concurrent.futures`` executor (a
process pool by default, a Dask cluster's executor with ``--dask``) and
returns their results in the order they were given, whatever order they end
in, so that a seed fixes the results. :func:`write_outputs` writes the
experiment's ``results.json``, ``results.md`` and figures, each atomically.
"""

from __future__ import annotations

import io
import json
import os
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from sortsketch.atomic import write_bytes_atomic, write_text_atomic

if TYPE_CHECKING:
    from matplotlib.figure import Figure

T = TypeVar("T")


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
        futures: dict[Future[T], int] = {pool.submit(job): i for i, job in enumerate(jobs)}
        with tqdm(total=len(jobs), desc=desc, disable=not progress) as bar:
            for future in as_completed(futures):
                results[futures[future]] = future.result()
                bar.update()
    finally:
        if own:
            pool.shutdown(cancel_futures=True)
    return results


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
