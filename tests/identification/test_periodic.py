"""Periodic (multisine) transmissibility: BLA, its noise and distortion variances, valve fits on it."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from hisrig.cli import main
from hisrig.identification import caveats
from hisrig.identification.periodic import (
    bla_from_spectra,
    detect_period,
    estimate_frf_periodic,
    transient_periods,
)
from hisrig.identification.valves import ACCUMULATOR_KEY, CYLINDER_KEY, ValveTest, fit_valve_coefficients
from hisrig.model import frequency_response, load_rig

RIG = load_rig("uts-half-car")
TRUE = {CYLINDER_KEY: 3.5e8, ACCUMULATOR_KEY: 2.4e8}
OUTS = ("body_disp_left", "body_disp_right")
FS, PERIOD, N_PER = 200.0, 20.0, 5
N = int(FS * PERIOD)
_F = np.fft.rfftfreq(N, 1 / FS)
_K = np.arange(_F.size)
BAND = (_F >= 0.3) & (_F <= 20) & (_K % 2 == 1)       # odd random-phase multisine, 0.3-20 Hz
_H = np.zeros((2, _F.size), complex)
_H[:, BAND] = frequency_response(RIG.with_values(TRUE), _F[BAND], outputs=OUTS).h[:, 0, :]


def multisine_record(seed: int, *, periods: int = N_PER, noise: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """The issue's case: exact steady state of the impedance model, white output noise of ``noise`` RMS."""
    rng = np.random.default_rng(seed)
    u_f = np.zeros(_F.size, complex)
    u_f[BAND] = np.exp(2j * np.pi * rng.random(int(BAND.sum())))
    scale = 0.005 / np.fft.irfft(u_f, N).std()
    u = np.tile(np.fft.irfft(u_f * scale, N), periods)
    y = np.tile(np.fft.irfft(_H * u_f[None] * scale, N), (1, periods))
    y += noise * y.std(axis=1, keepdims=True) * rng.normal(size=y.shape)
    return u, y


def bla_fit(seed: int) -> tuple[float, ...]:
    u, y = multisine_record(seed)
    est = estimate_frf_periodic(u, y, FS, PERIOD, output_names=OUTS).estimate
    fit = fit_valve_coefficients(RIG, [ValveTest(RIG, est)])
    out: list[float] = []
    for key, truth in TRUE.items():
        p = fit.parameter(key)
        out += [p.value / truth - 1, p.std / p.value, float(p.ci95[0] <= truth <= p.ci95[1])]
    return tuple(out)


