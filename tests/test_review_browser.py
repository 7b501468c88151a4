"""The review page in Debian's headless chromium: bands, drag-to-correct, repair, screenshot."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import pytest
from browser import screenshot, serve_in_thread
from test_review_api import write_neck_recording

from sortsketch.repair.corrections import load_corrections
from sortsketch.review.api import ReviewSession
from sortsketch.review.server import make_app

DOCS_SCREENSHOT = Path(__file__).resolve().parent.parent / "docs" / "screenshots" / "review.png"


@pytest.fixture
def served(tmp_path: Path) -> Any:
    write_neck_recording(tmp_path / "session1.jsonl")
    write_neck_recording(tmp_path / "session2.jsonl", back_tap_ms=3800)
    session = ReviewSession([tmp_path])
    session.setup()
    with serve_in_thread(make_app(session)) as url:
        yield url, tmp_path


def band_point(page: Any, key: str, ms: float) -> tuple[float, float]:
    """Page coordinates of time ``ms`` in the middle of the canvas row ``key``."""
    x, y = page.evaluate(
        """([key, ms]) => {
            const row = review.rows.find((r) => r.key === key);
            const box = document.getElementById("timeline").getBoundingClientRect();
            return [box.left + review.xOf(ms), box.top + row.y + row.h / 2];
        }""",
        [key, ms],
    )
    return float(x), float(y)


def test_the_page_loads_a_recording_and_draws_its_state_bands(
    browser_page: Any, served: Any
) -> None:
    url, _ = served
    page = browser_page
    page.goto(url)
    page.wait_for_function("review.data !== null && review.rows.length > 0")
    assert page.locator("#recording option").all_inner_texts() == [
        "session1.jsonl (neck)", "session2.jsonl (neck)"
    ]
    rows = page.evaluate("review.rows.map((r) => r.key)")
    assert rows == ["headTiltAngle", "taps", "states", "corrected", "outputs"]
    # The band pixels really are painted in the state's colour: left1 at 1 s, right1 at 3.2 s.
    colours = page.evaluate(
        """() => {
            const c = document.getElementById("timeline"), g = c.getContext("2d");
            const r = window.devicePixelRatio || 1;
            const row = review.rows.find((x) => x.key === "states");
            const px = (ms) => Array.from(g.getImageData(
                Math.round(review.xOf(ms) * r), Math.round((row.y + 3) * r), 1, 1).data);
            return [px(1000), px(3200)];
        }"""
    )
    assert colours[0][:3] == [0x4E, 0x79, 0xA7]  # left1: first palette colour
    assert colours[1][:3] == [0xF2, 0x8E, 0x2B]  # right1: second
    # Scrubbing to 3.5 s explains the Go-back transition.
    x, y = band_point(page, "states", 3550)
    page.mouse.move(x, y)
    page.wait_for_function("document.getElementById('tick-title').textContent.startsWith('35 ')")
    assert "right1 → left1" in page.locator("#tick-title").inner_text()
    held = page.locator("#branches li .held + code").all_inner_texts()
    assert held == ['if (curState == "right1")', "if (goBackTapped)"]


def test_dragging_on_the_corrected_band_saves_the_interval(
    browser_page: Any, served: Any
) -> None:
    url, folder = served
    page = browser_page
    page.goto(url)
    page.wait_for_function("review.data !== null")
    page.select_option("#correction-state", "right1")
    x0, y = band_point(page, "corrected", 8000)
    x1, _ = band_point(page, "corrected", 10000)
    page.mouse.move(x0, y)
    page.mouse.down()
    page.mouse.move((x0 + x1) / 2, y, steps=3)
    page.mouse.move(x1, y, steps=3)
    page.mouse.up()
    page.wait_for_function("review.data.corrections.length === 1")
    page.locator("#corrections li.correction").wait_for()
    saved = load_corrections(folder / "session1.corrections.json")
    assert len(saved) == 1
    c = saved[0]
    assert c.state == "right1"
    assert abs(c.from_ms - 8000) <= 100 and abs(c.to_ms - 10000) <= 100
    assert c.from_ms % 100 == 0 and c.to_ms % 100 == 0
    # Reloading the page shows the saved correction again.
    page.reload()
    page.wait_for_function("review.data !== null && review.data.corrections.length === 1")
    assert "right1" in page.locator("#corrections li.correction select").input_value()


def test_repair_shows_the_repaired_holes_and_bands_and_saves_them(
    browser_page: Any, served: Any
) -> None:
    url, folder = served
    page = browser_page
    page.goto(url)
    page.wait_for_function("review.data !== null")
    page.click("#repair")
    page.locator("#repaired-holes").wait_for()
    rows = page.locator("#repaired-holes tr").all_inner_texts()
    assert rows[0].split() == ["hole", "old", "new"]
    cells = {r.split()[0]: r.split() for r in rows[1:]}
    assert cells["minTiltAngle"][1] == "40"
    assert float(cells["minTiltAngle"][3]) >= 45 or cells["useAvgOp"][3] == "true"
    overlaps = page.locator("#overlaps tr").all_inner_texts()[1:]
    for line in overlaps:
        _, before, after = line.split()
        assert float(after) > float(before)
    assert page.locator(".marginal canvas").count() == 3
    status = page.locator("#status").inner_text()
    assert status.startswith("repaired by bayes (λ = 1, ε = 0, expected overlap, β = 10) over "), status
    assert "repaired" in page.evaluate("review.rows.map((r) => r.key)")
    x, y = band_point(page, "states", 3050)
    page.mouse.move(x, y)
    page.wait_for_function("document.getElementById('tick-title').textContent.startsWith('30 ')")
    shot = screenshot(page, "review")
    if os.environ.get("SORTSKETCH_UPDATE_SCREENSHOTS") == "1":  # docs/ only when asked
        DOCS_SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(shot, DOCS_SCREENSHOT)
    page.click("#save")
    page.wait_for_function("document.getElementById('status').textContent.startsWith('saved holes')")
    holes = json.loads((folder / "neck.holes.json").read_text())
    assert holes["minTiltAngle"] == float(cells["minTiltAngle"][3])
    assert (folder / "neck.posterior.npz").exists()


def test_with_a_token_the_page_loads_corrects_repairs_and_saves_and_without_it_is_refused(
    browser_page: Any, tmp_path: Path
) -> None:
    token = "browser-0123456789abcdef"
    write_neck_recording(tmp_path / "session1.jsonl")
    session = ReviewSession([tmp_path])
    session.setup()
    page = browser_page
    with serve_in_thread(make_app(session, token)) as url:
        refused = page.goto(url)
        assert refused is not None and refused.status == 403
        page.goto(f"{url}/?token={token}")
        page.wait_for_function("review.data !== null && review.rows.length > 0")
        assert page.locator("#recording option").all_inner_texts() == ["session1.jsonl (neck)"]
        if shutil.which("dot") is not None:  # the diagram's request carries the token too
            page.wait_for_function("review.diagram !== null")
        x0, y = band_point(page, "corrected", 8000)
        x1, _ = band_point(page, "corrected", 10000)
        page.mouse.move(x0, y)
        page.mouse.down()
        page.mouse.move(x1, y, steps=4)
        page.mouse.up()
        page.wait_for_function("review.data.corrections.length === 1")
        assert len(load_corrections(tmp_path / "session1.corrections.json")) == 1
        page.click("#repair")
        page.locator("#repaired-holes").wait_for()
        page.click("#save")
        page.wait_for_function(
            "document.getElementById('status').textContent.startsWith('saved holes')"
        )
        assert (tmp_path / "neck.holes.json").exists()
        # A script of the page without the token (as another site would send it) is refused.
        status = page.evaluate(
            """async () => (await fetch("/api/repair/save", {method: "POST",
                headers: {"Content-Type": "application/json"}, body: "{}"})).status"""
        )
        assert status == 403


def diagram_classes(page: Any) -> dict[str, list[str]]:
    """The ids of the diagram's highlighted nodes and edges."""
    return page.evaluate(
        """() => ({
            current: [...document.querySelectorAll("#diagram g.current")].map((g) => g.id),
            fired: [...document.querySelectorAll("#diagram g.fired")].map((g) => g.id),
        })"""
    )


