"""``hisrig optimise`` and ``hisrig model ride --designs`` end to end."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hisrig.cli import main

pytest.importorskip("pymoo")


def _run(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_optimise_json_shape_and_report(capsys, tmp_path):
    out = tmp_path / "run"
    code, stdout, stderr = _run(capsys, "optimise", "--budget", "60", "--seed", "2", "--out", str(out), "--json",
                                "--no-progress")
    assert code == 0, stderr
    doc = json.loads(stdout)
    assert doc["objectives"] == ["J1_ride", "J2_working_space", "J3_road_holding"]
    assert {"objectives", "variables", "sets", "sensitivity"} <= set(doc)
    assert all(set(v) == {"key", "lower", "upper", "scale"} for v in doc["variables"])
    pre = next(v for v in doc["variables"] if v["key"] == "hydraulics.accumulator.precharge")
    assert (pre["lower"], pre["upper"]) == (4.5e5, 22.5e5)  # the union of the sets' bounds
    assert [s["name"] for s in doc["sets"]] == ["his-15bar", "his-20bar", "his-25bar", "conventional"]
    for s in doc["sets"]:
        assert {"name", "fixed", "pareto", "utopia", "compromise", "base_points", "evaluations", "hypervolume"} <= set(s)
        assert s["evaluations"] <= 60 and s["pareto"]
        p = s["pareto"][0]
        assert set(p["objectives"]) == set(doc["objectives"]) and p["design"]
        assert set(s["base_points"]) == {"J1_min", "J2_min", "J3_min", "N_min"}
        assert set(s["compromise"]) == {"design", "objectives"} and s["compromise"] == s["base_points"]["N_min"]
        assert set(s["utopia"]) == set(doc["objectives"]) and isinstance(s["hypervolume"], float)
    assert doc["comparison"]["his_improves"] in (True, False)
    assert len(doc["sensitivity"]) == 4 and doc["sensitivity_summary"]
    for f in ("optimise.json", "report.html", "pareto_his-20bar.csv", "sensitivity.csv", "fig_objective_space.png"):
        assert (out / f).is_file(), f
    assert "Does HIS improve the compromise" in (out / "report.html").read_text(encoding="utf-8")
    assert (out / "report.html").stat().st_mode & 0o777 == 0o644  # readable by all, like any other output
    # an existing run is never overwritten without --resume
    code, _, stderr = _run(capsys, "optimise", "--budget", "60", "--out", str(out), "--no-progress")
    assert code == 1 and stderr.startswith("error:") and "--resume" in stderr
    # --resume finds every set finished and gives the same sets
    code, stdout2, stderr = _run(capsys, "optimise", "--budget", "60", "--seed", "2", "--out", str(out), "--json",
                                 "--resume", "--no-progress")
    assert code == 0, stderr
    assert json.loads(stdout2)["sets"] == doc["sets"]


def test_resume_after_sigkill_gives_the_uninterrupted_result(capsys, tmp_path):
    out = tmp_path / "killed"
    argv = ["optimise", "--budget", "240", "--seed", "3", "--no-sensitivity", "--out", str(out)]
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2]))
    log = tmp_path / "stderr.txt"  # a file, as a CI log: not a terminal
    with log.open("wb") as err_file:
        proc = subprocess.Popen([sys.executable, "-m", "hisrig", *argv], stdout=subprocess.DEVNULL, stderr=err_file,
                                env=env)
    try:
        deadline = time.monotonic() + 120
        ckpt = out / "checkpoints" / "his-20bar.ckpt"  # the first set is done, the second under way
        while not ckpt.exists():
            assert proc.poll() is None, log.read_text()
            assert time.monotonic() < deadline, "the second set never started"
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    err = log.read_text(encoding="utf-8")
    assert "\r" not in err and "eval" not in err  # progress is on, but no bar floods a log
    assert not (out / "optimise.json").exists()
    code, stdout, stderr = _run(capsys, *argv, "--resume", "--json", "--no-progress")
    assert code == 0, stderr
    resumed = json.loads(stdout)
    code, stdout, stderr = _run(capsys, *argv[:-1], str(tmp_path / "whole"), "--json", "--no-progress")
    assert code == 0, stderr
    assert resumed["sets"] == json.loads(stdout)["sets"]


def test_optimise_errors(capsys, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n[[sets]]\nname = "a"\nvariables = [{key = "vehicle.sprung_mass", lower = 2, upper = 1}]\n')
    code, stdout, stderr = _run(capsys, "optimise", str(bad), "--no-progress")
    assert code == 1 and stdout == ""
    assert stderr.startswith("error: plan") and "lower < upper" in stderr and "Traceback" not in stderr
    code, _, stderr = _run(capsys, "optimise", "--resume", "--no-progress")
    assert code == 1 and "--out" in stderr


def test_model_ride_designs(capsys, tmp_path):
    csv = tmp_path / "designs.csv"
    csv.write_text("hydraulics.valves.cylinder,vehicle.spring_stiffness,hydraulics.arrangement\n"
                   "5e8,25000,anti-oppositional\n1e9,30000,none\n")
    code, stdout, stderr = _run(capsys, "model", "ride", "--designs", str(csv), "--json")
    assert code == 0, stderr
    designs = json.loads(stdout)["designs"]
    assert len(designs) == 2
    assert designs[1]["design"]["hydraulics.arrangement"] == "none"
    code, single, _ = _run(capsys, "model", "ride", "--json")
    ref = json.loads(single)["indices"]
    for k, v in ref.items():  # the default rig's values: the first row is the default design
        assert designs[0]["indices"][k] == pytest.approx(v, rel=1e-9)
    assert designs[0]["objectives"]["J1_ride"] == pytest.approx(ref["bounce_acc_weighted"], rel=1e-12)
    assert designs[0]["objectives"]["J2_working_space"] == pytest.approx(max(ref["susp_defl_left"], ref["susp_defl_right"]))
    bad = tmp_path / "bad.csv"
    bad.write_text("hydraulics.valves.cylinder\n-1\n")
    code, stdout, stderr = _run(capsys, "model", "ride", "--designs", str(bad))
    assert code == 1 and stdout == "" and "line 2" in stderr and "hydraulics.valves.cylinder" in stderr
    bad.write_text("hydraulics.valves.cylinder,vehicle.sprung_mass\n1e8\n")
    code, _, stderr = _run(capsys, "model", "ride", "--designs", str(bad))
    assert code == 1 and "line 2" in stderr
