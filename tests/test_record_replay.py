"""Record and replay: bundled recordings reproduce exactly; kill -9 leaves a loadable file."""

import json
import os
import signal
import subprocess
import sys
import time
import warnings
from collections.abc import Callable
from datetime import timedelta
from pathlib import Path
from typing import Any

import pytest
from reactivex.scheduler import HistoricalScheduler

from sortsketch.cli import main
from sortsketch.drivers.record import make_record_driver, recording_header
from sortsketch.drivers.replay import make_replay_driver
from sortsketch.language import load
from sortsketch.runtime.main import make_main
from sortsketch.runtime.run import make_time_driver, run
from sortsketch.session import interact, recorded_outputs, replay
from sortsketch.session.interactions import VIRTUAL_EPOCH
from sortsketch.traces import read_recording
from sortsketch.traces.recording import END_STREAM, Record
from sortsketch.traces.sampling import NoInputsWarning, load_trace, sample_states

RECORDINGS = Path(__file__).parent.parent / "recordings"
BUNDLED = sorted(RECORDINGS.glob("*-sim-seed*.jsonl"))


@pytest.mark.parametrize("path", BUNDLED, ids=lambda p: p.name)
def test_replaying_a_bundled_recording_reproduces_states_and_outputs(path: Path) -> None:
    recording = read_recording(path)
    assert recording.end is None  # made before recordings had end records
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
    assert read_recording(path).end is None  # made before recordings had end records
    assert header["holes"] != program.initial_holes()
    assert program.bind(header["holes"]) == header["holes"]  # repaired: on the grid
    assert main(["replay", str(path)]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == "reproduces the recording exactly"


def test_a_live_recording_replays_to_the_same_states(tmp_path: Path) -> None:
    program = load("neck")
    done = interact(program, {}, 7, tmp_path / "n.jsonl")
    result = replay(program, tmp_path / "n.jsonl", {})
    assert result.states == done.states
    assert read_recording(tmp_path / "n.jsonl").end == Record(
        done.n_ticks * program.tick_ms, END_STREAM, done.n_ticks
    )


def test_replay_with_other_holes_differs() -> None:
    path = RECORDINGS / "storytelling-sim-seed1.jsonl"
    program = load("storytelling")
    same = replay(program, path, {})
    other = replay(program, path, {"maxEngagedAngle": 30, "engagedWindow": 0})
    assert same.states != other.states


def test_kill_9_mid_session_leaves_a_file_that_loads(tmp_path: Path) -> None:
    script = (
        "import sys\nfrom sortsketch.language import load\n"
        "from sortsketch.session import interact\n"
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


# A sketch whose person taps once, early; every later tick receives and changes nothing
# (a ROS topic gone quiet, a session turn with no robot).
QUIET = """\
program quiet;
tick 100;
states "idle", "greeted";
input nextTapped: event;
input level: number;
output say: string;
init { say("Hi"); }
transition {
  if (curState == "idle" && nextTapped) { say("Hello"); return "greeted"; }
}
"""


def run_quiet(tmp_path: Path, n_ticks: float) -> tuple[Path, Path]:
    """Run QUIET for ``n_ticks`` ticks (stopped in the middle of one if not whole) on virtual time, fed by a replay driver that sends a
    level at 0 ms and a tap at 150 ms and then nothing; return (sketch, its recording).

    ===== ====== ====== ====== ... ======
    tick    0      1      2    ...  n - 1
    tap     .      x      .    ...    .
    say   "Hi"*  "Hello"  .    ...    .      (* init, at 0 ms)
    state idle   greeted  .    ...    .      (recorded when it changes)
    ===== ====== ====== ====== ... ======
    """
    sketch = tmp_path / "quiet.sks"
    sketch.write_text(QUIET)
    program = load(str(sketch))
    inputs = tmp_path / "inputs.jsonl"
    inputs.write_text(
        '{"sortsketch":"recording","version":1}\n'
        '{"t":0,"stream":"level","value":3}\n{"t":150,"stream":"nextTapped","value":true}\n'
    )
    path = tmp_path / "rec" / "quiet.jsonl"
    scheduler = HistoricalScheduler(VIRTUAL_EPOCH)
    running = run(make_main(program, {}), {
        "time": make_time_driver(scheduler),
        "topic": make_replay_driver(inputs, program.inputs, scheduler, program.tick_ms),
        "record": make_record_driver(path, recording_header(program, {})),
    })
    try:
        scheduler.advance_to(VIRTUAL_EPOCH + timedelta(milliseconds=n_ticks * program.tick_ms))
    finally:
        running.dispose()
    return sketch, path


def replay_out(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, list[str]]:
    """``sortsketch replay ARGS``: its exit status and the lines it printed."""
    capsys.readouterr()
    status = main(["replay", *args])
    return status, capsys.readouterr().out.splitlines()


def test_a_run_whose_last_ticks_are_quiet_reads_back_with_all_of_them_and_replays_exactly(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sketch, path = run_quiet(tmp_path, 10)
    recording = read_recording(path)
    assert recording.last_t is not None and recording.last_t < 200  # ticks 2-9 wrote nothing
    assert recording.end == Record(1000.0, END_STREAM, 10)
    trace = load_trace(path, load(str(sketch)).inputs, 100)
    assert trace.n_ticks == 10 and trace.states == ["idle"] + ["greeted"] * 9
    assert trace.inputs["level"].tolist() == [3.0] * 10
    assert trace.inputs["nextTapped"].tolist() == [False, True] + [False] * 8
    assert replay(load(str(sketch)), path, {}).n_ticks == 10
    assert replay_out(capsys, str(path), str(sketch)) == (
        0, ["10 ticks; overlap with the recorded states 1.000", "reproduces the recording exactly"]
    )
    # the same file without its end record (as a killed run leaves it) stops at tick 1
    cut = tmp_path / "rec" / "cut.jsonl"
    cut.write_text("".join(path.read_text().splitlines(keepends=True)[:-1]))
    assert replay_out(capsys, str(cut), str(sketch))[1][0].startswith("2 ticks;")


def test_a_clean_recording_whose_last_tick_lacks_a_record_no_longer_passes_as_cut_short(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sketch, path = run_quiet(tmp_path, 2)
    lines = path.read_text().splitlines(keepends=True)
    assert json.loads(lines[-2]) == {"t": 199.999, "stream": "state", "value": "greeted"}
    assert json.loads(lines[-1]) == {"t": 200, "stream": END_STREAM, "value": 2}
    tampered = tmp_path / "rec" / "tampered.jsonl"
    tampered.write_text("".join(lines[:-2] + lines[-1:]))  # the state change taken out
    status, out = replay_out(capsys, str(tampered), str(sketch))
    assert status == 1
    assert out[-1] == (
        'the last tick, 1 (0.1 s), differs: recorded say("Hello"); '
        'replayed say("Hello"), state "greeted"'
    )
    # without the end record the same lines are a run cut short in its last tick
    killed = tmp_path / "rec" / "killed.jsonl"
    killed.write_text("".join(lines[:-2]))
    assert replay_out(capsys, str(killed), str(sketch)) == (0, [
        "2 ticks; overlap with the recorded states 1.000",
        "reproduces the recording exactly (its last tick, 1, is cut short: "
        "compared as far as it goes)",
    ])


CHATTY = """\
program chatty;
tick 100;
states "on";
input level: number;
output say: string;
transition { say("tick"); }
"""

# Runs CHATTY on virtual time for ever, a level 50 ms into every tick, recording into
# sys.argv[1]: the file grows until the process is killed.
ENDLESS = """\
import sys
from datetime import timedelta
import reactivex
from reactivex import operators as ops
from reactivex.scheduler import HistoricalScheduler
from sortsketch.drivers.record import make_record_driver, recording_header
from sortsketch.language import load
from sortsketch.runtime.main import make_main
from sortsketch.runtime.run import make_time_driver, run
from sortsketch.session.interactions import VIRTUAL_EPOCH

program = load(sys.argv[2])
scheduler = HistoricalScheduler(VIRTUAL_EPOCH)
ms = timedelta(milliseconds=1)


class Level:
    def streams(self):
        return {"level": reactivex.timer(50 * ms, 100 * ms, scheduler=scheduler).pipe(
            ops.map(float))}


run(make_main(program, {}), {
    "time": make_time_driver(scheduler),
    "sensor": lambda _sink: Level(),
    "record": make_record_driver(sys.argv[1], recording_header(program, {})),
})
while True:
    scheduler.advance_by(100 * ms)
"""


def test_a_kill_9d_run_has_no_end_record_and_replays_under_the_cut_short_rule(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sketch = tmp_path / "chatty.sks"
    sketch.write_text(CHATTY)
    path = tmp_path / "endless.jsonl"
    proc = subprocess.Popen([sys.executable, "-c", ENDLESS, str(path), str(sketch)])
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and (
            not path.exists() or path.stat().st_size < 20_000
        ):
            time.sleep(0.05)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert path.stat().st_size >= 20_000
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a last line cut in the middle is dropped
        recording = read_recording(path)
        status, out = replay_out(capsys, str(path), str(sketch))
    assert recording.end is None and len(recording.records) > 200
    assert status == 0
    assert out[-1] in (
        "reproduces the recording exactly",
        f"reproduces the recording exactly (its last tick, {int(out[0].split()[0]) - 1}, "
        "is cut short: compared as far as it goes)",
    )


def test_a_real_time_run_stopped_by_ctrl_c_ends_its_recording_and_replays_exactly(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    command = [sys.executable, "-m", "sortsketch.cli", "run", "neck", "--realtime",
               "--screen", "127.0.0.1:0", "--record", str(tmp_path), "--duration", "120"]
    # SIGINT as a terminal's Ctrl-C sends it (a background job may inherit it ignored)
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None and sum(
            p.read_text().count("\n") for p in tmp_path.glob("*.jsonl")
        ) < 20:
            time.sleep(0.1)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130 and err == "interrupted\n"
    [path] = tmp_path.glob("*.jsonl")
    assert out.splitlines()[-1] == f"recorded {path}"
    recording = read_recording(path)
    assert recording.end is not None and recording.end_line == len(path.read_text().splitlines())
    n = recording.end.value
    assert n >= 1 and recording.end.t == n * 100
    status, printed = replay_out(capsys, str(path))
    assert status == 0
    assert printed == [f"{n} ticks; overlap with the recorded states 1.000",
                       "reproduces the recording exactly"]


def test_a_run_disposed_before_its_first_tick_is_a_one_line_error_to_replay(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sketch, path = run_quiet(tmp_path, 0.5)  # disposed at 50 ms
    recording = read_recording(path)
    assert recording.records == [Record(0.0, "say", "Hi")]  # init's output
    assert recording.end == Record(0.0, END_STREAM, 0)
    with pytest.warns(NoInputsWarning):  # it has init's say, none of the inputs
        assert load_trace(path, load(str(sketch)).inputs, 100).n_ticks == 0
    assert replay_error(path, capsys, str(sketch)) == (
        f"sortsketch: error: {path}: its end record says no tick ran: nothing to replay"
    )
