"""CRC-8/DVB-S2 (poly 0xD5, init 0, no reflection, no final XOR): the checksum of MSP v2 and of CRSF."""

from __future__ import annotations


def _make_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_TABLE = _make_table(0xD5)


def crc8_dvb_s2(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """CRC of `data`, continuing from `crc` (so a frame can be checked in pieces)."""
    table = _TABLE
    for byte in data:
        crc = table[crc ^ byte]
    return crc
