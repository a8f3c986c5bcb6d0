"""The search core both planners share: a struct-of-arrays tree of observation and action nodes,
UCB1 selection, the progressive-widening test, the back-up and the root's action choice.

The shape follows POMCPOW.jl's solver2.jl: an observation ("history") node h and its action nodes
h * n_actions + a, grown only by `add_root` and `add_node`; a simulation descends by UCB1, widens an action node's
observation children while children <= k N(h, a)^alpha, and backs its discounted return up the
path. What each search keeps beside this tree (POMCP-DPW: the one state a child holds;
POMCPOW: a child's weighted particles), how it picks an existing child, and which random numbers
it draws stay in pomcp_search.py and pomcpow_search.py. So the core draws nothing: where a choice
is random (an untried action), the search draws the uniform from its own generator and hands it in.

Observation node h (index into the node_* arrays; node 0 is the root, the current belief):
    node_visits[h]       N(h)
    node_depth[h]        steps from the root
    node_ego[h]          the ego's s, v at h (deterministic given the path of actions)
    node_next_sibling[h] next child of the same action node (-1: last)
Action node ha = h * n_actions + a (all actions of a node exist as soon as the node does):
    action_visits[ha]    N(h, a)
    action_value[ha]     Q(h, a), the running mean of the discounted returns through (h, a)
    action_spread[ha]    the returns' sum of squared deviations from Q(h, a) (Welford)
    action_children[ha], action_first_child[ha]

The selection kernels take the three arrays they read rather than the tree: numba reference-counts
every array of a struct handed to a call, and selection runs at every step of every descent.
A search may declare some actions the same as others at a node (POMCPOW: braking at rest is
holding); `distinct` is a bit mask of the actions that stand for themselves (bit a: action a).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from intersect.planner.budget import NO_NODE

EGO_S, EGO_V = 0, 1  # columns of Tree.node_ego


class Tree(NamedTuple):
    """The shared tree (see the module docstring), a namedtuple numba compiles as a struct."""

    count: np.ndarray  # [observation nodes in use]
    node_visits: np.ndarray
    node_depth: np.ndarray
    node_ego: np.ndarray  # (nodes, 2): the ego's s, v
    node_next_sibling: np.ndarray
    action_visits: np.ndarray
    action_value: np.ndarray
    action_spread: np.ndarray
    action_children: np.ndarray
    action_first_child: np.ndarray


@njit(cache=True)
def new_tree(nodes: int, n_actions: int) -> Tree:
    """An empty tree with room for `nodes` observation nodes (the root not yet added)."""
    return Tree(
        count=np.zeros(1, dtype=np.int64),
        node_visits=np.zeros(nodes, dtype=np.int64),
        node_depth=np.zeros(nodes, dtype=np.int64),
        node_ego=np.zeros((nodes, 2)),
        node_next_sibling=np.full(nodes, NO_NODE, dtype=np.int64),
        action_visits=np.zeros(nodes * n_actions, dtype=np.int64),
        action_value=np.zeros(nodes * n_actions),
        action_spread=np.zeros(nodes * n_actions),
        action_children=np.zeros(nodes * n_actions, dtype=np.int64),
        action_first_child=np.full(nodes * n_actions, NO_NODE, dtype=np.int64),
    )


@njit(cache=True, inline="always")
def add_root(tree: Tree, ego_s: float, ego_v: float) -> int:
    """The root, node 0: the current belief, the ego at s, v."""
    tree.count[0] = 1
    tree.node_depth[0] = 0
    tree.node_ego[0, EGO_S] = ego_s
    tree.node_ego[0, EGO_V] = ego_v
    return 0


@njit(cache=True, inline="always")
def add_node(tree: Tree, parent_action: int, depth: int, ego_s: float, ego_v: float) -> int:
    """A new observation node, the newest child of action node `parent_action`.

    Straight-line code (the root has its own `add_root`): numba then drops the reference counting
    of the tree's arrays that inlining it would otherwise add at every new node."""
    h = tree.count[0]
    tree.count[0] += 1
    tree.node_depth[h] = depth
    tree.node_ego[h, EGO_S] = ego_s
    tree.node_ego[h, EGO_V] = ego_v
    tree.node_next_sibling[h] = tree.action_first_child[parent_action]
    tree.action_first_child[parent_action] = h
    tree.action_children[parent_action] += 1
    return h


