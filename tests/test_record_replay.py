"""Record and replay: bundled recordings reproduce exactly; kill -9 leaves a loadable file."""

import json
import os
import signal
import subprocess
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from sortsketch.cli import main
from sortsketch.language import load
from sortsketch.runtime.session import interact, recorded_outputs, replay
from sortsketch.traces import read_recording
from sortsketch.traces.sampling import sample_states

RECORDINGS = Path(__file__).parent.parent / "recordings"
BUNDLED = sorted(RECORDINGS.glob("*-sim-seed*.jsonl"))


@pytest.mark.parametrize("path", BUNDLED, ids=lambda p: p.name)
def test_replaying_a_bundled_recording_reproduces_states_and_outputs(path: Path) -> None:
    recording = read_recording(path)
    program = load(recording.header["program"])
    assert recording.header["sketch_hash"] == program.content_hash
    result = replay(program, path, recording.header["holes"])
    assert result.states == sample_states(recording, result.n_ticks, program.tick_ms)
    assert result.outputs == recorded_outputs(program, recording, result.n_ticks)


def test_bundled_recordings_exist_for_every_sketch() -> None:
    assert {read_recording(p).header["program"] for p in BUNDLED} == {"storytelling", "neck", "qa"}


# TASK-repaired-seed1.jsonl: the last interaction of `sortsketch session TASK --iterations 3
# --seed 1` (its file TASK-session-seed1-iter3.jsonl, renamed apart from the sessions a user
# records into this folder); it ran with the holes repaired before it, not the initial ones.
SESSIONS = sorted(RECORDINGS.glob("*-repaired-seed1.jsonl"))


def test_a_bundled_repaired_session_recording_exists_for_every_sketch() -> None:
    assert sorted(read_recording(p).header["program"] for p in SESSIONS) == [
        "neck", "qa", "storytelling"
    ]