def test_issue_case_fit_valves_on_a_multisine_csv_covers_the_truth(tmp_path: Path,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    # issue 14: Welch (Hann, 2048) on this record gave cylinder 3.61e8 [3.545e8, 3.672e8]: +3.1 %,
    # the truth outside; the period-synchronous BLA must cover it within 1 %
    u, y = multisine_record(1)
    path = tmp_path / "ms.csv"
    np.savetxt(path, np.column_stack([np.arange(u.size) / FS, u, y.T]), delimiter=",", comments="",
               header="time,road_left,body_disp_left,body_disp_right")
    import json

    assert main(["fit", "valves", str(path), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["tests"][0]["excitation"] == "periodic" and doc["tests"][0]["estimator"] == "BLA"
    for key, truth in TRUE.items():
        p = doc["parameters"][key]
        assert abs(p["value"] / truth - 1) < 0.01, (key, p["value"])
        assert p["ci95"][0] <= truth <= p["ci95"][1], (key, p["ci95"])
    # the Welch path is still there and still biased on this record (the reason for the BLA)
    assert main(["fit", "valves", str(path), "--method", "welch", "--json"]) == 0
    welch = json.loads(capsys.readouterr().out)["parameters"][CYLINDER_KEY]
    assert welch["ci95"][0] > TRUE[CYLINDER_KEY]


def test_bla_is_exact_without_noise_and_its_noise_variance_is_calibrated() -> None:
    u, y = multisine_record(3, noise=0.0)
    res = estimate_frf_periodic(u, y, FS, PERIOD, output_names=OUTS)
    est = res.estimate
    k = res.excited_lines
    assert np.array_equal(k, _K[BAND])
    np.testing.assert_allclose(est.h, _H[:, k], rtol=1e-9, atol=1e-12)
    assert est.estimator == "BLA" and est.excitation == "periodic" and est.nperseg == N
    ratios = []
    for seed in range(6):
        u, y = multisine_record(seed)
        est = estimate_frf_periodic(u, y, FS, PERIOD, output_names=OUTS).estimate
        ratios.append(np.mean(np.abs(est.h - _H[:, k]) ** 2 / (2 * est.mag_err**2)))
        assert np.all(np.isnan(est.distortion_std))                 # one realisation
        np.testing.assert_allclose(est.mag_err, est.noise_std)
    # E|dG|^2 / (2 s^2) with s from 8 x 7 real degrees of freedom: 1 within a few %
    assert 0.93 < float(np.mean(ratios)) < 1.08


def _nonlinear(seed: int, m: int, law: str, p: int = 4, noise: float = 0.02):  # type: ignore[no-untyped-def]
    """A linear oscillator followed by a static nonlinearity, M realisations of an odd multisine."""
    rng = np.random.default_rng(seed)
    n, fs = 512, 64.0
    f = np.fft.rfftfreq(n, 1 / fs)
    kk = np.arange(f.size)
    band = (kk % 2 == 1) & (f <= 12)
    h = 1.0 / (1 - (f / 5.0) ** 2 + 2j * 0.3 * f / 5.0)
    xs, ys, blocks = [], [], []
    for _ in range(m):
        u_f = np.zeros(f.size, complex)
        u_f[band] = np.exp(2j * np.pi * rng.random(int(band.sum())))
        z = np.fft.irfft(h * u_f, n)
        z /= z.std()
        u = np.fft.irfft(u_f, n) / np.fft.irfft(h * u_f, n).std()
        out = z + (0.3 * z**2 if law == "quadratic" else 0.3 * z**3 if law == "cubic" else 0.0)
        blocks.append((len(xs) * n * (p + 1), p + 1))
        xs.append(np.tile(u, p + 1))
        ys.append(np.tile(out, p + 1))
    x, y = np.concatenate(xs), np.concatenate(ys)
    y = y + noise * rng.normal(size=y.size)
    return x, y, fs, n / fs, blocks


def test_distortion_separated_from_noise_and_detected_at_odd_and_even_lines() -> None:
    x, y, fs, per, blocks = _nonlinear(1, 8, "cubic")
    res = estimate_frf_periodic(x, y, fs, per, realisations=blocks, transient=1)
    est = res.estimate
    assert res.n_realisations == 8 and res.transient_periods == (1,) * 8 and res.n_periods == (4,) * 8
    assert np.median(est.distortion_std / est.noise_std) > 3          # odd nonlinearity: distortion >> noise
    np.testing.assert_allclose(est.mag_err, np.hypot(est.noise_std, est.distortion_std))
    assert res.nonexcited.odd_multisine
    assert res.nonexcited.ratio_to_noise("even")[0] < 2               # no even distortion
    # a cubic puts energy on the odd lines only; there are no odd detection lines here,
    # so check it against the quadratic: even lines light up, the excited lines carry no distortion
    x, y, fs, per, blocks = _nonlinear(2, 8, "quadratic")
    res = estimate_frf_periodic(x, y, fs, per, realisations=blocks, transient=1)
    assert res.nonexcited.ratio_to_noise("even")[0] > 100
    assert np.median(res.estimate.distortion_std / res.estimate.noise_std) < 1.5
    x, y, fs, per, blocks = _nonlinear(3, 8, "linear")
    res = estimate_frf_periodic(x, y, fs, per, realisations=blocks, transient=1)
    assert np.median(res.estimate.distortion_std / res.estimate.noise_std) < 1.5
    assert res.nonexcited.ratio_to_noise("even")[0] < 2


def test_odd_detection_lines_show_odd_distortion() -> None:
    rng = np.random.default_rng(4)
    n, fs, p = 512, 64.0, 4
    f = np.fft.rfftfreq(n, 1 / fs)
    kk = np.arange(f.size)
    band = (kk % 2 == 1) & (f <= 12) & (kk % 6 != 3)       # every third odd line left out
    u_f = np.zeros(f.size, complex)
    u_f[band] = np.exp(2j * np.pi * rng.random(int(band.sum())))
    u = np.fft.irfft(u_f, n)
    u /= u.std()
    y = np.tile(u + 0.2 * u**3, p) + 0.01 * rng.normal(size=n * p)
    with pytest.warns(caveats.ErrorModelWarning, match="not in the error bars"):     # one realisation
        res = estimate_frf_periodic(np.tile(u, p), y, fs, n / fs)
    ne = res.nonexcited
    assert ne.f_odd_hz.size > 5 and ne.f_even_hz.size > 5
    assert ne.ratio_to_noise("odd")[0] > 100 and ne.ratio_to_noise("even")[0] < 2


def test_transient_periods_are_detected_and_dropped() -> None:
    u, y = multisine_record(5, periods=6, noise=0.05)
    y = y.copy()
    t = np.arange(y.shape[1]) / FS
    y += 0.01 * np.exp(-t / 3.0) * np.cos(2 * np.pi * 1.2 * t)       # a decaying start transient
    res = estimate_frf_periodic(u, y, FS, PERIOD, output_names=OUTS)
    assert res.transient_periods == (1,) and res.n_periods == (5,)
    k = res.excited_lines
    assert transient_periods(np.moveaxis(np.fft.rfft(y.reshape(2, 6, N), axis=-1), 1, 0)[:, :, k]) == 1
    assert transient_periods(np.moveaxis(np.fft.rfft(multisine_record(6, periods=6)[1].reshape(2, 6, N),
                                                     axis=-1), 1, 0)[:, :, k]) == 0


def test_detect_period() -> None:
    u, _ = multisine_record(0, periods=3)
    assert detect_period(u, FS) == N
    rng = np.random.default_rng(0)
    assert detect_period(rng.normal(size=12000), FS) is None
    assert detect_period(u[: N + N // 2], FS) is None                  # fewer than two periods


def test_bad_arguments() -> None:
    u, y = multisine_record(0, periods=2)
    with pytest.raises(ValueError, match="integer number of samples"):
        estimate_frf_periodic(u, y, FS, 20.0013)
    with pytest.raises(ValueError, match="does not fit"):
        estimate_frf_periodic(u, y, FS, PERIOD, realisations=[(0, 3)])
    with pytest.raises(ValueError, match="two periods or two realisations"):
        bla_from_spectra(np.ones((1, 1, 3)), np.ones((1, 1, 2, 3)))
    with pytest.raises(ValueError, match="excited lines"):
        estimate_frf_periodic(u, y, FS, PERIOD, excited=[0, 5])


def _coverage(draws: int) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", caveats.IdentificationWarning)
        return np.array([bla_fit(seed) for seed in range(draws)])


def test_valve_fit_on_the_bla_few_draws() -> None:
    a = _coverage(8)
    for j in (0, 3):                    # cylinder, accumulator
        rel, rep, cov = a[:, j], a[:, j + 1], a[:, j + 2]
        assert abs(rel.mean()) < 3 * rel.std(ddof=1) / np.sqrt(len(rel)) + 1e-3
        assert cov.sum() >= 6
        assert 0.5 < rel.std(ddof=1) / rep.mean() < 1.6


@pytest.mark.slow
def test_valve_fit_on_the_bla_coverage_over_50_draws() -> None:
    a = _coverage(50)
    print(f"\nBLA valve fit, 50 draws: cylinder bias {100 * a[:, 0].mean():+.3f} %, empirical std "
          f"{100 * a[:, 0].std(ddof=1):.3f} %, reported {100 * a[:, 1].mean():.3f} %, coverage "
          f"{a[:, 2].mean():.2f}; accumulator bias {100 * a[:, 3].mean():+.3f} %, empirical std "
          f"{100 * a[:, 3].std(ddof=1):.3f} %, reported {100 * a[:, 4].mean():.3f} %, coverage {a[:, 5].mean():.2f}")
    for j in (0, 3):
        assert abs(a[:, j].mean()) < 0.01
        assert 0.90 <= a[:, j + 2].mean() <= 0.98


def test_one_realisation_of_a_distorting_system_warns_that_its_error_bars_hold_noise_only() -> None:
    x, y, fs, per, blocks = _nonlinear(5, 1, "quadratic")
    with pytest.warns(caveats.ErrorModelWarning, match="not in the error bars"):
        res = estimate_frf_periodic(x, y, fs, per, realisations=blocks, transient=1)
    assert any("not in the error bars" in w for w in res.estimate.warnings)
    x, y, fs, per, blocks = _nonlinear(5, 1, "linear")
    with warnings.catch_warnings():
        warnings.simplefilter("error", caveats.ErrorModelWarning)
        res = estimate_frf_periodic(x, y, fs, per, realisations=blocks, transient=1)
    assert not any("error bars" in w for w in res.estimate.warnings)
