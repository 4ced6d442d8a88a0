"""Loading a SOURCE for the identification commands: a CSV (docs/contract.md §2.3) or a recording.

A SOURCE is

* a CSV with a header row, a first column ``time`` [s] and one column per canonical signal, or
* an ``.mcap`` recording (or any python-can log), decoded with :func:`hisrig.io.open_recording`
  (imported lazily, so CSV sources never need the ``[io]`` extra).

Signals are put on one uniform time grid by the rule every identification uses
(:func:`hisrig.identification.resample.uniform_signals`: each sample in its slot, gaps
interpolated and reported); a command keeps the span where all the signals it uses are valid.  The derived
signals ``bounce``, ``roll`` (from ``body_disp_left/right``) and ``bounce_acc``, ``roll_acc``
(from ``body_acc_left/right``) are available by name (bounce = (b2 L + b1 R)/(b1 + b2),
roll = (L - R)/(b1 + b2) with the rig's half-track).

``fit valves`` takes per-source rig conditions as ``SOURCE@KEY=VALUE[,KEY=VALUE...]``, e.g.
``run15.csv@hydraulics.mean_pressure=15e5``.
"""

from __future__ import annotations

import argparse
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hisrig._typing import FloatArray
from hisrig.errors import HisrigError, HisrigWarning, InsufficientDataError, RecordingFormatError
from hisrig.model.params import RigParams

DERIVED = {
    "bounce": ("body_disp_left", "body_disp_right", 0),
    "roll": ("body_disp_left", "body_disp_right", 1),
    "bounce_acc": ("body_acc_left", "body_acc_right", 0),
    "roll_acc": ("body_acc_left", "body_acc_right", 1),
}
"""Derived signal -> (left source, right source, 0 bounce / 1 roll)."""