@pytest.mark.skipif(shutil.which("dot") is None, reason="Graphviz (graphviz) is not installed")
def test_the_diagram_highlights_the_state_at_the_cursor_and_the_transition_that_fired(
    browser_page: Any, served: Any
) -> None:
    url, _ = served
    page = browser_page
    page.goto(url)
    page.wait_for_function("review.data !== null && review.diagram !== null")
    states = page.evaluate(
        "[...document.querySelectorAll('#diagram g.node')].map((g) => g.id)")
    assert [s for s in states if s.startswith("state-")] == [
        f"state-{s}" for s in ("left1", "right1", "left2", "right2", "left3", "right3", "done")]
    assert diagram_classes(page) == {"current": [], "fired": []}
    # 3.5 s: the Go-back tap takes right1 back to left1 (the neck's edge-1)
    x, y = band_point(page, "states", 3550)
    page.mouse.move(x, y)
    page.wait_for_function("document.getElementById('tick-title').textContent.startsWith('35 ')")
    page.wait_for_function("document.querySelector('#diagram g.fired') !== null")
    assert diagram_classes(page) == {"current": ["state-left1"], "fired": ["edge-1"]}
    label = page.evaluate("document.querySelector('#diagram g.fired').textContent")
    assert "goBackTapped" in label
    fired_stroke = page.evaluate(
        "getComputedStyle(document.querySelector('#diagram g.fired path')).stroke")
    assert fired_stroke == "rgb(214, 45, 32)"
    shot = screenshot(page, "review-diagram")
    assert shot.stat().st_size > 10_000
    # 4.5 s: no transition, the state stays left1: the node only
    x, y = band_point(page, "states", 4550)
    page.mouse.move(x, y)
    page.wait_for_function("document.getElementById('tick-title').textContent.startsWith('45 ')")
    page.wait_for_function("document.querySelector('#diagram g.fired') === null")
    assert diagram_classes(page) == {"current": ["state-left1"], "fired": []}


