"""The simulated rig as a python-can bus: ``can.Bus(interface="hisrig_sim", channel="rig0", ...)``.

:class:`SimulatedRigBus` is a :class:`can.BusABC` (``send`` and ``_recv_internal``) whose far side
is the simulated rig (:class:`hisrig.sim.RigSimulator`) with its CAN nodes:

* the **DAQ node** samples ``sim.read_sensors()`` once per tick (``sensor_rate_hz``, default
  1 kHz) and queues the DBC's sensor frames (``RIG_*``; a frame whose DBC cycle time is longer than
  the fastest one keeps its own period), each with its own 8-bit ``alive_counter``;
* the **servo node** (:mod:`hisrig.drivers.servo`) receives ``ACT_CMD`` and publishes
  ``ACT_STATUS`` at its DBC cycle time (10 ms);
* the **host node** is hisrig: frames given to :meth:`SimulatedRigBus.send`.

Frames are encoded with the rig's DBC (resolved by :func:`hisrig.model.params.resolve_dbc_path`;
little-endian integer signals use precompiled encoders, anything else falls back to cantools),
values outside a signal's range saturate.

The wire (:mod:`hisrig.drivers.bus_timing`): one frame at a time, each taking its ISO 11898 bit
time at ``bitrate`` (``data_bitrate`` for a CAN FD data phase), stuff bits counted exactly by
default (``stuffing="worst"`` for the bound).  When the wire is free the pending frames of all
nodes arbitrate and the lowest identifier wins (a standard id beats an extended id with the same
base id).  A frame never starts before the previous one and its intermission end.  Every node has
a bounded transmit queue (``tx_queue_size``; when a rig node's queue is full the frame of lowest
priority, new or queued, is dropped); hisrig's receive queue is bounded
(``rx_queue_size``).  What does not fit is dropped and counted in :attr:`SimulatedRigBus.stats`
(a full host transmit queue makes ``send`` raise :class:`can.CanOperationError`, as a full
SocketCAN queue does).  A received frame's timestamp is the end of its EOF field, as simulated
time in seconds plus ``start_time``.

Time:

``realtime=False`` (default): **virtual time**.  The simulation advances only while the bus is
read: ``recv`` runs the simulation until the next frame reaches hisrig, so a consumer gets frames
as fast as it can take them, and ``send`` applies at the current simulated time.  Timeouts of
``recv`` are *simulated* seconds.  Same seed and same calls give bit-identical frames and
timestamps.
``realtime=True`` (or a speed factor ``realtime=10.0``): the simulation is paced to the wall clock
(times the factor); ``recv`` timeouts are wall-clock seconds.

Fault injection (``faults=``, a string or a mapping, see :func:`parse_faults`).

Performance (``benchmarks/bench_simbus.py``; ``tests/drivers/test_simbus_fast.py`` and
``tests/drivers/test_simbus_lane.py`` check that every shortcut gives bit-identical frames,
timestamps and counters).  The engine is event driven (one heap of timed events, one priority
queue per node), with these fast paths:

* the **DAQ tick kernel** (:mod:`hisrig.drivers._wire_kernel`, numba): one call per tick encodes
  every due sensor frame from the simulator's sample vector (``RigSimulator.read_sensor_array``)
  and counts its exact stuff bits; a compiled single-frame count serves ``send`` and ACT_STATUS
  (and the wire time of a repeated host payload is memoised);
* the **plan**: while the wire is idle and no frame can be retransmitted (no ``error`` fault),
  the queued frames are taken out of the node queues in the order they would win arbitration and
  sent back to back; each one goes out only if no timed event (DAQ tick, ACT_STATUS, servo
  deadline, fault window) comes before its end, else the plan is handed back to the general
  engine.  ``send`` queues into the plan;
* **recv's fast lane**: a DAQ tick on an idle bus runs inline in ``recv``, and the received
  :class:`can.Message` of every planned sensor frame that completes before the next timed event
  is built in the same pass (their end times are known); ``recv`` then pops them without the
  lock, and every other entry point first settles the wire time, simulated time and counters
  they imply (``_settle``);
* the servo node advances :class:`hisrig.sim.RigSimulator` (whose trajectory does not depend on
  how ``advance`` calls are split) to a command's arrival only when the command changes the
  simulator (so ``RigSimulator.fault_log`` times a fault onset at the chunk of integration it
  began in, which may now start at the previous DAQ tick rather than at a no-op command).

Measured with ``python benchmarks/bench_simbus.py`` (every sensor frame at 1 kHz, 5608 frames per
simulated second at 63 % bus load, a consumer that receives every frame and sends ACT_CMD encoded
with cantools at 500 Hz), per second of this process's CPU time on the shared 2-core reference
machine (1-min load average 6 from other jobs): 12.4x faster than real time, 81 ms of CPU per
simulated second, 63k frames per CPU second (9.6x / 104 ms before these fast paths, at load 0.2;
an interleaved A/B run at equal load gives 0.67x the CPU time of that version).  Where it goes:
the physics 14 ms (``RigSimulator`` at 1 kHz with sampling; its integrator alone ~7 ms), the
sensor stream 34 ms (1000 ticks: two numba calls plus glue; 5100 messages built and handed out),
the ACT_CMD cycle on the bus side 15 ms (``send``, the frame on the wire, the servo node), and
the consumer's cantools encoding 18 ms in situ (8 ms alone: it also evicts the bus's caches).
The issue's target of 20x per CPU second is not reached.

Entry point ``hisrig_sim`` (pyproject ``can.interface``).
"""

