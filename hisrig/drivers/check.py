"""The pre-test check's verdicts: signal statistics, losses, bus load and the actuator's answer -> go/no-go.

Pure (numpy only, no bus): :mod:`hisrig.drivers.check_bus` listens and hands the arrays here.

Per canonical signal of the rig's DBC (:class:`SignalSpec`, from :func:`signal_specs`):

* **present**: at least one frame of its message in the listened window;
* **rate**: frames per second against the DBC cycle time: the count in a window of ``T`` s of a
  message with period ``P`` is ``T / P`` within one frame, so the check allows
  ``max(1, rate_tolerance * T / P)`` frames either way;
* **flat line**: a run of consecutive samples that do not change (by half an LSB of the DBC
  signal) covers ``flat_share`` of the window and at least ``flat_min_samples`` samples (a
  sensor that sticks part-way through; a slow signal with fewer samples is not judged: a
  temperature may hold its value for seconds);
* **at a range limit**: the fraction of samples within half an LSB of the DBC signal's minimum
  or maximum (the values a saturating encoder clamps to) reaches ``limit_fraction``;
* **noise**: ``std(diff(x)) / sqrt(2)`` in the signal's unit (the standard deviation of white
  noise, insensitive to a slow drift); no-go above ``noise_max_fraction`` of the DBC range.

Bus-wide: alive-counter frames missed (the rule of :class:`hisrig.io.losses.LossAccount`; the
caller passes its counts), error frames, frames whose length is not the DBC's (identifiers the
DBC does not know are only reported: other nodes may share the bus), the bus load (bits on the wire over bit rate times
window, :class:`hisrig.io.recording.FrameStats`) and the actuator's heartbeat answer
(:class:`ActuatorAnswer`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from hisrig.io.dbc import DbcLayout

__all__ = [
    "ActuatorAnswer",
    "CheckReport",
    "CheckThresholds",
    "SignalSpec",
    "SignalVerdict",
    "evaluate_check",
    "evaluate_signal",
    "signal_specs",
]

_ACTUATOR_MESSAGES = ("ACT_CMD", "ACT_STATUS")
_SAFE_STATES = ("holding", "disabled")
"""Servo states that acknowledge ``enable=0`` (the pad held hydraulically, then disabled)."""


@dataclass(frozen=True, slots=True)
class SignalSpec:
    """What the DBC says of one canonical signal.

    Attributes
    ----------
    name : str
        Canonical signal name.
    message : str
        DBC message carrying it.
    frame_id : int
        Its identifier.
    unit : str
        DBC unit (the check's noise is in this unit).
    cycle_s : float or None
        DBC cycle time of the message [s] (None: not periodic, the rate is not judged).
    resolution : float
        One LSB [unit].
    minimum, maximum : float
        The physical values a saturating encoder clamps to [unit].
    """

    name: str
    message: str
    frame_id: int
    unit: str
    cycle_s: float | None
    resolution: float
    minimum: float
    maximum: float


def signal_specs(dbc: DbcLayout) -> list[SignalSpec]:
    """The canonical sensor signals of a DBC (every message but ``ACT_CMD`` / ``ACT_STATUS``,
    alive counters excluded), in DBC order."""
    out = []
    for msg in dbc.messages.values():
        if msg.name in _ACTUATOR_MESSAGES:
            continue
        for s in msg.signals:
            if s.name not in msg.value_names or s.is_multiplexer:
                continue
            ends = [r * s.scale + s.offset for r in s.raw_bounds]
            out.append(
                SignalSpec(s.name, msg.name, msg.frame_id, s.unit, msg.cycle_time_s, abs(s.scale), min(ends), max(ends))
            )
    return out


@dataclass(frozen=True, slots=True)
class CheckThresholds:
    """Where go turns into no-go.

    Attributes
    ----------
    rate_tolerance : float
        Allowed relative deviation of a message's frame count from window / cycle time.
    flat_min_samples : int
        A flat line is judged only over at least this many samples.
    flat_share : float
        Fraction of the window's samples an unchanging run must cover to be a flat line.
    limit_fraction : float
        No-go when this fraction of a signal's samples sits at a DBC range limit.
    noise_max_fraction : float
        No-go when the noise exceeds this fraction of the DBC range.
    max_missed : int
        Alive-counter frames missed allowed (all streams together).
    max_error_frames : int
        Error frames allowed.
    max_bus_load : float
        Largest bus load allowed (fraction of the bit rate).
    max_command_age_s : float
        Largest ``ACT_STATUS.actuator_command_age`` allowed while the heartbeat runs [s]: the
        servo answers to hisrig's ``ACT_CMD`` frames.
    """

    rate_tolerance: float = 0.1
    flat_min_samples: int = 50
    flat_share: float = 0.25
    limit_fraction: float = 0.01
    noise_max_fraction: float = 0.01
    max_missed: int = 0
    max_error_frames: int = 0
    max_bus_load: float = 0.8
    max_command_age_s: float = 0.02

    def __post_init__(self) -> None:
        for name in (
            "rate_tolerance",
            "flat_share",
            "limit_fraction",
            "noise_max_fraction",
            "max_bus_load",
            "max_command_age_s",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"check threshold {name}={v!r}: must be a finite number > 0")
        for name in ("flat_min_samples", "max_missed", "max_error_frames"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 0):
                raise ValueError(f"check threshold {name}={v!r}: must be an integer >= 0")


@dataclass(frozen=True, slots=True)
class SignalVerdict:
    """The check of one signal.

    Attributes
    ----------
    spec : SignalSpec
    samples : int
        Valid (finite) samples in the window.
    rate_hz : float
        Samples per second of the window [Hz] (0 when absent).
    expected_hz : float or None
        1 / DBC cycle time [Hz].
    mean : float
        Mean value [unit] (NaN when absent).
    noise : float
        ``std(diff(x)) / sqrt(2)`` [unit] (NaN with fewer than 3 samples).
    flat : bool or None
        A flat line (None: too few samples to judge).
    flat_run : int
        The longest run of samples that do not change.
    at_limit : str or None
        ``"minimum"`` or ``"maximum"`` when the signal sits at that DBC limit.
    limit_share : float
        Fraction of the samples at a limit.
    problems : tuple of str
        Why it is a no-go (empty: go).
    """

    spec: SignalSpec
    samples: int
    rate_hz: float
    expected_hz: float | None
    mean: float
    noise: float
    flat: bool | None
    flat_run: int
    at_limit: str | None
    limit_share: float
    problems: tuple[str, ...]

    @property
    def go(self) -> bool:
        """True when nothing is wrong with the signal."""
        return not self.problems

    def to_dict(self) -> dict[str, Any]:
        """A JSON-friendly mapping."""
        s = self.spec
        return {
            "name": s.name,
            "message": s.message,
            "unit": s.unit,
            "go": self.go,
            "samples": self.samples,
            "rate_hz": self.rate_hz,
            "expected_hz": self.expected_hz,
            "mean": self.mean,
            "noise": self.noise,
            "flat": self.flat,
            "flat_run": self.flat_run,
            "at_limit": self.at_limit,
            "limit_share": self.limit_share,
            "range": [s.minimum, s.maximum],
            "resolution": s.resolution,
            "problems": list(self.problems),
        }


def _fmt(v: float, unit: str) -> str:
    return f"{v:.4g} {unit}".rstrip()


def evaluate_signal(
    spec: SignalSpec,
    x: npt.ArrayLike,
    window_s: float,
    thresholds: CheckThresholds | None = None,
    *,
    frames: int | None = None,
) -> SignalVerdict:
    """Judge one signal's samples ``x`` [unit] over a window of ``window_s`` [s].

    ``frames`` is the count of its message's frames in the window (default: the samples; a
    multiplexed signal has fewer samples than frames).
    """
    th = thresholds or CheckThresholds()
    if not (math.isfinite(window_s) and window_s > 0):
        raise ValueError(f"{window_s=}: the listened window must be > 0 s")
    a = np.asarray(x, dtype=np.float64)
    a = a[np.isfinite(a)]
    n = int(a.size)
    count = n if frames is None else int(frames)
    expected = 1.0 / spec.cycle_s if spec.cycle_s else None
    problems: list[str] = []
    if n == 0:
        why = (
            f"absent: no frame of {spec.message} (0x{spec.frame_id:03X}) in {window_s:.3g} s"
            if count == 0
            else f"absent: {count} frames of {spec.message} but no valid value"
        )
        return SignalVerdict(spec, 0, 0.0, expected, math.nan, math.nan, None, 0, None, 0.0, (why,))
    rate = count / window_s
    if expected is not None:
        want = window_s * expected
        if abs(count - want) > max(1.0, th.rate_tolerance * want):
            problems.append(f"rate {rate:.4g} Hz, expected {expected:.4g} Hz (DBC cycle {1e3 / expected:.4g} ms)")
    half = 0.5 * spec.resolution
    run, run_at = _longest_run(a, half)
    flat: bool | None = None
    if n >= max(2, th.flat_min_samples):
        flat = run >= max(th.flat_min_samples, th.flat_share * n)
    at_lo = np.count_nonzero(a <= spec.minimum + half)
    at_hi = np.count_nonzero(a >= spec.maximum - half)
    share = float(max(at_lo, at_hi)) / n
    at_limit = None
    if share >= th.limit_fraction:
        at_limit = "minimum" if at_lo >= at_hi else "maximum"
        lim = spec.minimum if at_limit == "minimum" else spec.maximum
        problems.append(f"at its DBC {at_limit} {_fmt(lim, spec.unit)} in {100 * share:.3g} % of the samples")
    if flat and at_limit is None:
        problems.append(
            f"flat line at {_fmt(float(a[run_at]), spec.unit)} for {run} of {n} samples "
            f"({run / count * window_s if count else 0.0:.3g} s)"
        )
    noise = float(np.std(np.diff(a)) / math.sqrt(2.0)) if n >= 3 else math.nan
    noise_max = th.noise_max_fraction * (spec.maximum - spec.minimum)
    if math.isfinite(noise) and noise > noise_max:
        problems.append(
            f"noise {_fmt(noise, spec.unit)} above {_fmt(noise_max, spec.unit)} "
            f"({100 * th.noise_max_fraction:.3g} % of the DBC range)"
        )
    return SignalVerdict(spec, n, rate, expected, float(np.mean(a)), noise, flat, run, at_limit, share, tuple(problems))


def _longest_run(a: npt.NDArray[np.float64], tol: float) -> tuple[int, int]:
    """(length, start) of the longest run of consecutive samples changing by less than ``tol``."""
    if a.size < 2:
        return int(a.size), 0
    same = np.abs(np.diff(a)) < tol
    # run boundaries of the True stretches of ``same``
    edges = np.flatnonzero(np.diff(np.concatenate(([0], same.view(np.int8), [0]))))
    if edges.size == 0:
        return 1, 0
    starts, ends = edges[::2], edges[1::2]
    k = int(np.argmax(ends - starts))
    return int(ends[k] - starts[k]) + 1, int(starts[k])


@dataclass(frozen=True, slots=True)
class ActuatorAnswer:
    """How the servo answered hisrig's heartbeat during the check.

    Attributes
    ----------
    status_frames : int
        ``ACT_STATUS`` frames received.
    enabled : bool
        The servo reported the enabled state on hisrig's heartbeat (holding its position).
    max_command_age_s : float
        Largest command age the servo reported while enabled [s] (NaN: none reported).
    fault : str or None
        A start-up failure or fault of the commander.
    final_state : str or None
        The first state other than ``enabled`` the servo reported after the safe sequence
        (``holding`` or ``disabled`` expected).
    """

    status_frames: int
    enabled: bool
    max_command_age_s: float
    fault: str | None
    final_state: str | None

    def problems(self, thresholds: CheckThresholds | None = None) -> list[str]:
        """Why the answer is a no-go (empty: go)."""
        th = thresholds or CheckThresholds()
        out = []
        if self.status_frames == 0:
            out.append("no ACT_STATUS received: the servo does not answer")
        if self.fault:
            out.append(self.fault)
        elif self.status_frames and not self.enabled:
            out.append("the servo did not report the enabled state on hisrig's heartbeat")
        if math.isfinite(self.max_command_age_s) and self.max_command_age_s > th.max_command_age_s:
            out.append(
                f"command age up to {self.max_command_age_s * 1e3:.3g} ms "
                f"(> {th.max_command_age_s * 1e3:.3g} ms): the servo misses hisrig's ACT_CMD frames"
            )
        if self.status_frames and self.final_state not in _SAFE_STATES:
            out.append(
                f"after the safe sequence the servo reports {self.final_state or 'nothing'}, "
                "expected holding or disabled (enable=0 acknowledged)"
            )
        return out

    def to_dict(self, thresholds: CheckThresholds | None = None) -> dict[str, Any]:
        """A JSON-friendly mapping."""
        problems = self.problems(thresholds)
        return {
            "go": not problems,
            "status_frames": self.status_frames,
            "enabled": self.enabled,
            "max_command_age_s": self.max_command_age_s,
            "fault": self.fault,
            "final_state": self.final_state,
            "problems": problems,
        }


@dataclass(frozen=True, slots=True)
class CheckReport:
    """The whole check.

    Attributes
    ----------
    window_s : float
        Listened bus time [s].
    signals : tuple of SignalVerdict
    losses : Mapping
        :meth:`hisrig.io.losses.LossAccount.to_dict` of the window's frames.
    bus_load : float
        Bus load (fraction of the bit rate).
    bitrate : float
        Bit rate the load refers to [bit/s].
    actuator : ActuatorAnswer or None
        None when the actuator was not checked.
    thresholds : CheckThresholds
    problems : tuple of str
        Every no-go, each naming its signal or subject.
    """

    window_s: float
    signals: tuple[SignalVerdict, ...]
    losses: Mapping[str, Any]
    bus_load: float
    bitrate: float
    actuator: ActuatorAnswer | None
    thresholds: CheckThresholds = field(default_factory=CheckThresholds)
    problems: tuple[str, ...] = ()

    @property
    def go(self) -> bool:
        """True when every verdict is go."""
        return not self.problems

    @property
    def missed(self) -> int:
        """Alive-counter frames missed over all streams."""
        return sum(int(v) for v in (self.losses.get("alive_counter_missed") or {}).values())

    @property
    def error_frames(self) -> int:
        """Error frames in the window."""
        return int(self.losses.get("error_frames", 0) or 0)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-friendly mapping (the ``--json`` document of ``hisrig check``)."""
        return {
            "go": self.go,
            "window_s": self.window_s,
            "signals": [v.to_dict() for v in self.signals],
            "alive_counters": {
                "missed": self.missed,
                "per_id": dict(self.losses.get("alive_counter_missed") or {}),
                "repeats": dict(self.losses.get("alive_counter_repeats") or {}),
            },
            "error_frames": self.error_frames,
            "bus_load": self.bus_load,
            "bitrate": self.bitrate,
            "losses": dict(self.losses),
            "actuator": None if self.actuator is None else self.actuator.to_dict(self.thresholds),
            "thresholds": dataclasses.asdict(self.thresholds),
            "problems": list(self.problems),
        }


