"""A rig file with a ``[simulator]`` table, and the layering of the pure simulator."""

from __future__ import annotations

import subprocess
import sys
from importlib import resources

import pytest

from hisrig.errors import RigFileError
from hisrig.model.params import load_rig
from hisrig.sim import RigSimulator


def test_rig_file_with_a_simulator_table(tmp_path):
    text = resources.files("hisrig.data").joinpath("uts-half-car.toml").read_text(encoding="utf-8")
    text += (
        '\n[simulator]\nvalve_law = "linear"\nright_pad_driven = true\nnoise_force = 0.0\n'
        "[simulator.sensor_offsets]\nactuator_force = -100.0\n"
    )
    path = tmp_path / "rig.toml"
    path.write_text(text, encoding="utf-8")
    sim = RigSimulator(load_rig(path))
    assert sim.config.valve_law == "linear" and sim.config.right_pad_driven
    sim.advance(0.01)
    assert sim.read_sensors()["actuator_force"] == pytest.approx(sim.truth()["actuator_force"] - 100.0)
    path.write_text(text.replace("noise_force = 0.0", "noise_forse = 0.0"), encoding="utf-8")
    with pytest.raises(RigFileError, match=r"simulator\.noise_forse"):
        RigSimulator(load_rig(path))


def test_simulator_imports_no_io_library():
    code = (
        "import sys\n"
        "for m in ('can', 'mcap', 'matplotlib', 'pandas'):\n"
        "    sys.modules[m] = None\n"
        "import hisrig.sim, hisrig.sim.compare, hisrig.sim.experiments, hisrig.sim.valves\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
