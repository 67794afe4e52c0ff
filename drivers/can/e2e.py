"""End-to-end protection of cyclic frames: CRC-8 SAE J1850 and a 4-bit rolling counter.

Layout of every protected frame (AUTOSAR E2E profile 1 style): byte 0 = CRC, low nibble of byte 1 =
counter. The CRC runs over the 11-bit data id (the CAN id, low byte then high byte) followed by bytes
1..n-1, so a frame copied onto another id, or a payload shifted by one byte, fails the check.

CRC-8 SAE J1850: polynomial 0x1D, initial value 0xFF, final XOR 0xFF (check value of "123456789" is 0x4B).
"""

from __future__ import annotations

from .protocol import COUNTER_MODULO


def _make_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


CRC8_TABLE = _make_table()


def crc8_j1850(data: bytes | bytearray, state: int = 0xFF) -> int:
    """CRC-8 SAE J1850 of ``data``; ``state`` continues a running CRC (see :func:`id_seed`)."""
    table = CRC8_TABLE
    for b in data:
        state = table[state ^ b]
    return state ^ 0xFF


def id_seed(can_id: int) -> int:
    """Running CRC state after the two data-id bytes: precompute once per frame id, then reuse."""
    state = CRC8_TABLE[0xFF ^ (can_id & 0xFF)]
    return CRC8_TABLE[state ^ ((can_id >> 8) & 0xFF)]


def frame_crc(seed: int, data: bytes | bytearray) -> int:
    """CRC of a protected frame's ``data`` (byte 0, the CRC slot, is skipped)."""
    table = CRC8_TABLE
    state = seed
    for i in range(1, len(data)):
        state = table[state ^ data[i]]
    return state ^ 0xFF


def crc_ok(seed: int, data: bytes | bytearray) -> bool:
    return len(data) > 1 and frame_crc(seed, data) == data[0]


def next_counter(counter: int) -> int:
    return (counter + 1) % COUNTER_MODULO


def counter_delta(previous: int, counter: int) -> int:
    """Frames advanced since ``previous``: 1 = in sequence, 0 = repeated/frozen, k > 1 = k - 1 frames lost."""
    return (counter - previous) % COUNTER_MODULO
