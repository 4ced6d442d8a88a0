"""Frame bit lengths against docs/acquisition.md §2; exact stuffing against a naive bit-level oracle."""

from __future__ import annotations

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hisrig.drivers.bus_timing import (
    FrameBits,
    count_stuff_bits,
    crc15,
    fd_length,
    frame_bits,
    frame_duration_ns,
    message_bits,
)


@pytest.mark.parametrize(
    ("extended", "stuffing", "bits"),
    [(False, "none", 111), (False, "worst", 135), (True, "none", 131), (True, "worst", 160)],
)
def test_classic_8_byte_frames(extended: bool, stuffing: str, bits: int) -> None:
    fb = frame_bits(0x123, bytes(8), is_extended_id=extended, stuffing=stuffing)  # type: ignore[arg-type]
    assert fb.total == bits and fb.data == 0


def test_classic_zero_byte_bounds() -> None:
    assert frame_bits(0, b"", stuffing="none").total == 47
    assert frame_bits(0, b"", stuffing="worst").total == 55


@pytest.mark.parametrize(
    ("nominal", "data", "extended", "n", "us_none", "us_worst"),
    [
        (1_000_000, 5_000_000, False, 64, 139.8, 169.6),
        (1_000_000, 5_000_000, True, 64, 158.8, 192.8),
        (1_000_000, 5_000_000, False, 8, 49.2, 56.6),
        (500_000, 2_000_000, False, 64, 334.5, 407.0),
        (500_000, 2_000_000, True, 64, 372.5, 453.5),
        (1_000_000, 8_000_000, False, 64, 98.6, 118.8),
    ],
)
def test_fd_frame_times(nominal: int, data: int, extended: bool, n: int, us_none: float, us_worst: float) -> None:
    for stuffing, expected in (("none", us_none), ("worst", us_worst)):
        fb = frame_bits(0x123, bytes(n), is_extended_id=extended, is_fd=True, bitrate_switch=True,
                        stuffing=stuffing)  # type: ignore[arg-type]  # fmt: skip
        assert frame_duration_ns(fb, nominal, data) / 1000 == pytest.approx(expected, abs=0.051)


def test_fd_64_byte_phases() -> None:
    fb = frame_bits(0x123, bytes(64), is_fd=True, bitrate_switch=True, stuffing="none")
    assert (fb.nominal, fb.data) == (30, 549)
    worst = frame_bits(0x123, bytes(64), is_fd=True, bitrate_switch=True, stuffing="worst")
    assert worst.stuff == 133 and worst.nominal - fb.nominal == 4


def test_frames_per_second_at_1mbit() -> None:
    worst = frame_duration_ns(frame_bits(0x7FF, bytes(8), stuffing="worst"), 1_000_000)
    assert 1e9 / worst == pytest.approx(7407, abs=1)
    assert 1e9 / frame_duration_ns(frame_bits(0x7FF, bytes(8), stuffing="none"), 500_000) == pytest.approx(4505, abs=1)


def test_fd_length_and_padding() -> None:
    assert [fd_length(n) for n in (0, 8, 9, 13, 33, 64)] == [0, 8, 12, 16, 48, 64]
    assert frame_bits(1, bytes(9), is_fd=True).total == frame_bits(1, bytes(12), is_fd=True).total
    with pytest.raises(ValueError, match="64 bytes"):
        fd_length(65)
    with pytest.raises(ValueError, match="8 bytes"):
        frame_bits(1, bytes(9))


# -- exact stuffing: a slow, literal oracle -------------------------------------------


def _naive_stuff(bits: list[int]) -> int:
    count, last, run = 0, None, 0
    for b in bits:
        run = run + 1 if b == last else 1
        last = b
        if run == 5:
            count += 1
            last, run = 1 - b, 1
    return count


def _bits(value: int, n: int) -> list[int]:
    return [(value >> (n - 1 - i)) & 1 for i in range(n)]


def _naive_crc15(bits: list[int]) -> int:
    crc = 0
    for b in bits:
        nxt = b ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= 0x4599
    return crc


def _naive_classic(can_id: int, data: bytes, extended: bool) -> int:
    bits = [0]
    if extended:
        bits += [*_bits(can_id >> 18, 11), 1, 1, *_bits(can_id & 262143, 18), 0, 0, 0]
    else:
        bits += [*_bits(can_id, 11), 0, 0, 0]
    bits += _bits(len(data), 4)
    for byte in data:
        bits += _bits(byte, 8)
    bits += _bits(_naive_crc15(bits), 15)
    return len(bits) + 13 + _naive_stuff(bits)


@settings(max_examples=300, deadline=None)
@given(
    st.booleans(),
    st.integers(0, (1 << 29) - 1),
    st.binary(min_size=0, max_size=8),
)
def test_exact_stuffing_matches_oracle(extended: bool, can_id: int, data: bytes) -> None:
    if not extended:
        can_id &= 0x7FF
    exact = frame_bits(can_id, data, is_extended_id=extended)
    assert exact.total == _naive_classic(can_id, data, extended)
    worst = frame_bits(can_id, data, is_extended_id=extended, stuffing="worst")
    none = frame_bits(can_id, data, is_extended_id=extended, stuffing="none")
    assert none.total <= exact.total <= worst.total


@settings(max_examples=200, deadline=None)
@given(st.integers(0, (1 << 80) - 1), st.integers(1, 80))
def test_crc_and_stuff_tables_match_bitwise(value: int, n: int) -> None:
    value &= (1 << n) - 1
    assert crc15(value, n) == _naive_crc15(_bits(value, n))
    assert count_stuff_bits(value, n) == _naive_stuff(_bits(value, n))


@settings(max_examples=100, deadline=None)
@given(st.booleans(), st.integers(0, 0x7FF), st.sampled_from([0, 8, 12, 20, 64]), st.randoms())
def test_fd_exact_within_bounds(extended: bool, can_id: int, n: int, rnd: object) -> None:
    data = bytes(rnd.getrandbits(8) for _ in range(n))  # type: ignore[attr-defined]
    kw = {"is_extended_id": extended, "is_fd": True, "bitrate_switch": True}
    exact = frame_bits(can_id, data, **kw)  # type: ignore[arg-type]
    worst = frame_bits(can_id, data, stuffing="worst", **kw)  # type: ignore[arg-type]
    none = frame_bits(can_id, data, stuffing="none", **kw)  # type: ignore[arg-type]
    assert none.total <= exact.total <= worst.total
    assert exact.nominal - none.nominal <= worst.nominal - none.nominal


def test_all_zero_payload_has_stuff_bits() -> None:
    # 0x000 with 8 zero bytes: long runs of dominant bits force a stuff bit every 4 data bits
    fb = frame_bits(0, bytes(8))
    assert fb.stuff >= 64 // 4 and fb.total == _naive_classic(0, bytes(8), False)


def test_message_bits_and_errors() -> None:
    msg = can.Message(arbitration_id=0x100, data=bytes(7), is_extended_id=False)
    assert message_bits(msg) == frame_bits(0x100, bytes(7))
    err = can.Message(is_error_frame=True)
    assert message_bits(err).total == 23
    remote = can.Message(arbitration_id=0x100, is_remote_frame=True, dlc=8, is_extended_id=False)
    assert message_bits(remote, "none").total == 47
    assert isinstance(message_bits(msg), FrameBits)
    with pytest.raises(ValueError, match="stuffing"):
        frame_bits(1, b"", stuffing="most")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="bitrate"):
        frame_duration_ns(FrameBits(10, 0, 0), 0)
