"""Tree returns on hand-built forests (no Ray, no torch)."""

import numpy as np
import pytest

from rrt_ray.learner.tree_backup import SubtreeReturns


def test_hand_built_forest():
    # root 0 -> 1 (r=-1) -> 2 (r=-1, terminal)
    #        -> 1 -> 3 (r=-1) -> 4 (r=-1, leaf, bootstrapped with 10)
    # root 0 -> 5 (r=-1, truncated leaf, bootstrapped with -50)
    node = np.array([1, 2, 3, 4, 5])
    parent = np.array([0, 1, 1, 3, 0])
    reward = np.array([-1.0, -1.0, -1.0, -1.0, -1.0])
    terminated = np.array([False, True, False, False, False])
    g = 0.9
    sr = SubtreeReturns(node=node, parent=parent, reward=reward, terminated=terminated, gamma=g)
    leaf = np.array([123.0, 123.0, 123.0, 10.0, -50.0])  # only edges 3 and 4 reach leaves
    got = sr(leaf)
    e3 = -1 + g * 10.0
    e2 = -1 + g * e3
    e1 = -1.0
    e0 = -1 + g * max(e1, e2)
    e4 = -1 + g * -50.0
    np.testing.assert_allclose(got, [e0, e1, e2, e3, e4])


def test_chain_is_the_monte_carlo_return():
    n = 50
    sr = SubtreeReturns(node=np.arange(1, n + 1), parent=np.arange(n), reward=np.full(n, -1.0),
                        terminated=np.r_[np.zeros(n - 1, bool), True], gamma=0.99)
    got = sr(np.zeros(n))
    k = np.arange(n, 0, -1)  # steps to the end
    np.testing.assert_allclose(got, -(1 - 0.99 ** k) / (1 - 0.99))


def test_order_of_edges_does_not_matter(rng):
    node = np.array([1, 2, 3, 4, 5, 6])
    parent = np.array([0, 1, 1, 2, 2, 0])
    reward = rng.normal(size=6)
    term = np.array([False, False, True, False, True, False])
    leaf = rng.normal(size=6)
    a = SubtreeReturns(node=node, parent=parent, reward=reward, terminated=term, gamma=0.95)(leaf)
    p = rng.permutation(6)
    b = SubtreeReturns(node=node[p], parent=parent[p], reward=reward[p], terminated=term[p], gamma=0.95)(leaf[p])
    np.testing.assert_allclose(a[p], b)


def test_duplicate_ids_are_refused():
    with pytest.raises(ValueError, match="duplicate node ids"):
        SubtreeReturns(node=np.array([1, 1]), parent=np.array([0, 0]), reward=np.zeros(2),
                       terminated=np.zeros(2, bool), gamma=0.9)
