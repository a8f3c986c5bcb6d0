"""The search core (intersect/planner/tree.py): how nodes are linked, the back-up's running mean and
spread, and the standard errors a POMCP search tree gives when asked."""

from __future__ import annotations

import numpy as np
import pytest

from intersect.config import EpisodeConfig
from intersect.planner import tree as core
from intersect.planner.budget import NO_NODE
from intersect.planner.synthetic import six_track_belief, turn_path
from intersect.policies.pomcp import search_tree

N_ACTIONS = 4


def test_nodes_are_linked_newest_first_under_their_action_node() -> None:
    tree = core.new_tree(5, N_ACTIONS)
    assert core.add_root(tree, 1.5, 2.0) == 0
    ha = 0 * N_ACTIONS + 2
    first = core.add_node(tree, ha, 1, 3.0, 4.0)
    second = core.add_node(tree, ha, 1, 5.0, 6.0)
    other = core.add_node(tree, 0 * N_ACTIONS + 3, 1, 7.0, 8.0)
    assert (first, second, other) == (1, 2, 3)
    assert tree.count[0] == 4
    assert tree.action_children[ha] == 2 and tree.action_first_child[ha] == second
    assert tree.node_next_sibling[second] == first and tree.node_next_sibling[first] == NO_NODE
    assert tree.action_first_child[3] == other and tree.node_next_sibling[other] == NO_NODE
    assert tree.node_depth[:4].tolist() == [0, 1, 1, 1]
    assert tree.node_ego[:4].tolist() == [[1.5, 2.0], [3.0, 4.0], [5.0, 6.0], [7.0, 8.0]]
    assert tree.node_next_sibling[0] == NO_NODE  # the root is nobody's child


def test_back_up_keeps_each_q_the_mean_of_its_discounted_returns_and_their_spread() -> None:
    rng = np.random.default_rng(3)
    tree = core.new_tree(3, N_ACTIONS)
    core.add_root(tree, 0.0, 0.0)
    child = core.add_node(tree, 1, 1, 1.0, 1.0)
    nodes = np.array([0, child], dtype=np.int64)
    actions = np.array([1, child * N_ACTIONS + 2], dtype=np.int64)
    discount = 0.9
    root_returns, child_returns = [], []
    for _ in range(50):
        rewards, leaf = rng.normal(size=2), float(rng.normal())
        core.back_up(tree, nodes, actions, rewards, 2, leaf, discount)
        child_returns.append(rewards[1] + discount * leaf)
        root_returns.append(rewards[0] + discount * child_returns[-1])
    for ha, returns in ((1, root_returns), (child * N_ACTIONS + 2, child_returns)):
        assert tree.action_visits[ha] == 50
        assert tree.action_value[ha] == pytest.approx(np.mean(returns), abs=1e-12)
        assert tree.action_spread[ha] == pytest.approx(np.var(returns) * 50, rel=1e-10)
    assert tree.node_visits[:2].tolist() == [50, 50]


def test_a_searchs_standard_errors_follow_from_its_visits_and_spread() -> None:
    config = EpisodeConfig(policy="pomcp")
    path = turn_path("right")
    tree = search_tree(six_track_belief(path, config), path, config, seed=4, queries=300)
    se = tree.se
    assert se.shape == tree.q.shape == tree.spread.shape
    visited = tree.n > 1
    assert visited[0].any()  # the root's actions were tried more than once
    expected = np.sqrt(tree.spread[visited] / (tree.n[visited] - 1) / tree.n[visited])
    np.testing.assert_allclose(se[visited], expected, rtol=1e-12)
    assert np.isinf(se[~visited]).all()
