"""One campaign recording on a uniform time base: the input of the per-test analysis."""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hisrig._typing import FloatArray
from hisrig.identification.resample import uniform_signals, uniform_time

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
        Canonical signals on ``t`` (SI; NaN before a signal's first and after its last sample).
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


def load_test_record(path: str | Path, entry: Mapping[str, Any], *, simulated: bool) -> TestRecord:
    """Read one campaign recording onto a uniform time base (:func:`~hisrig.identification.resample.uniform_signals`).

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
    u = uniform_signals(df.index.to_numpy(), {str(c): df[c].to_numpy(dtype=float) for c in df.columns})
    t0 = u.t0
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
        t=u.t,
        t0=t0,
        fs_hz=u.fs_hz,
        signals=u.signals,
        events=ev,
        parameters=params,
        rig_overrides=dict(spec.get("overrides", {})),
        simulated=simulated,
        max_jitter_s=u.max_jitter_s,
    )
