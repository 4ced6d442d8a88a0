"""hisrig recordings are read by the reference readers: Python ``mcap`` and TypeScript ``@mcap/core``."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import NonSeekingReader, SeekingReader, make_reader

from hisrig.io import open_recording
from hisrig.io.mcap_writer import McapCanWriter

NODE_DIR = Path(__file__).parent / "node"


@pytest.fixture(scope="module")
def recording(tmp_path_factory, make_messages, rig):
    path = tmp_path_factory.mktemp("ext") / "ext.mcap"
    with McapCanWriter(path, rig=rig, metadata={"test": {"kind": "ext"}}, chunk_size=32 * 1024, batch_frames=128) as w:
        for m in make_messages(1500):
            w.write(m)
        w.add_event("marker", 0.5)
    return path


def _foreign_frames(schema_data: bytes, payloads: list[bytes]) -> np.ndarray:
    """What a reader without hisrig does: build the dtype from the schema's JSON layout."""
    layout = json.loads(schema_data)
    dt = np.dtype(
        {
            "names": [f["name"] for f in layout["fields"]],
            "formats": [f["numpy"] for f in layout["fields"]],
            "offsets": [f["offset"] for f in layout["fields"]],
            "itemsize": layout["record_size"],
        }
    )
    return np.concatenate([np.frombuffer(p, dtype=dt) for p in payloads])


@pytest.mark.parametrize("reader_cls", [SeekingReader, NonSeekingReader])
def test_python_mcap_readers(recording, reader_cls):
    with open(recording, "rb") as f:
        reader = reader_cls(f)
        payloads, schema_data, topics = [], None, {}
        for schema, channel, message in reader.iter_messages():
            topics[channel.topic] = topics.get(channel.topic, 0) + 1
            if channel.topic == "/can/frames":
                schema_data = schema.data
                payloads.append(message.data)
            elif channel.message_encoding == "json":
                json.loads(message.data)
    frames = _foreign_frames(schema_data, payloads)
    with open_recording(recording) as rec:
        ours = rec.frames
        assert len(frames) == len(ours) == 7500
        for name in ("timestamp_ns", "arbitration_id", "flags", "dlc", "length", "data"):
            np.testing.assert_array_equal(frames[name], ours[name])
        assert topics["/events"] == 1 and topics["/signals/RIG_ROAD"] > 0


def test_python_make_reader_summary_metadata_attachments(recording):
    with open(recording, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary.statistics.message_count > 0
        assert len(summary.chunk_indexes) >= 2
        names = {m.name for m in reader.iter_metadata()}
        assert {"hisrig", "rig", "test", "hisrig.losses"} <= names
        atts = {a.name for a in reader.iter_attachments()}
        assert {"rig.toml", "uts-half-car.dbc"} <= atts
        # time-range read through the chunk index
        n = sum(
            1 for _ in reader.iter_messages(topics=["/can/frames"], starting_at=500_000_000, ending_before=600_000_000)
        )
        assert n > 0


def _node_modules() -> Path:
    if shutil.which("node") is None or shutil.which("npm") is None:
        pytest.skip("node/npm not installed")
    key = hashlib.sha256((NODE_DIR / "package.json").read_bytes()).hexdigest()[:12]
    cache = Path(os.environ.get("HISRIG_NODE_CACHE", Path.home() / ".cache" / "hisrig-node-test")) / key
    if not (cache / "node_modules" / "@mcap" / "core").is_dir():
        cache.mkdir(parents=True, exist_ok=True)
        shutil.copy(NODE_DIR / "package.json", cache / "package.json")
        try:
            subprocess.run(
                ["npm", "install", "--no-audit", "--no-fund", "--loglevel=error"],
                cwd=cache,
                check=True,
                capture_output=True,
                timeout=180,
            )
        except (subprocess.CalledProcessError, subprocess.TimeoutExpired, OSError) as err:
            pytest.skip(f"npm install of @mcap/core failed (offline registry?): {err}")
    shutil.copy(NODE_DIR / "read_mcap.mjs", cache / "read_mcap.mjs")
    return cache


def test_typescript_mcap_core_reads_the_recording(recording):
    cache = _node_modules()
    out = subprocess.run(
        ["node", str(cache / "read_mcap.mjs"), str(recording)],
        cwd=cache,
        check=True,
        capture_output=True,
        text=True,
        timeout=120,
    )
    doc = json.loads(out.stdout)
    with open_recording(recording) as rec:
        assert doc["frames"] == len(rec.frames)
        assert doc["firstId"] == int(rec.frames["arbitration_id"][0])
        topics = rec.topics()
    assert doc["done"] is True
    assert doc["streamedMessages"] == doc["statistics"] == sum(doc["topics"].values())
    for topic, n in doc["topics"].items():
        assert topics[topic]["messages"] == n
    assert {"hisrig", "rig", "test"} <= set(doc["metadata"])
    assert "rig.toml" in doc["attachments"]
