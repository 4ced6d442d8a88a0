"""Plans: the embedded thesis-ch8 and errors that name the key."""

import copy
import tomllib
from importlib import resources

import numpy as np
import pytest

from hisrig.design.plan import PlanError, Variable, load_plan, parse_plan


def _data():
    return tomllib.loads(resources.files("hisrig.design").joinpath("thesis-ch8.toml").read_text(encoding="utf-8"))


def test_embedded_plan():
    plan = load_plan("thesis-ch8")
    assert [s.name for s in plan.sets] == ["his-15bar", "his-20bar", "his-25bar", "conventional"]
    assert plan.objectives == ("J1_ride", "J2_working_space", "J3_road_holding")
    his = plan.sets[0]
    assert {v.key for v in his.variables} >= {"hydraulics.valves.cylinder", "hydraulics.accumulator.precharge",
                                               "hydraulics.line.diameter", "vehicle.spring_stiffness"}
    pre = next(v for v in his.variables if v.key == "hydraulics.accumulator.precharge")
    assert pre.upper < his.fixed["hydraulics.mean_pressure"]
    assert plan.sets[3].fixed["hydraulics.arrangement"] == "none"


def test_variable_scales_round_trip():
    v = Variable("hydraulics.valves.cylinder", 1e7, 1e9, "log")
    u = np.array([0.0, 0.5, 1.0])
    assert np.allclose(v.from_unit(u), [1e7, 1e8, 1e9])
    assert np.allclose(v.to_unit(v.from_unit(u)), u)
    x = v.from_unit(np.array([0.3]))
    h = 1e-7
    assert v.dvalue_du(x)[0] == pytest.approx((v.from_unit(np.array([0.3 + h])) - v.from_unit(np.array([0.3 - h])))[0] / (2 * h), rel=1e-6)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d["groups"]["his"]["variables"][0].update(scale="cubic"), "groups.his.variables[0].scale"),
        (lambda d: d["groups"]["his"]["variables"][1].update(lower=1e10), "lower < upper"),
        (lambda d: d["groups"]["his"]["variables"][0].update(key="can.bitrate"), "not a numeric key"),
        (lambda d: d["sets"][0]["bounds"].update({"hydraulics.accumulator.precharge": [4e5, 16e5]}), "below the mean pressure"),
        (lambda d: d["sets"][1]["fixed"].update({"hydraulics.mean_pressure": "high"}), "sets[1].fixed.hydraulics.mean_pressure"),
        (lambda d: d["optimiser"].update(budget=2), "optimiser.budget"),
        (lambda d: d.update(colour="blue"), "colour: unknown key"),
        (lambda d: d["groups"]["conventional"]["variables"][1].update(lower=-5.0), "log-scaled variable needs lower > 0"),
        (lambda d: d["objectives"].update(names=["J1_ride"]), "at least two"),
    ],
)
def test_invalid_plans_name_the_key(edit, message):
    data = copy.deepcopy(_data())
    edit(data)
    with pytest.raises(PlanError, match=message.replace("[", r"\[").replace("]", r"\]")):
        parse_plan(data, "test")


def test_missing_plan_file():
    with pytest.raises(PlanError, match="no such file"):
        load_plan("nonexistent-plan.toml")
