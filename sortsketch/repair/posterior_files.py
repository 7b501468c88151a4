"""Saved posteriors: reading and writing either kind, and what one says to do next.

A posterior file is dense (:mod:`sortsketch.repair.posterior`) or factored
(:mod:`sortsketch.repair.particles`); :func:`load_any_posterior` tells them apart.
A saved posterior is the next repair's prior (:func:`load_prior`), names the holes
to run (:func:`holes_from_posterior`) and the settings it was made with
(:func:`settings_for`, :func:`decision_for`), so a posterior goes on as it was made.
"""

from __future__ import annotations

import os

from sortsketch.errors import SortsketchError, UsageError
from sortsketch.language import Program
from sortsketch.language.ast import Value
from sortsketch.limits import MAX_FILE_BYTES, read_input_bytes
from sortsketch.repair.decision import (
    SHARPNESS_DEFAULT,
    Decision,
    check_decision,
    check_sharpness,
)
from sortsketch.repair.outcome import TIE_RTOL, AnyPosterior
from sortsketch.repair.particles import (
    FactorPosterior,
    is_factored,
    load_factored,
    save_factored,
)
from sortsketch.repair.posterior import (
    FEEDBACK_ERROR_DEFAULT,
    FORGET_DEFAULT,
    check_feedback_error,
    check_forget,
    load_posterior,
    save_posterior,
)

__all__ = [
    "decision_for",
    "holes_from_posterior",
    "load_any_posterior",
    "load_prior",
    "save_any_posterior",
    "settings_for",
]


def holes_from_posterior(program: Program, posterior: AnyPosterior) -> dict[str, Value]:
    """The holes a saved posterior says to run: those its last repair chose (kept on a
    tie, see :func:`repair`) while they are still a most probable point, else the MAP;
    when that repair chose by expected overlap (:func:`decision_for`), those it chose.
    A factored posterior's chosen holes are those its last repair recorded (they may
    lie off the grid when they were kept), else its first particle."""
    chosen = (posterior.history[-1] if posterior.history else {}).get("holes")
    by_expectation = "expected_sharpness" in posterior.settings
    if isinstance(posterior, FactorPosterior):
        if isinstance(chosen, dict):
            try:
                return program.bind_recorded(chosen)
            except SortsketchError:
                pass
        return posterior.map_holes()
    grid = posterior.grid
    if isinstance(chosen, dict):
        try:
            holes = program.bind(chosen)
        except SortsketchError:
            holes = None
        index = grid.index_of(holes) if holes is not None else None
        top = float(posterior.probs.max())
        if index is not None and (
            by_expectation or float(posterior.probs[index]) >= top * (1 - TIE_RTOL)
        ):
            return dict(holes or {})
    return posterior.map_holes()


def load_any_posterior(path: str | os.PathLike[str]) -> AnyPosterior:
    """A saved posterior file, dense (:mod:`~sortsketch.repair.posterior`) or factored
    (:mod:`~sortsketch.repair.particles`), told apart by the archive's members."""
    name = os.fspath(path)
    if not os.path.lexists(name):
        raise SortsketchError(f"{name}: no such posterior file")
    data = read_input_bytes(name, "posterior file", MAX_FILE_BYTES)
    if is_factored(data):
        return load_factored(name, data)
    return load_posterior(name, data)


def save_any_posterior(path: str | os.PathLike[str], posterior: AnyPosterior) -> None:
    """Write a dense or factored posterior atomically."""
    if isinstance(posterior, FactorPosterior):
        save_factored(path, posterior)
    else:
        save_posterior(path, posterior)


def load_prior(program: Program, path: str | os.PathLike[str]) -> AnyPosterior:
    """A saved posterior, checked to belong to this sketch and grid."""
    posterior = load_any_posterior(path)
    posterior.check_for(program, os.fspath(path))
    return posterior


def settings_for(
    prior: AnyPosterior | None, forget: float | None = None, feedback_error: float | None = None
) -> tuple[float, float]:
    """``(λ, ε)`` for the next update: each as given, else as ``prior`` records it, else the
    default (1 and 0, the paper's). Callers that keep a posterior across repairs (the
    session loop, ``repair --prior``) use this, so a saved posterior goes on as it was made.

    Raises:
        UsageError: a value out of range.
    """
    lam = forget if forget is not None else (prior.forget if prior is not None else FORGET_DEFAULT)
    eps = feedback_error if feedback_error is not None else (
        prior.feedback_error if prior is not None else FEEDBACK_ERROR_DEFAULT)
    return check_forget(lam), check_feedback_error(eps)


def decision_for(
    prior: AnyPosterior | None, decision: str | None = None, sharpness: float | None = None
) -> tuple[Decision | None, float]:
    """``(decision, β)`` for the next repair (:mod:`sortsketch.repair.decision`), as
    :func:`settings_for` does for λ and ε: the decision as given, else as ``prior``
    records it (the expected overlap if it records a β, ``expected_sharpness``, else the
    MAP), else ``None``: the grid's default (:func:`~sortsketch.repair.decision.default_decision`,
    the expected overlap unless a given ``sharpness`` has nothing to sharpen); β as given,
    else as ``prior`` records it, else
    :data:`~sortsketch.repair.decision.SHARPNESS_DEFAULT`.

    Raises:
        UsageError: an unknown decision, β out of range, or a β given for the MAP.
    """
    recorded = prior.settings.get("expected_sharpness") if prior is not None else None
    chosen: Decision | None
    if decision is not None:
        chosen = check_decision(decision)
    elif prior is not None:
        chosen = "expected" if recorded is not None else "map"
    else:
        chosen = "expected" if sharpness is not None else None
    if chosen == "map":
        if sharpness is not None:
            raise UsageError("a sharpness is for the expected-overlap decision (--decision "
                             "expected), not the MAP")
        return chosen, SHARPNESS_DEFAULT
    beta = sharpness if sharpness is not None else (
        recorded if recorded is not None else SHARPNESS_DEFAULT)
    return chosen, check_sharpness(beta)
