"""The live view (``--live``): a Foxglove WebSocket client subscribes and receives every frame.

The client speaks the Foxglove WebSocket protocol (subprotocol ``foxglove.sdk.v1``) with the
``websockets`` library: it reads the advertised channels, subscribes to all of them, and reads
until the server's ``live_view_end`` event (the last message a live view sends; one connection's
messages arrive in order).  The recorder waits for the subscriptions (``--live-wait``, a state)
before the first frame, and keeps serving (``--live-linger``) until the client has left, so no
count depends on the speed of the machine.
"""

from __future__ import annotations

import collections
import concurrent.futures
import contextlib
import json
import os
import struct
import subprocess
import sys
import threading
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

pytest.importorskip("foxglove")
websockets_sync = pytest.importorskip("websockets.sync.client")

from hisrig.cli import main  # noqa: E402
from hisrig.drivers.codec import FrameCodec  # noqa: E402
from hisrig.drivers.live_topics import ACTUATOR_TOPIC, EVENTS_TOPIC, LiveTopics  # noqa: E402
from hisrig.drivers.live_view import END_EVENT, LiveView  # noqa: E402
from hisrig.io.frames import FLAG_ERROR  # noqa: E402

pytestmark = pytest.mark.timeout(240)
ROOT = Path(__file__).resolve().parents[2]
CODEC = FrameCodec()
EXAMPLE = ROOT / "recordings" / "examples" / "20260101-0000_free-decay_ao-10bar-d13.3.mcap"


class FoxgloveClient:
    """A minimal Foxglove WebSocket client: advertise, subscribe, message data (opcode 1)."""

    def __init__(self, url: str) -> None:
        self._stack = contextlib.ExitStack()
        self.ws = self._stack.enter_context(
            websockets_sync.connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None, open_timeout=60)
        )
        assert self.ws.subprotocol == "foxglove.sdk.v1"
        self.server_info: dict[str, Any] | None = None
        self.channels: dict[int, dict[str, Any]] = {}
        self.subscriptions: dict[int, str] = {}

    def read_advertised(self, n_topics: int) -> dict[str, dict[str, Any]]:
        """Read text messages until ``n_topics`` channels are advertised; topic -> channel."""
        while len(self.channels) < n_topics:
            doc = json.loads(self.ws.recv(timeout=60))
            if doc["op"] == "serverInfo":
                self.server_info = doc
            elif doc["op"] == "advertise":
                self.channels.update({c["id"]: c for c in doc["channels"]})
        return {c["topic"]: c for c in self.channels.values()}

    def subscribe_all(self) -> None:
        subs = [{"id": i, "channelId": cid} for i, cid in enumerate(sorted(self.channels))]
        self.subscriptions = {s["id"]: self.channels[s["channelId"]]["topic"] for s in subs}
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def read_until_end(self) -> dict[str, list[tuple[int, dict[str, Any]]]]:
        """topic -> [(log_time_ns, message)] until the ``live_view_end`` event (included)."""
        got: dict[str, list[tuple[int, dict[str, Any]]]] = collections.defaultdict(list)
        while True:
            data = self.ws.recv(timeout=120)
            if isinstance(data, str):
                continue  # status / advertise updates
            if data[0] != 1:
                continue
            sub_id, log_time = struct.unpack_from("<IQ", data, 1)
            topic = self.subscriptions[sub_id]
            msg = json.loads(data[13:])
            got[topic].append((log_time, msg))
            if topic == EVENTS_TOPIC and msg["name"] == END_EVENT:
                return got

    def close(self) -> None:
        self._stack.close()

    def read_in_thread(self) -> concurrent.futures.Future[dict[str, list[tuple[int, dict[str, Any]]]]]:
        """:meth:`read_until_end` in a thread, then leave (what a lingering server waits for)."""

        def run() -> dict[str, list[tuple[int, dict[str, Any]]]]:
            try:
                return self.read_until_end()
            finally:
                self.close()

        pool = concurrent.futures.ThreadPoolExecutor(1)
        future = pool.submit(run)
        pool.shutdown(wait=False)
        return future


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}


