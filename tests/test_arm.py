"""The arm driver end to end: real dynamixel_sdk, emulated servos on a pty, virtual time."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from reactivex.subject import Subject
from reactivex.testing import TestScheduler

from sortsketch.drivers.arm import (
    ArmDriver,
    ArmPortError,
    DynamixelBus,
    ServoBus,
    make_arm_driver,
    rad_to_ticks,
)
from sortsketch.drivers.dynamixel_emulator import DynamixelEmulator
from sortsketch.errors import UsageError

IDS = (11, 12, 13, 14, 15)
#: See tests/test_dynamixel_emulator.py: the status timeout is 2 * 150 + 2 ms, generous
#: because the emulator answers from a thread that competes for the CPU (and the GIL); only
#: the tests with a mute servo wait it out, once per request to that servo.
LATENCY_MS = 150.0


def fast_bus(port: str, baudrate: int) -> ServoBus:
    return DynamixelBus(port, baudrate, latency_ms=LATENCY_MS)


@pytest.fixture
def emulator(tmp_path: Path) -> Iterator[DynamixelEmulator]:
    with DynamixelEmulator(IDS, clock=lambda: 0.0, link=tmp_path / "ttyDXL") as emu:
        yield emu


class Rig:
    """A driver on virtual time with its gesture subject and collected outputs."""

    def __init__(self, emulator: DynamixelEmulator, **options: Any):
        self.scheduler = TestScheduler()
        self.gestures: Subject[str] = Subject()
        factory = make_arm_driver(
            emulator.port, scheduler=self.scheduler, latency_ms=LATENCY_MS, **options
        )
        source = factory(self.gestures)
        assert isinstance(source, ArmDriver)
        self.source = source
        self.errors: list[str] = []
        self.positions: list[dict[int, float]] = []
        source.errors.subscribe(self.errors.append)
        source.positions.subscribe(self.positions.append)

    def step(self, seconds: float) -> None:
        """Advance virtual time tick by tick, letting the bus worker finish each tick's jobs."""
        for _ in range(round(seconds * 50)):
            self.scheduler.advance_by(0.02)
            self.source.drain()


def goals(emulator: DynamixelEmulator, servo_id: int) -> list[int]:
    """Every goal position written to a servo, in order."""
    servo = emulator.servo(servo_id)
    return [int.from_bytes(data[:4], "little", signed=True) for a, data in servo.writes if a == 116]


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"ids": (11, 12, 13, 14)}, "need 5 distinct servo ids"),
        ({"ids": (11, 12, 13, 14, 14)}, "need 5 distinct servo ids"),
        ({"ids": (11, 12, 13, 14, 300)}, "servo id 300 is not an integer in 0..252"),
        ({"joint_limits": {i: (-4.0, 0.5) for i in IDS}}, "exceed the mechanical range"),
        ({"joint_limits": {i: (0.5, -0.5) for i in IDS}}, "are not an interval"),
        ({"joint_limits": {11: (-0.5, 0.5)}}, "joint_limits must give limits for ids"),
        ({"max_velocity": 0.0}, "max_velocity 0.0 rad/s must be in"),
        ({"max_velocity": -1.0}, "max_velocity -1.0 rad/s must be in"),
        ({"baudrate": 12345}, "baudrate 12345 is not one of"),
        ({"control_hz": 0}, "control_hz 0 must be in 1..200"),
        ({"latency_ms": 0}, "latency_ms 0 must be in \\(0, 1000\\]"),
        ({"latency_ms": math.inf}, "latency_ms inf must be in"),
    ],
)
def test_bad_configuration_raises_before_returning_the_driver(
    options: dict[str, Any], message: str
) -> None:
    with pytest.raises(UsageError, match=message):
        make_arm_driver("/dev/does-not-exist", **options)


def test_the_factory_does_not_open_the_port_but_calling_the_driver_does() -> None:
    driver = make_arm_driver("/dev/does-not-exist", scheduler=TestScheduler())
    with pytest.raises(ArmPortError) as raised:
        driver(Subject())
    assert str(raised.value) == (
        "arm /dev/does-not-exist: cannot open the port (No such file or directory)"
    )
    assert raised.value.reason == "cannot open the port (No such file or directory)"


def test_a_path_that_is_not_a_serial_port_is_refused_by_name(tmp_path: Path) -> None:
    path = tmp_path / "notes.txt"
    path.write_text("not a tty\n")
    with pytest.raises(ArmPortError) as raised:
        make_arm_driver(str(path), scheduler=TestScheduler())(Subject())
    assert raised.value.reason == "not a serial port (it cannot be configured as one)"


def test_a_second_driver_on_the_same_port_fails_clearly(emulator: DynamixelEmulator) -> None:
    rig = Rig(emulator)
    try:
        with pytest.raises(ArmPortError) as raised:
            make_arm_driver(emulator.port, scheduler=TestScheduler(), port_factory=fast_bus)(
                Subject()
            )
        assert str(raised.value) == (
            f"arm {emulator.port}: the port is held by another process (it could not be locked)"
        )
    finally:
        rig.source.dispose()


