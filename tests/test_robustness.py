"""experiment robustness (issue #15 5b): people who miss or mistake taps, two likelihoods."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import numpy as np
import pytest

from sortsketch.errors import UsageError
from sortsketch.experiments import robustness


def test_the_conditions_are_clean_then_each_level_and_kind() -> None:
    config = robustness.Config(levels=(0.1, 0.2), kinds=("miss", "both"))
    names = [robustness.condition_name(*c) for c in robustness.conditions(config)]
    assert names == ["clean", "miss 10%", "both 10%", "miss 20%", "both 20%"]
    assert robustness.feedback_rates("both", 0.2) == (0.1, 0.1)
    assert robustness.feedback_rates("wrong", 0.3) == (0.0, 0.3)
    assert robustness.arms(config) == [(0.0, "window", "map"), (0.2, "window", "map")]
    assert robustness.arms(robustness.Config(feedback_error=0)) == [(0.0, "window", "map")]
    both = robustness.Config(feedback_models=("window", "credit"))
    assert [robustness.arm_name(*a) for a in robustness.arms(both)] == [
        "eps=0", "eps=0.2", "eps=0 credit", "eps=0.2 credit"]
    decided = robustness.Config(feedback_error=0, decisions=("map", "expected"))
    assert [robustness.arm_name(*a) for a in robustness.arms(decided)] == [
        "eps=0", "eps=0 expected"]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"kinds": ("late",)}, "unknown kind 'late'"),
        ({"kinds": ()}, "unknown kind ''"),
        ({"levels": (0.0,)}, r"an error level must be in \(0, 1\], not 0.0"),
        ({"feedback_error": 1.0}, "feedback-error rate must be a number from 0"),
        ({"tasks": ("dance",)}, "unknown task 'dance' for experiment robustness"),
        ({"feedback_models": ("oracle",)}, "unknown feedback model 'oracle'"),
        ({"decisions": ("mean",)}, "unknown decision 'mean'"),
        ({"sharpness": -1.0}, "sharpness must be a number from 0 to 1000"),
    ],
)
def test_a_bad_config_is_a_one_line_usage_error(kwargs: dict, message: str) -> None:
    with pytest.raises(UsageError, match=message):
        robustness.Config(**kwargs)


def test_a_quick_run_has_both_arms_on_the_same_people_and_the_bar_in_its_table() -> None:
    config = robustness.quick(robustness.Config(tasks=("neck",), kinds=("wrong",)))
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = robustness.run(config, pool)
    assert results["conditions"] == ["clean", "wrong 20%"]
    assert results["arms"] == ["eps=0", "eps=0.2"]
    per = results["tasks"]["neck"]
    for arm in results["arms"]:
        for name in results["conditions"]:
            cell = per[arm][name]
            assert len(cell["overlap_mean"]) == len(cell["taps_mean"]) == config.iterations
            assert all(0 <= v <= 1 for v in cell["overlap_mean"])
    # the same people: the first interaction (before any repair) is the same in both arms
    assert per["eps=0"]["wrong 20%"]["taps_mean"][0] == per["eps=0.2"]["wrong 20%"]["taps_mean"][0]
    text = robustness.table(results)
    assert "| neck | wrong 20% |" in text
    assert "At 20 % (the bar: within 3 points of clean feedback" in text
    assert set(robustness.figures(results)) == {"robustness", "robustness_gap"}


def test_the_gap_to_clean_is_paired_person_by_person_with_its_standard_error() -> None:
    test = np.array([0.9, 0.8, 0.5, 1.0])  # the test overlap of four grid points
    clean = [{"index": [2, 0]}, {"index": [2, 3]}, {"index": [0, 0]}]  # finals .9, 1, .9
    other = [{"index": [0, 1]}, {"index": [0, 0]}, {"index": [3, 2]}]  # finals .8, .9, .5
    # differences -.1, -.1, -.4: mean -.2, SD (ddof 1) sqrt(.03) = .1732, SE .1
    gap = robustness.paired_gap(test, clean, other)
    assert gap["gap_mean"] == pytest.approx(-0.2)
    assert gap["gap_se"] == pytest.approx(0.1)
    assert robustness.paired_gap(test, clean[:1], other[:1]) == pytest.approx(
        {"gap_mean": -0.1, "gap_se": 0.0})
    with pytest.raises(ValueError, match="1 clean runs against 2"):
        robustness.paired_gap(test, clean[:1], other[:2])


def test_the_verdict_says_when_the_people_are_too_few_to_tell() -> None:
    assert robustness.verdict(-0.01, 0.002) == "meets"
    assert robustness.verdict(-0.05, 0.002) == "short"
    assert robustness.verdict(-0.02, 0.01) == "meets, within noise"
    assert robustness.verdict(-0.04, 0.01) == "short, within noise"


def test_credit_assignment_is_an_arm_on_the_same_people() -> None:
    config = replace(robustness.quick(robustness.Config(tasks=("neck",), kinds=("miss",))),
                     feedback_error=0.0, feedback_models=("window", "credit"))
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = robustness.run(config, pool)
    assert results["arms"] == ["eps=0", "eps=0 credit"]
    per = results["tasks"]["neck"]
    # the first interaction (initial holes) is the same person in both arms
    assert per["eps=0"]["miss 20%"]["taps_mean"][0] == per["eps=0 credit"]["miss 20%"]["taps_mean"][0]
    assert per["eps=0"]["clean"]["gap_mean"] == per["eps=0"]["clean"]["gap_se"] == 0.0
    assert "| eps=0 | eps=0 credit |" in robustness.table(results)


def test_the_expected_overlap_decision_is_an_arm_on_the_same_people() -> None:
    config = replace(robustness.quick(robustness.Config(tasks=("neck",), kinds=("miss",))),
                     feedback_error=0.0, decisions=("map", "expected"), sharpness=10.0)
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = robustness.run(config, pool)
    assert results["arms"] == ["eps=0", "eps=0 expected"]
    per = results["tasks"]["neck"]
    assert per["eps=0"]["miss 20%"]["taps_mean"][0] == per["eps=0 expected"]["miss 20%"]["taps_mean"][0]
    assert "sharpness 10" in robustness.table(results)
    assert results["config"]["decisions"] == ["map", "expected"]
