"""``experiment``: the paper's experiments and ours, locally or on a Dask cluster.

Every experiment is a module of one shape (:class:`~sortsketch.experiments.common.Experiment`);
:data:`EXPERIMENTS` lists them by name, and registering one is one line there:
its ``Config``'s fields become its flags (``experiment NAME --help``), beside
the flags every experiment has (``--out``, ``--quick``, ``--dask``).
``experiment all`` runs every one in turn on one executor and reports each
one's wall time.

The experiment's own flags are parsed once its name is known, so that the
command line does not import every experiment (numpy, the engines) to start.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import math
import sys
import time
import typing
from collections.abc import Iterator
from concurrent.futures import Executor, ProcessPoolExecutor
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sortsketch.cli.flags import SEED, bounded
from sortsketch.errors import UsageError

__all__ = ["EXPERIMENTS", "cmd_experiment", "experiment_module", "register"]

EXPERIMENTS: dict[str, str] = {
    "simulation": "sortsketch.experiments.simulation",  # Fig. 5
    "adaptation": "sortsketch.experiments.adaptation",  # Table I
    "users": "sortsketch.experiments.users",  # Fig. 6
    "people": "sortsketch.experiments.people",  # Fig. 6 with each behaviour of people
    "credit": "sortsketch.experiments.credit",  # credit assignment against fixed windows
    "robustness": "sortsketch.experiments.robustness",  # wrong and missed taps
}
"""Every experiment's name and module, in the order ``experiment all`` runs them."""


def experiment_module(name: str) -> Any:
    """The module of experiment ``name`` (see :data:`EXPERIMENTS`)."""
    return importlib.import_module(EXPERIMENTS[name])


def _field_flag(p: argparse.ArgumentParser, f: dataclasses.Field[Any], kind: Any) -> None:
    """One ``Config`` field as a flag: its type, bounds, choices and help from its metadata
    (a tuple field takes one or more values of its element type)."""
    meta = f.metadata
    default = f.default
    shown = " ".join(map(str, default)) if isinstance(default, tuple) else default
    text = meta.get("help", "")
    options: dict[str, Any] = {"help": f"{text} (default: {shown})" if text else
                               f"default: {shown}"}
    if typing.get_origin(kind) is tuple:
        kind = typing.get_args(kind)[0]
        options |= {"nargs": "+", "metavar": f.name.removesuffix("s").upper()}
    if kind is bool:
        options["action"] = argparse.BooleanOptionalAction
    elif kind is int:
        options.setdefault("metavar", "N")
        options["type"] = SEED if f.name == "seed" else bounded(
            int, meta.get("low", 1), meta.get("high", 100_000))
    elif kind is float:
        options.setdefault("metavar", "X")
        options["type"] = bounded(float, meta.get("low", -math.inf), meta.get("high", math.inf))
    if "choices" in meta:
        options["choices"] = meta["choices"]
    p.add_argument("--" + f.name.replace("_", "-"), dest=f.name, default=argparse.SUPPRESS,
                   **options)


def _config_parser(name: str, module: Any, parser_class: type[argparse.ArgumentParser]
                   ) -> argparse.ArgumentParser:
    """``experiment NAME``'s flags: the common ones and one per field of its ``Config``."""
    summary = (module.__doc__ or "").strip().splitlines()[0]
    p = parser_class(prog=f"sortsketch experiment {name}", description=summary)
    kinds = typing.get_type_hints(module.Config)
    for f in dataclasses.fields(module.Config):
        _field_flag(p, f, kinds[f.name])
    _common_flags(p, f"out/{name}")
    return p


def _common_flags(p: argparse.ArgumentParser, out: str) -> None:
    """``--out``, ``--quick`` and ``--dask``."""
    p.add_argument("--out", default=out, metavar="DIR", help=f"default {out}")
    p.add_argument("--quick", action="store_true", help="a small run (CI): same code, less work")
    p.add_argument("--dask", metavar="ADDRESS", help="run on the Dask scheduler at ADDRESS")


def _out_dir(text: str) -> Path:
    out = Path(text)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a folder")
    return out


@contextmanager
def _executor(dask: str | None) -> Iterator[Executor]:
    """A Dask cluster's executor, or a process pool of one worker per core."""
    if dask is None:
        import os

        with ProcessPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
            yield pool
        return
    try:
        from distributed import Client
    except ImportError:
        raise UsageError("--dask needs the dask extra: pip install 'sortsketch[dask]'") from None
    try:
        client = Client(dask, timeout=10)
    except OSError as e:
        raise UsageError(f"cannot reach the Dask scheduler at {dask}: {e}") from None
    with client:
        yield client.get_executor()


