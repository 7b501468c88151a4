"""``run --user robot`` starts its devices in order and fails cleanly: one line, exit 2, the
devices already open released; Ctrl-C of ``run`` exits 130 after a clean shutdown.

The end-to-end tests run the installed command in a subprocess (an abort in a C++ thread at
exit shows only there), on a small AVI written with OpenCV, a WAV written with ``wave`` and
the Dynamixel emulator on a pseudo-terminal for the arm.
"""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import subprocess
import sys
import threading
import warnings
import wave
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from reactivex.testing import TestScheduler

from sortsketch.drivers.arm import ADDR_TORQUE_ENABLE
from sortsketch.drivers.dynamixel_emulator import INST_SYNC_WRITE, DynamixelEmulator
from sortsketch.errors import UsageError
from sortsketch.runtime.run import run
from sortsketch.session.robot import DEVICE_ORDER, DeviceError, device_spec, robot_drivers
from sortsketch.traces import read_recording

IDS = (11, 12, 13, 14, 15)
#: Seconds a command may take to start, run and stop beside two CPU-bound processes.
GENEROUS_S = 120.0


def sortsketch_command() -> list[str]:
    """The installed console script next to this Python, else the module."""
    script = Path(sys.executable).with_name("sortsketch")
    return [str(script)] if script.exists() else [sys.executable, "-m", "sortsketch.cli"]


@pytest.fixture
def media(tmp_path: Path) -> Path:
    """``face.avi`` (3 s of MJPG at 10 fps), ``hello.wav`` (3 s at 16 kHz), ``notes.txt``."""
    writer = cv2.VideoWriter(
        str(tmp_path / "face.avi"),
        cv2.VideoWriter_fourcc(*"MJPG"),  # type: ignore[attr-defined]
        10.0,
        (64, 48),
    )
    assert writer.isOpened()
    for k in range(30):
        writer.write(np.full((48, 64, 3), 4 * k, np.uint8))
    writer.release()
    with wave.open(str(tmp_path / "hello.wav"), "wb") as audio:
        audio.setnchannels(1)
        audio.setsampwidth(2)
        audio.setframerate(16000)
        tone = 8000 * np.sin(2 * np.pi * 440 * np.arange(3 * 16000) / 16000)
        audio.writeframes(tone.astype("<i2").tobytes())
    (tmp_path / "notes.txt").write_text("not audio, not video\n")
    return tmp_path


@pytest.fixture
def emulator(tmp_path: Path) -> Iterator[DynamixelEmulator]:
    with DynamixelEmulator(IDS, link=tmp_path / "ttyDXL") as emu:
        yield emu


def run_robot(
    media: Path, *flags: str, env: dict[str, str] | None = None, omit: tuple[str, ...] = ()
) -> subprocess.CompletedProcess[str]:
    """``sortsketch run neck --user robot`` with the media's camera and microphone by default
    (``omit`` leaves a default flag out)."""
    args = dict(zip(flags[::2], flags[1::2], strict=True))
    args.setdefault("--camera", "face.avi")
    args.setdefault("--mic", "wav:hello.wav")
    for flag in omit:
        del args[flag]
    args.setdefault("--screen", "127.0.0.1:0")
    args.setdefault("--record", str(media / "rec"))
    args.setdefault("--duration", "3")
    command = [*sortsketch_command(), "run", "neck", "--user", "robot"]
    for flag, value in args.items():
        command += [flag, value]
    return subprocess.run(
        command, cwd=media, env=env, capture_output=True, text=True, timeout=GENEROUS_S,
        check=False,
    )


def recordings(media: Path) -> list[Path]:
    folder = media / "rec"
    return sorted(folder.iterdir()) if folder.exists() else []


def torque_off_broadcasts(emulator: DynamixelEmulator) -> list[bytes]:
    """The SYNC_WRITEs of torque enable = 0 to all five servos the emulator received."""
    off = []
    for packet in emulator.received(INST_SYNC_WRITE):
        address = int.from_bytes(packet.params[0:2], "little")
        data = packet.params[4:]
        if address == ADDR_TORQUE_ENABLE and data == b"".join(bytes([i, 0]) for i in IDS):
            off.append(packet.params)
    return off


# --- in process: the order, the names and the rollback ----------------------------------------


def test_devices_are_opened_camera_first_and_the_arm_last() -> None:
    drivers = robot_drivers("0", None, "/dev/ttyUSB0", TestScheduler())
    assert tuple(drivers) == DEVICE_ORDER
    assert "arm" not in robot_drivers("0", None, None, TestScheduler())


