"""POMCP with progressive widening on the observation children (Section III, Table II), compiled.

The tree (`Tree`, a namedtuple numba compiles as a struct) is a set of parallel arrays preallocated
for `queries + 1` observation ("history") nodes: every query adds at most one observation node (the
leaf it creates), so the bound is exact. It grows only through its small mutators (`new_tree`,
`add_child`, `back_up`; `pick_child` reads it), as POMCPOW.jl's tree.jl and MCTS.jl's
dpw_types.jl keep theirs.

Observation node h (index into the node_* arrays; node 0 is the root, the current belief):
    node_visits[h]     N(h)
    node_depth[h]      steps from the root
    node_generated[h]  M(hao): how many times the transition generated this child's observation
    node_reward[h]     reward of the transition (parent state, action, this child's state)
    node_terminal[h]   the transition ended the episode (collision or crossing)
    node_ego[h], node_cars[h], node_models[h]   the successor state stored with the child
    node_observation[h]  the generated observation [x, y, speed] per car
    node_next_sibling[h] next child of the same action node (-1: last)
Action node ha = h * n_actions + a (all actions of a node exist as soon as the node does):
    action_visits[ha]  N(h, a)
    action_value[ha]   Q(h, a), the running mean of the discounted returns through (h, a)
    action_children[ha]  number of observation children
    action_first_child[ha], action_generated[ha] (sum of the children's M)

One query (iterative, no recursion):
1. sample a state from the belief (per track a Gaussian sample and a model from mu);
2. descend: at node h of depth d < depth, pick a by UCB1, Q + c sqrt(ln N(h) / N(h, a)), untried
   actions first (in random order); then progressive widening on (h, a): if
   children <= k N(h, a)^alpha, step the generative model from the current state, generate an
   observation and add it as a NEW child (M = 1), then run the TTC rollout from the new child for
   the REMAINING depth - (d + 1) steps and stop descending; otherwise pick an existing child with
   probability M(child) / sum M, continue from the state stored in that child with its reward;
3. back up: G = r_d + gamma * G from the leaf up (discount applied once per step), updating
   N(h, a), Q(h, a) and N(h) along the path.

With continuous observations a generated observation never equals an existing one, so every
generation makes a new child holding one state (the "belief collapse" of POMCP-DPW, see
docs/planner.md); M is kept anyway so revisits follow the generation counts, not visit counts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from intersect.planner.budget import NO_NODE, Budget
from intersect.planner.model import (
    STATE_SIZE,
    Model,
    RootBelief,
    ego_pose,
    observe,
    rollout,
    sample_initial_state,
    simulate,
)
from intersect.planner.rng import RngState, seeded, uniform

EGO_S, EGO_V = 0, 1  # columns of Tree.node_ego


class Tree(NamedTuple):
    """POMCP-DPW's tree (see the module docstring). Observation node h; action node h * n_actions + a."""

    count: np.ndarray  # [observation nodes in use]
    node_visits: np.ndarray
    node_depth: np.ndarray
    node_generated: np.ndarray
    node_reward: np.ndarray
    node_terminal: np.ndarray
    node_ego: np.ndarray  # (nodes, 2): the ego's s, v
    node_cars: np.ndarray  # (nodes, cars, STATE_SIZE)
    node_models: np.ndarray  # (nodes, cars)
    node_observation: np.ndarray  # (nodes, cars, 3)
    node_next_sibling: np.ndarray
    action_visits: np.ndarray
    action_value: np.ndarray
    action_children: np.ndarray
    action_first_child: np.ndarray
    action_generated: np.ndarray


