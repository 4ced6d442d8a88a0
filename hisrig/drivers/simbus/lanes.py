"""The fused fast paths of the simulated bus ("lanes"): whole DAQ ticks in one compiled call, and
recv's prepared messages.

:class:`LaneEngine` is :class:`~hisrig.drivers.simbus.engine.EventEngine` with these shortcuts,
each giving the frames, timestamps and counters of the reference engine bit for bit
(``tests/drivers/test_simbus_fast.py`` and ``tests/drivers/test_simbus_lane.py`` compare them
with ``fast_paths=False``):

* the **DAQ tick kernel** (:mod:`hisrig.drivers._wire_kernel`, numba): one call per tick encodes
  every due sensor frame from the simulator's sample vector (``RigSimulator.read_sensor_array``)
  and counts its exact stuff bits; on an idle wire the frames go straight into the plan;
* **recv's fast lane**: a DAQ tick on an idle bus runs inline in ``recv``, and the received
  :class:`can.Message` of every planned sensor frame that completes before the next timed event
  is built in the same pass (their end times are known); ``recv`` then pops them without the
  lock, and every other entry point first settles the wire time, simulated time and counters
  they imply (:meth:`LaneEngine._settle`);
* **sending into the lane**: hisrig's ACT_CMD sent mid-tick goes out between two prepared frames
  when it wins their arbitration (:meth:`LaneEngine._lane_send`).
"""

from __future__ import annotations

import heapq
import itertools
from collections import Counter
from typing import Any

import can
import numpy as np

from hisrig.drivers._message import message as _message
from hisrig.drivers.bus_timing import TRAILER_BITS, _classic_header, bits_to_ns, classic_frame_bits
from hisrig.drivers.simbus.engine import (
    _EV_DAQ,
    _EV_STATUS,
    _INF,
    _NS,
    ALIVE,
    EventEngine,
    _Frame,
    _seconds,
    _wire_table,
)
from hisrig.errors import DriverTimeoutError

__all__ = ["LaneEngine"]

_ZEROS = itertools.repeat(0.0)  # the default of every missing reading (map's third argument)
_UNCHECKED = object()  # LaneEngine._lane_timeout of a lane no recv timeout was checked against