from __future__ import annotations

import functools
import heapq
import itertools
import logging
import math
import random
import re
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, cast

import can
import numpy as np

from hisrig.drivers._message import FAST_MESSAGE as _FAST_MESSAGE
from hisrig.drivers._message import message as _message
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
from hisrig.errors import DriverInitializationError, DriverTimeoutError
from hisrig.io.dbc import DbcLayout, MessageCodec, MessageLayout, dbc_layout
from hisrig.model.params import RigParams, load_rig, parse_override, resolve_dbc_path
from hisrig.units import ns_to_s

__all__ = ["FaultSpec", "SignalSource", "SimulatedRigBus", "parse_faults"]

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


class SignalSource(Protocol):
    """What the bus needs from the simulated rig (:class:`hisrig.sim.RigSimulator` has it)."""

    @property
    def t(self) -> float: ...

    def advance(self, t_end: float) -> None: ...

    def set_pad_target(self, left: float | None = None, right: float | None = None) -> None: ...

    def set_actuator_enabled(self, enabled: bool) -> None: ...

    def read_sensors(self) -> dict[str, float]: ...

    def apply_body_force(self, force_n: float, duration_s: float, *, roll_arm_m: float = 0.0) -> None: ...

    def release_from(self, offset_bounce_m: float = 0.0, offset_roll_rad: float = 0.0) -> None: ...


# ----------------------------------------------------------------------------- faults


@dataclass(frozen=True, slots=True)
class FaultSpec:
    """Injected faults of the simulated bus.

    Attributes
    ----------
    drop : float
        Probability that a frame is lost by every receiver (it still takes its wire time).
    drop_ids : Mapping[int, float]
        Per-identifier loss probability (overrides ``drop`` for that id).
    error : float
        Probability that a transmission is destroyed by a bus error: the wire carries the frame and
        an error frame, hisrig receives an error frame (``is_error_frame``), and the sender
        retransmits.
    silent : tuple of (id or "daq" or "servo", start_s, end_s or None)
        The sensor frame ``id`` (or the whole DAQ / servo node) stops transmitting from
        ``start_s`` [s simulated] until ``end_s`` (None: for good).
    bus_off : tuple of (start_s, end_s or None)
        hisrig's controller is bus-off: it receives nothing and ``send`` raises
        :class:`can.CanOperationError`; the state is ``can.BusState.ERROR``.

    String form (comma separated items)::

        drop=0.01            every frame lost with probability 0.01
        drop:0x101=0.5       frames of id 0x101 lost with probability 0.5
        error=0.001          bus error (error frame + retransmission) per transmission
        silent=0x102@2.0     id 0x102 silent from 2.0 s;  silent=0x102@2.0-3.5 for a window
                             (also written silent:0x102@2.0- )
        silent=daq@1.0       the whole DAQ node silent from 1.0 s (also: servo@...)
        busoff=3.0           hisrig's controller bus-off from 3.0 s;  busoff=3.0-3.5 for a window

    The mapping form has the attribute names as keys, e.g.
    ``{"drop": 0.01, "drop_ids": {0x101: 0.5}, "silent": [(0x102, 2.0, None)]}``.
    """

    drop: float = 0.0
    drop_ids: Mapping[int, float] = field(default_factory=dict)
    error: float = 0.0
    silent: tuple[tuple[int | str, float, float | None], ...] = ()
    bus_off: tuple[tuple[float, float | None], ...] = ()

    def __post_init__(self) -> None:
        for name, p in [
            ("drop", self.drop),
            ("error", self.error),
            *((f"drop:{k:#x}", v) for k, v in self.drop_ids.items()),
        ]:
            if not (isinstance(p, int | float) and 0.0 <= p <= 1.0):
                raise ValueError(f"faults {name}={p!r}: a probability must lie in [0, 1]")
        for who, start, end in self.silent:
            if not (isinstance(who, int) or who in ("daq", "servo")):
                raise ValueError(f"faults silent={who!r}: expected a frame id, 'daq' or 'servo'")
            _check_window("silent", start, end)
        for start, end in self.bus_off:
            _check_window("busoff", start, end)

    @property
    def any(self) -> bool:
        """True when any fault is configured."""
        return bool(self.drop or self.drop_ids or self.error or self.silent or self.bus_off)


def _check_window(name: str, start: float, end: float | None) -> None:
    if not (math.isfinite(start) and start >= 0):
        raise ValueError(f"faults {name}: start time {start!r} must be >= 0 s")
    if end is not None and not end > start:
        raise ValueError(f"faults {name}: end time {end!r} must be after the start {start!r}")


def _parse_id(text: str) -> int:
    try:
        return int(text, 0)
    except ValueError:
        raise ValueError(f"faults: {text!r} is not a frame id (e.g. 0x102 or 258)") from None


def _parse_window(text: str, item: str) -> tuple[float, float | None]:
    m = re.fullmatch(r"\s*([0-9.eE+]+)\s*(?:-\s*([0-9.eE+]*))?\s*", text)
    if not m:
        raise ValueError(f"faults {item!r}: expected START or START-END in seconds")
    return float(m.group(1)), (float(m.group(2)) if m.group(2) else None)


