"""The reference event engine of the simulated bus: timed events, node queues, arbitration, the wire.

:class:`EventEngine` is the whole simulated bus without its fast paths: one heap of timed events
(DAQ ticks, ACT_STATUS ticks, servo deadlines, fault switches), a bounded priority queue per node
(:class:`_Node`: the DAQ node, the servo node, hisrig), and one frame at a time on the wire, each
taking its ISO 11898 bit time (:mod:`hisrig.drivers.bus_timing`).  When the wire is free the
queued frames arbitrate and the lowest identifier wins.

While the wire is idle and nothing can be retransmitted, the queued frames are taken out of the
node queues in the order they would win arbitration (the *plan*, :meth:`EventEngine._make_plan`)
and sent back to back while no timed event comes first; ``fast_paths=False`` of
:class:`~hisrig.drivers.simbus.SimulatedRigBus` turns the plan off, and every frame then goes
through :meth:`EventEngine._run`'s event loop.  The fast paths built on top
(:mod:`hisrig.drivers.simbus.lanes`) give the frames, timestamps and counters of this engine.
"""

from __future__ import annotations

import functools
import heapq
import logging
import random
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, cast

import can
import numpy as np

from hisrig.drivers._message import FAST_MESSAGE as _FAST_MESSAGE
from hisrig.drivers._message import error_message as _error_message
from hisrig.drivers._message import message as _message
from hisrig.drivers._message import remote_message as _remote_message
from hisrig.drivers.bus_timing import (
    _CRC15_TABLE,
    _STUFF_TABLES,
    ERROR_FRAME_BITS,
    TRAILER_BITS,
    Stuffing,
    _classic_header,
    bits_to_ns,
    classic_frame_bits,
    frame_bits,
    frame_duration_ns,
)
from hisrig.drivers.servo import ServoConfig, ServoController
from hisrig.drivers.simbus.faults import FaultSpec
from hisrig.drivers.simbus.pacing import Pacer
from hisrig.drivers.simbus.rig import SignalSource, _advance_read_api, _sample_vector_api
from hisrig.errors import DriverInitializationError, DriverTimeoutError
from hisrig.io.dbc import DbcLayout, MessageCodec, MessageLayout
from hisrig.model.params import RigParams
from hisrig.units import ns_to_s

__all__ = ["EventEngine"]

log = logging.getLogger(__name__)

COMMAND_MESSAGE = "ACT_CMD"
STATUS_MESSAGE = "ACT_STATUS"
ALIVE = "alive_counter"
_INF = 1 << 62
_NS = 1_000_000_000

# event kinds (ordering among events at the same time: lower first)
_EV_FAULT = 0
_EV_SERVO = 1
_EV_DAQ = 2
_EV_STATUS = 3

_seconds = cast(Callable[[int], float], ns_to_s)  # int ns -> float s (hisrig.units)


def _cycle_ns(layout: MessageLayout) -> int | None:
    """The message's ``GenMsgCycleTime`` [ns], None when it is not periodic."""
    cycle = layout.cycle_time_s
    if cycle is None or cycle <= 0:
        return None
    return round(cycle * _NS)


def _priority(frame_id: int, ext: bool, remote: bool = False) -> int:
    """Arbitration key (lower wins): base id, then IDE (standard wins), extension, then RTR."""
    if ext:
        return ((frame_id >> 18) << 20) | (1 << 19) | ((frame_id & 0x3FFFF) << 1) | remote
    return (frame_id << 20) | remote


class _Frame:
    __slots__ = ("brs", "data", "dur", "ext", "fd", "frame_id", "key", "msg", "node", "queued_ns", "remote")

    def __init__(
        self,
        frame_id: int,
        data: bytes,
        ext: bool,
        node: _Node,
        queued_ns: int,
        fd: bool = False,
        brs: bool = False,
        remote: bool = False,
        key: int | None = None,
        dur: int = -1,
    ) -> None:
        self.dur = dur  # wire time [ns] without errors, intermission included (-1: not computed yet)
        self.frame_id = frame_id
        self.data = data
        self.ext = ext
        self.fd = fd
        self.brs = brs
        self.remote = remote
        self.node = node
        self.queued_ns = queued_ns
        self.key = _priority(frame_id, ext, remote) if key is None else key
        self.msg: can.Message | None = None  # the received message, once built (see _materialize)


