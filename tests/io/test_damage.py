"""Truncated and corrupted MCAP files: every complete chunk is read, losses are reported."""

from __future__ import annotations

import contextlib
import io
import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from hisrig.cli import main
from hisrig.errors import HisrigWarning, RecordingFormatError
from hisrig.io import open_recording, recover_mcap
from hisrig.io.frames import FRAME_DTYPE, FRAMES_TOPIC
from hisrig.io.mcap_writer import McapCanWriter
from hisrig.io.mcapfile import ChunkInfo, McapScan


@pytest.fixture(scope="module")
def recording(tmp_path_factory, make_messages, rig):
    path = tmp_path_factory.mktemp("damage") / "run.mcap"
    msgs = make_messages(3000)
    with McapCanWriter(path, rig=rig, chunk_size=16 * 1024, batch_frames=100, signals_rate_hz=20.0) as w:
        for m in msgs:
            w.write(m)
    return path, len(msgs)


def _chunk_frames(path):
    """Per chunk of the intact file: (ChunkInfo, frames array of its /can/frames messages)."""
    scan = McapScan.open(path)
    frame_ch = {c for c, ch in scan.channels.items() if ch.topic == FRAMES_TOPIC}
    out = []
    for b in scan.blocks:
        assert isinstance(b, ChunkInfo)
        raw = scan.chunk_records(b)
        msgs = list(scan._chunk_messages(b, raw, -1, 1 << 64, frame_ch))
        fr = [np.frombuffer(bytes(m.data), dtype=FRAME_DTYPE) for m in msgs]
        out.append((b, np.concatenate(fr) if fr else np.zeros(0, FRAME_DTYPE)))
    scan.close()
    return out


def _read(path):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rec = open_recording(path)
        frames = rec.frames
        losses = rec.losses
        rec.close()
    return frames, losses, [w for w in caught if issubclass(w.category, HisrigWarning)]


def test_intact_file_reads_everything_without_warning(recording):
    path, n = recording
    frames, losses, warns = _read(path)
    assert len(frames) == n
    assert warns == []
    assert losses["file_damage"]["complete"] and not losses["file_damage"]["problems"]
    assert losses["dropped"] == 0


def test_truncated_file_recovers_every_complete_chunk(recording, tmp_path):
    path, n = recording
    chunks = _chunk_frames(path)
    assert len(chunks) >= 5, "the fixture must span several chunks"
    data = path.read_bytes()
    all_frames = np.concatenate([f for _, f in chunks])
    assert len(all_frames) == n
    cuts = [
        chunks[0][0].offset + 5,  # inside the first chunk
        chunks[1][0].offset + chunks[1][0].length // 2,  # inside chunk 1
        chunks[2][0].offset + chunks[2][0].length,  # right after chunk 2
        chunks[-1][0].offset - 3,  # in the index before the last
        chunks[-1][0].offset + chunks[-1][0].length + 10,  # after the last chunk
        len(data) - 20,
    ]  # inside the summary/footer
    for cut in cuts:
        p = tmp_path / f"cut{cut}.mcap"
        p.write_bytes(data[:cut])
        expected = sum(len(f) for b, f in chunks if b.offset + b.length <= cut)
        frames, losses, warns = _read(p)
        # every complete chunk, and what the cut-off one's intact start holds
        assert len(frames) >= expected, f"cut at {cut}"
        np.testing.assert_array_equal(frames, all_frames[: len(frames)])
        assert warns, f"no HisrigWarning for a file cut at {cut}"
        assert losses["file_damage"]["truncated"] or not losses["file_damage"]["complete"]
        if expected:
            assert expected > 0  # never 0 frames when a complete chunk exists


def test_corrupted_chunk_is_skipped_and_reported(recording, tmp_path):
    path, n = recording
    chunks = _chunk_frames(path)
    k = 2
    b, lost = chunks[k]
    data = bytearray(path.read_bytes())
    mid = b.data_offset + b.data_length // 2
    data[mid : mid + 16] = bytes(16 * [0xA5])
    p = tmp_path / "corrupt.mcap"
    p.write_bytes(bytes(data))
    frames, losses, warns = _read(p)
    assert len(frames) == n - len(lost)
    assert warns
    dmg = losses["file_damage"]
    assert dmg["lost_chunks"] == 1
    assert any(f"chunk at byte {b.offset}" in s for s in dmg["problems"])
    assert dmg["lost_batches"] > 0  # batch sequence numbers show the gap


