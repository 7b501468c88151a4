"""The names ``sortsketch.experiments`` had before its experiments took one shape.

Kept only while ``sortsketch.cli.experiment`` still calls them; it moves to the
table of experiments next, and this module goes with it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sortsketch.experiments import adaptation as _adaptation
from sortsketch.experiments import common, simulation, users

Config = simulation.Config
UsersConfig = users.Config
USER_TASKS = users.TASKS
run_experiment = simulation.run
markdown_table = simulation.table
run_users = users.run
users_table = users.table
adaptation = _adaptation.adaptation
adaptation_table = _adaptation.adaptation_table


def write_results(results: dict[str, Any], out: Path) -> list[Path]:
    """Fig. 5's outputs."""
    return common.write(simulation, results, out)


def write_users(results: dict[str, Any], out: Path) -> list[Path]:
    """Fig. 6's outputs."""
    return common.write(users, results, out)


def quick_config(tasks: Sequence[str]) -> simulation.Config:
    """Fig. 5's quick config."""
    return simulation.quick(simulation.Config(tuple(tasks)))


def quick_users(tasks: Sequence[str], seed: int = 0) -> users.Config:
    """Fig. 6's quick config."""
    return users.quick(users.Config(tuple(tasks), seed=seed))


def check_tasks(tasks: Sequence[str]) -> tuple[str, ...]:
    """Fig. 5's tasks, checked."""
    return common.check_tasks("simulation", tasks, simulation.TASKS)


def check_user_tasks(tasks: Sequence[str]) -> tuple[str, ...]:
    """Fig. 6's tasks, checked."""
    return common.check_tasks("users", tasks, users.TASKS)
