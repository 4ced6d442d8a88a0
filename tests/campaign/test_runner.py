"""Campaign runner and analysis end to end on the simulated rig; resume after SIGKILL."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hisrig.campaign import parse_plan
from hisrig.campaign.runner import INDEX_NAME, CampaignError, CampaignIndex, run_campaign, verify_recording

TINY = """
name = "tiny"
[rig]
rig = "uts-half-car"
[defaults]
settle = 0.2
[[tests]]
name = "fd"
kind = "free-decay"
duration = 2.5
[tests.conditions]
mean_pressure = 10.0e5
[[tests]]
name = "rnd"
kind = "random"
amplitude = 0.004
duration = 6.0
ramp = 0.3
[tests.conditions]
mean_pressure = 20.0e5
"""

RESUME = """
name = "resume"
[defaults]
settle = 0.2
[[tests]]
name = "one"
kind = "idle"
duration = 1.0
[[tests]]
name = "two"
kind = "random"
amplitude = 0.003
duration = 6.0
[[tests]]
name = "three"
kind = "idle"
duration = 1.0
"""


@pytest.fixture(scope="module")
def tiny_campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("campaign") / "tiny"
    plan = parse_plan(TINY, source="tiny.toml")
    result = run_campaign(plan, out, simulated=True, seed=5, jobs=2, start_time=1767225600.0)  # worker processes
    assert result.recorded == ("fd", "rnd") and result.skipped == ()
    return out


def test_campaign_writes_index_and_named_recordings(tiny_campaign: Path) -> None:
    index = json.loads((tiny_campaign / INDEX_NAME).read_text())
    assert index["format"] == "hisrig-campaign-index" and index["seed"] == 5 and index["simulated"] is True
    files = sorted(p.name for p in tiny_campaign.glob("*.mcap"))
    assert files == ["20260101-0000_fd_ao-10bar-d13.3.mcap", "20260101-0001_rnd_ao-20bar-d13.3.mcap"]
    for entry in index["tests"]:
        assert entry["status"] == "complete"
        assert verify_recording(tiny_campaign / entry["file"], expected_frames=entry["summary"]["frames"]) is None
    from hisrig.io import open_recording

    with open_recording(tiny_campaign / files[1]) as rec:
        user = rec.metadata["user"]
        assert user["campaign"] == "tiny" and user["campaign_test"] == "rnd"
        assert json.loads(user["rig_overrides"]) == {"hydraulics.mean_pressure": 2000000.0}
        assert rec.rig is not None and rec.rig.hydraulics.mean_pressure == 20e5  # conditions reached the sim
        assert rec.metadata["run"]["test"] == "random"
        assert rec.signals().index[0] >= 1767225600.0 + 60  # simulated clock at the planned offset


def test_rerun_skips_finished_tests(tiny_campaign: Path) -> None:
    plan = parse_plan(TINY, source="tiny.toml")
    before = {p.name: p.stat().st_mtime_ns for p in tiny_campaign.glob("*.mcap")}
    result = run_campaign(plan, tiny_campaign, simulated=True, seed=5, jobs=1)
    assert result.recorded == () and result.skipped == ("fd", "rnd")
    assert {p.name: p.stat().st_mtime_ns for p in tiny_campaign.glob("*.mcap")} == before
    with pytest.raises(CampaignError, match="seed=5"):
        run_campaign(plan, tiny_campaign, simulated=True, seed=6, jobs=1)
    other = parse_plan(TINY.replace("duration = 6.0", "duration = 7.0"))
    with pytest.raises(CampaignError, match="another plan"):
        run_campaign(other, tiny_campaign, simulated=True, seed=5, jobs=1)


def test_analysis_and_report(tiny_campaign: Path) -> None:
    from hisrig.campaign.analysis import analyse_campaign
    from hisrig.campaign.report import write_report

    analysis = analyse_campaign(tiny_campaign, jobs=1)
    doc = analysis.doc
    assert doc["errors"] == []
    (fd,) = doc["free_decay"]
    assert {m["name"] for m in fd["modes"]} == {"bounce", "roll"}
    bounce = next(m for m in fd["modes"] if m["name"] == "bounce")
    assert bounce["f_n_ci95"][0] < bounce["f_n_hz"] < bounce["f_n_ci95"][1]
    assert 0.8 < bounce["f_n_hz"] < 1.3 and 0.05 < bounce["zeta"] < 0.6
    assert "bounce" in fd["truth"] and len(fd["truth"]["bounce"]["points"]) == 3
    (tr,) = doc["transmissibility"]
    assert set(tr["outputs"]) == {"bounce", "roll"}
    assert tr["truth"]["hydraulics.valves.cylinder"] > 0
    (group,) = doc["valve_fit"]["groups"].values()
    params = group["per_test"]["parameters"]
    assert set(params) == {"hydraulics.valves.cylinder@rnd", "hydraulics.valves.accumulator@rnd"}
    assert all(p["ci95"][0] < p["value"] < p["ci95"][1] for p in params.values())
    assert doc["checks"], "a simulated campaign compares identified values with the truth"
    files = write_report(analysis, tiny_campaign / "report")
    html = Path(files["html"]).read_text()
    assert html.count("src='data:image/png;base64,") >= 4
    assert "Table 7.7" in html and "Warnings" in html
    js = json.loads(Path(files["json"]).read_text())
    assert js["valve_fit"]["groups"] and js["free_decay"][0]["test"] == "fd"
    assert all(Path(f).stat().st_size > 1000 for f in files["figures"])


def test_cli_show_and_errors(tiny_campaign: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from hisrig.cli import main

    assert main(["campaign", "show", "default", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert len(doc["tests"]) == 11
    d165 = [t for t in doc["tests"] if t["conditions"].get("line_diameter") == 0.0165]
    assert [t["name"] for t in d165] == ["ao-20bar-d16.5", "as-20bar-d16.5"]     # the thesis' alternative line
    # (the analyse command itself runs end to end in tests/campaign/test_demo.py through ``hisrig demo``)
    assert main(["campaign", "analyse", str(tiny_campaign / "nothing")]) == 1
    assert "no campaign index" in capsys.readouterr().err


HOLD_IN_TEST_TWO = """
import pathlib, sys, threading
from hisrig.campaign import parse_plan
from hisrig.campaign.runner import run_campaign

