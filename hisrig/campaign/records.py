"""One campaign recording on a uniform time base: the input of the per-test analysis."""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hisrig._typing import FloatArray

__all__ = ["TestRecord", "load_test_record", "uniform_time"]


@dataclass(frozen=True, slots=True)
class TestRecord:
    """One recorded test, on a uniform time base.

    Attributes
    ----------
    name : str
    kind : str
    file : str
    spec : Mapping[str, Any]
        The plan's test description (:meth:`TestSpec.to_dict`).
    t : FloatArray
        Uniform sample times [s] from the first sample (shape (n,)).
    t0 : float
        Bus time of ``t = 0`` [s].
    fs_hz : float
    signals : Mapping[str, FloatArray]
        Canonical signals on ``t`` (SI).
    events : tuple of dict
        ``name``, ``t`` (on ``t``), ``data``.
    parameters : Mapping[str, Any]
        The program's parameters (as recorded).
    rig_overrides : Mapping[str, Any]
        Rig overrides of the test (the conditions).
    simulated : bool
    max_jitter_s : float
        Largest distance of a frame time from its uniform slot [s].
    """

    __test__ = False

    name: str
    kind: str
    file: str
    spec: Mapping[str, Any]
    t: FloatArray
    t0: float
    fs_hz: float
    signals: Mapping[str, FloatArray]
    events: tuple[dict[str, Any], ...]
    parameters: Mapping[str, Any]
    rig_overrides: Mapping[str, Any]
    simulated: bool
    max_jitter_s: float

    def event(self, name: str, *, last: bool = False) -> float | None:
        """Time of the first (or last) event called ``name`` on ``t`` [s], or None."""
        hits = [e["t"] for e in self.events if e["name"] == name]
        if not hits:
            return None
        return float(hits[-1] if last else hits[0])

def uniform_time(timestamps: FloatArray) -> tuple[FloatArray, FloatArray, float]:
    """Snap frame timestamps to their nominal sample slots.

    The sensor frames of the rig are sampled on a fixed cycle and arrive with a small bus delay;
    identification needs uniform samples.  Each row is put in slot ``round((t - t[0]) / T)``
    (T the median interval).

    Returns
    -------
    slots : FloatArray
        Slot index of each row (float, integral values), shape (n,).
    t_uniform : FloatArray
        ``slots * T``, shape (n,) [s] from the first row.
    period : float
        T [s].

    Raises
    ------
    ValueError
        Fewer than 16 rows, or two rows in one slot (the frames are not periodic).
    """
    tb = np.asarray(timestamps, dtype=float)
    if tb.size < 16:
        raise ValueError(f"a test needs at least 16 samples, got {tb.size}")
    rel = tb - tb[0]
    period = float(np.median(np.diff(tb)))
    if not period > 0:
        raise ValueError(f"the sample interval {period=} must be > 0")
    # refine the period on growing windows so that slot rounding never drifts (a median of
    # float differences of epoch times is only good to ~1e-7 s)
    n = min(tb.size, 512)
    while True:
        k = np.round(rel[:n] / period)
        if n >= 16 and k[-1] > 0:
            period = float(np.polyfit(k, rel[:n], 1)[0])
        if n == tb.size:
            break
        n = min(tb.size, n * 8)
    k = np.round(rel / period)
    if np.any(np.diff(k) < 1):
        raise ValueError("two samples fall in one sample slot: the sensor frames are not periodic")
    return k, k * period, period

def load_test_record(path: str | Path, entry: Mapping[str, Any], *, simulated: bool) -> TestRecord:
    """Read one campaign recording onto a uniform time base (missing samples interpolated).

    Parameters
    ----------
    path : path
        The ``.mcap`` file.
    entry : Mapping
        Its campaign-index entry (``name``, ``kind``, ``spec``).
    simulated : bool
        Whether the campaign ran on the simulated rig.
    """
    from hisrig.io import open_recording

    with open_recording(path) as rec:
        df = rec.signals()
        events = rec.events
        meta = rec.metadata
    k, tu, period = uniform_time(df.index.to_numpy())
    n = int(k[-1]) + 1
    t = np.arange(n) * period
    t0 = float(df.index[0])
    jitter = float(np.max(np.abs(df.index.to_numpy() - t0 - tu)))
    signals: dict[str, FloatArray] = {}
    for col in df.columns:
        v = df[col].to_numpy(dtype=float)
        ok = np.isfinite(v)
        if not np.any(ok):
            continue
        signals[str(col)] = np.interp(t, tu[ok], v[ok])
    ev = tuple(
        {"name": e["name"], "t": float(e["timestamp_s"]) - t0, "data": e.get("data", {})} for e in events
    )
    try:
        params = json.loads(meta.get("run", {}).get("parameters", "{}"))
    except json.JSONDecodeError:
        params = {}
    spec = entry.get("spec", {})
    return TestRecord(
        name=str(entry["name"]),
        kind=str(entry["kind"]),
        file=Path(path).name,
        spec=spec,
        t=t,
        t0=t0,
        fs_hz=1.0 / period,
        signals=signals,
        events=ev,
        parameters=params,
        rig_overrides=dict(spec.get("overrides", {})),
        simulated=simulated,
        max_jitter_s=jitter,
    )