class _Node:
    """A CAN node with a bounded, priority-ordered transmit queue."""

    __slots__ = ("capacity", "dropped", "name", "queue", "sent", "seq", "silent")

    def __init__(self, name: str, capacity: int) -> None:
        self.name = name
        self.capacity = capacity
        self.queue: list[tuple[int, int, _Frame]] = []
        self.seq = 0
        self.dropped = 0
        self.sent = 0
        self.silent = False

    def push(self, frame: _Frame, *, evict: bool = True) -> bool:
        """Queue a frame; when full, the lowest-priority frame (new or queued) is dropped."""
        q = self.queue
        self.seq += 1
        if len(q) >= self.capacity:
            self.dropped += 1
            if not evict:
                return False
            worst = max(range(len(q)), key=lambda i: (q[i][0], q[i][1]))
            if q[worst][0] <= frame.key:
                return False
            q[worst] = (frame.key, self.seq, frame)
            heapq.heapify(q)
            return True
        heapq.heappush(q, (frame.key, self.seq, frame))
        return True


@dataclass(frozen=True, slots=True)
class _Periodic:
    codec: MessageCodec
    every: int  # ticks
    key: int  # arbitration priority
    frame_id: int
    ext: bool
    dlc: int


class _SimAtBusTime:
    """The simulator as the servo node drives it: advanced to the bus's current time before a change.

    With :class:`hisrig.sim.RigSimulator` (whose trajectory does not depend on how ``advance`` is
    split) a command that changes nothing (a repeated disable, a rejected setpoint) then costs no
    integrator call; a command that changes the pad target or the loop still acts at its arrival.
    """

    __slots__ = ("_bus",)

    def __init__(self, bus: EventEngine) -> None:
        self._bus = bus

    def set_pad_target(self, left: float | None = None, right: float | None = None) -> None:
        bus = self._bus
        bus._advance_sim(bus._now)
        bus._sim.set_pad_target(left=left, right=right)

    def set_actuator_enabled(self, enabled: bool) -> None:
        bus = self._bus
        bus._advance_sim(bus._now)
        bus._sim.set_actuator_enabled(enabled)


