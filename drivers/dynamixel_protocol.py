"""Dynamixel Protocol 2.0 packets as bytes: the codec the emulator speaks.

The packet layer of the ROBOTIS Protocol 2.0 specification: header
``FF FF FD 00``, ID, LENGTH (little-endian, counting instruction, parameters and
CRC), INSTRUCTION, PARAMS, CRC-16 (polynomial 0x8005, over everything before it)
and byte stuffing (``FF FF FD`` in the body is followed by an extra ``FD``).
:func:`encode_packet` / :func:`encode_status` write packets, :class:`PacketParser`
reads them incrementally; nothing here does I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_ID = 0xFC

INST_PING = 0x01
INST_READ = 0x02
INST_WRITE = 0x03
INST_SYNC_READ = 0x82
INST_SYNC_WRITE = 0x83
INST_BULK_READ = 0x92
INST_BULK_WRITE = 0x93
INST_STATUS = 0x55

ERR_RESULT_FAIL = 0x01
ERR_INSTRUCTION = 0x02
ERR_CRC = 0x03
ERR_DATA_RANGE = 0x04
ERR_DATA_LENGTH = 0x05
ERR_DATA_LIMIT = 0x06
ERR_ACCESS = 0x07
ERR_ALERT = 0x80


def _make_crc_table() -> tuple[int, ...]:
    """The 256-entry table of the Dynamixel CRC-16 (CRC-16/BUYPASS: poly 0x8005, MSB first).

    Entry ``i`` is the CRC register after shifting byte ``i`` through a zero
    register, computed bit by bit from the polynomial.
    """
    table = []
    for byte in range(256):
        register = byte << 8
        for _ in range(8):
            register = ((register << 1) ^ 0x8005) if register & 0x8000 else register << 1
        table.append(register & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _make_crc_table()


def crc16(data: bytes | bytearray, crc: int = 0) -> int:
    """The Dynamixel CRC-16 of ``data`` (initial value 0, no reflection, no final xor)."""
    for byte in data:
        crc = ((crc << 8) ^ _CRC_TABLE[((crc >> 8) ^ byte) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """Insert ``FD`` after every ``FF FF FD`` in an instruction+parameters body."""
    out = bytearray()
    for byte in body:
        out.append(byte)
        if byte == 0xFD and out[-3:-1] == b"\xff\xff":
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    """Remove the ``FD`` that :func:`stuff` inserted after every ``FF FF FD``."""
    out = bytearray()
    i = 0
    while i < len(body):
        out.append(body[i])
        if body[i] == 0xFD and out[-3:-1] == b"\xff\xff" and body[i + 1 : i + 2] == b"\xfd":
            i += 1
        i += 1
    return bytes(out)


def encode_packet(servo_id: int, instruction: int, params: bytes = b"") -> bytes:
    """A complete Protocol 2.0 packet: header, ID, LENGTH, stuffed body and CRC."""
    body = stuff(bytes([instruction]) + params)
    head = HEADER + bytes([servo_id]) + (len(body) + 2).to_bytes(2, "little")
    crc = crc16(head + body)
    return head + body + crc.to_bytes(2, "little")


def encode_status(servo_id: int, error: int, params: bytes = b"") -> bytes:
    """A status packet (instruction 0x55) carrying an error byte and parameters."""
    return encode_packet(servo_id, INST_STATUS, bytes([error]) + params)


@dataclass(frozen=True)
class Packet:
    """A decoded packet: unstuffed instruction and parameters, and whether its CRC matched."""

    servo_id: int
    instruction: int
    params: bytes
    crc_ok: bool = True


class PacketParser:
    """Incremental decoder: feed it bytes as they arrive, get complete packets back.

    Bytes before a header are skipped; a packet whose CRC does not match is still
    returned (``crc_ok=False``) so that the servo it addresses can answer with a
    CRC error, as real servos do.
    """

    def __init__(self) -> None:
        """An empty parser."""
        self._buffer = bytearray()

    def feed(self, data: bytes) -> list[Packet]:
        """Append ``data`` and return every packet completed by it, in order."""
        self._buffer += data
        packets: list[Packet] = []
        while True:
            start = self._buffer.find(HEADER)
            if start < 0:
                # Keep a possible partial header at the end.
                del self._buffer[: max(0, len(self._buffer) - 3)]
                return packets
            del self._buffer[:start]
            if len(self._buffer) < 7:
                return packets
            length = int.from_bytes(self._buffer[5:7], "little")
            if length < 3:
                del self._buffer[:4]
                continue
            total = 7 + length
            if len(self._buffer) < total:
                return packets
            raw = bytes(self._buffer[:total])
            del self._buffer[:total]
            crc_ok = crc16(raw[:-2]) == int.from_bytes(raw[-2:], "little")
            body = unstuff(raw[7:-2])
            packets.append(Packet(raw[4], body[0], body[1:], crc_ok))