def evaluate_check(
    specs: Sequence[SignalSpec],
    values: Mapping[str, npt.ArrayLike],
    frames: Mapping[str, int],
    window_s: float,
    *,
    losses: Mapping[str, Any],
    bus_load: float,
    bitrate: float,
    actuator: ActuatorAnswer | None,
    thresholds: CheckThresholds | None = None,
) -> CheckReport:
    """Judge everything.

    Parameters
    ----------
    specs : sequence of SignalSpec
        The signals to judge (:func:`signal_specs`).
    values : mapping of str to array
        Per signal name, its samples in the window [unit] (absent names: no samples).
    frames : mapping of str to int
        Per DBC message name, its frames in the window.
    window_s : float
        The listened window [s].
    losses : mapping
        :meth:`hisrig.io.losses.LossAccount.to_dict` of the window's frames.
    bus_load : float
        Fraction of the bit rate the frames took.
    bitrate : float
        [bit/s].
    actuator : ActuatorAnswer or None
    thresholds : CheckThresholds, optional
    """
    th = thresholds or CheckThresholds()
    verdicts = tuple(
        evaluate_signal(s, values.get(s.name, ()), window_s, th, frames=frames.get(s.message, 0)) for s in specs
    )
    problems = [f"{v.spec.name}: {p}" for v in verdicts for p in v.problems]
    missed = losses.get("alive_counter_missed") or {}
    total = sum(int(v) for v in missed.values())
    if total > th.max_missed:
        where = ", ".join(f"{k} {v}" for k, v in sorted(missed.items()))
        problems.append(f"alive counters: {total} frames missed ({where})")
    n_err = int(losses.get("error_frames", 0) or 0)
    if n_err > th.max_error_frames:
        problems.append(f"bus: {n_err} error frames")
    wrong = losses.get("wrong_dlc") or {}
    if wrong:
        where = ", ".join(f"{k} {v}" for k, v in sorted(wrong.items()))
        problems.append(f"bus: frames whose length is not the DBC's ({where}): is this the rig's DBC?")
    if not bus_load <= th.max_bus_load:
        problems.append(f"bus: load {100 * bus_load:.3g} % above {100 * th.max_bus_load:.3g} %")
    if actuator is not None:
        problems += [f"actuator: {p}" for p in actuator.problems(th)]
    return CheckReport(window_s, verdicts, dict(losses), float(bus_load), float(bitrate), actuator, th, tuple(problems))
