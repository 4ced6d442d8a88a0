"""Test campaigns: plans (TOML), the runner, the analysis of every test and the report.

* :mod:`~hisrig.campaign.plan`: plan model and validation (pure, besides loading the rig);
* :mod:`~hisrig.campaign.runner`: runs a plan on a bus (simulated or real), one MCAP per test and
  a resumable campaign index;
* :mod:`~hisrig.campaign.analysis`: the analysis of a campaign folder, in steps of one module
  each: :mod:`~hisrig.campaign.records` (a recording on a uniform time base),
  :mod:`~hisrig.campaign.identify` (the identification of one test),
  :mod:`~hisrig.campaign.valve_fit` (the valve fit across tests) and
  :mod:`~hisrig.campaign.checks` (identified against the simulator's truth, :mod:`hisrig.sim.truth`);
* :mod:`~hisrig.campaign.report`: the HTML/JSON/PNG report.
"""

from __future__ import annotations

from hisrig.campaign.plan import (
    EMBEDDED_PLANS,
    FORCED_KINDS,
    TEST_KINDS,
    CampaignPlan,
    PlanError,
    TestSpec,
    load_plan,
    parse_plan,
)

__all__ = [
    "EMBEDDED_PLANS",
    "FORCED_KINDS",
    "TEST_KINDS",
    "CampaignPlan",
    "PlanError",
    "TestSpec",
    "load_plan",
    "parse_plan",
]
