"""The review JSON API over a real aiohttp server, on recordings written with RecordingWriter."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sortsketch.engine.interpreter import run_trace
from sortsketch.language import load
from sortsketch.repair.corrections import load_corrections, overlap
from sortsketch.repair.posterior import load_posterior
from sortsketch.repair.posterior_files import holes_from_posterior
from sortsketch.review.api import ReviewRequestError, ReviewSession, decimate, segments
from sortsketch.review.server import make_app
from sortsketch.traces import RecordingWriter, load_trace

JSON = {"Content-Type": "application/json"}  # the server refuses changes of any other type


def write_neck_recording(path: Path, back_tap_ms: float = 3500, n_ticks: int = 120) -> Path:
    """A neck session: a glance to the left (-45 degrees for 2.2 s) that the default
    holes take for a tilt, so the robot advances too early and the user taps "Go back";
    then a real left tilt (-50 degrees for 3 s) that advances for good."""
    with RecordingWriter(path, {"program": "neck", "tick_ms": 100, "holes": {}}) as w:
        for t in range(n_ticks):
            ms = t * 100
            angle = -45.0 if 1000 <= ms < 3200 else -50.0 if 5000 <= ms < 8000 else 0.0
            w.write(ms, "headTiltAngle", angle)
            if ms == back_tap_ms:
                w.write(ms, "goBackTapped", True)
    return path


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    recs = tmp_path / "recs"
    recs.mkdir()
    write_neck_recording(recs / "a.jsonl")
    write_neck_recording(recs / "b.jsonl", back_tap_ms=3800)
    secret = tmp_path / "secret.jsonl"
    write_neck_recording(secret)
    os.symlink(secret, recs / "link.jsonl")
    (tmp_path / "secret.txt").write_text("top secret\n")
    return recs


@pytest.fixture
async def client(folder: Path, aiohttp_client: Any) -> Any:
    session = ReviewSession([folder])
    session.setup()
    return await aiohttp_client(make_app(session))


def test_segments_run_length_encode_a_state_trace() -> None:
    assert segments(["a", "a", "b", "a"]) == [
        {"from": 0, "to": 2, "state": "a"},
        {"from": 2, "to": 3, "state": "b"},
        {"from": 3, "to": 4, "state": "a"},
    ]
    assert segments([]) == []


def test_decimate_keeps_short_streams_and_the_extremes_of_long_ones() -> None:
    short = decimate(np.array([1.0, np.nan, 3.0]), 100, 10)
    assert short == {"t": [0.0, 100.0, 200.0], "v": [1.0, None, 3.0]}
    values = np.zeros(10_000)
    values[4321] = 99.0
    values[7000] = -5.0
    long = decimate(values, 100, 200)
    assert len(long["t"]) <= 200
    assert 99.0 in long["v"] and -5.0 in long["v"]
    assert long["t"][long["v"].index(99.0)] == 432100.0
    assert long["t"] == sorted(long["t"])


async def test_listing_shows_the_folder_recordings_but_not_a_symlink_leading_out(
    client: Any,
) -> None:
    resp = await client.get("/api/recordings")
    assert resp.status == 200
    names = [r["name"] for r in (await resp.json())["recordings"]]
    assert names == ["a.jsonl", "b.jsonl"]


async def test_a_recording_has_states_corrected_band_inputs_and_outputs(
    client: Any, folder: Path
) -> None:
    resp = await client.get("/api/recordings/a.jsonl")
    assert resp.status == 200
    data = await resp.json()
    program = load("neck")
    trace = load_trace(folder / "a.jsonl", program.inputs, 100)
    states = run_trace(program, trace.inputs, trace.n_ticks).states
    assert data["n_ticks"] == 120 == trace.n_ticks
    assert data["states"] == segments(states)
    # The glance advances left1 -> right1 at 3 s, "Go back" at 3.5 s returns; the
    # real tilt advances at 7 s. Implicit correction: the run of right1 ending at
    # the tap was wrong, so left1 lasts until 7 s.
    assert data["states"][:3] == [
        {"from": 0, "to": 30, "state": "left1"},
        {"from": 30, "to": 35, "state": "right1"},
        {"from": 35, "to": 70, "state": "left1"},
    ]
    assert data["corrected"] == [
        {"from": 0, "to": 70, "state": "left1"},
        {"from": 70, "to": 120, "state": "right1"},
    ]
    assert data["inputs"]["goBackTapped"] == {"kind": "event", "t": [3500.0]}
    assert data["inputs"]["headTiltAngle"]["v"][15] == -45.0
    said = [o["value"] for o in data["outputs"] if o["output"] == "say"]
    assert said == ["Now to the right.", "Now to the right."]
    assert {h["name"]: h["value"] for h in data["holes"]} == program.initial_holes()


async def test_a_long_recording_is_decimated_to_max_points(client: Any) -> None:
    data = await (await client.get("/api/recordings/a.jsonl?max_points=20")).json()
    assert len(data["inputs"]["headTiltAngle"]["t"]) <= 20
    assert min(data["inputs"]["headTiltAngle"]["v"]) == -50.0
    resp = await client.get("/api/recordings/a.jsonl?max_points=many")
    assert resp.status == 400
    assert "max_points" in (await resp.json())["error"]


async def test_a_tick_explains_lets_and_the_guard_that_fired(client: Any) -> None:
    resp = await client.get("/api/recordings/a.jsonl/ticks/35")
    assert resp.status == 200
    tick = await resp.json()
    assert (tick["state_before"], tick["state"]) == ("right1", "left1")
    assert tick["lets"]["advance"] is False
    assert tick["inputs"]["goBackTapped"] is True
    guards = [(b["guard"], b["held"]) for b in tick["branches"]]
    assert guards == [
        ('curState == "left1"', False),
        ('curState == "right1"', True),
        ("goBackTapped", True),
    ]
    assert tick["branches"][1]["terms"] == [{"name": "curState", "kind": "state", "value": "right1"}]
    assert tick["branches"][2]["terms"] == [
        {"name": "goBackTapped", "kind": "input", "value": True}
    ]
    assert [o["output"] for o in tick["outputs"]] == ["show", "gesture"]
    first = await (await client.get("/api/recordings/a.jsonl/ticks/30")).json()
    assert [(b["guard"], b["held"]) for b in first["branches"]] == [
        ('curState == "left1"', True),
        ("advance", True),
    ]
    assert first["holes"] == {"minTiltAngle": 40.0, "tiltWindow": 2000.0, "useAvgOp": False}
    resp = await client.get("/api/recordings/a.jsonl/ticks/120")
    assert resp.status == 400
    assert "outside 0..119" in (await resp.json())["error"]


async def test_corrections_are_saved_next_to_the_recording_and_reloaded(
    client: Any, folder: Path
) -> None:
    body = [{"from_ms": 3000, "to_ms": 5000, "state": "right1"}]
    resp = await client.put("/api/recordings/a.jsonl/corrections", json=body)
    assert resp.status == 200
    data = await resp.json()
    assert data["file"] == "a.corrections.json"
    saved = load_corrections(folder / "a.corrections.json")
    assert [vars(c) for c in saved] == [{"from_ms": 3000.0, "to_ms": 5000.0, "state": "right1"}]
    corrected = [st for seg in data["corrected"] for st in [seg["state"]] * (seg["to"] - seg["from"])]
    assert corrected[29:51] == ["left1"] + ["right1"] * 20 + ["left1"]
    got = await (await client.get("/api/recordings/a.jsonl/corrections")).json()
    assert got == [{"from_ms": 3000.0, "to_ms": 5000.0, "state": "right1"}]
    rec = await (await client.get("/api/recordings/a.jsonl")).json()
    assert rec["corrections"] == got
    listing = await (await client.get("/api/recordings")).json()
    assert [r["has_corrections"] for r in listing["recordings"]] == [True, False]


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ({"from_ms": 0}, "JSON array"),
        ([{"from_ms": 0, "to_ms": 10}], "exactly from_ms, to_ms and state"),
        ([{"from_ms": "0", "to_ms": 10, "state": "left1"}], "'from_ms' must be a finite number"),
        ([{"from_ms": 50, "to_ms": 10, "state": "left1"}], "from_ms (50) is after to_ms (10)"),
        ([{"from_ms": 0, "to_ms": 10, "state": "up"}], "unknown state 'up'"),
    ],
)
async def test_malformed_corrections_get_a_400_and_change_no_file(
    client: Any, folder: Path, body: Any, message: str
) -> None:
    resp = await client.put("/api/recordings/a.jsonl/corrections", json=body)
    assert resp.status == 400
    assert message in (await resp.json())["error"]
    assert not (folder / "a.corrections.json").exists()


async def test_a_body_that_is_not_json_is_a_400(client: Any) -> None:
    resp = await client.put("/api/recordings/a.jsonl/corrections", data=b"[{", headers=JSON)
    assert resp.status == 400
    assert (await resp.json())["error"] == "the request body is not valid JSON"


@pytest.mark.parametrize(
    "url",
    [
        "/api/recordings/nope.jsonl",
        "/api/recordings/..%2Fsecret.jsonl",
        "/api/recordings/%2E%2E%2Fsecret.jsonl",
        "/api/recordings/link.jsonl",
        "/api/recordings/%2Ftmp%2Fsecret.jsonl",
        "/api/recordings/secret.jsonl/corrections",
    ],
)
async def test_unknown_or_outside_recordings_are_404_with_a_message(client: Any, url: str) -> None:
    resp = await client.get(url)
    assert resp.status == 404
    assert "error" in await resp.json()


@pytest.mark.parametrize(
    "url",
    [
        "/../secret.txt",
        "/%2E%2E/secret.txt",
        "/..%2Fsecret.txt",
        "/%2Fetc%2Fpasswd",
        "/etc/passwd",
        "/review.js/../../secret.txt",
        "/static/../../secret.txt",
        "/__init__.py",
    ],
)
async def test_no_file_outside_the_three_page_files_is_served(client: Any, url: str) -> None:
    resp = await client.get(url)
    assert resp.status == 404
    assert "secret" not in await resp.text()


async def test_the_page_and_its_assets_are_served(client: Any) -> None:
    for url, kind in (("/", "text/html"), ("/review.js", "text/javascript"),
                      ("/review.css", "text/css")):
        resp = await client.get(url)
        assert resp.status == 200, url
        assert resp.content_type == kind


async def test_repair_improves_overlap_and_matches_its_own_claims(
    client: Any, folder: Path
) -> None:
    resp = await client.post("/api/repair", json={"recordings": ["a.jsonl", "b.jsonl"]})
    assert resp.status == 200
    result = await resp.json()
    program = load("neck")
    holes = {h["name"]: h["new"] for h in result["holes"]}
    assert [h["name"] for h in result["holes"]] == ["minTiltAngle", "tiltWindow", "useAvgOp"]
    assert {h["name"]: h["old"] for h in result["holes"]} == program.initial_holes()
    assert holes["minTiltAngle"] >= 45 or holes["useAvgOp"]  # the -45 glance is no tilt now
    for rec in result["recordings"]:
        assert rec["overlap_after"] > rec["overlap_before"]
        trace = load_trace(folder / rec["name"], program.inputs, 100)
        states = run_trace(program, trace.inputs, trace.n_ticks, holes).states
        assert rec["repaired"] == segments(states)
    for name, m in result["marginals"].items():
        assert len(m["values"]) == len(program.hole(name).grid)
        assert sum(m["probs"]) == pytest.approx(1.0)
    assert result["grid_size"] == program.grid_size

    saved = await (await client.post("/api/repair/save")).json()
    assert json.loads(Path(saved["holes"]).read_text()) == holes
    posterior = load_posterior(saved["posterior"])
    posterior.check_for(program, saved["posterior"])
    assert holes_from_posterior(program, posterior) == holes  # what run and session read
    assert Path(saved["holes"]).parent == folder


async def test_search_repair_reaches_the_same_best_overlap_as_computed_directly(
    client: Any, folder: Path
) -> None:
    result = await (await client.post(
        "/api/repair", json={"recordings": ["a.jsonl"], "method": "search"}
    )).json()
    program = load("neck")
    holes = {h["name"]: h["new"] for h in result["holes"]}
    data = await (await client.get("/api/recordings/a.jsonl")).json()
    target = [s["state"] for s in data["corrected"] for _ in range(s["from"], s["to"])]
    trace = load_trace(folder / "a.jsonl", program.inputs, 100)
    got = overlap(run_trace(program, trace.inputs, trace.n_ticks, holes).states, target)
    assert got == result["recordings"][0]["overlap_after"] == 1.0


@pytest.mark.parametrize(
    ("body", "status", "message"),
    [
        ({"recordings": []}, 400, "non-empty array"),
        ({"recordings": ["a.jsonl"], "method": "guess"}, 400, "'bayes' or 'search'"),
        ({"recordings": ["../secret.jsonl"]}, 404, "no recording named"),
        (["a.jsonl"], 400, "JSON object"),
    ],
)
async def test_bad_repair_requests_are_rejected(
    client: Any, body: Any, status: int, message: str
) -> None:
    resp = await client.post("/api/repair", json=body)
    assert resp.status == status
    assert message in (await resp.json())["error"]


async def test_save_before_repair_is_a_400(client: Any) -> None:
    resp = await client.post("/api/repair/save")
    assert resp.status == 400
    assert "run Repair first" in (await resp.json())["error"]


def test_a_growing_recording_is_explained_anew_and_an_unchanged_one_from_memory(
    tmp_path: Path,
) -> None:
    path = write_neck_recording(tmp_path / "live.jsonl", n_ticks=40)
    session = ReviewSession([path])
    session.setup()
    first = session.explain_tick("live.jsonl", 39)
    cached = session.explained.cached("live.jsonl")
    assert cached is not None
    assert session.explain_tick("live.jsonl", 39) == first
    assert session.explained.cached("live.jsonl") is cached
    with pytest.raises(ReviewRequestError, match="outside 0..39"):
        session.explain_tick("live.jsonl", 45)
    path.unlink()
    write_neck_recording(path, n_ticks=60)
    assert session.explain_tick("live.jsonl", 45)["tick"] == 45


@pytest.mark.parametrize(
    "program",
    ["/proc/self/environ", "/etc/passwd", "../outside/secret", "secret.txt", "x" * 500],
)
def test_a_header_program_is_a_name_never_a_path(tmp_path: Path, program: object) -> None:
    (tmp_path / "outside").mkdir()
    (tmp_path / "outside" / "secret.sks").write_text("SECRET-CONTENT\n")
    recs = tmp_path / "recs"
    recs.mkdir()
    with RecordingWriter(recs / "r.jsonl", {"program": program, "tick_ms": 100}) as w:
        w.write(0, "headTiltAngle", 0.0)
    session = ReviewSession([recs])
    session.setup()
    with pytest.raises(ReviewRequestError) as raised:
        session.recording("r.jsonl")
    message = str(raised.value)
    assert message.startswith("r.jsonl: the header's program ")
    assert "\n" not in message
    assert "SECRET" not in message and "root:" not in message and "PATH=" not in message


def test_an_imported_recording_with_sentinel_holes_opens_and_repairs(tmp_path: Path) -> None:
    # the authors' JS recordings hold +-Number.MAX_VALUE for holes they did not use
    path = write_neck_recording(tmp_path / "js.jsonl")
    lines = path.read_text().splitlines()
    header = json.loads(lines[0])
    header["holes"] = {"minTiltAngle": -1.7976931348623157e308}
    path.write_text("\n".join([json.dumps(header), *lines[1:]]) + "\n")
    session = ReviewSession([path])
    session.setup()
    shown = session.recording("js.jsonl")
    assert shown["holes"][0]["value"] == -1.7976931348623157e308
    assert session.explain_tick("js.jsonl", 5)["holes"]["minTiltAngle"] == -1.7976931348623157e308
    summary = session.repair(["js.jsonl"])
    assert summary["holes"][0]["old"] == -1.7976931348623157e308
    assert summary["verdict"] in ("repaired", "nothing to repair")
