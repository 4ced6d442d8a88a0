"""Write/read round trips through every format, and the python-can reference logs."""

from __future__ import annotations

import gzip
import warnings

import can
import numpy as np
import pytest

from hisrig.io import open_recording
from hisrig.io.convert import convert, iter_messages
from hisrig.io.mcap_writer import McapCanWriter

FORMATS = [".mcap", ".blf", ".asc", ".trc", ".csv", ".log"]


def _mixed_messages() -> list[can.Message]:
    t0 = 1_700_000_000.0
    out = []
    for k in range(300):
        out.append(
            can.Message(
                timestamp=t0 + k * 1e-3,
                arbitration_id=0x100 + k % 5,
                data=bytes([(k + i) % 256 for i in range(k % 9)]),
                channel=0,
            )
        )
    out.append(
        can.Message(
            timestamp=t0 + 0.5,
            arbitration_id=0x1ABCDE,
            is_extended_id=True,
            data=b"\x01\x02",
            channel=0,
        )
    )
    return out


@pytest.mark.parametrize("suffix", FORMATS)
def test_write_read_every_format(tmp_path, suffix, same):
    """python-can's writer for the suffix (ours for .mcap via the entry point) -> open_recording
    gives the frames python-can's own reader returns (for .mcap: exactly the input)."""
    msgs = _mixed_messages()
    path = tmp_path / f"x{suffix}"
    with can.Logger(str(path)) as w:
        for m in msgs:
            w.on_message_received(m)
    if suffix == ".mcap":
        assert isinstance(w, McapCanWriter)
        expected = msgs
    else:
        expected = _python_can_read(path)
    with open_recording(path) as rec:
        fr = rec.frames
        assert len(fr) == len(expected)
        np.testing.assert_array_equal(fr["arbitration_id"], [m.arbitration_id for m in expected])
    back = list(iter_messages(path))
    assert len(back) == len(expected)
    for a, b in zip(expected, back, strict=True):
        assert same(a, b) == []


@pytest.mark.parametrize("suffix", [s for s in FORMATS if s != ".mcap"])
def test_convert_mcap_to_format_and_back(tmp_path, suffix, same):
    msgs = _mixed_messages()
    src = tmp_path / "a.mcap"
    with McapCanWriter(src) as w:
        for m in msgs:
            w.on_message_received(m)
    mid = tmp_path / f"b{suffix}"
    rep = convert(src, mid)
    assert rep["frames"] == len(msgs)
    in_format = _python_can_read(mid)
    out = tmp_path / "c.mcap"
    assert convert(mid, out)["frames"] == len(msgs)
    back = list(iter_messages(out))
    for a, b in zip(in_format, back, strict=True):
        assert same(a, b) == []


def _python_can_read(path):
    """python-can's reading of a log, with hisrig's channel convention: TRC buses count from 1
    (python-can's TRC writer writes channel c as bus c + 1), hisrig reads bus b as channel b - 1."""
    with can.LogReader(str(path)) as r:
        msgs = list(r)
    if str(path).lower().endswith(".trc"):
        for m in msgs:
            if isinstance(m.channel, int) and m.channel >= 1:
                m.channel -= 1
    return msgs


def _reference_files(shared_logs):
    return sorted(p for p in shared_logs.iterdir() if p.suffix in (".asc", ".blf", ".trc", ".gz"))


def test_every_reference_log_converts_to_mcap_and_back(tmp_path, shared_logs, same):
    files = _reference_files(shared_logs)
    assert len(files) >= 20
    for f in files:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # python-can warns on some odd reference files
            expected = _python_can_read(f)
            out = tmp_path / (f.name.replace(".", "_") + ".mcap")
            rep = convert(f, out)
            assert rep["frames"] == len(expected), f.name
            back = list(iter_messages(out))
        assert len(back) == len(expected), f.name
        for i, (a, b) in enumerate(zip(expected, back, strict=True)):
            # reference logs use small relative timestamps: stored at 1 ns resolution
            assert same(a, b, ts_tol=1e-9) == [], f"{f.name} frame {i}"
        # and back to the original format: python-can reads the same frames again
        suffix = ".asc" if f.suffix == ".gz" else f.suffix
        again = tmp_path / (f.stem.replace(".", "_") + "_again" + suffix)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            convert(out, again)
            with can.LogReader(str(again)) as r:
                n_again = len(list(r))
        n_remote = sum(m.is_remote_frame for m in expected) if suffix == ".trc" else 0
        assert n_again == len(expected) - n_remote, f.name  # TRCWriter cannot write remote frames


def test_python_can_logreader_uses_the_mcap_entry_point(tmp_path, same):
    from hisrig.io.mcap_can import McapCanReader

    msgs = _mixed_messages()
    path = tmp_path / "e.mcap"
    with can.Logger(str(path)) as w:
        for m in msgs:
            w.on_message_received(m)
    reader = can.LogReader(str(path))
    assert isinstance(reader, McapCanReader)
    with reader:
        back = list(reader)
    assert [same(a, b) for a, b in zip(msgs, back, strict=True)] == [[]] * len(msgs)
    with can.LogReader(str(path)) as r, can.Logger(str(tmp_path / "e.asc")) as out:
        for m in r:  # python-can's own conversion loop works on .mcap
            out.on_message_received(m)


def test_gzipped_log_opens(tmp_path, shared_logs):
    f = shared_logs / "test_CanMessage.asc.gz"
    with gzip.open(f) as g:
        assert g.read(10)
    with open_recording(f) as rec:
        assert len(rec.frames) > 0


def test_unknown_suffix_is_a_clear_error(tmp_path):
    from hisrig.errors import RecordingFormatError

    p = tmp_path / "x.txt"
    p.write_text("hello")
    with pytest.raises(RecordingFormatError, match="unknown suffix"):
        open_recording(p)


def test_golden_v1_file_still_reads(same):
    """A committed recording of format v1 (hisrig.can_frame_batch.v1) and what it holds."""
    import json
    from pathlib import Path

    data = Path(__file__).parent / "data"
    expected = json.loads((data / "golden_v1.json").read_text())
    back = list(iter_messages(data / "golden_v1.mcap"))
    want = [can.Message(**{**e, "data": bytes.fromhex(e["data"])}, check=False) for e in expected["frames"]]
    assert len(back) == len(want)
    for a, b in zip(want, back, strict=True):
        assert same(a, b) == []
    with open_recording(data / "golden_v1.mcap") as rec:
        assert rec.events == expected["events"]
        assert rec.metadata["test"] == expected["metadata"]["test"]
        assert rec.rig is not None and rec.rig.name == "uts-half-car"
        assert rec.losses["file_damage"]["complete"]
