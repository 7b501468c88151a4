"""Tests of experiment people (sortsketch.experiments.people): each behaviour of
sortsketch.simulation.behaviours alone and all together, through experiment users."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import pytest

from sortsketch.errors import UsageError
from sortsketch.experiments import common, people, users


def test_the_quick_config_is_one_person_two_iterations_and_four_conditions() -> None:
    config = people.quick(people.Config(seed=4))
    assert (config.people, config.iterations, config.seed) == (1, 2, 4)
    assert config.tasks == ("neck", "qa") and config.behaviours == ("go_along", "late")
    assert people.conditions(config) == {
        "none": (), "go_along": ("go_along",), "late": ("late",), "all": ("go_along", "late"),
    }
    assert list(people.conditions(people.Config(behaviours=("early",)))) == ["none", "early"]
    assert "all" in people.conditions(people.Config())
    assert len(people.conditions(people.Config())) == 7  # none, five alone, all


def test_bad_tasks_and_behaviours_are_usage_errors() -> None:
    with pytest.raises(UsageError, match=r"^unknown task 'storytelling' for experiment people "
                                         r"\(tasks: neck, qa\)$"):
        people.Config(tasks=("storytelling",))
    with pytest.raises(UsageError, match=r"^unknown behaviour 'shy' \(behaviours: go_along, "
                                         r"late, early, out_of_view, noisy_room\)$"):
        people.Config(behaviours=("shy",))
    with pytest.raises(UsageError, match=r"^experiment users: unknown people model 'odd' "
                                         r"\(models: plain, paper\)$"):
        users.Config(people_model="odd")


def test_a_quick_run_reports_every_condition_and_its_none_is_experiment_users() -> None:
    config = people.quick(people.Config(tasks=("neck",), behaviours=("early", "go_along")))
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = people.run(config, pool)
        plain = users.run(users.Config(("neck",), 1, 2, 0), pool)
    assert results["experiment"] == "people"
    assert results["config"] == common.config_json(config)
    assert list(results["conditions"]) == ["none", "early", "go_along", "all"]
    assert results["conditions"]["all"]["behaviours"] == ["early", "go_along"]
    # the same person as experiment users meets the "none" condition
    assert common.timeless(results["conditions"]["none"]["tasks"]) == \
        common.timeless(plain["tasks"])
    for cond in results["conditions"].values():
        per = cond["tasks"]["neck"]
        for measure in people.MEASURES:
            assert len(per[measure]["mean"]) == len(per[measure]["sd"]) == 2
        assert per["taps"]["mean"][0] == 6  # the initial holes never see a tilt
    text = people.table(results)
    assert text.count("| neck |") == 4 and "the paper's" not in text  # 2 iterations, not 4
    for name in ("none", "early", "go_along", "all"):
        assert f"| neck | {name} | 6.00 → " in text
    assert set(people.figures(results)) == {"people"}


def test_the_table_puts_the_papers_fig6_first_for_four_iterations() -> None:
    row = {"mean": [5.0, 3.0, 2.0, 1.0], "sd": [0.0] * 4}
    per = {m: row for m in people.MEASURES}
    results = {"config": {"tasks": ["qa"], "iterations": 4, "people": 10},
               "conditions": {"none": {"behaviours": [], "description": "as written",
                                       "tasks": {"qa": per}}}}
    lines = people.table(results).splitlines()
    assert lines[2] == "| qa | **the paper's** | 5 … 2.88 | 0.36 … 0.57 | (drawn only) |"
    assert lines[3] == ("| qa | none | 5.00 → 3.00 → 2.00 → 1.00 | 5.00 → 3.00 → 2.00 → 1.00 | "
                        "5.00 → 3.00 → 2.00 → 1.00 |")
