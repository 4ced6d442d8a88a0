"""Effective valve loss coefficients fitted against the impedance model (grey box).

* :func:`fit_valve_coefficients`: chosen numeric rig keys (default the cylinder and accumulator
  valve coefficients) so that ``frequency_response(rig.with_values(...), f)`` matches measured
  transmissibilities, jointly over several tests (each with its own rig conditions, e.g. mean
  pressures of 15, 20 and 25 bar).  Complex residuals weighted by the Bendat & Piersol standard
  deviation of each line, log-scaled parameters with bounds, ``least_squares(trf, x_scale='jac')``.
  The report follows docs/identification.md §5 (parameter +- CI, at-bound flags, equivalent strut
  damping, SSE, reduced chi-square with its expected range, fit % per signal, correlations,
  condition number, residual sign-runs test, unscaled and scaled covariance).
* :func:`fit_valves_to_damping`: the inverse problem of the free-vibration table (thesis Table 7.6):
  the valve coefficients for which the model's bounce and roll damping ratios
  (:func:`hisrig.model.modes.find_modes`) equal measured ones.

Effective coefficients depend on the excitation amplitude (real valves follow roughly
dp = K Q|Q|, whose first-harmonic equivalent is R_eq = 8 K Q^/(3 pi)); fit per test with
``per_test=True`` and compare, and see :attr:`ValveFit.flow_levels` for the valve flow level that
each fitted R_eq belongs to and the quadratic coefficient K it implies.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import optimize, stats

from hisrig._typing import ComplexArray, FloatArray
from hisrig.errors import FitDidNotConvergeError, IdentificationError, InsufficientDataError, ModelError
from hisrig.identification import caveats
from hisrig.identification.caveats import emit
from hisrig.identification.frf import FrfEstimate
from hisrig.model.params import RigParams
from hisrig.model.quadratic_law import GAUSSIAN_TURBULENT_FACTOR, TURBULENT_FACTOR
from hisrig.model.response import frequency_response

__all__ = [
    "DEFAULT_FREE",
    "DampingMatch",
    "ParameterEstimate",
    "RunsTest",
    "ValveFit",
    "ValveTest",
    "ValveValidation",
    "equivalent_strut_damping",
    "fit_valve_coefficients",
    "fit_valves_to_damping",
    "validate_valve_fit",
]

CYLINDER_KEY = "hydraulics.valves.cylinder"
ACCUMULATOR_KEY = "hydraulics.valves.accumulator"
DEFAULT_FREE: tuple[str, str] = (CYLINDER_KEY, ACCUMULATOR_KEY)


# ============================================================================ inputs and results


@dataclass(frozen=True, slots=True)
class ValveTest:
    """One forced test: its rig conditions and its measured transmissibilities.

    Attributes
    ----------
    rig : RigParams
        The rig as tested (e.g. ``rig.with_values({"hydraulics.mean_pressure": 15e5})``); the
        free keys are overridden by the fit.
    frf : FrfEstimate
        Measured transmissibilities; output names must be model outputs
        (:data:`hisrig.model.response.OUTPUT_UNITS`), the input ``road_left`` or ``road_right``.
    label : str
        Name of the test in the report (default ``test1``, ...).
    """

    rig: RigParams
    frf: FrfEstimate
    label: str = ""


@dataclass(frozen=True, slots=True)
class ParameterEstimate:
    """One fitted rig key.

    Attributes
    ----------
    key : str
        Dotted rig key (``hydraulics.valves.cylinder``...).
    value : float
        Estimate [SI unit of the key].
    std : float
        Standard deviation from the covariance that is shown (see ValveFit.covariance_basis).
    ci95 : tuple of float
        95 % Wald interval, computed in log space (so it is positive and asymmetric).
    at_bound : bool
        The estimate sits within 0.1 % of a bound (its interval is then not meaningful).
    bounds : tuple of float
        Lower and upper bound.
    initial : float
        Start value.
    std_unscaled, std_scaled : float
        Standard deviation from (J^T J)^-1 with absolute B&P weights, and scaled by reduced chi2
        (``std`` may be wider still: see ValveFit.covariance_basis).
    equivalent_damping : float or None
        Equivalent strut damping c ~ A^2 R [N s/m] for valve keys (see
        :func:`equivalent_strut_damping`), else None.
    test : str or None
        The test this value belongs to (``per_test=True``), else None.
    """

    key: str
    value: float
    std: float
    ci95: tuple[float, float]
    at_bound: bool
    bounds: tuple[float, float]
    initial: float
    std_unscaled: float
    std_scaled: float
    equivalent_damping: float | None
    test: str | None = None

    @property
    def name(self) -> str:
        """``key`` or ``key@test`` for per-test values."""
        return self.key if self.test is None else f"{self.key}@{self.test}"


@dataclass(frozen=True, slots=True)
class RunsTest:
    """Wald-Wolfowitz sign-runs test of residuals ordered by frequency.

    Attributes
    ----------
    runs : int
        Observed number of runs (re and im residual sequences together).
    expected : float
        Expected number for independent residuals.
    z : float
        (runs - expected)/std; strongly negative means correlated residuals (model error or
        correlated Welch bins).
    """

    runs: int
    expected: float
    z: float


@dataclass(frozen=True, slots=True)
class ValveFit:
    """Result of :func:`fit_valve_coefficients`.

    Attributes
    ----------
    parameters : tuple of ParameterEstimate
        One per free key (per test and key with ``per_test=True``).
    sse : float
        Sum of squared errors sum |T_model - T_meas|^2 over the lines used (unweighted, complex, as
        the SSE of thesis Table 7.7).
    chi2 : float
        Weighted sum of squares (B&P standard deviations).
    dof : int
        Residual degrees of freedom (2 x lines - parameters).
    reduced_chi2 : float
        chi2 / dof; about 1 when the model explains the data within its noise.
    reduced_chi2_range : tuple of float
        Central 95 % range of reduced chi2 expected for independent residuals.
    fit_percent : Mapping[str, float]
        MATLAB-style fit 100 (1 - ||T_m - T|| / ||T - mean T||) per signal over all tests [%].
    fit_percent_by_test : Mapping[str, Mapping[str, float]]
        The same per test.
    correlation : FloatArray
        Parameter correlation matrix, (p, p).
    condition_number : float
        Condition number of J^T J in the log parameters.
    covariance : FloatArray
        Covariance shown (of the parameter values), (p, p).
    covariance_unscaled, covariance_scaled : FloatArray
        (J^T J)^-1 with absolute weights, and times reduced chi2 (delta method to values).
    covariance_basis : str
        Which covariance ``std``/``ci95`` use: ``"unscaled (absolute B&P weights)"`` while reduced
        chi2 <= 1, ``"scaled by reduced chi2"`` above; replaced by the sandwich ``(J^T J)^-1 M
        (J^T J)^-1`` with a Newey-West (Bartlett) meat M over frequency-ordered residuals
        (``"sandwich, Newey-West ..."``) when that is wider for every parameter: residuals that are
        correlated along frequency (smooth model error, overlapping Welch lines; a runs-test z well
        below 0) carry fewer independent lines than their count, and independent-line intervals
        would be too narrow.
    runs : Mapping[str, RunsTest]
        Per ``test/signal``.
    runs_total : RunsTest
        Pooled over all tests and signals.
    worst_lines : tuple of tuple
        (test, signal, f_hz, |residual|/sigma) for lines with |residual| > 3 sigma (at most 20).
    tests : tuple of str
        Test labels.
    f_hz : tuple of FloatArray
        Lines used per test.
    measured, modelled : tuple of Mapping[str, ComplexArray]
        Measured and fitted transmissibilities per test and signal on ``f_hz``.
    sigma : tuple of Mapping[str, FloatArray]
        B&P standard deviation per line.
    f_signal : tuple of Mapping[str, FloatArray]
        Frequencies [Hz] of the lines used per test and signal (the arrays of ``measured``).
    fitted_rigs : tuple of RigParams
        The rig of each test with the fitted values.
    flow_levels : tuple of Mapping[str, float]
        Per test: valve flow level of the fitted model under the measured input (``cylinder_rms``,
        ``accumulator_rms`` [m^3/s] for random input, ``*_amplitude`` for stepped sine) and the
        quadratic coefficient K [Pa s^2/m^6] a pure K Q|Q| law would need to give the fitted R_eq
        at that level (``*_k_quadratic``).
    settings : Mapping[str, Any]
        Band, coherence threshold, spectral settings of each test, weighting, solver.
    n_evaluations : int
        Model evaluations (frequency_response calls) used.
    warnings : tuple of str
        ``"name: message"`` of the warnings raised.
    """

    parameters: tuple[ParameterEstimate, ...]
    sse: float
    chi2: float
    dof: int
    reduced_chi2: float
    reduced_chi2_range: tuple[float, float]
    fit_percent: Mapping[str, float]
    fit_percent_by_test: Mapping[str, Mapping[str, float]]
    correlation: FloatArray
    condition_number: float
    covariance: FloatArray
    covariance_unscaled: FloatArray
    covariance_scaled: FloatArray
    covariance_basis: str
    runs: Mapping[str, RunsTest]
    runs_total: RunsTest
    worst_lines: tuple[tuple[str, str, float, float], ...]
    tests: tuple[str, ...]
    f_hz: tuple[FloatArray, ...]
    measured: tuple[Mapping[str, ComplexArray], ...]
    modelled: tuple[Mapping[str, ComplexArray], ...]
    sigma: tuple[Mapping[str, FloatArray], ...]
    f_signal: tuple[Mapping[str, FloatArray], ...]
    fitted_rigs: tuple[RigParams, ...]
    flow_levels: tuple[Mapping[str, float], ...]
    settings: Mapping[str, Any]
    n_evaluations: int
    warnings: tuple[str, ...] = field(default=())

    def parameter(self, key: str, test: str | None = None) -> ParameterEstimate:
        """The estimate of ``key`` (of ``test`` for per-test fits).

        Raises
        ------
        KeyError
            If the key was not fitted.
        """
        for p in self.parameters:
            if p.key == key and (test is None or p.test == test):
                return p
        raise KeyError(f"{key=} ({test=}) is not one of {[p.name for p in self.parameters]}")

    def value(self, key: str, test: str | None = None) -> float:
        """Fitted value of ``key``."""
        return self.parameter(key, test).value


# ============================================================================ helpers


def equivalent_strut_damping(rig: RigParams, key: str, value: float) -> float | None:
    """Equivalent strut damping c ~ A^2 R of a valve loss coefficient.

    Parameters
    ----------
    rig : RigParams
        The rig (for the cylinder areas).
    key : str
        ``hydraulics.valves.cylinder`` (each strut has one such valve per chamber, passing
        A_top Delta' and A_bot Delta': c = (A_top^2 + A_bot^2) R by the power they dissipate) or
        ``hydraulics.valves.accumulator`` (A = A_top + A_bot, the net area that pumps oil into or
        out of a circuit's accumulator in roll for the anti-oppositional arrangement); other keys
        give None.
    value : float
        Loss coefficient R [Pa s/m^3].

    Returns
    -------
    float or None
        c [N s/m].
    """
    cyl = rig.hydraulics.cylinder
    if key == CYLINDER_KEY:
        return (cyl.area_top**2 + cyl.area_bottom**2) * value
    if key == ACCUMULATOR_KEY:
        return (cyl.area_top + cyl.area_bottom) ** 2 * value
    return None


def _runs(signs: np.ndarray) -> tuple[int, float, float]:
    """Observed runs, expected runs and variance of a +-1 sequence (zeros dropped)."""
    s = signs[signs != 0]
    n = s.size
    n1 = int(np.sum(s > 0))
    n2 = n - n1
    if n < 2 or n1 == 0 or n2 == 0:
        return max(1, int(n > 0)), float(max(1, int(n > 0))), 0.0
    runs = 1 + int(np.sum(s[1:] != s[:-1]))
    mu = 2.0 * n1 * n2 / n + 1.0
    var = 2.0 * n1 * n2 * (2.0 * n1 * n2 - n) / (n**2 * (n - 1.0))
    return runs, mu, var


def _fit_percent(meas: ComplexArray, model: ComplexArray) -> float:
    den = float(np.linalg.norm(meas - meas.mean()))
    if den == 0:
        return math.nan
    return 100.0 * (1.0 - float(np.linalg.norm(meas - model)) / den)


@dataclass(frozen=True, slots=True)
class _Prepared:
    label: str
    rig: RigParams
    input: str
    outputs: tuple[str, ...]
    f: FloatArray                       # union of used lines
    mask: np.ndarray                    # (n_out, n_f) lines used
    h: ComplexArray                     # (n_out, n_f) measured
    sigma: FloatArray                   # (n_out, n_f)
    frf: FrfEstimate
    rel: FloatArray                     # (n_out, n_f) normalised random error eps

    def reweighted(self, h_model: ComplexArray) -> _Prepared:
        """The same lines with sigma = eps |T_model| (weights independent of the measured noise)."""
        sig = np.where(np.isfinite(self.rel), self.rel * np.abs(h_model), self.sigma)
        return _Prepared(self.label, self.rig, self.input, self.outputs, self.f, self.mask, self.h,
                         np.where(sig > 0, sig, self.sigma), self.frf, self.rel)


def _prepare(test: ValveTest, label: str, band: tuple[float, float] | None,
             coherence_min: float | None) -> _Prepared:
    frf = test.frf
    if frf.input not in ("road_left", "road_right"):
        raise ValueError(f"test {label!r}: input {frf.input!r} must be 'road_left' or 'road_right'")
    from hisrig.model.response import OUTPUT_UNITS

    for o in frf.outputs:
        if o not in OUTPUT_UNITS:
            raise ValueError(f"test {label!r}: output {o!r} is not a model output "
                             f"(one of {', '.join(OUTPUT_UNITS)})")
    thr = frf.coherence_threshold if coherence_min is None else float(coherence_min)
    sel = (frf.coherence >= thr) & np.isfinite(frf.mag_err) & (frf.mag_err > 0)
    if band is not None:
        sel &= ((frf.f_hz >= band[0]) & (frf.f_hz <= band[1]))[None, :]
    any_line = sel.any(axis=0)
    if not any_line.any():
        raise IdentificationError(
            f"test {label!r}: no line passes coherence >= {thr:g}, finite error and band {band}")
    if np.all(np.isnan(frf.mag_err)):
        raise ValueError(f"test {label!r}: the estimate has no error bars (a sweep?); use random or "
                         "stepped-sine excitation for a weighted fit")
    # a measured error (periodic BLA, LPM) does not scale with |T|: no reweighting by |T_model|
    rel = frf.rel_err if frf.noise_std is None else np.full(frf.rel_err.shape, np.nan)
    return _Prepared(label=label, rig=test.rig, input=frf.input, outputs=frf.outputs,
                     f=frf.f_hz[any_line], mask=sel[:, any_line], h=frf.h[:, any_line],
                     sigma=frf.mag_err[:, any_line], frf=frf, rel=rel[:, any_line])


class _Problem:
    """Weighted complex residuals of all tests as a function of log parameters."""

    def __init__(self, tests: Sequence[_Prepared], keys: Sequence[str]) -> None:
        self.tests = tests
        self.keys = tuple(keys)
        self.n_eval = 0

    def model(self, x: FloatArray, i: int) -> ComplexArray:
        t = self.tests[i]
        values = {k: float(math.exp(v)) for k, v in zip(self.keys, x, strict=True)}
        try:
            rig = t.rig.with_values(values)
        except ValueError as err:
            raise IdentificationError(f"test {t.label!r}: cannot set {values}: {err}") from err
        fr = frequency_response(rig, t.f, outputs=list(t.outputs))
        self.n_eval += 1
        j = fr.inputs.index(t.input)
        return np.asarray(fr.h[:, j, :])

    def residual(self, x: FloatArray) -> FloatArray:
        parts = []
        for i, t in enumerate(self.tests):
            d = (self.model(x, i) - t.h)[t.mask] / t.sigma[t.mask]
            parts.append(np.concatenate([d.real, d.imag]))
        return np.concatenate(parts)


HAC_MIN_LINES = 12
"""Median frequency lines per run below which the Newey-West meat is not used: a stepped sine has about
8 lines per output, fewer than twice the usual lag; a random test has 30 or more in its band."""


def _sequences(tests: Sequence[_Prepared]) -> list[int]:
    """Lengths of the frequency-ordered runs of the stacked residual (test, re/im, output)."""
    out: list[int] = []
    for t in tests:
        per_out = [int(np.count_nonzero(t.mask[j])) for j in range(t.mask.shape[0])]
        out += per_out + per_out   # real parts of every output, then the imaginary parts
    return [n for n in out if n > 0]


def hac_lags(r: FloatArray, lengths: Sequence[int]) -> tuple[int, float]:
    """Lag truncation of the Bartlett meat by Andrews' (1991) AR(1) plug-in rule.

    ``rho`` is the pooled lag-1 autocorrelation of the residuals within the frequency-ordered
    runs (clipped to 0..0.97), ``alpha = 4 rho^2 / ((1 - rho)^2 (1 + rho)^2)`` and the truncation
    ``ceil(1.1447 (alpha n)^(1/3))`` for the median run length n, at least 1 and at most n/2.

    Returns
    -------
    lags : int
    rho : float
    """
    num = den = 0.0
    start = 0
    for n in lengths:
        seg = r[start:start + n]
        if n > 1:
            num += float(np.dot(seg[1:], seg[:-1]))
            den += float(np.dot(seg, seg))
        start += n
    rho = min(max(num / den if den > 0 else 0.0, 0.0), 0.97)
    n_med = int(np.median(lengths)) if lengths else 1
    alpha = 4.0 * rho**2 / ((1.0 - rho) ** 2 * (1.0 + rho) ** 2)
    lags = math.ceil(1.1447 * (alpha * n_med) ** (1.0 / 3.0)) if alpha > 0 else 1
    return max(1, min(lags, max(1, n_med // 2))), rho


def _line_index(tests: Sequence[_Prepared]) -> list[np.ndarray]:
    """For each test, the frequency-line index (within the test) of each of its stacked residuals."""
    out = []
    for t in tests:
        _rows, cols = np.nonzero(t.mask)      # row-major: output by output, lines ascending
        out.append(np.concatenate([cols, cols]).astype(np.int64))   # real parts, then imaginary
    return out


def _hac_meat(jac: FloatArray, r: FloatArray, lines: Sequence[np.ndarray], lags: int) -> FloatArray:
    """Bartlett-kernel (Newey-West) estimate of Var(J^T r) with residuals correlated along frequency.

    Per test, the scores ``s_k = J_k r_k`` of every residual at one frequency line (each output,
    real and imaginary part) are summed first, which keeps their correlation at that line; the
    per-line scores are then correlated over neighbouring lines up to ``lags``, never across
    tests.  With ``lags`` 0 it is the cluster-by-line (White) meat; for white residuals of unit
    variance it tends to ``J^T J``.
    """
    s = jac * r[:, None]
    meat = np.zeros((jac.shape[1], jac.shape[1]))
    start = 0
    for idx in lines:
        n = idx.size
        n_lines = int(idx.max()) + 1 if n else 0
        per_line = np.zeros((n_lines, jac.shape[1]))
        np.add.at(per_line, idx, s[start:start + n])
        meat += per_line.T @ per_line
        for lag in range(1, min(lags, n_lines - 1) + 1):
            g = per_line[lag:].T @ per_line[:-lag]
            meat += (1.0 - lag / (lags + 1.0)) * (g + g.T)
        start += n
    return meat


def _central_jacobian(fun: Callable[[FloatArray], FloatArray], x: FloatArray, h: float = 1e-4) -> FloatArray:
    cols = []
    for k in range(x.size):
        e = np.zeros_like(x)
        e[k] = h
        cols.append((fun(x + e) - fun(x - e)) / (2 * h))
    return np.column_stack(cols)


# ============================================================================ main fit


def fit_valve_coefficients(
    rig: RigParams,
    tests: Sequence[ValveTest],
    *,
    free: Sequence[str] = DEFAULT_FREE,
    x0: Mapping[str, float] | None = None,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    band_hz: tuple[float, float] | None = (0.3, 8.0),
    coherence_min: float | None = None,
    per_test: bool = False,
    reweight: bool = True,
    progress: Callable[[int], None] | None = None,
) -> ValveFit:
    """Fit rig keys (default: the two valve loss coefficients) to measured transmissibilities.

    Parameters
    ----------
    rig : RigParams
        Reference rig: start values and bounds come from it unless given.
    tests : sequence of ValveTest
        Tests to fit jointly (each with its own rig conditions).
    free : sequence of str
        Dotted keys of numeric rig fields to fit (positive values; fitted as log values).
    x0 : Mapping[str, float], optional
        Start values (default ``rig.get(key)``).
    bounds : Mapping[str, tuple of float], optional
        (lower, upper) per key (default start / 100 to start x 100).
    band_hz : tuple of float or None
        Frequency band of the lines used [Hz] (default 0.3-8 Hz).
    coherence_min : float, optional
        Coherence threshold (default each estimate's own ``coherence_threshold``).
    per_test : bool
        Fit every test separately (effective coefficients depend on amplitude and pressure);
        the parameters then carry the test label.
    reweight : bool
        After a first fit, recompute each line's sigma as eps |T_model| and refit (weights that
        depend on the measured, noisy |T| bias the estimate by about one standard error).
    progress : callable, optional
        Called with the number of model evaluations so far.

    Returns
    -------
    ValveFit

    Raises
    ------
    ValueError
        Bad keys, start values or bounds; outputs that are not model outputs.
    IdentificationError
        No usable lines.
    FitDidNotConvergeError
        The solver failed.

    Warns
    -----
    ModelErrorWarning
        Reduced chi2 > 2 and above its 99.9 % quantile: the model does not explain the data, and
        the intervals understate the true uncertainty.
    AtBoundWarning, IllConditionedWarning

    Notes
    -----
    Residuals: (T_model - T_meas)/sigma for the real and imaginary parts of every used line, sigma
    the B&P standard deviation of |T| (the error is nearly circular, so it applies to both parts).
    Parameters: x = ln(value), bounded, ``least_squares(method='trf', x_scale='jac')``; the final
    Jacobian is a central difference.  Covariance of x: (J^T J)^-1 (unscaled, absolute weights) and
    times reduced chi2 (scaled); values by the delta method (std = value * std_x) and intervals
    exp(x +- 1.96 std_x).  Welch lines of a Hann window are correlated, so with independent-bin
    weights the intervals are optimistic by roughly 15-20 % (docs/identification.md §4.2); the runs test
    reports it.
    """
    if not tests:
        raise ValueError("tests is empty: give at least one ValveTest")
    keys = tuple(free)
    if not keys:
        raise ValueError("free is empty: name at least one rig key to fit")
    if len(set(keys)) != len(keys):
        raise ValueError(f"{free=} lists a key twice")
    start = {}
    for k in keys:
        v = float(x0[k]) if x0 is not None and k in x0 else rig.get(k)
        if isinstance(v, bool) or not isinstance(v, int | float) or not v > 0:
            raise ValueError(f"free key {k!r}: start value {v!r} must be a positive number "
                             "(give x0 for keys that are 0 in the rig)")
        start[k] = float(v)
    bnd = {}
    for k in keys:
        lo, hi = (bounds[k] if bounds is not None and k in bounds else (start[k] / 100, start[k] * 100))
        if not 0 < lo < hi or not lo <= start[k] <= hi:
            raise ValueError(f"bounds of {k!r} ({lo!r}, {hi!r}) must satisfy 0 < lo <= start <= hi")
        bnd[k] = (float(lo), float(hi))
    labels = [t.label or f"test{i + 1}" for i, t in enumerate(tests)]
    if len(set(labels)) != len(labels):
        raise ValueError(f"test labels must be unique, got {labels}")
    prepared = [_prepare(t, lab, band_hz, coherence_min) for t, lab in zip(tests, labels, strict=True)]
    for parts in [[p] for p in prepared] if per_test else [prepared]:
        n_res = 2 * sum(int(np.count_nonzero(p.mask)) for p in parts)
        if n_res < 4 * len(keys):
            names = ", ".join(p.label for p in parts)
            raise InsufficientDataError(
                f"{names}: only {n_res // 2} usable frequency lines in {band_hz} Hz for {len(keys)} "
                f"parameter(s); a longer record (finer Welch resolution) or a wider band is needed"
            )
    if per_test:
        fits = [_solve([p], keys, start, bnd, progress, reweight) for p in prepared]
        return _combine(fits, rig, keys, band_hz, coherence_min)
    return _report(_solve(prepared, keys, start, bnd, progress, reweight), rig, keys, band_hz,
                   coherence_min)


@dataclass(frozen=True, slots=True)
class _Solved:
    problem: _Problem
    x: FloatArray
    jac: FloatArray
    resid: FloatArray
    start: Mapping[str, float]
    bounds: Mapping[str, tuple[float, float]]
    message: str


def _solve(prepared: Sequence[_Prepared], keys: Sequence[str], start: Mapping[str, float],
           bnd: Mapping[str, tuple[float, float]], progress: Callable[[int], None] | None,
           reweight: bool = True) -> _Solved:
    x0 = np.log([start[k] for k in keys])
    lo = np.log([bnd[k][0] for k in keys])
    hi = np.log([bnd[k][1] for k in keys])
    n_eval = 0
    for stage in range(2 if reweight else 1):
        prob = _Problem(prepared, keys)
        prob.n_eval = n_eval
        res = _least_squares(prob, x0, lo, hi, progress)
        x0 = res.x
        n_eval = prob.n_eval
        if stage == 0 and reweight:
            # iteratively reweighted: sigma from the fitted model's |T| instead of the noisy
            # measured |T| (weights that depend on the noise bias the estimate)
            prepared = [p.reweighted(prob.model(res.x, i)) for i, p in enumerate(prepared)]
    return _finish(prob, res, lo, hi, start, bnd, progress)


def _least_squares(prob: _Problem, x0: FloatArray, lo: FloatArray, hi: FloatArray,
                   progress: Callable[[int], None] | None) -> optimize.OptimizeResult:
    def fun(x: FloatArray) -> FloatArray:
        r = prob.residual(x)
        if progress is not None:
            progress(prob.n_eval)
        return r

    try:
        res = optimize.least_squares(fun, x0, bounds=(lo, hi), method="trf", x_scale="jac",
                                     diff_step=1e-6, xtol=1e-10, ftol=1e-10, max_nfev=200)
    except ModelError as err:
        raise FitDidNotConvergeError(f"the impedance model failed during the fit: {err}") from err
    if res.status <= 0:
        raise FitDidNotConvergeError(f"valve fit did not converge: {res.message}")
    return res


def _finish(prob: _Problem, res: optimize.OptimizeResult, lo: FloatArray, hi: FloatArray,
            start: Mapping[str, float], bnd: Mapping[str, tuple[float, float]],
            progress: Callable[[int], None] | None) -> _Solved:
    def fun(x: FloatArray) -> FloatArray:
        r = prob.residual(x)
        if progress is not None:
            progress(prob.n_eval)
        return r

    x = res.x
    # central differences at the optimum; one-sided at an active bound
    step = 1e-4
    cols = []
    for k in range(x.size):
        e = np.zeros_like(x)
        e[k] = step
        if x[k] + step > hi[k]:
            cols.append((fun(x) - fun(x - e)) / step)
        elif x[k] - step < lo[k]:
            cols.append((fun(x + e) - fun(x)) / step)
        else:
            cols.append((fun(x + e) - fun(x - e)) / (2 * step))
    jac = np.column_stack(cols)
    return _Solved(prob, x, jac, fun(x), dict(start), dict(bnd), str(res.message))


def _safe_exp(v: float) -> float:
    """``exp`` of a log-parameter bound; an unidentifiable parameter's interval ends at inf."""
    return math.exp(v) if v < 700.0 else math.inf


def _report(sol: _Solved, rig: RigParams, keys: Sequence[str], band: tuple[float, float] | None,
            coherence_min: float | None, test_label: str | None = None) -> ValveFit:
    warn: list[str] = []
    prob = sol.problem
    x = sol.x
    r = sol.resid
    n_par = x.size
    dof = max(1, r.size - n_par)
    chi2 = float(np.dot(r, r))
    red = chi2 / dof
    jtj = sol.jac.T @ sol.jac
    cov_x = np.linalg.pinv(jtj)
    cond = float(np.linalg.cond(jtj)) if np.all(np.isfinite(jtj)) else math.inf
    values = np.exp(x)
    jac_v = np.diag(values)
    cov_u = jac_v @ cov_x @ jac_v
    cov_s = cov_u * red
    lengths = _sequences(prob.tests)
    lags, rho = hac_lags(r, lengths)
    cov_hac_x = cov_x
    if sum(lengths) == r.size:
        meat = _hac_meat(sol.jac, r, _line_index(prob.tests), lags) * (r.size / dof)  # small-sample n/(n-p)
        cov_hac_x = cov_x @ meat @ cov_x
    # the shown covariance: absolute B&P weights while the model explains the data (reduced
    # chi2 <= 1), scaled by reduced chi2 when it does not; and when the residuals are correlated
    # along frequency (model error is smooth in f, Welch lines overlap: see the runs test), the
    # sandwich with a Newey-West meat, whenever it is the wider of the two - never narrower
    scaled = red > 1.0
    cov_x_shown = cov_x * red if scaled else cov_x
    basis = "scaled by reduced chi2" if scaled else "unscaled (absolute B&P weights)"
    # too few lines per run (a stepped sine) make the meat itself noise: keep the scaled covariance
    if lengths and float(np.median(lengths)) >= HAC_MIN_LINES and bool(np.all(np.diag(cov_hac_x) > np.diag(cov_x_shown))):
        cov_x_shown = cov_hac_x
        basis = (f"sandwich, Newey-West meat over frequency ({lags} lags, lag-1 correlation {rho:.2f}): "
                 "residuals correlated along frequency")
    cov_shown = jac_v @ cov_x_shown @ jac_v
    sd_x = np.sqrt(np.maximum(np.diag(cov_x_shown), 0.0))
    d = np.sqrt(np.maximum(np.diag(cov_shown), 1e-300))
    corr = cov_shown / np.outer(d, d)
    z = float(stats.norm.ppf(0.975))
    params = []
    for i, k in enumerate(keys):
        lo, hi = sol.bounds[k]
        at_b = bool(abs(x[i] - math.log(lo)) < 1e-3 or abs(x[i] - math.log(hi)) < 1e-3)
        if at_b:
            emit(warn, caveats.AtBoundWarning,
                 f"{k} = {values[i]:.4g} sits at a bound ({lo:.3g}, {hi:.3g}); widen the bounds or fix it")
        params.append(ParameterEstimate(
            key=k, value=float(values[i]), std=float(math.sqrt(max(cov_shown[i, i], 0.0))),
            ci95=(_safe_exp(x[i] - z * sd_x[i]), _safe_exp(x[i] + z * sd_x[i])),
            at_bound=at_b, bounds=(lo, hi), initial=sol.start[k],
            std_unscaled=float(math.sqrt(max(cov_u[i, i], 0.0))),
            std_scaled=float(math.sqrt(max(cov_s[i, i], 0.0))),
            equivalent_damping=equivalent_strut_damping(rig, k, float(values[i])), test=test_label))
    off = np.abs(corr - np.eye(n_par))
    if n_par > 1 and (np.max(off) > 0.95 or cond > 1e12):
        emit(warn, caveats.IllConditionedWarning,
             f"parameters are nearly unidentifiable from these tests (max |correlation| "
             f"{np.max(off):.3f}, condition number {cond:.3g}); fix one or add tests")
    rng = (float(stats.chi2.ppf(0.025, dof) / dof), float(stats.chi2.ppf(0.975, dof) / dof))
    if red > 2.0 and red > stats.chi2.ppf(0.999, dof) / dof:
        emit(warn, caveats.ModelErrorWarning,
             f"reduced chi2 = {red:.3g} (expected {rng[0]:.3g}-{rng[1]:.3g}): the model does not explain "
             "the data within its noise; the intervals understate the uncertainty (check unmodelled "
             "line losses, viscosity/temperature, compliance, valve nonlinearity)")

    # per-test diagnostics
    meas_all: list[dict[str, ComplexArray]] = []
    model_all: list[dict[str, ComplexArray]] = []
    sig_all: list[dict[str, FloatArray]] = []
    fsig_all: list[dict[str, FloatArray]] = []
    fp_test: dict[str, dict[str, float]] = {}
    pooled: dict[str, tuple[list[ComplexArray], list[ComplexArray]]] = {}
    runs: dict[str, RunsTest] = {}
    worst: list[tuple[str, str, float, float]] = []
    sse = 0.0
    tot_runs, tot_mu, tot_var = 0, 0.0, 0.0
    flows: list[dict[str, float]] = []
    rigs = []
    for i, t in enumerate(prob.tests):
        hm = prob.model(x, i)
        meas_i: dict[str, ComplexArray] = {}
        model_i: dict[str, ComplexArray] = {}
        sig_i: dict[str, FloatArray] = {}
        fsig_i: dict[str, FloatArray] = {}
        fp_test[t.label] = {}
        for j, o in enumerate(t.outputs):
            m = t.mask[j]
            if not m.any():
                continue
            hmeas, hmod, sg = t.h[j, m], hm[j, m], t.sigma[j, m]
            meas_i[o], model_i[o], sig_i[o], fsig_i[o] = hmeas, hmod, sg, t.f[m]
            sse += float(np.sum(np.abs(hmod - hmeas) ** 2))
            fp_test[t.label][o] = _fit_percent(hmeas, hmod)
            pooled.setdefault(o, ([], []))
            pooled[o][0].append(hmeas)
            pooled[o][1].append(hmod)
            dres = (hmod - hmeas) / sg
            obs = mu = var = 0.0
            for part in (dres.real, dres.imag):
                ro, rm, rv = _runs(np.sign(part))
                obs += ro
                mu += rm
                var += rv
            runs[f"{t.label}/{o}"] = RunsTest(int(obs), mu, (obs - mu) / math.sqrt(var) if var > 0 else 0.0)
            tot_runs += int(obs)
            tot_mu += mu
            tot_var += var
            big = np.abs(dres) > 3.0
            for fk, v in zip(t.f[m][big], np.abs(dres)[big], strict=True):
                worst.append((t.label, o, float(fk), float(v)))
        meas_all.append(meas_i)
        model_all.append(model_i)
        sig_all.append(sig_i)
        fsig_all.append(fsig_i)
        fitted = t.rig.with_values({k: float(v) for k, v in zip(keys, values, strict=True)})
        rigs.append(fitted)
        flows.append(_flow_levels(fitted, t, keys, values))
    fit_pct = {o: _fit_percent(np.concatenate(a), np.concatenate(b)) for o, (a, b) in pooled.items()}
    worst.sort(key=lambda w: -w[3])
    settings = {
        "band_hz": band, "coherence_min": coherence_min,
        "weighting": "complex residual / B&P std of |T| (re and im stacked)",
        "parameters": "log values, bounded; least_squares(trf, x_scale='jac'); central-difference "
                      "Jacobian at the optimum",
        "spectral": {t.label: {"estimator": t.frf.estimator, "excitation": t.frf.excitation,
                               "window": t.frf.window, "nperseg": t.frf.nperseg,
                               "overlap": t.frf.overlap, "n_eff": t.frf.n_eff,
                               "df_hz": (t.frf.fs_hz / t.frf.nperseg) if t.frf.nperseg else None}
                     for t in prob.tests},
        "bin_correlation_caveat": "adjacent Welch lines are correlated (Hann): independent-line "
                                  "weights understate std by ~15-20 %; see runs test",
        "quadratic_law": "R_eq = 8 K Q^/(3 pi) for sinusoidal flow of amplitude Q^ through a "
                         "dp = K Q|Q| valve (2 sqrt(2/pi) K sigma_Q for Gaussian flow): an effective "
                         "coefficient holds at its flow level only (flow_levels)",
        "solver_message": sol.message,
    }
    return ValveFit(
        parameters=tuple(params), sse=sse, chi2=chi2, dof=int(dof), reduced_chi2=red,
        reduced_chi2_range=rng, fit_percent=fit_pct, fit_percent_by_test=fp_test, correlation=corr,
        condition_number=cond, covariance=cov_shown, covariance_unscaled=cov_u,
        covariance_scaled=cov_s, covariance_basis=basis, runs=runs,
        runs_total=RunsTest(tot_runs, tot_mu, (tot_runs - tot_mu) / math.sqrt(tot_var) if tot_var > 0 else 0.0),
        worst_lines=tuple(worst[:20]), tests=tuple(t.label for t in prob.tests),
        f_hz=tuple(t.f for t in prob.tests), measured=tuple(meas_all), modelled=tuple(model_all),
        sigma=tuple(sig_all), f_signal=tuple(fsig_all), fitted_rigs=tuple(rigs), flow_levels=tuple(flows), settings=settings,
        n_evaluations=prob.n_eval, warnings=tuple(warn))


def _combine(fits: Sequence[_Solved], rig: RigParams, keys: Sequence[str],
             band: tuple[float, float] | None, coherence_min: float | None) -> ValveFit:
    reports = [_report(s, rig, keys, band, coherence_min, test_label=s.problem.tests[0].label)
               for s in fits]
    p = sum(len(r.parameters) for r in reports)
    chi2 = sum(r.chi2 for r in reports)
    dof = sum(r.dof for r in reports)
    red = chi2 / dof
    cov_u = _block_diag([r.covariance_unscaled for r in reports])
    cov_s = _block_diag([r.covariance_scaled for r in reports])
    cov = _block_diag([r.covariance for r in reports])
    d = np.sqrt(np.maximum(np.diag(cov), 1e-300))
    fp: dict[str, list[float]] = {}
    for r in reports:
        for o, v in r.fit_percent.items():
            fp.setdefault(o, []).append(v)
    tot = [r.runs_total for r in reports]
    runs_total = RunsTest(sum(x.runs for x in tot), sum(x.expected for x in tot),
                          float(np.sum([x.z for x in tot]) / math.sqrt(len(tot))))
    return ValveFit(
        parameters=tuple(q for r in reports for q in r.parameters), sse=sum(r.sse for r in reports),
        chi2=chi2, dof=dof, reduced_chi2=red,
        reduced_chi2_range=(float(stats.chi2.ppf(0.025, dof) / dof), float(stats.chi2.ppf(0.975, dof) / dof)),
        fit_percent={o: float(np.mean(v)) for o, v in fp.items()},
        fit_percent_by_test={k: v for r in reports for k, v in r.fit_percent_by_test.items()},
        correlation=cov / np.outer(d, d), condition_number=max(r.condition_number for r in reports),
        covariance=cov, covariance_unscaled=cov_u, covariance_scaled=cov_s,
        covariance_basis="per test: " + "; ".join(f"{r.tests[0]}: {r.covariance_basis}" for r in reports),
        runs={k: v for r in reports for k, v in r.runs.items()}, runs_total=runs_total,
        worst_lines=tuple(sorted((w for r in reports for w in r.worst_lines), key=lambda w: -w[3])[:20]),
        tests=tuple(r.tests[0] for r in reports), f_hz=tuple(r.f_hz[0] for r in reports),
        measured=tuple(r.measured[0] for r in reports), modelled=tuple(r.modelled[0] for r in reports),
        sigma=tuple(r.sigma[0] for r in reports), f_signal=tuple(r.f_signal[0] for r in reports),
        fitted_rigs=tuple(r.fitted_rigs[0] for r in reports),
        flow_levels=tuple(r.flow_levels[0] for r in reports),
        settings={**reports[0].settings, "per_test": True, "n_parameters": p},
        n_evaluations=sum(r.n_evaluations for r in reports),
        warnings=tuple(w for r in reports for w in r.warnings))


def _block_diag(mats: Sequence[FloatArray]) -> FloatArray:
    n = sum(m.shape[0] for m in mats)
    out = np.zeros((n, n))
    i = 0
    for m in mats:
        k = m.shape[0]
        out[i:i + k, i:i + k] = m
        i += k
    return out


def _flow_levels(rig: RigParams, test: _Prepared, keys: Sequence[str], values: FloatArray) -> dict[str, float]:
    """Valve flow level of the fitted model under the test's input, and the implied quadratic K."""
    frf = test.frf
    ports = ("left_top", "left_bottom", "right_top", "right_bottom")
    outs = [f"flow_valve_{p}" for p in ports] + ["flow_valve_accumulator_a", "flow_valve_accumulator_b"]
    f = frf.f_hz
    if f.size < 2:
        return {}
    try:
        fr = frequency_response(rig, f, outputs=outs)
    except (ModelError, ValueError, KeyError):
        return {}
    j = fr.inputs.index(frf.input)
    hq = np.abs(fr.h[:, j, :])
    out: dict[str, float] = {}
    vals = dict(zip(keys, values, strict=True))
    groups = {"cylinder": hq[:4], "accumulator": hq[4:]}
    if frf.excitation == "stepped-sine" and frf.input_amplitude is not None:
        amp = frf.input_amplitude
        for g, h in groups.items():
            qa = float(np.sqrt(np.mean((h * amp[None, :]) ** 2)))    # energy mean over lines/valves
            out[f"{g}_amplitude"] = qa
            key = CYLINDER_KEY if g == "cylinder" else ACCUMULATOR_KEY
            if key in vals and qa > 0:
                out[f"{g}_k_quadratic"] = float(vals[key]) / (TURBULENT_FACTOR * qa)
    else:
        df = np.gradient(f)
        for g, h in groups.items():
            q_rms = float(np.sqrt(np.mean(np.sum(h**2 * frf.input_psd[None, :] * df[None, :], axis=1))))
            out[f"{g}_rms"] = q_rms
            key = CYLINDER_KEY if g == "cylinder" else ACCUMULATOR_KEY
            if key in vals and q_rms > 0:
                out[f"{g}_k_quadratic"] = float(vals[key]) / (GAUSSIAN_TURBULENT_FACTOR * q_rms)
    return out


@dataclass(frozen=True, slots=True)
class ValveValidation:
    """A fitted valve model checked against a held-out test (docs/identification.md §5, valve fit item 7).

    Attributes
    ----------
    test : str
        Label of the held-out test.
    chi2, reduced_chi2 : float
        Weighted residual sum of squares and chi2 / (2 x lines) (no parameters are fitted).
    dof : int
        2 x lines.
    fit_percent : Mapping[str, float]
        MATLAB-style fit per signal [%].
    sse : float
        Unweighted sum |T_model - T_meas|^2.
    band_coverage : float
        Share of the lines whose measured T lies within the 95 % circle of the prediction's
        band combined with the measurement's error (0.95 when both are right).
    band_reduced_chi2 : float
        Mean |T_model - T_meas|^2 / (2 (sigma_meas^2 + sigma_pred^2)) per line (1 when right).
    band_rel : float
        Median relative standard deviation of the prediction from the fit's parameter
        covariance, sigma_pred / |T_model| (per real/imaginary part).
    error_rel : float
        Median |T_model - T_meas| / |T_meas| over the lines.
    lines : int
        Lines used (all outputs).
    """

    test: str
    chi2: float
    reduced_chi2: float
    dof: int
    fit_percent: Mapping[str, float]
    sse: float
    band_coverage: float = math.nan
    band_reduced_chi2: float = math.nan
    band_rel: float = math.nan
    error_rel: float = math.nan
    lines: int = 0


def validate_valve_fit(
    fit: ValveFit,
    test: ValveTest,
    *,
    band_hz: tuple[float, float] | None = (0.3, 8.0),
    coherence_min: float | None = None,
) -> ValveValidation:
    """Evaluate a joint valve fit on a test that was not used to fit it.

    Parameters
    ----------
    fit : ValveFit
        A joint fit (not ``per_test``).
    test : ValveTest
        The held-out test (another amplitude, pressure or excitation type).
    band_hz, coherence_min
        Line selection as in :func:`fit_valve_coefficients`.

    Returns
    -------
    ValveValidation

    Raises
    ------
    ValueError
        For a per-test fit (its values belong to single tests).
    """
    if any(p.test is not None for p in fit.parameters):
        raise ValueError("validate_valve_fit needs a joint fit; this one has per-test values")
    label = test.label or "validation"
    prep = _prepare(test, label, band_hz, coherence_min)
    keys = [p.key for p in fit.parameters]
    x = np.log([p.value for p in fit.parameters])
    prob = _Problem([prep], keys)
    hm = prob.model(x, 0)
    prep = prep.reweighted(hm)
    r = (hm - prep.h)[prep.mask] / prep.sigma[prep.mask]
    chi2 = float(np.sum(np.abs(r) ** 2))
    dof = int(2 * r.size)
    fp = {}
    sse = 0.0
    for j, o in enumerate(prep.outputs):
        m = prep.mask[j]
        if m.any():
            fp[o] = _fit_percent(prep.h[j, m], hm[j, m])
            sse += float(np.sum(np.abs(hm[j, m] - prep.h[j, m]) ** 2))
    # the prediction's band: the fit's covariance of log parameters through dT/dlog(theta)
    values = np.exp(x)
    cov_log = np.asarray(fit.covariance, dtype=float) / np.outer(values, values)

    def stacked(xx: FloatArray) -> FloatArray:
        h = prob.model(xx, 0)[prep.mask]
        return np.concatenate([h.real, h.imag])

    jac = _central_jacobian(stacked, x)
    var_parts = np.einsum("ij,jk,ik->i", jac, cov_log, jac)
    n_l = int(prep.mask.sum())
    var_pred = 0.5 * (var_parts[:n_l] + var_parts[n_l:])      # per real/imaginary part
    d2 = np.abs((hm - prep.h)[prep.mask]) ** 2
    s2 = prep.sigma[prep.mask] ** 2 + var_pred
    q95 = -2.0 * math.log(0.05)                                # |z|^2 of a circular Gaussian's 95 % circle
    h_pred = np.abs(hm[prep.mask])
    h_meas = np.abs(prep.h[prep.mask])
    return ValveValidation(test=label, chi2=chi2, reduced_chi2=chi2 / max(dof, 1), dof=dof,
                           fit_percent=fp, sse=sse,
                           band_coverage=float(np.mean(d2 / s2 <= q95)),
                           band_reduced_chi2=float(np.mean(d2 / (2 * s2))),
                           band_rel=float(np.median(np.sqrt(var_pred) / np.where(h_pred > 0, h_pred, np.inf))),
                           error_rel=float(np.median(np.sqrt(d2) / np.where(h_meas > 0, h_meas, np.inf))),
                           lines=n_l)


# ============================================================================ damping inverse problem


@dataclass(frozen=True, slots=True)
class DampingMatch:
    """Result of :func:`fit_valves_to_damping`.

    Attributes
    ----------
    values : Mapping[str, float]
        Fitted keys [Pa s/m^3].
    std : Mapping[str, float] or None
        Standard deviations propagated from the damping-ratio standard errors (None if not given).
    ci95 : Mapping[str, tuple of float] or None
        95 % intervals (log space).
    equivalent_damping : Mapping[str, float | None]
        c ~ A^2 R per key [N s/m].
    zeta_model : Mapping[str, float]
        Model damping ratios of bounce and roll at the solution.
    f_n_model_hz : Mapping[str, float]
        Model natural frequencies of bounce and roll [Hz].
    zeta_target : Mapping[str, float]
        The measured damping ratios matched.
    sensitivity : FloatArray
        d zeta / d ln(value), rows (bounce, roll), columns the keys.
    condition_number : float
        Of the sensitivity matrix.
    at_bound : Mapping[str, bool]
        Keys stuck at a bound.
    warnings : tuple of str
    """

    values: Mapping[str, float]
    std: Mapping[str, float] | None
    ci95: Mapping[str, tuple[float, float]] | None
    equivalent_damping: Mapping[str, float | None]
    zeta_model: Mapping[str, float]
    f_n_model_hz: Mapping[str, float]
    zeta_target: Mapping[str, float]
    sensitivity: FloatArray
    condition_number: float
    at_bound: Mapping[str, bool]
    warnings: tuple[str, ...] = ()


def _bounce_roll(rig: RigParams, f_max_hz: float) -> tuple[tuple[float, float], tuple[float, float]]:
    try:
        from hisrig.model import find_modes
    except ImportError:
        from hisrig.model.modes import find_modes
    modes = find_modes(rig, f_max_hz=f_max_hz, verify=False)
    got: dict[str, tuple[float, float]] = {}
    for m in modes:
        if m.name in ("bounce", "roll") and m.name not in got:
            got[m.name] = (float(m.zeta), float(m.f_n_hz))
    if "bounce" not in got or "roll" not in got:
        raise IdentificationError(
            f"the model has no bounce and roll mode below {f_max_hz:g} Hz for this rig "
            f"(found {[m.name for m in modes]})")
    return got["bounce"], got["roll"]


def fit_valves_to_damping(
    rig: RigParams,
    zeta_bounce: float,
    zeta_roll: float,
    *,
    zeta_bounce_std: float | None = None,
    zeta_roll_std: float | None = None,
    free: Sequence[str] = DEFAULT_FREE,
    x0: Mapping[str, float] | None = None,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    f_max_hz: float = 30.0,
) -> DampingMatch:
    """Valve coefficients whose model bounce and roll damping ratios equal measured ones.

    The inverse problem of the free-vibration table with damper valves (thesis Table 7.6): two
    equations (bounce and roll zeta from :func:`hisrig.model.modes.find_modes`) for the free keys
    (default the cylinder and accumulator valve coefficients), solved in log space with bounds.

    Parameters
    ----------
    rig : RigParams
        The rig as tested (free-decay conditions, e.g. 10 bar).
    zeta_bounce, zeta_roll : float
        Measured damping ratios [-] (state the amplitude they belong to: zeta(A)).
    zeta_bounce_std, zeta_roll_std : float, optional
        Their standard errors; when both are given the result carries propagated std and CI.
    free : sequence of str
        Keys to solve for (one or two).
    x0, bounds : Mapping, optional
        Start values and (lower, upper) bounds per key (default rig values, /100 .. x100).
    f_max_hz : float
        Band of the mode search [Hz].

    Returns
    -------
    DampingMatch

    Raises
    ------
    ValueError
        Bad targets or keys.
    IdentificationError
        No bounce/roll mode in the model.
    FitDidNotConvergeError
        The solver failed.

    Warns
    -----
    ModelErrorWarning
        The targets cannot be matched within 2 standard errors (or 1e-3) inside the bounds.
    IllConditionedWarning
        The two damping ratios do not separate the keys.
    """
    for name, v in (("zeta_bounce", zeta_bounce), ("zeta_roll", zeta_roll)):
        if not 0 < v < 1:
            raise ValueError(f"{name}={v!r} must lie in (0, 1)")
    keys = tuple(free)
    if not 1 <= len(keys) <= 2:
        raise ValueError(f"{free=} must name one or two keys (two damping ratios are matched)")
    start = {k: float(x0[k]) if x0 is not None and k in x0 else float(rig.get(k)) for k in keys}
    for k, v in start.items():
        if not v > 0:
            raise ValueError(f"start value of {k!r} ({v!r}) must be > 0")
    bnd = {k: bounds[k] if bounds is not None and k in bounds else (start[k] / 100, start[k] * 100) for k in keys}
    sb = zeta_bounce_std if zeta_bounce_std is not None else 1e-3
    sr = zeta_roll_std if zeta_roll_std is not None else 1e-3
    target = np.array([zeta_bounce, zeta_roll])
    scale = np.array([sb, sr])

    def zetas(x: FloatArray) -> tuple[FloatArray, FloatArray]:
        r = rig.with_values({k: float(math.exp(v)) for k, v in zip(keys, x, strict=True)})
        (zb, fb), (zr, fr) = _bounce_roll(r, f_max_hz)
        return np.array([zb, zr]), np.array([fb, fr])

    def fun(x: FloatArray) -> FloatArray:
        return (zetas(x)[0] - target) / scale

    lo = np.log([bnd[k][0] for k in keys])
    hi = np.log([bnd[k][1] for k in keys])
    try:
        res = optimize.least_squares(fun, np.log([start[k] for k in keys]), bounds=(lo, hi),
                                     method="trf", x_scale="jac", diff_step=1e-6, xtol=1e-10)
    except ModelError as err:
        raise FitDidNotConvergeError(f"the impedance model failed: {err}") from err
    if res.status <= 0:
        raise FitDidNotConvergeError(f"damping match did not converge: {res.message}")
    x = res.x
    zm, fm = zetas(x)
    sens = _central_jacobian(lambda v: zetas(v)[0], x, 1e-4)
    cond = float(np.linalg.cond(sens))
    warn: list[str] = []
    if np.any(np.abs(zm - target) > np.maximum(2 * scale, 1e-3)):
        emit(warn, caveats.ModelErrorWarning,
             f"the model cannot reach zeta bounce/roll = {zeta_bounce:.3g}/{zeta_roll:.3g} within the "
             f"bounds (best {zm[0]:.3g}/{zm[1]:.3g}); other parameters (masses, springs, line "
             "losses) limit the damping")
    if cond > 1e6:
        emit(warn, caveats.IllConditionedWarning,
             f"bounce and roll damping do not separate {keys} (condition number {cond:.3g})")
    values = {k: float(math.exp(v)) for k, v in zip(keys, x, strict=True)}
    at_b = {k: bool(abs(x[i] - lo[i]) < 1e-3 or abs(x[i] - hi[i]) < 1e-3) for i, k in enumerate(keys)}
    std = ci = None
    if zeta_bounce_std is not None and zeta_roll_std is not None:
        j = sens / scale[:, None]
        cov_x = np.linalg.pinv(j.T @ j)
        sdx = np.sqrt(np.maximum(np.diag(cov_x), 0.0))
        zq = float(stats.norm.ppf(0.975))
        std = {k: values[k] * float(sdx[i]) for i, k in enumerate(keys)}
        ci = {k: (float(math.exp(x[i] - zq * sdx[i])), float(math.exp(x[i] + zq * sdx[i])))
              for i, k in enumerate(keys)}
    return DampingMatch(
        values=values, std=std, ci95=ci,
        equivalent_damping={k: equivalent_strut_damping(rig, k, v) for k, v in values.items()},
        zeta_model={"bounce": float(zm[0]), "roll": float(zm[1])},
        f_n_model_hz={"bounce": float(fm[0]), "roll": float(fm[1])},
        zeta_target={"bounce": float(zeta_bounce), "roll": float(zeta_roll)},
        sensitivity=sens, condition_number=cond, at_bound=at_b, warnings=tuple(warn))
