"""The paper's experiments, one module each, all of one shape (:class:`common.Experiment`).

- :mod:`~sortsketch.experiments.simulation`: Fig. 5, repair on open-loop simulated traces;
- :mod:`~sortsketch.experiments.adaptation`: Table I, behaviour adaptation to a noisy room;
- :mod:`~sortsketch.experiments.users`: Fig. 6, simulated people in the closed loop.

Each has ``Config``, ``quick``, ``run``, ``table`` and ``figures``;
:func:`common.write` writes ``results.json``, ``results.md`` and the PNGs.
``sortsketch.cli.experiment`` lists them by name.
"""

from sortsketch.experiments import common, simulation, users
from sortsketch.experiments._compat import (  # until the CLI takes the table: see _compat
    USER_TASKS,
    Config,
    UsersConfig,
    adaptation,
    adaptation_table,
    check_tasks,
    check_user_tasks,
    markdown_table,
    quick_config,
    quick_users,
    run_experiment,
    run_users,
    users_table,
    write_results,
    write_users,
)
from sortsketch.experiments.adaptation import PAPER_TABLE_I, adaptation_paper_table
from sortsketch.experiments.common import Experiment, run_jobs, timeless, write
from sortsketch.experiments.simulation import ALGORITHMS, PAPER, one_run
from sortsketch.experiments.users import PAPER_FIG6, one_person, person_scenario

__all__ = [  # noqa: RUF022 (the old names, from _compat, last)
    "ALGORITHMS",
    "PAPER",
    "PAPER_FIG6",
    "PAPER_TABLE_I",
    "Experiment",
    "adaptation",
    "adaptation_paper_table",
    "common",
    "one_person",
    "one_run",
    "person_scenario",
    "run_jobs",
    "simulation",
    "timeless",
    "users",
    "write",
    "USER_TASKS",
    "Config",
    "UsersConfig",
    "adaptation_table",
    "check_tasks",
    "check_user_tasks",
    "markdown_table",
    "quick_config",
    "quick_users",
    "run_experiment",
    "run_users",
    "users_table",
    "write_results",
    "write_users",
]
