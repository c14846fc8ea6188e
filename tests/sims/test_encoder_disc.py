"""The encoder discs of figure 8.4: Gray vs binary on a code boundary, X4 quadrature."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.can.gray import gray_encode
from drivers.can.position import Unwrapper
from drivers.can.raw_frame import RawEncoderCodec
from sims.encoder_disc import QUADRATURE_CYCLE, AbsoluteDisc, QuadratureDisc


def circular_distance(a: int, b: int, modulus: int) -> int:
    d = (a - b) % modulus
    return min(d, modulus - d)


def test_absolute_disc_code_figure_8_4() -> None:
    binary = AbsoluteDisc(4, 0, gray=False)
    gray = AbsoluteDisc(4, 0, gray=True)
    for p in range(16):
        rev = (p + 0.5) / 16
        assert binary.code(rev) == p
        assert gray.code(rev) == gray_encode(p)
    assert binary.code(1 + 3.5 / 16) == 3            # single-turn: wraps every revolution
    assert binary.code(-0.5 / 16) == 15


def test_absolute_disc_multi_turn() -> None:
    disc = AbsoluteDisc(13, 12, gray=True)
    codec = RawEncoderCodec("gray", single_turn_bits=13, multi_turn_bits=12)
    rev = 1374 + 291.5 / 8192
    assert codec.decode(disc.code(rev)) == 0xABC123
    assert disc.position(4096 + 0.5 / 8192) == 0     # 4096 turns: the multi-turn range wraps


@pytest.mark.parametrize(("st", "mt"), [(4, 0), (13, 12)])
def test_gray_boundary_read_never_more_than_one_step_off(st: int, mt: int) -> None:
    disc = AbsoluteDisc(st, mt, gray=True, seed=1)
    codec = RawEncoderCodec("gray", single_turn_bits=st, multi_turn_bits=mt)
    rng = np.random.default_rng(2)
    boundaries = rng.integers(0, 1 << (st + mt), size=3000)
    reads = set()
    for b in boundaries:
        rev = (int(b) + rng.uniform(-0.2, 0.2)) / (1 << st)
        read = codec.decode(disc.code_on_boundary(rev))
        assert circular_distance(read, disc.position(rev), disc.modulus) <= 1
        reads.add(read - disc.position(rev))
    assert {-1, 0, 1} <= {((d + disc.modulus // 2) % disc.modulus) - disc.modulus // 2
                          for d in reads}  # both sides of the boundary are really read


@pytest.mark.parametrize(("bits", "sweeps"), [(4, 50), (8, 1000)])
def test_binary_boundary_read_can_be_half_the_range_off(bits: int, sweeps: int) -> None:
    disc = AbsoluteDisc(bits, 0, gray=False, seed=3)
    n = 1 << bits
    worst = 0
    for _ in range(sweeps):                            # sweep every boundary, repeatedly
        for b in range(n):
            rev = (b - 0.1) / n                         # true position b - 1
            read = disc.code_on_boundary(rev)
            worst = max(worst, circular_distance(read, disc.position(rev), n))
    assert worst >= 1 << (bits - 1)


def test_binary_boundary_example_0111_1111() -> None:
    reads = {AbsoluteDisc(8, 0, gray=False, seed=s).code_on_boundary(0.5) for s in range(2000)}
    assert 0b1111_1111 in reads and 0b0000_0000 in reads
    assert reads <= set(range(256))
    assert all((r ^ 0b0111_1111) & ~0xFF == 0 for r in reads)


def _slow_sweep(disc: AbsoluteDisc, frames: int) -> tuple[Unwrapper, list[tuple]]:
    """1 step per frame, every read on a code edge; returns (output, truth, raw read error)."""
    codec = RawEncoderCodec("gray" if disc.gray else "binary", single_turn_bits=8,
                            multi_turn_bits=0)
    u = Unwrapper(codec.modulus, max_step=3)
    u.feed(codec.decode(disc.code(0.5 / 256)))        # a clean first frame: position 0
    rows = []
    for k in range(1, frames):
        rev = (k + 0.05) / 256
        read = codec.decode(disc.code_on_boundary(rev))
        error = (read - k + 128) % 256 - 128
        rows.append((u.feed(read), k, error))
    return u, rows


def test_unwrapper_flags_binary_glitches_and_not_gray() -> None:
    frames = 256 * 3
    u, rows = _slow_sweep(AbsoluteDisc(8, 0, gray=False, seed=4), frames)
    gross = [r for r in rows if abs(r[2]) >= 16]
    assert len(gross) > 10
    assert all(out is None for out, _, _ in gross)     # every gross glitch is flagged
    assert u.jumps >= len(gross)
    assert all(abs(out - k) <= 8 for out, k, _ in rows if out is not None)
    assert abs(u.total - (frames - 1)) <= 8
    g, grows = _slow_sweep(AbsoluteDisc(8, 0, gray=True, seed=4), frames)
    assert g.jumps == 0
    assert all(abs(out - k) <= 1 for out, k, _ in grows)
    assert g.wraps == 2


def test_quadrature_counts_and_states() -> None:
    disc = QuadratureDisc(250)
    assert disc.counts_per_rev == 1000
    assert disc.counter(1.0) == 1000
    assert disc.counter(-0.0005) == (1 << 32) - 1
    seen = [disc.states((k + 0.5) / 1000) for k in range(8)]
    assert seen == [(0, 0), (0, 1), (1, 1), (1, 0)] * 2
    for k in range(1000):                               # one channel changes per count
        a, b = disc.states((k + 0.5) / 1000), disc.states((k + 1.5) / 1000)
        assert (a[0] ^ b[0]) + (a[1] ^ b[1]) == 1
    assert QUADRATURE_CYCLE[3] == (1, 0)


def test_quadrature_skip_loses_exactly_one_count_for_good() -> None:
    disc = QuadratureDisc(250, counter_bits=16)
    before = disc.counter(0.5)
    disc.skip()
    assert disc.counter(0.5) == before - 1
    assert disc.counter(3.25) == 3250 - 1
    disc.skip(4)
    assert disc.counter(3.25) == 3250 - 5
    assert disc.states(3.25) == QUADRATURE_CYCLE[3250 % 4]   # the shaft did not move
    with pytest.raises(ValueError):
        disc.skip(-1)


def test_quadrature_skip_random_is_seeded() -> None:
    a, b = QuadratureDisc(250, seed=7), QuadratureDisc(250, seed=7)
    missed = a.skip_random(0.01, 100_000)
    assert missed == b.skip_random(0.01, 100_000)
    assert 800 < missed < 1200
    assert a.counter(1.0) == (1000 - missed) % (1 << 32)


def test_many_revolutions_counted_through_16_bit_wraps() -> None:
    disc = QuadratureDisc(1024, counter_bits=16)        # 4096 counts/rev: wraps every 16 rev
    codec = RawEncoderCodec("quadrature", counter_bits=16)
    u = Unwrapper(codec.modulus, max_step=20_000)
    rng = np.random.default_rng(5)
    rev = 0.0
    u.feed(codec.decode(disc.counter(rev)))
    for _ in range(2000):                                # forwards 100 rev, a bit back and forth
        rev += rng.uniform(-0.5, 4.5) / 40
        assert u.feed(codec.decode(disc.counter(rev))) == disc.edges(rev)
    assert rev > 80
    assert u.wraps >= 5 and u.jumps == 0
    disc.skip()
    assert u.feed(codec.decode(disc.counter(rev))) == disc.edges(rev) - 1
