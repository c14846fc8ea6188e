"""CRC-16 as SICK computes it for LMS2xx/PLS telegrams (not CRC-16/IBM, not Modbus).

One shift per byte with polynomial 0x8005, then XOR with the 16-bit word (previous byte,
current byte); initial value 0, no reflection, no final XOR. Sent low byte first. Computed
over every byte from STX through the last counted byte (sick-lms2xx.md section 3).
"""

from __future__ import annotations

POLYNOMIAL = 0x8005


def crc16(data: bytes | bytearray | memoryview) -> int:
    """The SICK CRC-16 of ``data``."""
    crc = 0
    previous = 0
    for byte in data:
        if crc & 0x8000:  # noqa: SIM108 - the reference spells it this way
            crc = ((crc & 0x7FFF) << 1) ^ POLYNOMIAL
        else:
            crc = (crc << 1) & 0xFFFF
        crc ^= (previous << 8) | byte
        previous = byte
    return crc


def crc_bytes(data: bytes | bytearray | memoryview) -> bytes:
    """The two CRC bytes as they go on the wire (low byte first)."""
    return crc16(data).to_bytes(2, "little")
