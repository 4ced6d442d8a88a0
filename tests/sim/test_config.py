"""The ``[simulator]`` table: documented defaults, validation."""

from __future__ import annotations

import dataclasses
import tomllib
from importlib import resources

from hisrig.sim.config import SimulatorConfig, simulator_config_from_mapping


def test_commented_table_in_the_embedded_rig_lists_the_defaults():
    text = resources.files("hisrig.data").joinpath("uts-half-car.toml").read_text(encoding="utf-8")
    block = text.split("# [simulator]", 1)[1]
    lines = ["[simulator]"] + [
        ln[2:] for ln in block.splitlines()[1:] if ln.startswith("# ") and not ln.startswith("#  ")
    ]
    table = tomllib.loads("\n".join(lines))["simulator"]
    cfg = simulator_config_from_mapping(table)
    defaults = SimulatorConfig()
    names = {f.name for f in dataclasses.fields(SimulatorConfig)}
    assert set(table) == names  # every key documented
    for name in names - {"sensor_offsets"}:
        assert getattr(cfg, name) == getattr(defaults, name), name
    assert all(v == 0.0 for v in cfg.sensor_offsets.values())


def test_with_values_validates():
    cfg = SimulatorConfig().with_values(time_step=5e-5)
    assert cfg.time_step == 5e-5
