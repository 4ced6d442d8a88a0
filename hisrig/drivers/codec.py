"""CAN frames of the rig <-> decoded records, through the rig's DBC.

:class:`FrameCodec` loads the rig's CAN database once and keeps, per message, its layout and its
scalar codec (:class:`hisrig.io.dbc.MessageCodec`: generated code for little-endian integer
signals, cantools' codec otherwise).
Decoding is strict by default, like cantools' ``decode(..., allow_truncated=False)``:

* an identifier the DBC does not define raises :class:`~hisrig.errors.FrameDecodeError` naming
  the id (opt out with ``allow_unknown=True``: such frames decode to ``None``);
* a payload whose length differs from the DBC's raises :class:`~hisrig.errors.FrameDecodeError`
  naming the expected and the actual DLC (opt out with ``allow_dlc_mismatch=True``: short
  frames then decode the signals that fit, long frames ignore the excess bytes).

The codec keeps the transmit counters of the frames hisrig sends (``ACT_CMD``); the received
counters are checked by :class:`hisrig.io.losses.LossAccount`.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import can
import cantools
import cantools.database

from hisrig.drivers._message import message
from hisrig.errors import DriverInitializationError, FrameDecodeError, SetpointError
from hisrig.frames import ActuatorCommand, ActuatorState, ActuatorStatus, Frame, SensorFrame
from hisrig.io.dbc import ALIVE_COUNTER, DbcLayout, MessageCodec, MessageLayout
from hisrig.model.params import RigParams, load_rig, resolve_dbc_path

__all__ = [
    "ALIVE_COUNTER",
    "COMMAND_MESSAGE",
    "STATUS_MESSAGE",
    "FrameCodec",
    "MessageLayout",
]

log = logging.getLogger(__name__)

COMMAND_MESSAGE = "ACT_CMD"
"""DBC message name of the actuator command sent by hisrig."""
STATUS_MESSAGE = "ACT_STATUS"
"""DBC message name of the servo controller status."""

_ALIVE_MODULO = 256

MessageKind = Literal["sensor", "command", "status"]


class FrameCodec:
    """Encode and decode the rig's CAN frames with its DBC.

    Parameters
    ----------
    dbc : str, Path or cantools Database, optional
        The CAN database.  Default: the DBC of ``rig`` (or of the embedded ``uts-half-car``).
    rig : RigParams, optional
        Rig whose ``can.dbc`` to load when ``dbc`` is not given.
    allow_unknown : bool
        Decode frames with identifiers the DBC does not define to ``None`` instead of raising.
    allow_dlc_mismatch : bool
        Accept payloads shorter or longer than the DBC's length.

    Raises
    ------
    DriverInitializationError
        When the DBC cannot be loaded or lacks the ``ACT_CMD`` / ``ACT_STATUS`` messages.

    Examples
    --------
    >>> codec = FrameCodec()
    >>> msg = codec.encode_command(0.001, enable=True, timestamp=1.0)
    >>> codec.decode(msg).setpoint
    0.001
    """

    def __init__(
        self,
        dbc: str | Path | cantools.database.Database | None = None,
        *,
        rig: RigParams | None = None,
        allow_unknown: bool = False,
        allow_dlc_mismatch: bool = False,
    ) -> None:
        if dbc is None:
            dbc = resolve_dbc_path(rig if rig is not None else load_rig("uts-half-car"))
        loaded: Any
        if isinstance(dbc, cantools.database.Database):
            loaded = dbc
            self.dbc_path: Path | None = None
        else:
            self.dbc_path = Path(dbc)
            try:
                loaded = cantools.database.load_file(str(dbc), strict=True)
            except (OSError, cantools.database.UnsupportedDatabaseFormatError) as err:
                raise DriverInitializationError(f"cannot load the CAN database {dbc=}: {err}") from err
        if not isinstance(loaded, cantools.database.Database):
            raise DriverInitializationError(f"{dbc=} is not a CAN database")
        db: cantools.database.Database = loaded
        self.database = db
        self.allow_unknown = allow_unknown
        self.allow_dlc_mismatch = allow_dlc_mismatch
        self.dbc = DbcLayout.from_database(db)
        self._codecs: dict[int, MessageCodec] = {}
        self._layouts: dict[int, MessageLayout] = {}
        self._kinds: dict[int, MessageKind] = {}
        self._by_name: dict[str, int] = {}
        for lay in self.dbc.messages.values():
            arb_id = lay.frame_id
            self._codecs[arb_id] = self.dbc.codec(lay)
            self._layouts[arb_id] = lay
            self._kinds[arb_id] = (
                "command" if lay.name == COMMAND_MESSAGE else "status" if lay.name == STATUS_MESSAGE else "sensor"
            )
            self._by_name[lay.name] = arb_id
        for required in (COMMAND_MESSAGE, STATUS_MESSAGE):
            if required not in self._by_name:
                raise DriverInitializationError(f"the CAN database has no {required} message")
        self.command_id = self._by_name[COMMAND_MESSAGE]
        self.status_id = self._by_name[STATUS_MESSAGE]
        self._tx_counters: dict[int, int] = {}
        self._tx_lock = threading.Lock()

    # -- description -------------------------------------------------------------------------
    @classmethod
    def from_rig(cls, rig: RigParams, **kwargs: Any) -> FrameCodec:
        """The codec for ``rig``'s CAN database (keyword options as for the constructor)."""
        return cls(resolve_dbc_path(rig), **kwargs)

    @property
    def layouts(self) -> Mapping[int, MessageLayout]:
        """Identifier -> :class:`MessageLayout` of every DBC message."""
        return self._layouts

    @property
    def sensor_ids(self) -> tuple[int, ...]:
        """Identifiers of the sensor messages."""
        return tuple(i for i, kind in self._kinds.items() if kind == "sensor")

    @property
    def sensor_signals(self) -> tuple[str, ...]:
        """Canonical names of every sensor signal (alive counters excluded)."""
        return tuple(s for i in self.sensor_ids for s in self._layouts[i].value_names)

    def kind(self, key: int | str) -> MessageKind:
        """``"command"`` (``ACT_CMD``), ``"status"`` (``ACT_STATUS``) or ``"sensor"`` (the others)."""
        return self._kinds[self._resolve(key)]

    def message_codec(self, key: int | str) -> MessageCodec:
        """The scalar :class:`~hisrig.io.dbc.MessageCodec` of a message by identifier or name."""
        return self._codecs[self._resolve(key)]

    def layout(self, key: int | str) -> MessageLayout:
        """Layout of a message by identifier or name."""
        arb_id = self._resolve(key)
        return self._layouts[arb_id]

    def cycle_time_s(self, key: int | str) -> float | None:
        """``GenMsgCycleTime`` of a message [s] (None when not periodic)."""
        return self.layout(key).cycle_time_s

    def resolution(self, key: int | str, signal: str) -> float:
        """Scale factor (one LSB) of ``signal`` in message ``key``, in the signal's unit."""
        return self._layouts[self._resolve(key)].signal(signal).scale

    def _resolve(self, key: int | str) -> int:
        if isinstance(key, str):
            if key not in self._by_name:
                raise FrameDecodeError(f"message {key!r} is not in the CAN database; known: {sorted(self._by_name)}")
            return self._by_name[key]
        if key not in self._layouts:
            raise FrameDecodeError(f"arbitration_id=0x{key:03X} is not in the CAN database")
        return key

    # -- decoding ----------------------------------------------------------------------------
    def decode_signals(self, msg: can.Message) -> dict[str, float | int] | None:
        """All signals of one frame (alive counter included, SI); None for an allowed unknown id.

        Raises
        ------
        FrameDecodeError
            Unknown identifier (unless ``allow_unknown``), wrong DLC (unless
            ``allow_dlc_mismatch``), a remote or error frame, or a payload cantools rejects.
        """
        arb_id = msg.arbitration_id
        codec = self._codecs.get(arb_id)
        if codec is None:
            if self.allow_unknown:
                return None
            raise FrameDecodeError(f"arbitration_id=0x{arb_id:03X} is not in the CAN database")
        m = codec.message
        if msg.is_error_frame or msg.is_remote_frame:
            what = "an error frame" if msg.is_error_frame else "a remote frame"
            raise FrameDecodeError(f"arbitration_id=0x{arb_id:03X} ({m.name}) is {what}, not a data frame")
        data = bytes(msg.data)
        if len(data) != m.length:
            if not self.allow_dlc_mismatch:
                raise FrameDecodeError(
                    f"arbitration_id=0x{arb_id:03X} ({m.name}): expected dlc={m.length}, got dlc={len(data)}"
                )
        elif codec.decode_exact is not None:
            return codec.decode_exact(data)
        try:
            decoded = m.decode(
                data,
                decode_choices=False,
                scaling=True,
                allow_truncated=self.allow_dlc_mismatch,
                allow_excess=True,
            )
        except (cantools.database.DecodeError, ValueError) as err:
            raise FrameDecodeError(f"arbitration_id=0x{arb_id:03X} ({m.name}): cannot decode: {err}") from err
        return dict(decoded)

    def decode(self, msg: can.Message) -> Frame | None:
        """One CAN frame as a SensorFrame, ActuatorCommand or ActuatorStatus.

        Returns None only for an unknown identifier when ``allow_unknown`` is set.

        Raises
        ------
        FrameDecodeError
            As :meth:`decode_signals`; also an ``actuator_state`` outside the known states.
        """
        arb_id = msg.arbitration_id
        kind = self._kinds.get(arb_id)
        if kind == "sensor":  # the hot path: generated decoder, no dict copies
            codec = self._codecs[arb_id]
            decode = codec.decode_values
            data = msg.data
            if (
                decode is not None
                and len(data) == codec.layout.length
                and not msg.is_error_frame
                and not msg.is_remote_frame
            ):
                signals, alive_raw = decode(bytes(data))
                return SensorFrame(float(msg.timestamp), arb_id, codec.layout.name, signals, alive_raw)
        values = self.decode_signals(msg)
        if values is None:
            return None
        lay = self._layouts[msg.arbitration_id]
        kind = self._kinds[msg.arbitration_id]
        counter = values.pop(ALIVE_COUNTER, None)
        alive = None if counter is None else int(counter)
        if kind == "sensor":
            return SensorFrame(
                timestamp=float(msg.timestamp),
                arbitration_id=msg.arbitration_id,
                name=lay.name,
                signals={k: float(v) for k, v in values.items()},
                alive_counter=alive,
            )
        if kind == "command":
            return ActuatorCommand(
                timestamp=float(msg.timestamp),
                setpoint=float(values.get("actuator_setpoint", 0.0)),
                enable=bool(values.get("enable", 0)),
                alive_counter=alive or 0,
            )
        raw_state = int(values.get("actuator_state", 0))
        try:
            state = ActuatorState(raw_state)
        except ValueError as err:
            raise FrameDecodeError(
                f"arbitration_id=0x{msg.arbitration_id:03X} ({lay.name}): "
                f"actuator_state={raw_state} "
                f"is not one of {[s.value for s in ActuatorState]}"
            ) from err
        return ActuatorStatus(
            timestamp=float(msg.timestamp),
            state=state,
            fault=int(values.get("actuator_fault", 0)),
            position=float(values.get("actuator_position", 0.0)),
            command_age=float(values.get("actuator_command_age", 0.0)),
            alive_counter=alive or 0,
        )

    # -- encoding ----------------------------------------------------------------------------
    def encode_signals(
        self, key: int | str, signals: Mapping[str, float | int], *, timestamp: float = 0.0
    ) -> can.Message:
        """A CAN frame of message ``key`` (id or name) from SI signal values.

        Every signal of the message must be given (the alive counter included).

        Raises
        ------
        ValueError
            A missing signal or a value outside the DBC range (names the signal and range).
        """
        arb_id = self._resolve(key)
        m = self._codecs[arb_id].message
        try:
            data = m.encode(dict(signals), scaling=True, padding=False, strict=True)
        except (cantools.database.EncodeError, KeyError, ValueError) as err:
            raise ValueError(f"cannot encode {m.name} (0x{arb_id:03X}) from {dict(signals)}: {err}") from err
        return message(timestamp, arb_id, bool(m.is_extended_frame), bytes(data), None, True, False, False)

    def next_alive(self, key: int | str) -> int:
        """Next transmit alive counter of message ``key`` (0, 1, ..., 255, 0, ...); thread-safe."""
        arb_id = self._resolve(key)
        with self._tx_lock:
            c = self._tx_counters.get(arb_id, -1)
            c = (c + 1) % _ALIVE_MODULO
            self._tx_counters[arb_id] = c
        return c

    def encode_command(self, setpoint: float, enable: bool, *, timestamp: float = 0.0) -> can.Message:
        """An ``ACT_CMD`` frame with the next alive counter.

        Parameters
        ----------
        setpoint : float
            Wheel-pad position setpoint [m].
        enable : bool
            Follow the setpoint (True) or disable (False).
        timestamp : float
            Timestamp given to the message [s] (bus clock); logging uses it.

        Raises
        ------
        SetpointError
            A setpoint outside the DBC's signal range (the commander's stroke limit is tighter).
        """
        fast = self._command_fast
        if fast is None:
            fast = self._command_fast = self._build_command_fast()
        if fast:  # the 2 ms hot path: range, alive counter and payload without lookups or dicts
            lo, hi, encode, cid, ext = fast
            if not (lo <= setpoint <= hi):
                raise SetpointError(f"{setpoint=} [m] outside the ACT_CMD range [{lo}, {hi}] [m]")
            counters = self._tx_counters
            with self._tx_lock:
                c = (counters.get(cid, -1) + 1) % _ALIVE_MODULO
                counters[cid] = c
            data = encode(setpoint, 1 if enable else 0, c)
            return message(timestamp, cid, ext, data, None, True, False, False)  # Message(...), faster
        codec = self._codecs[self.command_id]
        sig = codec.layout.signal("actuator_setpoint")
        if not (sig.minimum <= setpoint <= sig.maximum):  # type: ignore[operator]
            raise SetpointError(f"{setpoint=} [m] outside the ACT_CMD range [{sig.minimum}, {sig.maximum}] [m]")
        values = {
            "actuator_setpoint": setpoint,
            "enable": int(bool(enable)),
            ALIVE_COUNTER: self.next_alive(self.command_id),
        }
        return self.encode_signals(self.command_id, values, timestamp=timestamp)

    _command_fast: tuple[Any, ...] | None = None  # see _build_command_fast; () when not available

    def _build_command_fast(self) -> tuple[Any, ...]:
        """``(min, max, encode(setpoint, enable, alive), id, extended)`` of ``ACT_CMD``, or ``()``
        when its signals are not exactly those three or its codec is not generated."""
        codec = self._codecs[self.command_id]
        names = ("actuator_setpoint", "enable", ALIVE_COUNTER)
        if not codec.compiled or sorted(codec.layout.signal_names) != sorted(names):
            return ()
        sig = codec.layout.signal("actuator_setpoint")
        if sig.minimum is None or sig.maximum is None:
            return ()
        return (sig.minimum, sig.maximum, codec.encoder(names), self.command_id, codec.layout.extended)

    def encode(self, frame: Frame) -> can.Message:
        """The CAN frame of a decoded record (inverse of :meth:`decode`, up to quantisation)."""
        if isinstance(frame, SensorFrame):
            values: dict[str, float | int] = dict(frame.signals)
            if self._layouts[self._resolve(frame.arbitration_id)].has_alive_counter:
                values[ALIVE_COUNTER] = frame.alive_counter or 0
            return self.encode_signals(frame.arbitration_id, values, timestamp=frame.timestamp)
        if isinstance(frame, ActuatorCommand):
            values = {
                "actuator_setpoint": frame.setpoint,
                "enable": int(frame.enable),
                ALIVE_COUNTER: frame.alive_counter,
            }
            return self.encode_signals(self.command_id, values, timestamp=frame.timestamp)
        values = {
            "actuator_state": int(frame.state),
            "actuator_fault": frame.fault,
            "actuator_position": frame.position,
            "actuator_command_age": frame.command_age,
            ALIVE_COUNTER: frame.alive_counter,
        }
        return self.encode_signals(self.status_id, values, timestamp=frame.timestamp)
