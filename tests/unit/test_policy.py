"""The policy's distance index: a numpy scan below KD_TREE_FROM points, a KD-tree above,
the same answers either way."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from scipy.spatial import cKDTree

from robot_agent.policy import KD_TREE_FROM, NearestIndex


@pytest.mark.parametrize("n", [1, 7, 300, KD_TREE_FROM - 1, KD_TREE_FROM])
def test_the_index_finds_what_a_kd_tree_finds(n: int) -> None:
    rng = np.random.default_rng(n)
    points = np.round(rng.normal(size=(n, 4)), 1)  # rounded: equal distances occur
    index = NearestIndex(points)
    assert (index.tree is not None) == (n >= KD_TREE_FROM)
    reference = cKDTree(points)
    for x in np.round(rng.normal(size=(20, 4)), 1):
        assert index.nearest(x) == pytest.approx(float(reference.query(x)[0]), abs=1e-12)
        for k in (1, 5, n + 3):
            dist, idx = index.k_nearest(x, k)
            want, _ = reference.query(x, k=min(k, n))
            assert np.allclose(dist, np.atleast_1d(want), atol=1e-12)
            assert np.allclose(np.linalg.norm(points[idx] - x, axis=1), dist, atol=1e-12)


def test_equal_distances_come_in_index_order_and_the_index_pickles() -> None:
    points = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0], [3.0, 3.0]])
    index = pickle.loads(pickle.dumps(NearestIndex(points)))
    dist, idx = index.k_nearest(np.zeros(2), 3)
    assert idx.tolist() == [0, 1, 2] and dist.tolist() == [1.0, 1.0, 1.0]
    assert len(index) == 5 and index.nearest(np.array([3.0, 3.0])) == 0.0
