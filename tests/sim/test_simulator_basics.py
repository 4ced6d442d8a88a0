"""Basic contract of RigSimulator: equilibrium, determinism, interface, config validation."""

from __future__ import annotations

import numpy as np
import pytest

from hisrig.errors import RigFileError
from hisrig.model.params import load_rig
from hisrig.sim import SENSOR_SIGNALS, RigSimulator, simulator_config


@pytest.fixture(scope="module")
def rig():
    return load_rig("uts-half-car")


def test_static_equilibrium_is_a_fixed_point(rig):
    sim = RigSimulator(rig)
    sim.advance(2.0)
    tr = sim.truth()
    for name in ("bounce", "roll", "wheel_disp_left", "wheel_disp_right", "bounce_acc"):
        assert tr[name] == 0.0, name
    for name in ("pressure_left_top", "pressure_right_bottom"):
        assert tr[name] == rig.hydraulics.mean_pressure
    assert tr["gas_volume_a"] == sim.network.gas_vbar[0]
    assert abs(sim.t - 2.0) < 1e-12


def test_same_seed_gives_bit_identical_samples(rig):
    def run(seed):
        sim = RigSimulator(rig, seed=seed)
        sim.set_pad_target(left=0.003)
        rows = []
        for k in range(1, 200):
            sim.advance(k * 1e-3)
            rows.append([sim.read_sensors()[n] for n in SENSOR_SIGNALS])
        return np.array(rows)

    a, b, c = run(7), run(7), run(8)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_read_sensors_has_every_canonical_signal(rig):
    sim = RigSimulator(rig)
    sim.advance(0.01)
    s = sim.read_sensors()
    assert set(s) == set(SENSOR_SIGNALS)
    assert all(isinstance(v, float) and np.isfinite(v) for v in s.values())
    assert abs(s["pressure_left_top"] - rig.hydraulics.mean_pressure) < 5e3  # gauge, with noise


def test_simulator_table_errors_name_the_key(rig):
    with pytest.raises(RigFileError, match=r"simulator\.time_stepp"):
        simulator_config(rig.with_values({"simulator.time_stepp": 1e-4}))
    with pytest.raises(RigFileError, match=r"simulator\.valve_law"):
        simulator_config(rig.with_values({"simulator.valve_law": "cubic"}))
    with pytest.raises(RigFileError, match=r"simulator\.seal_friction"):
        simulator_config(rig.with_values({"simulator.seal_friction": -1.0}))
    with pytest.raises(RigFileError, match=r"simulator\.tyre_lift_off"):
        simulator_config(rig.with_values({"simulator.tyre_lift_off": 1}))


def test_right_pad_fixed_unless_driven(rig):
    sim = RigSimulator(rig)
    with pytest.raises(ValueError, match="right pad is fixed"):
        sim.set_pad_target(right=0.001)
    sim2 = RigSimulator(rig.with_values({"simulator.right_pad_driven": True}))
    sim2.set_pad_target(right=0.001)
    sim2.advance(0.3)
    assert abs(sim2.truth()["road_right"] - 0.001) < 2e-5


def test_time_never_goes_back(rig):
    sim = RigSimulator(rig)
    sim.advance(0.0105)
    assert sim.t <= 0.0105 + 1e-12
    with pytest.raises(ValueError, match="t_end"):
        sim.advance(0.001)


def test_plain_python_kernel_matches_the_compiled_one(tmp_path):
    """Without numba (NUMBA_DISABLE_JIT) the same kernel runs as plain Python, same results."""
    import json
    import os
    import subprocess
    import sys

    code = (
        "import json\n"
        "from hisrig.model.params import load_rig\n"
        "from hisrig.sim import RigSimulator\n"
        "s = RigSimulator(load_rig('uts-half-car'))\n"
        "s.set_pad_target(left=0.004)\n"
        "s.advance(0.03)\n"
        "import numpy as np\n"
        "o = np.empty(16)\n"
        "s.advance_and_read(0.031, o)\n"
        "print(json.dumps({'truth': s.truth(), 'sample': o.tolist()}))\n"
    )
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    py = json.loads(out.stdout)
    sim = RigSimulator(load_rig("uts-half-car"))
    sim.set_pad_target(left=0.004)
    sim.advance(0.03)
    sample = np.empty(len(SENSOR_SIGNALS))
    sim.advance_and_read(0.031, sample)
    jit = sim.truth()
    for name in ("bounce", "roll", "wheel_disp_left", "pressure_left_top", "valve_flow_left_top"):
        assert py["truth"][name] == pytest.approx(jit[name], rel=1e-9, abs=1e-15), name
    assert py["sample"] == pytest.approx(sample.tolist(), rel=1e-9, abs=1e-12)
