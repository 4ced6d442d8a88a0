"""Fixtures of the io tests: synthetic rig frames built with the DBC (cantools encode)."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from hisrig.model.params import load_rig, resolve_dbc_path

SENSOR_MESSAGES = ("RIG_ROAD", "RIG_BODY_DISP", "RIG_BODY_ACC", "RIG_PRESS_LEFT", "RIG_PRESS_RIGHT")


@pytest.fixture(scope="session")
def rig():
    return load_rig("uts-half-car")


@pytest.fixture(scope="session")
def dbc_path(rig) -> Path:
    return resolve_dbc_path(rig)


@pytest.fixture(scope="session")
def db(dbc_path):
    return cantools.database.load_file(str(dbc_path))


def signal_value(name: str, t: float, k: int) -> float:
    """A smooth physical value for signal ``name`` at time ``t``."""
    if name == "alive_counter":
        return float(k % 256)
    if name.startswith("pressure"):
        return 2.0e6 + 1.0e5 * np.sin(2 * np.pi * 3.0 * t)
    if name.startswith("body_acc"):
        return 5.0 * np.sin(2 * np.pi * 7.0 * t)
    if name == "actuator_force":
        return float(round(1000.0 * np.sin(2 * np.pi * 2.0 * t)))
    if name == "oil_temperature":
        return 40.0
    return 0.01 * np.sin(2 * np.pi * 1.5 * t)


@pytest.fixture(scope="session")
def make_messages(db) -> Callable[..., list[can.Message]]:
    """``make_messages(n_cycles, rate_hz=1000, t0=0.0, names=SENSOR_MESSAGES, skip=())``."""
    cache: dict[tuple, list[can.Message]] = {}

    def make(
        n_cycles: int,
        rate_hz: float = 1000.0,
        t0: float = 0.0,
        names: tuple[str, ...] = SENSOR_MESSAGES,
        skip: tuple[int, ...] = (),
        channel: object = "rig0",
    ) -> list[can.Message]:
        key = (n_cycles, rate_hz, t0, names, skip, channel)
        if key in cache:
            return list(cache[key])
        out = []
        for k in range(n_cycles):
            if k in skip:
                continue
            t = t0 + k / rate_hz
            for j, name in enumerate(names):
                m = db.get_message_by_name(name)
                vals = {s.name: signal_value(s.name, t, k) for s in m.signals}
                out.append(
                    can.Message(
                        timestamp=t + j * 20e-6,
                        arbitration_id=m.frame_id,
                        is_extended_id=False,
                        data=m.encode(vals),
                        channel=channel,
                    )
                )
        cache[key] = out
        return list(out)

    return make


@pytest.fixture(scope="session")
def shared_logs() -> Path:
    env = os.environ.get("HISRIG_SHARED")
    base = Path(env) if env else Path(__file__).resolve().parents[2].parent / "shared"
    logs = base / "data" / "python-can-logs"
    if not logs.is_dir():
        pytest.skip(f"shared reference logs not found at {logs} (set HISRIG_SHARED)")
    return logs


def same_message(a: can.Message, b: can.Message, *, ts_tol: float = 0.0) -> list[str]:
    """Fields in which two python-can messages differ (empty when equal)."""
    diffs = []
    if ts_tol == 0.0:
        if a.timestamp != b.timestamp:
            diffs.append(f"timestamp {a.timestamp!r} != {b.timestamp!r}")
    elif abs(a.timestamp - b.timestamp) > ts_tol:
        diffs.append(f"timestamp {a.timestamp!r} != {b.timestamp!r}")
    for f in (
        "arbitration_id",
        "is_extended_id",
        "is_remote_frame",
        "is_error_frame",
        "dlc",
        "is_fd",
        "bitrate_switch",
        "error_state_indicator",
        "is_rx",
        "channel",
    ):
        if getattr(a, f) != getattr(b, f):
            diffs.append(f"{f} {getattr(a, f)!r} != {getattr(b, f)!r}")
    if bytes(a.data) != bytes(b.data):
        diffs.append(f"data {bytes(a.data).hex()} != {bytes(b.data).hex()}")
    return diffs


@pytest.fixture(scope="session")
def same() -> Callable[..., list[str]]:
    return same_message