@dataclass(frozen=True)
class Source:
    """Signals of one SOURCE on a uniform time grid.

    Attributes
    ----------
    path : str
        The file.
    t : FloatArray
        Uniform times [s], shape (n,).
    fs : float
        Sampling rate [Hz].
    signals : dict of str to FloatArray
        Canonical signals, each shape (n,).
    rig : RigParams or None
        The rig attached to a recording.
    metadata : dict
        Recording metadata (empty for CSV).
    events : list of dict
        Recording events (``name``, ``timestamp_s``, ``data``), empty for CSV.
    notes : list of str
        What was done to the data (resampling, gaps filled).
    filled : dict of str to int
        Per signal, the samples that were missing and interpolated.
    """

    path: str
    t: FloatArray
    fs: float
    signals: dict[str, FloatArray]
    rig: RigParams | None = None
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    events: list[dict[str, Any]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    filled: dict[str, int] = field(default_factory=dict)

    @property
    def names(self) -> list[str]:
        """Available canonical signals plus the derivable ones."""
        out = list(self.signals)
        for d, (left, right, _) in DERIVED.items():
            if left in self.signals and right in self.signals:
                out.append(d)
        return out

    def get(self, name: str, half_track: tuple[float, float] | None = None) -> FloatArray:
        """One signal (canonical or derived).

        Raises
        ------
        ValueError
            If the signal is not in the source and cannot be derived.
        """
        if name in self.signals:
            return self.signals[name]
        if name in DERIVED:
            left, right, which = DERIVED[name]
            if left in self.signals and right in self.signals:
                from hisrig.identification.frf import body_modal_signals

                if half_track is None:
                    half_track = self.rig.vehicle.half_track if self.rig is not None else (0.75, 0.75)
                return body_modal_signals(self.signals[left], self.signals[right], half_track)[which]
            raise ValueError(f"{self.path}: {name!r} needs {left!r} and {right!r}, which are not both present")
        raise ValueError(f"{self.path}: no signal {name!r}; available: {', '.join(self.names)}")

    def require(self, needed: Sequence[str]) -> Source:
        """A copy with only the signals behind ``needed``, trimmed to their common valid span.

        Raises
        ------
        HisrigError
            A needed signal is missing.
        """
        base: list[str] = []
        for n in needed:
            if n in self.signals:
                base.append(n)
            elif n in DERIVED:
                base += [DERIVED[n][0], DERIVED[n][1]]
            else:
                raise HisrigError(f"{self.path}: no signal {n!r}; available: {', '.join(self.names)}")
        missing = [b for b in base if b not in self.signals]
        if missing:
            raise HisrigError(f"{self.path}: missing {missing} (needed for {list(needed)}); "
                              f"available: {', '.join(self.names)}")
        use = {k: self.signals[k] for k in dict.fromkeys(base)}
        ok_all = np.logical_and.reduce([np.isfinite(v) for v in use.values()])
        if not ok_all.any():
            raise HisrigError(f"{self.path}: the requested signals have no common valid samples")
        first, last = int(np.argmax(ok_all)), int(ok_all.size - np.argmax(ok_all[::-1]))
        notes = list(self.notes)
        if first > 0 or last < ok_all.size:
            notes.append(f"trimmed to {self.t[first]:.6g}-{self.t[last - 1]:.6g} s where all requested signals "
                         "are valid")
        for k in use:
            frac = self.filled.get(k, 0) / max(int(np.count_nonzero(np.isfinite(self.signals[k]))), 1)
            if frac > 0.01:
                warnings.warn(f"{self.path}: {k}: {self.filled[k]} missing samples ({100 * frac:.2g} %) "
                              "interpolated", HisrigWarning, stacklevel=2)
        return Source(self.path, self.t[first:last], self.fs, {k: v[first:last] for k, v in use.items()},
                      self.rig, self.metadata, self.events, notes, {k: self.filled.get(k, 0) for k in use})

    def between(self, t_start: float | None, t_end: float | None) -> np.ndarray:
        """The samples with t_start <= t <= t_end [s] (None: no bound), as a boolean mask."""
        keep = np.ones(self.t.size, dtype=bool)
        if t_start is not None:
            keep &= self.t >= t_start
        if t_end is not None:
            keep &= self.t <= t_end
        return keep

    def window(self, t_start: float | None, t_end: float | None) -> Source:
        """A copy restricted to t_start <= t <= t_end [s]."""
        keep = self.between(t_start, t_end)
        if keep.sum() < 8:
            raise ValueError(f"{self.path}: the window [{t_start}, {t_end}] s holds fewer than 8 samples")
        return Source(self.path, self.t[keep], self.fs, {k: v[keep] for k, v in self.signals.items()},
                      self.rig, self.metadata, self.events, self.notes, self.filled)


def split_source_spec(spec: str) -> tuple[str, list[str]]:
    """Split ``PATH@KEY=VALUE,KEY=VALUE`` into the path and ``KEY=VALUE`` overrides.

    The split is at the last ``@`` whose remainder contains ``=``; a path without one is returned
    unchanged.
    """
    if "@" in spec:
        head, _, tail = spec.rpartition("@")
        if "=" in tail and head:
            return head, [s.strip() for s in tail.split(",") if s.strip()]
    return spec, []






def _read_csv(path: Path) -> tuple[FloatArray, dict[str, FloatArray]]:
    """Read a signal CSV (contract §2); every problem names the line and column."""
    with path.open(newline="", encoding="utf-8", errors="replace") as fh:
        lines = fh.read().splitlines()
    if not lines or not lines[0].strip():
        raise HisrigError(f"{path}: empty CSV (expected a header row starting with 'time')")
    head = lines[0]
    header = [h.strip() for h in head.split(",")]
    if len(header) == 1:
        for sep, name in ((";", "';'"), ("\t", "tabs")):
            if sep in head:
                raise HisrigError(f"{path}, line 1: fields separated by {name}: expected a comma-separated CSV")
    if header[0] != "time":
        where = (f"'time' is column {header.index('time') + 1}" if "time" in header
                 else "there is no 'time' column")
        raise HisrigError(f"{path}, line 1: {where}: expected 'time' [s] as the first column "
                          f"(header: {', '.join(header[:8])}{' ...' if len(header) > 8 else ''})")
    if len(set(header)) != len(header):
        dup = sorted({h for h in header if header.count(h) > 1})
        raise HisrigError(f"{path}, line 1: repeated column name(s) {dup}")
    rows = [(i + 1, ln) for i, ln in enumerate(lines) if i > 0 and ln.strip()]
    if not rows:
        raise HisrigError(f"{path}: the header has no data rows after it")
    try:
        data = np.loadtxt([ln for _, ln in rows], delimiter=",", ndmin=2, dtype=float)
        if data.shape[1] != len(header):
            raise ValueError("column count")
    except ValueError:
        data = _parse_rows(path, header, rows)
    t = data[:, 0]
    bad_t = ~np.isfinite(t)
    if bad_t.any():
        lineno = rows[int(np.argmax(bad_t))][0]
        raise HisrigError(f"{path}, line {lineno}: 'time' must be a finite number of seconds "
                          f"({int(bad_t.sum())} row(s) are not)")
    for c in range(1, len(header)):
        v = data[:, c]
        bad = ~np.isfinite(v)
        if bad.any():
            n_inf = int(np.count_nonzero(np.isinf(v)))
            lineno = rows[int(np.argmax(bad))][0]
            kinds = ", ".join(k for k in (f"{int(bad.sum()) - n_inf} empty or NaN" if int(bad.sum()) > n_inf else "",
                                          f"{n_inf} infinite" if n_inf else "") if k)
            warnings.warn(f"{path}: column {header[c]!r}: {kinds} of {len(v)} values (first at line {lineno}); "
                          "treated as missing and interpolated where the signal is used", HisrigWarning,
                          stacklevel=3)
            v[bad] = np.nan
    return t, {h: data[:, i] for i, h in enumerate(header) if i > 0}


def _parse_rows(path: Path, header: list[str], rows: list[tuple[int, str]]) -> FloatArray:
    """Parse the data rows one by one (empty fields are NaN); the first bad field is named."""
    data = np.empty((len(rows), len(header)))
    for r, (lineno, ln) in enumerate(rows):
        fields = ln.split(",")
        if len(fields) != len(header):
            raise HisrigError(f"{path}, line {lineno}: {len(fields)} fields, expected {len(header)} as in the header")
        for c, x in enumerate(fields):
            x = x.strip()
            try:
                data[r, c] = float(x) if x else np.nan
            except ValueError:
                raise HisrigError(f"{path}, line {lineno}, column {header[c]!r}: {x!r} is not a number") from None
    return data


def load_source(spec: str, needed: Sequence[str] | None = None) -> Source:
    """Load a SOURCE (CSV or recording).

    Parameters
    ----------
    spec : str
        Path (a trailing ``@KEY=VALUE,...`` is ignored here; see :func:`split_source_spec`).
    needed : sequence of str, optional
        Canonical or derived signal names that will be used: only their common valid span is kept.

    Returns
    -------
    Source

    Raises
    ------
    HisrigError
        Unreadable file or missing signals.
    """
    path_s, _ = split_source_spec(spec)
    path = Path(path_s)
    if not path.exists():
        raise HisrigError(f"{path}: no such file")
    rig = None
    metadata: dict[str, dict[str, str]] = {}
    events: list[dict[str, Any]] = []
    if path.suffix.lower() == ".csv" and not _looks_like_can_log_csv(path):
        t, cols = _read_csv(path)
    else:
        try:
            from hisrig.io import open_recording
        except ImportError as err:
            raise HisrigError(f"{path}: reading recordings needs the [io] extra ({err})") from err
        try:
            rec = open_recording(path)
            df = rec.signals()
            rig = rec.rig
            metadata = dict(rec.metadata)
            events = list(rec.events)
        except (RecordingFormatError, ValueError) as err:
            raise HisrigError(f"{path}: cannot read the recording: {err}") from err
        t = np.asarray(df.index, dtype=float)
        cols = {str(c): np.asarray(df[c], dtype=float) for c in df.columns}
    n_rep = int(t.size - np.unique(t).size)
    if n_rep > 0.01 * t.size:  # e.g. epoch seconds written with too few digits
        raise HisrigError(f"{path}: {n_rep} of {t.size} samples repeat an earlier time stamp "
                          f"({t.size - n_rep} distinct times): the time column is too coarse (too few "
                          "digits written?) to identify from")
    from hisrig.identification.resample import uniform_signals  # scipy: only when a file is read

    try:
        u = uniform_signals(t, cols)
    except ValueError as err:
        raise HisrigError(f"{path}: {err}") from err
    if u.dropped_repeats:
        warnings.warn(f"{path}: {u.dropped_repeats} of {t.size} samples repeat an earlier time stamp: dropped",
                      HisrigWarning, stacklevel=2)
    src = Source(str(path), u.t0 + u.t, u.fs_hz, u.signals, rig, metadata, events, u.notes(), u.filled)
    return src.require(needed) if needed else src


def _looks_like_can_log_csv(path: Path) -> bool:
    """A python-can CSV log (``timestamp,arbitration_id,...``) rather than a signal CSV."""
    with path.open(newline="", encoding="utf-8", errors="replace") as fh:
        first = fh.readline()
    return [h.strip() for h in first.split(",")[:2]] == ["timestamp", "arbitration_id"]


def source_rig(src: Source, base: RigParams, overrides: Sequence[str]) -> RigParams:
    """The rig of a source: its attached rig (else ``base``) with ``KEY=VALUE`` overrides."""
    from hisrig.model.params import parse_override

    rig = src.rig if src.rig is not None else base
    if overrides:
        rig = rig.with_values(dict(parse_override(o) for o in overrides))
    return rig


def dwell_steps(events: Sequence[dict[str, Any]], settle_s: float, t_last: float) -> list[tuple[float, float, float]]:
    """Stepped-sine dwells from ``dwell``/``steady`` events: (t_start, t_end, f_hz) per dwell.

    The analysed window of each dwell (:func:`hisrig.identification.frf.sine_dwell_windows`, the
    rule of the campaign and of the simulator's truth): whole periods from ``settle_s`` after its
    ``steady`` event (ramp in complete) to the start of the next dwell (or ``excitation_end``,
    else ``t_last`` [s], the record's end) less the ramp.
    """
    from hisrig.identification.frf import sine_dwell_windows

    dwells = [e for e in events if e.get("name") == "dwell" and e.get("data", {}).get("frequency_hz") is not None]
    if not dwells:
        return []
    steady = {int(e.get("data", {}).get("index", -1)): float(e["timestamp_s"])
              for e in events if e.get("name") == "steady"}
    ends = [float(e["timestamp_s"]) for e in events if e.get("name") == "excitation_end"]
    first = dwells[0]
    t0 = float(first["timestamp_s"])
    ramp = max(0.0, steady.get(int(first.get("data", {}).get("index", 0)), t0) - t0)
    return sine_dwell_windows([(float(e["timestamp_s"]), float(e["data"]["frequency_hz"])) for e in dwells],
                              ends[0] if ends else t_last, ramp_s=ramp, settle_s=settle_s)


def excitation_kind(src: Source) -> str | None:
    """The test program kind from the events (``test`` field) or metadata, if recorded."""
    for e in src.events:
        kind = e.get("data", {}).get("test")
        if kind:
            return str(kind)
    for name, data in src.metadata.items():
        for k in ("test", "kind", "test_kind", "program"):
            if k in data and ("test" in name or k != "kind"):
                return str(data[k])
    return None


def excitation_window(src: Source) -> tuple[float | None, float | None]:
    """(start, end) of the excitation from ``excitation_start``/``excitation_end`` events."""
    t0 = t1 = None
    for e in src.events:
        if e.get("name") == "excitation_start" and t0 is None:
            t0 = float(e["timestamp_s"])
        if e.get("name") == "excitation_end":
            t1 = float(e["timestamp_s"])
    return t0, t1


METHODS = ("auto", "welch", "stepped-sine", "periodic")
"""Transmissibility methods of ``identify transmissibility`` and ``fit valves`` (``--method``)."""


def add_transmissibility_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of a transmissibility estimate (``identify transmissibility``, ``fit valves``).

    ``--input``, ``--estimator``, ``--method``, ``--period``, ``--nperseg``, ``--coherence-min``
    and ``--settle``: the keywords of :func:`transmissibility_checked`.
    """
    parser.add_argument("--input", default="road_left", metavar="SIG", help="input signal (road_left)")
    parser.add_argument("--estimator", default="H1", choices=["H1", "H2", "Hv", "lpm"],
                        help="estimator of random tests (H1; lpm: local polynomial method, no leakage)")
    parser.add_argument("--method", default="auto", choices=list(METHODS),
                        help="auto: stepped sine when the recording has dwell events, the periodic BLA "
                             "with period events or a repeating input, else Welch")
    parser.add_argument("--period", type=float, default=None, metavar="S",
                        help="period of a periodic (multisine) test [s] (default: from the events or detected)")
    parser.add_argument("--nperseg", type=int, default=None,
                        help="Welch segment length [samples] (default: about 8 segments, at most 8192)")
    parser.add_argument("--coherence-min", type=float, default=0.5,
                        help="lines below this coherence are marked invalid (0.5)")
    parser.add_argument("--settle", type=float, default=1.0, metavar="S",
                        help="stepped sine: settle time after each dwell's ramp-in [s] (1.0)")


def periodic_period(src: Source, x: FloatArray | None = None) -> float | None:
    """Period [s] of a periodic test: from its ``period`` events, else detected in a CSV's input.

    Detection (:func:`hisrig.identification.periodic.detect_period`) runs only when the source
    names no test program (a CSV); it needs two or more whole periods.
    """
    for e in src.events:
        if e.get("name") == "period" and e.get("data", {}).get("period_s"):
            return float(e["data"]["period_s"])
    if x is None or excitation_kind(src) is not None:
        return None
    from hisrig.identification.periodic import detect_period

    n = detect_period(x, src.fs)
    return None if n is None else n / src.fs


def periodic_layout(src: Source, period_s: float) -> tuple[int, list[tuple[int, int]], list[int] | None]:
    """:func:`hisrig.identification.periodic.period_layout` of a source (its events, its times)."""
    from hisrig.identification.periodic import period_layout

    try:
        return period_layout(src.t, src.fs, src.events, period_s)
    except InsufficientDataError as err:
        raise HisrigError(f"{src.path}: {err}") from None


def periodic_transmissibility(
    src: Source,
    input_name: str,
    outputs: Sequence[str],
    *,
    period_s: float | None = None,
    coherence_min: float = 0.5,
    f_max_hz: float | None = None,
    half_track: tuple[float, float] | None = None,
) -> Any:
    """The periodic BLA of a source (:func:`hisrig.identification.periodic.estimate_frf_periodic`).

    Returns
    -------
    hisrig.identification.periodic.PeriodicFrf

    Raises
    ------
    HisrigError
        No period (no ``period`` events and none detected) or too few periods.
    """
    from hisrig.identification.periodic import estimate_frf_periodic

    x = src.get(input_name, half_track)
    if period_s is None:
        period_s = periodic_period(src, x)
    if period_s is None:
        raise HisrigError(f"{src.path}: no period events and no periodic input found; give --period")
    n, blocks, lines = periodic_layout(src, period_s)
    y = np.vstack([src.get(o, half_track) for o in outputs])
    # n samples per period: the sampling rate that makes the nominal period exact
    return estimate_frf_periodic(x, y, n / period_s, period_s, realisations=blocks, excited=lines,
                                 coherence_threshold=coherence_min, f_max_hz=f_max_hz,
                                 input_name=input_name, output_names=list(outputs))


def transmissibility_checked(
    src: Source,
    input_name: str,
    outputs: Sequence[str],
    *,
    method: str = "auto",
    estimator: str = "H1",
    nperseg: int | None = None,
    overlap: float = 0.5,
    window: str = "hann",
    coherence_min: float = 0.5,
    f_max_hz: float | None = None,
    settle_s: float = 1.0,
    half_track: tuple[float, float] | None = None,
    period_s: float | None = None,
    check: bool = True,
) -> tuple[Any, dict[str, Any] | None]:
    """Transmissibility estimate from a source, and its resolution check.

    Stepped sine when dwell events exist, the periodic BLA for a periodic test (``period``
    events, or a CSV whose input repeats), else Welch (``estimator="LPM"``: the local polynomial
    method).

    Returns
    -------
    estimate : hisrig.identification.frf.FrfEstimate
    check : dict or None
        With ``check``, the nperseg / 2 nperseg resolution check of a Welch estimate of random
        excitation long enough for it; else None.
    """
    from hisrig.identification.frf import estimate_frf, estimate_frf_stepped_sine, resolution_check

    kind = excitation_kind(src)
    steps = dwell_steps(src.events, settle_s, float(src.t[-1]) if src.t.size else 0.0)
    x = src.get(input_name, half_track)
    if method == "auto":
        method = "stepped-sine" if steps else (
            "periodic" if estimator.upper() != "LPM" and (period_s or periodic_period(src, x)) else "welch")
    if method not in METHODS[1:]:
        raise ValueError(f"{method=} must be one of {list(METHODS)}")
    if method == "periodic":
        return periodic_transmissibility(src, input_name, outputs, period_s=period_s,
                                         coherence_min=coherence_min, f_max_hz=f_max_hz,
                                         half_track=half_track).estimate, None
    y = np.vstack([src.get(o, half_track) for o in outputs])
    if method == "stepped-sine":
        if not steps:
            raise HisrigError(f"{src.path}: no 'dwell' events with frequency_hz for a stepped-sine analysis")
        return estimate_frf_stepped_sine(src.t, x, y, steps, settle_s=0.0,
                                         coherence_threshold=coherence_min, input_name=input_name,
                                         output_names=list(outputs)), None
    sel = src.between(*excitation_window(src))
    if sel.sum() < 64:
        sel[:] = True
    n = int(sel.sum())
    if nperseg is None:
        nperseg = int(min(8192, 2 ** max(5, math.floor(math.log2(max(n // 8, 32))))))
    excitation = "sweep" if kind == "sweep" else "random"
    if estimator.upper() == "LPM":
        from hisrig.identification.lpm import estimate_frf_lpm

        return estimate_frf_lpm(x[sel], y[:, sel], src.fs, coherence_threshold=coherence_min,
                                f_max_hz=f_max_hz, input_name=input_name,
                                output_names=list(outputs)), None
    opts: dict[str, Any] = {"estimator": estimator, "window": window, "overlap": overlap,
                            "coherence_threshold": coherence_min, "f_max_hz": f_max_hz}
    est = estimate_frf(x[sel], y[:, sel], src.fs, nperseg=nperseg, excitation=excitation,  # type: ignore[arg-type]
                       input_name=input_name, output_names=list(outputs), **opts)
    chk = None
    if check and excitation == "random" and 4 * nperseg <= n:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", HisrigWarning)
            res = resolution_check(x[sel], y[:, sel], src.fs, nperseg=nperseg, **opts)
        chk = {"nperseg": nperseg, "compared_with": 2 * nperseg,
               "ratio": {o: float(v) for o, v in zip(outputs, res["ratio"], strict=True)},
               "max_rel_diff": {o: float(v) for o, v in zip(outputs, res["max_rel_diff"], strict=True)},
               "note": "median |H_n - H_2n| / combined std over valid lines; about 1 (or below) "
                       "when the estimate is not resolution-biased, >> 1 means leakage bias"}
    return est, chk