@njit(cache=True, inline="always")
def widens(tree: Tree, ha: int, k: float, alpha: float) -> bool:
    """Progressive widening: (h, a) takes a new observation child while children <= k N(h, a)^alpha."""
    return tree.action_children[ha] <= k * tree.action_visits[ha] ** alpha


@njit(cache=True, inline="always")
def untried_count(action_visits: np.ndarray, base: int, n_actions: int, distinct: int) -> int:
    """How many distinct actions of the node whose action nodes start at `base` were never tried."""
    untried = 0
    for a in range(n_actions):
        if (distinct >> a) & 1 and action_visits[base + a] == 0:
            untried += 1
    return untried


@njit(cache=True, inline="always")
def nth_untried(action_visits: np.ndarray, base: int, n_actions: int, distinct: int, pick: int) -> int:
    """The `pick`-th (from 0) distinct untried action, in the actions' order."""
    chosen = 0
    for a in range(n_actions):
        if (distinct >> a) & 1 and action_visits[base + a] == 0:
            if pick == 0:
                chosen = a
                break
            pick -= 1
    return chosen


@njit(cache=True, inline="always")
def ucb_best(node_visits: int, action_visits: np.ndarray, action_value: np.ndarray, base: int, n_actions: int,
             distinct: int, exploration: float) -> int:
    """UCB1 over the distinct actions, all tried: argmax Q(h, a) + c sqrt(ln N(h) / N(h, a)) with the
    node's own count N(h) (ties: the first)."""
    log_n = math.log(max(node_visits, 1))
    best_a = 0
    best = -math.inf
    for a in range(n_actions):
        if not (distinct >> a) & 1:
            continue
        score = action_value[base + a] + exploration * math.sqrt(log_n / action_visits[base + a])
        if score > best:
            best = score
            best_a = a
    return best_a


@njit(cache=True, inline="always")
def back_up(tree: Tree, nodes: np.ndarray, actions: np.ndarray, rewards: np.ndarray, steps: int, leaf_value: float,
            discount: float) -> None:
    """Back up one simulation's `steps` steps, the last first: the return G = r + discount G through
    (nodes[i], actions[i]) updates N(h, a), the running mean Q(h, a) and its spread, and N(h)."""
    value = leaf_value
    for i in range(steps - 1, -1, -1):
        value = rewards[i] + discount * value
        ha = actions[i]
        tree.action_visits[ha] += 1
        delta = value - tree.action_value[ha]
        tree.action_value[ha] += delta / tree.action_visits[ha]
        tree.action_spread[ha] += delta * (value - tree.action_value[ha])
        tree.node_visits[nodes[i]] += 1


def per_action(values: np.ndarray, nodes: int, n_actions: int) -> np.ndarray:
    """An action array of the tree as (nodes, n_actions), cut to the nodes in use (a copy)."""
    return values[:nodes * n_actions].reshape(nodes, n_actions).copy()


def standard_errors(visits: np.ndarray, spread: np.ndarray) -> np.ndarray:
    """The standard error of each Q from its returns' spread (inf below two visits)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(visits > 1, np.sqrt(spread / np.maximum(visits - 1, 1) / np.maximum(visits, 1)), np.inf)


def best_tried(q: np.ndarray, tried: np.ndarray) -> int:
    """The root's decision: argmax Q over the `tried` actions (ties: the first, the strongest brake)."""
    return int(np.argmax(np.where(tried, q, -np.inf)))