class _Stderr:
    """Reads a process's stderr in a thread (a full pipe would stall it); says the live view's
    address once printed."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.lines: list[str] = []
        self.url: concurrent.futures.Future[str] = concurrent.futures.Future()
        self._thread = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self._thread.start()

    def _read(self, proc: subprocess.Popen[str]) -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            self.lines.append(line)
            if line.startswith("live view on ") and not self.url.done():
                self.url.set_result(line.split()[3])
        if not self.url.done():
            self.url.set_exception(AssertionError(f"no live view address on stderr: {''.join(self.lines)}"))

    def text(self) -> str:
        self._thread.join(60)
        return "".join(self.lines)


def _serve_and_read(argv: list[str]) -> tuple[dict[str, Any], dict[str, list[tuple[int, dict[str, Any]]]], str]:
    """Run ``hisrig ARGV --live 127.0.0.1:0 --live-wait --live-linger``; subscribe to everything
    before the first frame, read until the end event, leave.  Returns (stdout JSON, messages, stderr)."""
    live = ["--live", "127.0.0.1:0", "--live-wait", "120", "--live-linger", "120", "--live-queue", "1000000"]
    with subprocess.Popen(
        [sys.executable, "-m", "hisrig", *argv, *live],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(),
    ) as proc:  # fmt: skip
        try:
            stderr = _Stderr(proc)
            client = FoxgloveClient(stderr.url.result(timeout=120))
            client.read_advertised(len(LiveTopics(CODEC).schemas))
            client.subscribe_all()
            got = client.read_until_end()
            client.close()  # the server lingers until its last viewer has left
            assert proc.stdout is not None
            out = proc.stdout.read()
            proc.wait(timeout=180)
            err = stderr.text()
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == 0, err
    return json.loads(out), got, err


def _frames_per_topic(frames: np.ndarray) -> dict[str, int]:
    topics = LiveTopics(CODEC)
    ids, counts = np.unique(frames["arbitration_id"], return_counts=True)
    out: dict[str, int] = {}
    for i, n in zip(ids.tolist(), counts.tolist(), strict=True):
        topic = topics.topic_of(i)
        assert topic is not None
        out[topic] = out.get(topic, 0) + n
    return out


def test_record_simulated_serves_every_frame_of_every_message(tmp_path: Path) -> None:
    from hisrig.io import open_recording

    out = tmp_path / "live.mcap"
    argv = ["record", "--simulated", "--test", "sine", "--duration", "1", "--settle", "0.2", "--ramp", "0.2",
            "--out", str(out), "--json", "--no-progress"]  # fmt: skip
    doc, got, _ = _serve_and_read(argv)
    rec = open_recording(out)
    assert doc["dropped"] == 0 and len(rec.frames) == doc["frames"]
    want = _frames_per_topic(rec.frames)
    # one message per frame on each DBC message's topic: the actuator's commands and status too
    assert {"/signals/RIG_BODY_DISP", "/signals/RIG_ROAD", "/signals/ACT_CMD", ACTUATOR_TOPIC} <= set(want)
    assert {t: len(got.get(t, [])) for t in want} == want
    live = doc["live"]
    assert live["dropped_queue"] == 0 and live["frames"] == doc["frames"]
    assert {t: live["published"][t] for t in want} == want
    # the messages are the file's frames, decoded by the rig's codec, in order, at their times
    body = rec.frames[rec.frames["arbitration_id"] == CODEC.layout("RIG_BODY_DISP").frame_id]
    msgs = got["/signals/RIG_BODY_DISP"]
    assert [t for t, _ in msgs] == body["timestamp_ns"].tolist()
    for k in (0, len(body) // 2, len(body) - 1):
        frame = CODEC.decode(can.Message(arbitration_id=int(body[k]["arbitration_id"]), is_extended_id=False,
                                         data=bytes(body[k]["data"][: body[k]["length"]])))
        assert {s: msgs[k][1][s] for s in frame.signals} == dict(frame.signals)  # type: ignore[union-attr]
    assert msgs[0][1]["timestamp"] == {"sec": int(body[0]["timestamp_ns"]) // 10**9,
                                       "nsec": int(body[0]["timestamp_ns"]) % 10**9}  # fmt: skip
    # the actuator's state as the servo reported it, frame by frame: enabled during the program
    status = rec.frames[rec.frames["arbitration_id"] == CODEC.status_id]
    file_states = [CODEC.decode(can.Message(arbitration_id=CODEC.status_id, is_extended_id=False,
                                            data=bytes(f["data"][: f["length"]]))).state.name  # type: ignore[union-attr]
                   for f in status]  # fmt: skip
    states = [m["state"] for _, m in got[ACTUATOR_TOPIC]]
    assert states == file_states and "ENABLED" in states and states[-1] != "ENABLED"
    # the test's events, in the recording's order, then the live view's end event
    names = [m["name"] for _, m in got[EVENTS_TOPIC]]
    assert names[:-1] == [e["name"] for e in rec.events] and names[-1] == END_EVENT
    assert got[EVENTS_TOPIC][-1][1]["data"]["dropped_queue"] == 0


def test_record_on_the_wall_clock_serves_every_frame(tmp_path: Path) -> None:
    """The Notifier thread's path (a simulated rig paced to the wall clock, passive: no heartbeat
    to keep on time on a loaded machine)."""
    from hisrig.io import open_recording

    out = tmp_path / "wall.mcap"
    doc, got, _ = _serve_and_read(["record", "--simulated", "--realtime", "--duration", "0.5", "--out", str(out),
                                   "--json", "--no-progress"])  # fmt: skip
    rec = open_recording(out)
    want = _frames_per_topic(rec.frames)
    assert doc["live"]["dropped_queue"] == 0 and doc["live"]["frames"] == len(rec.frames) == doc["frames"]
    assert {t: len(got.get(t, [])) for t in want} == want
    assert [m["name"] for _, m in got[EVENTS_TOPIC]] == ["record_start", "record_end", END_EVENT]


def test_replay_serves_the_recording_and_its_events(tmp_path: Path) -> None:
    from hisrig.io import open_recording

    channel = f"live-{uuid.uuid4().hex[:8]}"
    doc, got, _ = _serve_and_read(["replay", str(EXAMPLE), "-i", "virtual", "-c", channel, "--speed", "0", "--json"])
    rec = open_recording(EXAMPLE)
    frames = rec.frames[(rec.frames["flags"] & FLAG_ERROR) == 0]  # error frames are not replayed
    want = _frames_per_topic(frames)
    assert doc["sent"] == sum(want.values()) and doc["live"]["dropped_queue"] == 0
    assert {t: len(got.get(t, [])) for t in want} == want
    names = [m["name"] for _, m in got[EVENTS_TOPIC]]
    assert names == [*(e["name"] for e in rec.events), END_EVENT]


def test_sim_server_serves_what_it_reads(tmp_path: Path) -> None:
    doc, got, err = _serve_and_read(["sim-server", "--port", "0", "--duration", "0.5", "--json"])
    assert doc["port"] > 0
    summary = next(line for line in err.splitlines() if line.startswith("live view ws://"))
    end = got[EVENTS_TOPIC][-1][1]["data"]
    assert end["dropped_queue"] == 0 and end["frames"] > 0
    for topic in LiveTopics(CODEC).schemas:
        if topic.startswith("/signals/RIG_"):
            assert len(got[topic]) == end["published"][topic] > 0, topic
    assert f"{sum(end['published'].values()) + 1} messages published" in summary  # + the end event


@pytest.fixture
def view() -> Iterator[LiveView]:
    v = LiveView(CODEC, port=0, queue_size=64, backlog=100_000)  # the viewer reads after the run
    yield v
    v.close()


def test_a_full_queue_drops_live_frames_only(view: LiveView, tmp_path: Path) -> None:
    """The publisher held (a hook): the queue fills, the rest of the live frames are refused and
    counted, and the recording keeps every frame."""
    from hisrig.drivers.session import RecordingSession
    from hisrig.io import open_recording
    from hisrig.model import load_rig

    client = FoxgloveClient(view.url)
    client.read_advertised(len(view.topics.schemas))
    client.subscribe_all()
    assert view.wait_for_subscribers(timeout=60)
    view.pause()
    out = tmp_path / "full.mcap"
    bus = can.Bus(interface="hisrig_sim", channel=f"live-{uuid.uuid4().hex[:8]}", rig=load_rig(), realtime=False)
    try:
        with RecordingSession(bus, out, rig=load_rig(), clock="bus", taps=(view,), writer="thread") as session:
            session.record_for(0.3)
    finally:
        bus.shutdown()
    summary = session.summary
    assert summary is not None
    frames = summary.frames_rx + summary.frames_tx
    assert frames > 1000
    reading = client.read_in_thread()
    stats = view.close(linger_s=120)
    got = reading.result(timeout=120)
    assert stats["frames"] == frames
    assert stats["dropped_queue"] == stats["dropped"] == frames - 64
    published_frames = sum(n for t, n in stats["published"].items() if t != EVENTS_TOPIC)
    assert published_frames + stats["undecodable"] + stats["unknown_ids"] == 64
    assert sum(len(v) for t, v in got.items() if t != EVENTS_TOPIC) == published_frames
    rec = open_recording(out)
    assert len(rec.frames) == frames and rec.losses["dropped"] == 0


def test_frames_nobody_subscribes_to_are_not_decoded(view: LiveView) -> None:
    oil = CODEC.encode_signals("RIG_OIL", {"oil_temperature": 40.0, "alive_counter": 0}, timestamp=1.0)
    road = CODEC.encode_signals("RIG_ROAD", dict.fromkeys(CODEC.layout("RIG_ROAD").signal_names, 0), timestamp=1.0)
    bad = can.Message(arbitration_id=oil.arbitration_id, data=b"\x00", is_extended_id=False, timestamp=1.0)
    unknown = can.Message(arbitration_id=0x7FF, data=b"\x00" * 8, is_extended_id=False, timestamp=1.0)
    client = FoxgloveClient(view.url)
    client.read_advertised(len(view.topics.schemas))
    by_topic = {ch["topic"]: c for c, ch in client.channels.items()}
    client.subscriptions = {0: "/signals/RIG_OIL", 1: EVENTS_TOPIC}
    subs = [{"id": i, "channelId": by_topic[t]} for i, t in client.subscriptions.items()]
    client.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
    assert view.wait_for_subscribers(["/signals/RIG_OIL", EVENTS_TOPIC], timeout=60)
    assert view.subscribed_topics() == {"/signals/RIG_OIL", EVENTS_TOPIC}
    for m in (oil, road, bad, unknown):
        view.on_message_received(m)
    view.add_event("marker", 1.5, index=1, level=float("nan"))
    reading = client.read_in_thread()
    stats = view.close(linger_s=120)
    got = reading.result(timeout=120)
    assert stats["frames"] == 4 and stats["unsubscribed"] == 1 and stats["undecodable"] == 1
    assert stats["unknown_ids"] == 1 and stats["published"]["/signals/RIG_OIL"] == 1
    assert stats["published"]["/signals/RIG_ROAD"] == 0
    assert got["/signals/RIG_OIL"] == [(10**9, {"timestamp": {"sec": 1, "nsec": 0}, "oil_temperature": 40.0})]
    marker = got[EVENTS_TOPIC][0]
    assert marker[0] == 1_500_000_000 and marker[1]["name"] == "marker"
    assert marker[1]["data"] == {"index": 1, "level": None}  # strict JSON: NaN as null
    assert set(got) == {"/signals/RIG_OIL", EVENTS_TOPIC}


@pytest.mark.parametrize(
    ("live", "expected"),
    [
        ("99999", "the port must lie in 0..65535"),
        ("abc", "expected [HOST:]PORT"),
        ("10.1.2.3:0", "--live-allow-remote"),
    ],
)
def test_bad_live_addresses_are_one_error_line(
    live: str, expected: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "x.mcap"
    assert main(["record", "--simulated", "--duration", "0.1", "--out", str(out), "--live", live]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: --live {live}: ") and expected in err[0], err
    assert not out.exists()


def test_a_port_in_use_is_one_error_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        code = main(["sim-server", "--port", "0", "--duration", "0.1", "--live", f"127.0.0.1:{port}"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1 and err[0].startswith(f"error: --live 127.0.0.1:{port}: cannot serve"), err


def test_without_foxglove_sdk_the_error_says_how_to_install(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "foxglove", None)
    out = tmp_path / "x.mcap"
    assert main(["replay", str(EXAMPLE), "-i", "virtual", "-c", "nofox", "--live", "0"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pip install 'hisrig[live]'" in err[0], err
    assert not out.exists()
