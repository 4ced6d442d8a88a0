"""The wall-clock heartbeat's deadline scheduler, in virtual time.

What a wall-clock test cannot check on a loaded machine (it asserted the mean send interval
within 50 % and failed when the machine was busy) is checked here exactly, with the scheduler
driven by simulated wake-up latencies: every frame within half a period of its cycle, no burst
of stale frames after a stall, the stall counted as overruns, sends + overruns accounting for
every elapsed cycle, no drift off the cycle grid.
"""

from __future__ import annotations

import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hisrig.drivers.actuators import heartbeat_schedule

PERIOD = 0.002

# wake-up latency after each sleep, in periods: mostly small, now and then a long stall
latencies = st.lists(
    st.one_of(st.floats(0.0, 0.3), st.floats(0.0, 1.5), st.floats(0.0, 40.0), st.just(1.0), st.just(2.0)),
    min_size=1,
    max_size=400,
)


def simulate(lat: list[float], period: float = PERIOD, t0: float = 100.0) -> tuple[list[float], list[float], int]:
    """Run the scheduler as the heartbeat does: the send times, their cycles' deadlines, overruns."""
    now, deadline = t0, t0
    sends: list[float] = []
    served: list[float] = []
    overruns = 0
    for late in lat:
        now += max(0.0, deadline - now) + late * period  # sleep, wake up late by `late` periods
        skipped, next_deadline = heartbeat_schedule(deadline, now, period)
        served.append(deadline + skipped * period)
        sends.append(now)  # the frame goes out at once
        overruns += skipped
        deadline = next_deadline
    return sends, served, overruns


@settings(max_examples=300, deadline=None)
@given(latencies)
def test_frames_stay_on_the_cycle_grid_and_every_cycle_is_accounted(lat: list[float]) -> None:
    sends, deadlines, overruns = simulate(lat)
    t0, eps = 100.0, 1e-9 * PERIOD
    for k, (t, d) in enumerate(zip(sends, deadlines, strict=True)):
        assert abs(t - d) <= 0.5 * PERIOD + eps, f"frame {k} sent {t - d:.3g} s off its cycle"
    for a, b in itertools.pairwise(deadlines):
        n = (b - a) / PERIOD
        assert n >= 1 - 1e-9 and abs(n - round(n)) < 1e-6  # whole periods, at least one apart
    # no burst of stale frames after a stall
    for a, b in itertools.pairwise(sends):
        assert b - a >= 0.5 * PERIOD - eps
    # every elapsed cycle is either sent or counted as an overrun
    cycles = round((deadlines[-1] - t0) / PERIOD) + 1
    assert len(sends) + overruns == cycles


def test_on_time_wakeups_give_one_frame_per_period() -> None:
    sends, _, overruns = simulate([0.0] * 1000)
    assert overruns == 0
    assert sends == pytest.approx([100.0 + k * PERIOD for k in range(1000)], abs=1e-9)


def test_a_stall_is_counted_and_not_caught_up_in_a_burst() -> None:
    lat = [0.0] * 10 + [7.3] + [0.0] * 10  # the thread stalls for 7.3 periods once
    sends, _deadlines, overruns = simulate(lat)
    assert overruns == 7  # the cycles due 7..1 periods before it woke up are skipped
    gaps = [b - a for a, b in itertools.pairwise(sends)]
    assert min(gaps) == pytest.approx(0.7 * PERIOD)  # the next frame waits for its own slot
    assert max(gaps) == pytest.approx(8.3 * PERIOD)
    # back on the original grid afterwards: no drift from the latency
    assert sends[-1] == pytest.approx(100.0 + (len(sends) + overruns - 1) * PERIOD, abs=1e-9)


def simulate_catch_up(lat: list[float], catch_up: int, period: float = PERIOD, t0: float = 100.0) -> tuple[list[list[float]], int]:
    """The scheduler with ``catch_up``: per wake-up, the deadlines of the cycles sent; overruns."""
    now, deadline = t0, t0
    bursts: list[list[float]] = []
    overruns = 0
    for late in lat:
        now += max(0.0, deadline - now) + late * period
        skipped, next_deadline = heartbeat_schedule(deadline, now, period, catch_up=catch_up)
        n = round((next_deadline - deadline) / period) - skipped
        bursts.append([next_deadline - k * period for k in range(n, 0, -1)])
        overruns += skipped
        deadline = next_deadline
    return bursts, overruns


@settings(max_examples=150, deadline=None)
@given(latencies, st.integers(1, 12))
def test_catch_up_sends_the_newest_missed_cycles_each_once(lat: list[float], catch_up: int) -> None:
    bursts, overruns = simulate_catch_up(lat, catch_up)
    sent = [d for b in bursts for d in b]
    assert all(1 <= len(b) <= catch_up for b in bursts)
    # each cycle of the grid at most once, in order, and every elapsed cycle sent or counted
    steps = [(b - a) / PERIOD for a, b in itertools.pairwise(sent)]
    assert all(s > 1 - 1e-6 and abs(s - round(s)) < 1e-6 for s in steps)
    assert len(sent) + overruns == round((sent[-1] - 100.0) / PERIOD) + 1
    if catch_up == 1:  # one frame per wake-up, as without catch-up
        assert all(len(b) == 1 for b in bursts)


def test_a_short_stall_is_caught_up_so_the_receiver_counts_every_cycle() -> None:
    bursts, overruns = simulate_catch_up([0.0] * 10 + [5.2] + [0.0] * 10, catch_up=8)
    assert overruns == 0 and max(len(b) for b in bursts) == 6  # the 5 missed cycles and the due one
    bursts, overruns = simulate_catch_up([0.0] * 10 + [20.0] + [0.0] * 10, catch_up=8)
    assert overruns == 13 and max(len(b) for b in bursts) == 8  # a long stall: only the newest 8


def test_catch_up_must_be_positive() -> None:
    with pytest.raises(ValueError, match="catch_up"):
        heartbeat_schedule(0.0, 0.0, PERIOD, catch_up=0)
