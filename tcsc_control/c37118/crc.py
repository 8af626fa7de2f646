"""CHK of IEEE C37.118.2: CRC-CCITT, polynomial x^16 + x^12 + x^5 + 1 (0x1021), initial value
0xFFFF, no reflection of input or output, no final XOR (the variant catalogued as
CRC-16/CCITT-FALSE; check value of b'123456789' is 0x29B1).

``binascii.crc_hqx`` computes exactly this non-reflected 0x1021 CRC in C when seeded with 0xFFFF,
so the codec needs no table of its own.
"""
from __future__ import annotations

import binascii

CRC_INIT = 0xFFFF


def crc_ccitt(data: bytes | bytearray | memoryview) -> int:
    """The 16-bit CHK over ``data`` (every byte of a frame before its CHK field)."""
    return binascii.crc_hqx(data, CRC_INIT)
