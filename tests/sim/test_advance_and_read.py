"""``RigSimulator.advance_and_read`` is ``advance`` then ``read_sensor_array``, bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hisrig.model.params import load_rig
from hisrig.sim import SENSOR_SIGNALS, RigSimulator
from hisrig.sim import _kernel as K

N_CH = len(SENSOR_SIGNALS)


@pytest.fixture(scope="module")
def rig():
    return load_rig("uts-half-car")


def _drive(sim: RigSimulator, k: int) -> float:
    """The same commands for both paths at tick ``k``; returns the tick's ``t_end`` [s]."""
    t = k * 1e-3
    if k == 40:
        sim.apply_body_force(3000.0, 0.03, roll_arm_m=0.2)
    if k == 300:
        # lifts a tyre off (the bushing variant gets less: 40 kN drives it unstable)
        sim.apply_body_force(40000.0 if sim.rig.bushing.rigid else 8000.0, 0.05, roll_arm_m=-0.3)
    if k % 500 == 120:
        sim.set_actuator_enabled(False)
    if k % 500 == 170:
        sim.set_actuator_enabled(True)
    if 200 <= k < 260:
        sim.set_pad_target(left=0.08)  # beyond the stroke: clipped, fault stroke_limit
    elif 600 <= k < 950:
        sim.set_pad_target(left=-0.06)  # clipped too, and the pad runs into its end stop
    else:
        sim.set_pad_target(left=0.004 * math.sin(2.0 * math.pi * 7.0 * t))
    if sim.config.right_pad_driven and k % 3 == 0:
        sim.set_pad_target(right=0.001 * math.cos(2.0 * math.pi * 5.0 * t))
    if k % 17 == 0:
        return t - 0.5e-3  # between samples
    if k % 23 == 0:
        return (k - 1) * 1e-3  # the previous tick again: nothing to integrate
    return t


@pytest.mark.parametrize(
    "values",
    [
        {},
        {
            "simulator.anti_alias_cutoff": 200.0,
            "simulator.right_pad_driven": True,
            "simulator.sensor_offsets": {"actuator_setpoint": 0.001, "road_left": 1e-4},
        },
        {"bushing.stiffness": 3e5, "bushing.damping": 500.0, "simulator.valve_law": "linear"},
        {"hydraulics.accumulator.position": 0.0},  # accumulator valves beside the port valves: coupled groups
    ],
    ids=["default", "filtered-right-pad", "bushing", "coupled-valves"],
)
def test_advance_and_read_equals_advance_then_read_sensor_array(rig, values):
    """Same samples, state, faults and noise stream over more than one noise block (4096 rows)."""
    rig = rig.with_values(values) if values else rig
    one, two = RigSimulator(rig, seed=5), RigSimulator(rig, seed=5)
    if "hydraulics.accumulator.position" in values:
        assert np.diff(one.network.valve_group_start).max() == 2  # the kernel's general group Newton
    out1, out2 = np.empty(N_CH), np.empty(N_CH)
    n_ticks = K.NOISE_ROWS + 300
    faults: set[str] = set()
    for k in range(1, n_ticks + 1):
        t_end = _drive(one, k)
        assert _drive(two, k) == t_end
        one.advance_and_read(t_end, out1)
        two.advance(t_end)
        two.read_sensor_array(out2)
        assert np.isfinite(out1).all() and np.array_equal(out1, out2), k
        assert one.t == two.t and one.fault == two.fault, k
        if one.fault:
            faults.add(one.fault)
        if k % 250 == 0:
            assert one.truth() == two.truth(), k
            assert one.read_sensor_values() == two.read_sensor_values(), k  # the shared noise stream
    assert one.fault_log == two.fault_log
    assert one._st.tobytes() == two._st.tobytes()  # the whole packed state (its int part reads as NaN)
    assert {"stroke_limit", "flow_saturation", "end_stop"} <= {e.name for e in one.fault_log}
    assert "stroke_limit" in faults
    if not values:
        assert "tyre_lift_off" in {e.name for e in one.fault_log}


