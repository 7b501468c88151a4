"""The paper's experiments, one module each, sharing :mod:`~sortsketch.experiments.common`.

- :mod:`~sortsketch.experiments.simulation`: Fig. 5, repair on open-loop simulated traces;
- :mod:`~sortsketch.experiments.adaptation`: Table I, behaviour adaptation to a noisy room;
- :mod:`~sortsketch.experiments.users`: Fig. 6, simulated people in the closed loop.

The names below are re-exported for the command line, the tests and the README.
"""

from sortsketch.experiments.adaptation import (
    NOISY_ROOM_DB,
    PAPER_TABLE_I,
    QUIET_ROOM_DB,
    adaptation,
    adaptation_paper_table,
    adaptation_table,
)
from sortsketch.experiments.simulation import (
    ALGORITHMS,
    PAPER,
    Config,
    check_tasks,
    markdown_table,
    one_run,
    plot,
    quick_config,
    run_experiment,
    write_results,
)
from sortsketch.experiments.users import (
    PAPER_FIG6,
    USER_TASKS,
    UsersConfig,
    check_user_tasks,
    one_person,
    person_scenario,
    plot_users,
    quick_users,
    run_users,
    users_table,
    write_users,
)

__all__ = [
    "ALGORITHMS",
    "NOISY_ROOM_DB",
    "PAPER",
    "PAPER_FIG6",
    "PAPER_TABLE_I",
    "QUIET_ROOM_DB",
    "USER_TASKS",
    "Config",
    "UsersConfig",
    "adaptation",
    "adaptation_paper_table",
    "adaptation_table",
    "check_tasks",
    "check_user_tasks",
    "markdown_table",
    "one_person",
    "one_run",
    "person_scenario",
    "plot",
    "plot_users",
    "quick_config",
    "quick_users",
    "run_experiment",
    "run_users",
    "users_table",
    "write_results",
    "write_users",
]
