"""The rig and model commands of the contract, run in-process through hisrig.cli.main."""

import json

import numpy as np
import pytest

from hisrig.cli import main


def run_json(capsys, argv):
    assert main(argv) == 0
    out = capsys.readouterr().out
    return json.loads(out)


def test_rig_show_json_is_nested_like_the_toml(capsys):
    doc = run_json(capsys, ["rig", "show", "--json", "--set", "hydraulics.valves.cylinder=4e8"])
    assert doc["name"] == "uts-half-car"
    assert doc["hydraulics"]["valves"]["cylinder"] == 4e8
    assert doc["vehicle"]["unsprung_mass"] == [50.0, 50.0]
    assert set(doc) >= {"name", "vehicle", "hydraulics", "bushing", "can"}


def test_model_modes_json_has_the_contract_keys(capsys):
    doc = run_json(capsys, ["model", "modes", "--json", "--f-max", "300"])
    assert doc["modes"]
    for m in doc["modes"]:
        assert {"name", "f_n_hz", "f_d_hz", "zeta"} <= set(m)
        assert m["name"] in {"bounce", "roll", "wheel_hop_sync", "wheel_hop_opp", "fluid", "other"}
        assert m["f_n_hz"] < 300
    names = [m["name"] for m in doc["modes"]]
    assert names.count("bounce") == 1 and names.count("roll") == 1


def test_model_frf_json_has_every_contract_output(capsys):
    doc = run_json(capsys, ["model", "frf", "--json", "--n", "7", "--f-min", "0.5", "--f-max", "20"])
    assert len(doc["f_hz"]) == 7
    assert np.allclose(doc["f_hz"], np.geomspace(0.5, 20, 7))
    required = [
        "bounce_acc", "roll_acc", "body_disp_left", "body_disp_right", "susp_defl_left", "susp_defl_right",
        "tyre_force_left", "tyre_force_right", "pressure_left_top", "pressure_left_bottom",
        "pressure_right_top", "pressure_right_bottom",
    ]
    for out in required:
        for inp in ("road_left", "road_right"):
            entry = doc["frf"][out][inp]
            assert len(entry["re"]) == 7 and len(entry["im"]) == 7


def test_model_frf_csv_and_plot(tmp_path, capsys):
    csv_path = tmp_path / "frf.csv"
    png = tmp_path / "frf.png"
    assert main(["model", "frf", "--csv", str(csv_path), "--n", "5", "--plot", str(png)]) == 0
    header = csv_path.read_text().splitlines()[0].split(",")
    assert header[0] == "f_hz" and "bounce_acc:road_left:re" in header
    assert len(csv_path.read_text().splitlines()) == 6
    assert png.stat().st_size > 1000


def test_model_ride_json_and_sweep(capsys):
    doc = run_json(capsys, ["model", "ride", "--json", "--road-class", "B", "--speed", "15"])
    for key in ("bounce_acc_weighted", "roll_acc_weighted", "susp_defl_left", "susp_defl_right", "tyre_force_left", "tyre_force_right"):
        assert doc["indices"][key] > 0
    doc2 = run_json(capsys, ["model", "ride", "--json", "--sweep", "hydraulics.valves.cylinder=1e8,5e8"])
    assert [p["value"] for p in doc2["sweep"]["points"]] == [1e8, 5e8]
    # a rougher road scales every index by sqrt(4) = 2 (class C has 4x the PSD of class B)
    doc_c = run_json(capsys, ["model", "ride", "--json", "--road-class", "C", "--speed", "15"])
    assert doc_c["indices"]["susp_defl_left"] == pytest.approx(2 * doc["indices"]["susp_defl_left"])


def test_errors_are_one_line_on_stderr(capsys):
    assert main(["rig", "show", "--set", "vehicle.sprung_mass=-5"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: vehicle.sprung_mass: must be > 0")
    assert main(["model", "frf", "--f-min", "10", "--f-max", "1"]) == 1
    assert "error: need 0 < --f-min" in capsys.readouterr().err
    assert main(["model", "modes", "--rig", "/no/such/rig.toml"]) == 1
    assert "no such file" in capsys.readouterr().err


def test_bottomed_accumulator_warns_on_stderr_and_in_json(capsys):
    doc = run_json(capsys, ["model", "frf", "--json", "--n", "3", "--set", "hydraulics.mean_pressure=5e5"])
    assert any("bottomed out" in w for w in doc["warnings"])
