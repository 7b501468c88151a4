"""Record and replay: bundled recordings reproduce exactly; kill -9 leaves a loadable file."""

import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest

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
