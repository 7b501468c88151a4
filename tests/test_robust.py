"""Feedback that may be wrong (sortsketch.repair.robust): a tap errs with rate ε."""

from __future__ import annotations

import numpy as np
import pytest

from sortsketch.errors import UsageError
from sortsketch.language import compile_source
from sortsketch.repair import Example
from sortsketch.repair.pipeline import evidence_of, repair
from sortsketch.repair.posterior import Posterior
from sortsketch.repair.robust import one_hot, with_feedback_error

THREE = """program three;
tick 100;
states "lo", "hi";
input x: number;
hole level ~ categorical(1: 1, 2: 2, 3: 1) = 2;
transition {
  if (x > level) { return "hi"; }
  return "lo";
}
"""
PROGRAM = compile_source(THREE, "three.sks")
X = np.array([0.0, 1.5, 2.5, 3.5])
RECORDED = ["lo", "lo", "lo", "hi"]  # what level 3 does
WRONG = ["lo", "hi", "hi", "hi"]  # a wrong tap rewrote ticks 1-2: what level 1 does


def tapped() -> Example:
    """A corrected trace from one wrong tap: overlaps of levels 1, 2, 3 with it 1, .75, .5;
    with the recorded trace .5, .75, 1."""
    return Example({"x": X}, 4, WRONG, recorded=RECORDED)


def test_a_wrong_tap_moves_the_posterior_less_with_a_feedback_error_rate() -> None:
    # prior 1:2:1; ε = 0: (.25 x 1, .5 x .75, .25 x .5) / .75
    plain = repair(PROGRAM, [tapped()], current={"level": 2})
    # ε = .3: likelihood .7 x (1, .75, .5) + .3 x (.5, .75, 1) = (.85, .75, .65)
    robust = repair(PROGRAM, [tapped()], current={"level": 2}, feedback_error=0.3)
    assert isinstance(plain.posterior, Posterior) and isinstance(robust.posterior, Posterior)
    np.testing.assert_allclose(plain.posterior.probs, np.array([0.25, 0.375, 0.125]) / 0.75)
    np.testing.assert_allclose(
        robust.posterior.probs, np.array([0.25 * 0.85, 0.5 * 0.75, 0.25 * 0.65]) / 0.75
    )
    # the level the wrong tap asks for gains less: .25 -> .283 instead of .333
    assert robust.posterior.probs[0] < plain.posterior.probs[0]
    # the overlaps shown are still the plain ones
    assert robust.overlap_before == plain.overlap_before == [0.75]
    assert robust.posterior.settings == {"feedback_error": 0.3}
    assert robust.posterior.history[-1]["feedback_error"] == 0.3


def test_a_given_target_has_no_taps_to_be_wrong() -> None:
    given = Example({"x": X}, 4, WRONG)
    assert with_feedback_error(PROGRAM.states, given, 0.3) is given
    a = repair(PROGRAM, [given], current={"level": 2})
    b = repair(PROGRAM, [given], current={"level": 2}, feedback_error=0.3)
    assert isinstance(a.posterior, Posterior) and isinstance(b.posterior, Posterior)
    np.testing.assert_array_equal(a.posterior.probs, b.posterior.probs)


def test_the_soft_target_mixes_the_correction_and_the_recording() -> None:
    soft = with_feedback_error(PROGRAM.states, tapped(), 0.25).soft
    assert soft is not None
    np.testing.assert_allclose(soft, [[1, 0], [0.25, 0.75], [0.25, 0.75], [0, 1]])
    np.testing.assert_allclose(soft.sum(axis=1), 1.0)


def test_evidence_from_taps_keeps_the_recorded_trace_and_a_given_target_does_not() -> None:
    inputs = {"x": X}
    derived = evidence_of(PROGRAM, inputs, 4, label="t", states=RECORDED)
    assert derived.example.recorded == RECORDED
    given = evidence_of(PROGRAM, inputs, 4, label="t", states=RECORDED, target=WRONG)
    assert given.example.recorded is None


@pytest.mark.parametrize("eps", [-0.1, 1.0, 2, float("nan")])
def test_an_error_rate_out_of_range_is_a_usage_error(eps: float) -> None:
    with pytest.raises(UsageError, match="feedback-error rate must be a number from 0"):
        repair(PROGRAM, [tapped()], current={"level": 2}, feedback_error=eps)


def test_one_hot_names_an_unknown_state() -> None:
    with pytest.raises(ValueError, match="'mid' is not one of"):
        one_hot(PROGRAM.states, ["lo", "mid"])
