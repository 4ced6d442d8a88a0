"""The servo-hydraulic actuator: ``ACT_CMD`` heartbeat, limits, status watch and safe state.

:class:`ActuatorCommander` wraps a :class:`can.BusABC` (composition).  While it runs it sends
one ``ACT_CMD`` frame per DBC cycle (2 ms) with an incrementing alive counter; the servo
controller holds position and faults when that heartbeat stops.  Every setpoint passes through
:class:`~hisrig.drivers.limits.RateLimiter`, which enforces the stroke, velocity and acceleration
limits of :class:`~hisrig.drivers.limits.ActuatorLimits` on the frames actually sent; limiting is
counted and logged.  A setpoint
beyond the stroke raises :class:`~hisrig.errors.SetpointError` before anything is sent.

Safe state
    Ramp to the hold position (at the gentle ``safe_velocity`` / ``safe_acceleration``), then
    send ``enable=0`` for a few cycles and stop.  It is entered on leaving the ``with`` block
    (normally, by an exception, ``KeyboardInterrupt`` or a ``SystemExit`` raised by a SIGTERM
    handler, see :func:`hisrig.drivers.session.terminate_on_sigterm`), when ``ACT_STATUS``
    reports a fault, when it stops arriving for ``status_timeout_s``, and when a send fails
    repeatedly.  The commander never shuts the bus down: the owner of the bus closes it after
    the commander, so the safe state is always sent first.

Failures on the way
    A frame the bus refuses (``can.CanError``, or ``OSError`` from a socket-based interface) is
    counted and not sent: its limiter step is undone, so the limits hold frame by frame on what
    reaches the servo; ten refusals in a row are a fault.  Disable frames count only when they
    go out.  If every frame of the safe sequence is refused (50 in a row) the commander gives
    up with a critical log and an :class:`~hisrig.errors.ActuatorFault` (the servo's watchdog
    then holds the pad) instead of retrying until the close timeout.  An exception inside a
    heartbeat cycle is a fault and the ramp to hold follows; three in a row send ``enable=0``
    directly.  ``close()`` may be called again or from several threads: one safe sequence.

Clocks
    ``clock="wall"`` (real adapters, a simulated rig paced to real time): a heartbeat thread
    with deadline scheduling on ``time.perf_counter``.  ``clock="bus"`` (a virtual-time simulated
    rig, whose time only advances as frames are read): the heartbeat is driven by received frame
    timestamps, one command per elapsed cycle, sent from the thread that reads the bus.  This
    keeps the command timing exact in simulated time and the run deterministic.

Status frames are received through a :class:`can.Notifier`: pass the one that reads the bus,
or let the commander start its own.
"""

from __future__ import annotations

import collections
import logging
import math
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Literal, Self

import can
import numpy as np
import numpy.typing as npt

from hisrig.drivers.codec import FrameCodec
from hisrig.drivers.limits import ActuatorLimits, RateLimiter
from hisrig.drivers.sensors import BusClock
from hisrig.errors import ActuatorFault, DriverError, DriverTimeoutError, SetpointError
from hisrig.frames import ActuatorState, ActuatorStatus

__all__ = [
    "ActuatorCommander",
    "CommanderStats",
    "heartbeat_schedule",
]

log = logging.getLogger(__name__)
TX_LOGGING_LEVEL = 9

Clock = Literal["wall", "bus"]
_CLOCKS: tuple[Clock, ...] = ("wall", "bus")
Cue = tuple[float, Callable[[float], None]]
"""``(t_rel [s], callback(bus_time))``: called once when a played trajectory reaches ``t_rel``."""


