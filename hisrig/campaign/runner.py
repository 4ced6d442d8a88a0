"""Run a campaign plan: one MCAP recording per test and a resumable campaign index (JSON).

Layout of a campaign folder::

    DIR/campaign.json                                   the index (written atomically)
    DIR/YYYYMMDD-HHMM_<test>_<rig-config>.mcap          one finished recording per test
    DIR/YYYYMMDD-HHMM_<test>_<rig-config>.partial.mcap  a test being recorded (or broken)

A test is recorded to its ``.partial.mcap`` name and renamed when its session has ended
normally, so a finished name always holds a finished file.  On a re-run with the same plan and
seed, a test whose index entry is ``complete`` and whose file opens, is undamaged and holds the
recorded number of frames is kept and skipped; anything else (``running``, ``failed``,
``aborted``, a missing or damaged file) is recorded again.  An abort (Ctrl-C, SIGTERM, an
exception) unwinds every :class:`~hisrig.drivers.session.RecordingSession`, whose actuator
commander sends the safe state before the bus is shut down; finished files are never touched.

On the simulated rig each test gets its own ``hisrig_sim`` bus built from the test's rig (the
conditions applied as rig overrides), a seed ``seed + test index`` and simulated timestamps
starting at the campaign start time plus the planned offset of the test, so a campaign is
reproducible and tests may run in parallel worker processes.  On a real rig one bus is shared,
tests run in order and :func:`run_campaign` asks ``confirm(test)`` before each one.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import multiprocessing
import os
import queue
import signal
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal, cast

from hisrig.campaign.index import INDEX_NAME, CampaignError, CampaignIndex
from hisrig.campaign.plan import CampaignPlan, TestSpec

__all__ = [
    "INDEX_NAME",
    "CampaignError",
    "CampaignIndex",
    "CampaignResult",
    "recording_name",
    "run_campaign",
    "verify_recording",
]

log = logging.getLogger(__name__)

ProgressCallback = Callable[[str, float, float], None]
"""``progress(test_name, elapsed_s, total_s)`` while a test records."""


# ----------------------------------------------------------------------------- naming


def recording_name(test: TestSpec, start_epoch_s: float) -> str:
    """``YYYYMMDD-HHMM_<test>_<rig-config>.mcap`` (recordings/README.md), UTC."""
    stamp = datetime.fromtimestamp(start_epoch_s, UTC).strftime("%Y%m%d-%H%M")
    return f"{stamp}_{test.name}_{test.config_label}.mcap"


def partial_name(final: str) -> str:
    """The in-progress name of a recording."""
    return final[: -len(".mcap")] + ".partial.mcap"


def test_offsets(plan: CampaignPlan, gap_s: float = 60.0) -> dict[str, float]:
    """Planned start of every test relative to the campaign start [s] (tests back to back + gap)."""
    out: dict[str, float] = {}
    t = 0.0
    for test in plan.tests:
        out[test.name] = t
        t += math.ceil(test.planned_duration_s) + gap_s
    return out




def verify_recording(path: Path, *, expected_frames: int | None = None) -> str | None:
    """Why ``path`` is not a finished, readable recording (None when it is).

    Checks that the file opens, that the reader reports no damage or truncation, and (when given)
    that it holds ``expected_frames`` CAN frames.
    """
    if not path.is_file():
        return f"{path.name}: missing"
    try:
        import warnings

        from hisrig.io import open_recording

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with open_recording(path) as rec:
                n = len(rec.frames)
                damage = rec.losses.get("file_damage", {})
    except Exception as err:  # noqa: BLE001 - a damaged file may raise anything the reader raises
        return f"{path.name}: unreadable ({type(err).__name__}: {err})"
    if damage.get("truncated") or not damage.get("complete", True) or damage.get("lost_chunks"):
        return f"{path.name}: damaged ({damage})"
    if n == 0:
        return f"{path.name}: holds no frames"
    if expected_frames is not None and n != expected_frames:
        return f"{path.name}: holds {n} frames, the index recorded {expected_frames}"
    return None


# ----------------------------------------------------------------------------- one test


def build_program(spec: Mapping[str, Any], *, simulated: bool, limits: Any = None) -> Any:
    """The drivers' :class:`~hisrig.drivers.programs.Program` of a test (as ``hisrig record``).

    Parameters
    ----------
    spec : Mapping
        :meth:`TestSpec.to_dict` (``kind``, ``options``) plus ``seed`` for random programs.
    simulated : bool
        Free decays default to a body pulse on the simulated rig and to a pad step on hardware.
    limits : ActuatorLimits, optional
        For the ``step`` free decay.
    """
    from hisrig.drivers.programs import (
        free_decay_program,
        idle_program,
        multisine_program,
        random_program,
        sine_program,
        stepped_sine_program,
        sweep_program,
    )

    kind = spec["kind"]
    o = spec["options"]
    settle = float(o["settle"])
    if kind == "sine":
        return sine_program(o["amplitude"], o["frequency"], o["duration"], ramp_s=o["ramp"], settle_s=settle)
    if kind == "stepped-sine":
        dwell = o["duration"] / max(1, o["steps"])
        return stepped_sine_program(
            o["amplitude"], o["f_start"], o["f_end"], n_steps=o["steps"], dwell_s=dwell,
            ramp_s=min(o["ramp"], dwell / 4), settle_s=settle,
        )
    if kind == "sweep":
        return sweep_program(
            o["amplitude"], o["f_start"], o["f_end"], o["duration"], method=o["sweep"], ramp_s=o["ramp"],
            settle_s=settle,
        )
    if kind == "random":
        seed = int(o.get("seed", spec.get("seed", 0)))
        return random_program(
            o["amplitude"], o["f_start"], o["f_end"], o["duration"], seed=seed, ramp_s=o["ramp"], settle_s=settle
        )
    if kind == "multisine":
        return multisine_program(
            o["amplitude"], o["f_start"], o["f_end"], period_s=o["period"], periods=o["periods"],
            realisations=o["realisations"], transient_periods=o["transient_periods"],
            seed=int(o.get("seed", spec.get("seed", 0))), ramp_s=o["ramp"], settle_s=settle)
    if kind == "idle":
        return idle_program(o["duration"])
    method = cast(Literal["pulse", "release", "step"], o.get("decay") or ("pulse" if simulated else "step"))
    return free_decay_program(
        o["duration"], method=method, amplitude_m=o["amplitude"], force_n=o["force"], pulse_s=o["pulse"],
        roll_arm_m=o["roll_arm"], limits=limits, settle_s=settle,
    )


def default_limits(rig: Any) -> Any:
    """Actuator limits of ``hisrig record`` (stroke from the servo config)."""
    from hisrig.drivers.limits import ActuatorLimits
    from hisrig.drivers.servo import ServoConfig

    return ActuatorLimits(
        stroke_m=ServoConfig.from_mapping(rig.simulator).stroke_m, max_velocity_m_s=0.5, max_acceleration_m_s2=100.0
    )


_PROGRESS_QUEUE: Any = None


def _init_worker(q: Any) -> None:
    global _PROGRESS_QUEUE
    _PROGRESS_QUEUE = q
    q.cancel_join_thread()  # never block the worker's exit on undelivered progress messages
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides; it SIGTERMs workers on abort


def record_test(job: Mapping[str, Any], *, bus: Any = None, progress: ProgressCallback | None = None) -> dict[str, Any]:
    """Record one test to ``job["partial"]`` and rename it to ``job["final"]``.

    Parameters
    ----------
    job : Mapping
        ``rig`` (path or name), ``overrides`` (dotted key -> value), ``spec``, ``seed``,
        ``simulated``, ``start_time`` (simulated epoch [s]), ``partial``, ``final`` (paths),
        ``metadata`` (str -> str).
    bus : can.BusABC, optional
        The real rig's bus (not shut down here); a ``hisrig_sim`` bus is opened when None.
    progress : callable, optional
        ``progress(test_name, elapsed_s, total_s)``.

    Returns
    -------
    dict
        The session summary (:meth:`SessionSummary.to_dict`) plus ``wall_s``.
    """
    import can

    from hisrig.drivers.programs import check_program
    from hisrig.drivers.session import RecordingSession
    from hisrig.model.params import load_rig

    t_wall = time.perf_counter()
    rig = load_rig(job["rig"], dict(job["overrides"]))
    limits = default_limits(rig)
    spec = dict(job["spec"], seed=job["seed"])
    program = build_program(spec, simulated=job["simulated"], limits=limits)
    check_program(program, limits)
    name = spec["name"]
    q = _PROGRESS_QUEUE

    def _progress(elapsed: float, total: float) -> None:
        if progress is not None:
            progress(name, elapsed, total)
        if q is not None:
            with contextlib.suppress(Exception):
                q.put_nowait((name, elapsed, total))

    import hashlib

    from hisrig.model.params import resolve_dbc_path

    metadata = dict(job["metadata"])
    metadata["dbc_sha256"] = hashlib.sha256(resolve_dbc_path(rig).read_bytes()).hexdigest()
    partial, final = Path(job["partial"]), Path(job["final"])
    partial.unlink(missing_ok=True)
    own_bus = bus is None
    if own_bus:
        bus = can.Bus(
            interface="hisrig_sim", channel="rig0", rig=rig, seed=int(job["seed"]),
            start_time=float(job["start_time"]),
        )
    session = RecordingSession(
        bus,
        partial,
        rig=rig,
        clock="bus" if job["simulated"] else "wall",
        test=program.kind,
        parameters=dict(program.parameters),
        metadata=metadata,
        limits=limits,
    )
    try:
        with session:
            session.run_program(program, progress=_progress, tail_s=float(spec["options"].get("tail", 0.0)))
    except BaseException:
        # an abort may interrupt the session's own unwinding (a signal while it waits for the
        # writer thread): finish the partial file so that what was recorded stays readable
        writer = session.writer
        if writer is not None:
            with contextlib.suppress(Exception):
                writer.stop()
        raise
    finally:
        if own_bus:
            bus.shutdown()
    summary = session.summary
    assert summary is not None
    doc = summary.to_dict()
    os.replace(partial, final)
    doc["out"] = str(final)
    doc["files"] = [str(final)]
    doc["wall_s"] = time.perf_counter() - t_wall
    return doc


def _record_job(job: Mapping[str, Any]) -> dict[str, Any]:
    """Worker entry point (picklable)."""
    return record_test(job)


# ----------------------------------------------------------------------------- the campaign


@dataclass(frozen=True, slots=True)
class CampaignResult:
    """What :func:`run_campaign` did.

    Attributes
    ----------
    out_dir : Path
    index : Path
    recorded : tuple of str
        Tests recorded in this run, in the plan's order (parallel tests finish in any order).
    skipped : tuple of str
        Finished tests kept from an earlier run.
    wall_s : float
        Wall time of the run [s].
    """

    out_dir: Path
    index: Path
    recorded: tuple[str, ...]
    skipped: tuple[str, ...]
    wall_s: float


@contextlib.contextmanager
def _sigterm_raises() -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def _handler(signum: int, frame: Any) -> None:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        raise SystemExit(128 + signum)

    prev = signal.signal(signal.SIGTERM, _handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, prev)


def _metadata(plan: CampaignPlan, test: TestSpec, simulated: bool) -> dict[str, str]:
    return {
        "campaign": plan.name,
        "campaign_plan_digest": plan.digest,
        "campaign_test": test.name,
        "campaign_test_index": str(test.index),
        "test_description": test.description,
        "conditions": json.dumps(test.to_dict()["conditions"], sort_keys=True),
        "rig_overrides": json.dumps(test.to_dict()["overrides"], sort_keys=True),
        "rig_config": test.config_label,
        "mass_configuration_name": str(test.conditions.get("mass", "default")),
        "calibration": "simulated (ideal sensors of the rig's [simulator] table)" if simulated else "as installed",
        "simulated": "true" if simulated else "false",
    }


def run_campaign(
    plan: CampaignPlan,
    out_dir: str | Path,
    *,
    simulated: bool,
    bus: Any = None,
    seed: int = 0,
    jobs: int = 1,
    start_time: float | None = None,
    confirm: Callable[[TestSpec], bool] | None = None,
    progress: ProgressCallback | None = None,
    on_test_done: Callable[[str, str], None] | None = None,
) -> CampaignResult:
    """Run (or resume) a campaign in ``out_dir``.

    Parameters
    ----------
    plan : CampaignPlan
    out_dir : path
        Campaign folder (created); an existing index of the same plan and seed is resumed.
    simulated : bool
        Simulated rig (a ``hisrig_sim`` bus per test) or the real rig (``bus``).
    bus : can.BusABC, optional
        The real rig's bus (required when not simulated).
    seed : int
        Campaign seed: test ``i`` uses ``seed + i`` (simulator noise, random programs).
    jobs : int
        Worker processes (simulated rig only; 1 runs in this process).
    start_time : float, optional
        Campaign start [s since the epoch, UTC]: file-name time stamps and, on the simulated rig,
        the simulated clock.  Default: now (kept from the index when resuming).
    confirm : callable, optional
        ``confirm(test) -> bool`` before each test (operator sets the conditions); False aborts.
    progress : callable, optional
        ``progress(test_name, elapsed_s, total_s)`` while tests record.
    on_test_done : callable, optional
        ``on_test_done(test_name, status)`` after each test (``complete``, ``skipped``, ``failed``).

    Returns
    -------
    CampaignResult

    Raises
    ------
    CampaignError
        The folder holds another plan's (or another seed's) campaign, or a test failed.
    """
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if not simulated and bus is None:
        raise ValueError("a real-rig campaign needs bus=")
    if jobs < 1:
        raise ValueError(f"{jobs=} must be >= 1")
    if not simulated:
        jobs = 1
    index = CampaignIndex.load(out)
    if index is not None:
        old = index.doc
        if old["plan"]["digest"] != plan.digest:
            raise CampaignError(
                f"{out} holds the campaign of another plan ({old['plan']['name']!r}, digest "
                f"{old['plan']['digest'][:12]}); use a new --out folder"
            )
        if int(old["seed"]) != int(seed) or bool(old["simulated"]) != bool(simulated):
            raise CampaignError(
                f"{out} was recorded with seed={old['seed']} simulated={old['simulated']}; "
                f"resume with the same --seed and bus, or use a new --out folder"
            )
        if start_time is not None and abs(float(old["start_time"]) - float(start_time)) > 1e-6:
            log.warning("resuming: keeping the campaign start time of the index, not %s", start_time)
    else:
        if start_time is None:
            start_time = time.time()
        index = CampaignIndex.create(out, plan, simulated=simulated, seed=seed, start_time=start_time)
        index.save()
    campaign_start = float(index.doc["start_time"])
    offsets = test_offsets(plan)
    # what is already done
    skipped: list[str] = []
    todo: list[TestSpec] = []
    for test in plan.tests:
        e = index.entry(test.name)
        if e["status"] == "complete" and e.get("file"):
            expected = (e.get("summary") or {}).get("frames")
            why = verify_recording(out / e["file"], expected_frames=expected)
            if why is None:
                skipped.append(test.name)
                if on_test_done is not None:
                    on_test_done(test.name, "skipped")
                continue
            log.warning("test %s is redone: %s", test.name, why)
        todo.append(test)
    # remove leftovers of broken attempts (never a complete test's file)
    keep = {index.entry(n)["file"] for n in skipped}
    for test in todo:
        tail = f"_{test.name}_{test.config_label}"
        for p in out.glob("*.mcap"):
            if p.name in keep or not (p.name.endswith(tail + ".mcap") or p.name.endswith(tail + ".partial.mcap")):
                continue
            log.info("removing %s (an unfinished attempt)", p.name)
            p.unlink(missing_ok=True)

    def job_of(test: TestSpec) -> dict[str, Any]:
        if simulated:
            t_start = campaign_start + offsets[test.name]
        else:
            t_start = time.time()
        final = recording_name(test, t_start)
        return {
            "rig": plan.rig_name,
            "overrides": dict(test.overrides),
            "spec": test.to_dict(),
            "seed": int(seed) + test.index,
            "simulated": simulated,
            "start_time": t_start,
            "partial": str(out / partial_name(final)),
            "final": str(out / final),
            "metadata": _metadata(plan, test, simulated),
        }

    recorded: list[str] = []

    def started(test: TestSpec, job: Mapping[str, Any]) -> None:
        index.update(
            test.name, status="running", file=None, started=datetime.now(UTC).isoformat(), finished=None,
            error=None, summary=None, partial=Path(job["partial"]).name,
        )

    def finished(test: TestSpec, summary: Mapping[str, Any]) -> None:
        index.update(
            test.name, status="complete", file=Path(summary["out"]).name, finished=datetime.now(UTC).isoformat(),
            summary={k: v for k, v in summary.items() if k not in ("stream", "writer")}, partial=None,
        )
        recorded.append(test.name)
        if on_test_done is not None:
            on_test_done(test.name, "complete")

    def failed(test: TestSpec, err: BaseException, status: str = "failed") -> None:
        index.update(test.name, status=status, error=f"{type(err).__name__}: {err}",
                     finished=datetime.now(UTC).isoformat())
        if on_test_done is not None:
            on_test_done(test.name, status)

    with _sigterm_raises():
        if jobs == 1 or len(todo) <= 1:
            for test in todo:
                if confirm is not None and not confirm(test):
                    raise CampaignError(f"stopped by the operator before test {test.name!r}")
                job = job_of(test)
                started(test, job)
                try:
                    summary = record_test(job, bus=None if simulated else bus, progress=progress)
                except BaseException as err:
                    failed(test, err, "aborted" if isinstance(err, KeyboardInterrupt | SystemExit) else "failed")
                    raise
                finished(test, summary)
        else:
            _run_parallel(todo, job_of, jobs, started, finished, failed, progress)
    done = set(recorded)  # parallel workers finish in any order: report the plan's order
    in_order = tuple(t.name for t in todo if t.name in done)
    return CampaignResult(out, index.path, in_order, tuple(skipped), time.perf_counter() - t0)


def _run_parallel(
    todo: list[TestSpec],
    job_of: Callable[[TestSpec], dict[str, Any]],
    jobs: int,
    started: Callable[[TestSpec, Mapping[str, Any]], None],
    finished: Callable[[TestSpec, Mapping[str, Any]], None],
    failed: Callable[..., None],
    progress: ProgressCallback | None,
) -> None:
    ctx = multiprocessing.get_context("spawn")
    q = ctx.Queue()
    stop = threading.Event()

    def drain() -> None:
        while not stop.is_set():
            try:
                item = q.get(timeout=0.1)
            except queue.Empty:
                continue
            except (EOFError, OSError):
                return
            if progress is not None:
                try:
                    progress(*item)
                except Exception:  # a broken progress display must not stop the drain
                    log.exception("progress callback failed")

    reader = threading.Thread(target=drain, name="campaign-progress", daemon=True)
    reader.start()
    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=_init_worker, initargs=(q,))
    pending: dict[Future[dict[str, Any]], TestSpec] = {}
    queue_tests = list(todo)
    error: BaseException | None = None
    try:
        while queue_tests or pending:
            while queue_tests and len(pending) < jobs:
                test = queue_tests.pop(0)
                job = job_of(test)
                started(test, job)
                pending[pool.submit(_record_job, job)] = test
            done, _ = wait(list(pending), return_when=FIRST_COMPLETED)
            for fut in done:
                test = pending.pop(fut)
                try:
                    summary = fut.result()
                except Exception as err:  # noqa: BLE001 - recorded in the index, then raised below
                    failed(test, err)
                    error = error or err
                    queue_tests.clear()
                    continue
                finished(test, summary)
        if error is not None:
            raise CampaignError(f"a test failed: {type(error).__name__}: {error}") from error
    except (KeyboardInterrupt, SystemExit) as err:
        # stop the workers: SIGTERM unwinds their sessions (actuator safe, files finished)
        for child in multiprocessing.active_children():
            with contextlib.suppress(OSError):
                os.kill(child.pid or 0, signal.SIGTERM) if child.pid else None
        for test in pending.values():
            failed(test, err, "aborted")
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        stop.set()
        reader.join(timeout=1.0)
        q.close()
