"""numba kernel of the simulated bus's DAQ tick: encode every due sensor frame and count its bits.

One call per DAQ tick replaces, per frame, the generated Python encoder of
:class:`hisrig.io.dbc.MessageCodec` and :func:`hisrig.drivers.bus_timing.classic_frame_bits`
(exact stuffing).  The arithmetic is the same as theirs, operation for operation, so the payloads and
bit counts are identical (``tests/drivers/test_simbus_fast.py`` checks both against the Python code):

* a signal's raw value is ``round((v - offset) / scale)`` (round half to even, as Python's
  ``round``), NaN encodes as 0, the raw value saturates to ``[lo, hi]``;
* the exact stuff-bit count runs the CRC-15 and the stuffing automaton of ``bus_timing`` over the
  data bytes (the id-dependent header state is precomputed per frame).

A value of +-inf (which the Python encoder rejects with ``OverflowError``) makes the kernel return
-1 so that the caller re-encodes with the Python path and raises the same error.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
from numba import njit

__all__ = ["F_ALIVE_SLOT", "I_COLUMNS", "classic_stuff_bits", "daq_tick", "daq_tick_packed", "pack_tables"]

# columns of the per-signal integer table ``sig_i``
S_SRC, S_START, S_LENGTH, S_FRAME = 0, 1, 2, 3
I_COLUMNS = 4
F_ALIVE_SLOT = -2
"""``sig_i[:, S_SRC]`` value of the alive counter (``-1``: a signal the simulator does not provide)."""
# columns of the per-frame integer table ``frame_i``
FR_EVERY, FR_SIG0, FR_SIG1, FR_DLC, FR_CRC, FR_STATE, FR_STUFF, FR_FIXED, FR_EXACT = range(9)


# header of the packed integer buffer of daq_tick_packed
H_NSIG, H_NFRAME, H_NVALS, H_SIG, H_FRAME, H_ALIVE, H_TAB, H_SIZE = range(8)


def pack_tables(
    n_vals: int,
    sig_i: npt.NDArray[np.int64],
    sig_f: npt.NDArray[np.float64],
    frame_i: npt.NDArray[np.int64],
    alive: npt.NDArray[np.int64],
    tab: npt.NDArray[np.int64],
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64], tuple[npt.NDArray[Any], ...]]:
    """The tables of :func:`daq_tick` in the two buffers of :func:`daq_tick_packed`.

    Returns ``(fbuf, ibuf, views)``: ``fbuf`` holds the sample vector (``fbuf[:n_vals]``) and
    ``sig_f``; ``ibuf`` a header and ``sig_i``, ``frame_i``, ``alive`` and ``tab``; ``views`` are
    ``(vals, sig_i, sig_f, frame_i, alive, tab)`` as views into them (the same memory, so both
    kernels see the same alive counters).
    """
    m, nf = sig_i.shape[0], frame_i.shape[0]
    o_sig = H_SIZE
    o_frame = o_sig + sig_i.size
    o_alive = o_frame + frame_i.size
    o_tab = o_alive + nf
    ibuf = np.zeros(o_tab + tab.size, dtype=np.int64)
    ibuf[:H_SIZE] = (m, nf, n_vals, o_sig, o_frame, o_alive, o_tab)
    ibuf[o_sig:o_frame] = sig_i.ravel()
    ibuf[o_frame:o_alive] = frame_i.ravel()
    ibuf[o_alive:o_tab] = alive
    ibuf[o_tab:] = tab.ravel()
    fbuf = np.zeros(n_vals + sig_f.size, dtype=np.float64)
    fbuf[n_vals:] = sig_f.ravel()
    views = (
        fbuf[:n_vals],
        ibuf[o_sig:o_frame].reshape(sig_i.shape),
        fbuf[n_vals:].reshape(sig_f.shape),
        ibuf[o_frame:o_alive].reshape(frame_i.shape),
        ibuf[o_alive:o_tab],
        ibuf[o_tab:].reshape(tab.shape),
    )
    return fbuf, ibuf, views


@njit(cache=True, nogil=True)
def daq_tick_packed(  # pragma: no cover - compiled
    fbuf: npt.NDArray[np.float64], tick: int, ibuf: npt.NDArray[np.int64], out: npt.NDArray[np.uint64]
) -> int:
    """:func:`daq_tick` on the buffers of :func:`pack_tables`.

    Four arguments instead of one per table: numba's dispatch checks and unboxes every argument
    on each call, and this runs every DAQ tick.
    """
    m = ibuf[H_NSIG]
    nf = ibuf[H_NFRAME]
    nv = ibuf[H_NVALS]
    o_sig = ibuf[H_SIG]
    o_frame = ibuf[H_FRAME]
    o_alive = ibuf[H_ALIVE]
    o_tab = ibuf[H_TAB]
    return daq_tick(
        fbuf[:nv],
        tick,
        ibuf[o_sig:o_frame].reshape((m, I_COLUMNS)),
        fbuf[nv : nv + 4 * m].reshape((m, 4)),
        ibuf[o_frame:o_alive].reshape((nf, 9)),
        ibuf[o_alive:o_tab],
        ibuf[o_tab : o_tab + 23 * 256].reshape((23, 256)),
        out,
    )


@njit(cache=True, nogil=True)
def daq_tick(  # pragma: no cover - compiled
    vals: npt.NDArray[np.float64],
    tick: int,
    sig_i: npt.NDArray[np.int64],
    sig_f: npt.NDArray[np.float64],
    frame_i: npt.NDArray[np.int64],
    alive: npt.NDArray[np.int64],
    tab: npt.NDArray[np.int64],
    out: npt.NDArray[np.uint64],
) -> int:
    """Encode the frames due at ``tick``; returns how many, or -1 on an infinite value.

    ``sig_f[:, 0..3]`` = scale, offset, lo, hi of each signal.  ``tab`` rows 0..10 are the 8-bit
    stuffing table, rows 11..21 the 7-bit one, row 22 the CRC-15 table (``bus_timing``).  Row ``k``
    of ``out`` is ``(frame index, payload as a little-endian word, bits on the wire)`` of the
    ``k``-th encoded frame.  ``alive`` is updated for the frames encoded (only on success).
    """
    for k in range(vals.shape[0]):
        if np.isinf(vals[k]):
            return -1
    n = 0
    for f in range(frame_i.shape[0]):
        if tick % frame_i[f, FR_EVERY] != 0:
            continue
        a = (alive[f] + 1) & 0xFF
        word = np.uint64(0)
        for s in range(frame_i[f, FR_SIG0], frame_i[f, FR_SIG1]):
            src = sig_i[s, S_SRC]
            if src == F_ALIVE_SLOT:
                v = float(a)
            elif src < 0:
                v = 0.0
            else:
                v = vals[src]
            if np.isnan(v):
                v = 0.0
            r = np.rint((v - sig_f[s, 1]) / sig_f[s, 0])
            if r < sig_f[s, 2]:
                r = sig_f[s, 2]
            elif r > sig_f[s, 3]:
                r = sig_f[s, 3]
            mask = (np.uint64(1) << np.uint64(sig_i[s, S_LENGTH])) - np.uint64(1)
            word |= (np.uint64(np.int64(r)) & mask) << np.uint64(sig_i[s, S_START])
        if frame_i[f, FR_EXACT]:
            crc = frame_i[f, FR_CRC]
            state = frame_i[f, FR_STATE]
            stuff = frame_i[f, FR_STUFF]
            for b in range(frame_i[f, FR_DLC]):
                byte = np.int64((word >> np.uint64(8 * b)) & np.uint64(0xFF))
                crc = ((crc << 8) & 0x7FFF) ^ tab[22, ((crc >> 7) ^ byte) & 0xFF]
                r8 = tab[state, byte]
                state = r8 >> 4
                stuff += r8 & 15
            r7 = tab[11 + state, crc >> 8]
            state = r7 >> 4
            stuff += (r7 & 15) + (tab[state, crc & 0xFF] & 15)
            bits = frame_i[f, FR_FIXED] + stuff
        else:
            bits = frame_i[f, FR_FIXED]
        out[n, 0] = f
        out[n, 1] = word
        out[n, 2] = bits
        n += 1
    for k in range(n):
        f = out[k, 0]
        alive[f] = (alive[f] + 1) & 0xFF
    return n


@njit(cache=True, nogil=True)
def classic_stuff_bits(  # pragma: no cover - compiled
    lo: int, hi: int, dlc: int, crc: int, packed: int, tab: npt.NDArray[np.int64]
) -> int:
    """Exact stuff bits of one classic frame whose header state is ``crc``/``packed``.

    ``packed`` is ``state << 8 | stuff bits so far`` after the header (``bus_timing._classic_header``);
    the payload is the little-endian word ``hi << 32 | lo`` of ``dlc`` (<= 8) bytes (two halves so
    that both fit numba's int64).  The same automaton as ``bus_timing._classic_exact_stuff``.
    """
    state = packed >> 8
    stuff = packed & 0xFF
    for b in range(dlc):
        if b < 4:
            byte = (lo >> (8 * b)) & 0xFF
        else:
            byte = (hi >> (8 * (b - 4))) & 0xFF
        crc = ((crc << 8) & 0x7FFF) ^ tab[22, ((crc >> 7) ^ byte) & 0xFF]
        r8 = tab[state, byte]
        state = r8 >> 4
        stuff += r8 & 15
    r7 = tab[11 + state, crc >> 8]
    state = r7 >> 4
    return stuff + (r7 & 15) + (tab[state, crc & 0xFF] & 15)
