"""Campaign plans: parsing, validation messages, the embedded default plan (thesis test matrix)."""

from __future__ import annotations

import pytest

from hisrig.campaign import PlanError, load_plan, parse_plan
from hisrig.campaign.plan import TEST_KINDS, rig_config_label

GOOD = """
name = "good"
[rig]
rig = "uts-half-car"
set = ["hydraulics.fluid.viscosity=0.04"]
[masses.heavy]
sprung_mass = 1200.0
roll_inertia = 500.0
[defaults]
settle = 0.25
[defaults.conditions]
mean_pressure = 15.0e5
[[tests]]
name = "fd"
kind = "free-decay"
duration = 4.0
[tests.conditions]
hydraulics = false
[[tests]]
name = "rnd"
kind = "random"
amplitude = 0.003
f_start = 0.5
f_end = 15.0
duration = 20.0
[tests.conditions]
arrangement = "anti-synchronous"
valves = false
line_diameter = 0.0165
mass = "heavy"
set = ["hydraulics.accumulator.precharge=7e5"]
[[tests]]
name = "ss"
kind = "stepped-sine"
steps = 4
duration = 8.0
"""


def test_good_plan_resolves_conditions_to_rig_overrides() -> None:
    plan = parse_plan(GOOD, source="good.toml")
    assert [t.name for t in plan.tests] == ["fd", "rnd", "ss"]
    fd, rnd, ss = plan.tests
    assert fd.rig.hydraulics.arrangement == "none"
    assert fd.options["settle"] == 0.25 and fd.options["duration"] == 4.0
    assert fd.rig.hydraulics.fluid.viscosity == 0.04  # plan-wide [rig] set
    assert rnd.rig.hydraulics.arrangement == "anti-synchronous"
    assert rnd.rig.hydraulics.valves.cylinder == 0.0 and rnd.rig.hydraulics.valves.accumulator == 0.0
    assert rnd.rig.hydraulics.line.diameter == 0.0165
    assert rnd.rig.vehicle.sprung_mass == 1200.0 and rnd.rig.vehicle.roll_inertia == 500.0
    assert rnd.rig.hydraulics.accumulator.precharge == 7e5
    assert rnd.rig.hydraulics.mean_pressure == 15e5  # default condition
    assert rnd.options["f_end"] == 15.0 and "frequency" not in rnd.options
    assert ss.options["steps"] == 4 and ss.options["f_start"] == 0.5
    assert rnd.config_label == "as-15bar-d16.5-novalves-heavy"
    assert fd.config_label == "nohis"
    assert plan.digest == parse_plan(GOOD, source="elsewhere").digest
    assert plan.digest != parse_plan(GOOD.replace("duration = 4.0", "duration = 5.0")).digest


def _plan(test_body: str, conditions: str = "") -> str:
    return f'name = "p"\n[[tests]]\nname = "t1"\n{test_body}\n' + (f"[tests.conditions]\n{conditions}\n" if conditions else "")


@pytest.mark.parametrize(
    ("body", "conditions", "match"),
    [
        ('kind = "shake"', "", r"test 't1' \(tests\[0\]\): kind: 'shake' is not one of free-decay"),
        ('kind = "random"\nfrequency = 2.0', "", r"test 't1'.*frequency: kind 'random' takes f_start/f_end"),
        ('kind = "sine"\nf_end = 3.0', "", r"test 't1'.*f_start/f_end are for sweep"),
        ('kind = "random"\nduration = -1.0', "", r"test 't1'.*duration: must be > 0"),
        ('kind = "random"\namplitud = 0.1', "", r"test 't1'.*amplitud: unknown key"),
        ('kind = "random"', 'valves = "no"', r"test 't1'.*conditions.valves: expected true or false, got 'no'"),
        ('kind = "random"', 'pressure = 1e6', r"test 't1'.*conditions.pressure: unknown condition"),
        ('kind = "random"', 'arrangement = "x"', r"test 't1'.*conditions.arrangement: 'x' is not one of"),
        ('kind = "random"', 'mass = "m9"', r"test 't1'.*conditions.mass: 'm9' is not a mass configuration"),
        ('kind = "random"', 'hydraulics = false\narrangement = "anti-synchronous"',
         r"test 't1'.*hydraulics: false contradicts arrangement 'anti-synchronous'"),
        ('kind = "random"', 'mean_pressure = -2e5', r"test 't1'.*hydraulics.mean_pressure: must be above"),
        ('kind = "random"', 'set = ["hydraulics.valves.nope=1"]', r"test 't1'.*hydraulics.valves.nope: no such key"),
        ('kind = "free-decay"\nsteps = 3', "", r"test 't1'.*steps: only for kind 'stepped-sine'"),
        ('kind = "stepped-sine"\nsteps = 20\nduration = 5.0', "", r"test 't1'.*leaves dwells under 1 s"),
        ('kind = "random"\nperiods = 3', "", r"test 't1'.*periods: only for kind 'multisine'"),
        ('kind = "multisine"\nduration = 30.0', "", r"test 't1'.*duration: a multisine's follows from period"),
        ('kind = "multisine"\nrealisations = 0', "", r"test 't1'.*realisations: expected an integer >= 1"),
        ('kind = "multisine"\nperiods = 1', "", r"test 't1'.*need two periods or two realisations"),
        ('kind = "multisine"\nfrequency = 2.0', "", r"test 't1'.*frequency: kind 'multisine' takes f_start/f_end"),
    ],
)
def test_bad_plans_name_the_test_and_the_key(body: str, conditions: str, match: str) -> None:
    with pytest.raises(PlanError, match=match):
        parse_plan(_plan(body, conditions))


