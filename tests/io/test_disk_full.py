"""A full disk mid-record: one error line with exact counts; what was written stays recoverable."""

from __future__ import annotations

import errno
import io
import os
import re
import resource
import shutil
import signal
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from hisrig.errors import RecordingError
from hisrig.io import open_recording
from hisrig.io.mcap_writer import McapCanWriter
from hisrig.io.mcapfile import McapScan, recover_mcap

COUNTS = re.compile(r"(\d+) frames written .*, (\d+) frames lost")


class FullDisk(io.RawIOBase):
    """A raw file that takes ``limit`` bytes, then a part of the next write, then ENOSPC."""

    def __init__(self, limit: int) -> None:
        self.buf = io.BytesIO()
        self.limit = limit
        self.failures = 0

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def write(self, b) -> int:  # type: ignore[override]
        room = self.limit - self.buf.tell()
        if room <= 0:
            self.failures += 1
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return self.buf.write(bytes(b)[:room])

    def tell(self) -> int:
        return self.buf.tell()

    def seek(self, pos: int, whence: int = 0) -> int:
        return self.buf.seek(pos, whence)

    def truncate(self, size: int | None = None) -> int:
        self.limit = 0  # still full
        return self.buf.truncate(size)


def _frames_in(path: Path) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with open_recording(path) as rec:
            return rec.frames.copy()


def test_writer_reports_exact_counts_and_keeps_a_recoverable_prefix(tmp_path, make_messages, dbc_path):
    msgs = make_messages(6000)  # 6 s, 30k frames
    disk = FullDisk(300_000)
    w = McapCanWriter(disk, dbc=dbc_path, batch_frames=64)
    for m in msgs:
        w.write(m) if w.error is None else w.on_message_received(m)
    with pytest.raises(RecordingError) as err:
        w.stop()
    text = str(err.value)
    assert "\n" not in text and "No space left on device" in text, text
    m = COUNTS.search(text)
    assert m is not None, text
    written, lost = int(m[1]), int(m[2])
    assert written > 0 and written + lost == len(msgs)
    assert disk.failures >= 1
    path = tmp_path / "full.mcap"
    path.write_bytes(disk.buf.getvalue())
    scan = McapScan.open(path)
    try:
        assert scan.truncated and not scan.lost_bytes  # cut back to the last flush: no partial record
    finally:
        scan.close()
    fr = _frames_in(path)
    assert len(fr) == written
    ts = np.array([round(x.timestamp * 1e9) for x in msgs[:written]])
    np.testing.assert_array_equal(fr["timestamp_ns"], ts)  # the first `written` frames, in order
    rep = recover_mcap(path, tmp_path / "fixed.mcap")
    assert rep.messages > 0
    assert len(_frames_in(tmp_path / "fixed.mcap")) == written


def _run_record(args: list[str], **kw) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hisrig", *args], check=False, capture_output=True, text=True, timeout=600,
                          **kw)


def _check_one_error_line(proc: subprocess.CompletedProcess[str], out: Path, tmp_path: Path) -> None:
    assert proc.returncode != 0
    lines = [x for x in proc.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    m = COUNTS.search(lines[0])
    assert m is not None, lines[0]
    assert len(COUNTS.findall(lines[0])) == 1 and lines[0].count("failed") == 1, lines[0]  # said once
    written = int(m[1])
    assert written > 0
    assert len(_frames_in(out)) == written
    fixed = tmp_path / "fixed.mcap"
    rec = _run_record(["recover", str(out), "--out", str(fixed)])
    assert rec.returncode == 0, rec.stderr
    assert len(_frames_in(fixed)) == written


def _file_size_limit(limit: int):
    def apply() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG from write() instead of a signal
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return apply


@pytest.mark.skipif(not hasattr(resource, "RLIMIT_FSIZE") or not hasattr(signal, "SIGXFSZ"), reason="POSIX")
def test_record_into_a_size_limit_gives_one_error_line(tmp_path):
    out = tmp_path / "limited.mcap"
    # the thread writer: the process writer's 17 MB shared ring would exceed the limit itself
    proc = _run_record(
        ["record", "--simulated", "--test", "random", "--duration", "60", "--out", str(out), "--writer", "thread"],
        preexec_fn=_file_size_limit(400_000),
    )
    assert "File too large" in proc.stderr
    _check_one_error_line(proc, out, tmp_path)


def _tiny_tmpfs(path: Path) -> bool:
    if os.geteuid() != 0 or not shutil.which("mount"):
        return False
    path.mkdir()
    return subprocess.run(["mount", "-t", "tmpfs", "-o", "size=512k", "tmpfs", str(path)],
                          check=False, capture_output=True).returncode == 0


def test_record_onto_a_full_filesystem_gives_one_error_line(tmp_path):
    """A real ENOSPC (a 512 KiB tmpfs, where mounting is allowed) with the default writer process."""
    mnt = tmp_path / "tiny"
    if not _tiny_tmpfs(mnt):
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        out = mnt / "full.mcap"
        proc = _run_record(["record", "--simulated", "--test", "random", "--duration", "60", "--out", str(out)])
        assert "No space left on device" in proc.stderr
        keep = tmp_path / "full.mcap"
        shutil.copy(out, keep)  # recover writes its output outside the full filesystem
    finally:
        subprocess.run(["umount", str(mnt)], check=False)
    _check_one_error_line(proc, keep, tmp_path)