def test_bogus_length_field_resyncs_without_memory_error(recording, tmp_path):
    path, n = recording
    chunks = _chunk_frames(path)
    b, lost = chunks[1]
    data = bytearray(path.read_bytes())
    data[b.offset + 1 : b.offset + 9] = (2**62).to_bytes(8, "little")  # absurd record length
    p = tmp_path / "bogus.mcap"
    p.write_bytes(bytes(data))
    frames, losses, warns = _read(p)
    assert len(frames) == n - len(lost)
    assert warns and losses["file_damage"]["lost_bytes"] > 0
    # the same in a truncated file whose last record claims 2**62 bytes
    p2 = tmp_path / "bogus_trunc.mcap"
    p2.write_bytes(bytes(data[: chunks[3][0].offset]))
    frames2, _, warns2 = _read(p2)
    assert len(frames2) == len(chunks[0][1]) + len(chunks[2][1])
    assert warns2


def test_recover_makes_a_valid_indexed_file(recording, tmp_path):
    path, _ = recording
    chunks = _chunk_frames(path)
    data = path.read_bytes()
    cut = chunks[4][0].offset + 100
    src = tmp_path / "trunc.mcap"
    src.write_bytes(data[:cut])
    dst = tmp_path / "fixed.mcap"
    rep = recover_mcap(src, dst)
    assert not rep.was_complete and rep.problems
    expected = sum(len(f) for b, f in chunks if b.offset + b.length <= cut)
    with open(dst, "rb") as f:  # the reference reader, using the summary/index
        r = make_reader(f)
        summary = r.get_summary()
        assert summary is not None and summary.statistics.message_count == rep.messages
        n_frames = sum(len(m.data) // FRAME_DTYPE.itemsize for _, ch, m in r.iter_messages(topics=[FRAMES_TOPIC]))
    assert n_frames == expected
    frames, losses, warns = _read(dst)
    assert len(frames) == expected
    # the recovered file is whole, and says what its source lost (it was not "intact")
    assert len(warns) == 1 and "recovered from the damaged recording" in str(warns[0].message)
    src_damage = losses["file_damage"]["recovered_from"]
    assert src_damage["frames"] == expected and not src_damage["was_complete"]
    assert src_damage["lost_time_s"] > 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HisrigWarning)
        with open_recording(dst) as rec:
            assert rec.rig is not None and "hisrig.recovered" in rec.metadata
    # the CLI
    assert main(["recover", str(src), "--out", str(tmp_path / "cli.mcap"), "--json"]) == 0


