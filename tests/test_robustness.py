"""experiment robustness (issue #15 5b): people who miss or mistake taps, two likelihoods."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import pytest

from sortsketch.errors import UsageError
from sortsketch.experiments import robustness


def test_the_conditions_are_clean_then_each_level_and_kind() -> None:
    config = robustness.Config(levels=(0.1, 0.2), kinds=("miss", "both"))
    names = [robustness.condition_name(*c) for c in robustness.conditions(config)]
    assert names == ["clean", "miss 10%", "both 10%", "miss 20%", "both 20%"]
    assert robustness.feedback_rates("both", 0.2) == (0.1, 0.1)
    assert robustness.feedback_rates("wrong", 0.3) == (0.0, 0.3)
    assert robustness.arms(config) == [0.0, 0.2]
    assert robustness.arms(robustness.Config(feedback_error=0)) == [0.0]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"kinds": ("late",)}, "unknown kind 'late'"),
        ({"kinds": ()}, "unknown kind ''"),
        ({"levels": (0.0,)}, r"an error level must be in \(0, 1\], not 0.0"),
        ({"feedback_error": 1.0}, "feedback-error rate must be a number from 0"),
        ({"tasks": ("dance",)}, "unknown task 'dance' for experiment robustness"),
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
    assert set(robustness.figures(results)) == {"robustness"}
