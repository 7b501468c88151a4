"""The repair loop end to end with the simulated user (virtual and real time), replay
``--without``, and the CLI commands."""

import asyncio
import json
import socket
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import aiohttp
import pytest

from sortsketch.cli import main
from sortsketch.language import load
from sortsketch.repair.pipeline import holes_from_posterior
from sortsketch.repair.posterior import load_posterior
from sortsketch.session import RealtimeInteraction, repair_loop, replay
from sortsketch.traces import read_recording


def test_storytelling_session_repairs_taps_fall_and_overlap_rises(tmp_path: Path) -> None:
    program = load("storytelling")
    its = list(repair_loop(program, 4, 0, tmp_path, tmp_path / "p.npz"))
    assert len(its) == 4
    assert its[-1].taps < its[0].taps
    assert its[-1].overlap_before > its[0].overlap_before
    assert its[0].overlap_after >= its[0].overlap_before
    saved = load_posterior(tmp_path / "p.npz")
    assert holes_from_posterior(program, saved) == its[-1].repaired
    assert len(list(tmp_path.glob("*.jsonl"))) == 4


def test_cli_session_and_replay(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["session", "neck", "--iterations", "2", "--record", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "repaired holes:" in out
    recording = sorted(tmp_path.glob("*.jsonl"))[0]
    assert main(["replay", str(recording)]) == 0
    assert "reproduces the recording exactly" in capsys.readouterr().out
    assert main(["replay", str(recording), "--set", "minTiltAngle=5"]) == 1
    assert "first differing tick" in capsys.readouterr().out


def test_unwritable_recording_folder_is_a_one_line_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["session", "neck", "--record", str(blocker / "sub")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "recording folder" in err


BUNDLED_NECK = Path(__file__).resolve().parent.parent / "recordings" / "neck-sim-seed1.jsonl"


def test_replay_without_an_input_equals_replaying_the_recording_stripped_of_it(
    tmp_path: Path,
) -> None:
    program = load("neck")
    holes = program.initial_holes()
    taps = ("nextTapped", "goBackTapped")
    stripped = tmp_path / "no-taps.jsonl"
    lines = BUNDLED_NECK.read_text().splitlines(keepends=True)
    kept = [ln for ln in lines if json.loads(ln).get("stream") not in taps]
    assert len(kept) < len(lines)  # the recording has taps to drop
    stripped.write_text("".join(kept))
    full = replay(program, BUNDLED_NECK, holes)
    without = replay(program, BUNDLED_NECK, holes, taps)
    assert without.states == replay(program, stripped, holes).states
    assert without.states != full.states
    assert without.n_ticks == full.n_ticks == 390
    # The robot of the recording never saw a tilt (minTiltAngle 40): only the taps moved it.
    assert set(without.states) == {"left1"}


def test_cli_replay_without_is_repeatable_and_checks_names(
    capsys: pytest.CaptureFixture[str],
) -> None:
    rec = str(BUNDLED_NECK)
    assert main(["replay", rec, "--without", "headTiltAngle"]) == 0
    assert "reproduces the recording exactly" in capsys.readouterr().out
    assert main(["replay", rec, "--without", "nextTapped", "--without", "goBackTapped"]) == 1
    out = capsys.readouterr().out
    assert "first differing tick: 74 (7.4 s): recorded right1, replayed left1" in out
    assert main(["replay", rec, "--without", "nope"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "'nope'" in err


def page_client(seen: list[str]) -> Callable[[str], None]:
    """An ``on_start`` that opens the served page's websocket, taps "Next" and collects
    the states the page is shown until the state changes."""
    tasks: list[asyncio.Task[None]] = []

    async def tap_next(url: str) -> None:
        ws_url = url.replace("http://", "ws://").rstrip("/") + "/ws"
        async with aiohttp.ClientSession() as http, http.ws_connect(ws_url) as ws:
            first = await ws.receive_json(timeout=5)
            seen.append(first["state"])
            await ws.send_json({"type": "tap", "label": "Next"})
            while seen[-1] == first["state"]:
                seen.append((await ws.receive_json(timeout=5))["state"])

    def on_start(url: str) -> None:
        tasks.append(asyncio.get_running_loop().create_task(tap_next(url)))

    return on_start


def test_realtime_interaction_serves_the_page_and_its_taps_reach_the_program(
    tmp_path: Path,
) -> None:
    program = load("neck")
    seen: list[str] = []
    live = RealtimeInteraction(port=0, max_ms=1500, on_start=page_client(seen))
    path = tmp_path / "live.jsonl"
    done = live(program, program.initial_holes(), 3, path)
    assert live.port != 0  # kept for the next interaction of a loop
    assert done.n_ticks == 15 and len(done.states) == 15
    # A 2 s tilt window: the robot cannot advance on its own within 1.5 s, so the
    # page's tap (made as soon as the page showed init's state) did it.
    assert seen == ["left1", "right1"]
    # The simulated user had not tilted yet: they tap "Go back" to undo the early advance.
    # (The page's tap lands in tick 0 or 1, depending on how fast the socket opened.)
    runs = [s for i, s in enumerate(done.states) if i == 0 or done.states[i - 1] != s]
    assert runs in (["right1", "left1"], ["left1", "right1", "left1"])
    assert done.taps == 1
    recording = read_recording(path)
    assert recording.header["clock"] == "real"
    assert {"nextTapped", "goBackTapped"} <= {r.stream for r in recording.records}
    again = replay(program, path, program.initial_holes())
    assert again.states == done.states


def test_cli_session_realtime_serves_the_page_repairs_and_replays(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["session", "neck", "--realtime", "--iterations", "1", "--duration", "1",
            "--screen", "127.0.0.1:0", "--record", str(tmp_path),
            "--posterior", str(tmp_path / "p.npz")]
    assert main(args) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split() == ["iter", "taps", "ticks", "overlap-before", "overlap-after",
                              "with-user-wish", "repair"]
    assert out[1].startswith("face page: http://127.0.0.1:")
    # one second without a tap: nothing to repair, so nothing is written but the recording
    assert out[2].split()[:3] == ["1", "0", "10"]
    assert out[2].endswith("nothing to repair")
    assert out[3].startswith("repaired holes: minTiltAngle=")
    assert out[4] == "no posterior saved: nothing to repair in 1 interaction(s)"
    recording = sorted(tmp_path.glob("*.jsonl"))
    assert [p.name for p in recording] == ["neck-session-seed0-iter1.jsonl"]
    assert not (tmp_path / "p.npz").exists()
    assert main(["replay", str(recording[0])]) == 0
    assert "reproduces the recording exactly" in capsys.readouterr().out


def test_cli_session_realtime_on_a_taken_port_is_a_one_line_error_leaving_no_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        args = ["session", "neck", "--realtime", "--iterations", "1",
                "--screen", f"127.0.0.1:{port}", "--record", str(tmp_path)]
        assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"cannot listen on 127.0.0.1:{port}" in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--duration", "0"], "argument --duration: 0 is outside (0, 86400]"),
        (["--realtime", "--screen", "nowhere"], "--screen must be HOST:PORT"),
        (["--realtime", "--screen", "0.0.0.0:0"], "without --allow-remote"),
    ],
)
def test_cli_session_bad_realtime_flags_are_one_line_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], flags: list[str], message: str
) -> None:
    assert main(["session", "neck", "--record", str(tmp_path), *flags]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err


def test_cli_session_duration_caps_a_virtual_time_interaction(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["session", "neck", "--iterations", "1", "--duration", "2.05",
                 "--record", str(tmp_path)]) == 0
    rows = capsys.readouterr().out.splitlines()
    assert rows[1].split()[:3] == ["1", "0", "21"]  # ceil(2.05 s / 100 ms) ticks


def test_run_fast_stops_at_its_duration(tmp_path):
    from sortsketch.cli import main

    assert main(["run", "neck", "--fast", "--duration", "3", "--record", str(tmp_path)]) == 0
    (recording,) = tmp_path.glob("*.jsonl")
    from sortsketch.language import load
    from sortsketch.traces import load_trace

    program = load("neck")
    assert load_trace(recording, program.inputs, program.tick_ms).n_ticks == 30


def test_run_in_real_time_stops_at_its_duration_and_replays(tmp_path, capsys):
    from sortsketch.cli import main

    argv = ["run", "neck", "--duration", "1", "--record", str(tmp_path), "--screen", "127.0.0.1:0"]
    assert main(argv) == 0
    assert "face page: http://127.0.0.1:" in capsys.readouterr().out
    (recording,) = tmp_path.glob("*.jsonl")
    assert main(["replay", str(recording)]) == 0
    assert "reproduces the recording exactly" in capsys.readouterr().out


def test_the_session_takes_the_correction_window_and_rejects_a_negative_one(tmp_path, capsys):
    from sortsketch.cli import main

    argv = ["session", "storytelling", "--iterations", "1", "--record", str(tmp_path)]
    assert main([*argv, "--window-ms", "1000"]) == 0
    narrow = capsys.readouterr().out.splitlines()[1].split()
    assert main([*argv, "--window-ms", "2000"]) == 0
    wide = capsys.readouterr().out.splitlines()[1].split()
    assert narrow[1] == wide[1]  # the same interaction and taps ...
    assert float(narrow[3]) != float(wide[3])  # ... corrected differently
    assert main([*argv, "--window-ms", "-1"]) == 2
    assert "argument --window-ms: -1 is outside [0, 3600000]" in capsys.readouterr().err


# --- session --user robot: the paper's loop on hardware, on files and the emulator -----------

ROBOT_TIMEOUT_S = 120.0  # generous: two CPU-bound processes may run beside the test


def _robot_media(folder: Path) -> tuple[Path, Path]:
    """A 3 s video (no face: NaN angles) and a 3 s WAV tone, as the camera and microphone."""
    import wave

    import cv2
    import numpy as np

    video = folder / "face.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"),  # type: ignore[attr-defined]
                             10.0, (64, 48))
    for k in range(30):
        writer.write(np.full((48, 64, 3), 4 * k, np.uint8))
    writer.release()
    audio = folder / "voice.wav"
    with wave.open(str(audio), "wb") as out:
        out.setnchannels(1)
        out.setsampwidth(2)
        out.setframerate(16000)
        tone = 4000 * np.sin(2 * np.pi * 220 * np.arange(3 * 16000) / 16000)
        out.writeframes(tone.astype("<i2").tobytes())
    return video, audio


TAPS = [(3.5, "Next"), (1.0, "Next"), (1.0, "Next"), (1.0, "Done")]
"""(seconds after the previous, label): the first after the 2 s correction window, so the
corrected trace keeps the start state's first ticks."""


def _tapper(taps: list[tuple[float, str]]) -> tuple[Callable[[str], None], list[dict]]:
    """An ``on_start`` that, in a thread of its own, opens the face page's websocket and
    makes ``taps`` once the buttons are shown. Returns it and the screens it saw."""
    import threading

    seen: list[dict] = []

    async def connect(http: aiohttp.ClientSession, ws_url: str) -> aiohttp.ClientWebSocketResponse:
        for _ in range(int(ROBOT_TIMEOUT_S / 0.2)):  # the page may be between interactions
            try:
                return await http.ws_connect(ws_url)
            except aiohttp.ClientConnectionError:
                await asyncio.sleep(0.2)
        raise AssertionError(f"the face page at {ws_url} never answered")

    async def tap(url: str) -> None:
        ws_url = url.replace("http://", "ws://").split("?")[0] + "ws"
        async with aiohttp.ClientSession() as http, await connect(http, ws_url) as ws:
            screen = await ws.receive_json()
            seen.append(screen)
            while "Done" not in screen.get("buttons", []):
                screen = await ws.receive_json()
                seen.append(screen)
            for wait_s, label in taps:
                await asyncio.sleep(wait_s)
                await ws.send_json({"type": "tap", "label": label})

    def on_start(url: str) -> None:
        threading.Thread(target=lambda: asyncio.run(tap(url)), daemon=True).start()

    return on_start, seen


def test_a_robot_session_ends_on_done_repairs_from_the_taps_and_saves_the_posterior_each_time(
    tmp_path: Path,
) -> None:
    from sortsketch.drivers.dynamixel_emulator import DynamixelEmulator
    from sortsketch.session.interactions import DONE_LABEL, RobotInteraction

    assert TAPS[-1][1] == DONE_LABEL

    video, audio = _robot_media(tmp_path)
    program = load("neck")
    posterior = tmp_path / "posterior.npz"
    holes_file = tmp_path / "holes.json"
    on_start, seen = _tapper(TAPS)
    with DynamixelEmulator((11, 12, 13, 14, 15), link=tmp_path / "ttyDXL") as arm:
        robot = RobotInteraction(camera=str(video), mic=f"wav:{audio}", arm=str(arm.port),
                                 port=0, max_ms=ROBOT_TIMEOUT_S * 1000, on_start=on_start)
        robot.check()
        its = []
        for it in repair_loop(program, 2, 0, tmp_path / "rec", posterior, robot,
                              holes_path=holes_file):
            assert posterior.exists() and holes_file.exists()  # saved after this repair
            assert json.loads(holes_file.read_text())["holes"] == it.repaired
            its.append(it)
            if len(its) == 1:
                on_start_again, seen = _tapper(TAPS)
                robot.on_start = on_start_again
    assert [it.taps for it in its] == [3, 3]
    assert its[1].holes == its[0].repaired  # the repaired holes ran the next interaction
    assert all(it.verdict in ("repaired", "kept") for it in its)
    assert all(it.n_ticks < ROBOT_TIMEOUT_S * 10 for it in its)  # ended by Done, not the cap
    assert seen and "Go back" in seen[-1]["buttons"] and DONE_LABEL in seen[-1]["buttons"]
    recorded = sorted((tmp_path / "rec").glob("*.jsonl"))
    assert len(recorded) == 2
    header = read_recording(recorded[0]).header
    assert header["user"] == "robot" and header["iteration"] == 1
    assert read_recording(recorded[0]).stream("nextTapped").times.size == 3
    assert holes_from_posterior(program, load_posterior(posterior)) == its[-1].repaired


# --- run and session on any sketch: a behaviour folder, --scenario, --user robot flags ------


def test_session_on_a_behaviour_folder_records_and_saves_there_and_run_starts_from_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["new", "hello", "--dir", str(tmp_path)]) == 0
    folder = tmp_path / "hello"
    capsys.readouterr()
    assert main(["session", str(folder), "--iterations", "3"]) == 0
    out = capsys.readouterr().out
    rows = [line.split() for line in out.splitlines() if line[:4].strip().isdigit()]
    taps = [int(row[1]) for row in rows]
    assert len(taps) == 3 and taps[0] >= 2 and taps[-1] < taps[0]
    assert f"posterior saved to {folder / 'posterior.npz'}" in out
    assert len(list((folder / "recordings").glob("*.jsonl"))) == 3
    saved = json.loads((folder / "holes.json").read_text())["holes"]
    assert out.splitlines()[-2] == "repaired holes: " + ", ".join(
        f"{k}={v}" for k, v in saved.items())
    assert main(["run", str(folder), "--fast", "--record", "off"]) == 0
    ran = capsys.readouterr().out
    assert ran.endswith("taps\n") and int(ran.split()[2]) < taps[0]


