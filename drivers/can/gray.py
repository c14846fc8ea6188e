"""Reflected binary (Gray) code, scalar and numpy-vectorised (can-encoders.md section 8).

Neighbouring integers differ in exactly one bit of their Gray codes (including the wrap from
2^n - 1 to 0 of an n-bit code), so an absolute encoder whose rings sit on a code boundary
reads at most one step wrong (textbook figure 8.4).

    encode:  g = b XOR (b >> 1)
    decode:  b = g XOR (g >> 1) XOR (g >> 2) XOR ...  = XOR-fold by 32, 16, 8, 4, 2, 1

Examples: 2 -> 0b11, 3 -> 0b10, 7 -> 0b100, 8 -> 0b1100, 4095 -> 0x800, 4096 -> 0x1800.
Values are unsigned and at most 64 bits wide.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

_LIMIT = 1 << 64
_FOLDS = (32, 16, 8, 4, 2, 1)


def _check(value: int) -> None:
    if not 0 <= value < _LIMIT:
        raise ValueError(f"Gray code values are unsigned 64-bit, got {value}")


def gray_encode(n: int) -> int:
    """Gray code of the unsigned binary number ``n`` (< 2^64)."""
    _check(n)
    return n ^ (n >> 1)


def gray_decode(g: int) -> int:
    """Binary number whose Gray code is ``g`` (< 2^64)."""
    _check(g)
    for shift in _FOLDS:
        g ^= g >> shift
    return g


def gray_encode_array(values: npt.ArrayLike) -> npt.NDArray[np.uint64]:
    """Element-wise :func:`gray_encode` of an array of unsigned values, as uint64."""
    a = np.asarray(values, dtype=np.uint64)
    return a ^ (a >> np.uint64(1))


def gray_decode_array(codes: npt.ArrayLike) -> npt.NDArray[np.uint64]:
    """Element-wise :func:`gray_decode` of an array of Gray codes, as uint64."""
    g = np.array(codes, dtype=np.uint64)  # a copy: folded in place
    for shift in _FOLDS:
        g ^= g >> np.uint64(shift)
    return g
