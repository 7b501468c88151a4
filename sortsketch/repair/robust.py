"""Feedback that may be wrong: the likelihood of a corrected trace when a tap errs with rate ε.

The paper's likelihood (Eq. 3) takes the implicitly corrected trace ``Ô`` as
what the user meant: ``Pr(Ô | θ) ∝ Overlap(K[θ](I), Ô)``. People miss taps
and tap the wrong button (the paper's Sec. V: three of its ten users did not
fix a wrong transition), and one such tap rewrites a stretch of the trace.

With an explicit error rate, each tap is right with probability ``1 - ε``
and wrong with probability ``ε``; a wrong tap asked for nothing, so where it
rewrote the trace the robot's recorded state ``O`` stands. Marginalising the
paper's likelihood over which taps were right gives, by linearity of the
overlap in its ticks,

    ``Pr(taps | θ) ∝ E[Overlap(θ, Ô_c)] = (1 - ε) Overlap(θ, Ô) + ε Overlap(θ, O)``

exactly when the taps' corrections do not overlap (Alg. 1 rewrites disjoint
stretches; where a later tap rewrites an earlier one's ticks, this is the
trace-level mixture, an approximation). It is the expected overlap against a
soft desired trace, ``(1 - ε)·Ô + ε·O`` per tick (shape ``(T, S)``), scored
by :meth:`~sortsketch.repair.Example.score` like credit assignment's soft
traces (:mod:`sortsketch.repair.credit`), with which it composes (the soft
trace takes the place of ``Ô``). ε = 0 is the paper's.

A trace whose target was given (a simulator's truth, ``--target``) has no
taps to be wrong: it is scored as it is.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sortsketch.repair import Example
from sortsketch.repair.posterior import check_feedback_error


def one_hot(states: Sequence[str], trace: Sequence[str]) -> np.ndarray:
    """A state trace as a certain soft trace, shape ``(T, S)``: row ``t`` is 1 at ``trace[t]``.

    Raises:
        ValueError: a state of ``trace`` is not in ``states``.
    """
    column = {s: k for k, s in enumerate(states)}
    names = list(trace)
    soft = np.zeros((len(names), len(states)))
    try:
        soft[np.arange(len(names)), [column[s] for s in names]] = 1.0
    except KeyError as e:
        raise ValueError(f"state {e.args[0]!r} is not one of {list(states)}") from None
    return soft


def with_feedback_error(
    states: Sequence[str], example: Example, feedback_error: float
) -> Example:
    """``example`` scored as if each of its taps were wrong with probability ε.

    Args:
        states: the sketch's states (the soft trace's columns, in order).
        example: evidence whose target was corrected from taps
            (``example.recorded`` set, as :func:`~sortsketch.repair.evidence.evidence_of`
            does); any other example is returned as it is.
        feedback_error: ε in [0, 1).

    Returns:
        An example with the soft target ``(1 - ε)·Ô + ε·O``, shape ``(T, S)``
        (``Ô`` the corrected trace or the credit-assignment soft trace, ``O``
        the recorded one); the same ``target`` for display.

    Raises:
        UsageError: ε out of range.
    """
    eps = check_feedback_error(feedback_error)
    if eps == 0.0 or example.recorded is None:
        return example
    wanted = example.soft if example.soft is not None else one_hot(states, example.target)
    soft = (1.0 - eps) * wanted + eps * one_hot(states, example.recorded)
    return Example(example.inputs, example.n_ticks, example.target, soft, example.recorded)
