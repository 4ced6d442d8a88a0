"""Reliability of the command line: outputs, DBCs, errors, resource guards, lossy formats.

Each test reproduces a fault a user met (the README's Reliability table names them): a CSV
export that destroyed its time column, failed commands that destroyed existing outputs, a
wrong DBC used silently, tracebacks and messages that did not name the problem, round trips
through python-can formats that lost fields without a word, and small silent acceptances.
Commands whose stderr matters (tracebacks, warnings) run in a subprocess, as a user runs them.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest

import hisrig
from hisrig.cli import main

ROOT = Path(hisrig.__file__).resolve().parents[1]
EXAMPLE = ROOT / "recordings" / "examples" / "20260101-0000_free-decay_ao-10bar-d13.3.mcap"
DBC = ROOT / "hisrig" / "data" / "uts-half-car.dbc"


def hisrig_cli(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    """Run ``hisrig ARGS`` as a user would (a new process of this tree's hisrig)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    env.pop("PYTHONWARNINGS", None)
    return subprocess.run(
        [sys.executable, "-m", "hisrig.cli", *args],
        capture_output=True, text=True, cwd=cwd, env=env, timeout=600, check=False,
    )


def assert_one_error_line(proc: subprocess.CompletedProcess[str], *needles: str) -> str:
    """Exit status 1, no traceback, exactly one ``error:`` line containing every needle."""
    assert proc.returncode == 1, (proc.returncode, proc.stderr[-2000:])
    assert "Traceback" not in proc.stderr and "Exception ignored" not in proc.stderr, proc.stderr[-2000:]
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1, proc.stderr[-2000:]
    for n in needles:
        assert n in errors[0], errors[0]
    return errors[0]


@pytest.fixture(scope="module")
def example(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A private copy of the free-decay example recording (tests may link or damage it)."""
    d = tmp_path_factory.mktemp("example")
    p = d / "fd.mcap"
    p.write_bytes(EXAMPLE.read_bytes())
    return p


def _frames(n: int = 50, t0: float = 1767225600.0) -> list[can.Message]:
    return [can.Message(timestamp=t0 + 0.001 * i, arbitration_id=0x100 + i % 3, data=bytes([i % 256] * 8),
                        is_extended_id=False, channel=0, is_rx=True) for i in range(n)]


def _mcap(path: Path, msgs: list[can.Message]) -> Path:
    from hisrig.io.mcap_writer import McapCanWriter

    with McapCanWriter(path) as w:
        for m in msgs:
            w.on_message_received(m)
    return path


# ------------------------------------------------------------------ finding 2: CSV time column


def test_export_csv_keeps_every_time_stamp(tmp_path: Path, example: Path) -> None:
    out = tmp_path / "fd.csv"
    assert main(["export", str(example), "--out", str(out)]) == 0
    t = np.loadtxt(out, delimiter=",", skiprows=1, usecols=0)
    from hisrig.io import open_recording

    with open_recording(example) as rec:
        expected = np.asarray(rec.signals().index, dtype=float)
    assert t.size == expected.size
    assert np.all(np.diff(t) > 0), "repeated time stamps"
    np.testing.assert_allclose(t, expected, rtol=0, atol=1e-6)


def test_identify_on_an_exported_csv_runs(tmp_path: Path, example: Path) -> None:
    out = tmp_path / "fd.csv"
    assert main(["export", str(example), "--out", str(out)]) == 0
    proc = hisrig_cli("identify", "free-decay", str(out), "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_csv_with_a_too_coarse_time_column_is_named(tmp_path: Path) -> None:
    t = 1.7672256e9 + np.arange(400) / 500.0
    p = tmp_path / "coarse.csv"
    p.write_text("time,body_disp_left\n" + "".join(f"{x:.9g},{np.sin(x):.6g}\n" for x in t))
    proc = hisrig_cli("identify", "free-decay", str(p), "--signals", "body_disp_left", cwd=tmp_path)
    assert_one_error_line(proc, "coarse.csv", "repeat an earlier time stamp")


# --------------------------------------------------------- finding 3: outputs are never destroyed

BAD_INPUTS = ("zeros", "empty", "folder")


def _bad_input(tmp_path: Path, kind: str) -> Path:
    p = tmp_path / f"{kind}.mcap"
    if kind == "zeros":
        p.write_bytes(bytes(4096))
    elif kind == "empty":
        p.write_bytes(b"")
    else:
        p.mkdir()
    return p


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".trc", ".csv", ".log", ".mcap"])
@pytest.mark.parametrize("kind", BAD_INPUTS)
def test_a_failed_convert_leaves_the_existing_output(tmp_path: Path, example: Path, suffix: str, kind: str) -> None:
    out = tmp_path / f"out{suffix}"
    assert main(["convert", str(example), str(out)]) == 0
    before = out.read_bytes()
    bad = _bad_input(tmp_path, kind)
    for extra in ([], ["--force"]):
        assert main(["convert", str(bad), str(out), *extra]) == 1
        assert out.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []  # no temporary left


def test_failed_commands_leave_existing_outputs(tmp_path: Path, example: Path) -> None:
    zeros = _bad_input(tmp_path, "zeros")
    sine = ["record", "--simulated", "--test", "sine", "--amplitude", "1e-4", "--duration", "0.5"]
    cases = {
        "export": (["export", str(zeros), "--out", "{out}"], ".csv"),
        "export-parquet": (["export", str(zeros), "--out", "{out}"], ".parquet"),
        "recover": (["recover", str(zeros), "--out", "{out}"], ".mcap"),
        "record-rig": ([*sine, "--rig", "nosuch.toml", "--out", "{out}"], ".mcap"),
        "record-249hz": ([*sine, "--frequency", "249", "--out", "{out}"], ".mcap"),
        "model frf --csv": (["model", "frf", "--f-max", "1e9", "--csv", "{out}"], ".csv"),
        "identify --plot": (["identify", "free-decay", str(zeros), "--plot", "{out}"], ".png"),
    }
    for extra in ([], ["--force"]):  # refused as existing, then failing for its own reason
        for name, (argv, suffix) in cases.items():
            out = tmp_path / f"{name.replace(' ', '_')}{suffix}"
            out.write_bytes(b"precious")
            assert main([a.replace("{out}", str(out)) for a in argv] + extra) == 1, (name, extra)
            assert out.read_bytes() == b"precious", (name, extra)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_existing_outputs_are_refused_without_force(tmp_path: Path, example: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cases = {
        "convert": lambda out, f: ["convert", str(example), str(out), *f],
        "export": lambda out, f: ["export", str(example), "--out", str(out), *f],
        "recover": lambda out, f: ["recover", str(example), "--out", str(out), *f],
        "record": lambda out, f: ["record", "--simulated", "--duration", "0.2", "--out", str(out), *f],
        "model frf --csv": lambda out, f: ["model", "frf", "--n", "5", "--csv", str(out), *f],
    }
    suffix = {"export": ".csv", "model frf --csv": ".csv"}
    for name, argv in cases.items():
        out = tmp_path / f"{name.replace(' ', '_')}{suffix.get(name, '.mcap')}"
        out.write_bytes(b"precious")
        capsys.readouterr()
        assert main(argv(out, [])) == 1, name
        assert "--force" in capsys.readouterr().err, name
        assert out.read_bytes() == b"precious", name
        assert main(argv(out, ["--force"])) == 0, name
        assert out.read_bytes() != b"precious", name


@pytest.mark.parametrize("command", ["convert", "recover", "export"])
def test_an_output_that_is_the_input_through_a_hard_link_is_refused(tmp_path: Path, example: Path, command: str) -> None:
    src = tmp_path / "in.mcap"
    src.write_bytes(example.read_bytes())
    link = tmp_path / ("link.csv" if command == "export" else "link.mcap")
    os.link(src, link)
    before = src.read_bytes()
    argv = {"convert": ["convert", str(src), str(link)],
            "recover": ["recover", str(src), "--out", str(link)],
            "export": ["export", str(src), "--out", str(link)]}[command]
    for extra in ([], ["--force"]):  # --force allows replacing a file, never the input
        proc = hisrig_cli(*argv, *extra, cwd=tmp_path)
        assert_one_error_line(proc, "the same file")
        assert src.read_bytes() == before


def test_atomic_output_replaces_only_on_success(tmp_path: Path) -> None:
    from hisrig.atomic import OutputExistsError, atomic_output

    target = tmp_path / "x.asc.gz"
    target.write_text("old")
    with pytest.raises(OutputExistsError), atomic_output(target):
        pass
    with pytest.raises(RuntimeError), atomic_output(target, force=True) as tmp:
        assert tmp.parent == tmp_path and tmp.name.endswith(".asc.gz") and tmp != target
        tmp.write_text("half")
        raise RuntimeError("writer failed")
    assert target.read_text() == "old"
    with atomic_output(target, force=True) as tmp:
        tmp.write_text("new")
        assert target.read_text() == "old"  # not visible before the end
    assert target.read_text() == "new"
    assert [p.name for p in tmp_path.iterdir()] == ["x.asc.gz"]


# ------------------------------------------------------------------------ finding 7: DBC checks


def test_a_dbc_that_decodes_nothing_is_an_error(tmp_path: Path, example: Path) -> None:
    import re

    text = DBC.read_text()
    # move every message to an extended id nobody sends
    foreign = tmp_path / "foreign.dbc"
    foreign.write_text(re.sub(r"\b(BO_|VAL_) (\d+)\b", lambda m: f"{m.group(1)} {int(m.group(2)) + 0x80001000}", text))
    for argv in (["info", str(example), "--dbc", str(foreign)],
                 ["export", str(example), "--out", "x.csv", "--dbc", str(foreign)],
                 ["convert", str(example), "y.mcap", "--dbc", str(foreign)]):
        proc = hisrig_cli(*argv, cwd=tmp_path)
        assert_one_error_line(proc, "decodes none of the 20447 data frames", "0x100 (3645)", "the DBC has 0x1050 ACT_CMD")
        warns = [ln for ln in proc.stderr.splitlines() if ln.startswith("warning: ")]
        assert any("not the recording's own DBC" in w and "messages missing: 0x050 ACT_CMD" in w for w in warns), \
            proc.stderr  # the warning that explains the error is not lost
    assert sorted(p.name for p in tmp_path.iterdir()) == ["foreign.dbc"]  # no output written


def _other_dbc(tmp_path: Path) -> Path:
    """The recording's DBC with one scale and one offset changed and RIG_OIL (0x180) moved to 0x181."""
    text = DBC.read_text()
    for old, new in (("SG_ body_disp_left : 0|16@1- (2e-06,0)", "SG_ body_disp_left : 0|16@1- (2e-05,0)"),
                     ("SG_ pressure_left_top : 0|24@1+ (1,-100000)", "SG_ pressure_left_top : 0|24@1+ (1,-99000)"),
                     ("BO_ 384", "BO_ 385")):
        assert old in text
        text = text.replace(old, new)
    p = tmp_path / "other.dbc"
    p.write_text(text)
    return p


OTHER_DBC_NEEDLES = ("not the recording's own DBC", "sha256", "messages missing: 0x180 RIG_OIL",
                     "messages added: 0x181 RIG_OIL", "RIG_BODY_DISP.body_disp_left scale 2e-06 -> 2e-05 (x10)",
                     "RIG_PRESS_LEFT.pressure_left_top offset -100000 -> -99000")
UNKNOWN_NEEDLES = ("37 of 20447 data frames have ids the DBC does not know: 0x180 (37)",)


@pytest.mark.parametrize("command", ["info", "export", "convert"])
def test_another_dbc_is_used_with_warnings_naming_the_difference_and_the_unknown_frames(
        tmp_path: Path, example: Path, command: str) -> None:
    other = _other_dbc(tmp_path)
    argv = {"info": ["info", str(example)],
            "export": ["export", str(example), "--out", "x.csv"],
            "convert": ["convert", str(example), "y.mcap"]}[command]
    proc = hisrig_cli(*argv, "--dbc", str(other), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    warns = [ln for ln in proc.stderr.splitlines() if ln.startswith("warning: ")]
    for needles in (OTHER_DBC_NEEDLES, UNKNOWN_NEEDLES):
        assert any(all(n in w for n in needles) for w in warns), (needles, proc.stderr)
    force = [] if command == "info" else ["--force"]
    proc = hisrig_cli(*argv, "--dbc", str(other), "--json", *force, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    warns = json.loads(proc.stdout)["warnings"]
    for needles in (OTHER_DBC_NEEDLES, UNKNOWN_NEEDLES):
        assert any(all(n in w for n in needles) for w in warns), (needles, warns)


def test_the_recordings_own_dbc_is_used_without_a_warning(tmp_path: Path, example: Path) -> None:
    own = tmp_path / "own.dbc"
    own.write_text(DBC.read_text())
    for argv in (["info", str(example), "--dbc", str(own), "--json"],
                 ["export", str(example), "--out", "x.csv", "--dbc", str(own), "--json"]):
        proc = hisrig_cli(*argv, cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
        assert json.loads(proc.stdout)["warnings"] == [], argv


@pytest.mark.parametrize("command", ["info", "export", "convert"])
def test_a_missing_dbc_file_is_named(tmp_path: Path, example: Path, command: str) -> None:
    argv = {"info": ["info", str(example)],
            "export": ["export", str(example), "--out", "x.csv"],
            "convert": ["convert", str(example), "y.mcap"]}[command]
    proc = hisrig_cli(*argv, "--dbc", "missing.dbc", cwd=tmp_path)
    assert_one_error_line(proc, "missing.dbc", "no such CAN database")


# ------------------------------------------------------ finding 8: tracebacks and unhelpful errors


@pytest.mark.parametrize(
    ("argv", "needles"),
    [
        (["record", "--simulated", "--duration", "0.2", "--out", "nodir/x.mcap"], ["nodir"]),
        (["record", "--simulated", "--test", "sine", "--duration", "1e7", "--out", "r.mcap"], ["duration"]),
        (["model", "modes", "--f-max", "1e9"], ["--f-max"]),
        (["model", "frf", "--n", "200001"], ["--n"]),
        (["model", "frf", "--n", "1000000000"], ["--n"]),
        (["model", "modes", "--set", "vehicle.sprung_mass=1e308"], ["vehicle.sprung_mass", "must lie in"]),
        (["model", "modes", "--set", "vehicle.sprung_mass=1e-300"], ["vehicle.sprung_mass", "must lie in"]),
    ],
    ids=["record-nodir", "record-duration", "modes-fmax", "frf-n", "frf-n-1e9", "mass-1e308", "mass-1e-300"],
)
def test_errors_without_traceback(tmp_path: Path, argv: list[str], needles: list[str]) -> None:
    assert_one_error_line(hisrig_cli(*argv, cwd=tmp_path), *needles)


def test_writing_to_a_full_device_is_one_error_line(tmp_path: Path, example: Path) -> None:
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full")
    for name in ("full.mcap", "full.blf"):
        (tmp_path / name).symlink_to("/dev/full")
        proc = hisrig_cli("convert", str(example), name, cwd=tmp_path)
        assert_one_error_line(proc, name, "No space left")


def test_a_binary_rig_file_is_named(tmp_path: Path) -> None:
    p = tmp_path / "rig.toml"
    p.write_bytes(bytes(range(256)) * 4)
    assert_one_error_line(hisrig_cli("rig", "show", "--rig", str(p), cwd=tmp_path), "rig.toml", "not a TOML text")


CSV_CASES = {
    "no-time": ("body_disp_left,body_disp_right\n" + "0.1,0.2\n" * 20, ["line 1", "no 'time' column"]),
    "time-not-first": ("body_disp_left,time\n" + "".join(f"0.1,{i / 100}\n" for i in range(20)),
                       ["line 1", "'time' is column 2"]),
    "semicolons": ("time;body_disp_left\n" + "".join(f"{i / 100};0.1\n" for i in range(20)), ["line 1", "';'"]),
    "header-only": ("time,body_disp_left\n", ["no data rows"]),
    "text-value": ("time,body_disp_left\n" + "".join(f"{i / 100},0.1\n" for i in range(20)) + "0.2,abc\n",
                   ["line 22", "'abc' is not a number"]),
}


@pytest.mark.parametrize("case", list(CSV_CASES))
def test_csv_errors_name_the_line_and_what_was_expected(tmp_path: Path, case: str) -> None:
    text, needles = CSV_CASES[case]
    p = tmp_path / f"{case}.csv"
    p.write_text(text)
    proc = hisrig_cli("identify", "free-decay", str(p), cwd=tmp_path)
    assert_one_error_line(proc, f"{case}.csv", *needles)


def test_warnings_print_as_warning_lines(tmp_path: Path, example: Path) -> None:
    cut = tmp_path / "cut.mcap"
    data = example.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    proc = hisrig_cli("export", str(cut), "--out", "x.csv", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert lines and all(ln.startswith("warning: ") for ln in lines), proc.stderr
    assert ".py:" not in proc.stderr


# --------------------------------------------------------- finding 9: lossy python-can round trips


def test_trc_round_trips_keep_the_channel(tmp_path: Path) -> None:
    from hisrig.io.convert import convert, iter_messages

    a = _mcap(tmp_path / "a.mcap", _frames())
    convert(a, tmp_path / "b.trc")
    convert(tmp_path / "b.trc", tmp_path / "c.mcap")
    convert(tmp_path / "c.mcap", tmp_path / "d.trc")
    for p in ("c.mcap", "d.trc"):
        assert {m.channel for m in iter_messages(tmp_path / p)} == {0}, p


def test_a_classic_dlc_above_8_survives_asc(tmp_path: Path) -> None:
    from hisrig.io.convert import convert, iter_messages

    # python-can reads a classic frame with DLC code 13 (issue_1299.asc) as dlc=32 with 8 bytes
    m = can.Message(timestamp=1.0, arbitration_id=0x3FF, dlc=32, data=bytes(range(8)), is_extended_id=False,
                    check=False, channel=0, is_rx=False)
    a = _mcap(tmp_path / "a.mcap", [m, *_frames(5, t0=1.001)])
    rep = convert(a, tmp_path / "b.asc")
    assert not [w for w in rep["warnings"] if "DLC" in w], rep["warnings"]
    back = list(iter_messages(tmp_path / "b.asc"))
    assert back[0].dlc == 32 and bytes(back[0].data) == bytes(range(8))


def test_what_a_format_cannot_hold_is_counted(tmp_path: Path) -> None:
    from hisrig.io.convert import convert

    err = can.Message(timestamp=1767225600.0, arbitration_id=0x19999999, is_extended_id=True, is_error_frame=True,
                      dlc=102, data=bytes(8), check=False, channel=0, is_rx=False)
    fd = can.Message(timestamp=1767225600.001, arbitration_id=0x200, is_fd=True, bitrate_switch=True,
                     data=bytes(64), channel=0)
    a = _mcap(tmp_path / "a.mcap", [err, fd, *_frames(10, t0=1767225600.002)])
    blf = convert(a, tmp_path / "b.blf")["warnings"]
    assert any("DLC of 1 of 12 frames (e.g. 102 -> 15)" in w for w in blf), blf
    asc = convert(a, tmp_path / "b.asc")["warnings"]
    assert any("absolute start time" in w for w in asc), asc
    assert any("id of 1 of 12 frames" in w for w in asc), asc  # an ASC error frame has no id
    assert any("direction of 1 of 12 frames (e.g. False -> True)" in w for w in asc), asc
    trc = convert(a, tmp_path / "b.trc")
    assert trc["frames"] == 10
    assert any("error frames: 1 frames not converted" in w for w in trc["warnings"]), trc["warnings"]
    assert any("CAN FD frames: 1 frames not converted" in w for w in trc["warnings"]), trc["warnings"]


def _shared_log(name: str) -> Path:
    """A python-can reference log of the shared data (``HISRIG_SHARED``, else the ``shared`` folder beside the checkout)."""
    env = os.environ.get("HISRIG_SHARED")
    bases = [Path(env)] if env else [ROOT.parent / "shared", Path("/work/shared")]
    for base in bases:
        p = base / "data" / "python-can-logs" / name
        if p.is_file():
            return p
    pytest.skip(f"python-can reference log {name} not found (set HISRIG_SHARED)")


def test_real_logs_round_trip_with_their_losses_counted(tmp_path: Path) -> None:
    from hisrig.io.convert import convert, iter_messages

    # issue_1299.asc: a classic frame with DLC code 13 (read as 32) must not come back as 64
    src = _shared_log("issue_1299.asc")
    dlcs = [m.dlc for m in iter_messages(src)]
    assert 32 in dlcs
    convert(src, tmp_path / "a.mcap")
    convert(tmp_path / "a.mcap", tmp_path / "b.asc")
    assert [m.dlc for m in iter_messages(tmp_path / "b.asc")] == dlcs
    # test_CanErrorFrameExt.blf: BLF keeps 4 bits of DLC; the change is a counted warning
    src = _shared_log("test_CanErrorFrameExt.blf")
    convert(src, tmp_path / "e.mcap")
    warns = convert(tmp_path / "e.mcap", tmp_path / "f.blf")["warnings"]
    assert any("BLF did not keep the DLC of 2 of 2 frames (e.g. 102 -> 15)" in w for w in warns), warns


# ------------------------------------------------------------------------ finding 10: small ones


def test_nan_and_inf_in_a_csv_are_warned_about(tmp_path: Path) -> None:
    t = np.arange(2000) / 500.0
    y = np.exp(-t) * np.sin(2 * np.pi * 1.2 * t) * 1e-3
    rows = [f"{a:.6f},{b:.6g}" for a, b in zip(t, y, strict=True)]
    for i in range(5, 2000, 100):  # 1 %
        rows[i] = f"{t[i]:.6f},nan"
    rows[700] = f"{t[700]:.6f},inf"
    p = tmp_path / "gaps.csv"
    p.write_text("time,body_disp_left\n" + "\n".join(rows) + "\n")
    proc = hisrig_cli("identify", "free-decay", str(p), "--signals", "body_disp_left", "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    warns = json.loads(proc.stdout)["warnings"]  # with --json the warnings travel in the document
    assert any("'body_disp_left': 20 empty or NaN, 1 infinite of 2000 values (first at line 7)" in w
               for w in warns), warns
    proc = hisrig_cli("identify", "free-decay", str(p), "--signals", "body_disp_left", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert any(ln.startswith("warning: ") and "20 empty or NaN, 1 infinite" in ln
               for ln in proc.stderr.splitlines()), proc.stderr


def test_replay_refuses_a_nan_speed(tmp_path: Path, example: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", str(example), "-i", "virtual", "-c", "relcli-nan", "--speed", "nan"]) == 1
    assert "--speed nan" in capsys.readouterr().err


def test_a_sine_near_the_command_rate_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "s.mcap"
    # 1e-4 m keeps the velocity and acceleration within the actuator's limits: only the rate refuses it
    assert main(["record", "--simulated", "--test", "sine", "--frequency", "249", "--amplitude", "1e-4",
                 "--duration", "0.5", "--out", str(out)]) == 1
    assert "samples per cycle" in capsys.readouterr().err
    assert not out.exists()
