"""RateLimiter: the stroke, velocity and acceleration limits hold on every output sample.

The limits are checked with the limiter's own discrete-time definitions (its docstring): from
the initial output ``y0`` at rest, ``v_k = (y_k - y_{k-1}) / dt`` and
``a_k = (v_k - v_{k-1}) / dt`` with ``y_{-1} = y_{-2} = y0``; for every sample ``|y_k| <= stroke``,
``|v_k| <= v_max`` and ``|a_k| <= a_max``.  The references are pathological on purpose: steps and
square waves at (and beyond) the stroke, chirps, random walks with sudden reversals next to the
end stop.  Before the braking-distance fix the output reached 112.5 m/s² against 100 m/s² at the
end stop (and was clamped there 50 um beyond the stroke).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from hisrig.drivers.limits import (
    RateLimiter,
    limit_trajectory,
    max_stoppable_velocity,
    stopping_distance,
)
from hisrig.errors import SetpointError

pytestmark = pytest.mark.timeout(120)

DT = 0.002
REL = 1e-9  # floating-point slack of the checks (relative to each limit)


def run(lim: RateLimiter, ref: npt.ArrayLike) -> npt.NDArray[np.float64]:
    return np.array([lim.step(float(r)) for r in np.asarray(ref, dtype=np.float64)])


def kinematics(y0: float, y: npt.NDArray[np.float64], dt: float) -> tuple[npt.NDArray[np.float64], ...]:
    """Position, velocity and acceleration per sample, by the limiter's discrete definitions."""
    full = np.concatenate([[y0, y0], y])
    v = np.diff(full) / dt
    a = np.diff(v) / dt
    return y, v[1:], a


def assert_within(
    y0: float, y: npt.NDArray[np.float64], dt: float, *, stroke: float, v_max: float, a_max: float
) -> None:
    x, v, a = kinematics(y0, y, dt)
    # rounding of (y_k - 2 y_{k-1} + y_{k-2}) / dt^2 with |y| <= stroke
    a_tol = a_max * REL + 16 * np.spacing(stroke) / dt**2
    v_tol = v_max * REL + 4 * np.spacing(stroke) / dt
    assert np.all(np.abs(x) <= stroke), f"|x| = {np.abs(x).max()!r} > stroke {stroke!r}"
    k = int(np.argmax(np.abs(v)))
    assert abs(v[k]) <= v_max + v_tol, f"|v[{k}]| = {abs(v[k])!r} > v_max {v_max!r}"
    k = int(np.argmax(np.abs(a)))
    assert abs(a[k]) <= a_max + a_tol, f"|a[{k}]| = {abs(a[k])!r} > a_max {a_max!r} at x = {x[k]!r}"


# ----------------------------------------------------------------------- reference strategies