def heartbeat_schedule(deadline: float, now: float, period: float, *, catch_up: int = 1) -> tuple[int, float]:
    """The wall-clock heartbeat's deadline scheduler, after waking up for ``deadline``.

    The heartbeat sleeps until ``deadline``, then calls this with the time it actually woke up
    and sends its frames at once.

    Parameters
    ----------
    deadline : float
        When the frame was due [s] (``time.perf_counter`` time base).
    now : float
        When the thread woke up [s] (``>= deadline`` unless the sleep returned early).
    period : float
        Heartbeat period [s].
    catch_up : int
        At most this many frames go out at this wake-up: the due cycles up to the one nearest
        to ``now``, the newest ``catch_up`` of them.  1: one frame, for the cycle nearest to
        ``now`` (no burst of late frames).  More: a thread that woke up a few periods late
        still sends every cycle, so the rate the receiver counts holds.

    Returns
    -------
    skipped : int
        Due cycles not sent (beyond ``catch_up``), counted as overruns.  The frames sent now
        are ``round((next_deadline - deadline) / period) - skipped``; with ``catch_up=1`` every
        frame goes out within half a period of its cycle's deadline, and consecutive frames
        are at least half a period apart.
    next_deadline : float
        When the next frame is due [s]: a whole number of periods after the first deadline,
        so the rate does not drift with the wake-up latency.
    """
    if catch_up < 1:
        raise ValueError(f"{catch_up=} must be >= 1")
    late = now - deadline
    due = 1 + int((late + 0.5 * period) // period) if late >= 0.5 * period else 1
    return max(0, due - catch_up), deadline + due * period


@dataclass(frozen=True, slots=True)
class CommanderStats:
    """What an :class:`ActuatorCommander` did.

    Attributes
    ----------
    frames_sent : int
        ``ACT_CMD`` frames sent.
    send_errors : int
        Sends the bus refused.
    velocity_limited, acceleration_limited : int
        Cycles in which the velocity / acceleration limit shaped the setpoint.
    overruns : int
        Heartbeat cycles skipped because the thread woke up more than one cycle late.
    status_frames : int
        ``ACT_STATUS`` frames received.
    interval_mean_s, interval_std_s, interval_min_s, interval_max_s, interval_p99_s : float
        Wall-clock interval between consecutive sends [s] (NaN with fewer than two sends).
    fault : str or None
        Why the commander went safe on its own (actuator fault, lost status, send failure).
    last_status : ActuatorStatus or None
        The newest status frame.
    """

    frames_sent: int
    send_errors: int
    velocity_limited: int
    acceleration_limited: int
    overruns: int
    status_frames: int
    interval_mean_s: float
    interval_std_s: float
    interval_min_s: float
    interval_max_s: float
    interval_p99_s: float
    fault: str | None
    last_status: ActuatorStatus | None

    def to_dict(self) -> dict[str, Any]:
        """A JSON-friendly mapping."""
        return {
            "frames_sent": self.frames_sent,
            "send_errors": self.send_errors,
            "velocity_limited": self.velocity_limited,
            "acceleration_limited": self.acceleration_limited,
            "overruns": self.overruns,
            "status_frames": self.status_frames,
            "interval_mean_s": self.interval_mean_s,
            "interval_std_s": self.interval_std_s,
            "interval_min_s": self.interval_min_s,
            "interval_max_s": self.interval_max_s,
            "interval_p99_s": self.interval_p99_s,
            "fault": self.fault,
        }


_IDLE, _STARTING, _RUNNING, _STOPPING, _DISABLING, _STOPPED = range(6)
_STATE_NAMES = ("idle", "starting", "running", "stopping", "disabling", "stopped")
_REST_TOLERANCE_M = 1e-6
_NO_COMMAND_AGE_S = 6.5  # a status command age this high [s] means none yet (the signal saturates at 6.5535)
_RECEIVE_LAG_NOTE_S = 0.05  # a receive lag above this [s] is named in timeout and fault messages
_SEND_FAULT_AFTER = 10  # consecutive refused ACT_CMD frames: a fault (go safe)
_SEND_GIVE_UP_AFTER = 50  # consecutive refused frames while going safe: stop trying
_TICK_FAILURES_FATAL = 3  # consecutive exceptions in the heartbeat: disable directly


class ActuatorCommander(can.Listener):
    """Drive the wheel-pad actuator safely over CAN.

    Parameters
    ----------
    bus : can.BusABC
        The bus (not shut down by the commander).
    codec : FrameCodec
        The rig's codec (``ACT_CMD`` encoding with alive counters, ``ACT_STATUS`` decoding).
    limits : ActuatorLimits
        Stroke, rate and timeout limits.
    notifier : can.Notifier, optional
        The notifier that reads ``bus``; the commander adds itself as a listener.  Default: the
        commander starts (and later stops) its own notifier on ``bus``.
    pump : callable, optional
        Instead of a notifier: a function that reads (a few) frames from the bus and hands them
        to the listeners, this commander included.  The commander calls it wherever it waits, so
        a virtual-time bus runs in the caller's thread, deterministically.
    clock : {"wall", "bus"}
        Heartbeat source, see the module notes.  ``"bus"`` needs received traffic.
    cycle_s : float, optional
        Heartbeat period [s]; default the DBC cycle time of ``ACT_CMD`` (2 ms).
    hold_position : float, optional
        Position to hold and to return to when going safe [m]; default the position the first
        status frame reports.
    on_tx : callable, optional
        Called with every sent frame (e.g. ``McapCanWriter.on_message_sent``).
    disable_cycles : int
        Number of ``enable=0`` frames sent at the end of the safe sequence.
    switch_interval_s : float or None
        With ``clock="wall"``: the interpreter's thread switch interval while the commander runs
        (``sys.setswitchinterval``; restored on close).  Python's default of 5 ms lets any busy
        thread delay the 2 ms heartbeat by a full interval; 0.5 ms keeps it on time (see
        ``benchmarks/bench_drivers.py``).  None leaves it alone.
    bus_clock : BusClock, optional
        Share the bus clock of a stream that already follows the bus (a recording session), so
        the first commands are stamped in the bus's time base too.
    channel : optional
        The channel sent frames carry (``can.Message.channel``, as the recording logs it);
        default: the channel of the frames received from the bus (``ACT_STATUS`` first).
    catch_up_cycles : int
        With ``clock="wall"``: when the heartbeat thread wakes up late, it sends the cycles it
        missed, at most this many frames at once (default 8: a wake-up up to 16 ms late still
        gives the servo every cycle, each with its own setpoint of the limited trajectory);
        older ones are skipped and counted as overruns.  1: only the newest cycle.
    realtime_priority : int, optional
        With ``clock="wall"``: run the heartbeat thread at ``SCHED_FIFO`` priority
        ``realtime_priority`` (Linux, 1..99, needs CAP_SYS_NICE; a refusal is logged and the
        heartbeat runs at normal priority).  On a loaded host this keeps the OS from delaying
        the thread's wake-ups.

    Examples
    --------
    >>> with ActuatorCommander(bus, codec, limits=ActuatorLimits()) as cmd:  # doctest: +SKIP
    ...     cmd.set_setpoint(0.002)
    ...     time.sleep(1.0)
    """

    def __init__(
        self,
        bus: can.BusABC,
        codec: FrameCodec,
        *,
        limits: ActuatorLimits,
        notifier: can.Notifier | None = None,
        pump: Callable[[], None] | None = None,
        clock: Clock = "wall",
        cycle_s: float | None = None,
        hold_position: float | None = None,
        on_tx: Callable[[can.Message], None] | None = None,
        disable_cycles: int = 5,
        switch_interval_s: float | None = 0.0005,
        bus_clock: BusClock | None = None,
        channel: Any = None,
        catch_up_cycles: int = 8,
        realtime_priority: int | None = None,
    ) -> None:
        if clock not in _CLOCKS:
            raise ValueError(f"{clock=} must be one of {_CLOCKS}")
        if realtime_priority is not None and not 1 <= realtime_priority <= 99:
            raise ValueError(f"{realtime_priority=} must lie in 1..99 (SCHED_FIFO) or be None")
        if cycle_s is None:
            cycle_s = codec.cycle_time_s(codec.command_id) or 0.002
        if not cycle_s > 0:
            raise ValueError(f"{cycle_s=} must be > 0")
        if disable_cycles < 1:
            raise ValueError(f"{disable_cycles=} must be >= 1")
        if hold_position is not None:
            hold_position = limits.check_setpoint(hold_position, what="hold_position")
        self.bus = bus
        self.codec = codec
        self.limits = limits
        self.clock_mode: Clock = clock
        self.cycle_s = float(cycle_s)
        self.on_tx = on_tx
        self.disable_cycles = int(disable_cycles)
        if notifier is not None and pump is not None:
            raise ValueError("give either notifier= or pump=, not both")
        self._notifier = notifier
        self._pump = pump
        self._own_notifier = False
        self._hold_requested = hold_position
        self.hold_position = 0.0 if hold_position is None else hold_position
        self.clock = bus_clock if bus_clock is not None else BusClock()
        self._lock = threading.RLock()
        self._teardown_lock = threading.Lock()
        self._torn_down = False
        self._state = _IDLE
        self._limiter = RateLimiter(
            limits.max_velocity_m_s, limits.max_acceleration_m_s2, self.cycle_s, stroke=limits.stroke_m
        )
        self._target = self.hold_position
        self._traj_t: npt.NDArray[np.float64] | None = None
        self._traj_x: npt.NDArray[np.float64] | None = None
        self._traj_t0: float | None = None
        self._traj_dt = self.cycle_s
        self._cues: list[Cue] = []
        self._traj_done = threading.Event()
        self._traj_done.set()
        self._stopped = threading.Event()
        self._first_status = threading.Event()
        self._enabled_seen = threading.Event()
        self._status: ActuatorStatus | None = None
        self._status_perf: float | None = None
        self._status_frames = 0
        self._fault: ActuatorFault | None = None
        self._disable_left = 0
        self._thread: threading.Thread | None = None
        self._next_deadline: float | None = None
        self._last_tick_t: float | None = None
        self._frames_sent = 0
        self._send_errors = 0
        self._consecutive_send_errors = 0
        self._tick_failures = 0
        self._overruns = 0
        self._last_send_perf: float | None = None
        self._intervals: collections.deque[float] = collections.deque(maxlen=20_000)
        self._iv_n = 0
        self._iv_sum = 0.0
        self._iv_sumsq = 0.0
        self._iv_min = math.inf
        self._iv_max = 0.0
        self._last_setpoint = self.hold_position
        self._enable = False
        self._channel = channel
        self._realtime_priority = realtime_priority
        if catch_up_cycles < 1:
            raise ValueError(f"{catch_up_cycles=} must be >= 1")
        self._catch_up = int(catch_up_cycles)
        self._channel_given = channel is not None
        self._last_tx_t = -math.inf
        self._first_tx: tuple[float, float] | None = None  # the first ACT_CMD sent: (bus time, perf_counter) [s]
        self._recent_sends: collections.deque[float] = collections.deque(maxlen=4096)  # perf_counter [s], ~8 s
        if switch_interval_s is not None and not switch_interval_s > 0:
            raise ValueError(f"{switch_interval_s=} must be > 0 or None")
        self._switch_interval = switch_interval_s
        self._saved_switch_interval: float | None = None

    # -- lifecycle ---------------------------------------------------------------------------
    def __enter__(self) -> Self:
        """Start the heartbeat and enable the actuator at the hold position (:meth:`start`)."""
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        """Go to the safe state (:meth:`close`), also on an exception; re-raise a fault seen meanwhile."""
        self.close()
        if exc_type is None and self._fault is not None:
            raise self._fault

    @property
    def state(self) -> str:
        """One of idle, starting, running, stopping, disabling, stopped."""
        return _STATE_NAMES[self._state]

    def start(self, *, wait_enabled: bool = True) -> None:
        """Start the heartbeat (``enable=0``), wait for a status, then enable at the hold position.

        Raises
        ------
        DriverTimeoutError
            No ``ACT_STATUS`` (or no enabled state) within ``limits.startup_timeout_s``; the
            commander is then closed safely.
        ActuatorFault
            The actuator reports a fault at start.
        """
        with self._lock:
            if self._state != _IDLE:
                raise DriverError(f"the commander cannot start in state {self.state!r}")
            self._state = _STARTING
        if self._pump is not None:
            pass  # the pump's owner dispatches frames to us
        elif self._notifier is None:
            self._notifier = can.Notifier(self.bus, [self])
            self._own_notifier = True
        elif self not in self._notifier.listeners:
            self._notifier.add_listener(self)
        if self.clock_mode == "wall":
            if self._switch_interval is not None:
                self._saved_switch_interval = sys.getswitchinterval()
                sys.setswitchinterval(min(self._switch_interval, self._saved_switch_interval))
            self._thread = threading.Thread(target=self._heartbeat, name="hisrig-actuator-heartbeat", daemon=True)
            self._thread.start()
        try:
            if not self._wait(self._first_status, self.limits.startup_timeout_s):
                raise DriverTimeoutError(
                    f"no ACT_STATUS (0x{self.codec.status_id:03X}) within "
                    f"startup_timeout_s={self.limits.startup_timeout_s} s"
                )
            self._raise_fault()
            with self._lock:
                if self._state == _STARTING:
                    if self._hold_requested is None and self._status is not None:
                        self.hold_position = self.limits.check_setpoint(self._status.position, what="hold_position")
                    self._limiter.reset(self.hold_position)
                    self._target = self.hold_position
                    self._last_setpoint = self.hold_position
                    self._enable = True
                    self._state = _RUNNING
            if wait_enabled and not self._wait(self._enabled_seen, self.limits.startup_timeout_s):
                with self._lock:
                    note = self._status_note() + self._receive_lag_note()
                raise DriverTimeoutError(
                    f"the actuator did not report the enabled state within "
                    f"startup_timeout_s={self.limits.startup_timeout_s} s{note}"
                )
            self._raise_fault()
        except BaseException:
            self.close()
            raise
        log.info("actuator enabled, holding %.6f m", self.hold_position)

    def _idle(self, event: threading.Event, seconds: float) -> bool:
        """Let time pass (pump the bus, or sleep on ``event``); True when ``event`` is set."""
        if self._pump is not None:
            if not event.is_set():
                self._pump()
            return event.is_set()
        return event.wait(seconds)

    def _wait(self, event: threading.Event, timeout: float) -> bool:
        deadline = time.perf_counter() + timeout
        while not self._idle(event, 0.01):
            if self._fault is not None or self._stopped.is_set():
                return event.is_set()
            if time.perf_counter() > deadline:
                return False
        return True

    def close(self, timeout: float | None = None) -> None:
        """Go to the safe state (ramp to hold, then disable) and stop; idempotent.

        Waits for the safe sequence to finish (at most ``timeout`` [s] of wall time; default
        twice the ramp time plus 2 s, or ten times plus 10 s with a ``pump``).  A
        ``KeyboardInterrupt`` or ``SystemExit`` (SIGTERM) during the wait is deferred so that the
        sequence completes, then re-raised.  If the heartbeat cannot finish it (the bus
        went silent in ``clock="bus"`` mode, a dead thread), ``enable=0`` is sent directly.
        """
        with self._lock:
            if self._state == _IDLE:
                self._state = _STOPPED
                self._stopped.set()
                return
            self._begin_stop("close")
            distance = abs(self._last_setpoint - self.hold_position)
        if timeout is None:
            ramp = (
                distance / self.limits.safe_velocity_m_s
                + self.limits.safe_velocity_m_s / self.limits.safe_acceleration_m_s2
            )
            # a pumped virtual-time bus may run slower than real time: allow more wall time
            timeout = 2.0 + 2.0 * ramp if self._pump is None else 10.0 + 10.0 * ramp
        deadline = time.perf_counter() + timeout
        interrupted: BaseException | None = None
        while not self._stopped.is_set() and time.perf_counter() < deadline:
            try:
                self._idle(self._stopped, 0.01)
            except (KeyboardInterrupt, SystemExit) as exc:
                interrupted = interrupted or exc  # re-raised once the safe state is reached
                log.warning("interrupt deferred while the actuator goes to its safe state")
            except Exception:
                log.exception("reading the bus failed while going to the safe state")
                break
        if not self._stopped.is_set():
            log.error("safe sequence did not finish within %.2f s: sending enable=0 directly", timeout)
            self._force_disable()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        with self._teardown_lock:  # several threads may close at once: release things once
            if not self._torn_down:
                self._torn_down = True
                if self._notifier is not None:
                    if self._own_notifier:
                        self._notifier.stop()
                    else:
                        try:
                            self._notifier.remove_listener(self)
                        except ValueError:
                            pass
                if self._saved_switch_interval is not None:
                    sys.setswitchinterval(self._saved_switch_interval)
                    self._saved_switch_interval = None
        if interrupted is not None:
            log.warning("the actuator is in its safe state after an interrupt")
            raise interrupted

    def _force_disable(self) -> None:
        with self._lock:
            try:
                if self._state != _STOPPED:
                    for _ in range(self.disable_cycles):
                        self._send(
                            self._last_setpoint,
                            False,
                            self.clock.now(extrapolate=self.clock_mode == "wall"),
                        )
            finally:
                self._finish()

    def _finish(self) -> None:
        # caller holds the lock
        self._state = _STOPPED
        self._enable = False
        self._traj_done.set()
        self._stopped.set()

    def _give_up(self, why: str) -> None:
        # caller holds the lock: the safe sequence cannot be sent at all
        log.critical(
            "%s: giving up the safe sequence; the actuator's own watchdog must hold it (last setpoint sent %.6f m)",
            why,
            self._last_setpoint,
        )
        if self._fault is None:
            self._fault = ActuatorFault(why)
        self._finish()

    def _begin_stop(self, why: str) -> None:
        # caller holds the lock
        if self._state in (_STOPPING, _DISABLING, _STOPPED):
            return
        if self._state == _STARTING:
            # never enabled: only the disable frames
            self._state = _DISABLING
            self._disable_left = self.disable_cycles
            self._enable = False
        else:
            self._state = _STOPPING
            self._limiter.set_limits(
                min(self.limits.safe_velocity_m_s, self.limits.max_velocity_m_s),
                min(self.limits.safe_acceleration_m_s2, self.limits.max_acceleration_m_s2),
                a_brake=self.limits.max_acceleration_m_s2,
            )
        self._traj_x = None
        self._cues = []
        log.info("actuator going to its safe state (%s)", why)

    def _set_fault(self, message: str) -> None:
        # caller holds the lock
        if self._fault is None:
            self._fault = ActuatorFault(message)
            log.error("actuator fault: %s", message)
        self._begin_stop(f"fault: {message}")
        self._first_status.set()
        self._enabled_seen.set()

    def _raise_fault(self) -> None:
        if self._fault is not None:
            raise self._fault

    # -- commands ----------------------------------------------------------------------------
    def set_setpoint(self, setpoint: float) -> None:
        """Move towards ``setpoint`` [m] (rate-limited); stops a trajectory being played.

        Raises
        ------
        SetpointError
            ``|setpoint|`` beyond ``limits.stroke_m`` (nothing is sent).
        ActuatorFault
            The actuator faulted earlier.
        """
        x = self.limits.check_setpoint(setpoint)
        with self._lock:
            self._raise_fault()
            if self._state not in (_RUNNING, _STARTING):
                raise DriverError(f"cannot command a setpoint in state {self.state!r}")
            self._traj_x = None
            self._cues = []
            self._traj_done.set()
            self._target = x

    def play(
        self,
        setpoints: npt.ArrayLike,
        *,
        dt: float | None = None,
        cues: Sequence[Cue] = (),
    ) -> None:
        """Play a setpoint trajectory from the next cycle on (rate-limited, stroke-checked first).

        Parameters
        ----------
        setpoints : array_like, shape (n,)
            Setpoints [m] at times ``k * dt`` from the start of playback; the last one is held.
        dt : float, optional
            Sample interval [s]; default the heartbeat cycle.  Other rates are interpolated.
        cues : sequence of (t_rel, callback)
            Each callback is called once, from the heartbeat, with the bus time at which playback
            passes ``t_rel`` [s] (test-step events, body-force pulses).

        Raises
        ------
        SetpointError
            Any sample beyond the stroke (names the worst value and the limit); nothing is sent.
        """
        x = np.asarray(setpoints, dtype=np.float64)
        if x.ndim != 1 or x.size == 0:
            raise ValueError(f"setpoints must be a non-empty 1-D array, got shape {x.shape}")
        if not np.all(np.isfinite(x)):
            raise SetpointError("setpoints contain non-finite values")
        worst = int(np.argmax(np.abs(x)))
        self.limits.check_setpoint(float(x[worst]), what=f"setpoints[{worst}]")
        step = self.cycle_s if dt is None else float(dt)
        if not step > 0:
            raise ValueError(f"{dt=} must be > 0")
        with self._lock:
            self._raise_fault()
            if self._state != _RUNNING:
                raise DriverError(f"cannot play a trajectory in state {self.state!r}")
            self._traj_t = np.arange(x.size, dtype=np.float64) * step
            self._traj_dt = step
            self._traj_x = x
            self._traj_t0 = None
            self._cues = sorted(cues, key=lambda c: c[0])
            self._traj_done.clear()

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until the trajectory being played has ended; True when it has.

        Raises
        ------
        ActuatorFault
            The actuator faulted (also while waiting).
        """
        deadline = None if timeout is None else time.perf_counter() + timeout
        while not self._idle(self._traj_done, 0.02):
            self._raise_fault()
            if self._stopped.is_set():
                break
            if deadline is not None and time.perf_counter() > deadline:
                return False
        self._raise_fault()
        return self._traj_done.is_set()

    def check(self) -> None:
        """Raise the pending :class:`ActuatorFault`, if any."""
        self._raise_fault()

    @property
    def fault(self) -> ActuatorFault | None:
        """The fault that made the commander go safe on its own, if any."""
        return self._fault

    @property
    def status(self) -> ActuatorStatus | None:
        """The newest ``ACT_STATUS``."""
        return self._status

    @property
    def play_elapsed_s(self) -> float:
        """Bus time elapsed since the current (or last) trajectory started [s] (0 before)."""
        with self._lock:
            if self._traj_t0 is None or self._last_tick_t is None:
                return 0.0
            return max(0.0, self._last_tick_t - self._traj_t0)

    @property
    def playing(self) -> bool:
        """True while a trajectory plays."""
        return not self._traj_done.is_set()

    @property
    def stopped(self) -> bool:
        """True once the safe sequence has finished."""
        return self._stopped.is_set()

    @property
    def stats(self) -> CommanderStats:
        """A snapshot of the statistics."""
        with self._lock:
            n = self._iv_n
            mean = self._iv_sum / n if n else math.nan
            var = max(0.0, self._iv_sumsq / n - mean * mean) if n else math.nan
            p99 = float(np.percentile(np.fromiter(self._intervals, float), 99)) if self._intervals else math.nan
            return CommanderStats(
                frames_sent=self._frames_sent,
                send_errors=self._send_errors,
                velocity_limited=self._limiter.velocity_limited,
                acceleration_limited=self._limiter.acceleration_limited,
                overruns=self._overruns,
                status_frames=self._status_frames,
                interval_mean_s=mean,
                interval_std_s=math.sqrt(var) if n else math.nan,
                interval_min_s=self._iv_min if n else math.nan,
                interval_max_s=self._iv_max if n else math.nan,
                interval_p99_s=p99,
                fault=None if self._fault is None else str(self._fault),
                last_status=self._status,
            )

    # -- receiving ---------------------------------------------------------------------------
    def on_message_received(self, msg: can.Message) -> None:
        """Listener: follow the bus clock, watch ``ACT_STATUS``, drive a bus-clock heartbeat."""
        if msg.is_error_frame:
            return
        with self._lock:
            self.clock.update(msg.timestamp)
            if msg.arbitration_id == self.codec.status_id:
                if not self._channel_given and msg.channel is not None:
                    self._channel = msg.channel  # the actuator's channel
                    self._channel_given = True
                self._on_status(msg)
            elif self._channel is None:
                self._channel = msg.channel
            if self.clock_mode == "bus" and self._state not in (_IDLE, _STOPPED):
                t = float(msg.timestamp)
                if self._next_deadline is None:
                    self._next_deadline = t
                if t >= self._next_deadline:
                    deadline = self._next_deadline
                    missed = int((t - deadline) // self.cycle_s)
                    if missed:
                        self._overruns += missed
                        deadline += missed * self.cycle_s
                    self._next_deadline = deadline + self.cycle_s
                    self._tick_guarded(deadline)

    def _on_status(self, msg: can.Message) -> None:
        try:
            status = self.codec.decode(msg)
        except DriverError as err:
            self._set_fault(f"undecodable ACT_STATUS: {err}")
            return
        if not isinstance(status, ActuatorStatus):
            return
        self._status = status
        self._status_perf = time.perf_counter()
        self._status_frames += 1
        self._first_status.set()
        if status.state == ActuatorState.ENABLED and self._enable:
            self._enabled_seen.set()
        if status.faulted and self._state not in (_STOPPED,):
            cause = self._watchdog_cause(status) if status.fault_name == "watchdog" else ""
            self._set_fault(
                f"actuator reports state={status.state.name.lower()} fault={status.fault_name} "
                f"at t={status.timestamp:.6f} s (position {status.position:.6f} m){cause}"
            )

    def _status_note(self) -> str:
        """``"; it reports ..."``: the newest status's state and command age (caller holds the lock)."""
        st = self._status
        if st is None:
            return ""
        age = float(st.command_age)
        if age < _NO_COMMAND_AGE_S:
            seen = f"its last ACT_CMD {age * 1e3:.1f} ms before"
        else:
            seen = "no ACT_CMD received yet" + self._no_command_cause(float(st.timestamp))
        return f"; it reports state={st.state.name.lower()} at t={st.timestamp:.6f} s, {seen}"

    def _no_command_cause(self, stamped: float) -> str:
        """Why a status stamped at bus time ``stamped`` [s] saw no ACT_CMD (caller holds the lock).

        A status stamped before the first ``ACT_CMD`` went out (on the bus clock of this process)
        says nothing about the commands: the statuses read here are late, by at least the wall
        time since that send plus how much earlier it was stamped (a backlog of received frames:
        a bus left unread, or read slower than it sends).  Otherwise the commands sent since
        did not reach the servo.
        """
        first = self._first_tx
        if first is None or self.clock_mode != "wall":
            return ": the commands do not reach it"
        sent_t, sent_perf = first
        since = float(stamped) - sent_t
        if since <= 0:
            late = time.perf_counter() - sent_perf - since
            return (
                f", but it was stamped {-since:.3f} s before hisrig's first ACT_CMD went out: the statuses "
                f"received are late by at least {late:.3f} s (frames queued unread: this process reads the "
                "bus slower than it sends, or it was not read for a while)"
            )
        return f" {since:.3f} s after hisrig's first ACT_CMD went out: the commands do not reach it"

    def _receive_lag_note(self) -> str:
        """``"; the frames received lag ..."`` when this process reads the bus late (caller holds
        the lock), else ``""``.

        The lag is :meth:`BusClock.lag`: how far the newest frame lies behind the wall clock,
        from the least-delayed frame since the first.  Frames queued unread in this process (a
        receive path slower than the bus, or a starved host) show as a lag that grows.
        """
        if self.clock_mode != "wall":
            return ""
        lag = self.clock.lag()
        if not lag > _RECEIVE_LAG_NOTE_S:
            return ""
        return (
            f"; the frames received lag the bus by {lag:.3f} s: this process reads them slower than the "
            "bus sends them (a starved host, or an interface that parses slowly), or the bus server "
            "was not scheduled"
        )

    def _watchdog_cause(self, status: ActuatorStatus) -> str:
        """Which side was late when the servo's watchdog fired (caller holds the lock).

        The servo saw no command for ``status.command_age`` seconds before the status frame was
        stamped.  That interval is mapped onto this process's send times (the status arrived
        ``clock.now() - status.timestamp`` after it was stamped): when this process sent no
        ``ACT_CMD`` for most of it, its heartbeat was late (not scheduled: a starved host);
        otherwise the commands were delayed on the way (the bus, the adapter, the bus server).
        Where neither can be decided (no usable command age, or sends older than those kept),
        the note says so: a watchdog fault never ends without a word on its cause.
        """
        age = float(status.command_age)
        late = self._receive_lag_note()
        if not (math.isfinite(age) and age > 0):
            return (
                f": the servo's status reports a command age of {age!r} s, so which side was late "
                f"cannot be told from it{late}"
            )
        now = time.perf_counter()
        delay = max(0.0, self.clock.now() - float(status.timestamp)) if self.clock_mode == "wall" else 0.0
        lo, hi = now - delay - age, now - delay  # the servo's silence, on this process's clock
        recent = self._recent_sends
        if len(recent) == recent.maxlen and recent[0] > lo:  # the sends then are forgotten
            return (
                f": the servo saw no ACT_CMD for {age * 1e3:.1f} ms, longer than the {len(recent)} sends "
                f"this process keeps cover, so which side was late cannot be told{late}"
            )
        sends = [p for p in recent if lo <= p <= hi]
        own = float(np.diff(np.asarray([lo, *sends, hi])).max())
        if own >= 0.8 * age:
            return (
                f": hisrig's heartbeat was late, no ACT_CMD sent for {own * 1e3:.1f} ms of the "
                f"{age * 1e3:.1f} ms the servo saw none: this process was not scheduled in time "
                f"(a starved host; --rt-priority helps){late}"
            )
        return (
            f": hisrig sent ACT_CMD on time (longest gap {own * 1e3:.1f} ms) but the servo saw none for "
            f"{age * 1e3:.1f} ms: the commands were late by about {(age - own) * 1e3:.0f} ms on the way "
            f"(the bus, the adapter or the bus server){late}"
        )

    def on_error(self, exc: Exception) -> None:
        """:class:`can.Listener`: a bus read error (the notifier stops reading) is a fault."""
        with self._lock:
            self._set_fault(f"bus read failed: {exc}")

    # -- heartbeat ---------------------------------------------------------------------------
    def _heartbeat(self) -> None:
        period = self.cycle_s
        if self._realtime_priority is not None:
            from hisrig.io.rt_tuning import set_realtime_priority

            set_realtime_priority(self._realtime_priority, "actuator heartbeat thread")
        next_t = time.perf_counter()
        try:
            while not self._stopped.is_set():
                delay = next_t - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
                # decide after waking up: a late wake-up sends the cycles it missed (the newest
                # catch_up of them), each with the setpoint of its own cycle
                now = time.perf_counter()
                deadline = next_t
                skipped, next_t = heartbeat_schedule(deadline, now, period, catch_up=self._catch_up)
                n = round((next_t - deadline) / period) - skipped
                self._overruns += skipped
                with self._lock:
                    t_now = self.clock.now()
                    for k in range(n, 0, -1):  # the cycle k periods before the next deadline
                        if self._stopped.is_set():
                            break
                        self._tick_guarded(t_now - max(0.0, now - (next_t - k * period)))
        except Exception as err:  # a dead heartbeat must still leave the actuator disabled
            log.exception("actuator heartbeat failed")
            with self._lock:
                self._set_fault(f"heartbeat failed: {err!r}")
            self._force_disable()

    def _tick_guarded(self, t: float) -> None:
        """:meth:`_tick`; an exception is a fault (go safe), a repeated one disables directly."""
        # caller holds the lock
        try:
            self._tick(t)
        except Exception as err:
            self._tick_failures += 1
            log.exception("actuator heartbeat cycle failed (%d in a row)", self._tick_failures)
            self._set_fault(f"heartbeat failed: {err!r}")
            if self._tick_failures >= _TICK_FAILURES_FATAL:
                self._force_disable()
        else:
            self._tick_failures = 0

    def _status_age(self, t: float) -> float | None:
        if self._status is None:
            return None
        if self.clock_mode == "bus":
            return t - self._status.timestamp
        return time.perf_counter() - (self._status_perf or 0.0)

    def _tick(self, t: float) -> None:
        # caller holds the lock; t is the bus time of this cycle
        state = self._state
        if state == _STOPPED:
            return
        self._last_tick_t = t
        if state in (_RUNNING, _STOPPING):
            age = self._status_age(t)
            if age is not None and age > self.limits.status_timeout_s:
                self._set_fault(
                    f"ACT_STATUS stopped arriving: none for {age:.3f} s "
                    f"(status_timeout_s={self.limits.status_timeout_s}){self._receive_lag_note()}"
                )
                state = self._state
        if state == _STARTING:
            self._send(self._last_setpoint, False, t)
            return
        if state == _DISABLING:
            if self._send(self._last_setpoint, False, t):
                self._disable_left -= 1  # only frames that went out count
            if self._disable_left <= 0:
                self._finish()
                log.info("actuator disabled")
            elif self._consecutive_send_errors >= _SEND_GIVE_UP_AFTER:
                self._give_up(f"ACT_CMD sends failing: {self._consecutive_send_errors} refused in a row")
            return
        if state == _RUNNING:
            r = self._reference(t)
        else:  # stopping: ramp to the hold position, then disable
            r = self.hold_position
        # the limits hold on the frames that go out: a step whose frame is refused (or
        # interrupted) is undone, so the next frame continues from what the servo last got
        before = self._limiter.snapshot()
        sent = False
        try:
            y = self._limiter.step(r)
            y = min(max(y, -self.limits.stroke_m), self.limits.stroke_m)
            sent = self._send(y, True, t)
        finally:
            if not sent:
                self._limiter.restore(before)
        if not sent:
            if self._state == _STOPPING and self._consecutive_send_errors >= _SEND_GIVE_UP_AFTER:
                self._give_up(f"ACT_CMD sends failing: {self._consecutive_send_errors} refused in a row")
            return
        if self._state == _STOPPING and abs(y - self.hold_position) < _REST_TOLERANCE_M and self._limiter.at_rest:
            self._state = _DISABLING
            self._disable_left = self.disable_cycles
            self._enable = False

    def _reference(self, t: float) -> float:
        x = self._traj_x
        if x is None or self._traj_t is None:
            return self._target
        if self._traj_t0 is None:
            self._traj_t0 = t
        t_rel = t - self._traj_t0
        while self._cues and self._cues[0][0] <= t_rel + 1e-9:
            _, callback = self._cues.pop(0)
            try:
                callback(t)
            except Exception:
                log.exception("a trajectory cue failed")
        t_end = float(self._traj_t[-1])
        if t_rel >= t_end - 1e-9:
            value = float(x[-1])
            self._target = value
            self._traj_x = None
            for _, callback in self._cues:
                try:
                    callback(t)
                except Exception:
                    log.exception("a trajectory cue failed")
            self._cues = []
            self._traj_done.set()
            return value
        pos = t_rel / self._traj_dt
        k = int(pos)
        frac = pos - k
        if frac < 1e-9:
            return float(x[k])
        if frac > 1.0 - 1e-9:
            return float(x[k + 1])
        return float(x[k] + frac * (x[k + 1] - x[k]))

    def _send(self, setpoint: float, enable: bool, t: float) -> bool:
        """Send one ``ACT_CMD``; True when the bus took it (a refusal is counted, never raised)."""
        # the stamp is the send time (a late cycle's frame is stamped when it went out), and
        # never goes back, so a recording sorted by time keeps the order they were sent in
        if self.clock_mode == "wall":
            t = self.clock.now()
        t = max(t, self._last_tx_t)
        msg = self.codec.encode_command(setpoint, enable, timestamp=t)
        msg.channel = self._channel
        try:
            self.bus.send(msg)
        except Exception as err:  # noqa: BLE001 - CanError, OSError of socket interfaces, any bus bug
            self._send_errors += 1
            self._consecutive_send_errors += 1
            log.warning("ACT_CMD send failed: %r", err)
            if self._consecutive_send_errors >= _SEND_FAULT_AFTER and self._fault is None:
                self._set_fault(f"ACT_CMD sends failing: {err!r}")
            return False
        self._consecutive_send_errors = 0
        self._last_tx_t = t
        now = time.perf_counter()
        if self._first_tx is None:
            self._first_tx = (t, now)
        if self._last_send_perf is not None:
            iv = now - self._last_send_perf
            self._intervals.append(iv)
            self._iv_n += 1
            self._iv_sum += iv
            self._iv_sumsq += iv * iv
            self._iv_min = min(self._iv_min, iv)
            self._iv_max = max(self._iv_max, iv)
        self._last_send_perf = now
        self._recent_sends.append(now)
        self._frames_sent += 1
        self._last_setpoint = setpoint
        log.log(TX_LOGGING_LEVEL, "tx %s", msg)
        if self.on_tx is not None:
            try:
                self.on_tx(msg)
            except Exception:
                log.exception("on_tx callback failed")
        return True