plan_path, out, marker = sys.argv[1:4]
plan = parse_plan(pathlib.Path(plan_path).read_text(), source=plan_path)

def progress(name, elapsed, total):
    # the progress hook holds the run inside test two (data recorded and flushed), so the
    # parent kills it in that state whatever the machine's speed
    if name == "two" and elapsed >= 3.0:
        pathlib.Path(marker).write_text("held")
        threading.Event().wait()

run_campaign(plan, out, simulated=True, seed=2, jobs=1, progress=progress)
"""


def _wait_for(cond, proc: subprocess.Popen, what: str, timeout_s: float = 300.0) -> None:
    """Poll ``cond()`` until it holds (a state, not a speed: the deadline only ends a hang)."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, f"{what}: never reached"
        time.sleep(0.05)


def test_resume_after_sigkill_during_test_two(tmp_path: Path) -> None:
    plan_path = tmp_path / "resume.toml"
    plan_path.write_text(RESUME)
    out = tmp_path / "run"
    marker = tmp_path / "held"
    script = tmp_path / "hold.py"
    script.write_text(HOLD_IN_TEST_TWO)
    proc = subprocess.Popen(
        [sys.executable, str(script), str(plan_path), str(out), str(marker)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )

    def partial_has_data() -> bool:
        try:
            e = json.loads((out / INDEX_NAME).read_text())["tests"][1]
        except (OSError, json.JSONDecodeError, KeyError, IndexError):
            return False
        part = out / str(e.get("partial"))
        return e.get("status") == "running" and part.exists() and part.stat().st_size > 50_000

    try:
        _wait_for(marker.exists, proc, "the hold inside test two")
        _wait_for(partial_has_data, proc, "a flushed partial file of test two")  # the writer's flush
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()
    index = CampaignIndex.load(out)
    assert index is not None
    assert [e["status"] for e in index.tests] == ["complete", "running", "pending"]
    first = out / index.tests[0]["file"]
    stat = first.stat()
    assert list(out.glob("*_two_*.partial.mcap")), "the broken test left its partial file"
    plan = parse_plan(RESUME, source=str(plan_path))
    result = run_campaign(plan, out, simulated=True, seed=2, jobs=1)
    assert result.skipped == ("one",) and result.recorded == ("two", "three")
    assert first.stat().st_mtime_ns == stat.st_mtime_ns and first.stat().st_ino == stat.st_ino
    assert not list(out.glob("*.partial.mcap"))
    index = CampaignIndex.load(out)
    assert index is not None and [e["status"] for e in index.tests] == ["complete"] * 3
    for e in index.tests:
        assert verify_recording(out / e["file"], expected_frames=e["summary"]["frames"]) is None


def test_broken_finished_file_is_redone(tmp_path: Path) -> None:
    plan = parse_plan(RESUME.replace("duration = 6.0", "duration = 1.0"), source="r.toml")
    out = tmp_path / "r"
    run_campaign(plan, out, simulated=True, seed=0, jobs=1)
    index = CampaignIndex.load(out)
    assert index is not None
    victim = out / index.tests[2]["file"]
    data = victim.read_bytes()
    victim.write_bytes(data[: len(data) // 2])  # truncated after the fact
    assert verify_recording(victim) is not None
    result = run_campaign(plan, out, simulated=True, seed=0, jobs=1)
    assert result.recorded == ("three",) and result.skipped == ("one", "two")


def test_sigterm_during_a_test_leaves_finished_files_and_a_readable_partial(tmp_path: Path) -> None:
    plan_path = tmp_path / "resume.toml"
    plan_path.write_text(RESUME)
    out = tmp_path / "term"
    marker = tmp_path / "held"
    script = tmp_path / "hold.py"
    script.write_text(HOLD_IN_TEST_TWO)  # held inside test two: the signal comes in that state
    proc = subprocess.Popen(
        [sys.executable, str(script), str(plan_path), str(out), str(marker)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        _wait_for(marker.exists, proc, "the hold inside test two")
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode != 0
    index = CampaignIndex.load(out)
    assert index is not None
    assert [e["status"] for e in index.tests] == ["complete", "aborted", "pending"], err
    assert verify_recording(out / index.tests[0]["file"]) is None
    (partial,) = out.glob("*_two_*.partial.mcap")
    assert verify_recording(partial) is None  # the session unwound: the file was finished, not cut
    from hisrig.io import open_recording

    with open_recording(partial) as rec:
        names = [e["name"] for e in rec.events]
        enable = rec.signals()["enable"].dropna().to_numpy()
    assert "actuator_enabled" in names and enable.max() == 1
    assert enable[-1] == 0  # the commander sent its safe state (disabled) while unwinding


def test_operator_confirmation_and_real_rig_arguments(tmp_path: Path) -> None:
    plan = parse_plan(RESUME, source="r.toml")
    seen = []

    def refuse(test):  # type: ignore[no-untyped-def]
        seen.append((test.name, dict(test.conditions)))
        return False

    with pytest.raises(CampaignError, match="stopped by the operator before test 'one'"):
        run_campaign(plan, tmp_path / "c", simulated=True, jobs=1, confirm=refuse)
    assert seen == [("one", {})]
    index = CampaignIndex.load(tmp_path / "c")
    assert index is not None and [e["status"] for e in index.tests] == ["pending"] * 3
    with pytest.raises(ValueError, match="needs bus="):
        run_campaign(plan, tmp_path / "d", simulated=False)
    from hisrig.cli import main

    assert main(["campaign", "run", "default", "--out", str(tmp_path / "e")]) == 1  # no bus given