def test_setup_pings_sets_profiles_and_enables_torque_on_all_five(
    emulator: DynamixelEmulator,
) -> None:
    rig = Rig(emulator, max_velocity=1.0)
    pinged = {p.servo_id for p in emulator.received(0x01)}
    assert pinged == set(IDS)
    for servo_id in IDS:
        servo = emulator.servo(servo_id)
        assert servo.get("torque_enable") == 1
        # 1.2 rad/s = 11.46 rev/min -> 51 units of 0.229 rev/min (rounded up).
        assert servo.get("profile_velocity") == 51
        assert servo.get("profile_acceleration") == 20
    rig.step(0.02)
    assert rig.positions[0] == {i: 0.0 for i in IDS}
    assert rig.source.status()["servos"] == {i: "ok" for i in IDS}
    rig.source.dispose()


def test_a_nod_reaches_the_servos_within_the_limits(emulator: DynamixelEmulator) -> None:
    rig = Rig(emulator, joint_limits={i: (-0.3, 0.3) for i in IDS})
    rig.step(0.1)
    rig.gestures.on_next("nod")
    rig.step(3.0)  # four segments stretched by the 1 rad/s limit: 2.64 s
    wrist = goals(emulator, 14)
    limit = rad_to_ticks(0.3) - 2048
    assert max(wrist) == 2048 + limit  # nod's 0.35 rad keyframe, clamped to 0.3
    assert min(wrist) == rad_to_ticks(-0.1)
    assert wrist[-1] == 2048
    assert all(abs(g - 2048) <= limit for i in IDS for g in goals(emulator, i))
    assert rig.errors == []
    rig.source.dispose()


def test_consecutive_goals_respect_the_velocity_limit(emulator: DynamixelEmulator) -> None:
    rig = Rig(emulator, max_velocity=0.8)
    rig.gestures.on_next("shake")
    rig.step(0.7)
    rig.gestures.on_next("tilt_left")
    rig.step(3.0)
    yaw = goals(emulator, 11)
    # One command per 20 ms tick; one tick of rounding allowed.
    max_step = 0.8 * 0.02 / (2 * math.pi / 4096) + 1
    assert max(abs(b - a) for a, b in zip(yaw, yaw[1:], strict=False)) <= max_step
    assert yaw[-1] == rad_to_ticks(0.25)
    rig.source.dispose()


def test_unknown_gestures_are_ignored(emulator: DynamixelEmulator) -> None:
    rig = Rig(emulator)
    rig.step(0.1)
    assert goals(emulator, 11) == [2048]  # holding the pose read at setup
    rig.gestures.on_next("moonwalk")
    rig.step(0.5)
    assert goals(emulator, 11) == [2048]
    assert rig.source.status()["state"] == "connected"
    rig.source.dispose()


def test_dispose_turns_torque_off_on_all_five_and_is_idempotent(
    emulator: DynamixelEmulator,
) -> None:
    rig = Rig(emulator)
    rig.gestures.on_next("shake")
    rig.step(0.3)
    rig.source.dispose()
    rig.source.dispose()
    assert [emulator.servo(i).get("torque_enable") for i in IDS] == [0] * 5
    assert rig.source.status()["state"] == "disposed"
    writes = len(emulator.servo(11).writes)
    rig.step(0.5)
    assert len(emulator.servo(11).writes) == writes


def test_a_mute_servo_is_reported_and_the_others_keep_moving(
    emulator: DynamixelEmulator,
) -> None:
    rig = Rig(emulator)
    rig.step(0.1)
    emulator.mute(13)
    rig.gestures.on_next("shake")
    rig.step(0.5)
    assert rig.errors == ["arm: servo 13 stopped answering (no status packet)"]
    assert rig.source.status()["servos"][13] == "no response"
    assert rig.positions[-1].keys() == {11, 12, 14, 15}
    before = len(goals(emulator, 11))
    rig.step(0.5)
    assert len(goals(emulator, 11)) > before
    assert rig.errors == ["arm: servo 13 stopped answering (no status packet)"]
    emulator.mute(13, False)
    rig.step(0.2)
    assert rig.source.status()["servos"][13] == "ok"
    rig.source.dispose()
    assert [emulator.servo(i).get("torque_enable") for i in IDS] == [0] * 5


def test_a_servo_mute_at_startup_is_reported_on_the_first_tick(
    emulator: DynamixelEmulator,
) -> None:
    emulator.mute(15)
    rig = Rig(emulator)
    rig.step(0.02)
    assert rig.errors == ["arm: setup of servo 15: no status packet"]
    assert rig.source.status()["servos"][15] == "no response"
    rig.source.dispose()


