"""CRC-8/SAE-J1850 and the end-to-end (E2E) frame CRC of the scmil DBC.

CRC-8/SAE-J1850 (the AUTOSAR CRC library's ``Crc_CalculateCRC8``, which E2E profile 1 uses):
width 8, polynomial 0x1D, init 0xFF, no reflection, final XOR 0xFF; check value
``crc8_sae_j1850(b"123456789") == 0x4B``. The frame layout below is P01-like, not claimed to be
bit-compatible with an AUTOSAR P01 stack.

The E2E CRC of a frame covers its 16-bit data ID (low byte first, then high byte; the DBC
attribute ``DataID``) followed by the payload bytes 1..DLC-1; it is stored in byte 0. Including a
data ID that is not sent means a frame copied onto the wrong CAN ID (a masquerading frame) fails
the check even when its bytes are intact.
"""

from __future__ import annotations

POLY = 0x1D
INIT = 0xFF
XOR_OUT = 0xFF


def _make_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        c = byte
        for _ in range(8):
            c = ((c << 1) ^ poly) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        table.append(c)
    return tuple(table)


_TABLE = _make_table(POLY)


def crc8_sae_j1850(data: bytes | bytearray | memoryview) -> int:
    """CRC-8/SAE-J1850 of ``data`` (table driven)."""
    c = INIT
    table = _TABLE
    for b in bytes(data):
        c = table[c ^ b]
    return c ^ XOR_OUT


def e2e_crc(data_id: int, payload: bytes | bytearray | memoryview) -> int:
    """The frame CRC: CRC-8/SAE-J1850 over ``data_id`` (2 bytes, little endian) + ``payload``.

    ``payload`` is the frame's bytes 1..DLC-1 (everything after the CRC byte).
    """
    if not 0 <= data_id <= 0xFFFF:
        raise ValueError(f"E2E data ID must be a 16-bit unsigned integer, got {data_id!r}")
    return crc8_sae_j1850(bytes((data_id & 0xFF, data_id >> 8)) + bytes(payload))
