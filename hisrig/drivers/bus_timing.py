"""Bit lengths and wire times of CAN and CAN FD frames (ISO 11898-1), for the simulated bus.

The arithmetic is that of docs/acquisition.md §2.

Classic data frame with ``n`` data bytes::

    standard id: SOF 1 + ID 11 + RTR 1 + IDE 1 + r0 1 + DLC 4 + DATA 8n + CRC 15 = 34 + 8n stuffed
    extended id: SOF 1 + ID 11 + SRR 1 + IDE 1 + ID 18 + RTR 1 + r1 1 + r0 1
                 + DLC 4 + DATA 8n + CRC 15                                        = 54 + 8n stuffed
    trailer:     CRC delim. 1 + ACK 1 + ACK delim. 1 + EOF 7 + IFS 3               = 13, not stuffed

so 111 bits for a standard 8-byte frame and 131 for an extended one without stuff bits, and at most
``floor((stuffable - 1) / 4)`` stuff bits (135 and 160 bits worst case).

CAN FD with ``n`` bytes: the arbitration phase ``SOF .. BRS`` (17 bits, 36 with a 29-bit id) and the
13-bit trailer run at the nominal rate; ``ESI 1 + DLC 4 + DATA 8n`` and the CRC field (27 bits for
n <= 16, 32 above, fixed stuff bits included) run at the data rate when the bit-rate switch is set.
Dynamic stuffing covers SOF to the end of the data field.

Stuffing modes (``stuffing=``):

``"exact"``
    The stuff bits of the actual bit sequence: the frame's bits are built (with the real CRC-15 for
    classic frames) and a stuff bit of opposite polarity is counted after every five equal bits,
    stuff bits included, from SOF to the end of the CRC sequence (classic) or of the data field
    (FD).
    Table driven; the id-dependent header is cached.
``"worst"``
    The bound ``floor((stuffable - 1) / 4)`` (Davis et al.).
``"none"``
    No stuff bits.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Literal, Protocol

__all__ = [
    "ERROR_FRAME_BITS",
    "FD_LENGTHS",
    "FrameBits",
    "Stuffing",
    "classic_frame_bits",
    "count_stuff_bits",
    "crc15",
    "fd_length",
    "frame_bits",
    "frame_duration_ns",
    "message_bits",
]

Stuffing = Literal["exact", "worst", "none"]

TRAILER_BITS = 13
"""CRC delimiter, ACK slot, ACK delimiter, EOF (7) and intermission (3): never stuffed."""
IFS_BITS = 3
"""Intermission between two frames (included in :data:`TRAILER_BITS`)."""
ERROR_FRAME_BITS = 23
"""Wire time charged for an error frame: error flag 6 + superposed flags (up to 6) + delimiter 8
+ intermission 3."""
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
"""Payload lengths a CAN FD frame can carry [bytes]."""

_CRC15_POLY = 0x4599


class _MessageLike(Protocol):
    arbitration_id: int
    is_extended_id: bool
    is_fd: bool
    bitrate_switch: bool
    is_remote_frame: bool
    dlc: int
    data: bytearray


@dataclass(frozen=True, slots=True)
class FrameBits:
    """Bit count of one frame on the wire.

    Attributes
    ----------
    nominal : int
        Bits sent at the nominal (arbitration) bit rate, stuff bits, trailer and intermission
        included.
    data : int
        Bits sent at the data bit rate (CAN FD with bit-rate switch), stuff bits included; else 0.
    stuff : int
        Stuff bits contained in ``nominal + data``.
    """

    nominal: int
    data: int
    stuff: int

    @property
    def total(self) -> int:
        """All bits of the frame, whatever the rate."""
        return self.nominal + self.data


def fd_length(n: int) -> int:
    """Smallest CAN FD payload length [bytes] that holds ``n`` bytes."""
    for length in FD_LENGTHS:
        if length >= n:
            return length
    raise ValueError(f"{n=}: a CAN FD frame carries at most 64 bytes")


# ----------------------------------------------------------------------------- CRC-15


def _crc15_bits(crc: int, value: int, nbits: int) -> int:
    for i in range(nbits - 1, -1, -1):
        bit = (value >> i) & 1
        feedback = bit ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if feedback:
            crc ^= _CRC15_POLY
    return crc


_CRC15_TABLE = tuple(_crc15_bits(x << 7, 0, 8) for x in range(256))


def crc15(value: int, nbits: int) -> int:
    """CAN CRC-15 (polynomial 0x4599, init 0) of the ``nbits`` low bits of ``value``, MSB first."""
    head = nbits % 8
    crc = _crc15_bits(0, value >> (nbits - head), head) if head else 0
    table = _CRC15_TABLE
    for shift in range(nbits - head - 8, -1, -8):
        crc = ((crc << 8) & 0x7FFF) ^ table[((crc >> 7) ^ (value >> shift)) & 0xFF]
    return crc


def _crc15_bytes(crc: int, data: bytes) -> int:
    table = _CRC15_TABLE
    for byte in data:
        crc = ((crc << 8) & 0x7FFF) ^ table[((crc >> 7) ^ byte) & 0xFF]
    return crc


# ----------------------------------------------------------------------------- stuffing FSM
# State: 0 = nothing sent yet; else 1 + last_bit * 5 + (run_length - 1), run_length in 1..5.


def _stuff_step(state: int, bit: int) -> tuple[int, int]:
    if state == 0:
        return 1 + bit * 5, 0
    last, run = divmod(state - 1, 5)
    run += 1  # the stored value is run_length - 1
    if bit == last:
        run += 1
    else:
        last, run = bit, 1
    if run == 5:  # five equal bits: a stuff bit of the opposite polarity starts a new run
        return 1 + (1 - last) * 5, 1
    return 1 + last * 5 + (run - 1), 0


def _build_stuff_tables() -> tuple[tuple[tuple[int, ...], ...], ...]:
    """``tables[k][state][value] = new_state * 16 + stuff_bits`` for a k-bit chunk (MSB first)."""
    tables: list[tuple[tuple[int, ...], ...]] = [((),)]
    for k in range(1, 9):
        per_state = []
        for state in range(11):
            row = []
            for value in range(1 << k):
                s, n = state, 0
                for i in range(k - 1, -1, -1):
                    s, added = _stuff_step(s, (value >> i) & 1)
                    n += added
                row.append(s * 16 + n)
            per_state.append(tuple(row))
        tables.append(tuple(per_state))
    return tuple(tables)


_STUFF_TABLES = _build_stuff_tables()
_STUFF8 = _STUFF_TABLES[8]


def _stuff_bits_value(state: int, value: int, nbits: int) -> tuple[int, int]:
    """Feed ``nbits`` bits of ``value`` (MSB first) through the stuffing FSM."""
    count = 0
    head = nbits % 8
    if head:
        r = _STUFF_TABLES[head][state][value >> (nbits - head)]
        state, count = r >> 4, r & 15
    for shift in range(nbits - head - 8, -1, -8):
        r = _STUFF8[state][(value >> shift) & 0xFF]
        state = r >> 4
        count += r & 15
    return state, count


def _stuff_bytes(state: int, data: bytes) -> tuple[int, int]:
    count = 0
    for byte in data:
        r = _STUFF8[state][byte]
        state = r >> 4
        count += r & 15
    return state, count


def count_stuff_bits(value: int, nbits: int) -> int:
    """Stuff bits the CAN rule inserts into the ``nbits``-bit sequence ``value`` (MSB first)."""
    return _stuff_bits_value(0, value, nbits)[1]


# ----------------------------------------------------------------------------- headers


@lru_cache(maxsize=4096)
def _classic_header(arbitration_id: int, extended: bool, remote: bool, dlc: int) -> tuple[int, int, int, int]:
    """Bits SOF..DLC of a classic frame: ``(value, nbits, crc, (stuff_state << 8) | stuff)``."""
    rtr = 1 if remote else 0
    if extended:
        base, low = (arbitration_id >> 18) & 0x7FF, arbitration_id & 0x3FFFF
        # SOF, ID 11, SRR=1, IDE=1, ID 18, RTR, r1=0, r0=0, DLC 4
        value = (((((base << 2) | 0b11) << 18 | low) << 1 | rtr) << 2) << 4 | (dlc & 0xF)
        nbits = 1 + 11 + 1 + 1 + 18 + 1 + 1 + 1 + 4
    else:
        # SOF, ID 11, RTR, IDE=0, r0=0, DLC 4
        value = (((arbitration_id & 0x7FF) << 1 | rtr) << 2) << 4 | (dlc & 0xF)
        nbits = 1 + 11 + 1 + 1 + 1 + 4
    crc = _crc15_bits(0, value, nbits)
    state, stuff = _stuff_bits_value(0, value, nbits)
    return value, nbits, crc, (state << 8) | stuff


@lru_cache(maxsize=4096)
def _fd_header(arbitration_id: int, extended: bool, brs: bool, esi: bool, dlc: int) -> tuple[int, int, int, int]:
    """FD: ``(arb_bits, arb_stuff, state_after_dlc, stuff_after_dlc_total)``."""
    b = 1 if brs else 0
    if extended:
        base, low = (arbitration_id >> 18) & 0x7FF, arbitration_id & 0x3FFFF
        # SOF, ID 11, SRR=1, IDE=1, ID 18, RRS=0, FDF=1, res=0, BRS
        arb = ((((base << 2) | 0b11) << 18 | low) << 4) | (0b010 << 1) | b
        arb_bits = 36
    else:
        # SOF, ID 11, RRS=0, IDE=0, FDF=1, res=0, BRS
        arb = ((arbitration_id & 0x7FF) << 5) | (0b0010 << 1) | b
        arb_bits = 17
    state, arb_stuff = _stuff_bits_value(0, arb, arb_bits)
    state, ctl_stuff = _stuff_bits_value(state, ((1 if esi else 0) << 4) | (dlc & 0xF), 5)
    return arb_bits, arb_stuff, state, arb_stuff + ctl_stuff


def _fd_dlc(n: int) -> int:
    return FD_LENGTHS.index(n)


def frame_bits(
    arbitration_id: int,
    data: bytes | bytearray = b"",
    *,
    is_extended_id: bool = False,
    is_fd: bool = False,
    bitrate_switch: bool = False,
    is_remote_frame: bool = False,
    error_state_indicator: bool = False,
    dlc: int | None = None,
    stuffing: Stuffing = "exact",
) -> FrameBits:
    """Bits of one data (or remote) frame on the wire.

    Parameters
    ----------
    arbitration_id : int
        11-bit or 29-bit identifier.
    data : bytes
        Payload; a CAN FD payload is padded to the next valid FD length (padding bytes 0).
    is_extended_id, is_fd, bitrate_switch, is_remote_frame, error_state_indicator : bool
        Frame format flags (as in :class:`can.Message`).
    dlc : int, optional
        DLC field of a classic frame (default ``len(data)``; 9..15 mean 8 bytes); for a remote
        frame the requested length.
    stuffing : {"exact", "worst", "none"}
        How stuff bits are counted (module docstring).

    Returns
    -------
    FrameBits
    """
    n = len(data)
    if is_fd:
        if is_remote_frame:
            raise ValueError("is_remote_frame: CAN FD has no remote frames")
        length = fd_length(n)
        if length != n:
            data = bytes(data) + bytes(length - n)
        arb_bits = 36 if is_extended_id else 17
        crc_bits = 27 if length <= 16 else 32
        data_phase = 1 + 4 + 8 * length + crc_bits
        nominal_fixed = arb_bits + TRAILER_BITS
        if stuffing == "none":
            arb_stuff = data_stuff = 0
        elif stuffing == "worst":
            total = (arb_bits + 5 + 8 * length - 1) // 4
            arb_stuff = (arb_bits - 1) // 4
            data_stuff = total - arb_stuff
        elif stuffing == "exact":
            _, arb_stuff, state, stuff_hdr = _fd_header(
                arbitration_id,
                is_extended_id,
                bitrate_switch,
                error_state_indicator,
                _fd_dlc(length),
            )
            _, n_data = _stuff_bytes(state, bytes(data))
            data_stuff = stuff_hdr - arb_stuff + n_data
        else:
            raise ValueError(f"{stuffing=}: expected 'exact', 'worst' or 'none'")
        if bitrate_switch:
            return FrameBits(nominal_fixed + arb_stuff, data_phase + data_stuff, arb_stuff + data_stuff)
        return FrameBits(nominal_fixed + arb_stuff + data_phase + data_stuff, 0, arb_stuff + data_stuff)

    if n > 8:
        raise ValueError(f"len(data)={n}: a classic CAN frame carries at most 8 bytes")
    field = n if dlc is None else dlc
    if not 0 <= field <= 15:
        raise ValueError(f"{dlc=}: the DLC field holds 0..15")
    payload = b"" if is_remote_frame else bytes(data)
    stuffable = (54 if is_extended_id else 34) + 8 * len(payload)
    if stuffing == "none":
        stuff = 0
    elif stuffing == "worst":
        stuff = (stuffable - 1) // 4
    elif stuffing == "exact":
        stuff = _classic_exact_stuff(arbitration_id, payload, is_extended_id, is_remote_frame, field)
    else:
        raise ValueError(f"{stuffing=}: expected 'exact', 'worst' or 'none'")
    return FrameBits(stuffable + TRAILER_BITS + stuff, 0, stuff)


def _classic_exact_stuff(arbitration_id: int, payload: bytes, extended: bool, remote: bool, dlc: int) -> int:
    _, _, crc, packed = _classic_header(arbitration_id, extended, remote, dlc)
    state, stuff = packed >> 8, packed & 0xFF
    crc_table = _CRC15_TABLE
    stuff8 = _STUFF8
    for byte in payload:  # CRC and stuffing of the data field in one pass
        crc = ((crc << 8) & 0x7FFF) ^ crc_table[((crc >> 7) ^ byte) & 0xFF]
        r = stuff8[state][byte]
        state = r >> 4
        stuff += r & 15
    r = _STUFF_TABLES[7][state][crc >> 8]  # the 15 CRC bits: 7 + 8
    state = r >> 4
    return stuff + (r & 15) + (stuff8[state][crc & 0xFF] & 15)


def classic_frame_bits(arbitration_id: int, data: bytes, extended: bool = False, stuffing: Stuffing = "exact") -> int:
    """Total bits of a classic data frame (the fast path of :func:`frame_bits`, no checks)."""
    stuffable = (54 if extended else 34) + 8 * len(data)
    if stuffing == "exact":
        return stuffable + TRAILER_BITS + _classic_exact_stuff(arbitration_id, data, extended, False, len(data))
    if stuffing == "worst":
        return stuffable + TRAILER_BITS + (stuffable - 1) // 4
    return stuffable + TRAILER_BITS


def message_bits(msg: _MessageLike, stuffing: Stuffing = "exact") -> FrameBits:
    """:func:`frame_bits` of a :class:`can.Message` (an error frame is :data:`ERROR_FRAME_BITS`)."""
    if getattr(msg, "is_error_frame", False):
        return FrameBits(ERROR_FRAME_BITS, 0, 0)
    return frame_bits(
        msg.arbitration_id,
        bytes(msg.data[: len(msg.data)]) if not msg.is_remote_frame else b"",
        is_extended_id=msg.is_extended_id,
        is_fd=msg.is_fd,
        bitrate_switch=msg.bitrate_switch,
        is_remote_frame=msg.is_remote_frame,
        error_state_indicator=bool(getattr(msg, "error_state_indicator", False)),
        dlc=None if msg.is_fd else msg.dlc,
        stuffing=stuffing,
    )


def bits_to_ns(bits: int, bitrate: int) -> int:
    """Duration [ns] of ``bits`` at ``bitrate`` [bit/s], rounded to the nearest ns."""
    return (bits * 1_000_000_000 + bitrate // 2) // bitrate


def frame_duration_ns(bits: FrameBits, bitrate: int, data_bitrate: int | None = None) -> int:
    """Wire time [ns]: nominal bits at ``bitrate``, data-phase bits at ``data_bitrate``."""
    if bitrate <= 0:
        raise ValueError(f"{bitrate=}: must be > 0 bit/s")
    t = bits_to_ns(bits.nominal, bitrate)
    if bits.data:
        rate = data_bitrate or bitrate
        if rate <= 0:
            raise ValueError(f"{data_bitrate=}: must be > 0 bit/s")
        t += bits_to_ns(bits.data, rate)
    return t