class EventEngine:
    """The simulated rig's CAN bus as timed events (module docstring); hisrig's side is the
    python-can facade :class:`~hisrig.drivers.simbus.SimulatedRigBus`.

    Parameters
    ----------
    rig : RigParams
        The resolved rig.
    dbc : DbcLayout
        Its CAN database (needs ``ACT_CMD``, ``ACT_STATUS`` and periodic sensor frames).
    simulator : SignalSource
        The simulated rig.
    faults : FaultSpec
        Injected faults.
    pacer : Pacer or None
        The wall clock of a paced bus; None for virtual time.
    fast_paths : bool
        False: no plan (every frame through the event loop) and the pure-Python stuff-bit count.
    Others
        As the keyword arguments of :class:`~hisrig.drivers.simbus.SimulatedRigBus`.
    """

    _hw_filters: can.typechecking.CanFilters | None = None

    def __init__(
        self,
        rig: RigParams,
        dbc: DbcLayout,
        simulator: SignalSource,
        *,
        channel: Any,
        seed: int,
        bitrate: int,
        data_bitrate: int,
        fd: bool,
        faults: FaultSpec,
        sensor_rate_hz: float,
        start_time: float,
        stuffing: Stuffing,
        tx_queue_size: int,
        rx_queue_size: int,
        receive_own_messages: bool,
        servo: Mapping[str, Any] | None,
        max_block_ns: int,
        pacer: Pacer | None,
        fast_paths: bool,
    ) -> None:
        self._rig = rig
        self._bitrate = bitrate
        self._data_bitrate = data_bitrate
        self._fd = fd
        self._stuffing: Stuffing = stuffing
        self._faults = faults
        self._rng = random.Random(f"hisrig-simbus-faults-{seed}")
        self._start_time = float(start_time)
        self._pacer = pacer
        self._speed: float | None = None if pacer is None else pacer.speed
        self._channel = channel
        self._receive_own = receive_own_messages
        self._max_block_ns = max_block_ns

        # the database
        self._dbc = dbc
        try:
            self._cmd_codec = dbc.codec(dbc.by_name(COMMAND_MESSAGE))
            self._status_codec = dbc.codec(dbc.by_name(STATUS_MESSAGE))
        except KeyError as err:
            raise DriverInitializationError(f"the rig's DBC lacks {err}: it needs ACT_CMD and ACT_STATUS") from err
        self._cmd_tuple = self._cmd_codec.tuple_decoder(("actuator_setpoint", "enable", ALIVE))
        sensor_msgs = [
            m for m in dbc.messages.values() if m.name not in (COMMAND_MESSAGE, STATUS_MESSAGE) and _cycle_ns(m)
        ]
        if not sensor_msgs:
            raise DriverInitializationError("the rig's DBC defines no periodic sensor frame")
        fastest = min(_cycle_ns(m) or _INF for m in sensor_msgs)
        self._tick_ns = round(_NS / sensor_rate_hz)
        if self._tick_ns < 1000:
            raise ValueError(f"{sensor_rate_hz=}: at most 1 MHz")
        self._periodic = tuple(
            _Periodic(
                dbc.codec(m),
                1 if (_cycle_ns(m) or fastest) <= fastest else max(1, round((_cycle_ns(m) or 0) / self._tick_ns)),
                _priority(m.frame_id, m.extended),
                m.frame_id,
                m.extended,
                m.length,
            )
            for m in sorted(sensor_msgs, key=lambda m: m.frame_id)
        )
        self._cmd_id = self._cmd_codec.layout.frame_id
        self._status_period_ns = _cycle_ns(self._status_codec.layout) or 10_000_000
        self._alive: dict[int, int] = {}
        self._daq_alive = np.full(len(self._periodic), -1, dtype=np.int64)  # per periodic frame

        # nodes, queues, wire
        self._daq = _Node("daq", tx_queue_size)
        self._servo_node = _Node("servo", tx_queue_size)
        self._host = _Node("host", tx_queue_size)
        self._nodes = (self._daq, self._servo_node, self._host)
        self._queues = (self._daq.queue, self._servo_node.queue, self._host.queue)
        self._classic_bits = classic_frame_bits
        self._stuff_kernel = _stuff_kernel() if stuffing == "exact" and fast_paths else None
        self._headers: dict[tuple[int, bool, int], tuple[int, int]] = {}  # (id, ext, dlc) -> CRC, stuff state
        self._host_durations: dict[tuple[int, bool, bytes], int] = {}  # (id, ext, data) -> wire time [ns]
        self._host_keys: dict[tuple[int, bool, bool], int] = {}  # (id, ext, remote) -> arbitration key
        self._rx: deque[can.Message] = deque()
        self._rx_capacity = rx_queue_size
        self._events: list[tuple[int, int, int, int]] = []
        self._event_seq = 0
        self._now = 0
        self._cur: _Frame | None = None
        self._cur_start = 0
        self._cur_end = 0
        self._cur_error = False
        self._wire_free = 0
        self._busy_ns = 0
        self._tick = 0
        self._bus_off = False
        self._silent_ids: set[int] = set()
        self._c_wire = self._c_rx = self._c_overflow = self._c_drop = 0
        self._c_error = self._c_bus_off = self._c_tx_rejected = 0
        self._ns_per_bit = _NS // self._bitrate if _NS % self._bitrate == 0 else 0
        self._ifs_ns = bits_to_ns(3, self._bitrate)
        self._error_ns = bits_to_ns(ERROR_FRAME_BITS, self._bitrate)
        self._p_error = self._faults.error
        self._any_drop = bool(self._faults.drop or self._faults.drop_ids)
        self._per_id: dict[int, int] = {}
        # the plan (see _make_plan): queued frames in wire order, last first
        self._plan: list[tuple[int, int, _Frame]] = []
        self._plan_ok = fast_paths and self._p_error == 0.0 and self._speed is None
        self._cmd_is_sensor = self._cmd_id in (p.frame_id for p in self._periodic)
        self._update_plain()
        self._host_log: deque[tuple[int, bytes]] = deque(maxlen=1024)

        # the simulated rig
        self._sim = simulator
        self._readings: dict[str, float] | None = {}
        self._readings_ns = -1
        self._sim_values, self._sim_signals = _sample_vector_api(simulator)
        self._sim_advance_read = _advance_read_api(simulator) if self._sim_values is not None else None
        self._values = np.zeros(len(self._sim_signals))  # the sample vector (when _sim_values)
        signals = self._sim_signals
        self._position_index = signals.index("actuator_position") if "actuator_position" in signals else -1
        # A RigSimulator integrates the same steps however its advance() calls are split, so the
        # servo node advances it to a command's arrival only when the command changes it.
        self._lazy_servo = self._sim_values is not None
        self._servo = ServoController(
            _SimAtBusTime(self) if self._lazy_servo else simulator,
            ServoConfig.from_mapping(self._rig.simulator, **dict(servo or {})),
            self._actuator_position,
        )
        self._servo_deadline: int | None = None

        # schedule
        self._push_event(0, _EV_DAQ, 0)
        self._push_event(0, _EV_STATUS, 0)
        for t_ns, index in self._faults.script():
            self._push_event(t_ns, _EV_FAULT, index)

    # ------------------------------------------------------------------ hooks of the fast paths
    def _settle(self) -> None:
        """Account for what a fast path handed out (lock held); the reference engine has none."""

    def _update_plain(self) -> None:
        """``_plain``: a planned sensor frame reaches hisrig unconditionally (recv's fast path)."""
        self._plain = (
            _FAST_MESSAGE
            and not self._cmd_is_sensor
            and self._hw_filters is None
            and not self._any_drop
            and not self._bus_off
        )

    # ------------------------------------------------------------------ events and the wire
    def _push_event(self, t_ns: int, kind: int, arg: int) -> None:
        self._event_seq += 1
        heapq.heappush(self._events, (t_ns, kind, self._event_seq, arg))

    def _next_time(self) -> int:
        if self._cur is not None:
            tw = self._cur_end
        elif self._daq.queue or self._servo_node.queue or self._host.queue:
            tw = max(self._now, self._wire_free)
        else:
            tw = _INF
        tp = self._events[0][0] if self._events else _INF
        return min(tw, tp)

    def _make_plan(self) -> None:
        """Take the queued frames out of the node queues, in the order they will win arbitration.

        Called only while the wire is idle and no frame can be retransmitted (no ``error`` fault).
        Until a frame is queued again (which calls :meth:`_unplan` first), the frames go out in
        this order back to back, so :meth:`_deliver_planned` sends them one by one without
        arbitration; it hands over to the general engine (:meth:`_unplan`) as soon as a timed
        event comes first.  The order is that of :meth:`_arbitrate` (lowest key; on equal keys
        the DAQ before the servo before hisrig; within a node first queued first).
        """
        q0, q1, q2 = self._queues
        if q1 or q2:
            merged = [(k, 0, s, f) for k, s, f in q0]
            merged += [(k, 1, s, f) for k, s, f in q1]
            merged += [(k, 2, s, f) for k, s, f in q2]
            merged.sort(reverse=True)
            self._plan = [(k, s, f) for k, _i, s, f in merged]
            q1.clear()
            q2.clear()
        else:
            q0.sort(reverse=True)
            self._plan = q0[:]
        q0.clear()

    def _unplan(self) -> None:
        """Put the planned frames back into their node queues (the general engine's state)."""
        self._settle()
        plan = self._plan
        if plan:
            for entry in plan:
                heapq.heappush(entry[2].node.queue, entry)
            plan.clear()

    def _deliver_planned(self, limit: int) -> bool:
        """Send the next planned frame if nothing else happens before it ends (else unplan)."""
        plan = self._plan
        frame = plan[-1][2]
        start = max(self._wire_free, self._now)
        dur = frame.dur
        if dur < 0:
            dur = self._frame_ns(frame)
        end = start + dur - self._ifs_ns
        events = self._events
        if end > limit or (events and events[0][0] <= end):
            self._unplan()
            return False
        plan.pop()
        self._wire_free = start + dur
        self._busy_ns += dur
        self._cur_end = end
        self._now = end
        self._finish(frame, end)
        return True

    def _run(self, limit: int, *, stop_on_rx: bool, stop_on_plan: bool = False) -> None:
        """Process the events up to ``limit`` [ns] in time order, or until a frame reaches us.

        ``stop_on_plan``: also return as soon as a plan (:meth:`_make_plan`) exists.
        """
        self._settle()
        events = self._events
        rx = self._rx
        q0, q1, q2 = self._queues
        heappop = heapq.heappop
        plan_ok = self._plan_ok
        while True:
            if self._plan and self._deliver_planned(limit):
                if stop_on_rx and rx:
                    return
                continue
            cur = self._cur
            if cur is not None:
                tw = self._cur_end
            elif q0 or q1 or q2:
                tw = self._wire_free
                tw = max(tw, self._now)
            else:
                tw = _INF
            tp = events[0][0] if events else _INF
            if tp <= tw:
                if tp > limit:
                    return
                t, kind, _seq, arg = heappop(events)
                self._now = t
                if kind == _EV_DAQ:
                    self._daq_tick(t)
                elif kind == _EV_STATUS:
                    self._status_tick(t)
                elif kind == _EV_SERVO:
                    self._servo.on_time(t)
                    self._arm_servo_deadline()
                else:
                    self._fault_event(arg)
            else:
                if tw > limit:
                    return
                self._now = tw
                if cur is not None:
                    self._finish(cur, tw)
                    if stop_on_rx and rx:
                        if plan_ok and (q0 or q1 or q2):
                            self._make_plan()
                        return
                else:
                    self._arbitrate(tw)
            if plan_ok and self._cur is None:
                if q0 or q1 or q2:
                    self._make_plan()
                if stop_on_plan and self._plan:
                    return

    def _arbitrate(self, t: int) -> None:
        q0, q1, q2 = self._queues
        q = q0
        if not q or (q1 and q1[0][0] < q[0][0]):
            q = q1
        if not q or (q2 and q2[0][0] < q[0][0]):
            q = q2
        frame = heapq.heappop(q)[2]
        error = self._p_error > 0.0 and self._rng.random() < self._p_error
        duration = frame.dur if frame.dur >= 0 else self._frame_ns(frame)
        if error:
            duration += self._error_ns
        self._cur = frame
        self._cur_error = error
        self._cur_end = t + duration - self._ifs_ns
        self._wire_free = t + duration
        self._busy_ns += duration

    def _frame_ns(self, frame: _Frame) -> int:
        """Wire time of ``frame`` without errors [ns] (intermission included); stored on it."""
        if frame.fd or frame.remote:
            bits = frame_bits(
                frame.frame_id,
                b"" if frame.remote else frame.data,
                is_extended_id=frame.ext,
                is_fd=frame.fd,
                bitrate_switch=frame.brs,
                is_remote_frame=frame.remote,
                dlc=len(frame.data) if frame.remote else None,
                stuffing=self._stuffing,
            )
            duration = frame_duration_ns(bits, self._bitrate, self._data_bitrate)
        else:
            data = frame.data
            n_data = len(data)
            kernel = self._stuff_kernel
            if kernel is not None and n_data <= 8:  # exact stuffing, compiled (same automaton)
                fid, ext = frame.frame_id, frame.ext
                headers = self._headers
                header = headers.get((fid, ext, n_data))
                if header is None:
                    if len(headers) >= 4096:
                        headers.clear()
                    _, _, crc, packed = _classic_header(fid, ext, False, n_data)
                    header = headers[fid, ext, n_data] = (crc, packed)
                word = int.from_bytes(data, "little")
                n = (54 if ext else 34) + 8 * n_data + TRAILER_BITS
                n += kernel(word & 0xFFFFFFFF, word >> 32, n_data, header[0], header[1], _wire_table())
            else:
                n = self._classic_bits(frame.frame_id, data, frame.ext, self._stuffing)
            duration = n * self._ns_per_bit if self._ns_per_bit else bits_to_ns(n, self._bitrate)
        frame.dur = duration
        return duration

    def _finish(self, frame: _Frame, t: int) -> None:
        self._cur = None
        if self._cur_error:
            self._c_error += 1
            # retransmission: the frame competes again, ahead of its own node's later frames
            heapq.heappush(frame.node.queue, (frame.key, -self._c_error, frame))
            if not self._bus_off:
                self._deliver_error(t)
            return
        self._c_wire += 1
        node = frame.node
        node.sent += 1
        fid = frame.frame_id
        per_id = self._per_id
        per_id[fid] = per_id.get(fid, 0) + 1
        if self._any_drop:
            p = self._faults.drop_ids.get(fid, self._faults.drop)
            if p and self._rng.random() < p:
                self._c_drop += 1
                return
        if fid == self._cmd_id and node is not self._servo_node and not frame.ext:
            self._servo_command(frame.data, t)
        if node is self._host:
            self._host_log.append((fid, frame.data))
            if not self._receive_own:
                return
        if self._bus_off:
            self._c_bus_off += 1
            return
        if self._hw_filters is not None and not _match(self._hw_filters, fid, frame.ext):
            return
        rx = self._rx
        if len(rx) >= self._rx_capacity:
            self._c_overflow += 1
            return
        self._c_rx += 1
        if frame.remote:
            rx.append(
                _remote_message(
                    self._start_time + _seconds(t), fid, frame.ext, len(frame.data), self._channel,
                    node is not self._host,
                )
            )  # fmt: skip
            return
        rx.append(
            _message(
                self._start_time + _seconds(t), fid, frame.ext, frame.data, self._channel,
                node is not self._host, frame.fd, frame.brs,
            )
        )  # fmt: skip

    def _deliver_error(self, t: int) -> None:
        if len(self._rx) >= self._rx_capacity:
            self._c_overflow += 1
            return
        self._rx.append(_error_message(self._start_time + _seconds(t), self._channel))

    def _recv_virtual(self, timeout: float | None, limit: int | None = None) -> can.Message | None:
        rx = self._rx
        span = self._max_block_ns if timeout is None else max(0, round(timeout * _NS))
        if limit is None:
            limit = self._now + span
        self._run(limit, stop_on_rx=True)
        if rx:
            return rx.popleft()
        self._now = max(self._now, limit)
        if timeout is None:
            raise DriverTimeoutError(
                f"no frame reached hisrig in {span / _NS:.0f} s of simulated time (faults: {self._faults})"
            )
        return None

    def _queue_host(self, fid: int, ext: bool, remote: bool, fd: bool, brs: bool, data: bytes) -> None:
        """Queue hisrig's frame at the current simulated time (lock held, fast path closed).

        Raises
        ------
        can.CanOperationError
            Bus-off, or hisrig's transmit queue is full.
        """
        if self._bus_off:
            self._c_bus_off += 1
            raise can.CanOperationError("bus-off: the controller cannot transmit")
        host = self._host
        key = self._host_key(fid, ext, remote)
        frame = _Frame(fid, data, ext, host, self._now, fd, brs, remote, key)
        if fd or remote:
            self._frame_ns(frame)
        else:
            frame.dur = self._host_wire_ns(fid, ext, data, key)
        plan = self._plan
        if plan:  # all node queues are empty: queue the frame in the plan, in wire order
            n_host = 0
            for entry in plan:
                if entry[2].node is host:
                    n_host += 1
            if n_host < host.capacity:
                host.seq += 1
                key = frame.key
                i = 0
                while i < len(plan) and plan[i][0] > key:  # the plan is in descending order
                    i += 1
                plan.insert(i, (key, host.seq, frame))  # after equal keys (DAQ, servo, older)
                return
            self._unplan()
        pushed = host.push(frame, evict=False)
        if self._plan_ok and self._cur is None:
            self._make_plan()  # the wire is idle: the frames (hisrig's included) in wire order
        if not pushed:
            self._c_tx_rejected += 1
            raise can.CanOperationError(f"transmit queue full ({self._host.capacity} frames): the bus is saturated")

    def _host_key(self, fid: int, ext: bool, remote: bool) -> int:
        """Arbitration key of hisrig's frame, memoised per ``(id, extended, remote)``."""
        keys = self._host_keys
        key = keys.get((fid, ext, remote))
        if key is None:
            if len(keys) >= 4096:
                keys.clear()
            key = keys[fid, ext, remote] = _priority(fid, ext, remote)
        return key

    def _host_wire_ns(self, fid: int, ext: bool, data: bytes, key: int) -> int:
        """Wire time [ns] of hisrig's classic data frame, memoised per payload (hosts repeat
        their frames: a held setpoint)."""
        durations = self._host_durations
        memo = (fid, ext, data)
        dur = durations.get(memo)
        if dur is None:
            if len(durations) >= 4096:
                durations.clear()
            dur = durations[memo] = self._frame_ns(_Frame(fid, data, ext, self._host, self._now, key=key))
        return dur

    def _catch_up(self) -> None:
        """Paced bus: run the simulation up to the time the wall clock asks for (lock held)."""
        assert self._pacer is not None
        target = self._pacer.target_ns(self._now)
        if target > self._now:
            self._run(target, stop_on_rx=False)
            self._now = max(self._now, target)

    # ------------------------------------------------------------------ the nodes
    def _readings_at(self, t: int) -> dict[str, float]:
        if t != self._readings_ns:
            self._sample(t)
        readings = self._readings
        if readings is None:  # sampled as a vector: the dict read_sensors() would have returned
            readings = self._readings = dict(zip(self._sim_signals, self._values.tolist(), strict=True))
        return readings

    def _sample(self, t: int) -> None:
        if self._sim_values is not None:
            advance_read = self._sim_advance_read
            if advance_read is not None and self._sim.t <= _seconds(t):
                advance_read(_seconds(t), self._values)  # the two calls below in one
            else:
                self._advance_sim(t)
                self._sim_values(self._values)
            self._readings = None
        else:
            self._advance_sim(t)
            self._readings = self._sim.read_sensors()
        self._readings_ns = t

    def _advance_sim(self, t: int) -> None:
        ts = _seconds(t)
        if self._sim.t < ts:
            self._sim.advance(ts)

    def _actuator_position(self) -> float:
        return self._position_at(self._now)

    def _position_at(self, t: int) -> float:
        """The ``actuator_position`` reading at ``t`` [ns] (0 when the source has none)."""
        if self._sim_values is not None and self._position_index >= 0:
            if t != self._readings_ns:
                self._sample(t)
            return float(self._values[self._position_index])
        return float(self._readings_at(t).get("actuator_position", 0.0))

    def _sync_sim(self) -> None:
        if self._speed is not None:
            self._catch_up()
        self._advance_sim(self._now)

    def _next_alive(self, frame_id: int) -> int:
        a = (self._alive.get(frame_id, -1) + 1) & 0xFF
        self._alive[frame_id] = a
        return a

    def _daq_tick(self, t: int, lane_limit: int = -1) -> bool:
        """The DAQ node's tick at ``t`` [ns]: sample, encode and queue the due sensor frames.

        ``lane_limit`` is for the fast paths' override (:mod:`hisrig.drivers.simbus.lanes`);
        returns whether a fast lane was opened, never here.
        """
        tick = self._tick
        self._tick = tick + 1
        self._push_event(t + self._tick_ns, _EV_DAQ, 0)
        if not self._daq.silent:
            self._encode_daq(t, tick)
        return False

    def _encode_daq(self, t: int, tick: int) -> None:
        """Encode the sensor frames due at ``tick`` with the Python codecs and queue them."""
        daq = self._daq
        silent = self._silent_ids
        values = None
        alive_of = self._daq_alive
        for i, p in enumerate(self._periodic):
            if tick % p.every:
                continue
            fid = p.frame_id
            if silent and fid in silent:
                continue
            if values is None:
                values = self._readings_at(t)
            alive = (int(alive_of[i]) + 1) & 0xFF
            alive_of[i] = alive
            frame = _Frame(fid, p.codec.encode(values, alive), p.ext, daq, t, False, False, False, p.key)
            self._frame_ns(frame)
            q = daq.queue
            if len(q) < daq.capacity:
                daq.seq += 1
                heapq.heappush(q, (frame.key, daq.seq, frame))
            else:
                daq.push(frame)

    def _status_tick(self, t: int) -> None:
        self._push_event(t + self._status_period_ns, _EV_STATUS, 0)
        node = self._servo_node
        if node.silent:
            return
        servo = self._servo
        servo.on_time(t)
        codec = self._status_codec
        fid = codec.layout.frame_id
        if fid in self._silent_ids:
            return
        age = servo.command_age_s(t)
        position = self._position_at(t)
        servo.check_following(t, position)
        values = {
            "actuator_state": float(int(servo.state)),
            "actuator_fault": float(int(servo.fault)),
            "actuator_position": position,
            "actuator_command_age": min(age, 6.5535),
            ALIVE: float(self._next_alive(fid)),
        }
        node.push(_Frame(fid, codec.encode(values), codec.layout.extended, node, t))

    def _servo_command(self, data: bytes, t: int) -> None:
        """An ``ACT_CMD`` payload completed on the wire at ``t`` [ns]: the servo takes it."""
        if self._servo_node.silent:
            return
        decode = self._cmd_tuple
        if decode is not None and len(data) >= self._cmd_codec.layout.length:
            setpoint, enable, alive = decode(data)
        else:  # a short payload: cantools decodes what it holds
            get = self._cmd_codec.decode(data).get
            setpoint, enable, alive = get("actuator_setpoint", 0.0), get("enable", 0.0), get(ALIVE, 0)
        if not self._lazy_servo:
            self._advance_sim(t)  # the command acts at its arrival (else _SimAtBusTime does it)
        servo = self._servo
        servo.on_command(t, float(setpoint), bool(round(enable)), int(alive))
        deadline = servo.next_deadline_ns()  # _arm_servo_deadline, inlined
        if deadline is not None and deadline != self._servo_deadline:
            self._servo_deadline = deadline
            self._push_event(deadline, _EV_SERVO, 0)

    def _arm_servo_deadline(self) -> None:
        deadline = self._servo.next_deadline_ns()
        if deadline is not None and deadline != self._servo_deadline:
            self._servo_deadline = deadline
            self._push_event(deadline, _EV_SERVO, 0)

    def _fault_event(self, index: int) -> None:
        """Switch ``index`` of the fault script (:meth:`FaultSpec.script`) happens now."""
        who, on = self._faults.switch(index)
        if who == "bus_off":
            self._bus_off = on
            self._update_plain()
            if on:
                self._host.queue.clear()
            log.debug("simbus: bus-off=%s at %.6f s", on, ns_to_s(self._now))
            return
        if who == "daq":
            self._daq.silent = on
        elif who == "servo":
            self._servo_node.silent = on
        elif on:
            self._silent_ids.add(int(who))
        else:
            self._silent_ids.discard(int(who))
        log.debug("simbus: %s silent=%s at %.6f s", who, on, ns_to_s(self._now))


@functools.cache
def _wire_table() -> np.ndarray:
    """The stuffing and CRC tables of :mod:`hisrig.drivers.bus_timing` as one int64 array for the
    kernels: rows 0..10 the 8-bit stuffing table, 11..21 the 7-bit one, 22 the CRC-15 table."""
    tab = np.zeros((23, 256), dtype=np.int64)
    tab[0:11] = np.array(_STUFF_TABLES[8], dtype=np.int64)
    tab[11:22, :128] = np.array(_STUFF_TABLES[7], dtype=np.int64)
    tab[22] = np.array(_CRC15_TABLE, dtype=np.int64)
    return tab


def _stuff_kernel() -> Callable[..., int] | None:
    """:func:`hisrig.drivers._wire_kernel.classic_stuff_bits`, or None without numba."""
    try:
        from hisrig.drivers import _wire_kernel as wk
    except ImportError:  # pragma: no cover - numba is part of the [rig] extra
        return None
    return cast(Callable[..., int], wk.classic_stuff_bits)


def _match(filters: Sequence[Any], can_id: int, extended: bool) -> bool:
    for f in filters:
        if "extended" in f and f["extended"] != extended:
            continue
        if (f["can_id"] ^ can_id) & f["can_mask"] == 0:
            return True
    return False