def parse_faults(spec: str | Mapping[str, Any] | FaultSpec | None) -> FaultSpec:
    """Parse a fault specification (see :class:`FaultSpec` for the string and mapping forms)."""
    if spec is None or spec == "":
        return FaultSpec()
    if isinstance(spec, FaultSpec):
        return spec
    if isinstance(spec, Mapping):
        known = {"drop", "drop_ids", "error", "silent", "bus_off"}
        unknown = set(spec) - known
        if unknown:
            raise ValueError(f"faults: unknown key(s) {sorted(unknown)} (known: {sorted(known)})")
        return FaultSpec(
            drop=float(spec.get("drop", 0.0)),
            drop_ids={int(k): float(v) for k, v in dict(spec.get("drop_ids", {})).items()},
            error=float(spec.get("error", 0.0)),
            silent=tuple((w, float(s), None if e is None else float(e)) for w, s, e in spec.get("silent", ())),
            bus_off=tuple((float(s), None if e is None else float(e)) for s, e in spec.get("bus_off", ())),
        )
    if not isinstance(spec, str):
        raise TypeError(f"faults={spec!r}: expected a string, a mapping or a FaultSpec")
    drop = error = 0.0
    drop_ids: dict[int, float] = {}
    silent: list[tuple[int | str, float, float | None]] = []
    bus_off: list[tuple[float, float | None]] = []
    for raw in spec.split(","):
        item = raw.strip()
        if not item:
            continue
        if item.lower().startswith("silent:"):  # silent:ID@START[-[END]]
            key, value = "silent", item[7:]
        else:
            key, sep, value = item.partition("=")
            key = key.strip().lower()
            if not sep:
                raise ValueError(f"faults {item!r}: expected KEY=VALUE")
        try:
            if key == "drop":
                drop = float(value)
            elif key.startswith("drop:"):
                drop_ids[_parse_id(key[5:])] = float(value)
            elif key == "error":
                error = float(value)
            elif key == "silent":
                who_text, at, when = value.partition("@")
                if not at:
                    raise ValueError(f"faults {item!r}: expected silent=ID@START[-END]")
                who_text = who_text.strip().lower()
                who: int | str = who_text if who_text in ("daq", "servo") else _parse_id(who_text)
                silent.append((who, *_parse_window(when, item)))
            elif key in ("busoff", "bus_off"):
                bus_off.append(_parse_window(value, item))
            else:
                raise ValueError(f"faults {item!r}: unknown fault {key!r} (drop, drop:ID, error, silent, busoff)")
        except ValueError as err:
            if str(err).startswith("faults"):
                raise
            raise ValueError(f"faults {item!r}: {err}") from None
    return FaultSpec(drop=drop, drop_ids=drop_ids, error=error, silent=tuple(silent), bus_off=tuple(bus_off))


def _cycle_ns(layout: MessageLayout) -> int | None:
    """The message's ``GenMsgCycleTime`` [ns], None when it is not periodic."""
    cycle = layout.cycle_time_s
    if cycle is None or cycle <= 0:
        return None
    return round(cycle * _NS)


# ----------------------------------------------------------------------------- nodes and frames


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


# ----------------------------------------------------------------------------- the bus