def test_session_and_run_on_any_sketch_with_a_scenario(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    templates = Path(__file__).resolve().parent.parent / "sortsketch" / "templates"
    sketch = tmp_path / "greet.sks"
    sketch.write_text((templates / "greeter.sks").read_text())
    assert main(["session", str(sketch), "--record", str(tmp_path)]) == 2
    assert capsys.readouterr().err == (
        "sortsketch: error: sketch greeter has no scenario for the simulated user: give "
        f"--scenario FILE (write one with: sortsketch scenario new {sketch} --out "
        "greeter.toml), or make a behaviour folder (sortsketch new NAME)\n")
    scenario = tmp_path / "greet.toml"
    scenario.write_text((templates / "greeter.toml").read_text())
    assert main(["session", str(sketch), "--scenario", str(scenario), "--record",
                 str(tmp_path), "--iterations", "2"]) == 0
    assert "repaired holes:" in capsys.readouterr().out
    assert main(["run", str(sketch), "--fast", "--scenario", str(scenario), "--record",
                 str(tmp_path)]) == 0
    assert " taps; recorded " in capsys.readouterr().out
    header = read_recording(sorted(tmp_path.glob("greeter-session-*iter1.jsonl"))[0]).header
    assert header["scenario"] == "greet.toml" and header["program"] == "greeter"
    scenario.write_text(scenario.read_text().replace('want = "talking"', 'want = "chatting"'))
    assert main(["session", str(sketch), "--scenario", str(scenario), "--record",
                 str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"{scenario}:") and err.count("\n") == 1
    assert "want 'chatting' is not a state of greeter" in err


@pytest.mark.parametrize(("flags", "message"), [
    (["--user", "robot", "--fast"], "--fast needs the simulated user (a robot runs in real time)"),
    (["--user", "robot", "--final", "nowhere"],
     "--final nowhere: not a state of neck (left1, right1, left2, right2, left3, right3, done)"),
    (["--user", "robot", "--mic", "wav:/no/such.wav"], "microphone: no such WAV file: /no/such.wav"),
])
def test_session_on_the_robot_checks_its_flags_before_opening_anything(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], flags: list[str], message: str
) -> None:
    assert main(["session", "neck", "--record", str(tmp_path), *flags]) == 2
    assert capsys.readouterr().err == f"sortsketch: error: {message}\n"
    assert list(tmp_path.iterdir()) == []


def test_session_user_robot_end_to_end_from_the_command_line(tmp_path: Path) -> None:
    """``sortsketch session neck --user robot`` in a subprocess: camera on a video file,
    microphone on a WAV, the arm on the emulator, taps through the face page's websocket."""
    import subprocess
    import sys

    from sortsketch.drivers.dynamixel_emulator import DynamixelEmulator

    video, audio = _robot_media(tmp_path)
    script = Path(sys.executable).with_name("sortsketch")
    with DynamixelEmulator((11, 12, 13, 14, 15), link=tmp_path / "ttyDXL") as arm:
        command = [str(script), "session", "neck", "--user", "robot", "--iterations", "2",
                   "--camera", str(video), "--mic", f"wav:{audio}", "--arm", str(arm.port),
                   "--screen", "127.0.0.1:0", "--record", str(tmp_path / "rec"),
                   "--posterior", str(tmp_path / "p.npz"), "--duration", "100"]
        with subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) as proc:
            assert proc.stdout is not None
            lines, url = [], ""
            for line in proc.stdout:
                lines.append(line)
                if line.startswith("face page: "):
                    url = line.split(": ", 1)[1].strip()
                    _tapper(TAPS)[0](url)
                if line.strip().startswith("1 "):
                    # the page's address is kept: tap again once the next interaction serves
                    _tapper(TAPS)[0](url)
                    break
            rest, err = proc.communicate(timeout=ROBOT_TIMEOUT_S)
    out = "".join(lines) + rest
    assert proc.returncode == 0, err
    rows = [line.split() for line in out.splitlines() if line[:4].strip().isdigit()]
    assert [int(row[1]) for row in rows] == [3, 3] and [row[5] for row in rows] == ["-", "-"]
    assert f"posterior saved to {tmp_path / 'p.npz'}" in out
    assert len(list((tmp_path / "rec").glob("neck-session-*.jsonl"))) == 2


