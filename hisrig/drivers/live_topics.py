"""The topics of the live view: CAN frames and test events as JSON messages, without networking.

:class:`LiveTopics` turns one CAN frame (decoded with the rig's :class:`~hisrig.drivers.codec.FrameCodec`,
the one decoder) or one event into ``(topic, message)``:

==========================  ===================================================================
topic                       message
==========================  ===================================================================
``/signals/<MESSAGE>``      one per frame of DBC message ``MESSAGE`` (sensor frames and the
                            ``ACT_CMD`` hisrig sends): ``timestamp`` ``{sec, nsec}`` and every
                            value signal in the DBC's (SI) unit; the recording's ``/signals``
                            schema
``/actuator/status``        one per ``ACT_STATUS`` frame: ``state`` (name), ``state_code``,
                            ``fault`` (code), ``fault_name``, ``position`` [m], ``command_age`` [s]
``/events``                 test steps, markers, bus-state changes: ``name``, ``timestamp_s``,
                            ``data`` (the recording's ``/events`` schema) plus ``timestamp``
==========================  ===================================================================

The topics and their JSON schemas are fixed by the DBC (:attr:`LiveTopics.schemas`), so a viewer
sees every topic before the first frame.  :mod:`hisrig.drivers.live_view` serves them.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, cast

import can

from hisrig.drivers.codec import STATUS_MESSAGE, FrameCodec
from hisrig.frames import ACTUATOR_FAULT_NAMES, ActuatorCommand, ActuatorStatus, SensorFrame
from hisrig.io.mcap_writer import _EVENT_SCHEMA, EVENTS_TOPIC, SIGNALS_PREFIX, _signal_schema
from hisrig.jsondoc import to_jsonable

__all__ = ["ACTUATOR_TOPIC", "EVENTS_TOPIC", "SIGNALS_PREFIX", "LiveTopics", "stamp"]

ACTUATOR_TOPIC = "/actuator/status"
"""Topic of the decoded ``ACT_STATUS`` frames."""

_STAMP_SCHEMA = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}

_ACTUATOR_SCHEMA: dict[str, Any] = {
    "title": "hisrig.actuator_status",
    "type": "object",
    "properties": {
        "timestamp": _STAMP_SCHEMA,
        "state": {"type": "string", "description": "DISABLED, ENABLED, HOLDING or FAULT"},
        "state_code": {"type": "integer", "description": "ACT_STATUS.actuator_state"},
        "fault": {"type": "integer", "description": "ACT_STATUS.actuator_fault (0: none)"},
        "fault_name": {"type": "string"},
        "position": {"type": "number", "description": "[m]"},
        "command_age": {"type": "number", "description": "time since the last ACT_CMD [s]"},
    },
}


def stamp(t_s: float) -> tuple[int, dict[str, int]]:
    """``(t_ns, {"sec": ..., "nsec": ...})`` of a time ``t_s`` [s] (the bus clock)."""
    t_ns = round(t_s * 1e9)
    return t_ns, {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


class LiveTopics:
    """The live view's topics of one CAN database.

    Parameters
    ----------
    codec : FrameCodec
        The rig's codec: its DBC names the topics and decodes the frames.

    Attributes
    ----------
    schemas : dict of str to dict
        Topic -> JSON schema (the ``/signals/*`` topics, :data:`ACTUATOR_TOPIC`,
        :data:`EVENTS_TOPIC`).
    """

    def __init__(self, codec: FrameCodec) -> None:
        self.codec = codec
        self.schemas: dict[str, dict[str, Any]] = {}
        self._topic: dict[int, str] = {}  # arbitration id -> topic
        for arb_id, lay in codec.layouts.items():
            if lay.name == STATUS_MESSAGE:
                self._topic[arb_id] = ACTUATOR_TOPIC
                continue
            topic = SIGNALS_PREFIX + lay.name
            self._topic[arb_id] = topic
            schema = _signal_schema(lay)
            props = {k: v for k, v in schema["properties"].items() if k not in ("channel", "alive_counter")}
            self.schemas[topic] = {**schema, "properties": props}
        self.schemas[ACTUATOR_TOPIC] = _ACTUATOR_SCHEMA
        self.schemas[EVENTS_TOPIC] = {
            **_EVENT_SCHEMA,
            "properties": {**cast(dict[str, Any], _EVENT_SCHEMA["properties"]), "timestamp": _STAMP_SCHEMA},
        }

    def topic_of(self, arbitration_id: int) -> str | None:
        """The topic of frames with ``arbitration_id`` (None: not in the DBC)."""
        return self._topic.get(arbitration_id)

    def frame(self, msg: can.Message) -> tuple[str, int, dict[str, Any]] | None:
        """``(topic, t_ns, message)`` of one CAN frame; None for an id the DBC does not define.

        Raises
        ------
        FrameDecodeError
            A frame of a DBC id that does not decode (wrong DLC, error or remote frame).
        """
        topic = self._topic.get(msg.arbitration_id)
        if topic is None:
            return None
        decoded = self.codec.decode(msg)
        t_ns, ts = stamp(msg.timestamp)
        if isinstance(decoded, SensorFrame):
            return topic, t_ns, {"timestamp": ts, **decoded.signals}
        if isinstance(decoded, ActuatorStatus):
            return topic, t_ns, {
                "timestamp": ts,
                "state": decoded.state.name,
                "state_code": int(decoded.state),
                "fault": decoded.fault,
                "fault_name": ACTUATOR_FAULT_NAMES.get(decoded.fault, f"code {decoded.fault}"),
                "position": decoded.position,
                "command_age": decoded.command_age,
            }
        if isinstance(decoded, ActuatorCommand):
            return topic, t_ns, {"timestamp": ts, "actuator_setpoint": decoded.setpoint, "enable": int(decoded.enable)}
        return None

    @staticmethod
    def event(name: str, t_s: float, data: Mapping[str, Any]) -> tuple[str, int, dict[str, Any]]:
        """``(topic, t_ns, message)`` of an event ``name`` at ``t_s`` [s] with ``data``."""
        t_ns, ts = stamp(t_s)
        return EVENTS_TOPIC, t_ns, {"name": str(name), "timestamp_s": float(t_s), "timestamp": ts,
                                    "data": to_jsonable(dict(data))}