@pytest.mark.parametrize("path", SESSIONS, ids=lambda p: p.name)
def test_a_bundled_session_recording_ran_repaired_holes_and_replays_exactly(
    path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    header = read_recording(path).header
    program = load(header["program"])
    assert header["sketch_hash"] == program.content_hash
    assert header["iteration"] == 3
    assert header["holes"] != program.initial_holes()
    assert program.bind(header["holes"]) == header["holes"]  # repaired: on the grid
    assert main(["replay", str(path)]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == "reproduces the recording exactly"


def test_a_live_recording_replays_to_the_same_states(tmp_path: Path) -> None:
    program = load("neck")
    done = interact(program, {}, 7, tmp_path / "n.jsonl")
    result = replay(program, tmp_path / "n.jsonl", {})
    assert result.states == done.states[: result.n_ticks]
    assert result.n_ticks >= len(done.states) - 1


def test_replay_with_other_holes_differs() -> None:
    path = RECORDINGS / "storytelling-sim-seed1.jsonl"
    program = load("storytelling")
    same = replay(program, path, {})
    other = replay(program, path, {"maxEngagedAngle": 30, "engagedWindow": 0})
    assert same.states != other.states


def test_kill_9_mid_session_leaves_a_file_that_loads(tmp_path: Path) -> None:
    script = (
        "import sys\nfrom sortsketch.language import load\n"
        "from sortsketch.runtime.session import interact\n"
        "p = load('qa')\n"
        "for k in range(1000):\n"
        "    interact(p, {}, k, __import__('pathlib').Path(sys.argv[1]) / f'r{k}.jsonl')\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", script, str(tmp_path)])
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and len(list(tmp_path.glob("*.jsonl"))) < 3:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    files = sorted(tmp_path.glob("*.jsonl"), key=lambda p: p.stat().st_mtime)
    assert len(files) >= 3
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        last = read_recording(files[-1])
    assert last.header["program"] == "qa"


SECRET = "TOP-SECRET-CONTENT"


@pytest.fixture
def neck_recording(tmp_path: Path) -> Path:
    """A fresh recording of the neck sketch, in ``tmp_path/rec`` beside ``tmp_path/outside``."""
    (tmp_path / "outside").mkdir()
    (tmp_path / "outside" / "secret.sks").write_text(f"// {SECRET}\nstates \"a\";\n")
    path = tmp_path / "rec" / "neck.jsonl"
    interact(load("neck"), {}, 5, path)
    return path


def variant(path: Path, name: str, header: dict[str, Any] | None = None,
            edit: Callable[[dict[str, Any]], dict[str, Any]] | None = None) -> Path:
    """A copy of ``path`` beside it with header fields replaced and records edited."""
    lines = path.read_text().splitlines()
    head = {**json.loads(lines[0]), **(header or {})}
    records = [json.loads(line) for line in lines[1:]]
    if edit is not None:
        records = [edit(r) for r in records]
    out = path.parent / name
    out.write_text("\n".join(json.dumps(x) for x in [head, *records]) + "\n")
    return out


def replay_error(path: Path, capsys: pytest.CaptureFixture[str], *extra: str) -> str:
    """``sortsketch replay PATH``'s one-line error (exit 2, no traceback)."""
    capsys.readouterr()
    assert main(["replay", str(path), *extra]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.count("\n") == 1
    assert SECRET not in captured.err and "Traceback" not in captured.err
    return captured.err.rstrip("\n")


@pytest.mark.parametrize(
    "program", ["/proc/self/environ", "/etc/passwd", "../outside/secret.sks", "../outside/secret"]
)
def test_a_header_program_that_is_a_path_is_refused_in_one_line(
    program: str, neck_recording: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = variant(neck_recording, "bad.jsonl", {"program": program})
    assert replay_error(path, capsys) == (
        f"sortsketch: error: {path}: the header's program {program!r} is not a sketch name "
        "(letters, digits, '_' and '-'; a name, never a path); or give SKETCH"
    )


def test_a_header_program_linking_out_of_the_folder_is_refused(
    neck_recording: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    os.symlink(neck_recording.parent.parent / "outside" / "secret.sks",
               neck_recording.parent / "secret.sks")
    path = variant(neck_recording, "bad.jsonl", {"program": "secret"})
    assert replay_error(path, capsys).endswith(
        "secret.sks in the recording's folder is not a file in that folder; or give SKETCH"
    )


def test_a_sketch_given_on_the_command_line_may_be_a_path(
    neck_recording: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = variant(neck_recording, "other.jsonl", {"program": "/etc/passwd"})
    sketch = neck_recording.parent / "mine.sks"
    sketch.write_text(load("neck").source)
    assert main(["replay", str(path), str(sketch)]) == 0
    assert "reproduces the recording exactly" in capsys.readouterr().out


def test_a_recorded_state_the_sketch_lacks_is_a_located_one_line_error(
    neck_recording: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    def rename(r: dict[str, Any]) -> dict[str, Any]:
        return {**r, "value": "nowhere"} if r["stream"] == "state" and r["t"] > 1000 else r

    path = variant(neck_recording, "bad.jsonl", edit=rename)
    line = next(i for i, text in enumerate(path.read_text().splitlines(), 1) if "nowhere" in text)
    states = ", ".join(load("neck").states)
    assert replay_error(path, capsys) == (
        f"{path}:{line}: error: recorded state 'nowhere' is not a state of neck ({states})"
    )


def test_an_input_value_of_the_wrong_type_is_a_located_one_line_error(
    neck_recording: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    def spoil(r: dict[str, Any]) -> dict[str, Any]:
        return {**r, "value": "abc"} if r["stream"] == "headTiltAngle" else r

    path = variant(neck_recording, "bad.jsonl", edit=spoil)
    line = next(i for i, text in enumerate(path.read_text().splitlines(), 1) if '"abc"' in text)
    assert replay_error(path, capsys) == (
        f'{path}:{line}: error: stream headTiltAngle: value "abc" is not a number or null'
    )


@pytest.mark.parametrize(
    ("holes", "message"),
    [
        ({"minTiltAngle": "abc"}, "header: recorded value 'abc' for hole 'minTiltAngle' is not a "
                                  "number"),
        ({"minTiltAngle": True}, "header: recorded value True for hole 'minTiltAngle' is not a "
                                 "number"),
        ([1, 2], ':1: error: "holes" must be a JSON object'),
    ],
)
def test_recorded_holes_of_the_wrong_type_are_a_one_line_error(
    holes: Any, message: str, neck_recording: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = variant(neck_recording, "bad.jsonl", {"holes": holes})
    assert replay_error(path, capsys).endswith(message)


def test_recorded_holes_outside_their_range_run_as_recorded(
    neck_recording: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    program = load("neck")
    name = next(h.name for h in program.holes if h.type == "number")
    spec = program.hole(name)
    assert spec.high is not None
    path = variant(neck_recording, "off.jsonl", {"holes": {name: 1.7976931348623157e308}})
    capsys.readouterr()
    assert main(["replay", str(path)]) in (0, 1)
    out = capsys.readouterr().out
    assert "ticks; overlap with the recorded states" in out
    holes = program.bind_recorded({name: 1.7976931348623157e308})
    assert replay(program, path, holes).n_ticks == replay(program, neck_recording, {}).n_ticks


def test_a_header_only_recording_is_a_one_line_error(
    neck_recording: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = neck_recording.parent / "empty.jsonl"
    path.write_text(neck_recording.read_text().splitlines()[0] + "\n")
    assert replay_error(path, capsys) == (
        f"sortsketch: error: {path}: a header and no records: nothing to replay"
    )


def test_a_recorded_window_too_long_to_hold_is_an_error_located_in_the_sketch(
    neck_recording: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # 1e308 ms is a window of ~1e306 ticks: the engines refuse it where the sketch uses it.
    path = variant(neck_recording, "long.jsonl", {"holes": {"tiltWindow": 1e308}})
    error = replay_error(path, capsys)
    assert error.startswith("neck.sks:") and error.endswith(
        "is too long (1e+308 ms is more than 1000000000 ticks)"
    )


def test_a_changed_output_is_reported_with_the_first_that_differs(
    neck_recording: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    records = [json.loads(line) for line in neck_recording.read_text().splitlines()[1:]]
    said = [r for r in records if r["stream"] == "say" and r["t"] > 0]
    assert len(said) >= 2
    target = said[1]

    def reword(r: dict[str, Any]) -> dict[str, Any]:
        return {**r, "value": "Something else"} if r == target else r

    path = variant(neck_recording, "said.jsonl", edit=reword)
    capsys.readouterr()
    assert main(["replay", str(path)]) == 1
    out = capsys.readouterr().out.splitlines()
    outputs = [r for r in records if r["stream"] in load("neck").outputs]
    tick = int(target["t"] // 100)
    assert out[-1].startswith(
        f"states agree; outputs differ from output {outputs.index(target) + 1}: "
        f'recorded say("Something else") at tick {tick}, replayed say("'
    )
    assert out[-1].endswith(f'") at tick {tick}')


def test_a_last_tick_that_contradicts_the_replay_is_reported(
    neck_recording: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Cut just after a state change, then record another state for that change.
    lines = neck_recording.read_text().splitlines()
    at = max(i for i, line in enumerate(lines) if '"stream": "state"' in line
             or '"stream":"state"' in line)
    change = json.loads(lines[at])
    other = next(s for s in load("neck").states if s != change["value"])
    path = neck_recording.parent / "contradicted.jsonl"
    path.write_text("\n".join([*lines[:at], json.dumps({**change, "value": other})]) + "\n")
    capsys.readouterr()
    assert main(["replay", str(path)]) == 1
    last = int(change["t"] // 100)
    assert capsys.readouterr().out.splitlines()[-1].startswith(
        f"the last tick, {last} ({last / 10:g} s), differs: "
    )