def test_plan_level_errors() -> None:
    with pytest.raises(PlanError, match="not valid TOML"):
        parse_plan("name = ")
    with pytest.raises(PlanError, match="tests: expected at least one"):
        parse_plan('name = "p"')
    with pytest.raises(PlanError, match="duplicate test name 'a'"):
        parse_plan('[[tests]]\nname = "a"\nkind = "idle"\n[[tests]]\nname = "a"\nkind = "idle"\n')
    with pytest.raises(PlanError, match=r"rig: .*no such file and not an embedded rig"):
        parse_plan('[rig]\nrig = "nope.toml"\n[[tests]]\nname = "a"\nkind = "idle"\n')
    with pytest.raises(PlanError, match=r"tests\[0\]: name: expected a name"):
        parse_plan('[[tests]]\nname = "a b"\nkind = "idle"\n')
    with pytest.raises(PlanError, match="colour: unknown key"):
        parse_plan('colour = "red"\n[[tests]]\nname = "a"\nkind = "idle"\n')
    with pytest.raises(PlanError, match="no such file and not an embedded plan"):
        load_plan("missing-plan.toml")


def test_rig_file_relative_to_the_plan(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from importlib import resources

    rig_text = resources.files("hisrig.data").joinpath("uts-half-car.toml").read_text()
    (tmp_path / "myrig.toml").write_text(rig_text.replace('name = "uts-half-car"', 'name = "my-rig"'))
    (tmp_path / "plan.toml").write_text('[rig]\nrig = "myrig.toml"\n[[tests]]\nname = "a"\nkind = "idle"\n')
    plan = load_plan(tmp_path / "plan.toml", rig_overrides=["hydraulics.mean_pressure=12e5"])
    assert plan.tests[0].rig.name == "my-rig"
    assert plan.tests[0].rig.hydraulics.mean_pressure == 12e5


def test_default_plan_has_the_thesis_test_matrix() -> None:
    plan = load_plan("default")
    assert {t.kind for t in plan.tests} <= set(TEST_KINDS)
    decays = [t for t in plan.tests if t.kind == "free-decay"]
    forced = [t for t in plan.tests if t.forced]
    # free decays at 10 bar: no hydraulics; hydraulics without valves; with valves (Tables 7.4-7.6)
    assert len(decays) == 3
    states = {(t.rig.hydraulics.arrangement != "none", t.rig.hydraulics.valves.cylinder > 0) for t in decays}
    assert states == {(False, True), (True, False), (True, True)}
    assert all(t.rig.hydraulics.mean_pressure == 10e5 for t in decays)
    novalves = next(t for t in decays if t.rig.hydraulics.valves.cylinder == 0)
    assert novalves.rig.hydraulics.valves.accumulator == 0
    # forced: both arrangements at 15, 20, 25 bar, 13.3 mm lines, left pad (Figs 7.12-7.14, Table 7.7),
    # and at 20 bar with the alternative 16.5 mm lines
    matrix = {(t.rig.hydraulics.arrangement, t.rig.hydraulics.mean_pressure, t.rig.hydraulics.line.diameter)
              for t in forced}
    assert matrix == {(a, p, 0.0133) for a in ("anti-oppositional", "anti-synchronous") for p in (15e5, 20e5, 25e5)} | {
        (a, 20e5, 0.0165) for a in ("anti-oppositional", "anti-synchronous")}
    assert len(forced) == 8
    assert all(t.rig.hydraulics.valves.cylinder > 0 for t in forced)
    assert all(0.5 <= t.options["f_start"] and t.options["f_end"] <= 20.0 for t in forced)
    assert all(0.002 <= t.options["amplitude"] <= 0.005 for t in forced)
    # the rig time budget that keeps the demo under 4 minutes on 2 cores (~0.45 CPU-s per rig-s)
    assert plan.planned_duration_s < 300


def test_config_label() -> None:
    plan = load_plan("default")
    labels = [rig_config_label(t.rig, t.conditions) for t in plan.tests]
    assert labels[:3] == ["nohis", "ao-10bar-d13.3-novalves", "ao-10bar-d13.3"]
    assert labels[3] == "ao-15bar-d13.3" and labels[-3] == "as-25bar-d13.3"
    assert labels[-2:] == ["ao-20bar-d16.5", "as-20bar-d16.5"]


def test_multisine_tests_and_the_bla_plan() -> None:
    plan = parse_plan(_plan('kind = "multisine"\namplitude = 0.001\nf_start = 0.3\nf_end = 5.0\nperiod = 5.0\n'
                            'periods = 2\nrealisations = 3\nseed = 4'))
    (t,) = plan.tests
    assert t.forced and t.kind == "multisine"
    o = t.options
    assert (o["period"], o["periods"], o["realisations"], o["transient_periods"]) == (5.0, 2, 3, 1)
    # the duration follows from the periods: 3 x ((1 + 2) x 5 s + 2 ramps)
    assert o["duration"] == pytest.approx(3 * (3 * 5.0 + 2 * o["ramp"]))
    from hisrig.campaign.runner import build_program

    prog = build_program(t.to_dict(), simulated=True)
    assert prog.kind == "multisine" and prog.parameters["realisations"] == 3 and prog.parameters["seed"] == 4
    assert prog.duration_s == pytest.approx(o["duration"] + 2 * o["settle"])
    bla = load_plan("bla")
    laws = [(t.rig.simulator.get("valve_law", "quadratic"), t.rig.simulator.get("seal_friction", 2.0))
            for t in bla.tests]
    assert {t.kind for t in bla.tests} == {"multisine"}
    assert laws == [("quadratic", 2.0), ("linear", 2.0), ("linear", 0.0)]
    assert all(t.options["realisations"] >= 2 for t in bla.tests)     # distortion separated from noise