def test_a_flag_that_is_wrong_is_refused_before_any_device_is_opened(media: Path) -> None:
    with pytest.raises(UsageError, match="microphone: no such WAV file: /no/such.wav"):
        robot_drivers(str(media / "face.avi"), "wav:/no/such.wav", None, TestScheduler())
    assert not [t for t in threading.enumerate() if t.name.startswith("camera")]


def test_device_specs_of_digits_are_indices_and_the_rest_names() -> None:
    assert device_spec("2") == 2
    assert device_spec("face.avi") == "face.avi"
    assert device_spec("USB Audio") == "USB Audio"


def test_a_microphone_that_fails_closes_the_camera_opened_before_it(media: Path) -> None:
    scheduler = TestScheduler()
    drivers = robot_drivers(
        str(media / "face.avi"), f"wav:{media / 'notes.txt'}", None, scheduler
    )
    with pytest.raises(DeviceError) as raised:
        run(lambda sources: {}, {"camera": drivers["camera"], "microphone": drivers["microphone"]})
    assert str(raised.value) == (
        f"--mic wav:{media / 'notes.txt'}: not a WAV file (no RIFF/WAVE header)"
    )
    assert not [t for t in threading.enumerate() if t.name.startswith("camera")], (
        "the camera's worker has ended (the capture is released)"
    )


# --- end to end: each device failing in turn ---------------------------------------------------


def test_a_camera_that_cannot_be_opened_fails_at_start_in_one_line(media: Path) -> None:
    done = run_robot(media, "--camera", "missing.mp4")
    assert (done.returncode, done.stderr) == (
        2,
        "sortsketch: error: --camera missing.mp4: no such file or device\n",
    )
    assert done.stdout == ""
    assert recordings(media) == [], "nothing was recorded"


def test_a_microphone_that_cannot_be_opened_after_the_camera_fails_in_one_line(
    media: Path,
) -> None:
    done = run_robot(media, "--mic", "wav:notes.txt")
    assert (done.returncode, done.stderr) == (
        2,
        "sortsketch: error: --mic wav:notes.txt: not a WAV file (no RIFF/WAVE header)\n",
    )
    assert recordings(media) == []


def _has_input_device() -> bool:
    import sounddevice

    try:
        return any(d["max_input_channels"] > 0 for d in sounddevice.query_devices())
    except sounddevice.PortAudioError:
        return False


@pytest.mark.skipif(_has_input_device(), reason="this machine has a sound input device")
def test_without_mic_and_without_a_sound_card_the_default_input_is_named_in_one_line(
    media: Path,
) -> None:
    done = run_robot(media, omit=("--mic",))
    assert (done.returncode, done.stderr) == (
        2,
        "sortsketch: error: microphone: cannot open the default input device at 16000 Hz: "
        "Error querying device -1; this machine has no sound input device\n",
    )
    assert recordings(media) == []


def test_speech_without_espeak_after_the_camera_and_the_mic_fails_in_one_line(
    media: Path,
) -> None:
    empty = media / "bin"
    empty.mkdir()
    done = run_robot(media, env={**os.environ, "PATH": str(empty)})
    assert (done.returncode, done.stderr) == (
        2,
        "sortsketch: error: speech: espeak-ng not found on PATH; "
        "install the Debian package espeak-ng (apt-get install espeak-ng)\n",
    )
    assert recordings(media) == []


def test_an_arm_port_that_does_not_exist_fails_after_camera_and_mic_without_an_abort(
    media: Path,
) -> None:
    # the command: before the fix, "terminate called without an active exception"
    # and exit 134 in most runs, from the camera's thread still inside OpenCV at exit
    for _ in range(3):
        done = run_robot(media, "--arm", "/dev/ttyNOPE")
        assert (done.returncode, done.stderr) == (
            2,
            "sortsketch: error: --arm /dev/ttyNOPE: cannot open the port "
            "(No such file or directory)\n",
        )
    assert recordings(media) == []


def test_a_taken_face_page_port_after_every_device_opened_turns_the_arm_torque_off(
    media: Path, emulator: DynamixelEmulator
) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        done = run_robot(media, "--arm", emulator.port, "--screen", f"127.0.0.1:{port}")
    assert done.returncode == 2
    *faults, last = done.stderr.splitlines()
    assert last == (
        f"sortsketch: error: touchscreen: cannot listen on 127.0.0.1:{port}: "
        "the port is already in use"
    )
    # The command talks to the emulator with the real adapter's 34 ms status timeout; on a
    # loaded machine a servo can miss it, which the arm reports as a fault (not an error).
    assert all(line.startswith("arm: ") for line in faults), faults
    assert list(emulator.received(0x01)), "the arm was opened (its servos pinged)"
    assert len(torque_off_broadcasts(emulator)) == 1, "and released: torque off, once"
    assert [emulator.servo(i).get("torque_enable") for i in IDS] == [0] * 5