@njit(cache=True)
def new_tree(queries: int, n_actions: int, n_cars: int) -> Tree:
    """An empty tree for `queries` queries, holding only the root (node 0)."""
    nodes = queries + 1
    return Tree(
        count=np.ones(1, dtype=np.int64),
        node_visits=np.zeros(nodes, dtype=np.int64),
        node_depth=np.zeros(nodes, dtype=np.int64),
        node_generated=np.zeros(nodes, dtype=np.int64),
        node_reward=np.zeros(nodes),
        node_terminal=np.zeros(nodes, dtype=np.bool_),
        node_ego=np.zeros((nodes, 2)),
        node_cars=np.zeros((nodes, n_cars, STATE_SIZE)),
        node_models=np.zeros((nodes, n_cars), dtype=np.int64),
        node_observation=np.zeros((nodes, n_cars, 3)),
        node_next_sibling=np.full(nodes, NO_NODE, dtype=np.int64),
        action_visits=np.zeros(nodes * n_actions, dtype=np.int64),
        action_value=np.zeros(nodes * n_actions),
        action_children=np.zeros(nodes * n_actions, dtype=np.int64),
        action_first_child=np.full(nodes * n_actions, NO_NODE, dtype=np.int64),
        action_generated=np.zeros(nodes * n_actions, dtype=np.int64),
    )


@njit(cache=True, inline="always")
def add_child(tree: Tree, ha: int, depth: int, ego_s: float, ego_v: float, reward: float, terminal: bool,
              cars: np.ndarray, models: np.ndarray) -> int:
    """A new observation child of action node ha (generated once), holding the successor state and
    the transition's reward; its observation is left for the caller to draw."""
    child = tree.count[0]
    tree.count[0] += 1
    tree.node_depth[child] = depth
    tree.node_generated[child] = 1
    tree.node_reward[child] = reward
    tree.node_terminal[child] = terminal
    tree.node_ego[child, EGO_S] = ego_s
    tree.node_ego[child, EGO_V] = ego_v
    for i in range(cars.shape[0]):  # element by element: a slice assignment would allocate (numba's overlap check)
        tree.node_models[child, i] = models[i]
        for r in range(STATE_SIZE):
            tree.node_cars[child, i, r] = cars[i, r]
    tree.node_next_sibling[child] = tree.action_first_child[ha]
    tree.action_first_child[ha] = child
    tree.action_children[ha] += 1
    tree.action_generated[ha] += 1
    return child


@njit(cache=True, inline="always")
def pick_child(tree: Tree, ha: int, rng: RngState) -> tuple[int, RngState]:
    """An existing child of ha, chosen in proportion to how often it was generated."""
    u, rng = uniform(rng)
    pick = u * tree.action_generated[ha]
    child = tree.action_first_child[ha]
    while True:
        pick -= tree.node_generated[child]
        if pick < 0.0 or tree.node_next_sibling[child] == NO_NODE:
            return child, rng
        child = tree.node_next_sibling[child]


@njit(cache=True, inline="always")
def back_up(tree: Tree, nodes: np.ndarray, actions: np.ndarray, rewards: np.ndarray, steps: int, leaf_value: float,
            discount: float) -> None:
    """Back up one query's `steps` steps, the last first: the return G = r + discount G through
    (nodes[i], actions[i]) updates N(h, a), the running mean Q(h, a) and N(h)."""
    value = leaf_value
    for i in range(steps - 1, -1, -1):
        value = rewards[i] + discount * value
        ha = actions[i]
        tree.action_visits[ha] += 1
        tree.action_value[ha] += (value - tree.action_value[ha]) / tree.action_visits[ha]
        tree.node_visits[nodes[i]] += 1


@njit(cache=True)
def select_action(node_visits: np.ndarray, action_visits: np.ndarray, action_value: np.ndarray, h: int,
                  n_actions: int, exploration: float, rng: RngState) -> tuple[int, RngState]:
    """UCB1 at node h with the node's own visit count; untried actions first, in random order.

    It takes the three arrays of the tree it reads, not the tree: numba reference-counts every
    array of a struct handed to a call, and this call is made at every step of every descent.
    """
    base = h * n_actions
    untried = 0
    for a in range(n_actions):
        if action_visits[base + a] == 0:
            untried += 1
    if untried > 0:
        u, rng = uniform(rng)
        pick = int(u * untried)
        for a in range(n_actions):
            if action_visits[base + a] == 0:
                if pick == 0:
                    return a, rng
                pick -= 1
    log_n = math.log(node_visits[h])
    best_a = 0
    best = -math.inf
    for a in range(n_actions):
        n = action_visits[base + a]
        score = action_value[base + a] + exploration * math.sqrt(log_n / n)
        if score > best:
            best = score
            best_a = a
    return best_a, rng