def test_info_reports_damage(recording, tmp_path, capsys):
    import json

    path, _ = recording
    chunks = _chunk_frames(path)
    p = tmp_path / "t.mcap"
    p.write_bytes(path.read_bytes()[: chunks[3][0].offset + 7])
    assert main(["info", str(p), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["frames"] == sum(len(f) for _, f in chunks[:3])
    assert doc["losses"]["file_damage"]["truncated"] and doc["warnings"]


def test_not_mcap_and_empty_files_are_clear_errors(tmp_path):
    empty = tmp_path / "e.mcap"
    empty.write_bytes(b"")
    with pytest.raises(RecordingFormatError, match="empty"):
        open_recording(empty)
    junk = tmp_path / "j.mcap"
    junk.write_bytes(b"hello world, not mcap" * 10)
    with pytest.raises(RecordingFormatError, match="not an MCAP"):
        open_recording(junk)
    with pytest.raises(ValueError, match="differ"):
        recover_mcap(junk, junk)


def test_recover_a_truncated_file_of_the_reference_python_writer(tmp_path):
    """Schemas and channels inside chunks (mcap's own Writer): still recovered chunk by chunk."""
    from mcap.writer import Writer

    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=2000)
        w.start()
        c = w.register_channel("/x", "json", w.register_schema("x", "jsonschema", b"{}"))
        for i in range(500):
            w.add_message(c, i * 1000, b'{"a":%d}' % i, i * 1000)
        w.finish()
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    rep = recover_mcap(cut, tmp_path / "fixed.mcap")
    assert 0 < rep.messages < 500 and rep.problems
    with open(tmp_path / "fixed.mcap", "rb") as f:
        got = [json.loads(m.data)["a"] for _, _, m in make_reader(f).iter_messages()]
    assert got == list(range(rep.messages))


def test_damage_in_the_summary_section_loses_no_data(recording, tmp_path):
    # Regression (review): the summary's copy of a schema overwrote the intact data-section one,
    # so one corrupt byte there made every frame unreadable and recover copied the damage; and a
    # corrupt length inside a summary record raised mcap's EndOfFile out of the reader.
    import random
    import struct

    path, n = recording
    data = path.read_bytes()
    size = len(data)
    summary_start = struct.unpack_from("<Q", data, size - 8 - 20)[0]  # footer: summary_start
    assert 0 < summary_start < size - 37
    rng = random.Random(7)
    for _ in range(40):
        damaged = bytearray(data)
        pos = rng.randrange(summary_start, size - 37)
        for j in range(pos, min(size - 37, pos + rng.choice([1, 4, 16]))):
            damaged[j] = rng.randrange(256)
        bad = tmp_path / "summary-damaged.mcap"
        bad.write_bytes(bytes(damaged))
        frames, losses, _ = _read(bad)
        assert len(frames) == n, f"corruption at byte {pos} lost frames: {losses['file_damage']}"
        out = tmp_path / "recovered.mcap"
        recover_mcap(bad, out)
        again, _, _ = _read(out)
        assert len(again) == n, f"recover after a corruption at byte {pos} lost frames"


def test_time_window_boundaries_at_epoch_timestamps(tmp_path):
    # Regression (review): window bounds were converted with round(t * 1e9), off by up to
    # +-128 ns at 1.7e9 s, so a frame stamped exactly at start_s was dropped about half the time.
    import can

    from hisrig.drivers.codec import FrameCodec
    from hisrig.frames import ActuatorState, ActuatorStatus
    from hisrig.io.recording import McapRecording

    codec = FrameCodec()
    stamps = [1.7e9 + k * 0.01 for k in range(60)]
    path = tmp_path / "ns.mcap"
    with McapCanWriter(path) as w:
        for t in stamps:
            m = codec.encode(ActuatorStatus(0.0, ActuatorState.ENABLED, 0, 0.0, 0.0, 0))
            m.timestamp = t
            w.on_message_received(m)
    assert isinstance(m, can.Message)
    from hisrig.model.params import load_rig, resolve_dbc_path

    rec = McapRecording(path, dbc=resolve_dbc_path(load_rig()))
    counts = [
        sum(len(v.timestamp_ns) for v in rec.decode(start_s=stamps[k], end_s=stamps[k + 1]).values())
        for k in range(len(stamps) - 1)
    ]
    assert counts == [1] * (len(stamps) - 1)


def test_a_file_cut_inside_a_chunk_keeps_that_chunks_intact_start(tmp_path, make_messages, rig):
    """Finding: a file cut at 50 % kept only its completed chunks (0.86 s of 11 s)."""
    path = tmp_path / "big_chunks.mcap"
    # 15k frames/s: a chunk (half a second of frames) spans several 128 KiB zstd blocks, which
    # a stream decoder gives back one by one
    with McapCanWriter(path, rig=rig, batch_frames=100, signals_rate_hz=20.0) as w:
        for m in make_messages(3000, rate_hz=3000.0):
            w.write(m)
    chunks = _chunk_frames(path)
    i = max(range(len(chunks) - 1), key=lambda k: chunks[k][0].length)
    block, in_chunk = chunks[i]
    p = tmp_path / "half.mcap"
    p.write_bytes(path.read_bytes()[: block.offset + block.length // 2])
    before = sum(len(f) for b, f in chunks[:i])
    frames, losses, warns = _read(p)
    assert len(frames) > before, "nothing of the cut-off chunk was salvaged"
    assert len(frames) < before + len(in_chunk)
    np.testing.assert_array_equal(frames, np.concatenate([f for _, f in chunks])[: len(frames)])
    damage = losses["file_damage"]
    assert damage["truncated"] and damage["salvaged_bytes"] > 0
    # the time span lost: from the last salvaged frame to the chunk's end (its header's time)
    assert damage["lost_time_s"] == pytest.approx((block.end_ns - frames["timestamp_ns"][-1]) / 1e9, abs=0.02)
    assert warns and "inside the chunk" in str(warns[0].message)
    rep = recover_mcap(p, tmp_path / "fixed.mcap")
    assert rep.frames == len(frames) and rep.salvaged_bytes > 0 and rep.lost_time_s > 0


def test_recovering_nothing_is_an_error(recording, tmp_path, capsys):
    path, _ = recording
    chunks = _chunk_frames(path)
    p = tmp_path / "early.mcap"
    p.write_bytes(path.read_bytes()[: chunks[0][0].offset + 60])  # cut before any frame record ends
    out = tmp_path / "nothing.mcap"
    with pytest.raises(RecordingFormatError, match="nothing to recover"):
        recover_mcap(p, out)
    assert not out.exists()
    assert main(["recover", str(p), "--out", str(out)]) != 0
    assert "error: " in capsys.readouterr().err and not out.exists()


EXAMPLES = Path(__file__).parents[2] / "recordings" / "examples"


@pytest.fixture(scope="module")
def recovered_examples(tmp_path_factory):
    """The example free-decay and random recordings cut at 80 % and recovered: {kind: path}."""
    out = {}
    d = tmp_path_factory.mktemp("recovered")
    for kind in ("free-decay", "random"):
        src = sorted(EXAMPLES.glob(f"*_{kind}_*.mcap"))
        assert src, f"no example {kind} recording in {EXAMPLES}"
        data = src[0].read_bytes()
        cut = d / f"{kind}_cut.mcap"
        cut.write_bytes(data[: int(len(data) * 0.8)])
        out[kind] = d / f"{kind}_fixed.mcap"
        rep = recover_mcap(cut, out[kind])
        assert rep.lost_time_s > 0 and rep.lost_record_bytes > 0
    return out


def _cli_warnings(argv):
    """Exit status and the warnings of a ``--json`` command: its document's ``warnings`` and
    those it let through as Python warnings."""
    buf = io.StringIO()
    with warnings.catch_warnings(record=True) as caught, contextlib.redirect_stdout(buf):
        warnings.simplefilter("always")
        rc = main(argv)
    doc = json.loads(buf.getvalue()) if rc == 0 else {}
    return rc, [*doc.get("warnings", []), *(str(w.message) for w in caught if issubclass(w.category, HisrigWarning))]


@pytest.mark.parametrize(
    ("kind", "argv"),
    [
        ("free-decay", ["info", "{src}", "--json"]),
        ("free-decay", ["export", "{src}", "--out", "{tmp}/x.csv", "--json"]),
        ("free-decay", ["identify", "free-decay", "{src}", "--json"]),
        ("random", ["identify", "transmissibility", "{src}", "--output", "body_disp_left", "--json"]),
        # a short record: a coarse Welch grid and a wide band give the fit enough lines
        ("random", ["fit", "valves", "{src}", "--nperseg", "512", "--band", "0.5,20", "--coherence-min", "0.3",
                    "--json"]),
    ],
    ids=["info", "export", "identify-free-decay", "identify-transmissibility", "fit-valves"],
)
def test_every_result_from_a_recovered_file_warns_of_the_damage(recovered_examples, tmp_path, kind, argv):
    """Finding: a recovered file reported itself complete, and results from it had no warning."""
    src = recovered_examples[kind]
    rc, warns = _cli_warnings([a.format(src=src, tmp=tmp_path) for a in argv])
    assert rc == 0
    hits = [w for w in warns if "recovered from the damaged recording" in w]
    assert len(hits) == 1, warns
    assert "s of log time lost" in hits[0] and "record bytes of a cut-off chunk" in hits[0]


def test_recover_states_what_was_salvaged_and_lost(tmp_path, capsys):
    src = min(EXAMPLES.glob("*_free-decay_*.mcap"))
    data = src.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HisrigWarning)
        with open_recording(src) as rec:
            whole = rec.frames
        frames_cut, _, _ = _read(cut)
    assert main(["recover", str(cut), "--out", str(tmp_path / "a.mcap"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    # the reader and recover salvage the same frames: a prefix of the whole recording's
    assert doc["frames"] == len(frames_cut) and 0 < doc["salvaged_frames"] < doc["frames"] < len(whole)
    np.testing.assert_array_equal(frames_cut, whole[: len(frames_cut)])
    (a, b), = doc["lost_spans_s"]
    # from the last salvaged message (a batch of frames: its log time is at most a batch period
    # before its last frame) to the cut-off chunk's end
    assert frames_cut["timestamp_ns"][-1] / 1e9 - 0.02 <= a <= frames_cut["timestamp_ns"][-1] / 1e9
    assert b - a == pytest.approx(doc["lost_time_s"]) and doc["lost_record_bytes"] > 0
    assert main(["recover", str(cut), "--out", str(tmp_path / "b.mcap")]) == 0
    text = capsys.readouterr().out
    assert f"({doc['frames']} CAN frames)" in text
    assert f"salvaged: {doc['salvaged_frames']} CAN frames ({doc['salvaged_bytes']} record bytes)" in text
    assert f"lost: {doc['lost_time_s']:.3f} s of log time ({a:.6f}..{b:.6f} s)" in text
    assert f"{doc['lost_record_bytes']} record bytes of the cut-off chunk" in text
