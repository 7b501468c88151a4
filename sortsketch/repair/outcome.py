"""What a repair decides (:class:`Outcome`), and what both algorithms share to decide it.

Both the exhaustive repair (:mod:`sortsketch.repair.exhaustive`) and the
searched one (:mod:`sortsketch.repair.coordinate`) return an :class:`Outcome`
under the same two rules (*no evidence, no change*; *ties keep the current
holes*, within :data:`TIE_RTOL`), score the current holes the same way when
they lie off the grid (:func:`trace_overlaps`) and record the same settings in
a new posterior (:func:`posterior_settings`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from sortsketch.engine.interpreter import run_trace
from sortsketch.jsonvalues import json_value
from sortsketch.language import Program
from sortsketch.language.ast import Value
from sortsketch.repair import Example
from sortsketch.repair.particles import FactorPosterior
from sortsketch.repair.posterior import FEEDBACK_ERROR_DEFAULT, FORGET_DEFAULT, Posterior

__all__ = [
    "EXHAUSTIVE_GUARANTEE",
    "METHODS",
    "TIE_RTOL",
    "AnyPosterior",
    "Clock",
    "Method",
    "Outcome",
    "Verdict",
    "posterior_settings",
    "trace_overlaps",
]

Method = Literal["bayes", "search"]
METHODS: tuple[Method, ...] = ("bayes", "search")

TIE_RTOL = 1e-9
"""Scores within this relative distance of the best count as tied with it."""

Verdict = Literal["repaired", "kept", "nothing to repair"]

EXHAUSTIVE_GUARANTEE = "exact: every grid point scored"

AnyPosterior = Posterior | FactorPosterior

Clock = Callable[[], float]
"""A clock read for a repair's time, in seconds (``time.perf_counter`` unless a caller,
such as a test, injects another)."""



@dataclass
class Outcome:
    """What a repair decided, and the numbers to show for it.

    Attributes:
        method: ``"bayes"`` or ``"search"``.
        verdict: ``"repaired"`` (new holes), ``"kept"`` (the current holes are
            among the best) or ``"nothing to repair"`` (they already produce
            every desired trace; nothing was scored or changed).
        old: the current holes the repair started from.
        holes: the holes to run next.
        index: their grid point, ``None`` if they are not one.
        overlap_before, overlap_after: per example, the overlap of the old and
            the new holes' traces with the desired trace (on the scoring inputs).
        scores: shape ``(N,)``: the posterior (bayes) or the summed overlap
            (search); ``None`` when nothing was scored or the grid was searched,
            not enumerated.
        posterior: the new posterior (bayes), or the prior unchanged when there
            was nothing to repair; ``None`` for search. Dense
            (:class:`Posterior`) when the grid was enumerated, factored
            (:class:`FactorPosterior`) when it was searched.
        grid_size, seconds: the grid's size and the time scoring took.
        changed_names: the holes whose value changed.
        algorithm: ``"exhaustive"`` or ``"coordinate"``
            (:mod:`sortsketch.repair.scalable`); ``guarantee`` says what it
            guarantees.
        factors: per hole, its normalized conditional at the chosen point,
            shape ``(k_h,)`` (searched grids only).
        evaluations: engine runs (one grid block on one trace) the search made.
    """

    method: Method
    verdict: Verdict
    old: dict[str, Value]
    holes: dict[str, Value]
    index: int | None
    overlap_before: list[float]
    overlap_after: list[float]
    scores: np.ndarray | None
    posterior: AnyPosterior | None
    grid_size: int
    seconds: float
    changed_names: list[str] = field(default_factory=list)
    algorithm: str = "exhaustive"
    guarantee: str = EXHAUSTIVE_GUARANTEE
    factors: list[np.ndarray] | None = None
    evaluations: int = 0

    @property
    def decision(self) -> str | None:
        """How a Bayes repair chose the holes to run: ``"expected"`` (its posterior records
        a β, :mod:`sortsketch.repair.decision`) or ``"map"``; ``None`` for search and
        when there was nothing to repair (nothing was chosen)."""
        if self.method != "bayes" or self.posterior is None or self.verdict == "nothing to repair":
            return None
        return "expected" if "expected_sharpness" in self.posterior.settings else "map"

    @property
    def changed(self) -> bool:
        """Whether any hole's value differs from the old one."""
        return bool(self.changed_names)

    def marginals(self, program: Program) -> dict[str, dict[str, list[Any]]]:
        """Per hole: its grid values and the normalized score mass on each (the
        posterior marginal for Bayes, the summed overlap for search). On a searched
        grid, each hole's conditional at the chosen point (see
        :mod:`sortsketch.repair.particles`)."""
        factors = self.factors
        if factors is None and self.scores is None and isinstance(self.posterior, FactorPosterior):
            factors = self.posterior.factors
        if factors is not None:
            return {
                h.name: {"values": [json_value(v) for v in h.grid], "probs": [float(p) for p in f]}
                for h, f in zip(program.holes, factors, strict=True)
            }
        if self.scores is None:
            if not isinstance(self.posterior, Posterior):
                return {}
            scores = self.posterior.probs
        else:
            scores = self.scores
        total = float(scores.sum())
        joint = (scores / total if total > 0 else scores).reshape(
            tuple(len(h.grid) for h in program.holes)
        )
        out = {}
        for axis, h in enumerate(program.holes):
            others = tuple(i for i in range(joint.ndim) if i != axis)
            out[h.name] = {
                "values": [json_value(v) for v in h.grid],
                "probs": [float(p) for p in joint.sum(axis=others)],
            }
        return out


def trace_overlaps(
    program: Program, examples: Sequence[Example], holes: Mapping[str, Value]
) -> list[float]:
    """Each example's overlap under one hole setting (any values of the right types, in
    the grid or not), by the scalar interpreter."""
    runnable = program.admitting(holes)
    return [
        ex.score_trace(program, run_trace(runnable, ex.inputs, ex.n_ticks, dict(holes)).states)
        for ex in examples
    ]


def posterior_settings(
    forget: float, feedback_error: float, sharpness: float | None = None
) -> dict[str, float]:
    """The settings a new posterior records: those that differ from the defaults
    (so the paper's updates write what they always wrote); ``sharpness``, when
    given, is the expected-overlap decision's β (:mod:`sortsketch.repair.decision`)."""
    out = {} if forget == FORGET_DEFAULT else {"forget": forget}
    if feedback_error != FEEDBACK_ERROR_DEFAULT:
        out["feedback_error"] = feedback_error
    if sharpness is not None:
        out["expected_sharpness"] = sharpness
    return out
