"""Which grid point to run, given a posterior: its mode, or the best expected overlap.

The paper runs the posterior's mode (MAP, ``decision="map"``). But what the
person sees, and what every experiment measures, is the overlap of the robot's
trace with the trace they wanted, and the mode of a flat posterior can be one
narrow peak (a stiff detector fitted to one late tap) in a plain of programs
that would all have done well. ``decision="expected"`` runs instead the Bayes
action for the overlap (minimum Bayes risk): the point whose trace has the
highest overlap *in expectation* over the posterior.

On one input trace the expectation is exact and cheap. The posterior puts mass
``w_v`` on each distinct trace ``v``; the expected overlap of a trace ``c`` is
``(1/T) sum_t sum_v w_v [c_t = v_t] = (1/T) sum_t q_t(c_t)``, where
``q_t(s)`` is the posterior predictive probability that the robot is in state
``s`` at tick ``t`` (:func:`predictive`). So every grid point is scored against
one soft trace, as credit assignment scores its desired traces
(:func:`~sortsketch.repair.credit.expected_overlap`), and summed over the
repair's input traces (the interactions the robot will meet again, as far as
the repair knows).

The paper's likelihood (the overlap, between 0 and 1) makes a trace count for
little: on one trace a program favours another by at most the ratio of their
overlaps. ``sharpness`` β counts each trace as β observations
(:func:`sharpened`: ``prior · (posterior / prior)^β``) for the decision only;
the posterior saved is the paper's. And the choice is made among the
:data:`SHORTLIST` most probable points only (:func:`choice_scores`): over a
whole flat posterior the best expected overlap can be a point the evidence
hardly supports, a compromise between the timings the posterior spreads over
(Q&A's 1 s silence timeout where every tap asked for 0.5 s).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Literal

import numpy as np

from sortsketch.errors import UsageError

if TYPE_CHECKING:  # the CLI reads this module's names for its flags before any engine runs
    from sortsketch.engine.vectorized import GridRun

__all__ = [
    "DECISIONS",
    "DECISION_DEFAULT",
    "SHARPNESS_DEFAULT",
    "Decision",
    "check_decision",
    "check_sharpness",
    "choice_scores",
    "default_decision",
    "expected_overlaps",
    "predictive",
    "sharpened",
]

Decision = Literal["map", "expected"]
DECISIONS: tuple[Decision, ...] = ("map", "expected")
DECISION_DEFAULT: Decision = "expected"
"""Ours, where there is an expectation to take (a Bayes repair over an enumerated grid,
:func:`default_decision`): the expected overlap meets the robustness bar on every task
where the mode does not, and ends clean people as high or higher (README, "The holes to
run"). The paper's mode elsewhere, and whenever a saved posterior was made with it."""

SHARPNESS_DEFAULT = 10.0
"""β = 10, chosen on simulated people (README, "Wrong feedback"): at β = 1 (the paper's
posterior as it is) the expectation is taken over so flat a posterior that its
shortlist is nearly the prior's."""

MAX_SHARPNESS = 1000.0
"""The largest β accepted (``--sharpness``'s range); β → ∞ would be the mode again."""

SHORTLIST = 256
"""The most probable points (of the sharpened posterior) the expected-overlap choice is
made among; chosen with β on simulated people (README, "Wrong feedback")."""

PREDICTIVE_CHUNK = 2048
"""Distinct traces counted into the predictive at once (a few MB of temporaries)."""


def default_decision(method: str, enumerated: bool) -> Decision:
    """The decision when none is given: :data:`DECISION_DEFAULT` for a Bayes repair over an
    enumerated grid, else the MAP (search has no posterior, a searched grid no expectation)."""
    return DECISION_DEFAULT if method == "bayes" and enumerated else "map"


def check_decision(decision: str) -> Decision:
    """``decision`` if it is one of :data:`DECISIONS`, else :class:`UsageError`."""
    if decision not in DECISIONS:
        raise UsageError(f"the decision must be map or expected, not {decision!r}")
    return decision


def check_sharpness(sharpness: float) -> float:
    """``sharpness`` if it is a number β from 0 to :data:`MAX_SHARPNESS`, else :class:`UsageError`."""
    if (
        isinstance(sharpness, bool)
        or not isinstance(sharpness, int | float)
        or not 0 <= sharpness <= MAX_SHARPNESS
    ):
        raise UsageError(
            f"the sharpness must be a number from 0 to {MAX_SHARPNESS:g}, not {sharpness!r}"
        )
    return float(sharpness)


def sharpened(posterior: np.ndarray, prior: np.ndarray, sharpness: float) -> np.ndarray:
    """``prior · (posterior / prior)^β``, normalized, shape ``(N,)``: the posterior with
    each trace's likelihood raised to β (exactly so for the paper's Alg. 3, whose
    posterior is the prior times the product of the likelihoods). Points the prior
    excludes stay excluded; β = 1 returns the posterior, β = 0 the prior."""
    if sharpness == 1.0:
        return posterior
    with np.errstate(divide="ignore", invalid="ignore"):
        log = np.log(prior) + sharpness * (np.log(posterior) - np.log(prior))
    log = np.where((prior > 0) & (posterior > 0), log, -np.inf)
    out = np.exp(log - log.max())
    return out / out.sum()


def predictive(run: GridRun, probs: np.ndarray) -> np.ndarray:
    """The posterior predictive state per tick on ``run``'s input, shape ``(T, S)``:
    ``q[t, s]``, the mass of the grid points whose trace is in state ``s`` at tick ``t``."""
    mass = np.bincount(run.inverse, weights=probs, minlength=run.n_distinct)
    n_keys, n_ticks = run.states.shape
    n_states = len(run.program.states)
    cells = np.arange(n_ticks) * n_states  # tick t, state s -> cell t * S + s
    q = np.zeros(n_ticks * n_states)
    for lo in range(0, n_keys, PREDICTIVE_CHUNK):  # bounded temporaries
        block = run.states[lo : lo + PREDICTIVE_CHUNK]
        weights = np.broadcast_to(mass[lo : lo + PREDICTIVE_CHUNK, None], block.shape)
        q += np.bincount((cells + block).ravel(), weights.ravel(), n_ticks * n_states)
    return q.reshape(n_ticks, n_states) / max(float(mass.sum()), np.finfo(float).tiny)


def expected_overlaps(runs: Sequence[GridRun], probs: np.ndarray) -> np.ndarray:
    """Every grid point's expected overlap under ``probs``, summed over the input
    traces of ``runs``, shape ``(N,)``."""
    from sortsketch.repair.credit import expected_overlap

    total = np.zeros(len(probs))
    for run in runs:
        total += expected_overlap(run, predictive(run, probs))
    return total


def choice_scores(
    runs: Sequence[GridRun], posterior: np.ndarray, prior: np.ndarray, sharpness: float
) -> np.ndarray:
    """What the expected-overlap decision maximises, shape ``(N,)``: each of the
    :data:`SHORTLIST` most probable points of the sharpened posterior (ties in grid
    order) scored by its expected overlap under it (:func:`expected_overlaps`), every
    other point ``-inf``."""
    sharp = sharpened(posterior, prior, sharpness)
    shortlist = np.argsort(-sharp, kind="stable")[:SHORTLIST]
    out = np.full(len(sharp), -np.inf)
    out[shortlist] = expected_overlaps(runs, sharp)[shortlist]
    return out
