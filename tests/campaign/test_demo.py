"""``hisrig demo``: identified values against the simulator's truth, on a reduced and on the full plan."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hisrig.cli import main
from hisrig.cli.demo import check_failures

# the default plan's free decay with valves and one forced test, shortened
REDUCED = """
name = "reduced-demo"
[defaults.conditions]
line_diameter = 0.0133
[[tests]]
name = "fd-his-valves"
kind = "free-decay"
duration = 3.5
[tests.conditions]
arrangement = "anti-oppositional"
mean_pressure = 10.0e5
[[tests]]
name = "ao-20bar"
kind = "random"
amplitude = 0.005
f_start = 0.5
f_end = 20.0
duration = 14.0
[tests.conditions]
arrangement = "anti-oppositional"
mean_pressure = 20.0e5
"""

TOLERANCE = 0.2
"""Interval widening (fraction of the identified value) that covers the simulator-versus-model
discrepancy measured on the full demo (up to ~15 % for the accumulator valves)."""


def _run_demo(tmp: Path, plan: str, capsys: pytest.CaptureFixture[str], jobs: str = "1") -> dict:  # type: ignore[type-arg]
    out = tmp / "demo"
    code = main(["demo", "--plan", plan, "--out", str(out), "--json", "--check", "--check-tolerance",
                 str(TOLERANCE), "--no-progress", "--jobs", jobs])
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    doc["_code"] = code
    doc["_err"] = captured.err
    return doc


def _assert_agrees(doc: dict) -> None:  # type: ignore[type-arg]
    checks = doc["checks"]
    names = " ".join(c["what"] for c in checks)
    assert "bounce zeta" in names and "roll zeta" in names
    assert "hydraulics.valves.cylinder@" in names and "hydraulics.valves.accumulator@" in names
    assert check_failures({"checks": checks}, TOLERANCE) == [], doc["_err"]
    assert doc["_code"] == 0, doc["_err"]
    report = Path(doc["report"]["html"])
    assert report.exists() and "data:image/png;base64," in report.read_text()


def test_reduced_demo_agrees_with_the_truth(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    plan = tmp_path / "reduced.toml"
    plan.write_text(REDUCED)
    doc = _run_demo(tmp_path, str(plan), capsys)
    _assert_agrees(doc)
    # the check mode fails when the truth is outside the intervals
    bad = {"checks": [{"what": "x", "identified": 1.0, "ci95": [0.9, 1.1], "truth": 2.0, "pass": False}]}
    assert check_failures(bad, 0.15) and not check_failures(bad, 1.0)


@pytest.mark.slow
def test_full_demo_agrees_with_the_truth(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    doc = _run_demo(tmp_path, "default", capsys, jobs="2")
    _assert_agrees(doc)
    assert len(doc["recorded"]) == 11


EXAMPLES = Path(__file__).resolve().parents[2] / "recordings" / "examples"


def test_committed_examples_follow_the_convention() -> None:
    import re

    from hisrig.io import open_recording

    files = sorted(EXAMPLES.glob("*.mcap"))
    assert [f.name for f in files] == ["20260101-0000_free-decay_ao-10bar-d13.3.mcap",
                                       "20260101-0001_random_ao-20bar-d13.3.mcap"]
    for f in files:
        assert re.match(r"^\d{8}-\d{4}_[A-Za-z0-9.-]+_[A-Za-z0-9.-]+\.mcap$", f.name)
        assert f.stat().st_size < 600_000
        with open_recording(f) as rec:
            meta = rec.metadata
            assert rec.rig is not None
            assert meta["run"]["test"] in ("free-decay", "random")
            for key in ("campaign", "rig_config", "calibration", "dbc_sha256", "mass_configuration_name"):
                assert meta["user"][key]
            assert meta["run"]["mass_configuration"] and meta["run"]["hisrig_version"]
            assert rec.losses["dropped"] == 0
            assert len(rec.events) >= 4


@pytest.mark.slow
def test_examples_regenerate(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import numpy as np

    from hisrig.io import open_recording

    assert main(["demo", "--examples", str(tmp_path), "--no-progress"]) == 0
    capsys.readouterr()
    order = ["timestamp_ns", "arbitration_id", "direction"]
    for f in sorted(EXAMPLES.glob("*.mcap")):
        a = np.sort(open_recording(f).frames, order=order)
        b = np.sort(open_recording(tmp_path / f.name).frames, order=order)
        assert all(np.array_equal(a[n], b[n]) for n in a.dtype.names)


@pytest.mark.slow
@pytest.mark.timeout(1800)      # three simulated multisines of 65 s: a hang guard on a loaded machine
def test_bla_plan_distortion_quadratic_against_linear_valves(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The embedded bla plan: quadratic valves distort above the noise around the modes, linear ones do not."""
    out = tmp_path / "bla"
    assert main(["demo", "--plan", "bla", "--out", str(out), "--json", "--no-progress", "--jobs", "2"]) == 0
    doc = json.loads(capsys.readouterr().out)
    analysis = json.loads(Path(doc["report"]["json"]).read_text())
    bla = {d["test"]: d["bla"] for d in analysis["transmissibility"]}
    assert set(bla) == {"ms-quadratic", "ms-linear", "ms-linear-noseals"}
    for b in bla.values():
        assert b["realisations"] == 4 and b["periods"] == [2, 2, 2, 2]
        for o in b["outputs"].values():
            assert len(o["noise_std"]) == len(o["distortion_std"]) == len(b["f_hz"])
    quad = [o["distortion_rel_modes"] for o in bla["ms-quadratic"]["outputs"].values()]
    lin = [o["distortion_rel_modes"] for o in bla["ms-linear"]["outputs"].values()]
    ratio = {k: [o["distortion_to_noise_modes"] for o in b["outputs"].values()] for k, b in bla.items()}
    print(f"\ndistortion std / |G| around the modes: quadratic {quad}, linear {lin}; distortion / noise {ratio}")
    # quadratic valves: distortion of several % of |G|, far above the noise; linear valves with the Coulomb
    # seals: an order of magnitude less; a linear rig (no seal friction): within the noise
    assert min(quad) > 0.03 and min(ratio["ms-quadratic"]) > 3
    assert max(lin) < 0.01 and all(q > 5 * x for q, x in zip(quad, lin, strict=True))
    assert max(ratio["ms-linear-noseals"]) < 1.5
    html = Path(doc["report"]["html"]).read_text()
    assert "Best linear approximation (multisine tests)" in html and (out / "report" / "bla_distortion.png").exists()
    # the three rig variants are separate valve-fit groups, each checked against its truth
    assert len(analysis["valve_fit"]["groups"]) == 3
    assert all(c["pass"] for c in analysis["checks"]), [c for c in analysis["checks"] if not c["pass"]]
