"""The review page's state diagram: which edge fired on a tick, and ``GET /api/diagram``."""

from __future__ import annotations

import shutil
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_review_api import write_neck_recording

from sortsketch.behaviour.diagram import expr_text, fired_edge, transitions
from sortsketch.engine.interpreter import Interpreter, tick_inputs
from sortsketch.language import compile_source, load
from sortsketch.review.api import ReviewSession
from sortsketch.review.server import make_app

needs_dot = pytest.mark.skipif(shutil.which("dot") is None,
                               reason="Graphviz (Debian package graphviz) is not installed")


def svg_ids(text: str) -> set[str]:
    return {el.get("id", "") for el in ET.fromstring(text).iter() if el.get("id")}


def fired_on_each_tick(program: Any, inputs: dict[str, np.ndarray], n: int) -> list[Any]:
    """(before, after, fired edge index) per tick, from the explaining interpreter."""
    holes = program.initial_holes()
    interp = Interpreter(program.admitting(holes), holes, explain=True)
    interp.reset()
    out = []
    for row in tick_inputs(program, inputs, n):
        before = interp.state
        result = interp.step(row)
        steps = [(node.span.line, node.span.column, taken) for node, taken in result.branches]
        out.append((before, result.state, fired_edge(program, before, result.state, steps)))
    return out


PRIORITY = compile_source(
    'states "a", "b", "c";\n'
    "input x: bool; input y: bool;\n"
    "transition {\n"
    '  if (curState == "a") {\n'
    '    if (x) { if (y) { return "b"; } else { return "c"; } }\n'
    '    return "b";\n'
    "  }\n"
    '  if (y) { return "a"; }\n'
    "}\n", "priority.sks")


def test_the_first_return_reached_is_the_edge_that_fired_and_no_return_is_no_edge() -> None:
    edges = transitions(PRIORITY)
    rng = np.random.default_rng(3)
    n = 400
    inputs = {"x": rng.random(n) < 0.5, "y": rng.random(n) < 0.3}
    seen = set()
    for t, (before, after, k) in enumerate(fired_on_each_tick(PRIORITY, inputs, n)):
        x, y = bool(inputs["x"][t]), bool(inputs["y"][t])
        if before == "a":
            # tried in order: x && y -> b, x && !y -> c, otherwise (fall-through) -> b
            expected = ("a", "b", ("x", "y")) if x and y else (
                ("a", "c", ("x", "!y")) if x else ("a", "b", ()))
        elif y:
            expected = (before, "a", ("y",))
        else:
            assert k is None, (t, before, after)  # no return: the state stays, no edge
            continue
        assert k is not None
        edge = edges[k]
        assert (edge.source, edge.target, tuple(expr_text(g) for g in edge.guards)) == expected
        seen.add(k)
    assert seen == set(range(len(edges)))  # every edge fired at least once


def test_a_trail_that_ends_elsewhere_than_the_edge_it_matches_is_no_edge() -> None:
    at = PRIORITY.transition[1].span  # if (y) { return "a"; }
    assert fired_edge(PRIORITY, "b", "a", [(at.line, at.column, 0)]) == 3
    assert fired_edge(PRIORITY, "b", "c", [(at.line, at.column, 0)]) is None  # y -> "a"
    assert fired_edge(PRIORITY, "b", "b", [(at.line, at.column, 1)]) is None
    assert fired_edge(PRIORITY, "b", "a", [(at.line + 1, at.column, 0)]) is None


def test_the_tick_inspector_names_the_diagram_edge_of_every_neck_transition(
    tmp_path: Path,
) -> None:
    write_neck_recording(tmp_path / "a.jsonl")
    session = ReviewSession([tmp_path])
    session.setup()
    edges = transitions(load("neck"))
    n = session.recording("a.jsonl")["n_ticks"]
    moves = []
    for t in range(n):
        info = session.explain_tick("a.jsonl", t)
        if info["state_before"] == info["state"]:
            assert info["edge"] is None, t  # neck has no self-loops
            continue
        edge = edges[int(info["edge"].removeprefix("edge-"))]
        assert (edge.source, edge.target) == (info["state_before"], info["state"])
        moves.append((t, edge.source, edge.target))
    # the early advance (a glance taken for a tilt), the Go-back tap at 3.5 s, the real tilt
    assert [m[1:] for m in moves] == [("left1", "right1"), ("right1", "left1"),
                                      ("left1", "right1")]
    assert moves[1][0] == 35


@needs_dot
async def test_the_diagram_route_serves_the_svg_with_the_ids_the_page_highlights(
    tmp_path: Path, aiohttp_client: Any
) -> None:
    write_neck_recording(tmp_path / "a.jsonl")
    write_neck_recording(tmp_path / "b.jsonl", back_tap_ms=3800)
    session = ReviewSession([tmp_path])
    session.setup()
    client = await aiohttp_client(make_app(session))
    resp = await client.get("/api/diagram?recording=a.jsonl")
    assert resp.status == 200
    assert resp.content_type == "image/svg+xml"
    assert resp.headers["Content-Security-Policy"].startswith("default-src 'none'")
    text = await resp.text()
    ids = svg_ids(text)
    assert {f"state-{s}" for s in load("neck").states} <= ids
    assert {f"edge-{k}" for k in range(12)} <= ids
    assert "minTiltAngle" in text  # the holes, with the values the recording ran with
    # one sketch, the same holes: one rendering for both recordings
    assert (await (await client.get("/api/diagram?recording=b.jsonl")).text()) == text
    assert len(session.diagrams) == 1


