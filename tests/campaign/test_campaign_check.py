"""``campaign run`` runs the pre-test check before its first test and stops on a no-go."""

from __future__ import annotations

from pathlib import Path

import pytest

from hisrig.cli import main

pytestmark = pytest.mark.timeout(180)

PLAN = """
name = "check"
[defaults]
settle = 0.1
[[tests]]
name = "rest"
kind = "idle"
duration = 0.5
"""


def _run(tmp_path: Path, *extra: str) -> tuple[int, Path]:
    plan = tmp_path / "plan.toml"
    plan.write_text(PLAN, encoding="utf-8")
    out = tmp_path / "c"
    argv = ["campaign", "run", str(plan), "--simulated", "--yes", "--no-progress", "--out", str(out), *extra]
    return main(argv), out


def test_a_no_go_stops_the_campaign_before_anything_is_recorded(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # no displacement noise: the sensors of the resting rig read one value, a flat line
    rc, out = _run(tmp_path, "--set", "simulator.noise_displacement=0")
    assert rc == 1
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1, cap.err
    assert lines[0].startswith("error: pre-test check: NO-GO, no test was run (6 problem(s)): road_left: flat line")
    assert "body_disp_left: flat line at 0 m for 2000 of 2000 samples (2 s)" in lines[0]
    assert not out.exists()  # the check runs before the campaign folder is made


def test_a_go_runs_the_tests(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc, out = _run(tmp_path)
    assert rc == 0, capsys.readouterr().err
    assert len(list(out.glob("*_rest_*.mcap"))) == 1
