"""End-to-end protection of the cyclic frames: AUTOSAR CRC-8H2F over data id + length + payload.

Every protected frame has one CRC byte (byte 0 of the PDOs, byte 7 of EMCY). The CRC runs over the
11-bit data id (the CAN id, low byte then high byte), the frame's length, then every payload byte except
the CRC slot, in order — a frame copied onto another id, cut short, or with its payload shifted fails.
The sequence check is the frame's counter: the SYNC echo of the feedback frames (1..240), the 8-bit
counter of the valve commands (docs/can-protocol.md: why these, and the measured error detection).

CRC-8H2F (AUTOSAR E2E profile 2): polynomial 0x2F, initial value 0xFF, final XOR 0xFF, not reflected
(check value of "123456789" is 0xDF). Protocol 1's CRC-8 SAE J1850 (0x1D) is kept only so a board or the
controller can say "this is a protocol-1 frame" instead of "bad CRC".
"""

from __future__ import annotations

from .protocol import COUNTER_MODULO

POLY_H2F = 0x2F
POLY_J1850 = 0x1D


def make_table(poly: int) -> tuple[int, ...]:
    """The byte-wise lookup table of an 8-bit MSB-first CRC with ``poly``."""
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


CRC8_TABLE = make_table(POLY_H2F)
J1850_TABLE = make_table(POLY_J1850)


def crc8_h2f(data: bytes | bytearray, state: int = 0xFF) -> int:
    """CRC-8H2F of ``data``; ``state`` continues a running CRC (see :func:`id_seed`)."""
    table = CRC8_TABLE
    for b in data:
        state = table[state ^ b]
    return state ^ 0xFF


def crc8_j1850(data: bytes | bytearray, state: int = 0xFF) -> int:
    """CRC-8 SAE J1850 (protocol 1's CRC), for recognising protocol-1 frames only."""
    table = J1850_TABLE
    for b in data:
        state = table[state ^ b]
    return state ^ 0xFF


def id_seed(can_id: int, length: int) -> int:
    """Running CRC state after data id (2 bytes) and length: precompute once per frame id, then reuse."""
    state = CRC8_TABLE[0xFF ^ (can_id & 0xFF)]
    state = CRC8_TABLE[state ^ ((can_id >> 8) & 0xFF)]
    return CRC8_TABLE[state ^ (length & 0xFF)]


def frame_crc(seed: int, data: bytes | bytearray, pos: int = 0) -> int:
    """CRC of a protected frame's ``data``, skipping the CRC slot at ``pos``."""
    table = CRC8_TABLE
    state = seed
    for i in range(len(data)):
        if i != pos:
            state = table[state ^ data[i]]
    return state ^ 0xFF


def crc_ok(seed: int, data: bytes | bytearray, pos: int = 0) -> bool:
    return len(data) > pos and frame_crc(seed, data, pos) == data[pos]


def is_protocol1(can_id: int, data: bytes | bytearray) -> bool:
    """A frame protected the protocol-1 way: J1850 CRC in byte 0 over id low, id high, bytes 1..n-1."""
    if len(data) < 2:
        return False
    return crc8_j1850(bytes((can_id & 0xFF, (can_id >> 8) & 0xFF)) + bytes(data[1:])) == data[0]


def next_counter(counter: int) -> int:
    return (counter + 1) % COUNTER_MODULO


def counter_delta(previous: int, counter: int) -> int:
    """Frames advanced since ``previous``: 1 = in sequence, 0 = repeated/frozen, k > 1 = k - 1 frames lost."""
    return (counter - previous) % COUNTER_MODULO
