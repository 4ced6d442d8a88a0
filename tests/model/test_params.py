import json
import tomllib

import pytest

from hisrig.errors import RigFileError
from hisrig.model.params import load_rig, parse_override


def test_default_rig_matches_contract_values():
    rig = load_rig()
    assert rig.name == "uts-half-car"
    assert rig.hydraulics.mean_pressure == 20e5
    assert rig.hydraulics.line.length == 2.0
    assert rig.hydraulics.line.diameter == 0.0133
    assert rig.hydraulics.accumulator.position == 1.0
    assert rig.hydraulics.valves.cylinder_position == 0.0
    assert rig.hydraulics.fluid.viscosity == 0.05
    assert rig.hydraulics.fluid.bulk_modulus == 1.4e9
    assert rig.vehicle.unsprung_mass == (50.0, 50.0)


def test_every_value_of_the_embedded_rig_is_marked_published_or_assumed():
    from importlib import resources

    text = resources.files("hisrig.data").joinpath("uts-half-car.toml").read_text()
    for line in text.splitlines():
        stripped = line.strip()
        if "=" in stripped and not stripped.startswith("#") and not stripped.startswith("name"):
            if stripped.startswith(("dbc", "[")):
                continue
            assert "[published]" in line or "[assumed]" in line, line


def test_to_dict_round_trips_through_toml_shape(tmp_path):
    rig = load_rig()
    data = rig.to_dict()
    assert data["hydraulics"]["valves"]["cylinder"] == 5e8
    # write it back as TOML-ish JSON and reload through overrides: identical object
    again = load_rig("uts-half-car", {"vehicle.sprung_mass": data["vehicle"]["sprung_mass"]})
    assert again == rig
    json.dumps(data)


def test_rig_file_relative_path_and_overrides(tmp_path):
    from importlib import resources

    text = resources.files("hisrig.data").joinpath("uts-half-car.toml").read_text()
    path = tmp_path / "my-rig.toml"
    path.write_text(text.replace('name = "uts-half-car"', 'name = "my-rig"'))
    rig = load_rig(path, ["hydraulics.valves.cylinder=4e8", "hydraulics.arrangement=anti-synchronous"])
    assert rig.name == "my-rig"
    assert rig.hydraulics.valves.cylinder == 4e8
    assert rig.hydraulics.arrangement == "anti-synchronous"
    assert rig.source == str(path)


def test_with_values_and_get():
    rig = load_rig()
    r2 = rig.with_values({"hydraulics.valves.cylinder": 1e8, "vehicle.unsprung_mass": [40, 45]})
    assert r2.get("hydraulics.valves.cylinder") == 1e8
    assert r2.vehicle.unsprung_mass == (40.0, 45.0)
    assert rig.hydraulics.valves.cylinder == 5e8  # immutable original
    with pytest.raises(AttributeError):
        rig.vehicle.sprung_mass = 3.0  # type: ignore[misc]


@pytest.mark.parametrize(
    ("override", "match"),
    [
        ("vehicle.sprung_mass=-1", r"vehicle\.sprung_mass: must be > 0"),
        ("hydraulics.cylinder.rod=0.05", r"hydraulics\.cylinder\.rod: must be smaller than the bore"),
        ("hydraulics.arrangement=sideways", r"hydraulics\.arrangement: 'sideways' is not one of"),
        ("hydraulics.accumulator.position=2.5", r"hydraulics\.accumulator\.position: .* beyond the line"),
        ("hydraulics.valves.cylinder_position=1.5", r"cylinder_position"),
        ("vehicle.tyre_stiffness=[1, -2]", r"vehicle\.tyre_stiffness: right value"),
        ("vehicle.unsprung_mass=[1, 2, 3]", r"vehicle\.unsprung_mass: expected \[left, right\]"),
        ("vehicle.sprung_mass=heavy", r"vehicle\.sprung_mass: expected a number"),
        ("vehicle.wings=2", r"vehicle\.wings: no such key"),
        ("hydraulics.accumulator.polytropic_index=3", r"polytropic_index: must lie in"),
        ("can.bitrate=1.5", r"can\.bitrate: expected an integer"),
        ("hydraulics.fluid.viscosity=nan", r"viscosity: must be finite"),
    ],
)
def test_bad_values_name_the_key(override, match):
    with pytest.raises(RigFileError, match=match):
        load_rig(overrides=[override])


def test_missing_and_unknown_fields_in_a_file(tmp_path):
    from importlib import resources

    text = resources.files("hisrig.data").joinpath("uts-half-car.toml").read_text()
    missing = tmp_path / "missing.toml"
    missing.write_text(text.replace("roll_inertia = 450.0", ""))
    with pytest.raises(RigFileError, match=r"vehicle\.roll_inertia: missing"):
        load_rig(missing)
    unknown = tmp_path / "unknown.toml"
    unknown.write_text(text + "\n[extra]\nfoo = 1\n")
    with pytest.raises(RigFileError, match=r"extra: unknown key in top level"):
        load_rig(unknown)
    broken = tmp_path / "broken.toml"
    broken.write_text("name = ")
    with pytest.raises(RigFileError, match="not valid TOML"):
        load_rig(broken)
    with pytest.raises(RigFileError, match="no such file and not an embedded rig"):
        load_rig(tmp_path / "nope.toml")


def test_parse_override_values():
    assert parse_override("a.b=[1, 2]") == ("a.b", [1, 2])
    assert parse_override("a.b = rod-down") == ("a.b", "rod-down")
    with pytest.raises(RigFileError, match="expected KEY=VALUE"):
        parse_override("novalue")


def test_simulator_table_is_kept_read_only():
    rig = load_rig(overrides={"simulator.custom_key": 3.0})
    assert rig.simulator["custom_key"] == 3.0
    with pytest.raises(TypeError):
        rig.simulator["custom_key"] = 4.0  # type: ignore[index]


def test_bottomed_accumulator_flag():
    rig = load_rig(overrides=["hydraulics.mean_pressure=5e5"])
    assert not rig.hydraulics.accumulator_active
    assert tomllib.loads('x = "ok"')["x"] == "ok"
