"""Tests of the templates (sortsketch.templates): each writes a sketch that checks, with no
driver warnings, and a scenario whose dry-run session shows the taps falling."""

from __future__ import annotations

import functools
from pathlib import Path

import pytest

from sortsketch.behaviour.contract import driver_warnings
from sortsketch.errors import UsageError
from sortsketch.language import compile_source
from sortsketch.session import interact, repair_loop
from sortsketch.simulation.scenario import parse_scenario
from sortsketch.templates import TEMPLATES, template_files


@pytest.mark.parametrize("template", TEMPLATES)
def test_a_template_is_a_renamed_sketch_its_scenario_and_a_readme(template: str) -> None:
    files = template_files("mine", template)
    assert sorted(files) == ["README.md", "mine.sks", "scenario.toml"]
    program = compile_source(files["mine.sks"], "mine.sks")
    assert program.name == "mine"
    assert files["mine.sks"].lstrip().startswith("//")  # commented
    parse_scenario(files["scenario.toml"], program, "scenario.toml")
    assert "sortsketch session mine" in files["README.md"]
    assert driver_warnings(program, "robot") == [] and driver_warnings(program, "sim") == []


@pytest.mark.parametrize("template", TEMPLATES)
def test_a_templates_dry_run_session_shows_the_taps_falling(template: str, tmp_path: Path) -> None:
    files = template_files("mine", template)
    program = compile_source(files["mine.sks"], "mine.sks")
    scenario = parse_scenario(files["scenario.toml"], program, "scenario.toml")
    taps = [
        [it.taps for it in repair_loop(program, 5, seed, tmp_path / f"s{seed}", None,
                                       functools.partial(interact, scenario=scenario))]
        for seed in (0, 1)
        if (tmp_path / f"s{seed}").mkdir() is None
    ]
    for per_iteration in taps:
        assert per_iteration[0] >= 2, per_iteration
        assert sum(per_iteration[3:]) < per_iteration[0], per_iteration


def test_bad_names_and_templates_are_usage_errors() -> None:
    for name in ("../x", "", "a b", "9lives", "x" * 65):
        with pytest.raises(UsageError, match="a behaviour's name is a sketch name"):
            template_files(name, "blank")
    with pytest.raises(UsageError, match="unknown template 'dance' \\(templates: storytelling, "
                                         "neck, qa, greeter, blank\\)"):
        template_files("mine", "dance")
