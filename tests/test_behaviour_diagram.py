"""Tests of the state diagram (sortsketch.behaviour.diagram) and ``sortsketch diagram``."""

from __future__ import annotations

import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from sortsketch.behaviour.diagram import expr_text, to_dot, transitions
from sortsketch.cli import main
from sortsketch.language import compile_source, load

needs_dot = pytest.mark.skipif(shutil.which("dot") is None,
                               reason="Graphviz (Debian package graphviz) is not installed")


def edges(name: str) -> list[tuple[str, str, str]]:
    return [(e.source, e.target, " && ".join(expr_text(g) for g in e.guards))
            for e in transitions(load(name))]


def test_storytelling_edges_are_read_off_the_transition_block_in_source_order() -> None:
    assert edges("storytelling") == [
        ("read", "wait", "goBackTapped || nextTapped || disengaged"),
        ("read", "stop", "sayFinished && line >= storyLength"),
        ("wait", "read", "goBackTapped || nextTapped || engaged"),
    ]


def test_neck_has_an_advance_per_instruction_and_a_go_back_per_later_state() -> None:
    found = edges("neck")
    assert [(s, t) for s, t, g in found if g == "advance"] == [
        ("left1", "right1"), ("right1", "left2"), ("left2", "right2"), ("right2", "left3"),
        ("left3", "right3"), ("right3", "done")]
    assert len([1 for _, _, g in found if g == "goBackTapped"]) == 6


def test_state_tests_else_branches_and_returns_narrow_the_source_states() -> None:
    program = compile_source(
        'states "a", "b", "c"; input x: bool; input y: bool;'
        ' transition { if (curState != "a") { if (x) { return "a"; } else { return "c"; } }'
        ' if (y) { return "b"; } }', "t.sks")
    assert [(e.source, e.target, " && ".join(expr_text(g) for g in e.guards))
            for e in transitions(program)] == [
        ("a", "b", "y"), ("b", "a", "x"), ("b", "c", "!x"), ("c", "a", "x"), ("c", "c", "!x")]


def test_the_dot_marks_holes_with_their_values_and_numbers_a_states_edges() -> None:
    dot = to_dot(load("storytelling"), {"maxEngagedAngle": 20.0})
    assert '"read" [shape=doublecircle, id="state-read"]' in dot
    assert '<b>disengaged</b>' in dot and "1: " in dot and "2: " in dot
    assert '<b>maxEngagedAngle</b></font></td><td align="left">20</td>' in dot
    assert "disengaged uses engagedWindow, maxEngagedAngle" in dot


@needs_dot
def test_sortsketch_diagram_writes_an_svg_of_every_state_and_edge(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "neck.svg"
    assert main(["diagram", "neck", "--out", str(out)]) == 0
    assert capsys.readouterr().out == f"{out}: the state diagram of neck (7 states)\n"
    svg = ET.parse(out).getroot()
    ids = {el.get("id") for el in svg.iter() if el.get("id")}
    assert {f"state-{s}" for s in load("neck").states} <= ids
    assert {f"edge-{k}" for k in range(12)} <= ids


def test_a_bad_sketch_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["diagram", str(tmp_path / "none.sks"), "--out", str(tmp_path / "x.svg")]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    assert not (tmp_path / "x.svg").exists()


@needs_dot
def test_state_names_with_quotes_and_backslashes_come_back_as_the_svg_ids() -> None:
    from sortsketch.behaviour.diagram import render_svg

    program = compile_source(
        'states "say \\"hi\\"", "back\\\\slash", "x] [id=\\"evil"; input go: bool;'
        ' transition { if (go) { return "back\\\\slash"; } }', "q.sks")
    assert program.states == ('say "hi"', "back\\slash", 'x] [id="evil')
    svg = ET.fromstring(render_svg(to_dot(program)))
    ids = [el.get("id") for el in svg.iter() if el.get("class") == "node"]
    assert ids == ['state-say "hi"', "state-back\\slash", 'state-x] [id="evil']
    shown = [el.findtext("{http://www.w3.org/2000/svg}text") for el in svg.iter()
             if el.get("class") == "node"]
    assert shown == ['say "hi"', "back\\slash", 'x] [id="evil']  # the names as written
    assert [el.get("id") for el in svg.iter() if el.get("class") == "edge"] == [
        "edge-0", "edge-1", "edge-2"]