class LaneEngine(EventEngine):
    """:class:`~hisrig.drivers.simbus.engine.EventEngine` with the fused fast paths (module
    docstring); ``fast_paths=False`` leaves only the reference engine's behaviour."""

    def __init__(self, *args: Any, fast_paths: bool, **kwargs: Any) -> None:
        super().__init__(*args, fast_paths=fast_paths, **kwargs)
        self._daq_slots = tuple(_Frame(p.frame_id, b"", p.ext, self._daq, 0, key=p.key) for p in self._periodic)
        self._daq_dlcs = tuple(p.dlc for p in self._periodic)
        self._daq_lane_slots = tuple(
            (frame, p.dlc, p.frame_id, p.key, p.ext) for frame, p in zip(self._daq_slots, self._periodic, strict=True)
        )
        keys = [p.key for p in self._periodic]
        self._daq_keys_sorted = keys == sorted(keys)
        self._daq_min_key = min(keys, default=-1)
        self._ready_servo = 0  # 1 when recv's fast lane begins with the servo's status frame
        self._lane_host: tuple[Any, ...] | None = None  # see _lane_send
        self._lane_rows: tuple[Any, ...] | None = None  # see _daq_tick's fused lane and _settle
        # the longest wire time a sensor frame can take [ns] (worst-case stuffing, error-free)
        self._daq_max_dur = (
            max(
                (
                    classic_frame_bits(p.frame_id, bytes(p.dlc), p.ext, "worst") * self._ns_per_bit
                    for p in self._periodic
                ),
                default=0,
            )
            if self._ns_per_bit
            else 0
        )
        self._per_id_pending: list[list[int]] = []  # ids of the lane frames handed out, per lane
        self._span_timeout: float | None = None
        self._lane_timeout: Any = _UNCHECKED  # a recv timeout known to cover the open lane's waits
        self._span_ns = 0
        # recv's fast lane (see _materialize): the messages of the next planned sensor frames
        # (their frames stay at the head of the plan until _settle removes the ones handed out)
        self._ready: list[can.Message] = []  # last first
        self._ready_ends: list[int] = []  # end of each [ns], in wire order
        self._ready_ids: list[int] = []  # identifier of each, in wire order
        self._ready_start = 0  # start of the first on the wire [ns]
        self._ready_gap = 0  # longest simulated wait for one of them [ns]
        self._kernel_packed: tuple[Any, ...] | None = None  # the packed kernel and its buffers
        self._kernel = self._build_kernel() if fast_paths else None

    def _settle(self) -> None:
        """Account for the frames recv's fast lane handed out, and close the lane (lock held).

        Every entry point other than the fast lane calls this first, so the wire time, the
        simulated time and the counters are those of the event-per-frame engine.
        """
        ends = self._ready_ends
        if not ends:
            return
        ready = self._ready
        self._ready = []
        left = 0
        while ready:  # take the prepared messages nobody popped, from the far end (another thread
            try:  # may be popping the next one: what it gets is still the next in wire order)
                ready.pop(0)
            except IndexError:
                break
            left += 1
        k = len(ends) - left
        lane_rows = self._lane_rows
        if lane_rows is not None:  # a fused tick's lane: no plan entries yet
            self._lane_rows = None
            if left:
                self._restore_lane_plan(lane_rows, k, len(ends))
        elif k:
            del self._plan[-k:]
        if k:
            end = ends[k - 1]
            self._now = self._cur_end = end
            self._wire_free = end + self._ifs_ns
            self._busy_ns += end + self._ifs_ns - self._ready_start  # back to back from _ready_start
            self._c_wire += k
            self._c_rx += k
            if self._ready_servo:  # the lane began with the servo's status frame
                self._servo_node.sent += 1
                self._daq.sent += k - 1
            else:
                self._daq.sent += k
            pending = self._per_id_pending  # folded into _per_id by _fold_per_id (stats)
            ids = self._ready_ids
            pending.append(ids if k == len(ids) else ids[:k])
            if len(pending) >= 4096:
                self._fold_per_id()
        self._ready_ends = []
        lane_host = self._lane_host
        if lane_host is not None:  # hisrig's frame sent into the lane (_lane_send) after frame `pos`
            self._lane_host = None
            pos, end_host, fid, data, brs, key, seq, dur, queued = lane_host
            if k > pos:  # a frame after it was received: it went out on the wire
                self._complete_lane_host(fid, data, end_host)
            else:  # still queued: it goes out next (the head of the plan)
                self._plan.append((key, seq, _Frame(fid, data, False, self._host, queued, False, brs, False, key, dur)))

    def _restore_lane_plan(self, lane_rows: tuple[Any, ...], k: int, n: int) -> None:
        """Append the plan entries of frames ``k..n-1`` of a fused tick's lane (``_lane_rows``:
        the kernel's rows, the DAQ sequence number before them, the leading status frame's entry
        or None), in reverse wire order: the plan of the event-per-frame engine (lock held)."""
        rows, seq0, lead = lane_rows
        off = 1 if lead is not None else 0
        plan = self._plan
        slots = self._daq_lane_slots
        npb = self._ns_per_bit
        for i in range(n - 1, k - 1, -1):
            r = i - off
            if r < 0:
                plan.append(lead)
                continue
            f, word, bits = rows[r]
            frame, dlc, _fid, key, _ext = slots[f]
            frame.data = word.to_bytes(dlc, "little")
            frame.dur = bits * npb
            plan.append((key, seq0 + 1 + r, frame))

    def _lane_next_key(self, k: int) -> int:
        """Arbitration key of frame ``k`` of the open lane."""
        lane_rows = self._lane_rows
        if lane_rows is None:
            return int(self._plan[len(self._ready_ends) - 1 - k][0])
        rows, _seq0, lead = lane_rows
        if lead is not None:
            if k == 0:
                return int(lead[0])
            k -= 1
        return int(self._daq_lane_slots[rows[k][0]][3])

    def _fold_per_id(self) -> None:
        """Add the frames the fast lane handed out to the per-id counters."""
        per_id = self._per_id
        for fid, count in Counter(itertools.chain.from_iterable(self._per_id_pending)).items():
            per_id[fid] = per_id.get(fid, 0) + count
        self._per_id_pending.clear()

    def _materialize(self, limit: int) -> bool:
        """Open recv's fast lane (lock held, lane closed): build the received message of every sensor
        frame at the head of the plan that completes before the next timed event.

        These frames go out back to back from ``max(wire free, now)`` with nothing that could stop
        them (``_plain``); their end times, hence the timestamps, are known now.  recv then hands
        them out one by one (while its timeout covers the wait, ``_ready_gap``) and
        :meth:`_settle` accounts for them.  False when the first one does not qualify or would
        not arrive by ``limit`` [ns] (the end of this ``recv`` call's timeout).
        """
        plan = self._plan
        daq = self._daq
        events = self._events
        t_event = events[0][0] if events else _INF
        now = self._now
        wire_free = self._wire_free
        start = wire_free if wire_free > now else now  # noqa: FURB136 (hot path: no call)
        ifs = self._ifs_ns
        t0 = self._start_time
        channel = self._channel
        msgs: list[can.Message] = []
        ends: list[int] = []
        ids: list[int] = []
        first = start
        gap = 0
        prev = now
        for i in range(len(plan) - 1, -1, -1):
            frame = plan[i][2]
            dur = frame.dur
            if frame.node is not daq or dur < 0:
                break
            end = start + dur - ifs
            if end >= t_event:
                break
            m = frame.msg
            if m is None:
                m = frame.msg = _message(
                    t0 + end * 1e-9, frame.frame_id, frame.ext, frame.data, channel, True, frame.fd, frame.brs
                )
            else:
                m.timestamp = t0 + end * 1e-9  # _seconds(end), inlined
            ends.append(end)
            ids.append(frame.frame_id)
            if end - prev > gap:  # noqa: PLR1730 (hot path: no call)
                gap = end - prev
            prev = end
            msgs.append(m)
            start += dur
        if not msgs or ends[0] > limit:
            return False
        self._open_lane(msgs, ends, ids, 0, first, gap)
        return True

    def _open_lane(
        self, msgs: list[can.Message], ends: list[int], ids: list[int], servo: int, first: int, gap: int
    ) -> None:
        """Publish recv's fast lane (lock held): the received messages ``msgs``, their end times
        [ns] and identifiers in wire order, ``servo`` 1 when the first is the servo's status
        frame, the start of the first on the wire and the longest wait for one of them [ns]."""
        msgs.reverse()
        self._ready_ends = ends
        self._ready_ids = ids
        self._ready_servo = servo
        self._ready_start = first
        self._ready_gap = gap
        self._lane_timeout = _UNCHECKED
        self._ready = msgs  # published last: recv's fast lane reads it without the lock

    def _span_of(self, timeout: float | None) -> int:
        """A recv timeout as simulated nanoseconds (None: ``max_block_s``), the last one memoised."""
        if timeout is None:
            return self._max_block_ns
        if timeout == self._span_timeout:
            return self._span_ns
        span = self._span_ns = max(0, round(timeout * _NS))
        self._span_timeout = timeout
        return span

    def _recv_planned(self, timeout: float | None) -> can.Message | None:
        """Virtual-time ``recv`` with an empty receive queue (lock held): planned frames first."""
        rx = self._rx
        span = self._span_of(timeout)
        limit = self._now + span
        daq = self._daq
        if self._plan_ok and not self._plan and self._cur is None:
            # the steady state: a DAQ tick on an idle bus (the first turn of _run, inlined)
            q0, q1, q2 = self._queues
            events = self._events
            head = events[0]
            if head[1] == _EV_DAQ and head[0] <= limit and not (q0 or q1 or q2):
                heapq.heappop(events)
                t = head[0]
                self._now = t
                if events and events[0][1] == _EV_STATUS and events[0][0] == t:
                    # the servo's status frame is due at the same instant (every 10 ms): its tick
                    # first, so that the DAQ frames need no event-per-frame engine after it.  The
                    # frames are those of the heap order (DAQ tick, then status tick): both read
                    # the one sample at t, and the status frame wins the arbitration either way.
                    heapq.heappop(events)
                    self._status_tick(t)
                if self._daq_tick(t, limit):
                    return self._ready.pop()  # the first of the prepared frames; the fast lane has the rest
                if q0 or q1 or q2:
                    self._make_plan()
                plan = self._plan
                if plan and self._plain and plan[-1][2].node is daq and self._materialize(limit):
                    return self._ready.pop()
        while True:
            plan = self._plan
            if plan:
                frame = plan[-1][2]
                node = frame.node
                if self._plain and node is daq and self._materialize(limit):
                    return self._ready.pop()  # the first of the prepared frames; the fast lane has the rest
                if node is self._host and self._plain and not self._receive_own and frame.dur >= 0:
                    # hisrig's own frame (the 2 ms ACT_CMD heartbeat) goes out next and reaches no
                    # receive queue: _deliver_planned + _finish, inlined
                    now = self._now
                    wire_free = self._wire_free
                    start = wire_free if wire_free > now else now  # noqa: FURB136 (hot path: no call)
                    dur = frame.dur
                    end = start + dur - self._ifs_ns
                    events = self._events
                    if end <= limit and (not events or end < events[0][0]):
                        plan.pop()
                        self._wire_free = start + dur
                        self._busy_ns += dur
                        self._cur_end = end
                        self._now = end
                        self._c_wire += 1
                        node.sent += 1
                        fid = frame.frame_id
                        per_id = self._per_id
                        per_id[fid] = per_id.get(fid, 0) + 1
                        if fid == self._cmd_id and not frame.ext:
                            self._servo_command(frame.data, end)
                        self._host_log.append((fid, frame.data))
                        continue
                if (
                    node is daq
                    and frame.frame_id != self._cmd_id
                    and self._hw_filters is None
                    and not self._any_drop
                    and not self._bus_off
                ):  # a sensor frame that nothing can stop: _deliver_planned + _finish, inlined
                    now = self._now
                    wire_free = self._wire_free
                    start = wire_free if wire_free > now else now  # noqa: FURB136 (hot path: no call)
                    dur = frame.dur
                    end = start + dur - self._ifs_ns
                    if dur >= 0 and end <= limit and end < self._events[0][0]:
                        plan.pop()
                        self._wire_free = start + dur
                        self._busy_ns += dur
                        self._cur_end = end
                        self._now = end
                        self._c_wire += 1
                        self._c_rx += 1
                        daq.sent += 1
                        fid = frame.frame_id
                        per_id = self._per_id
                        per_id[fid] = per_id.get(fid, 0) + 1
                        return _message(
                            self._start_time + _seconds(end), fid, frame.ext, frame.data, self._channel,
                            True, frame.fd, frame.brs,
                        )  # fmt: skip
                if self._deliver_planned(limit):
                    if rx:
                        return rx.popleft()
                    continue
            self._run(limit, stop_on_rx=True, stop_on_plan=True)
            if rx:
                return rx.popleft()
            if not self._plan:
                break
        self._now = max(self._now, limit)
        if timeout is None:
            raise DriverTimeoutError(
                f"no frame reached hisrig in {span / _NS:.0f} s of simulated time (faults: {self._faults})"
            )
        return None

    def _lane_send(self, msg: can.Message, fid: int) -> bool:
        """:meth:`send` while recv's fast lane is open (lock held), for a classic standard frame.

        When the frame wins the next arbitration against every frame of the lane not yet
        received and the delayed lane still ends before the next timed event, it goes out
        between the last frame received and the next one: the remaining frames are delayed by
        its wire time and :meth:`_settle` completes it (the servo command at its end) once a
        frame after it has been received.  The frames, timestamps and counters are those of the
        event-per-frame engine (``tests/drivers/test_simbus_fast.py``).  False (nothing changed
        that :meth:`_settle` would not account for) when the general engine must decide.
        """
        host = self._host
        if self._receive_own or host.capacity < 1:
            return False
        ends = self._ready_ends
        n = len(ends)
        left = len(self._ready)
        if not left or len(self._plan) != (0 if self._lane_rows is not None else n):
            return False  # all received, or frames queued beyond the lane
        key = self._host_key(fid, False, False)
        k = n - left  # the frames received so far; the next one's key (keys rise along the lane)
        lane_rows = self._lane_rows
        if lane_rows is not None and lane_rows[2] is None:  # a fused tick's lane without status frame
            next_key = self._daq_lane_slots[lane_rows[0][k][0]][3]
        else:
            next_key = self._lane_next_key(k)
        if key >= next_key:
            return False
        payload = msg.data
        data = bytes(payload if len(payload) == msg.dlc else payload[: msg.dlc])
        dur = self._host_wire_ns(fid, False, data, key)
        events = self._events
        if events and ends[-1] + dur >= events[0][0]:
            return False
        ready = self._ready
        self._ready = []  # closed: a concurrent recv now waits for the lock
        taken = []
        while ready:  # what nobody popped, from the far end (as _settle takes it)
            try:
                taken.append(ready.pop(0))
            except IndexError:
                break
        left = len(taken)
        if not left:  # a concurrent reader took the rest meanwhile: _settle accounts for the lane
            return False
        k = n - left
        ifs = self._ifs_ns
        start = ends[k - 1] + ifs if k else self._ready_start
        t0 = self._start_time
        prev = ends[k - 1] if k else self._now
        gap = 0
        j = k
        for m in reversed(taken):  # taken is in reverse wire order
            e = ends[j] + dur
            ends[j] = e
            m.timestamp = t0 + e * 1e-9  # _seconds(e), inlined as in _materialize
            if e - prev > gap:  # noqa: PLR1730 (hot path: no call)
                gap = e - prev
            prev = e
            j += 1
        host.seq += 1
        # its _Frame and plan entry only if it is still queued when the lane closes (_settle)
        self._lane_host = (k, start + dur - ifs, fid, data, msg.bitrate_switch, key, host.seq, dur, self._now)
        self._ready_gap = gap
        self._lane_timeout = _UNCHECKED
        self._ready = taken  # published last
        return True

    def _complete_lane_host(self, fid: int, data: bytes, t: int) -> None:
        """hisrig's frame (standard id ``fid``, payload ``data``) sent into recv's fast lane went
        out, ending at ``t`` [ns] (lock held): :meth:`_finish`'s bookkeeping, with the bus clock
        at ``t`` for the servo command."""
        self._c_wire += 1
        self._host.sent += 1
        per_id = self._per_id
        per_id[fid] = per_id.get(fid, 0) + 1
        if fid == self._cmd_id:
            now = self._now
            self._now = t
            try:
                self._servo_command(data, t)
            finally:
                self._now = now
        self._host_log.append((fid, data))

    def _build_kernel(self) -> tuple[Any, ...] | None:
        """Tables of the numba DAQ-tick kernel (:mod:`hisrig.drivers._wire_kernel`), or None.

        None (the Python encoders are used) when numba is missing or a sensor frame is not made
        of little-endian integer signals only, or when frames are extended (kept simple).
        """
        if not all(p.codec.compiled for p in self._periodic):
            return None
        try:
            from hisrig.drivers import _wire_kernel as wk
        except ImportError:  # pragma: no cover - numba is part of the [rig] extra
            return None
        names: list[str] = list(self._sim_signals)
        sig_i: list[list[int]] = []
        sig_f: list[list[float]] = []
        frame_i: list[list[int]] = []
        for f, p in enumerate(self._periodic):
            first = len(sig_i)
            for sig in p.codec.layout.signals:
                name = sig.name
                lo, hi = sig.raw_bounds
                if name == ALIVE:
                    src = wk.F_ALIVE_SLOT
                elif name in names:
                    src = names.index(name)
                elif self._sim_values is not None:
                    src = -1  # not a sensor signal: encodes as 0
                else:
                    names.append(name)
                    src = len(names) - 1
                sig_i.append([src, sig.start, sig.length, f])
                sig_f.append([sig.scale, sig.offset, float(lo), float(hi)])
            dlc = p.dlc
            stuffable = (54 if p.ext else 34) + 8 * dlc
            _, _, crc, packed = _classic_header(p.frame_id, p.ext, False, dlc)
            fixed = stuffable + TRAILER_BITS
            if self._stuffing == "worst":
                fixed += (stuffable - 1) // 4
            exact = self._stuffing == "exact"
            frame_i.append([p.every, first, len(sig_i), dlc, crc, packed >> 8, packed & 0xFF, fixed, int(exact)])
        n = len(self._periodic)
        fbuf, ibuf, views = wk.pack_tables(
            len(names),
            np.array(sig_i, dtype=np.int64).reshape(-1, wk.I_COLUMNS),
            np.array(sig_f, dtype=np.float64).reshape(-1, 4),
            np.array(frame_i, dtype=np.int64).reshape(-1, 9),
            self._daq_alive,
            _wire_table(),
        )
        vals, *packed_tables = views
        self._daq_alive = packed_tables[3]  # the same memory for both kernels and the Python encoders
        out = np.zeros((n, 3), dtype=np.uint64)
        tables = (*packed_tables, out)
        if self._sim_values is not None and len(names) == len(self._values):
            vals[:] = self._values
            self._values = vals  # the simulator samples straight into the packed kernel's input
            self._kernel_packed = (wk.daq_tick_packed, fbuf, ibuf, out)
        return (wk.daq_tick, tuple(names), tables)

    def _daq_tick(self, t: int, lane_limit: int = -1) -> bool:
        """The DAQ node's tick at ``t`` [ns]: sample, encode and queue the due sensor frames.

        The kernel encodes them (the reference engine's Python encoders when it is missing, a
        frame id is silenced or a value is infinite).  ``lane_limit`` >= 0 (recv's inlined tick
        on an idle bus, nothing else to do before the frames go out): also open recv's fast lane
        for the frames that arrive by then, as :meth:`_materialize` would; returns True when it did.
        """
        tick = self._tick
        self._tick = tick + 1
        self._event_seq += 1  # _push_event, inlined
        heapq.heappush(self._events, (t + self._tick_ns, _EV_DAQ, self._event_seq, 0))
        daq = self._daq
        if daq.silent:
            return False
        silent = self._silent_ids
        if self._kernel is not None and not silent:
            kernel, names, tables = self._kernel
            sim_values = self._sim_values
            if sim_values is not None:
                if t != self._readings_ns:  # _sample, inlined
                    advance_read = self._sim_advance_read
                    if advance_read is not None:  # advance + sample in one compiled call
                        try:
                            advance_read(t * 1e-9, self._values)
                        except ValueError:  # the simulator is ahead of t (not reached: events run in order)
                            self._sample(t)
                    else:
                        sim = self._sim
                        ts = t * 1e-9  # _seconds(t), inlined
                        if sim.t < ts:
                            sim.advance(ts)
                        sim_values(self._values)
                    self._readings = None
                    self._readings_ns = t
                packed = self._kernel_packed
                if packed is not None:
                    n = packed[0](packed[1], tick, packed[2], packed[3])
                else:
                    n = kernel(self._values, tick, *tables)
            else:
                get = self._readings_at(t).get
                n = kernel(np.array(list(map(get, names, _ZEROS)), dtype=np.float64), tick, *tables)
            if n >= 0:
                rows = tables[-1][:n].tolist()
                npb = self._ns_per_bit
                q = daq.queue
                servo_q = self._servo_node.queue
                if (
                    npb
                    and self._plan_ok
                    and self._cur is None
                    and not (q or self._plan or self._host.queue)
                    and n <= daq.capacity
                    and (not servo_q or (len(servo_q) == 1 and servo_q[0][0] < self._daq_min_key))
                ):  # idle wire and empty queues: the frames go straight into the plan, in key order
                    # Each sensor frame's _Frame object is reused: with empty queues, an idle wire
                    # and no retransmission, nothing refers to the previous tick's frames any more.
                    # A servo status frame queued at this instant (its tick, just before) goes first.
                    slots = self._daq_slots
                    dlcs = self._daq_dlcs
                    seq = daq.seq
                    plan = []
                    lead = servo_q.pop() if servo_q else None
                    if lead is not None and lead[2].dur < 0:
                        self._frame_ns(lead[2])
                    if lane_limit >= 0 and self._plain and self._daq_keys_sorted:
                        # _materialize, fused: the rows are in wire order, back to back from here
                        t_event = self._events[0][0]
                        wire_free = self._wire_free
                        first = start = wire_free if wire_free > t else t  # noqa: FURB136 (hot path: no call)
                        ifs = self._ifs_ns
                        t0 = self._start_time
                        channel = self._channel
                        lane_slots = self._daq_lane_slots
                        msgs: list[can.Message] = []
                        ends: list[int] = []
                        ids: list[int] = []
                        prev = t
                        lane = True
                        lane_servo = 0
                        seq0 = seq
                        if lead is not None:  # the status frame, received like the sensor frames
                            frame = lead[2]
                            dur = frame.dur
                            end = start + dur - ifs
                            if end < t_event:
                                m = frame.msg = _message(
                                    t0 + end * 1e-9, frame.frame_id, frame.ext, frame.data, channel, True,
                                    False, False,
                                )  # fmt: skip
                                ends.append(end)
                                ids.append(frame.frame_id)
                                msgs.append(m)
                                start += dur
                                lane_servo = 1
                            else:
                                lane = False
                                plan.append(lead)
                        # The lane's frames get their plan entries only if the lane closes before
                        # they are all received (_settle, from _lane_rows); the others now.
                        for f, word, bits in rows:
                            frame, dlc, fid, key, ext = lane_slots[f]
                            data = word.to_bytes(dlc, "little")
                            dur = bits * npb
                            seq += 1
                            if lane:
                                end = start + dur - ifs
                                if end < t_event:
                                    m = frame.msg = _message(
                                        t0 + end * 1e-9, fid, ext, data, channel, True, False, False
                                    )
                                    ends.append(end)
                                    ids.append(fid)
                                    msgs.append(m)
                                    start += dur
                                    continue
                                lane = False
                            frame.data = data
                            frame.dur = dur
                            frame.msg = None
                            plan.append((key, seq, frame))
                        daq.seq = seq
                        plan.reverse()
                        self._plan = plan
                        lane_rows = (rows, seq0, lead if lane_servo else None)
                        if msgs and ends[0] <= lane_limit:
                            # back to back: after the first, no wait is longer than the longest frame
                            wait = ends[0] - prev
                            self._lane_rows = lane_rows
                            gap = wait if wait > self._daq_max_dur else self._daq_max_dur  # noqa: FURB136
                            self._open_lane(msgs, ends, ids, lane_servo, first, gap)
                            return True
                        self._restore_lane_plan(lane_rows, 0, len(ends))
                        return False
                    if lead is not None:
                        plan.append(lead)
                    for f, word, bits in rows:
                        frame = slots[f]
                        frame.data = word.to_bytes(dlcs[f], "little")
                        frame.dur = bits * npb
                        frame.msg = None
                        seq += 1
                        plan.append((frame.key, seq, frame))
                    daq.seq = seq
                    if self._daq_keys_sorted:
                        plan.reverse()
                    else:  # pragma: no cover - DBCs whose id order is not the arbitration order
                        plan.sort(reverse=True)
                    self._plan = plan
                    return False
                periodic = self._periodic
                for f, word, bits in rows:
                    p = periodic[f]
                    frame = _Frame(
                        p.frame_id, word.to_bytes(p.dlc, "little"), p.ext, daq, t,
                        False, False, False, p.key, bits * npb if npb else bits_to_ns(bits, self._bitrate),
                    )  # fmt: skip
                    if len(q) < daq.capacity:
                        daq.seq += 1
                        heapq.heappush(q, (frame.key, daq.seq, frame))
                    else:
                        daq.push(frame)
                return False
            # an infinite value: the Python encoders raise the error
        self._encode_daq(t, tick)
        return False
