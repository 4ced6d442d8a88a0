"""``hisrig record``: the simulated sine run of the contract, bus flags, errors, SIGTERM."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import can
import numpy as np
import pytest
from _cli_doubles import oil_frames_on_virtual_bus

from hisrig.cli import main
from hisrig.drivers.codec import FrameCodec
from hisrig.frames import ActuatorCommand

pytestmark = pytest.mark.timeout(180)
CODEC = FrameCodec()


def test_simulated_sine_recording_reads_back(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from hisrig.io import open_recording

    out = tmp_path / "x.mcap"
    argv = ["record", "--simulated", "--test", "sine", "--amplitude", "0.002", "--frequency", "2"]
    argv += ["--duration", "2", "--out", str(out), "--meta", "specimen=S7", "--json"]
    assert main(argv) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["test"] == "sine" and doc["simulated"] is True and doc["dropped"] == 0
    assert doc["parameters"]["frequency_hz"] == 2.0 and doc["metadata"] == {"specimen": "S7"}
    assert doc["actuator"]["fault"] is None and doc["actuator"]["velocity_limited"] == 0

    rec = open_recording(out)
    assert len(rec.frames) == doc["frames"]
    events = [e["name"] for e in rec.events]
    for name in ("actuator_enabled", "settle", "excitation_start", "steady", "ramp_out", "excitation_end", "end"):
        assert name in events
    ex = next(e for e in rec.events if e["name"] == "excitation_start")
    assert ex["data"]["frequency_hz"] == 2.0
    run = rec.metadata["run"]
    assert run["test"] == "sine" and json.loads(run["parameters"])["amplitude_m"] == 0.002
    assert run["rig"] == "uts-half-car" and rec.metadata["user"]["specimen"] == "S7"
    sig = rec.signals()
    # the pad followed the commanded sine
    assert sig["actuator_setpoint"].abs().max() == pytest.approx(0.002, rel=1e-3)
    assert sig["road_left"].abs().max() == pytest.approx(0.002, rel=0.1)
    tx = rec.frames[rec.frames["direction"] == 1]
    assert len(tx) == doc["frames_tx"] and np.all(tx["arbitration_id"] == CODEC.command_id)
    last = CODEC.decode(
        can.Message(arbitration_id=int(tx[-1]["arbitration_id"]), data=bytes(tx[-1]["data"][:8]), is_extended_id=False)
    )
    assert isinstance(last, ActuatorCommand) and not last.enable


def test_simulated_multisine_recording_marks_periods_and_gives_the_bla(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from hisrig.io import open_recording

    out = tmp_path / "ms.mcap"
    argv = ["record", "--simulated", "--test", "multisine", "--amplitude", "0.001", "--f-start", "1",
            "--f-end", "6", "--period", "1", "--periods", "2", "--realisations", "2", "--ramp", "0.2",
            "--out", str(out), "--json"]
    assert main(argv) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["test"] == "multisine" and doc["parameters"]["realisations"] == 2
    rec = open_recording(out)
    per = [e for e in rec.events if e["name"] == "period"]
    assert len(per) == 2 * 3 and sum(e["data"]["transient"] for e in per) == 2
    assert [e["data"]["realisation"] for e in per] == [0, 0, 0, 1, 1, 1]
    assert main(["identify", "transmissibility", str(out), "--output", "body_disp_left", "--json"]) == 0
    tr = json.loads(capsys.readouterr().out)
    assert tr["estimator"] == "BLA" and tr["periodic"]["n_realisations"] == 2
    assert tr["f_hz"] == pytest.approx([1.0, 3.0, 5.0], rel=1e-12)
    entry = tr["outputs"]["body_disp_left"]
    assert len(entry["noise_std"]) == len(entry["distortion_std"]) == 3


def test_passive_recording_on_virtual_bus(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    channel = f"cli-{uuid.uuid4().hex}"
    out = tmp_path / "passive.mcap"
    with oil_frames_on_virtual_bus(channel):
        rc = main(["record", "-i", "virtual", "-c", channel, "--duration", "0.5", "--out", str(out), "--json"])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["test"] is None and doc["frames_tx"] == 0 and doc["frames_rx"] > 50
    # a wall-clock duration: at least what was asked; how much longer depends on the machine's load
    assert doc["duration_s"] >= 0.45
    assert doc["stream"]["per_id"]["0x180"]["missing"] == 0
    assert out.exists()


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--simulated", "--test", "sine", "--amplitude", "0.08"], "stroke"),
        (["--simulated", "--test", "sine", "--frequency", "40", "--amplitude", "0.005"], "velocity"),
        (["--simulated", "-i", "virtual", "-c", "x"], "exclusive"),
        (["--duration", "1"], "give a bus"),
        (["--simulated", "--test", "sweep", "--frequency", "3"], "f-start"),
        (["--simulated", "--meta", "novalue"], "KEY=VALUE"),
    ],
)
def test_errors_are_reported_before_anything_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], match: str
) -> None:
    out = tmp_path / "bad.mcap"
    assert main(["record", "--out", str(out), *argv]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and match in err
    assert not out.exists()


def test_sigterm_during_simulated_run_goes_safe_and_finishes_file(tmp_path: Path) -> None:
    from hisrig.io import open_recording

    out = tmp_path / "term.mcap"
    cmd = [sys.executable, "-m", "hisrig", "record", "--simulated", "--test", "sine"]  # virtual time
    cmd += ["--amplitude", "0.003", "--frequency", "1", "--duration", "30", "--out", str(out), "--json"]
    with subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) as proc:
        try:
            deadline = time.time() + 60
            while time.time() < deadline and (not out.exists() or out.stat().st_size < 20_000):
                time.sleep(0.1)  # the writer flushes every second: the run is under way
            time.sleep(1.0)
            proc.send_signal(signal.SIGUSR1)  # an operator marker
            time.sleep(0.5)
            proc.send_signal(signal.SIGTERM)
            _, stderr = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == 143, stderr
    rec = open_recording(out)
    markers = [e for e in rec.events if e["name"] == "marker"]
    assert len(markers) == 1 and markers[0]["data"] == {"index": 1, "source": "SIGUSR1"}
    assert not rec.losses["file_damage"]["truncated"]
    tx = rec.frames[rec.frames["direction"] == 1]
    cmds = [
        CODEC.decode(
            can.Message(arbitration_id=int(f["arbitration_id"]), data=bytes(f["data"][:8]), is_extended_id=False)
        )
        for f in tx
    ]
    assert all(isinstance(c, ActuatorCommand) for c in cmds)
    on = [c for c in cmds if c.enable]  # type: ignore[union-attr]
    assert max(abs(c.setpoint) for c in on) > 1e-4  # it was moving
    assert not cmds[-1].enable and abs(cmds[-1].setpoint) < 2e-6  # type: ignore[union-attr]
    last_on = max(i for i, c in enumerate(cmds) if c.enable)  # type: ignore[union-attr]
    assert abs(cmds[last_on].setpoint) < 2e-6  # type: ignore[union-attr]


def test_hisrig_sim_through_python_can_flags_uses_bus_clock(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "flags.mcap"
    argv = ["record", "-i", "hisrig_sim", "-c", "rig0", "--test", "idle", "--duration", "0.5"]
    assert main([*argv, "--out", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["simulated"] is False and doc["actuator"]["fault"] is None
    # virtual time: the heartbeat is exact, one command per 2 ms of simulated time
    assert doc["actuator"]["overruns"] == 0
    assert doc["frames_tx"] == pytest.approx(doc["duration_s"] / 0.002, abs=3)