def test_every_read_path_draws_from_one_noise_stream(rig):
    """Interleaved read_sensor_values, read_sensor_array and advance_and_read continue one stream."""
    ref, mix = RigSimulator(rig, seed=11), RigSimulator(rig, seed=11)
    out = np.empty(N_CH)
    for k in range(1, 5000):
        t = k * 1e-3
        ref.set_pad_target(left=0.002)
        mix.set_pad_target(left=0.002)
        ref.advance(t)
        expected = ref.read_sensor_values()
        if k % 3 == 0:
            mix.advance(t)
            got = mix.read_sensor_values()
        elif k % 3 == 1:
            mix.advance(t)
            mix.read_sensor_array(out)
            got = out.tolist()
        else:
            mix.advance_and_read(t, out)
            got = out.tolist()
        assert got == expected, k
    assert mix.read_sensors() == ref.read_sensors()


def test_going_back_raises_and_reads_nothing(rig):
    sim, ref = RigSimulator(rig, seed=2), RigSimulator(rig, seed=2)
    out, expected = np.empty(N_CH), np.empty(N_CH)
    sim.advance_and_read(0.01, out)
    ref.advance(0.01)
    ref.read_sensor_array(expected)
    assert np.array_equal(out, expected)
    with pytest.raises(ValueError, match="t_end"):
        sim.advance_and_read(0.005, out)
    sim.advance_and_read(0.01 - 0.5 * sim.time_step, out)  # one step back: allowed, nothing integrated
    ref.read_sensor_array(expected)
    assert np.array_equal(out, expected) and sim.t == ref.t


@pytest.mark.parametrize(
    "bad",
    [
        np.empty(N_CH, dtype=np.float32),
        np.empty(N_CH, dtype=np.int64),
        np.empty(N_CH - 1),
        np.empty((N_CH, 1)),
        np.empty(2 * N_CH)[::2],
        [0.0] * N_CH,
    ],
    ids=["float32", "int64", "short", "2-d", "strided", "list"],
)
def test_a_bad_out_is_refused_before_anything_happens(rig, bad):
    sim, ref = RigSimulator(rig, seed=4), RigSimulator(rig, seed=4)
    out, expected = np.empty(N_CH), np.empty(N_CH)
    with pytest.raises(ValueError, match=r"out must be a writable C-contiguous float64 array of shape \(16,\)"):
        sim.advance_and_read(0.01, bad)
    with pytest.raises(ValueError, match="out must be"):
        sim.read_sensor_array(bad)
    assert sim.t == 0.0
    sim.advance_and_read(0.01, out)  # the refused calls consumed no noise
    ref.advance(0.01)
    ref.read_sensor_array(expected)
    assert np.array_equal(out, expected)


def test_a_read_only_out_is_refused(rig):
    sim = RigSimulator(rig)
    out = np.empty(N_CH)
    out.flags.writeable = False
    with pytest.raises(ValueError, match="writable"):
        sim.advance_and_read(0.001, out)


def test_the_kernel_refuses_a_short_vector_or_an_empty_noise_block(rig):
    """The compiled read checks what it writes (no write past the end of a reused, reshaped array)."""
    sim = RigSimulator(rig)
    st = sim._st
    assert st[K.H_NOISE_POS] == K.NOISE_ROWS  # no block drawn before the first sample
    before = st.tobytes()
    assert K.run_read(10, 0, st, np.empty(N_CH)) == -1
    assert st.tobytes() == before  # refused: not integrated either
    sim._refill_noise()
    assert K.run_read(10, 0, st, np.empty(N_CH - 1)) == -1
    assert K.run_read(10, 0, st, np.empty(N_CH)) == 0
    assert st[K.H_NOISE_POS] == 1


def test_pad_targets_are_clipped_to_the_stroke_and_must_be_finite(rig):
    sim = RigSimulator(rig)
    stroke = sim.config.actuator_stroke
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError, match=r"left=.* must be finite"):
            sim.set_pad_target(left=bad)
    sim.set_pad_target(left=stroke)  # at the limit: not clipped
    sim.advance(0.001)
    assert "stroke_limit" not in {e.name for e in sim.fault_log}  # (flow saturation: a 5 cm step)
    assert sim.truth()["actuator_setpoint"] == stroke
    sim.set_pad_target(left=-2 * stroke)
    assert sim.truth()["actuator_setpoint"] == -stroke
    out = np.empty(N_CH)
    sim.advance_and_read(0.002, out)
    assert out[SENSOR_SIGNALS.index("actuator_setpoint")] == -stroke
    assert [(e.t, e.name) for e in sim.fault_log if e.name == "stroke_limit"] == [(10 * sim.time_step, "stroke_limit")]
