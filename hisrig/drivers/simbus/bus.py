"""The python-can facade of the simulated rig bus: :class:`SimulatedRigBus` (``interface="hisrig_sim"``).

It checks and converts what python-can hands over (arguments, :class:`can.Message`, timeouts,
filters, the bus state) and runs the engine (:class:`~hisrig.drivers.simbus.lanes.LaneEngine`)
under one lock; the package docstring (:mod:`hisrig.drivers.simbus`) describes the bus.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import can

from hisrig.drivers.bus_timing import Stuffing
from hisrig.drivers.servo import ServoController
from hisrig.drivers.simbus.engine import _NS, _seconds
from hisrig.drivers.simbus.faults import FaultSpec, parse_faults
from hisrig.drivers.simbus.lanes import LaneEngine
from hisrig.drivers.simbus.pacing import Pacer, speed_factor
from hisrig.drivers.simbus.rig import SignalSource, StuckSensors
from hisrig.errors import DriverInitializationError
from hisrig.io.dbc import DbcLayout, dbc_layout
from hisrig.model.params import RigParams, load_rig, parse_override, resolve_dbc_path

__all__ = ["SimulatedRigBus"]

log = logging.getLogger(__name__)


class SimulatedRigBus(LaneEngine, can.BusABC):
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
    fast_paths : bool
        True (default): the fused fast paths (:mod:`~hisrig.drivers.simbus.lanes`). False: the
        reference event engine alone (:mod:`~hisrig.drivers.simbus.engine`; every frame through
        its event loop, the Python encoders and stuff-bit count): the same frames, timestamps and
        counters, slower.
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
        fast_paths: bool = True,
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
            rig_params = rig.with_values(values) if values else rig
        else:
            rig_params = load_rig(rig, overrides)
        if not (isinstance(sensor_rate_hz, int | float) and math.isfinite(sensor_rate_hz) and sensor_rate_hz > 0):
            raise ValueError(f"{sensor_rate_hz=}: must be a finite rate > 0 Hz")
        if stuffing not in ("exact", "worst", "none"):
            raise ValueError(f"{stuffing=}: expected 'exact', 'worst' or 'none'")
        for name, size in (("tx_queue_size", tx_queue_size), ("rx_queue_size", rx_queue_size)):
            if not (isinstance(size, int) and size >= 1):
                raise ValueError(f"{name}={size!r}: must be an integer >= 1")
        nominal = int(bitrate if bitrate is not None else rig_params.can.bitrate)
        if nominal <= 0:
            raise ValueError(f"{bitrate=}: must be > 0 bit/s")
        fault_spec = parse_faults(faults)
        speed = speed_factor(realtime)
        if not max_block_s > 0:
            raise ValueError(f"{max_block_s=}: must be > 0 s")
        if max_lag_s is not None and not max_lag_s > 0:
            raise ValueError(f"{max_lag_s=}: must be > 0 s or None")
        pacer = None if speed is None else Pacer(speed, None if max_lag_s is None else round(max_lag_s * _NS))
        self.channel_info = f"hisrig simulated rig {rig_params.name!r} on {channel!r}"
        try:
            dbc = dbc_layout(resolve_dbc_path(rig_params))
        except Exception as err:
            raise DriverInitializationError(f"rig can.dbc: cannot load the CAN database: {err}") from err
        if simulator is None:
            try:
                from hisrig.sim import RigSimulator
            except ImportError as err:
                raise DriverInitializationError(f"the rig simulator is unavailable: {err}") from err
            simulator = RigSimulator(rig_params, seed=seed)
        if fault_spec.stuck:
            known = [n for m in dbc.messages.values() for n in m.value_names]
            unknown = sorted({name for name, _, _ in fault_spec.stuck} - set(known))
            if unknown:
                raise ValueError(f"faults stuck: {', '.join(unknown)}: not a signal of the rig's DBC")
            simulator = StuckSensors(simulator, fault_spec.stuck)
        LaneEngine.__init__(
            self,
            rig_params,
            dbc,
            simulator,
            channel=channel,
            seed=seed,
            bitrate=nominal,
            data_bitrate=int(data_bitrate) if data_bitrate else nominal,
            fd=bool(fd),
            faults=fault_spec,
            sensor_rate_hz=sensor_rate_hz,
            start_time=start_time,
            stuffing=stuffing,
            tx_queue_size=tx_queue_size,
            rx_queue_size=rx_queue_size,
            receive_own_messages=bool(receive_own_messages),
            servo=servo,
            max_block_ns=round(max_block_s * _NS),
            pacer=pacer,
            fast_paths=fast_paths,
        )
        self._lock = threading.RLock()
        self._closed = threading.Event()
        if pacer is not None:
            pacer.start()
        self._open = True
        can.BusABC.__init__(self, channel=channel, can_filters=can_filters, **kwargs)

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
                "clock_slip_s": _seconds(0 if self._pacer is None else self._pacer.slip_ns),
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

    @property
    def timeouts_in_bus_time(self) -> bool:
        """True in virtual time: :meth:`recv`'s ``timeout`` is simulated seconds, not wall-clock."""
        return self._speed is None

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
                assert self._pacer is not None
                wake_wall = self._pacer.wall_of(self._next_time())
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
            if remote:  # no payload: keep the requested length as zero bytes
                data = bytes(min(msg.dlc, 8))
            else:
                payload = msg.data
                data = bytes(payload if fd or len(payload) == msg.dlc else payload[: msg.dlc])
            self._queue_host(fid, ext, remote, fd, msg.bitrate_switch, data)

    def _apply_filters(self, filters: can.typechecking.CanFilters | None) -> None:
        with self._lock:
            self._settle()
            self._hw_filters = filters
            self._update_plain()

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
