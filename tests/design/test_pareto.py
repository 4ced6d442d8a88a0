"""Pareto tools on sets with known answers."""

import numpy as np
import pytest

from hisrig.design.pareto import (
    base_points,
    compromise_index,
    hypervolume,
    hypervolume_slicing,
    nondominated,
    spread_indices,
)


def test_nondominated_known_set():
    f = np.array([[1, 5], [2, 2], [3, 3], [5, 1], [2, 2], [1, 6], [4, 1.5]])
    assert nondominated(f).tolist() == [0, 1, 3, 6]
    assert nondominated(f, feasible=np.array([0, 1, 1, 1, 1, 1, 1], bool)).tolist() == [1, 3, 5, 6]


def test_hypervolume_known_values():
    assert hypervolume(np.array([[0.5, 0.5]]), np.array([1.0, 1.0])) == pytest.approx(0.25)
    assert hypervolume(np.array([[0.0, 0.5], [0.5, 0.0]]), np.array([1.0, 1.0])) == pytest.approx(0.75)
    assert hypervolume(np.array([[0.5, 0.5, 0.5]]), np.ones(3)) == pytest.approx(0.125)
    assert hypervolume(np.array([[2.0, 0.0]]), np.ones(2)) == 0.0
    rng = np.random.default_rng(0)
    for m in (2, 3, 4):
        f = rng.random((25, m))
        assert hypervolume(f, np.full(m, 1.1)) == pytest.approx(hypervolume_slicing(f, np.full(m, 1.1)), rel=1e-12)


def test_hypervolume_of_a_dense_linear_front_approaches_the_integral():
    # f1 + f2 = 1: the dominated area inside [0, 1]^2 tends to 1/2
    t = np.linspace(0, 1, 2001)
    assert hypervolume(np.column_stack([t, 1 - t]), np.ones(2)) == pytest.approx(0.5, abs=1e-3)


def test_compromise_and_base_points_on_a_quarter_circle():
    a = np.linspace(0, np.pi / 2, 91)
    f = np.column_stack([1 - np.cos(a), 1 - np.sin(a)])  # convex towards the utopia (0, 0)
    i = compromise_index(f)
    assert a[i] == pytest.approx(np.pi / 4)
    bp = base_points(f, ["J1_ride", "J2_working_space"])
    assert bp == {"J1_min": 0, "J2_min": 90, "N_min": i}
    chosen = spread_indices(f, 5)
    assert {0, 90} <= set(chosen) and len(set(chosen)) == 5