@needs_dot
async def test_the_diagram_shows_the_holes_the_recording_ran_with(
    tmp_path: Path, aiohttp_client: Any
) -> None:
    from sortsketch.traces import RecordingWriter

    with RecordingWriter(tmp_path / "c.jsonl",
                         {"program": "neck", "tick_ms": 100, "holes": {"minTiltAngle": 55}}) as w:
        w.write(0, "headTiltAngle", 0.0)
    write_neck_recording(tmp_path / "a.jsonl")
    session = ReviewSession([tmp_path])
    session.setup()
    client = await aiohttp_client(make_app(session))
    shown = await (await client.get("/api/diagram?recording=c.jsonl")).text()
    default = await (await client.get("/api/diagram?recording=a.jsonl")).text()
    assert ">55<" in shown and ">55<" not in default
    assert len(session.diagrams) == 2


def holes_table(svg: str) -> dict[str, str]:
    """The diagram's table of holes: ``{hole name: value shown}``."""
    ns = "{http://www.w3.org/2000/svg}"
    node = next(g for g in ET.fromstring(svg).iter(f"{ns}g") if g.get("id") == "holes")
    texts = [t.text or "" for t in node.iter(f"{ns}text")]
    names = {h.name for h in load("neck").holes}
    return {t: texts[i + 1] for i, t in enumerate(texts) if t in names}


@needs_dot
async def test_after_repair_the_diagram_shows_the_repaired_holes_on_request(
    tmp_path: Path, aiohttp_client: Any
) -> None:
    write_neck_recording(tmp_path / "a.jsonl")
    write_neck_recording(tmp_path / "b.jsonl", back_tap_ms=3800)
    session = ReviewSession([tmp_path])
    session.setup()
    client = await aiohttp_client(make_app(session))
    resp = await client.get("/api/diagram?recording=a.jsonl&holes=repaired")
    assert resp.status == 400
    assert await resp.json() == {
        "error": "no repaired holes for a.jsonl: run Repair over its sketch first"}
    recorded = await (await client.get("/api/diagram?recording=a.jsonl")).text()
    summary = await (await client.post(
        "/api/repair", json={"recordings": ["a.jsonl", "b.jsonl"]})).json()
    new = {h["name"]: h["new"] for h in summary["holes"]}
    assert new["minTiltAngle"] != 40.0  # the repair changed a hole the diagram shows
    resp = await client.get("/api/diagram?recording=a.jsonl&holes=repaired")
    assert resp.status == 200
    repaired = await resp.text()
    # the recorded diagram still shows the holes the recording ran with
    assert await (await client.get("/api/diagram?recording=a.jsonl")).text() == recorded
    # the same states and edges; the holes table shows the repaired values
    assert svg_ids(repaired) == svg_ids(recorded)
    assert holes_table(recorded) == {
        "minTiltAngle": "40", "tiltWindow": "2000", "useAvgOp": "false"}
    assert holes_table(repaired) == {
        "minTiltAngle": f"{new['minTiltAngle']:g}", "tiltWindow": f"{new['tiltWindow']:g}",
        "useAvgOp": str(new["useAvgOp"]).lower()}
    assert len(session.diagrams) == 2
    resp = await client.get("/api/diagram?recording=a.jsonl&holes=proposed")
    assert resp.status == 400
    assert await resp.json() == {
        "error": "holes must be 'recorded' or 'repaired', not 'proposed'"}


async def test_without_graphviz_the_diagram_route_answers_503_with_one_line(
    tmp_path: Path, aiohttp_client: Any
) -> None:
    write_neck_recording(tmp_path / "a.jsonl")
    session = ReviewSession([tmp_path], dot="no-such-graphviz-dot")
    session.setup()
    client = await aiohttp_client(make_app(session))
    resp = await client.get("/api/diagram?recording=a.jsonl")
    assert resp.status == 503
    assert await resp.json() == {
        "error": "the diagram needs Graphviz's dot: apt-get install graphviz"}


async def test_the_diagram_route_refuses_unknown_names_a_missing_query_and_no_token(
    tmp_path: Path, aiohttp_client: Any
) -> None:
    write_neck_recording(tmp_path / "a.jsonl")
    (tmp_path / "neck.sks").write_text("not a sketch")
    session = ReviewSession([tmp_path])
    session.setup()
    client = await aiohttp_client(make_app(session, token="diagram-0123456789abcdef"))
    assert (await client.get("/api/diagram?recording=a.jsonl")).status == 403
    headers = {"X-Sortsketch-Token": "diagram-0123456789abcdef"}
    for query, status, error in [
        ("?recording=../a.jsonl", 404, "no recording named '../a.jsonl' in this review session"),
        ("?recording=neck.sks", 404, "no recording named 'neck.sks' in this review session"),
        ("", 400, "the diagram needs ?recording=NAME"),
    ]:
        resp = await client.get("/api/diagram" + query, headers=headers)
        assert resp.status == status
        assert (await resp.json())["error"] == error