def test_a_repair_no_setting_can_explain_keeps_the_holes_and_the_loop_going(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from sortsketch.repair import RepairError
    from sortsketch.session import loop

    def unexplained(*args: object, **kwargs: object) -> None:
        raise RepairError("every grid point has zero posterior mass")

    monkeypatch.setattr(loop, "repair", unexplained)
    program = load("neck")
    with pytest.warns(UserWarning, match="zero posterior mass"):
        its = list(repair_loop(program, 2, 0, tmp_path, tmp_path / "p.npz"))
    assert [it.verdict for it in its] == ["unexplained", "unexplained"]
    assert its[1].holes == its[0].repaired == program.initial_holes()
    assert not (tmp_path / "p.npz").exists()


def test_a_session_turn_whose_robot_sends_nothing_is_repaired_on_all_its_ticks(
    tmp_path: Path,
) -> None:
    # A turn of ten ticks in which no sensor speaks (a robot not there, a ROS topic
    # gone quiet): the recording holds init's outputs and tick 0's state, then its
    # end record; the loop reads it back, and repairs it, as the ten ticks it ran.
    from datetime import timedelta

    from reactivex.scheduler import HistoricalScheduler

    from sortsketch.drivers.record import make_record_driver, recording_header
    from sortsketch.language import Program
    from sortsketch.runtime.main import make_main
    from sortsketch.runtime.run import make_time_driver, run
    from sortsketch.session.interactions import VIRTUAL_EPOCH, Interaction
    from sortsketch.traces.sampling import NoInputsWarning

    def silent_turn(
        program: Program, holes: Mapping[str, Any], seed: int, record_path: Path | None,
        *, header_extra: Mapping[str, Any] | None = None,
    ) -> Interaction:
        assert record_path is not None
        scheduler = HistoricalScheduler(VIRTUAL_EPOCH)
        states: list[str] = []
        main_ = make_main(program, holes)

        def probed(sources: dict[str, Any]) -> dict[str, Any]:
            sinks = main_(sources)
            sinks["ticks"].subscribe(lambda r: states.append(r.state))
            return sinks

        header = recording_header(program, holes, user="robot", **(header_extra or {}))
        running = run(probed, {"time": make_time_driver(scheduler),
                               "record": make_record_driver(record_path, header)})
        try:
            scheduler.advance_to(VIRTUAL_EPOCH + timedelta(milliseconds=10 * program.tick_ms))
        finally:
            running.dispose()
        return Interaction(record_path, states, [], 0, len(states))

    program = load("qa")
    with pytest.warns(NoInputsWarning):  # no sensor spoke: a warning, not an error
        [it] = list(repair_loop(program, 1, 0, tmp_path, interaction=silent_turn))
    assert it.n_ticks == 10 and it.taps == 0 and it.verdict == "nothing to repair"
    recording = read_recording(it.recording)
    assert {r.stream for r in recording.records} <= {"say", "show", "buttons", "state"}
    assert recording.end is not None and recording.end.value == 10
    assert replay(program, it.recording, it.holes).n_ticks == 10