def _run_one(name: str, config: Any, executor: Executor, out: Path) -> list[Path]:
    """Run experiment ``name`` with ``config`` on ``executor``; write and print its results."""
    from sortsketch.experiments.common import write

    module = experiment_module(name)
    results = {"experiment": name, **module.run(config, executor, sys.stderr.isatty())}
    paths = write(module, results, out)
    sys.stdout.write(module.table(results))
    print("wrote " + ", ".join(str(p) for p in paths), flush=True)
    return paths


def cmd_experiment(args: argparse.Namespace) -> int:
    """Run one experiment (or ``all``); write its results and print its table."""
    if args.which == "all":
        return _cmd_all(args)
    module = experiment_module(args.which)
    parser = _config_parser(args.which, module, args.parser_class)
    try:
        flags = vars(parser.parse_args(args.rest))
    except SystemExit as e:  # a bad flag (one line already written) or --help
        return e.code if isinstance(e.code, int) else 2
    out, quick, dask = _out_dir(flags.pop("out")), flags.pop("quick"), flags.pop("dask")
    config = module.Config(**{k: tuple(v) if isinstance(v, list) else v
                              for k, v in flags.items()})
    if quick:
        config = module.quick(config)
    with _executor(dask) as executor:
        _run_one(args.which, config, executor, out)
    return 0


def _cpu_seconds() -> float:
    """CPU seconds of this process and of its children that have ended."""
    import resource

    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(
        resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def _cell(seconds: float | None) -> str:
    return "-" if seconds is None else f"{seconds:.1f}"


def _cmd_all(args: argparse.Namespace) -> int:
    """Every experiment at paper scale (or ``--quick``); the wall time of each, and locally
    its CPU time (each one on its own process pool, so that its workers' time is counted
    when they end: on a shared machine the CPU time is the measure), in
    ``OUT/results.json`` and ``OUT/results.md``."""
    from contextlib import nullcontext

    from sortsketch.atomic import write_text_atomic

    p = args.parser_class(prog="sortsketch experiment all",
                          description="every experiment in turn, with each one's wall time")
    p.add_argument("--seed", type=SEED, default=0, help="every experiment's seed (default 0)")
    p.add_argument("--only", nargs="+", choices=list(EXPERIMENTS), metavar="NAME",
                   help="these experiments only")
    _common_flags(p, "out/all")
    try:
        flags = p.parse_args(args.rest)
    except SystemExit as e:
        return e.code if isinstance(e.code, int) else 2
    out = _out_dir(flags.out)
    names = flags.only or list(EXPERIMENTS)
    configs = {}
    for name in names:  # every config first: a bad one stops before anything runs
        module = experiment_module(name)
        config = module.Config(seed=flags.seed)
        configs[name] = module.quick(config) if flags.quick else config
    seconds: dict[str, float] = {}
    cpu: dict[str, float | None] = {}
    with _executor(flags.dask) if flags.dask else nullcontext(None) as cluster:
        for name in names:
            start, cpu_start = time.perf_counter(), _cpu_seconds()
            with nullcontext(cluster) if cluster else _executor(None) as executor:
                _run_one(name, configs[name], executor, out / name)
            seconds[name] = time.perf_counter() - start
            cpu[name] = None if cluster else _cpu_seconds() - cpu_start
            print(f"{name}: {seconds[name]:.1f} s" + (
                "" if cluster else f" ({cpu[name]:.1f} s CPU)"), flush=True)
    total = sum(seconds.values())
    cpu_total = None if flags.dask else sum(c or 0.0 for c in cpu.values())
    results = {"experiment": "all", "quick": flags.quick, "seed": flags.seed,
               "dask": flags.dask is not None, "seconds": seconds, "seconds_total": total,
               "cpu_seconds": cpu, "cpu_seconds_total": cpu_total}
    lines = ["| experiment | wall time (s) | CPU time (s) |", "| --- | --- | --- |",
             *(f"| {n} | {s:.1f} | {_cell(cpu[n])} |" for n, s in seconds.items()),
             f"| all | {total:.1f} | {_cell(cpu_total)} |", ""]
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "results.json", json.dumps(results, indent=2) + "\n")
    write_text_atomic(out / "results.md", "\n".join(lines))
    sys.stdout.write("\n".join(lines))
    print(f"wrote {out / 'results.json'}, {out / 'results.md'}")
    return 0


def register(sub: Any) -> None:
    """Register ``experiment`` on the CLI's sub-parsers."""
    p = sub.add_parser(
        "experiment", help="the paper's experiments and ours",
        description="experiment NAME [FLAGS]: see experiment NAME --help for its flags",
    )
    p.add_argument("which", choices=[*EXPERIMENTS, "all"], metavar="NAME",
                   help=f"{', '.join(EXPERIMENTS)} or all")
    p.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    p.set_defaults(run=cmd_experiment, parser_class=type(p))