class SimulatedRigBus(can.BusABC):
    """The simulated rig behind a CAN bus (module docstring).

    Parameters
    ----------
    channel : str
        Channel name reported on received frames (default ``"rig0"``).
    rig : str, Path or RigParams
        Rig file or embedded rig name (default ``"uts-half-car"``).
    overrides : iterable of "KEY=VALUE" or mapping
        ``--set`` overrides of the rig.
    seed : int
        Seed of the simulator's sensor noise and of the fault injection.
    realtime : bool or float
        False: virtual time (as fast as the reader); True: paced to the wall clock; a number > 0:
        paced at that many simulated seconds per wall second.
    bitrate : int, optional
        Nominal bit rate [bit/s]; default the rig's ``can.bitrate``.
    data_bitrate : int, optional
        CAN FD data-phase bit rate [bit/s] (default: the nominal rate).
    fd : bool
        Accept CAN FD frames from :meth:`send`.
    faults : str, mapping or FaultSpec, optional
        Fault injection (:func:`parse_faults`).
    sensor_rate_hz : float
        DAQ sample rate [Hz]: the frames with the DBC's fastest cycle time go out at this rate.
    start_time : float
        Epoch offset [s] added to every timestamp (simulated time starts at 0).
    stuffing : {"exact", "worst", "none"}
        Stuff-bit model of the wire.
    tx_queue_size, rx_queue_size : int
        Capacity of each node's transmit queue and of hisrig's receive queue [frames].
    receive_own_messages : bool
        Deliver the frames hisrig sent back to its receive queue (``is_rx=False``) once on the wire.
    servo : mapping, optional
        Overrides of the servo settings (:class:`~hisrig.drivers.servo.ServoConfig`).
    simulator : SignalSource, optional
        Use this simulator instead of building :class:`hisrig.sim.RigSimulator` (tests).
    max_block_s : float
        Virtual time: ``recv()`` without a timeout raises
        :class:`~hisrig.errors.DriverTimeoutError` when no frame arrives within this simulated
        time [s] (a dead bus would otherwise spin forever).
    max_lag_s : float or None
        Paced bus: when the host falls behind the clock by more than this [s] (a JIT compile, a
        GC pause, a loaded machine), the simulated rig waits for it instead of flooding the
        receive queue; the total slip is ``stats["clock_slip_s"]``.  None: strict wall clock
        (a stalled reader then loses frames to the bounded receive queue, as on a real bus).
    can_filters : optional
        python-can filters, applied where the frame enters the receive queue.
    """

    def __init__(
        self,
        channel: Any = "rig0",
        can_filters: can.typechecking.CanFilters | None = None,
        *,
        rig: str | Path | RigParams = "uts-half-car",
        overrides: Iterable[str] | Mapping[str, Any] = (),
        seed: int = 0,
        realtime: bool | float = False,
        bitrate: int | None = None,
        data_bitrate: int | None = None,
        fd: bool = False,
        faults: str | Mapping[str, Any] | FaultSpec | None = None,
        sensor_rate_hz: float = 1000.0,
        start_time: float = 0.0,
        stuffing: Stuffing = "exact",
        tx_queue_size: int = 32,
        rx_queue_size: int = 8192,
        receive_own_messages: bool = False,
        servo: Mapping[str, Any] | None = None,
        simulator: SignalSource | None = None,
        max_block_s: float = 60.0,
        max_lag_s: float | None = 0.25,
        **kwargs: Any,
    ) -> None:
        # python-can's config loader may add generic keys; anything else is most likely a typo
        generic = {"timing", "auto_reset", "state", "app_name", "serial", "poll_interval"}
        unknown = sorted(k for k in kwargs if k not in generic)
        if unknown:
            log.warning("SimulatedRigBus: ignoring unknown argument(s) %s", ", ".join(unknown))
        kwargs = {}
        self._open = False
        if isinstance(rig, RigParams):
            items = overrides.items() if isinstance(overrides, Mapping) else map(parse_override, overrides)
            values = dict(items)
            self._rig = rig.with_values(values) if values else rig
        else:
            self._rig = load_rig(rig, overrides)
        if not (isinstance(sensor_rate_hz, int | float) and math.isfinite(sensor_rate_hz) and sensor_rate_hz > 0):
            raise ValueError(f"{sensor_rate_hz=}: must be a finite rate > 0 Hz")
        if stuffing not in ("exact", "worst", "none"):
            raise ValueError(f"{stuffing=}: expected 'exact', 'worst' or 'none'")
        for name, size in (("tx_queue_size", tx_queue_size), ("rx_queue_size", rx_queue_size)):
            if not (isinstance(size, int) and size >= 1):
                raise ValueError(f"{name}={size!r}: must be an integer >= 1")
        self._bitrate = int(bitrate if bitrate is not None else self._rig.can.bitrate)
        if self._bitrate <= 0:
            raise ValueError(f"{bitrate=}: must be > 0 bit/s")
        self._data_bitrate = int(data_bitrate) if data_bitrate else self._bitrate
        self._fd = bool(fd)
        self._stuffing: Stuffing = stuffing
        self._faults = parse_faults(faults)
        self._rng = random.Random(f"hisrig-simbus-faults-{seed}")
        self._start_time = float(start_time)
        self._speed: float | None = _speed_factor(realtime)
        self.channel_info = f"hisrig simulated rig {self._rig.name!r} on {channel!r}"
        self._channel = channel
        self._receive_own = bool(receive_own_messages)
        if not max_block_s > 0:
            raise ValueError(f"{max_block_s=}: must be > 0 s")
        self._max_block_ns = round(max_block_s * _NS)
        if max_lag_s is not None and not max_lag_s > 0:
            raise ValueError(f"{max_lag_s=}: must be > 0 s or None")
        self._max_lag_ns = None if max_lag_s is None else round(max_lag_s * _NS)
        self._slip_ns = 0

        # the database
        try:
            dbc = dbc_layout(resolve_dbc_path(self._rig))
        except Exception as err:
            raise DriverInitializationError(f"rig can.dbc: cannot load the CAN database: {err}") from err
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
        self._daq_slots = tuple(
            _Frame(p.frame_id, b"", p.ext, self._daq, 0, key=p.key) for p in self._periodic
        )
        self._daq_dlcs = tuple(p.dlc for p in self._periodic)
        self._daq_lane_slots = tuple(
            (frame, p.dlc, p.frame_id, p.key, p.ext)
            for frame, p in zip(self._daq_slots, self._periodic, strict=True)
        )
        keys = [p.key for p in self._periodic]
        self._daq_keys_sorted = keys == sorted(keys)
        self._daq_min_key = min(keys, default=-1)
        self._ready_servo = 0  # 1 when recv's fast lane begins with the servo's status frame
        self._lane_host: tuple[Any, ...] | None = None  # see _lane_send
        self._lane_rows: tuple[Any, ...] | None = None  # see _daq_tick's fused lane and _settle
        self._queues = (self._daq.queue, self._servo_node.queue, self._host.queue)
        self._classic_bits = classic_frame_bits
        self._stuff_kernel = _stuff_kernel() if stuffing == "exact" else None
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
        # the longest wire time a sensor frame can take [ns] (worst-case stuffing, error-free)
        self._daq_max_dur = (
            max(
                (
                    classic_frame_bits(p.frame_id, bytes(p.dlc), p.ext, "worst")
                    * self._ns_per_bit
                    for p in self._periodic
                ),
                default=0,
            )
            if self._ns_per_bit
            else 0
        )
        self._ifs_ns = bits_to_ns(3, self._bitrate)
        self._error_ns = bits_to_ns(ERROR_FRAME_BITS, self._bitrate)
        self._p_error = self._faults.error
        self._any_drop = bool(self._faults.drop or self._faults.drop_ids)
        self._per_id: dict[int, int] = {}
        self._per_id_pending: list[list[int]] = []  # ids of the lane frames handed out, per lane
        # the plan (tick-batched fast path, see _make_plan): queued frames in wire order, last first
        self._plan: list[tuple[int, int, _Frame]] = []
        self._plan_ok = self._p_error == 0.0 and self._speed is None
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
        self._update_plain()
        self._host_log: deque[tuple[int, bytes]] = deque(maxlen=1024)
        self._lock = threading.RLock()
        self._closed = threading.Event()

        # the simulated rig
        if simulator is None:
            try:
                from hisrig.sim import RigSimulator
            except ImportError as err:
                raise DriverInitializationError(f"the rig simulator is unavailable: {err}") from err
            simulator = RigSimulator(self._rig, seed=seed)
        self._sim = simulator
        self._readings: dict[str, float] | None = {}
        self._readings_ns = -1
        self._sim_values, self._sim_signals = _sample_vector_api(simulator)
        self._sim_advance_read = _advance_read_api(simulator) if self._sim_values is not None else None
        self._values = np.zeros(len(self._sim_signals))  # the sample vector (when _sim_values)
        signals = self._sim_signals
        self._position_index = signals.index("actuator_position") if "actuator_position" in signals else -1
        self._kernel_packed: tuple[Any, ...] | None = None  # the packed kernel and its buffers
        self._kernel = self._build_kernel()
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
        for i, (_who, start, end) in enumerate(self._faults.silent):
            self._push_event(round(start * _NS), _EV_FAULT, 2 * i)
            if end is not None:
                self._push_event(round(end * _NS), _EV_FAULT, 2 * i + 1)
        base = 2 * len(self._faults.silent)
        for i, (start, end) in enumerate(self._faults.bus_off):
            self._push_event(round(start * _NS), _EV_FAULT, base + 2 * i)
            if end is not None:
                self._push_event(round(end * _NS), _EV_FAULT, base + 2 * i + 1)
        self._wall0 = time.perf_counter()
        self._open = True
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)

    # ------------------------------------------------------------------ public extras
    @property
    def simulator(self) -> SignalSource:
        """The simulated rig (:class:`hisrig.sim.RigSimulator`)."""
        return self._sim

    @property
    def servo(self) -> ServoController:
        """The simulated servo controller (its state as of the frames received so far)."""
        with self._lock:
            self._settle()
            return self._servo

    @property
    def rig(self) -> RigParams:
        """The resolved rig."""
        return self._rig

    @property
    def dbc(self) -> DbcLayout:
        """The rig's CAN database (layouts and codecs of its messages)."""
        return self._dbc

    @property
    def sim_time(self) -> float:
        """Current simulated time [s] (without ``start_time``)."""
        with self._lock:
            self._settle()
            if self._speed is not None:
                self._catch_up()
            return _seconds(self._now)

    @property
    def sensor_ids(self) -> tuple[int, ...]:
        """Identifiers of the DAQ node's sensor frames."""
        return tuple(p.frame_id for p in self._periodic)

    @property
    def status_id(self) -> int:
        """Identifier of ``ACT_STATUS``."""
        return self._status_codec.layout.frame_id

    @property
    def command_id(self) -> int:
        """Identifier of ``ACT_CMD``."""
        return self._cmd_codec.layout.frame_id

    @property
    def host_frames_on_wire(self) -> tuple[tuple[int, bytes], ...]:
        """The last 1024 frames hisrig sent that completed on the wire, as ``(id, data)``."""
        with self._lock:
            self._settle()
            return tuple(self._host_log)

    @property
    def bitrate(self) -> int:
        """Nominal bit rate [bit/s]."""
        return self._bitrate

    @property
    def faults(self) -> FaultSpec:
        """The injected faults."""
        return self._faults

    @property
    def stats(self) -> dict[str, Any]:
        """Counters: frames on the wire and received, drops of every kind, bus load, per id."""
        with self._lock:
            self._settle()
            out: dict[str, Any] = {
                "frames_on_wire": self._c_wire,
                "frames_received": self._c_rx,
                "rx_overflow": self._c_overflow,
                "dropped_fault": self._c_drop,
                "error_frames": self._c_error,
                "retransmissions": self._c_error,
                "bus_off_lost": self._c_bus_off,
                "tx_rejected": self._c_tx_rejected,
                "clock_slip_s": _seconds(self._slip_ns),
            }
            out["tx_dropped"] = {n.name: n.dropped for n in self._nodes}
            out["tx_sent"] = {n.name: n.sent for n in self._nodes}
            self._fold_per_id()
            out["per_id"] = dict(sorted(self._per_id.items()))
            out["sim_time_s"] = _seconds(self._now)
            out["bus_load"] = self._busy_ns / self._now if self._now else 0.0
            out["servo_state"] = self._servo.state.name.lower()
            out["servo_fault"] = self._servo.fault.name.lower()
            return out

    @property
    def state(self) -> can.BusState:
        """``ERROR`` while the (injected) bus-off lasts, else ``ACTIVE``."""
        return can.BusState.ERROR if self._bus_off else can.BusState.ACTIVE

    @state.setter
    def state(self, new_state: can.BusState) -> None:
        raise NotImplementedError("the simulated bus state follows the injected faults")

    def apply_body_force(self, force_n: float, duration_s: float, *, roll_arm_m: float = 0.0) -> None:
        """A force pulse on the sprung mass from now (forwarded to the simulator)."""
        with self._lock:
            self._settle()
            self._sync_sim()
            self._sim.apply_body_force(force_n, duration_s, roll_arm_m=roll_arm_m)

    def release_from(self, offset_bounce_m: float = 0.0, offset_roll_rad: float = 0.0) -> None:
        """Hold the body at an offset and release it now (forwarded to the simulator)."""
        with self._lock:
            self._settle()
            self._sync_sim()
            self._sim.release_from(offset_bounce_m, offset_roll_rad)

    def advance(self, duration_s: float) -> None:
        """Virtual time: run the simulation ``duration_s`` further, queueing what arrives."""
        if self._speed is not None:
            raise can.CanOperationError("advance() is for virtual time; a paced bus follows the clock")
        self._check_open()
        with self._lock:
            self._settle()
            limit = self._now + round(duration_s * _NS)
            self._run(limit, stop_on_rx=False)
            self._now = max(self._now, limit)

    # ------------------------------------------------------------------ python-can API
    def recv(self, timeout: float | None = None) -> can.Message | None:
        """Next received frame, or None after ``timeout``.

        In virtual time the timeout is simulated seconds, so this overrides
        :meth:`can.BusABC.recv`, whose loop measures timeouts with the wall clock (filters are
        applied when a frame enters the receive queue, so nothing is left to filter here).  A paced
        bus uses :meth:`can.BusABC.recv` unchanged.
        """
        ready = self._ready
        if ready:  # recv's fast lane: prepared sensor frames (virtual time only, see _materialize)
            if timeout == self._lane_timeout:  # this timeout already covers the lane's waits
                try:  # list.pop is atomic: _settle takes what nobody popped (no lock needed here)
                    return ready.pop()
                except IndexError:
                    pass
            elif self._span_of(timeout) >= self._ready_gap:
                self._lane_timeout = timeout
                try:
                    return ready.pop()
                except IndexError:
                    pass
        if self._speed is not None:
            return super().recv(timeout)
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        with self._lock:
            self._settle()
            rx = self._rx
            if rx:
                return rx.popleft()
            return self._recv_planned(timeout)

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
        new = object.__new__
        message_cls = can.Message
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
                m = frame.msg = new(message_cls)
                m.arbitration_id = frame.frame_id
                m.is_extended_id = frame.ext
                m.is_remote_frame = False
                m.is_error_frame = False
                m.channel = channel
                m.is_fd = frame.fd
                m.is_rx = True
                m.bitrate_switch = frame.brs
                m.error_state_indicator = False
                data = frame.data
                m.data = bytearray(data)
                m.dlc = len(data)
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
        msgs.reverse()
        self._ready_ends = ends
        self._ready_ids = ids
        self._ready_servo = 0
        self._ready_start = first
        self._ready_gap = gap
        self._lane_timeout = _UNCHECKED
        self._ready = msgs  # published last: recv's fast lane reads it without the lock
        return True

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
                            True, frame.fd, frame.brs, False,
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

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self._check_open()
        if self._speed is None:
            with self._lock:
                self._settle()
                if self._rx:
                    return self._rx.popleft(), True
                return self._recv_virtual(timeout), True
        deadline = None if timeout is None else time.perf_counter() + timeout
        while True:
            with self._lock:
                self._check_open()
                self._catch_up()
                if self._rx:
                    return self._rx.popleft(), True
                wake_wall = self._wall_of(self._next_time())
            now = time.perf_counter()
            if deadline is not None and now >= deadline:
                return None, True
            wait = min(wake_wall - now, 0.05)
            if deadline is not None:
                wait = min(wait, deadline - now)
            if wait > 0 and self._closed.wait(wait):
                self._check_open()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Queue ``msg`` for the wire at the current simulated time (hisrig's node).

        Raises
        ------
        can.CanOperationError
            When the bus is shut down or bus-off, the transmit queue is full, or the frame is
            CAN FD on a classic bus.
        """
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        if msg.is_error_frame:
            raise can.CanOperationError("cannot send an error frame")
        fd = msg.is_fd
        if fd and not self._fd:
            raise can.CanOperationError("CAN FD frame on a classic bus (open it with fd=True)")
        fid = msg.arbitration_id
        ext = msg.is_extended_id
        if not 0 <= fid <= (0x1FFFFFFF if ext else 0x7FF):
            raise can.CanOperationError(f"arbitration_id={fid:#x} out of range")
        remote = msg.is_remote_frame
        with self._lock:
            if self._ready_ends:
                if not (remote or fd or ext) and self._lane_host is None and self._lane_send(msg, fid):
                    return
                self._settle()
            if self._speed is not None:
                self._catch_up()
            if self._bus_off:
                self._c_bus_off += 1
                raise can.CanOperationError("bus-off: the controller cannot transmit")
            if remote:  # no payload: keep the requested length as zero bytes
                data = bytes(min(msg.dlc, 8))
            else:
                payload = msg.data
                data = bytes(payload if fd or len(payload) == msg.dlc else payload[: msg.dlc])
            host = self._host
            keys = self._host_keys  # arbitration keys memoised per (id, extended, remote)
            key = keys.get((fid, ext, remote))
            if key is None:
                if len(keys) >= 4096:
                    keys.clear()
                key = keys[fid, ext, remote] = _priority(fid, ext, remote)
            frame = _Frame(fid, data, ext, host, self._now, fd, msg.bitrate_switch, remote, key)
            if fd or remote:
                self._frame_ns(frame)
            else:  # hosts repeat their frames (a held setpoint): wire times memoised per payload
                durations = self._host_durations
                memo = (fid, ext, data)
                dur = durations.get(memo)
                if dur is None:
                    if len(durations) >= 4096:
                        durations.clear()
                    dur = durations[memo] = self._frame_ns(frame)
                else:
                    frame.dur = dur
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
        keys = self._host_keys
        key = keys.get((fid, False, False))
        if key is None:
            if len(keys) >= 4096:
                keys.clear()
            key = keys[fid, False, False] = _priority(fid, False, False)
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
        durations = self._host_durations
        memo = (fid, False, data)
        dur = durations.get(memo)
        if dur is None:
            if len(durations) >= 4096:
                durations.clear()
            dur = durations[memo] = self._frame_ns(_Frame(fid, data, False, host, self._now, key=key))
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

    def _apply_filters(self, filters: can.typechecking.CanFilters | None) -> None:
        with self._lock:
            self._settle()
            self._hw_filters = filters
            self._update_plain()

    def _update_plain(self) -> None:
        """``_plain``: a planned sensor frame reaches hisrig unconditionally (recv's fast path)."""
        self._plain = (
            _FAST_MESSAGE
            and self._cmd_id not in self.sensor_ids
            and self._hw_filters is None
            and not self._any_drop
            and not self._bus_off
        )

    def flush_tx_buffer(self) -> None:
        """Discard the frames hisrig queued that have not reached the wire."""
        with self._lock:
            self._settle()
            self._unplan()
            self._host.queue.clear()

    def shutdown(self) -> None:
        """Stop the bus (idempotent); later ``send``/``recv`` raise ``can.CanOperationError``."""
        if not self._is_shutdown:
            super().shutdown()
        with self._lock:
            self._settle()  # closes recv's fast lane
            self._open = False
        self._closed.set()

    def _check_open(self) -> None:
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")

    # ------------------------------------------------------------------ the engine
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
                can.Message(
                    timestamp=self._start_time + _seconds(t), arbitration_id=fid, is_extended_id=frame.ext,
                    is_remote_frame=True, dlc=len(frame.data), channel=self._channel,
                    is_rx=node is not self._host,
                )
            )  # fmt: skip
            return
        rx.append(
            _message(
                self._start_time + _seconds(t), fid, frame.ext, frame.data, self._channel,
                node is not self._host, frame.fd, frame.brs, False,
            )
        )  # fmt: skip

    def _deliver_error(self, t: int) -> None:
        if len(self._rx) >= self._rx_capacity:
            self._c_overflow += 1
            return
        self._rx.append(
            can.Message(
                timestamp=self._start_time + _seconds(t),
                is_error_frame=True,
                arbitration_id=0,
                dlc=0,
                channel=self._channel,
                check=False,
            )
        )

    # -- nodes -------------------------------------------------------------------------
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

        ``lane_limit`` >= 0 (recv's inlined tick on an idle bus, nothing else to do before the
        frames go out): also open recv's fast lane for the frames that arrive by then, as
        :meth:`_materialize` would; returns True when it did.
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
                n = kernel(np.array([get(k, 0.0) for k in names], dtype=np.float64), tick, *tables)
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
                        new = object.__new__
                        message_cls = can.Message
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
                                    False, False, False,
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
                                    m = frame.msg = new(message_cls)
                                    m.timestamp = t0 + end * 1e-9  # _seconds(end), inlined
                                    m.arbitration_id = fid
                                    m.is_extended_id = ext
                                    m.is_remote_frame = False
                                    m.is_error_frame = False
                                    m.channel = channel
                                    m.is_fd = False
                                    m.is_rx = True
                                    m.bitrate_switch = False
                                    m.error_state_indicator = False
                                    m.data = bytearray(data)
                                    m.dlc = dlc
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
                            msgs.reverse()
                            self._ready_ends = ends
                            self._ready_ids = ids
                            self._ready_servo = lane_servo
                            self._ready_start = first
                            self._ready_gap = wait if wait > self._daq_max_dur else self._daq_max_dur  # noqa: FURB136
                            self._lane_rows = lane_rows
                            self._lane_timeout = _UNCHECKED
                            self._ready = msgs  # published last: recv's fast lane reads it without the lock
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
        return False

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
        n_silent = 2 * len(self._faults.silent)
        if index < n_silent:
            who, _start, _end = self._faults.silent[index // 2]
            on = index % 2 == 0
            if who == "daq":
                self._daq.silent = on
            elif who == "servo":
                self._servo_node.silent = on
            elif on:
                self._silent_ids.add(int(who))
            else:
                self._silent_ids.discard(int(who))
            log.debug("simbus: %s silent=%s at %.6f s", who, on, ns_to_s(self._now))
            return
        on = (index - n_silent) % 2 == 0
        self._bus_off = on
        self._update_plain()
        if on:
            self._host.queue.clear()
        log.debug("simbus: bus-off=%s at %.6f s", on, ns_to_s(self._now))

    # -- pacing ---------------------------------------------------------------------------
    def _wall_of(self, t_ns: int) -> float:
        assert self._speed is not None
        if t_ns >= _INF:
            return math.inf
        return self._wall0 + t_ns / (_NS * self._speed)

    def _catch_up(self) -> None:
        assert self._speed is not None
        target = round((time.perf_counter() - self._wall0) * self._speed * _NS)
        lag = target - self._now
        if self._max_lag_ns is not None and lag > self._max_lag_ns:
            # the host stalled (JIT compile, GC, a loaded machine): the simulated rig waits for it
            slip = lag - self._max_lag_ns
            self._wall0 += slip / (self._speed * _NS)
            self._slip_ns += slip
            target -= slip
        if target > self._now:
            self._run(target, stop_on_rx=False)
            self._now = max(self._now, target)

    _hw_filters: can.typechecking.CanFilters | None = None


class _SimAtBusTime:
    """The simulator as the servo node drives it: advanced to the bus's current time before a change.

    With :class:`hisrig.sim.RigSimulator` (whose trajectory does not depend on how ``advance`` is
    split) a command that changes nothing (a repeated disable, a rejected setpoint) then costs no
    integrator call; a command that changes the pad target or the loop still acts at its arrival.
    """

    __slots__ = ("_bus",)

    def __init__(self, bus: SimulatedRigBus) -> None:
        self._bus = bus

    def set_pad_target(self, left: float | None = None, right: float | None = None) -> None:
        bus = self._bus
        bus._advance_sim(bus._now)
        bus._sim.set_pad_target(left=left, right=right)

    def set_actuator_enabled(self, enabled: bool) -> None:
        bus = self._bus
        bus._advance_sim(bus._now)
        bus._sim.set_actuator_enabled(enabled)


_UNCHECKED = object()  # SimulatedRigBus._lane_timeout of a lane no recv timeout was checked against

_seconds = cast(Callable[[int], float], ns_to_s)  # int ns -> float s (hisrig.units)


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


def _sample_vector_api(sim: Any) -> tuple[Callable[[np.ndarray], None] | None, tuple[str, ...]]:
    """``(sim.read_sensor_array, SENSOR_SIGNALS)`` when ``sim`` is a :class:`hisrig.sim.RigSimulator`
    whose ``read_sensors()`` is ``dict(zip(SENSOR_SIGNALS, read_sensor_values()))`` and whose
    ``read_sensor_array(out)`` writes those values into ``out`` (the vector form skips building a
    dict and a list per DAQ tick; ``tests/drivers/test_simbus_fast.py`` checks the identities),
    else ``(None, ())``."""
    try:
        from hisrig.sim import SENSOR_SIGNALS, RigSimulator
    except ImportError:  # pragma: no cover - the simulator is optional for a toy source
        return None, ()
    kind = type(sim)
    if not (
        isinstance(sim, RigSimulator)
        and kind.read_sensors is RigSimulator.read_sensors
        and kind.read_sensor_values is RigSimulator.read_sensor_values
        and kind.read_sensor_array is RigSimulator.read_sensor_array
    ):
        return None, ()
    return cast(Callable[[np.ndarray], None], sim.read_sensor_array), tuple(SENSOR_SIGNALS)


def _advance_read_api(sim: Any) -> Callable[[float, np.ndarray], None] | None:
    """``sim.advance_and_read`` when ``sim`` is a :class:`hisrig.sim.RigSimulator` whose
    ``advance_and_read(t, out)`` is its own (``advance(t)`` then ``read_sensor_array(out)`` in one
    compiled call, bit for bit; ``tests/sim/test_advance_and_read.py``), else None.  The bus calls
    it only when the simulator is behind or at the sample time, where it equals the guarded pair
    ``if sim.t < t: sim.advance(t)`` + ``read_sensor_array`` of :meth:`SimulatedRigBus._sample`."""
    try:
        from hisrig.sim import RigSimulator
    except ImportError:  # pragma: no cover - the simulator is optional for a toy source
        return None
    kind = type(sim)
    method = getattr(kind, "advance_and_read", None)
    if (
        method is None
        or method is not getattr(RigSimulator, "advance_and_read", None)
        or kind.advance is not RigSimulator.advance
    ):
        return None
    return cast(Callable[[float, np.ndarray], None], sim.advance_and_read)


def _match(filters: Sequence[Any], can_id: int, extended: bool) -> bool:
    for f in filters:
        if "extended" in f and f["extended"] != extended:
            continue
        if (f["can_id"] ^ can_id) & f["can_mask"] == 0:
            return True
    return False


def _speed_factor(realtime: bool | float) -> float | None:
    if realtime is False or realtime is None:
        return None
    if realtime is True:
        return 1.0
    if isinstance(realtime, str):
        realtime = float(realtime)
    if not (isinstance(realtime, int | float) and math.isfinite(realtime) and realtime > 0):
        raise ValueError(f"{realtime=}: expected False, True or a speed factor > 0")
    return float(realtime)