@njit(cache=True)
def search(model: Model, root: RootBelief, budget: Budget) -> Tree:
    """Grow a tree of `budget.queries` queries from the belief `root` (see the module docstring)."""
    rng = seeded(budget.seed)
    n_actions = model.actions.shape[0]
    n_cars = root.track_mean.shape[0]
    depth = budget.depth
    tree = new_tree(budget.queries, n_actions, n_cars)

    cars = np.empty((n_cars, STATE_SIZE))
    models = np.empty(n_cars, dtype=np.int64)
    path_nodes = np.empty(depth + 1, dtype=np.int64)
    path_actions = np.empty(depth + 1, dtype=np.int64)
    path_rewards = np.empty(depth + 1)
    start = ego_pose(model.path, root.ego_s, model.ego_length)

    for _ in range(budget.queries):
        rng = sample_initial_state(root, cars, models, rng)
        s, v = root.ego_s, root.ego_v
        h = 0
        d = 0
        steps = 0
        leaf_value = 0.0
        while d < depth:
            a, rng = select_action(tree.node_visits, tree.action_visits, tree.action_value, h, n_actions,
                                   budget.exploration, rng)
            ha = h * n_actions + a
            path_nodes[steps] = h
            path_actions[steps] = ha
            if tree.action_children[ha] <= budget.obs_k * tree.action_visits[ha] ** budget.obs_alpha:
                # widen: a new observation child from this state
                pose = ego_pose(model.path, s, model.ego_length) if d > 0 else start
                pose, v, reward, terminal, rng = simulate(model, cars, models, pose, v, 1, a, rng)
                child = add_child(tree, ha, d + 1, pose.s, v, reward, terminal, cars, models)
                rng = observe(model, cars, tree.node_observation[child], rng)
                path_rewards[steps] = reward
                steps += 1
                if not terminal:
                    leaf_value, rng = rollout(model, cars, models, pose, v, depth - (d + 1), rng)
                break
            child, rng = pick_child(tree, ha, rng)
            path_rewards[steps] = tree.node_reward[child]
            steps += 1
            if tree.node_terminal[child]:
                break
            s = tree.node_ego[child, EGO_S]
            v = tree.node_ego[child, EGO_V]
            for i in range(n_cars):  # element by element, as in add_child
                models[i] = tree.node_models[child, i]
                for r in range(STATE_SIZE):
                    cars[i, r] = tree.node_cars[child, i, r]
            h = child
            d += 1

        back_up(tree, path_nodes, path_actions, path_rewards, steps, leaf_value, model.discount)
    return tree


@dataclass(frozen=True)
class SearchTree:
    """What `search` built, cut to the nodes used. Action arrays are (nodes, n_actions); row 0 is the root."""

    q: np.ndarray  # Q(h, a)
    n: np.ndarray  # N(h, a)
    children: np.ndarray  # observation children of (h, a)
    node_visits: np.ndarray  # N(h)
    node_depth: np.ndarray
    nodes: int
    max_depth: int

    @property
    def root_q(self) -> np.ndarray:
        return self.q[0]

    @property
    def root_n(self) -> np.ndarray:
        return self.n[0]

    def best_action(self) -> int:
        """argmax Q over the root's tried actions (ties: the first, i.e. the strongest brake)."""
        q = np.where(self.root_n > 0, self.root_q, -np.inf)
        return int(np.argmax(q))

    def root_value(self) -> float:
        """The root's running value estimate: the visit-weighted mean of Q(root, a)."""
        total = self.root_n.sum()
        return float((self.root_q * self.root_n).sum() / total) if total else 0.0


def run_search(model: Model, root: RootBelief, budget: Budget) -> SearchTree:
    """The compiled `search`, its tree cut to the nodes it used."""
    tree = search(model, root, budget)
    n_actions = model.actions.shape[0]
    nodes = int(tree.count[0])

    def per_action(values: np.ndarray) -> np.ndarray:
        return values[:nodes * n_actions].reshape(nodes, n_actions).copy()

    depth = tree.node_depth[:nodes].copy()
    return SearchTree(q=per_action(tree.action_value), n=per_action(tree.action_visits),
                      children=per_action(tree.action_children), node_visits=tree.node_visits[:nodes].copy(),
                      node_depth=depth, nodes=nodes, max_depth=int(depth.max()))
