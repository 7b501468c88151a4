"""``experiment``: the paper's experiments (Table I, Figs. 5 and 6), locally or on Dask."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from typing import Any

from sortsketch.cli.flags import COUNT, SEED
from sortsketch.errors import UsageError

__all__ = ["cmd_experiment", "register"]


def cmd_experiment(args: argparse.Namespace) -> int:
    """Run one of the paper's experiments; write its results and print its table."""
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


def register(sub: Any) -> None:
    """Register ``experiment`` on the CLI's sub-parsers."""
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
