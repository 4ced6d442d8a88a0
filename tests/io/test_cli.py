"""The io commands (info, convert, export, recover, replay) and RecordedBus."""

from __future__ import annotations

import json
import time

import can
import numpy as np
import pandas as pd
import pytest

from hisrig.cli import main
from hisrig.io import open_recording
from hisrig.io.mcap_writer import McapCanWriter


@pytest.fixture(scope="module")
def rec_path(tmp_path_factory, make_messages, rig):
    path = tmp_path_factory.mktemp("cli") / "c.mcap"
    with McapCanWriter(path, rig=rig, metadata={"test": {"kind": "cli"}}) as w:
        for m in make_messages(500):
            w.write(m)
    return path


def test_info_json_contract_keys(rec_path, capsys):
    assert main(["info", str(rec_path), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    for key in ("frames", "duration_s", "dropped", "topics", "metadata"):
        assert key in doc
    assert doc["frames"] == 2500 and doc["dropped"] == 0
    assert doc["duration_s"] == pytest.approx(0.499 + 80e-6)
    assert doc["metadata"]["test"] == {"kind": "cli"}
    assert doc["rates_hz"]["0x100"]["rate_hz"] == pytest.approx(500 / doc["duration_s"])
    # 5 frames of 7 bytes per ms: 5 * (47 + 56) bits / 1 ms at 1 Mbit/s
    assert doc["bus_load_percent"] == pytest.approx(51.5, rel=0.01)
    assert "rig.toml" in doc["attachments"]


def test_info_text_and_python_can_log(rec_path, tmp_path, capsys):
    assert main(["info", str(rec_path)]) == 0
    assert "RIG_ROAD" in capsys.readouterr().out
    blf = tmp_path / "c.blf"
    assert main(["convert", str(rec_path), str(blf)]) == 0
    capsys.readouterr()
    assert main(["info", str(blf), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["frames"] == 2500


def test_convert_export_round_trip(rec_path, tmp_path, capsys):
    asc = tmp_path / "c.asc"
    assert main(["convert", str(rec_path), str(asc), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["frames"] == 2500
    back = tmp_path / "back.mcap"
    assert main(["convert", str(asc), str(back), "--rig", "uts-half-car"]) == 0
    with open_recording(back) as rec:
        assert rec.rig is not None and len(rec.frames) == 2500
    pq = tmp_path / "s.parquet"
    csv = tmp_path / "s.csv"
    assert main(["export", str(rec_path), "--out", str(pq)]) == 0
    assert main(["export", str(rec_path), "--out", str(csv), "--start", "0.1", "--end", "0.2"]) == 0
    a = pd.read_parquet(pq)
    b = pd.read_csv(csv, index_col="time")
    with open_recording(rec_path) as rec:
        df = rec.signals()
    pd.testing.assert_frame_equal(a, df, check_like=True)
    assert len(b) == 100 and list(b.columns) == list(df.columns)
    np.testing.assert_allclose(b.to_numpy(), df.loc[0.1:0.1999].to_numpy(), rtol=1e-8)


def test_cli_errors_are_clear(tmp_path, capsys):
    assert main(["export", str(tmp_path / "missing.mcap"), "--out", str(tmp_path / "x.csv")]) == 1
    assert "error:" in capsys.readouterr().err
    assert main(["convert", str(tmp_path / "missing.mcap"), str(tmp_path / "x.blf")]) == 1


def test_replay_onto_a_virtual_bus(rec_path, capsys):
    with can.Bus("io-replay", interface="virtual") as rx:
        assert main(["replay", str(rec_path), "-i", "virtual", "-c", "io-replay", "--speed", "0", "--json"]) == 0
        got = []
        while (m := rx.recv(timeout=0.2)) is not None:
            got.append(m)
    doc = json.loads(capsys.readouterr().out)
    assert doc["sent"] == 2500 == len(got)
    with open_recording(rec_path) as rec:
        np.testing.assert_array_equal([m.arbitration_id for m in got], rec.frames["arbitration_id"])
        assert [bytes(m.data) for m in got[:5]] == [bytes(r["data"][: r["length"]]) for r in rec.frames[:5]]


def test_replay_keeps_original_timing(tmp_path):
    path = tmp_path / "t.mcap"
    with McapCanWriter(path) as w:
        for k in range(11):
            w.on_message_received(
                can.Message(timestamp=100.0 + 0.02 * k, arbitration_id=1, is_extended_id=False, data=b"\x00")
            )
    with can.Bus("io-replay-t", interface="virtual") as rx:
        t0 = time.perf_counter()
        assert main(["replay", str(path), "-i", "virtual", "-c", "io-replay-t", "--speed", "2"]) == 0
        wall = time.perf_counter() - t0
        n = 0
        while rx.recv(timeout=0.1) is not None:
            n += 1
    assert n == 11
    assert wall >= 0.2 / 2 * 0.9  # 0.2 s of recording at twice the speed


def test_recorded_bus_interface(rec_path):
    with can.Bus(interface="hisrig_replay", channel=str(rec_path), speed=0) as bus:
        msgs = []
        while (m := bus.recv(timeout=0.05)) is not None:
            msgs.append(m)
    assert len(msgs) == 2500
    assert msgs[0].timestamp == 0.0 and msgs[-1].timestamp == pytest.approx(0.499 + 80e-6)
    paced = can.Bus(interface="hisrig_replay", channel=str(rec_path), speed=10.0)
    try:
        t0 = time.perf_counter()
        n = 0
        while n < 500:  # the first 0.1 s of recording
            if paced.recv(timeout=1.0) is not None:
                n += 1
        assert time.perf_counter() - t0 >= 0.1 / 10 * 0.8
        t1 = time.perf_counter()
        paced.recv(timeout=0.0)  # a non-blocking poll returns at once
        assert time.perf_counter() - t1 < 0.05
    finally:
        paced.shutdown()
    from hisrig.errors import DriverInitializationError

    with pytest.raises(DriverInitializationError, match="does not exist"):
        can.Bus(interface="hisrig_replay", channel="/nonexistent.mcap")


def test_recorded_bus_through_a_notifier_into_a_new_recording(rec_path, tmp_path):
    out = tmp_path / "again.mcap"
    with open_recording(rec_path) as a:
        n = len(a.frames)
    bus = can.Bus(interface="hisrig_replay", channel=str(rec_path), speed=0)
    writer = McapCanWriter(out)
    notifier = can.Notifier(bus, [writer], timeout=0.01)
    deadline = time.monotonic() + 300  # ends a hang only: the test waits for the writer to hold every frame
    while writer.stats["frames_received"] < n:
        assert time.monotonic() < deadline, "the notifier never delivered every frame"
        time.sleep(0.01)
    notifier.stop()
    bus.shutdown()
    with open_recording(rec_path) as a, open_recording(out) as b:
        np.testing.assert_array_equal(a.frames, b.frames)


def test_recorded_bus_loops_with_increasing_timestamps(tmp_path):
    path = tmp_path / "loop.mcap"
    with McapCanWriter(path) as w:
        for k in range(5):
            w.on_message_received(can.Message(timestamp=1.0 + 0.01 * k, arbitration_id=k, is_extended_id=False))
    with can.Bus(interface="hisrig_replay", channel=str(path), speed=0, loop=True) as bus:
        got = [bus.recv(timeout=1.0) for _ in range(12)]
    assert [m.arbitration_id for m in got] == [0, 1, 2, 3, 4] * 2 + [0, 1]
    ts = [m.timestamp for m in got]
    assert np.all(np.diff(ts) > 0)


def test_replay_seek_window_cli_and_recorded_bus(rec_path, capsys):
    with open_recording(rec_path) as rec:
        t = (rec.frames["timestamp_ns"] - rec.frames["timestamp_ns"][0]) / 1e9
    expected = int(np.sum((t >= 0.1) & (t <= 0.2)))
    with can.Bus("io-replay-seek", interface="virtual") as rx:
        argv = ["replay", str(rec_path), "-i", "virtual", "-c", "io-replay-seek", "--speed", "0"]
        assert main([*argv, "--start", "0.1", "--end", "0.2", "--json"]) == 0
        got = []
        while (m := rx.recv(timeout=0.2)) is not None:
            got.append(m)
    assert json.loads(capsys.readouterr().out)["sent"] == expected == len(got)
    assert main([*argv, "--start", "0.3", "--end", "0.2"]) == 1
    assert "need 0 <= start < end" in capsys.readouterr().err
    with can.Bus(interface="hisrig_replay", channel=str(rec_path), speed=0, start_s=0.1, end_s=0.2, loop=True) as bus:
        msgs = [bus.recv(timeout=1.0) for _ in range(2 * expected)]
    ts = np.array([m.timestamp for m in msgs])
    assert ts[0] == pytest.approx(0.1, abs=1e-3) and np.all(np.diff(ts) >= 0)
    assert [m.arbitration_id for m in msgs[:expected]] == [m.arbitration_id for m in msgs[expected:]]
    with pytest.raises(ValueError, match="end_s"):
        can.Bus(interface="hisrig_replay", channel=str(rec_path), start_s=0.2, end_s=0.1)


def test_replay_loops_are_scheduled_on_one_time_line(tmp_path, monkeypatch):
    """No drift: with a fake clock, every frame of every loop goes out exactly when due."""
    from hisrig.drivers import recorded

    path = tmp_path / "l.mcap"
    with McapCanWriter(path) as w:
        for k in range(5):
            w.on_message_received(can.Message(timestamp=10.0 + 0.01 * k, arbitration_id=k, is_extended_id=False))
    clock = [1000.0]

    class FakeTime:
        @staticmethod
        def perf_counter() -> float:
            return clock[0]

        @staticmethod
        def sleep(s: float) -> None:
            clock[0] += s + 3e-4  # every sleep oversleeps: lateness must not accumulate

    monkeypatch.setattr(recorded, "time", FakeTime)

    class Sink:
        def __init__(self) -> None:
            self.sent: list[tuple[float, int]] = []

        def send(self, m: can.Message) -> None:
            clock[0] += 1e-5
            self.sent.append((clock[0], m.arbitration_id))

    sink = Sink()
    rep = recorded.replay_to_bus(path, sink, speed=2.0, loops=3)  # type: ignore[arg-type]
    assert rep["sent"] == 15
    # loop length: span 0.04 s + one mean interval 0.01 s = 0.05 s of recording = 0.025 s at 2x
    due = [1000.0 + (j * 0.05 + 0.01 * k) / 2 for j in range(3) for k in range(5)]
    got = [t for t, _ in sink.sent]
    assert np.max(np.abs(np.array(got) - due)) < 5e-4  # only the last sleep's oversleep, never summed
    assert rep["late_max_s"] < 5e-4


def test_info_peak_bus_load_finds_a_burst(tmp_path, rec_path):
    with open_recording(rec_path) as rec:
        steady = rec.info()
    assert steady["bus_load_peak_percent"] == pytest.approx(steady["bus_load_percent"], rel=0.05)
    path = tmp_path / "burst.mcap"
    with McapCanWriter(path) as w:
        # 1 s at 100 frames/s, plus 1000 frames in 50 ms from t = 0.5 s
        for k in range(100):
            w.on_message_received(
                can.Message(timestamp=0.01 * k, arbitration_id=1, is_extended_id=False, data=bytes(8))
            )
        for k in range(1000):
            w.on_message_received(
                can.Message(timestamp=0.5 + 5e-5 * k, arbitration_id=2, is_extended_id=False, data=bytes(8))
            )
    with open_recording(path) as rec:
        info = rec.info(bitrate=1e6)
    bits = 111  # standard 8-byte frame, no stuffing
    assert info["bus_load_percent"] == pytest.approx(100 * 1100 * bits / 1e6 / 0.99, rel=1e-3)
    assert info["bus_load_peak_percent"] == pytest.approx(100 * 1010 * bits / 1e6 / 0.1, rel=1e-3)
