"""``campaign analyse --scheduler``: the per-test analyses on a Dask cluster give the local result."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hisrig.campaign import parse_plan
from hisrig.campaign.runner import run_campaign
from hisrig.cli import main

TINY = """
name = "tiny-dask"
[rig]
rig = "uts-half-car"
[defaults]
settle = 0.2
[[tests]]
name = "fd"
kind = "free-decay"
duration = 2.5
[tests.conditions]
mean_pressure = 10.0e5
"""


def test_analyse_on_a_local_dask_cluster_equals_the_local_analysis(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    distributed = pytest.importorskip("distributed")
    out = tmp_path / "c"
    run_campaign(parse_plan(TINY, source="tiny.toml"), out, simulated=True, seed=3, jobs=1, start_time=1767225600.0)
    assert main(["campaign", "analyse", str(out), "--jobs", "1", "--json", "--no-progress",
                 "--report", str(tmp_path / "r1")]) == 0
    local = json.loads(capsys.readouterr().out)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=":0") as cluster:
        assert main(["campaign", "analyse", str(out), "--scheduler", cluster.scheduler_address, "--json",
                     "--no-progress", "--report", str(tmp_path / "r2")]) == 0
    remote = json.loads(capsys.readouterr().out)
    assert remote["free_decay"] == local["free_decay"]
    assert remote["errors"] == local["errors"] == []