def test_a_servo_that_missed_its_setup_is_set_up_when_it_answers(
    emulator: DynamixelEmulator,
) -> None:
    emulator.mute(15)
    rig = Rig(emulator)
    rig.step(0.1)
    assert emulator.servo(15).get("torque_enable") == 0
    emulator.mute(15, False)
    rig.step(0.2)  # the read at 0.2 s hears it; its setup runs before the next tick's
    assert rig.source.status()["servos"][15] == "ok"
    assert emulator.servo(15).get("torque_enable") == 1
    assert emulator.servo(15).get("profile_acceleration") == 20
    assert rig.errors == ["arm: setup of servo 15: no status packet"]
    rig.source.dispose()
    assert emulator.servo(15).get("torque_enable") == 0


def test_a_servo_that_lost_power_gets_its_torque_back_when_it_answers_again(
    emulator: DynamixelEmulator,
) -> None:
    rig = Rig(emulator)
    rig.step(0.1)
    emulator.mute(13)
    rig.step(0.2)
    emulator.servo(13).set("torque_enable", 0)  # a brown-out: the servo restarts limp
    emulator.mute(13, False)
    rig.step(0.2)
    assert rig.source.status()["servos"][13] == "ok"
    assert emulator.servo(13).get("torque_enable") == 1
    rig.source.dispose()


def test_an_unplugged_port_is_reported_and_reconnected_after_backoff(
    emulator: DynamixelEmulator,
) -> None:
    rig = Rig(emulator, backoff=(0.5, 8.0))
    rig.step(0.1)
    emulator.unplug()
    rig.step(0.12)
    assert len(rig.errors) == 1
    assert rig.errors[0].startswith("arm: serial port lost")
    assert rig.source.status()["state"] == "reconnecting"
    # Loss collected at 0.22; attempt 1 at 0.72 fails (the device is still gone),
    # reported by the tick at 0.74; attempt 2 at 1.74 (reported at 1.76), then 2 s later.
    rig.step(0.52)
    assert rig.source.status()["reconnect_attempts"] == 1
    assert "reconnect attempt 1" in rig.errors[1]
    assert "next attempt in 1 s" in rig.errors[1]
    rig.step(0.9)
    assert rig.source.status()["reconnect_attempts"] == 1
    rig.step(0.12)
    assert rig.source.status()["reconnect_attempts"] == 2
    assert "next attempt in 2 s" in rig.errors[2]
    emulator.replug()
    rig.step(1.9)
    assert rig.source.status()["state"] == "reconnecting"
    rig.step(0.12)  # attempt 3 at 1.76 + 2 = 3.76 succeeds, collected at 3.78
    status = rig.source.status()
    assert (status["state"], status["reconnects"]) == ("connected", 1)
    assert len(rig.errors) == 3
    assert emulator.servo(12).get("torque_enable") == 1
    rig.gestures.on_next("nod")
    rig.step(1.0)
    assert goals(emulator, 14)
    rig.source.dispose()
    assert [emulator.servo(i).get("torque_enable") for i in IDS] == [0] * 5


def test_a_failing_gesture_stream_turns_torque_off(emulator: DynamixelEmulator) -> None:
    rig = Rig(emulator)
    rig.step(0.1)
    rig.gestures.on_error(RuntimeError("app crashed"))
    rig.step(0.1)
    assert rig.errors == ["arm: gesture stream failed (app crashed); torque off"]
    assert [emulator.servo(i).get("torque_enable") for i in IDS] == [0] * 5
    rig.source.dispose()


CTRL_C_APP = """
import signal, sys
from reactivex.subject import Subject
from sortsketch.drivers.arm import make_arm_driver

gestures = Subject()
source = make_arm_driver(sys.argv[1], latency_ms=150.0)(gestures)
gestures.on_next("shake")
print("ready", flush=True)
signal.pause()
"""


def test_ctrl_c_in_an_app_that_never_disposes_still_turns_torque_off(
    emulator: DynamixelEmulator,
) -> None:
    app = subprocess.Popen(
        [sys.executable, "-c", CTRL_C_APP, emulator.port],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert app.stdout is not None
        assert app.stdout.readline().strip() == "ready"
        deadline = time.monotonic() + 60.0
        while not goals(emulator, 11) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert [emulator.servo(i).get("torque_enable") for i in IDS] == [1] * 5
        os.kill(app.pid, signal.SIGINT)
        _, stderr = app.communicate(timeout=60)
    finally:
        app.kill()
    assert "KeyboardInterrupt" in stderr
    assert [emulator.servo(i).get("torque_enable") for i in IDS] == [0] * 5


def test_the_source_offers_positions_and_errors_as_streams_for_the_recording(
    emulator: DynamixelEmulator,
) -> None:
    rig = Rig(emulator)
    streams = rig.source.streams()
    assert set(streams) == {"arm.positions", "arm.errors"}
    seen: list[dict[int, float]] = []
    streams["arm.positions"].subscribe(seen.append)
    rig.step(0.2)
    assert seen and seen[-1] == {i: 0.0 for i in IDS}
    rig.source.dispose()
