"""Raw-frame CAN encoder nodes: where the position sits in the frame, and what it means.

Not every encoder on a CAN bus speaks CANopen: many simply broadcast one frame per sample,
the position an unsigned field at a fixed place in the (up to 8) data bytes. A
:class:`RawLayout` says where (identifier, byte offset, width, byte order, expected DLC);
a :class:`RawEncoderCodec` says what the field holds:

    quadrature  an X4 counter (4 counts per line), wrapping at 2^counter_bits
                field = counter & (2^counter_bits - 1)
    binary      an absolute position, plain binary, total width W = ST + MT bits
                field = turn << ST | step            (bits W-1..ST turn, ST-1..0 step)
    gray        the same absolute position, Gray-coded over the whole W bits
                field = gray(turn << ST | step)

Bits of the field above the code width are masked off (status bits, padding).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from drivers.errors import ProtocolError

STANDARD_ID_MAX = 0x7FF            # 11-bit identifier
EXTENDED_ID_MAX = 0x1FFF_FFFF      # 29-bit identifier
MAX_DATA = 8                       # classic CAN data bytes

MODES = ("quadrature", "gray", "binary")


@dataclass(frozen=True, slots=True)
class RawLayout:
    """An unsigned ``width``-byte field at byte ``offset`` of frames with identifier ``can_id``.

    ``dlc`` None accepts any frame long enough to hold the field; otherwise the frame must
    carry exactly ``dlc`` data bytes.
    """

    can_id: int
    extended: bool = False
    offset: int = 0
    width: int = 4
    byte_order: Literal["little", "big"] = "little"
    dlc: int | None = None

    def __post_init__(self) -> None:
        id_max = EXTENDED_ID_MAX if self.extended else STANDARD_ID_MAX
        if not 0 <= self.can_id <= id_max:
            kind = "29-bit extended" if self.extended else "11-bit standard"
            raise ValueError(f"CAN id 0x{self.can_id:X} out of the {kind} range 0..0x{id_max:X}")
        if not 1 <= self.width <= MAX_DATA:
            raise ValueError(f"width must be 1..8 bytes, got {self.width}")
        if self.offset < 0 or self.offset + self.width > MAX_DATA:
            raise ValueError(
                f"field at offset {self.offset}, width {self.width} does not fit 8 data bytes"
            )
        if self.byte_order not in ("little", "big"):
            raise ValueError(f"byte_order must be 'little' or 'big', got {self.byte_order!r}")
        if self.dlc is not None and not self.offset + self.width <= self.dlc <= MAX_DATA:
            raise ValueError(
                f"dlc {self.dlc} cannot hold a field ending at byte {self.offset + self.width}"
            )

    @property
    def end(self) -> int:
        """Index one past the last byte of the field."""
        return self.offset + self.width

    def matches(self, can_id: int, extended: bool = False) -> bool:
        """Whether a frame with this identifier is one of this node's position frames."""
        return can_id == self.can_id and extended == self.extended

    def extract(self, data: bytes | bytearray | memoryview) -> int:
        """The unsigned field of ``data``; ProtocolError if the frame has the wrong length."""
        n = len(data)
        if self.dlc is not None:
            if n != self.dlc:
                raise ProtocolError(
                    f"CAN id 0x{self.can_id:X}: expected DLC {self.dlc}, frame has {n} bytes"
                )
        elif n < self.offset + self.width:
            raise ProtocolError(
                f"CAN id 0x{self.can_id:X}: frame of {n} bytes too short for a field at "
                f"bytes {self.offset}..{self.offset + self.width - 1}"
            )
        return int.from_bytes(data[self.offset:self.offset + self.width], self.byte_order)

    def insert(self, value: int, data_len: int | None = None) -> bytes:
        """A frame payload of ``data_len`` bytes (default: ``dlc``, else 8) carrying ``value``.

        Other bytes are zero. For twins.
        """
        if data_len is None:
            data_len = MAX_DATA if self.dlc is None else self.dlc
        if not self.end <= data_len <= MAX_DATA:
            raise ValueError(f"data_len {data_len} cannot hold a field ending at byte {self.end}")
        if not 0 <= value < 1 << (8 * self.width):
            raise ValueError(f"value {value} does not fit an unsigned {self.width}-byte field")
        data = bytearray(data_len)
        data[self.offset:self.end] = value.to_bytes(self.width, self.byte_order)
        return bytes(data)


class RawEncoderCodec:
    """Meaning of the position field: X4 counter, or absolute position in binary or Gray.

    ``decode`` returns counts: the raw counter (quadrature) or ``turn << ST | step``
    (absolute), in 0..modulus-1. Feed it to an :class:`~drivers.can.position.Unwrapper`
    with the same ``modulus`` for a continuous count.
    """

    __slots__ = ("mode", "counter_bits", "single_turn_bits", "multi_turn_bits", "bits",
                 "_mask", "_gray", "_folds")

    def __init__(
        self,
        mode: str,
        counter_bits: int = 32,
        single_turn_bits: int = 13,
        multi_turn_bits: int = 12,
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
        if mode == "quadrature":
            if not 1 <= counter_bits <= 64:
                raise ValueError(f"counter_bits must be 1..64, got {counter_bits}")
            bits = counter_bits
        else:
            if single_turn_bits < 1 or multi_turn_bits < 0:
                raise ValueError(
                    f"need single_turn_bits >= 1 and multi_turn_bits >= 0, got "
                    f"{single_turn_bits} and {multi_turn_bits}"
                )
            bits = single_turn_bits + multi_turn_bits
            if bits > 64:
                raise ValueError(f"absolute code of {bits} bits is wider than 64")
        self.mode = mode
        self.counter_bits = counter_bits
        self.single_turn_bits = single_turn_bits
        self.multi_turn_bits = multi_turn_bits
        self.bits = bits
        self._mask = (1 << bits) - 1
        self._gray = mode == "gray"
        self._folds = tuple(shift for shift in (32, 16, 8, 4, 2, 1) if shift < bits)

    @property
    def modulus(self) -> int:
        """Where the decoded count wraps: 2^counter_bits, or 2^(ST + MT)."""
        return 1 << self.bits

    @property
    def counts_per_rev(self) -> int | None:
        """Counts per shaft revolution: 2^ST for absolute codes; None for quadrature.

        A quadrature node's field does not say how many lines its disc has: the caller's
        configuration gives the counts per revolution (4 x lines for X4).
        """
        return None if self.mode == "quadrature" else 1 << self.single_turn_bits

    def decode(self, field: int) -> int:
        """Counts (0..modulus-1) of the position field, masked to the code width."""
        field &= self._mask
        if self._gray:
            # drivers.can.gray.gray_decode's XOR-fold, inline (a call less a frame), without
            # the folds a value of this width does not need
            for shift in self._folds:
                field ^= field >> shift
        return field
