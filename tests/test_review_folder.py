"""``sortsketch review FOLDER`` on a behaviour folder: its own sketch, Save into the folder."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import sortsketch.sketches
from sortsketch.behaviour.folder import resolve
from sortsketch.cli import main
from sortsketch.errors import SortsketchError
from sortsketch.language import load
from sortsketch.repair.holes import read_holes_file
from sortsketch.repair.pipeline import repair as repair_holes
from sortsketch.repair.posterior import load_posterior
from sortsketch.repair.posterior_files import holes_from_posterior
from sortsketch.review.api import (
    REPLACED_POSTERIOR,
    ReviewRequestError,
    ReviewSession,
    behaviour_folder,
)
from sortsketch.review.recordings import evidence
from sortsketch.traces import RecordingWriter

SORTSKETCH = str(Path(sys.executable).with_name("sortsketch"))
NECK_SKETCH = Path(sortsketch.sketches.__file__).with_name("neck.sks")


def write_recording(path: Path, program: str, back_tap_ms: float = 3500) -> None:
    """The neck session of ``test_review_api`` (an early advance on a glance, a Go-back
    tap, then a real tilt), with ``program`` named in the header."""
    with RecordingWriter(path, {"program": program, "tick_ms": 100, "holes": {}}) as w:
        for t in range(120):
            ms = t * 100
            angle = -45.0 if 1000 <= ms < 3200 else -50.0 if 5000 <= ms < 8000 else 0.0
            w.write(ms, "headTiltAngle", angle)
            if ms == back_tap_ms:
                w.write(ms, "goBackTapped", True)


@pytest.fixture
def behaviour(tmp_path: Path) -> Path:
    """A behaviour folder ``tilts/`` holding the neck sketch as ``tilts.sks`` and two
    recordings whose header names a program ``tilts`` found nowhere else."""
    folder = tmp_path / "tilts"
    (folder / "recordings").mkdir(parents=True)
    (folder / "tilts.sks").write_text(
        NECK_SKETCH.read_text().replace("program neck;", "program tilts;", 1))
    write_recording(folder / "recordings" / "one.jsonl", "tilts")
    write_recording(folder / "recordings" / "two.jsonl", "tilts", back_tap_ms=3800)
    return folder


def open_folder(folder: Path) -> ReviewSession:
    found = behaviour_folder(folder)
    assert found is not None
    session = ReviewSession.for_behaviour(found)
    session.setup()
    return session


def test_a_behaviour_folder_is_reviewed_with_its_own_sketch(behaviour: Path) -> None:
    session = open_folder(behaviour)
    assert [r["name"] for r in session.list_recordings()] == ["one.jsonl", "two.jsonl"]
    assert {r["program"] for r in session.list_recordings()} == {"tilts"}
    data = session.recording("one.jsonl")
    assert data["program"] == "tilts"
    assert data["states_declared"] == list(load("neck").states)
    # its recordings/ reviewed as a plain folder find the sketch in the behaviour folder;
    # the same recordings anywhere else find no sketch named "tilts"
    plain = ReviewSession([behaviour / "recordings"])
    plain.setup()
    assert plain.recording("one.jsonl")["states_declared"] == list(load("neck").states)
    elsewhere = behaviour.parent / "copies"
    shutil.copytree(behaviour / "recordings", elsewhere)
    copied = ReviewSession([elsewhere])
    copied.setup()
    with pytest.raises(ReviewRequestError, match="^one.jsonl: .*tilts"):
        copied.recording("one.jsonl")


def test_a_folder_without_recordings_is_a_plain_folder_and_one_without_a_sketch_an_error(
    tmp_path: Path,
) -> None:
    assert behaviour_folder(tmp_path) is None
    (tmp_path / "recordings").mkdir()
    with pytest.raises(SortsketchError, match=r"holds one \.sks sketch; found none"):
        behaviour_folder(tmp_path)


def test_save_writes_the_folders_holes_and_posterior_that_run_and_session_start_from(
    behaviour: Path,
) -> None:
    session = open_folder(behaviour)
    summary = session.repair(["one.jsonl", "two.jsonl"], "bayes")
    assert any(h["changed"] for h in summary["holes"])
    saved = session.save_repair()
    assert saved == {"holes": str(behaviour / "holes.json"),
                     "posterior": str(behaviour / "posterior.npz")}
    assert sorted(p.name for p in behaviour.iterdir()) == [
        "holes.json", "posterior.npz", "recordings", "tilts.sks"]
    program = load(str(behaviour / "tilts.sks"))
    repaired = {h["name"]: h["new"] for h in summary["holes"]}
    text = json.loads((behaviour / "holes.json").read_text())
    assert text == {"holes": repaired}  # the folder's own layout, not {NAME: VALUE}
    assert read_holes_file(program, str(behaviour / "holes.json")) == program.bind(repaired)
    assert holes_from_posterior(program, load_posterior(behaviour / "posterior.npz")) == (
        program.bind(repaired))
    # run and session given the folder start from the saved holes, no flags
    resolved = resolve(str(behaviour), user="robot")
    assert resolved.holes == program.bind(repaired)
    assert resolved.posterior == str(behaviour / "posterior.npz")


def in_turn(program: Any, found: list[Any], **settings: Any) -> tuple[dict[str, Any], Any]:
    """The holes and posterior of Bayes updates over ``found`` one at a time, each from the
    last (the first from the first recording's holes), as a session makes them."""
    posterior, holes = None, found[0].holes
    for f in found:
        out = repair_holes(program, [f.example], current=holes, prior=posterior, **settings)
        posterior, holes = out.posterior, out.holes
    return holes, posterior


def test_a_folder_repair_goes_on_with_the_settings_its_posterior_records(
    behaviour: Path,
) -> None:
    """A folder whose posterior was made with λ, ε and β = 3 is repaired on the page with
    them (not the defaults, which choose other holes here), and Save keeps them for the
    next session."""
    program = load(str(behaviour / "tilts.sks"))
    posterior = behaviour / "posterior.npz"
    assert main(["repair", str(behaviour / "tilts.sks"),
                 str(behaviour / "recordings" / "one.jsonl"), "--forget", "0.5",
                 "--feedback-error", "0.2", "--decision", "expected", "--sharpness", "3",
                 "--save-posterior", str(posterior)]) == 0
    session = open_folder(behaviour)
    summary = session.repair(["one.jsonl", "two.jsonl"], "bayes")
    assert summary["settings"] == {"forget": 0.5, "feedback_error": 0.2,
                                   "decision": "expected", "sharpness": 3.0}
    repaired = program.bind({h["name"]: h["new"] for h in summary["holes"]})
    found = [evidence(session.recordings.entry(n), program, session.window_ms)
             for n in ("one.jsonl", "two.jsonl")]
    assert in_turn(program, found, forget=0.5, feedback_error=0.2, decision="expected",
                   sharpness=3)[0] == repaired
    assert in_turn(program, found)[0] != repaired
    session.save_repair()
    saved = load_posterior(posterior)
    assert saved.settings == {"forget": 0.5, "feedback_error": 0.2, "expected_sharpness": 3.0}
    assert resolve(str(behaviour), user="robot").holes == repaired
    # search has no decision; a plain folder (no posterior) repairs with the defaults
    assert session.repair(["one.jsonl"], "search")["settings"] == {
        "forget": 0.5, "feedback_error": 0.2}
    posterior.unlink()
    assert open_folder(behaviour).repair(["one.jsonl"], "bayes")["settings"] == {
        "forget": 1.0, "feedback_error": 0.0, "decision": "expected", "sharpness": 10.0}


def test_a_folder_whose_posterior_is_not_one_is_refused_on_repair_in_one_line(
    behaviour: Path,
) -> None:
    (behaviour / "posterior.npz").write_bytes(b"not a zip")
    with pytest.raises(SortsketchError, match=r"posterior\.npz: .*\Z") as err:
        open_folder(behaviour).repair(["one.jsonl"], "bayes")
    assert "\n" not in str(err.value)


def test_a_bayes_save_keeps_the_older_posterior_it_replaces(behaviour: Path) -> None:
    """The folder's posterior may count interactions the page's repair did not see (here:
    one.jsonl, made by ``repair`` before the page ticked only two.jsonl); Save keeps it
    byte for byte as posterior.replaced.npz, and a second Save keeps the first's."""
    posterior = behaviour / "posterior.npz"
    assert main(["repair", str(behaviour / "tilts.sks"),
                 str(behaviour / "recordings" / "one.jsonl"),
                 "--save-posterior", str(posterior)]) == 0
    older = posterior.read_bytes()
    session = open_folder(behaviour)
    session.repair(["two.jsonl"], "bayes")
    saved = session.save_repair()
    assert saved["replaced_posterior"] == str(behaviour / REPLACED_POSTERIOR)
    assert (behaviour / REPLACED_POSTERIOR).read_bytes() == older
    assert load_posterior(posterior).history[-1]["recording"] == "two.jsonl"
    first_save = posterior.read_bytes()
    session.repair(["one.jsonl", "two.jsonl"], "bayes")
    session.save_repair()
    assert (behaviour / REPLACED_POSTERIOR).read_bytes() == first_save


def test_a_save_over_a_folder_posterior_that_is_not_a_file_writes_nothing(
    behaviour: Path,
) -> None:
    session = open_folder(behaviour)
    session.repair(["one.jsonl"], "bayes")
    os.mkfifo(behaviour / "posterior.npz")
    with pytest.raises(SortsketchError, match=r"posterior\.npz: not a regular file"):
        session.save_repair()
    (behaviour / "posterior.npz").unlink()
    os.symlink(behaviour / "tilts.sks", behaviour / REPLACED_POSTERIOR)
    with pytest.raises(SortsketchError, match=r"replaced\.npz: not a regular file"):
        session.save_repair()
    assert not (behaviour / "holes.json").exists()
    assert not (behaviour / "posterior.npz").exists()


def test_a_search_repair_saved_in_a_folder_moves_the_older_posterior_aside(
    behaviour: Path,
) -> None:
    session = open_folder(behaviour)
    session.repair(["one.jsonl"], "bayes")
    session.save_repair()
    bayes_posterior = (behaviour / "posterior.npz").read_bytes()
    summary = session.repair(["one.jsonl", "two.jsonl"], "search")
    saved = session.save_repair()
    assert saved["posterior"] is None
    assert saved["replaced_posterior"] == str(behaviour / REPLACED_POSTERIOR)
    assert not (behaviour / "posterior.npz").exists()
    assert (behaviour / REPLACED_POSTERIOR).read_bytes() == bayes_posterior
    program = load(str(behaviour / "tilts.sks"))
    searched = program.bind({h["name"]: h["new"] for h in summary["holes"]})
    assert resolve(str(behaviour), user="robot").holes == searched


def test_review_refuses_a_sketch_flag_on_a_behaviour_folder_in_one_line(
    behaviour: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["review", str(behaviour), "--sketch", "neck", "--port", "0"]) == 2
    assert capsys.readouterr().err == (
        f"sortsketch: error: {behaviour}: a behaviour folder is reviewed with its own "
        "sketch (tilts.sks); drop --sketch\n")
    (behaviour / "other.sks").write_text("")
    assert main(["review", str(behaviour), "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"sortsketch: error: {behaviour}: a behaviour folder holds one .sks")
    assert err.count("\n") == 1


def post(url: str, path: str, body: Any) -> Any:
    request = urllib.request.Request(
        url.rstrip("/") + path, data=json.dumps(body).encode(), method="POST",
        headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(request, timeout=120) as resp:
        return json.loads(resp.read())


def test_the_review_command_on_a_folder_saves_into_it(behaviour: Path) -> None:
    proc = subprocess.Popen([SORTSKETCH, "review", str(behaviour), "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()
        found = re.search(r"2 recordings; open (http://\S+)", line)
        assert found, line
        url = found.group(1)
        with urllib.request.urlopen(url + "api/recordings", timeout=30) as resp:
            listed = json.loads(resp.read())["recordings"]
        assert [(r["name"], r["program"]) for r in listed] == [
            ("one.jsonl", "tilts"), ("two.jsonl", "tilts")]
        summary = post(url, "/api/repair", {"recordings": ["one.jsonl", "two.jsonl"]})
        saved = post(url, "/api/repair/save", {})
        assert saved["holes"] == str(behaviour / "holes.json")
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=10)
    assert proc.returncode == 0
    program = load(str(behaviour / "tilts.sks"))
    repaired = program.bind({h["name"]: h["new"] for h in summary["holes"]})
    assert resolve(str(behaviour), user="robot").holes == repaired
    assert holes_from_posterior(program, load_posterior(behaviour / "posterior.npz")) == repaired


@pytest.mark.parametrize("flags", [[], ["--forget", "0.5"], ["--decision", "map"]])
def test_bayes_on_the_page_over_a_sessions_recordings_is_the_sessions_own_repair(
    tmp_path: Path, flags: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    """Untouched, a session's recordings repaired on the page give the posterior and the
    holes the session saved, with the settings it saved them with."""
    from sortsketch.behaviour.folder import create_behaviour

    folder = create_behaviour(tmp_path, "hello", "greeter").folder
    assert main(["session", str(folder), "--iterations", "4", "--seed", "3", *flags]) == 0
    capsys.readouterr()
    saved = load_posterior(folder / "posterior.npz")
    saved_holes = json.loads((folder / "holes.json").read_text())["holes"]
    session = open_folder(folder)
    names = [r["name"] for r in session.list_recordings()]
    assert len(names) == 4
    summary = session.repair(names, "bayes")
    assert {h["name"]: h["new"] for h in summary["holes"]} == saved_holes
    assert session.last_repair is not None
    np.testing.assert_array_equal(session.last_repair.posterior.probs, saved.probs)
    assert session.last_repair.posterior.settings == saved.settings


def test_a_sessions_recordings_are_listed_in_its_order(behaviour: Path) -> None:
    for k in (10, 2, 1):
        write_recording(behaviour / "recordings" / f"tilts-session-seed0-iter{k}.jsonl", "tilts")
    names = [r["name"] for r in open_folder(behaviour).list_recordings()]
    assert names == ["one.jsonl", "tilts-session-seed0-iter1.jsonl",
                     "tilts-session-seed0-iter2.jsonl", "tilts-session-seed0-iter10.jsonl",
                     "two.jsonl"]