@st.composite
def segment(draw: st.DrawFn, stroke: float) -> npt.NDArray[np.float64]:
    """One piece of a pathological reference, in units of the stroke."""
    kind = draw(st.sampled_from(["step", "square", "chirp", "walk", "reversal", "samples"]))
    n = draw(st.integers(1, 120))
    level = draw(st.sampled_from([1.0, -1.0, 0.999, -0.999, 1.5, -3.0, 0.0]) | st.floats(-2.0, 2.0))
    if kind == "step":
        x = np.full(n, level)
    elif kind == "square":
        period = draw(st.integers(1, 30))
        x = level * np.where((np.arange(n) // period) % 2 == 0, 1.0, -1.0)
    elif kind == "chirp":
        f0, f1 = draw(st.floats(0.0, 0.5)), draw(st.floats(0.0, 0.5))  # cycles per sample
        k = np.arange(n)
        x = level * np.sin(2 * np.pi * (f0 + (f1 - f0) * k / (2 * n)) * k)
    elif kind == "walk":
        seed = draw(st.integers(0, 2**32 - 1))
        x = np.clip(level + np.cumsum(np.random.default_rng(seed).normal(0.0, 0.1, n)), -1.2, 1.2)
    elif kind == "reversal":  # run at the end stop, then turn round at once
        side = 1.0 if level >= 0 else -1.0
        x = np.concatenate([np.full(n, side), np.full(draw(st.integers(1, 40)), -side * abs(level))])
    else:
        x = np.asarray(draw(st.lists(st.floats(-2.0, 2.0), min_size=1, max_size=n)))
    return stroke * x


@st.composite
def scenario(draw: st.DrawFn) -> tuple[float, float, float, float, float, npt.NDArray[np.float64]]:
    stroke = draw(st.sampled_from([0.05, 0.01, 0.002]) | st.floats(1e-3, 0.2))
    v_max = draw(st.sampled_from([0.5, 0.05]) | st.floats(0.01, 2.0))
    a_max = draw(st.sampled_from([100.0, 2.0]) | st.floats(0.5, 500.0))
    dt = draw(st.sampled_from([DT, 0.001, 0.005]))
    y0 = stroke * draw(st.sampled_from([0.0, 1.0, -1.0]) | st.floats(-1.0, 1.0))
    ref = np.concatenate(draw(st.lists(segment(stroke), min_size=1, max_size=8)))
    return stroke, v_max, a_max, dt, y0, ref


# --------------------------------------------------------------------------------- the limits


@settings(max_examples=300, deadline=None)
@given(scenario())
def test_every_sample_within_stroke_velocity_and_acceleration(
    case: tuple[float, float, float, float, float, npt.NDArray[np.float64]],
) -> None:
    stroke, v_max, a_max, dt, y0, ref = case
    lim = RateLimiter(v_max, a_max, dt, y0, stroke=stroke)
    y = run(lim, ref)
    assert_within(y0, y, dt, stroke=stroke, v_max=v_max, a_max=a_max)


@pytest.mark.parametrize("period", [1, 2, 3, 4, 5, 7, 10, 20, 40])
def test_square_wave_at_the_stroke(period: int) -> None:
    # the review case: a full-stroke square wave; the old limiter hit 112.5 m/s^2 at the end stop
    stroke, v_max, a_max = 0.05, 0.5, 100.0
    ref = stroke * np.where((np.arange(3000) // period) % 2 == 0, 1.0, -1.0)
    y = run(RateLimiter(v_max, a_max, DT, 0.0, stroke=stroke), ref)
    assert_within(0.0, y, DT, stroke=stroke, v_max=v_max, a_max=a_max)


def test_random_walks_along_the_end_stop() -> None:
    # the references of the earlier regression test, held to the exact limits now
    rng = np.random.default_rng(1)
    stroke, v_max, a_max = 0.05, 0.5, 100.0
    for _ in range(300):
        sig = rng.choice([0.005, 0.01, 0.02])
        ref = np.clip(stroke * 0.9 + np.cumsum(rng.normal(0, sig, 200)), -1.2 * stroke, 1.2 * stroke)
        lim = RateLimiter(v_max, a_max, DT, stroke * 0.9, stroke=stroke)
        assert_within(stroke * 0.9, run(lim, ref), DT, stroke=stroke, v_max=v_max, a_max=a_max)


# ------------------------------------------------------------- not more conservative than needed


@settings(max_examples=150, deadline=None)
@given(scenario())
def test_a_limited_output_is_followed_exactly(
    case: tuple[float, float, float, float, float, npt.NDArray[np.float64]],
) -> None:
    """Any output of the limiter is itself feasible, so it passes through unchanged."""
    stroke, v_max, a_max, dt, y0, ref = case
    y1 = run(RateLimiter(v_max, a_max, dt, y0, stroke=stroke), ref)
    y2 = run(RateLimiter(v_max, a_max, dt, y0, stroke=stroke), np.concatenate([[y0], y1]))[1:]
    np.testing.assert_allclose(y2, y1, rtol=0, atol=1e-12 * max(1.0, stroke / dt))


def test_full_stroke_step_is_minimum_time_and_lands_on_the_end_stop() -> None:
    stroke, v_max, a_max = 0.05, 0.5, 100.0
    y = run(RateLimiter(v_max, a_max, DT, -stroke, stroke=stroke), np.full(200, stroke))
    _, v, a = kinematics(-stroke, y, DT)
    assert y.max() <= stroke and abs(y[-1] - stroke) < 1e-15
    n_reach = int(np.argmax(y >= stroke - 1e-15)) + 1
    # bang-bang with a cruise: 2 * stroke / v_max + v_max / a_max = 0.205 s = 102.5 cycles
    assert n_reach <= math.ceil((2 * stroke / v_max + v_max / a_max) / DT) + 1
    assert np.abs(v).max() == pytest.approx(v_max)
    assert np.abs(a).max() <= a_max * (1 + REL)


def test_step_settles_on_the_reference_without_overshoot() -> None:
    lim = RateLimiter(0.05, 1.0, DT, 0.0, stroke=0.05)
    y = run(lim, np.full(3000, 0.01))
    assert abs(y[-1] - 0.01) < 1e-15 and lim.at_rest
    assert y.max() <= 0.01 + 1e-15  # exact discrete braking: no overshoot at all


def test_feasible_trajectory_up_to_the_stroke_is_followed_exactly() -> None:
    # a sine of full-stroke amplitude within the rate limits: the braking rule must not bite
    stroke, v_max, a_max = 0.05, 0.5, 100.0
    w = 0.99 * min(v_max / stroke, math.sqrt(a_max / stroke))  # 0.495 m/s at most
    t = np.arange(3000) * DT
    ref = -stroke * np.cos(w * t)  # from rest at -stroke to +stroke and back, several times
    lim = RateLimiter(v_max, a_max, DT, -stroke, stroke=stroke)
    y = run(lim, ref)
    assert lim.stroke_limited == 0 and lim.velocity_limited == 0 and lim.acceleration_limited == 0
    np.testing.assert_allclose(y, ref, rtol=0, atol=1e-12)


# ----------------------------------------------------------------- discrete braking distance


@given(v=st.floats(0.0, 5.0), a_max=st.floats(0.1, 1000.0), dt=st.sampled_from([DT, 0.001, 0.01]))
def test_stopping_distance_is_the_discrete_sum(v: float, a_max: float, dt: float) -> None:
    assume(v / (a_max * dt) < 5000)
    # this cycle at v, then one step of a_max * dt less per cycle until stopped
    total, vk = 0.0, v
    while vk > 0:
        total += vk * dt
        vk -= a_max * dt
    assert stopping_distance(v, a_max, dt) == pytest.approx(total, rel=1e-9, abs=1e-15)
    assert stopping_distance(-v, a_max, dt) == stopping_distance(v, a_max, dt)
    # and it is not the continuous v^2 / 2a (the discrete sum is longer by about v dt / 2)
    if v > 10 * a_max * dt:
        assert stopping_distance(v, a_max, dt) > v * v / (2 * a_max) + 0.4 * v * dt


@given(room=st.floats(0.0, 1.0), a_max=st.floats(0.1, 1000.0), dt=st.sampled_from([DT, 0.001, 0.01]))
def test_max_stoppable_velocity_inverts_the_stopping_distance(room: float, a_max: float, dt: float) -> None:
    v = max_stoppable_velocity(room, a_max, dt)
    assert v >= 0.0
    assert stopping_distance(v, a_max, dt) <= room * (1 + 1e-12) + 1e-18
    assert stopping_distance(v * (1 + 1e-9) + 1e-12, a_max, dt) > room  # the largest such speed
    assert max_stoppable_velocity(room, a_max, dt, cap=0.1) == min(v, 0.1)


@example(room=math.inf)
@given(room=st.floats(-1.0, 0.0) | st.just(math.inf))
def test_max_stoppable_velocity_edges(room: float) -> None:
    if room <= 0:
        assert max_stoppable_velocity(room, 100.0, DT) == 0.0
    else:
        assert max_stoppable_velocity(room, 100.0, DT) == math.inf
        assert max_stoppable_velocity(room, 100.0, DT, cap=2.0) == 2.0


# ------------------------------------------------------------------------- NaN, inf, bad input


@settings(max_examples=100, deadline=None)
@given(
    scenario(),
    st.lists(st.tuples(st.integers(0, 10_000), st.sampled_from([math.nan, math.inf, -math.inf])), max_size=5),
)
def test_non_finite_reference_raises_and_the_output_holds_its_course(
    case: tuple[float, float, float, float, float, npt.NDArray[np.float64]],
    bad: list[tuple[int, float]],
) -> None:
    """A NaN/inf sample raises SetpointError and leaves the state as it was (documented)."""
    stroke, v_max, a_max, dt, y0, finite = case
    ref: list[float] = [float(x) for x in finite]
    for pos, value in bad:
        ref.insert(pos % (len(ref) + 1), value)
    lim = RateLimiter(v_max, a_max, dt, y0, stroke=stroke)
    out: list[float] = []
    for r in ref:
        if math.isfinite(r):
            out.append(lim.step(r))
            continue
        before = (lim.y, lim.v)
        with pytest.raises(SetpointError, match="not finite"):
            lim.step(r)
        assert (lim.y, lim.v) == before
    y = np.asarray(out)
    assert np.all(np.isfinite(y))
    assert_within(y0, y, dt, stroke=stroke, v_max=v_max, a_max=a_max)


def test_huge_references_saturate_at_the_end_stop() -> None:
    lim = RateLimiter(0.5, 100.0, DT, 0.0, stroke=0.05)
    y = run(lim, [1e308, -1e308, 1e308] * 50 + [1e300] * 200)
    assert np.all(np.isfinite(y))
    assert_within(0.0, y, DT, stroke=0.05, v_max=0.5, a_max=100.0)
    assert y[-1] == pytest.approx(0.05, abs=1e-15)


def test_bad_parameters_are_rejected() -> None:
    with pytest.raises(ValueError, match="stroke"):
        RateLimiter(0.5, 100.0, DT, 0.0, stroke=-1.0)
    with pytest.raises(ValueError, match="y0"):
        RateLimiter(0.5, 100.0, DT, 0.06, stroke=0.05)
    with pytest.raises(ValueError, match="y0"):
        RateLimiter(0.5, 100.0, DT, math.nan)
    lim = RateLimiter(0.5, 100.0, DT, 0.0, stroke=0.05)
    with pytest.raises(ValueError, match="y0"):
        lim.reset(0.07)
    with pytest.raises(ValueError, match="a_brake"):
        lim.set_limits(0.1, 5.0, a_brake=-1.0)


def test_limit_trajectory_takes_the_stroke() -> None:
    ref = 0.05 * np.where((np.arange(500) // 3) % 2 == 0, 1.0, -1.0)
    y, _, na = limit_trajectory(ref, DT, v_max=0.5, a_max=100.0, y0=0.0, stroke=0.05)
    assert_within(0.0, y, DT, stroke=0.05, v_max=0.5, a_max=100.0)
    assert na > 0


# ------------------------------------------------------------------- the ramp to the hold position


@settings(max_examples=200, deadline=None)
@given(scenario(), st.integers(0, 400), st.floats(-1.0, 1.0))
def test_the_safe_ramp_stays_within_the_limits(
    case: tuple[float, float, float, float, float, npt.NDArray[np.float64]],
    n_before: int,
    hold_frac: float,
) -> None:
    """Going safe mid-motion (as the commander does): gentle limits, hard braking only if needed.

    All samples stay within the full limits; once the output is slower than the safe velocity
    and could stop before the end stop at the safe acceleration, the gentle limits hold; it
    comes to rest at the hold position.
    """
    stroke, v_max, a_max, dt, y0, ref = case
    v_safe, a_safe = 0.1 * v_max, 0.05 * a_max
    hold = hold_frac * stroke
    lim = RateLimiter(v_max, a_max, dt, y0, stroke=stroke)
    y_run = run(lim, ref[:n_before])
    lim.set_limits(v_safe, a_safe, a_brake=a_max)
    n_ramp = int(4 * (2 * stroke / v_safe + v_max / a_safe + v_safe / a_safe + v_max / a_max) / dt) + 10
    y_ramp = []
    for _ in range(n_ramp):
        y_ramp.append(lim.step(hold))
        if lim.at_rest and abs(lim.y - hold) < 1e-12:
            break
    assert lim.at_rest and abs(lim.y - hold) < 1e-12, "the ramp did not reach the hold position"
    y = np.concatenate([y_run, y_ramp])
    assert_within(y0, y, dt, stroke=stroke, v_max=v_max, a_max=a_max)
    _, v, a = kinematics(y0, y, dt)
    n = len(y_run)
    gentle = [
        k
        for k in range(n, len(y))
        if abs(v[k]) <= v_safe * (1 + REL)
        and stroke - math.copysign(1.0, v[k]) * y[k] >= stopping_distance(v[k], a_safe, dt) - abs(v[k]) * dt
    ]
    if gentle:
        k0 = gentle[0]
        a_tol = a_safe * REL + 16 * np.spacing(stroke) / dt**2
        assert np.abs(a[k0 + 1 :]).max(initial=0.0) <= a_safe + a_tol
        assert np.abs(v[k0:]).max() <= v_safe * (1 + REL) + 4 * np.spacing(stroke) / dt
