"""The optimiser: budget, feasibility, determinism, resume, and local-versus-Dask identity."""

import numpy as np
import pytest

from hisrig.design.executor import InlineExecutor, ProcessExecutor
from hisrig.design.optimise import GA_FRACTION, optimise_set
from hisrig.design.pareto import nondominated
from hisrig.design.plan import load_plan
from hisrig.design.problem import SetProblem

pytest.importorskip("pymoo")


@pytest.fixture(scope="module")
def plan():
    return load_plan("thesis-ch8")


def _problem(plan, name):
    return SetProblem.from_plan(plan, plan.base_rig(), next(s for s in plan.sets if s.name == name))


def _same(a, b):
    assert a.archive.evaluations == b.archive.evaluations
    assert np.array_equal(a.archive.u, b.archive.u)
    assert np.array_equal(a.archive.f, b.archive.f)
    assert np.array_equal(a.pareto, b.pareto)


@pytest.mark.parametrize("method", ["nsga2", "hisrig"])
def test_pareto_set_is_feasible_non_dominated_and_within_budget(plan, method):
    pr = _problem(plan, "his-20bar")
    res = optimise_set(pr, method=method, budget=160, population=16, seed=3, batch_size=16)
    assert 0 < res.archive.evaluations <= 160
    assert len(res.pareto) > 3
    f = res.pareto_f
    assert np.all(res.archive.g[res.pareto] <= 0)  # roll stiffness at least the reference's
    assert len(nondominated(f)) == len(f)
    # the Pareto set is non-dominated by every feasible evaluation
    feas = res.archive.feasible()
    for row in res.archive.f[feas]:
        assert not np.any(np.all(row <= f, axis=1) & np.any(row < f, axis=1))
    doc = res.to_dict()
    assert set(doc["base_points"]) == {"J1_min", "J2_min", "J3_min", "N_min"}
    assert doc["utopia"]["J1_ride"] == pytest.approx(f[:, 0].min())
    assert doc["base_points"]["J1_min"]["objectives"]["J1_ride"] == pytest.approx(f[:, 0].min())


def test_refinement_moves_points_that_dominate_their_starts(plan):
    pr = _problem(plan, "conventional")
    res = optimise_set(pr, method="hisrig", budget=300, population=16, seed=1, batch_size=16, stop_after=None)
    first = int(GA_FRACTION * 300)
    base = optimise_set(pr, method="nsga2", budget=first, population=16, seed=1, batch_size=16)
    # the hisrig run starts with the same NSGA-II run; its final front is at least as good at J1
    assert np.array_equal(res.archive.u[:first], base.archive.u)
    assert res.pareto_f[:, 0].min() <= base.pareto_f[:, 0].min()


def test_same_seed_same_result_and_resume_continues_a_killed_run(plan, tmp_path):
    pr = _problem(plan, "his-15bar")
    kw = {"method": "hisrig", "budget": 200, "population": 16, "seed": 5, "batch_size": 16}
    full = optimise_set(pr, **kw)
    again = optimise_set(pr, **kw)
    _same(full, again)
    ckpt = tmp_path / "set.ckpt"
    for stop in (2, 6):  # killed during NSGA-II, then during the refinement
        partial = optimise_set(pr, checkpoint=ckpt, stop_after=stop, resume=ckpt.exists(), **kw)
        assert partial.archive.evaluations < full.archive.evaluations
    resumed = optimise_set(pr, checkpoint=ckpt, resume=True, **kw)
    _same(full, resumed)
    other = dict(kw, seed=6)
    with pytest.raises(Exception, match="different run"):
        optimise_set(pr, checkpoint=ckpt, resume=True, **other)


def test_local_processes_give_the_same_pareto_set(plan):
    pr = _problem(plan, "his-25bar")
    kw = {"method": "nsga2", "budget": 96, "population": 16, "seed": 2, "batch_size": 8}
    inline = optimise_set(pr, executor=InlineExecutor(), **kw)
    ex = ProcessExecutor(2)
    try:
        local = optimise_set(pr, executor=ex, **kw)
    finally:
        ex.close()
    _same(inline, local)


def test_dask_local_cluster_gives_the_same_pareto_set(plan):
    distributed = pytest.importorskip("distributed")
    from hisrig.design.executor import DaskExecutor

    pr = _problem(plan, "his-20bar")
    kw = {"method": "hisrig", "budget": 120, "population": 16, "seed": 4, "batch_size": 8}
    local = optimise_set(pr, executor=InlineExecutor(), **kw)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=":0") as cluster:
        ex = DaskExecutor(cluster.scheduler_address)
        try:
            assert "2 workers" in ex.description
            remote = optimise_set(pr, executor=ex, **kw)
        finally:
            ex.close()
    _same(local, remote)
    assert remote.executor.startswith("Dask scheduler")