# --- Ctrl-C ------------------------------------------------------------------------------------


def interrupt_after_start(command: list[str], cwd: Path) -> tuple[int, str, str]:
    """Start ``command``, wait for its face page line, SIGINT it; (status, stdout, stderr)."""
    process = subprocess.Popen(
        command, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        assert process.stdout is not None
        first = process.stdout.readline()
        assert first.startswith("face page: "), first
        process.send_signal(signal.SIGINT)
        out, err = process.communicate(timeout=GENEROUS_S)
    finally:
        process.kill()
        process.wait()
    return process.returncode, first + out, err


def test_ctrl_c_of_a_simulated_run_exits_130_with_the_recording_closed(tmp_path: Path) -> None:
    command = [
        *sortsketch_command(), "run", "neck", "--user", "sim", "--duration", "600",
        "--screen", "127.0.0.1:0", "--record", str(tmp_path / "rec"),
    ]
    status, out, err = interrupt_after_start(command, tmp_path)
    assert status == 130
    assert err == "interrupted\n"
    [path] = sorted((tmp_path / "rec").iterdir())
    assert out.splitlines()[-1] == f"recorded {path}"
    assert path.read_bytes().endswith(b"\n"), "no line was cut short"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a truncated last line would warn
        recording = read_recording(path)
    assert recording.header["program"] == "neck"
    assert {"show", "buttons"} <= {record.stream for record in recording.records}, (
        "the outputs of init were recorded before the interrupt"
    )


def test_ctrl_c_of_a_robot_run_turns_the_arm_torque_off_and_exits_130(
    media: Path, emulator: DynamixelEmulator
) -> None:
    command = [
        *sortsketch_command(), "run", "neck", "--user", "robot", "--camera", "face.avi",
        "--mic", "wav:hello.wav", "--arm", emulator.port, "--duration", "600",
        "--screen", "127.0.0.1:0", "--record", str(media / "rec"),
    ]
    status, _, err = interrupt_after_start(command, media)
    assert status == 130
    assert "interrupted" in err.splitlines()
    assert "terminate called" not in err
    assert len(torque_off_broadcasts(emulator)) == 1
    assert [emulator.servo(i).get("torque_enable") for i in IDS] == [0] * 5
    [path] = recordings(media)
    assert read_recording(path).header["user"] == "robot"



# --- the Done button ---------------------------------------------------------------------------


async def _tap_done(url: str) -> list[str]:
    """Open the face page's websocket at ``url``, wait for the Done button, tap it; the
    buttons the page showed."""
    import aiohttp

    ws_url = url.replace("http://", "ws://").split("?")[0] + "ws"
    async with aiohttp.ClientSession() as http, http.ws_connect(ws_url) as ws:
        screen = await ws.receive_json()
        while "Done" not in screen.get("buttons", []):
            screen = await ws.receive_json()
        await ws.send_json({"type": "tap", "label": "Done"})
        return list(screen["buttons"])


def test_a_robot_run_shows_done_on_the_face_page_and_a_tap_on_it_ends_the_run(
    media: Path,
) -> None:
    # as in session --user robot: Done beside the sketch's own buttons ends the run
    # (exit 0, the recording closed with its end record) long before its --duration
    command = [
        *sortsketch_command(), "run", "neck", "--user", "robot", "--camera", "face.avi",
        "--mic", "wav:hello.wav", "--duration", "600", "--screen", "127.0.0.1:0",
        "--record", str(media / "rec"),
    ]
    process = subprocess.Popen(
        command, cwd=media, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        assert process.stdout is not None
        first = process.stdout.readline()
        assert first.startswith("face page: "), first
        url = first.removeprefix("face page: ").strip()
        buttons = asyncio.run(asyncio.wait_for(_tap_done(url), GENEROUS_S))
        out, err = process.communicate(timeout=GENEROUS_S)
    finally:
        process.kill()
        process.wait()
    assert process.returncode == 0, err
    assert buttons[-1] == "Done" and "Next" in buttons
    [path] = recordings(media)
    assert out.splitlines()[-1] == f"recorded {path}"
    recording = read_recording(path)
    assert recording.header["user"] == "robot"
    assert recording.end is not None, "a run ended by Done closes its recording cleanly"
