"""The Protocol 2.0 emulator: packet layer by known vectors, then the real SDK over a pty."""

from __future__ import annotations

import termios
import time
from collections.abc import Iterator

import pytest
import serial
from dynamixel_sdk import (
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    GroupSyncRead,
    GroupSyncWrite,
    PacketHandler,
)

from sortsketch.drivers.arm import ExclusivePortHandler
from sortsketch.drivers.dynamixel_emulator import (
    ERR_ACCESS,
    ERR_ALERT,
    ERR_CRC,
    ERR_DATA_RANGE,
    ERR_INSTRUCTION,
    DynamixelEmulator,
    PacketParser,
    crc16,
    encode_packet,
    encode_status,
    stuff,
    unstuff,
)

#: Assumed USB latency: the status timeout is twice this plus 2 ms. The emulator
#: answers from a thread of this process, competing for the GIL with the SDK's
#: busy-wait and, on a loaded machine, for the CPU: tens of milliseconds are not
#: always enough (22 ms failed several tests beside two CPU hogs). Only the tests
#: of a mute or absent servo wait the timeout out.
LATENCY_MS = 150.0


class ManualClock:
    """A clock the test advances by hand."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def clock() -> ManualClock:
    return ManualClock()


@pytest.fixture
def emulator(clock: ManualClock) -> Iterator[DynamixelEmulator]:
    with DynamixelEmulator((11, 12, 13, 14, 15), clock=clock) as emu:
        yield emu


@pytest.fixture
def sdk(emulator: DynamixelEmulator) -> Iterator[tuple[ExclusivePortHandler, PacketHandler]]:
    port = ExclusivePortHandler(emulator.port, latency_ms=LATENCY_MS)
    assert port.setBaudRate(1_000_000)
    yield port, PacketHandler(2.0)
    port.closePort()


# Known vectors, derived by hand from the ROBOTIS Protocol 2.0 e-manual:
# PING to ID 1 is FF FF FD 00 | 01 | 03 00 | 01 | CRC 19 4E, and the manual's
# status reply (model 1030 = 0x0406, firmware 0x26) ends in CRC 65 5D.
PING_ID1 = bytes.fromhex("FFFFFD00 01 0300 01 194E")
STATUS_1030 = bytes.fromhex("FFFFFD00 01 0700 55 00 0604 26 655D")


def test_crc_of_the_manual_ping_packet_is_0x4e19() -> None:
    assert crc16(PING_ID1[:-2]) == 0x4E19


def test_crc_of_the_check_string_matches_crc16_buypass() -> None:
    # CRC-16/BUYPASS (poly 0x8005, init 0, no reflection) of "123456789" is 0xFEE8.
    assert crc16(b"123456789") == 0xFEE8


def test_encoding_reproduces_the_manual_ping_and_status_packets() -> None:
    assert encode_packet(1, 0x01) == PING_ID1
    assert encode_status(1, 0, bytes([0x06, 0x04, 0x26])) == STATUS_1030


def test_stuffing_inserts_fd_after_each_header_pattern_and_reverses() -> None:
    body = bytes.fromhex("03 FFFFFD 10 FFFFFD FD")
    stuffed = stuff(body)
    assert stuffed == bytes.fromhex("03 FFFFFDFD 10 FFFFFDFD FD")
    assert unstuff(stuffed) == body
    assert stuff(b"\xff\xfd\xfd") == b"\xff\xfd\xfd"


def test_a_stuffed_packet_counts_the_stuffing_in_length_and_crc() -> None:
    # WRITE to ID 1 at address 116, value 0x00FDFFFF: the data contains FF FF FD.
    packet = encode_packet(1, 0x03, bytes.fromhex("7400 FFFFFD00"))
    assert packet[:7] == bytes.fromhex("FFFFFD00 01 0A00")
    assert packet[7:15] == bytes.fromhex("03 7400 FFFFFDFD 00")
    assert crc16(packet[:-2]) == int.from_bytes(packet[-2:], "little")
    (decoded,) = PacketParser().feed(packet)
    assert decoded.params == bytes.fromhex("7400 FFFFFD00")


def test_parser_skips_noise_splits_across_feeds_and_flags_bad_crc() -> None:
    parser = PacketParser()
    data = b"\x00\x13" + PING_ID1 + PING_ID1[:-1] + b"\x00"
    assert [p.crc_ok for p in parser.feed(data[:9])] == []
    packets = parser.feed(data[9:])
    assert [(p.servo_id, p.instruction, p.crc_ok) for p in packets] == [(1, 1, True), (1, 1, False)]


def test_sdk_ping_reads_model_number_1020(sdk: tuple[ExclusivePortHandler, PacketHandler]) -> None:
    port, packets = sdk
    model, result, error = packets.ping(port, 13)
    assert (model, result, error) == (1020, COMM_SUCCESS, 0)


def test_sdk_ping_of_an_absent_id_times_out(
    sdk: tuple[ExclusivePortHandler, PacketHandler],
) -> None:
    port, packets = sdk
    _, result, _ = packets.ping(port, 20)
    assert result == COMM_RX_TIMEOUT


def test_sdk_write_and_read_back_items(sdk: tuple[ExclusivePortHandler, PacketHandler]) -> None:
    port, packets = sdk
    assert packets.write4ByteTxRx(port, 12, 112, 300) == (COMM_SUCCESS, 0)
    assert packets.write1ByteTxRx(port, 12, 65, 1) == (COMM_SUCCESS, 0)
    assert packets.read4ByteTxRx(port, 12, 112) == (300, COMM_SUCCESS, 0)
    assert packets.read1ByteTxRx(port, 12, 65) == (1, COMM_SUCCESS, 0)
    assert packets.read2ByteTxRx(port, 12, 0) == (1020, COMM_SUCCESS, 0)


def test_goal_outside_position_limits_is_a_data_range_error(
    emulator: DynamixelEmulator, sdk: tuple[ExclusivePortHandler, PacketHandler]
) -> None:
    port, packets = sdk
    assert packets.write4ByteTxRx(port, 11, 48, 3000) == (COMM_SUCCESS, 0)
    assert packets.write4ByteTxRx(port, 11, 116, 3001) == (COMM_SUCCESS, ERR_DATA_RANGE)
    assert emulator.servo(11).get("goal_position") == 2048
    assert "out of range" in packets.getRxPacketError(ERR_DATA_RANGE)


def test_read_only_and_torque_locked_eeprom_writes_are_access_errors(
    sdk: tuple[ExclusivePortHandler, PacketHandler],
) -> None:
    port, packets = sdk
    assert packets.write4ByteTxRx(port, 11, 132, 100) == (COMM_SUCCESS, ERR_ACCESS)
    assert packets.write1ByteTxRx(port, 11, 64, 1) == (COMM_SUCCESS, 0)
    assert packets.write4ByteTxRx(port, 11, 48, 3000) == (COMM_SUCCESS, ERR_ACCESS)
    assert packets.write1ByteTxRx(port, 11, 64, 0) == (COMM_SUCCESS, 0)
    assert packets.write4ByteTxRx(port, 11, 48, 3000) == (COMM_SUCCESS, 0)


def test_unknown_instruction_is_an_instruction_error(emulator: DynamixelEmulator) -> None:
    with serial.Serial(emulator.port, 1_000_000, timeout=0.5) as raw:
        raw.write(encode_packet(14, 0x7F))
        reply = raw.read(11)
    assert reply == encode_status(14, ERR_INSTRUCTION)


def test_bad_crc_is_answered_with_a_crc_error(emulator: DynamixelEmulator) -> None:
    corrupted = bytearray(encode_packet(15, 0x01))
    corrupted[-1] ^= 0xFF
    with serial.Serial(emulator.port, 1_000_000, timeout=0.5) as raw:
        raw.write(bytes(corrupted))
        reply = raw.read(11)
    assert reply == encode_status(15, ERR_CRC)


def test_sync_write_then_sync_read_of_five_servos(
    emulator: DynamixelEmulator, sdk: tuple[ExclusivePortHandler, PacketHandler]
) -> None:
    port, packets = sdk
    writer = GroupSyncWrite(port, packets, 116, 4)
    goals = {11: 1000, 12: 1500, 13: 2048, 14: 2500, 15: 3000}
    for servo_id, goal in goals.items():
        assert writer.addParam(servo_id, list(goal.to_bytes(4, "little")))
    assert writer.txPacket() == COMM_SUCCESS
    reader = GroupSyncRead(port, packets, 116, 4)
    for servo_id in goals:
        reader.addParam(servo_id)
    assert reader.txRxPacket() == COMM_SUCCESS
    assert {i: reader.getData(i, 116, 4) for i in goals} == goals
    assert {i: emulator.servo(i).get("goal_position") for i in goals} == goals


def test_present_position_moves_at_profile_velocity_with_torque_on(
    emulator: DynamixelEmulator, clock: ManualClock, sdk: tuple[ExclusivePortHandler, PacketHandler]
) -> None:
    port, packets = sdk
    # 100 units = 22.9 rev/min = 1563.3 ticks/s.
    packets.write4ByteTxRx(port, 13, 112, 100)
    packets.write1ByteTxRx(port, 13, 64, 1)
    packets.write4ByteTxRx(port, 13, 116, 3048)
    clock.now = 0.5
    position, _, _ = packets.read4ByteTxRx(port, 13, 132)
    assert position == 2048 + round(100 * 0.229 / 60 * 4096 * 0.5)
    assert packets.read1ByteTxRx(port, 13, 122)[0] == 1
    clock.now = 5.0
    assert packets.read4ByteTxRx(port, 13, 132)[0] == 3048
    assert packets.read1ByteTxRx(port, 13, 122)[0] == 0


def test_position_holds_with_torque_off(
    emulator: DynamixelEmulator, clock: ManualClock, sdk: tuple[ExclusivePortHandler, PacketHandler]
) -> None:
    port, packets = sdk
    packets.write4ByteTxRx(port, 11, 116, 3000)
    clock.now = 10.0
    assert packets.read4ByteTxRx(port, 11, 132)[0] == 2048


def test_hardware_error_sets_the_alert_bit(
    emulator: DynamixelEmulator, sdk: tuple[ExclusivePortHandler, PacketHandler]
) -> None:
    port, packets = sdk
    emulator.servo(12).set("hardware_error_status", 0x04)
    _, result, error = packets.read1ByteTxRx(port, 12, 70)
    assert (result, error) == (COMM_SUCCESS, ERR_ALERT)
    assert "Hardware error" in packets.getRxPacketError(error)


def test_a_muted_servo_sends_no_status(
    emulator: DynamixelEmulator, sdk: tuple[ExclusivePortHandler, PacketHandler]
) -> None:
    port, packets = sdk
    emulator.mute(13)
    assert packets.ping(port, 13)[1] == COMM_RX_TIMEOUT
    assert packets.ping(port, 14)[1] == COMM_SUCCESS
    emulator.mute(13, False)
    assert packets.ping(port, 13)[1] == COMM_SUCCESS


def test_bulk_read_returns_each_requested_item(emulator: DynamixelEmulator) -> None:
    request = encode_packet(0xFE, 0x92, bytes.fromhex("0B 0000 0200  0C 8400 0400"))
    with serial.Serial(emulator.port, 1_000_000, timeout=0.5) as raw:
        raw.write(request)
        reply = raw.read(13 + 15)
    assert reply == encode_status(11, 0, (1020).to_bytes(2, "little")) + encode_status(
        12, 0, (2048).to_bytes(4, "little")
    )


def test_unplug_makes_client_io_fail_and_replug_serves_again(tmp_path: object) -> None:
    link = f"{tmp_path}/ttyDXL"
    with DynamixelEmulator((11,), link=link) as emu:
        port = ExclusivePortHandler(link, latency_ms=LATENCY_MS)
        assert port.setBaudRate(1_000_000)
        packets = PacketHandler(2.0)
        assert packets.ping(port, 11)[1] == COMM_SUCCESS
        emu.unplug()
        with pytest.raises((serial.SerialException, OSError, termios.error)):
            packets.ping(port, 11)
        port.ser.close()
        emu.replug()
        again = ExclusivePortHandler(link, latency_ms=LATENCY_MS)
        assert again.setBaudRate(1_000_000)
        deadline = time.monotonic() + 2.0
        result = packets.ping(again, 11)[1]
        while result != COMM_SUCCESS and time.monotonic() < deadline:
            result = packets.ping(again, 11)[1]
        assert result == COMM_SUCCESS
        again.closePort()
