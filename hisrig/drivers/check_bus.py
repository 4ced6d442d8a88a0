"""The pre-test check on a bus: listen, ask the actuator for its heartbeat answer, judge.

:func:`run_check` listens to the rig's bus for ``duration_s`` of bus time while an
:class:`~hisrig.drivers.actuators.ActuatorCommander` runs its start-up as before a test (heartbeat
with ``enable=0``, the first ``ACT_STATUS``, then enabled holding the position the servo reports:
the actuator does not move), then closes it (the safe state: ``enable=0``) and waits for the
servo to report ``disabled``.  The frames received and sent are converted as the recorder
converts them (:func:`hisrig.io.messages.convert_messages`), counted with the recording's rules
(:class:`hisrig.io.recording.FrameStats`: bus bits and the :class:`~hisrig.io.losses.LossAccount`)
and decoded with the DBC (:func:`hisrig.io.dbc.decode_message`); the verdicts are those of
:mod:`hisrig.drivers.check`.

``clock="bus"`` (a virtual-time simulated rig): the check reads the bus in the caller's thread and
the heartbeat follows the frame timestamps, so the run is deterministic and never waits on the
wall clock; ``clock="wall"`` (real adapters): a :class:`can.Notifier` reads the bus.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any, Literal

import can

from hisrig.drivers.actuators import ActuatorCommander
from hisrig.drivers.check import ActuatorAnswer, CheckReport, CheckThresholds, evaluate_check, signal_specs
from hisrig.drivers.codec import FrameCodec
from hisrig.drivers.limits import ActuatorLimits
from hisrig.errors import DriverError, FrameDecodeError
from hisrig.frames import ActuatorState, ActuatorStatus
from hisrig.io.dbc import decode_message
from hisrig.io.frames import DIRECTION_TX, ChannelTable
from hisrig.io.messages import convert_messages
from hisrig.io.recording import FrameStats

__all__ = ["MAX_DURATION_S", "run_check"]

MAX_DURATION_S = 60.0
"""Longest check [s of bus time]: the check keeps every frame it listens to in memory."""

_SAFE_WAIT_S = 1.0
"""How long [s: bus time on a virtual-time bus, else wall time] to wait after the safe sequence
for a status that reports it."""


class _Collector(can.Listener):
    """Keeps every frame received and sent, in arrival order (with the check's own lock)."""

    def __init__(self) -> None:
        self.rx: list[can.Message] = []
        self.tx: list[can.Message] = []
        self.last_t: float | None = None
        self.first_t: float | None = None
        self.first_wall: float | None = None  # perf_counter [s] when the first frame arrived
        self._lock = threading.Lock()

    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            self.rx.append(msg)
            if self.first_t is None:
                self.first_t = float(msg.timestamp)
                self.first_wall = time.perf_counter()
            self.last_t = float(msg.timestamp)

    def on_sent(self, msg: can.Message) -> None:
        with self._lock:
            self.tx.append(msg)

    def snapshot(self) -> tuple[list[can.Message], list[can.Message]]:
        with self._lock:
            return list(self.rx), list(self.tx)


def run_check(
    bus: can.BusABC,
    codec: FrameCodec,
    *,
    duration_s: float = 2.0,
    limits: ActuatorLimits,
    bitrate: float,
    clock: Literal["wall", "bus"] = "wall",
    thresholds: CheckThresholds | None = None,
    actuator: bool = True,
) -> CheckReport:
    """Listen to ``bus`` for ``duration_s`` [s] of bus time and judge it (module docstring).

    Parameters
    ----------
    bus : can.BusABC
        The rig's bus (not shut down here).
    codec : FrameCodec
        The rig's codec (its DBC names the signals judged).
    duration_s : float
        Listened bus time [s], at most :data:`MAX_DURATION_S`.
    limits : ActuatorLimits
        The actuator's limits (start-up timeout, safe ramp).
    bitrate : float
        Nominal bit rate of the bus [bit/s] (for the bus load).
    clock : {"wall", "bus"}
        ``"bus"`` for a virtual-time simulated rig, else ``"wall"``.
    thresholds : CheckThresholds, optional
    actuator : bool
        Ask the actuator for its heartbeat answer (False: listen only).

    Returns
    -------
    CheckReport
    """
    if not (math.isfinite(duration_s) and 0 < duration_s <= MAX_DURATION_S):
        raise ValueError(
            f"--duration {duration_s}: must be a finite number of seconds > 0 and at most {MAX_DURATION_S:g} s "
            "(the check keeps every frame; hisrig record listens longer)"
        )
    col = _Collector()
    notifier: can.Notifier | None = None
    cmd: ActuatorCommander | None = None
    listeners: list[Any] = [col]

    def pump() -> None:
        for _ in range(64):
            msg = bus.recv(timeout=0.05)
            if msg is None:
                return
            for listener in listeners:
                listener.on_message_received(msg)

    if clock == "wall":
        notifier = can.Notifier(bus, [col])
    fault: str | None = None
    final: str | None = None
    try:
        if actuator:
            cmd = ActuatorCommander(
                bus,
                codec,
                limits=limits,
                clock=clock,
                on_tx=col.on_sent,
                pump=pump if clock == "bus" else None,
                notifier=notifier,
            )
            listeners.append(cmd)
            try:
                cmd.start()
            except (DriverError, can.CanError) as err:
                fault = str(err)
        _listen(col, pump if clock == "bus" else None, duration_s)
        rx, tx = col.snapshot()
        if cmd is not None:
            cmd.close()
            if fault is None and cmd.fault is not None:
                fault = str(cmd.fault)
            final = _final_state(col, codec, pump if clock == "bus" else None)
    finally:
        if cmd is not None:
            cmd.close()  # idempotent: the safe state also on an exception
        if notifier is not None:
            notifier.stop()
    answer = None if not actuator else _answer(rx, codec, fault, final)
    return _judge(rx, tx, codec, duration_s, bitrate, answer, thresholds)


def _listen(col: _Collector, pump: Any, duration_s: float) -> None:
    """Read until ``duration_s`` of bus time has passed since the first frame (wall mode: of wall
    time since the first frame arrived, or since the start when none comes)."""
    if pump is not None:
        while col.first_t is None or (col.last_t or 0.0) < col.first_t + duration_s:
            n = len(col.rx)
            pump()
            if len(col.rx) == n:
                return  # the bus went silent: judge what came
        return
    start = time.perf_counter()
    while True:
        first = col.first_wall
        end = (start if first is None else first) + duration_s
        now = time.perf_counter()
        if now >= end:
            return
        time.sleep(min(0.05, end - now))


def _final_state(col: _Collector, codec: FrameCodec, pump: Any) -> str | None:
    """The first state other than enabled that ``ACT_STATUS`` reports after the safe sequence,
    else the last one reported (None: no status came)."""
    start = len(col.rx)
    bus_deadline = (col.last_t or 0.0) + _SAFE_WAIT_S
    wall_deadline = time.perf_counter() + _SAFE_WAIT_S
    while True:
        rx, _ = col.snapshot()
        states = [st.state for st in (_status(codec, m) for m in rx[start:]) if st is not None]
        if any(s != ActuatorState.ENABLED for s in states):
            return str(next(s for s in states if s != ActuatorState.ENABLED).name.lower())
        if pump is not None:
            n = len(col.rx)
            pump()
            done = len(col.rx) == n or (col.last_t or 0.0) > bus_deadline
        else:
            done = time.perf_counter() > wall_deadline
            time.sleep(0.01)
        if done:
            return str(states[-1].name.lower()) if states else None


def _status(codec: FrameCodec, msg: can.Message) -> ActuatorStatus | None:
    """The decoded ``ACT_STATUS`` of ``msg`` (None: another frame, or one that does not decode:
    the loss account counts it)."""
    if msg.arbitration_id != codec.status_id or msg.is_error_frame or msg.is_remote_frame:
        return None
    try:
        status = codec.decode(msg)
    except FrameDecodeError:
        return None
    return status if isinstance(status, ActuatorStatus) else None


def _answer(rx: list[can.Message], codec: FrameCodec, fault: str | None, final: str | None) -> ActuatorAnswer:
    n = 0
    enabled = False
    ages: list[float] = []
    for msg in rx:
        status = _status(codec, msg)
        if status is None:
            continue
        n += 1
        if status.state == ActuatorState.ENABLED:
            enabled = True
            ages.append(float(status.command_age))
    return ActuatorAnswer(n, enabled, max(ages) if ages else math.nan, fault, final)


def _judge(
    rx: list[can.Message],
    tx: list[can.Message],
    codec: FrameCodec,
    duration_s: float,
    bitrate: float,
    answer: ActuatorAnswer | None,
    thresholds: CheckThresholds | None,
) -> CheckReport:
    """The verdicts of the frames in the window ``[first frame, first frame + duration_s)``."""
    channels = ChannelTable()
    frames, bad_rx = convert_messages(rx, channels)
    sent, bad_tx = convert_messages(tx, channels, DIRECTION_TX)
    if len(frames):
        t0 = int(frames["timestamp_ns"][0])
        t1 = t0 + round(duration_s * 1e9)
        frames = frames[frames["timestamp_ns"] < t1]
        sent = sent[(sent["timestamp_ns"] >= t0) & (sent["timestamp_ns"] < t1)]
    stats = FrameStats(codec.dbc)  # the recorder's loss rule, over the received frames
    stats.update(frames)
    stats.loss.add(invalid_frames=bad_rx + bad_tx)
    wire = FrameStats(None)  # bus bits: what was received and what hisrig sent
    wire.update(frames)
    wire.update(sent)
    values: dict[str, Any] = {}
    counts: dict[str, int] = {}
    for msg in codec.dbc.messages.values():
        dec = decode_message(frames, msg)
        counts[msg.name] = int(dec.timestamp_ns.size)
        values.update(dec.values)
    return evaluate_check(
        signal_specs(codec.dbc),
        values,
        counts,
        duration_s,
        losses=stats.loss.to_dict(),
        bus_load=wire.bits() / (bitrate * duration_s),
        bitrate=bitrate,
        actuator=answer,
        thresholds=thresholds,
    )
