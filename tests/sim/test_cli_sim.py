"""``hisrig sim compare``."""

from __future__ import annotations

import json

from hisrig.cli import main


def test_sim_compare_json(capsys):
    rc = main(["sim", "compare", "--json", "--amplitudes", "0.002,0.02", "--duration", "2"])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    names = [m["name"] for m in doc["modes"]]
    assert names[:2] == ["bounce", "roll"]
    for m in doc["modes"]:
        assert set(m["simulated"]) == {"2mm", "20mm"}
        for s in m["simulated"].values():
            assert {"f_n_hz", "zeta", "f_n_diff_percent", "zeta_diff_percent", "identifiable"} <= set(s)
        assert m["model"]["f_n_hz"] > 0
        ref = m["linear_valve_reference"]
        if m["name"] in ("bounce", "roll"):  # linear valves reproduce the model closely
            assert abs(ref["f_n_diff_percent"]) < 1.0
            assert abs(ref["zeta_diff_percent"]) < 3.0
    assert doc["valve_law"] == "quadratic"


def test_sim_compare_table_and_errors(capsys):
    assert main(["sim", "compare", "--amplitudes", "0.002", "--duration", "1.5"]) == 0
    out = capsys.readouterr().out
    assert "bounce" in out and "model f_n" in out
    assert main(["sim", "compare", "--amplitudes", "x"]) == 1
    assert "error: --amplitudes" in capsys.readouterr().err
    assert main(["sim", "compare", "--set", "hydraulics.arrangement=none"]) == 1
    assert "needs a hydraulic arrangement" in capsys.readouterr().err


def test_sim_frf_json_and_plot(capsys, tmp_path):
    png = tmp_path / "frf.png"
    rc = main(["sim", "frf", "--json", "--frequencies", "2,8", "--plot", str(png)])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["f_hz"] == [2.0, 8.0]
    for entry in doc["outputs"].values():
        sim = complex(entry["simulated"]["re"][1], entry["simulated"]["im"][1])
        hb = complex(entry["harmonic_balance"]["re"][1], entry["harmonic_balance"]["im"][1])
        assert abs(sim / hb - 1) < 0.05
    assert png.stat().st_size > 1000
    assert main(["sim", "frf", "--frequencies", "0"]) == 1