@pytest.mark.skipif(shutil.which("dot") is None, reason="Graphviz (graphviz) is not installed")
def test_after_repair_the_diagram_shows_the_repaired_holes(
    browser_page: Any, served: Any
) -> None:
    url, _ = served
    page = browser_page
    page.goto(url)
    page.wait_for_function("review.data !== null && review.diagram !== null")
    shown = r"""() => [...document.querySelectorAll('#diagram g.node')]
        .find((g) => g.id === 'holes').textContent.split(/\s+/).join("")"""
    assert "minTiltAngle40" in page.evaluate(shown)
    assert page.locator("#diagram-holes").inner_text() == "with the holes the recording ran with"
    page.click("#repair")
    page.locator("#repaired-holes").wait_for()
    new = page.evaluate("review.repair.holes.find((h) => h.name === 'minTiltAngle').new")
    assert new != 40
    page.wait_for_function(
        "document.getElementById('diagram').dataset.holes === 'repaired' && review.diagram !== null")
    assert f"minTiltAngle{new:g}" in page.evaluate(shown)
    assert page.locator("#diagram-holes").inner_text() == "with the repaired holes"
    # the cursor still highlights the state and the transition on the new diagram
    x, y = band_point(page, "states", 3550)
    page.mouse.move(x, y)
    page.wait_for_function("document.querySelector('#diagram g.fired') !== null")
    assert diagram_classes(page) == {"current": ["state-left1"], "fired": ["edge-1"]}
    # another recording shows the holes it ran with again
    page.select_option("#recording", "session2.jsonl")
    page.wait_for_function(
        "review.data.name === 'session2.jsonl' && review.diagram !== null"
        " && document.getElementById('diagram').dataset.holes === 'recorded'")
    assert "minTiltAngle40" in page.evaluate(shown)


def test_without_graphviz_the_page_shows_a_one_line_note_instead_of_the_diagram(
    browser_page: Any, tmp_path: Path
) -> None:
    write_neck_recording(tmp_path / "session1.jsonl")
    session = ReviewSession([tmp_path], dot="no-such-graphviz-dot")
    session.setup()
    page = browser_page
    with serve_in_thread(make_app(session)) as url:
        page.goto(url)
        page.locator("#diagram-note").wait_for()
        assert page.locator("#diagram-note").inner_text() == (
            "No state diagram: the diagram needs Graphviz's dot: apt-get install graphviz")
        x, y = band_point(page, "states", 3550)
        page.mouse.move(x, y)  # the tick inspector still works without the diagram
        page.wait_for_function(
            "document.getElementById('tick-title').textContent.startsWith('35 ')")
        assert page.locator("#diagram svg").count() == 0
