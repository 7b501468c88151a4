"""The paper's experiments and ours, one module each, all of one shape (:class:`Experiment`).

- :mod:`~sortsketch.experiments.simulation`: Fig. 5, repair on open-loop simulated traces;
- :mod:`~sortsketch.experiments.adaptation`: Table I, behaviour adaptation to a noisy room;
- :mod:`~sortsketch.experiments.users`: Fig. 6, simulated people in the closed loop;
- :mod:`~sortsketch.experiments.people`: Fig. 6 with each of the paper's people's behaviours;
- :mod:`~sortsketch.experiments.credit`: credit assignment against fixed correction windows;
- :mod:`~sortsketch.experiments.robustness`: repair when taps are missed or wrong.

Each has ``Config``, ``quick``, ``run``, ``table`` and ``figures``;
:func:`~sortsketch.experiments.common.write` writes ``results.json``, ``results.md``
and the PNGs; ``sortsketch.cli.experiment`` lists them by name.
"""

from sortsketch.experiments import (
    adaptation,
    common,
    credit,
    people,
    robustness,
    simulation,
    users,
)
from sortsketch.experiments.common import Experiment, run_jobs, timeless, write

_SHAPED: tuple[Experiment, ...] = (
    simulation, adaptation, users, people, credit, robustness
)
"""Every experiment module, checked against the one shape by mypy."""

__all__ = [
    "Experiment",
    "adaptation",
    "common",
    "credit",
    "people",
    "robustness",
    "run_jobs",
    "simulation",
    "timeless",
    "users",
    "write",
]
