"""``hisrig identify ...`` and ``hisrig fit valves`` in-process on CSV sources (docs/contract.md §4 keys)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from hisrig.cli import main
from hisrig.cli._sources import dwell_steps, load_source, split_source_spec
from hisrig.errors import HisrigWarning
from hisrig.model import frequency_response, load_rig

TRUE = {"hydraulics.valves.cylinder": 4.2e8, "hydraulics.valves.accumulator": 2.5e8}


def released(t: np.ndarray, f: float, z: float, a: float) -> np.ndarray:
    wn = 2 * math.pi * f
    s = z * wn
    wd = wn * math.sqrt(1 - z * z)
    return a * np.exp(-s * t) * (np.cos(wd * t) + s / wd * np.sin(wd * t))


def write_csv(path: Path, cols: dict[str, np.ndarray]) -> None:
    names = list(cols)
    np.savetxt(path, np.column_stack([cols[n] for n in names]), delimiter=",",
               header=",".join(names), comments="")


@pytest.fixture
def decay_csv(tmp_path: Path) -> Path:
    rng = np.random.default_rng(0)
    t = np.arange(0, 10, 1 / 200)
    b, r = released(t, 1.2, 0.25, 0.01), released(t, 1.6, 0.35, 0.006)
    left, right = b + r, b - r
    sig = np.sqrt(np.mean(left**2)) / 31.6
    p = tmp_path / "decay.csv"
    write_csv(p, {"time": t + 3.0, "body_disp_left": left + rng.normal(0, sig, t.size),
                  "body_disp_right": right + rng.normal(0, sig, t.size)})
    return p


def random_csv(path: Path, pressure: float, rng: np.random.Generator) -> Path:
    rig = load_rig("uts-half-car").with_values({"hydraulics.mean_pressure": pressure, **TRUE})
    fs, n = 40.0, int(40.0 * 320)
    fk = np.fft.rfftfreq(n, 1 / fs)
    h = np.zeros((2, fk.size), complex)
    h[:, 1:] = frequency_response(rig, fk[1:], outputs=["body_disp_left", "body_disp_right"]).h[:, 0, :]
    u_f = np.zeros(fk.size, complex)
    band = (fk >= 0.1) & (fk <= 10)
    u_f[band] = rng.normal(size=band.sum()) + 1j * rng.normal(size=band.sum())
    scale = 0.005 / np.fft.irfft(u_f, n).std()
    u = np.fft.irfft(u_f * scale, n)
    y = np.fft.irfft(h * u_f[None, :] * scale, n)
    y += 0.05 * y.std(axis=1, keepdims=True) * rng.normal(size=y.shape)
    write_csv(path, {"time": np.arange(n) / fs, "road_left": u, "body_disp_left": y[0],
                     "body_disp_right": y[1]})
    return path


def run_json(capsys: pytest.CaptureFixture[str], argv: list[str]) -> dict:
    assert main(argv) == 0
    out = capsys.readouterr().out
    return json.loads(out)


def test_free_decay_json_keys_and_names(decay_csv: Path, capsys: pytest.CaptureFixture[str],
                                        tmp_path: Path) -> None:
    png = tmp_path / "fd.png"
    doc = run_json(capsys, ["identify", "free-decay", str(decay_csv), "--json", "--plot", str(png)])
    assert [m["name"] for m in doc["modes"]] == ["bounce", "roll"]
    for m in doc["modes"]:
        assert {"name", "f_n_hz", "zeta", "f_n_ci95", "zeta_ci95"} <= set(m)
        assert m["f_n_ci95"][0] < m["f_n_hz"] < m["f_n_ci95"][1]
    assert doc["modes"][0]["f_n_hz"] == pytest.approx(1.2, rel=0.01)
    assert any(w.startswith("few_cycles") for w in doc["warnings"])
    assert doc["fit"]["t_start"] >= 3.0
    assert "bounce" in doc["zeta_vs_amplitude"] and doc["stabilisation"]
    assert png.stat().st_size > 10_000


def test_free_decay_text_and_signal_choice(decay_csv: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["identify", "free-decay", str(decay_csv), "--signals", "body_disp_left", "--modes", "2"]) == 0
    captured = capsys.readouterr()
    assert "mode1" in captured.out and "zeta" in captured.out
    assert main(["identify", "free-decay", str(decay_csv), "--signals", "nope"]) == 1
    assert "error:" in capsys.readouterr().err


def test_transmissibility_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = random_csv(tmp_path / "r20.csv", 20e5, np.random.default_rng(1))
    png = tmp_path / "tr.png"
    doc = run_json(capsys, ["identify", "transmissibility", str(src), "--input", "road_left",
                            "--output", "body_disp_left", "--output", "bounce,roll", "--json",
                            "--plot", str(png)])
    assert set(doc["outputs"]) == {"body_disp_left", "bounce", "roll"}
    for o in doc["outputs"].values():
        assert {"re", "im", "coherence", "mag_err"} <= set(o)
        assert len(o["re"]) == len(doc["f_hz"])
    assert doc["n_eff"] == pytest.approx(doc["n_seg"] * 0.947, rel=0.02)
    f = np.array(doc["f_hz"])
    k = int(np.argmin(np.abs(f - 1.0)))
    model = frequency_response(load_rig("uts-half-car").with_values(
        {"hydraulics.mean_pressure": 20e5, **TRUE}), [f[k]], outputs=["body_disp_left"]).h[0, 0, 0]
    meas = complex(doc["outputs"]["body_disp_left"]["re"][k], doc["outputs"]["body_disp_left"]["im"][k])
    assert abs(meas - model) < 5 * doc["outputs"]["body_disp_left"]["mag_err"][k] + 1e-3
    assert png.exists()


def test_fit_valves_json_with_per_source_conditions(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rng = np.random.default_rng(2)
    specs = [f"{random_csv(tmp_path / f'r{int(p / 1e5)}.csv', p, rng)}@hydraulics.mean_pressure={p:g}"
             for p in (15e5, 20e5, 25e5)]
    png = tmp_path / "vf.png"
    doc = run_json(capsys, ["fit", "valves", *specs, "--json", "--plot", str(png)])
    assert {"parameters", "sse", "reduced_chi2", "fit_percent"} <= set(doc)
    for key, true in TRUE.items():
        p = doc["parameters"][key]
        assert {"value", "std", "ci95", "at_bound"} <= set(p)
        assert abs(p["value"] / true - 1) < 0.01
        assert not p["at_bound"]
    assert set(doc["fit_percent"]) == {"body_disp_left", "body_disp_right"}
    assert [t["mean_pressure_pa"] for t in doc["tests"]] == [15e5, 20e5, 25e5]
    assert 0.7 < doc["reduced_chi2"] < 2.0
    assert png.stat().st_size > 10_000


def test_source_helpers(tmp_path: Path) -> None:
    assert split_source_spec("a/b.csv@k=1,j=2") == ("a/b.csv", ["k=1", "j=2"])
    assert split_source_spec("me@host/b.csv") == ("me@host/b.csv", [])
    # a jittered, gappy CSV is put on a uniform grid; a NaN gap is interpolated and reported
    t = np.arange(0, 5, 0.01) + np.random.default_rng(0).uniform(-2e-4, 2e-4, 500)
    y = np.sin(2 * np.pi * t)
    y[100] = np.nan
    p = tmp_path / "j.csv"
    write_csv(p, {"time": t, "body_disp_left": y, "body_disp_right": y})
    with pytest.warns(HisrigWarning, match=r"'body_disp_(left|right)': 1 empty or NaN of 500 values \(first at line 102\)"):
        src = load_source(str(p), ["bounce"])
    assert np.allclose(np.diff(src.t), 0.01, rtol=1e-4)
    assert any("resampled" in n for n in src.notes)
    assert np.all(np.isfinite(src.get("bounce")))
    events = [{"name": "dwell", "timestamp_s": 0.0, "data": {"index": 0, "frequency_hz": 1.0}},
              {"name": "steady", "timestamp_s": 0.5, "data": {"index": 0}},
              {"name": "dwell", "timestamp_s": 4.0, "data": {"index": 1, "frequency_hz": 1.3}},
              {"name": "steady", "timestamp_s": 4.5, "data": {"index": 1}},
              {"name": "excitation_end", "timestamp_s": 8.0, "data": {}}]
    # settle after the ramp in, up to the next dwell less the ramp, whole periods ending there
    np.testing.assert_allclose(dwell_steps(events, 1.0, 8.0), [(1.5, 3.5, 1.0), (7.5 - 2 / 1.3, 7.5, 1.3)])
    assert dwell_steps(events[:4], 1.0, 7.0)[1] == pytest.approx((6.5 - 1 / 1.3, 6.5, 1.3))  # no end event


def test_free_decay_from_a_simulated_mcap_recording(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A recording of the simulated rig: signals decoded by hisrig.io, the decay event honoured."""
    pytest.importorskip("mcap")
    rec = tmp_path / "fd.mcap"
    assert main(["record", "--out", str(rec), "--simulated", "--test", "free-decay", "--duration", "4",
                 "--no-progress"]) == 0
    capsys.readouterr()
    doc = run_json(capsys, ["identify", "free-decay", str(rec), "--json"])
    names = [m["name"] for m in doc["modes"]]
    assert names == ["bounce", "roll"]
    assert doc["signals"] == ["body_disp_left", "body_disp_right"]
    assert 0.8 < doc["modes"][0]["f_n_hz"] < 1.3        # the linear model's bounce is 1.05 Hz
    assert doc["fit"]["t_start"] >= 0.5                  # after the pulse ('decay' event)
    assert doc["fit"]["fs_hz"] == pytest.approx(1000.0, rel=1e-3)
    # the simulator's orifice valves make damping amplitude dependent: flagged, zeta(A) reported
    assert any(w.startswith("model_error") for w in doc["warnings"])
    assert any(v["valid"] for v in doc["zeta_vs_amplitude"].values())
