"""``hisrig check``: go on the healthy simulated rig, a named no-go with a stuck sensor, --json, errors."""

from __future__ import annotations

import json
import uuid

import pytest

from hisrig.cli import main
from hisrig.drivers.codec import FrameCodec

pytestmark = pytest.mark.timeout(180)
SIGNALS = FrameCodec().sensor_signals


def test_healthy_simulated_rig_is_go(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", "--simulated", "--duration", "1"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert lines[0] == "check of uts-half-car: 1.000 s of bus time"
    for name in SIGNALS:
        row = next(ln.split() for ln in lines if ln.split()[:1] == [name])
        assert row[1] == "go", row
    assert "alive counters: 0 frames missed" in lines and "error frames: 0" in lines
    assert any(ln.startswith("bus load: ") and ln.endswith("% of 1000 kbit/s") for ln in lines)
    assert any(
        ln.startswith("actuator: go: ")
        and "enabled on the heartbeat" in ln
        and ln.endswith("after the safe sequence holding")
        for ln in lines
    )
    assert lines[-1] == "GO"


def test_a_flat_lined_sensor_is_a_named_no_go(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["check", "--simulated", "--duration", "1", "--bus-kwargs", "faults=stuck=body_acc_left@0.3"]
    assert main(argv) == 1
    lines = capsys.readouterr().out.splitlines()
    row = next(ln for ln in lines if ln.split()[:1] == ["body_acc_left"])
    assert row.split()[1] == "NO-GO" and "flat line at " in row
    others = [ln.split()[0] for ln in lines if " NO-GO " in f" {ln} " and not ln.startswith("NO-GO")]
    assert others == ["body_acc_left"]
    assert lines[-2] == "NO-GO: 1 problem(s)"
    assert lines[-1].startswith("  body_acc_left: flat line at ") and "samples (0.7 s)" in lines[-1]


def test_json_document(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["check", "--simulated", "--duration", "0.5", "--json", "--bus-kwargs", "faults=stuck=road_right@0"]
    assert main(argv) == 1
    doc = json.loads(capsys.readouterr().out)
    assert set(doc) == {
        "go",
        "window_s",
        "signals",
        "alive_counters",
        "error_frames",
        "bus_load",
        "bitrate",
        "losses",
        "actuator",
        "thresholds",
        "problems",
        "rig",
        "simulated",
    }
    assert doc["go"] is False and doc["rig"] == "uts-half-car" and doc["simulated"] is True
    assert [s["name"] for s in doc["signals"]] == list(SIGNALS)
    sig = {s["name"]: s for s in doc["signals"]}
    assert set(sig["road_right"]) == {
        "name",
        "message",
        "unit",
        "go",
        "samples",
        "rate_hz",
        "expected_hz",
        "mean",
        "noise",
        "flat",
        "flat_run",
        "at_limit",
        "limit_share",
        "range",
        "resolution",
        "problems",
    }
    assert sig["road_right"]["go"] is False and sig["road_right"]["flat"] is True
    assert sig["road_right"]["noise"] == 0.0 and sig["road_right"]["unit"] == "m"
    assert all(s["go"] for n, s in sig.items() if n != "road_right")
    assert sig["oil_temperature"]["flat"] is None  # 5 samples: not judged
    assert doc["alive_counters"] == {"missed": 0, "per_id": {}, "repeats": {}}
    assert doc["actuator"]["go"] is True and doc["actuator"]["final_state"] == "holding"
    assert doc["problems"] == [p for s in doc["signals"] for p in (f"{s['name']}: {q}" for q in s["problems"])]
    assert 0.3 < doc["bus_load"] < 0.8 and doc["bitrate"] == 1_000_000
    assert doc["thresholds"]["flat_share"] == 0.25 and doc["thresholds"]["max_bus_load"] == 0.8


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["check"], "give a bus: --simulated, or -i IFACE -c CHANNEL"),
        (["check", "--simulated", "--duration", "0"], "--duration 0.0: must be a finite number of seconds > 0"),
        (["check", "--simulated", "--duration", "nan"], "--duration nan: must be a finite number of seconds > 0"),
        (["check", "--simulated", "--duration", "100"], "and at most 60 s"),
        (["check", "--simulated", "-i", "virtual", "-c", "x"], "--simulated and -i/-c are exclusive"),
        (["check", "--simulated", "--bus-kwargs", "faults=stuck=nosuch@0"], "nosuch: not a signal of the rig's DBC"),
        (["check", "--simulated", "--rig", "no-such-rig"], "no-such-rig"),
    ],
)
def test_bad_input_is_one_error_line(argv: list[str], match: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 1
    cap = capsys.readouterr()
    assert cap.out == ""
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and match in lines[0], cap.err


def test_a_silent_real_bus_names_every_signal_absent(capsys: pytest.CaptureFixture[str]) -> None:
    # python-can's virtual bus with nobody else on it: the wall-clock path, nothing to race
    channel = f"hisrig-check-{uuid.uuid4().hex}"
    assert main(["check", "-i", "virtual", "-c", channel, "--duration", "0.2", "--json"]) == 1
    doc = json.loads(capsys.readouterr().out)
    assert doc["simulated"] is False and doc["go"] is False
    assert [s["problems"] for s in doc["signals"]] == [
        [f"absent: no frame of {s['message']} (0x{FrameCodec().layout(s['message']).frame_id:03X}) in 0.2 s"]
        for s in doc["signals"]
    ]
    assert doc["actuator"]["status_frames"] == 0 and doc["actuator"]["final_state"] is None
    assert doc["problems"][-2:] == [
        "actuator: no ACT_STATUS received: the servo does not answer",
        "actuator: no ACT_STATUS (0x060) within startup_timeout_s=2.0 s",
    ]


def test_virtual_time_follows_every_way_of_pacing_the_simulated_bus() -> None:
    from argparse import Namespace

    from hisrig.cli._common import virtual_time

    assert virtual_time(Namespace(simulated=True, realtime=False))
    assert not virtual_time(Namespace(simulated=True, realtime=True))
    assert not virtual_time(Namespace(simulated=True, bus_kwargs={"realtime": 10}))
    assert virtual_time(Namespace(simulated=False, interface="hisrig_sim", bus_kwargs={"realtime": "false"}))
    assert not virtual_time(Namespace(simulated=False, interface="hisrig_sim", bus_kwargs={"realtime": True}))
    assert not virtual_time(Namespace(simulated=False, interface="pcan"))
