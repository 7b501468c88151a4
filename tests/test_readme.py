"""The README's examples are real: its sketch checks, its error is the checker's own."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from sortsketch.errors import SketchErrors
from sortsketch.language import compile_source

README = (Path(__file__).parent.parent / "README.md").read_text(encoding="utf-8")


def test_the_readme_example_sketch_checks():
    block = re.search(r"```\n(program storytelling;.*?)```", README, re.S)
    assert block is not None
    program = compile_source(block.group(1), "example.sks")
    assert program.states == ("read", "wait", "stop")
    assert [h.name for h in program.holes] == [
        "maxEngagedAngle",
        "engagedWindow",
        "minSpeakingLevel",
        "useAvgOp",
    ]


def test_the_readme_error_example_is_what_the_checker_prints():
    match = re.search(r"\$ cat bad.sks\n(.*?)\$ sortsketch check bad.sks\n(.*?)```", README, re.S)
    assert match is not None
    source, expected = match.group(1), match.group(2)
    with pytest.raises(SketchErrors) as info:
        compile_source(source, "bad.sks")
    assert str(info.value) + "\n" == expected
