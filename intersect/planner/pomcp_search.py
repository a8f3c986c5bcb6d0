"""POMCP with progressive widening on the observation children (Section III, Table II), compiled.

The tree is the shared core's (tree.Tree: N(h), depth, the ego's s and v, siblings; N(h, a),
Q(h, a), children), preallocated for `queries + 1` observation ("history") nodes: every query adds
at most one observation node (the leaf it creates), so the bound is exact. What POMCP-DPW adds
beside it (`Histories`, written by `keep_state`, read by `pick_child`), per observation node h:
    node_generated[h]  M(hao): how many times the transition generated this child's observation
    node_reward[h]     reward of the transition (parent state, action, this child's state)
    node_terminal[h]   the transition ended the episode (collision or crossing)
    node_cars[h], node_models[h]   the successor state stored with the child (the ego's: tree.node_ego)
    node_observation[h]  the generated observation [x, y, speed] per car
and per action node ha = h * n_actions + a: action_generated[ha], the sum of the children's M.
All random draws come from planner.rng's generator, one state threaded through the query.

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
from intersect.planner.tree import (
    EGO_S,
    EGO_V,
    Tree,
    add_node,
    add_root,
    back_up,
    best_tried,
    new_tree,
    nth_untried,
    per_action,
    standard_errors,
    ucb_best,
    untried_count,
    widens,
)


class Histories(NamedTuple):
    """What POMCP-DPW keeps per observation node beside the shared tree (tree.Tree): the one state
    the node holds and the transition into it, and per action node the sum of its children's M."""

    node_generated: np.ndarray  # M(hao)
    node_reward: np.ndarray
    node_terminal: np.ndarray
    node_cars: np.ndarray  # (nodes, cars, STATE_SIZE)
    node_models: np.ndarray  # (nodes, cars)
    node_observation: np.ndarray  # (nodes, cars, 3)
    action_generated: np.ndarray


@njit(cache=True)
def new_histories(nodes: int, n_actions: int, n_cars: int) -> Histories:
    return Histories(
        node_generated=np.zeros(nodes, dtype=np.int64),
        node_reward=np.zeros(nodes),
        node_terminal=np.zeros(nodes, dtype=np.bool_),
        node_cars=np.zeros((nodes, n_cars, STATE_SIZE)),
        node_models=np.zeros((nodes, n_cars), dtype=np.int64),
        node_observation=np.zeros((nodes, n_cars, 3)),
        action_generated=np.zeros(nodes * n_actions, dtype=np.int64),
    )


@njit(cache=True, inline="always")
def keep_state(histories: Histories, child: int, ha: int, reward: float, terminal: bool, cars: np.ndarray,
               models: np.ndarray) -> None:
    """What the new observation child of action node ha (generated once) holds: the successor state
    and the transition's reward; its observation is left for the caller to draw. It takes the
    histories alone (the tree's node is tree.add_node's): handed both structs, the inlined code
    reference-counted every array of both at every new node."""
    histories.node_generated[child] = 1
    histories.node_reward[child] = reward
    histories.node_terminal[child] = terminal
    for i in range(cars.shape[0]):  # element by element: a slice assignment would allocate (numba's overlap check)
        histories.node_models[child, i] = models[i]
        for r in range(STATE_SIZE):
            histories.node_cars[child, i, r] = cars[i, r]
    histories.action_generated[ha] += 1


@njit(cache=True, inline="always")
def pick_child(tree: Tree, histories: Histories, ha: int, rng: RngState) -> tuple[int, RngState]:
    """An existing child of ha, chosen in proportion to how often it was generated."""
    u, rng = uniform(rng)
    pick = u * histories.action_generated[ha]
    child = tree.action_first_child[ha]
    while True:
        pick -= histories.node_generated[child]
        if pick < 0.0 or tree.node_next_sibling[child] == NO_NODE:
            return child, rng
        child = tree.node_next_sibling[child]


@njit(cache=True)
def select_action(node_visits: np.ndarray, action_visits: np.ndarray, action_value: np.ndarray, h: int,
                  n_actions: int, exploration: float, rng: RngState) -> tuple[int, RngState]:
    """UCB1 at node h over all actions (tree.ucb_best), untried actions first in random order."""
    base = h * n_actions
    every = (1 << n_actions) - 1
    untried = untried_count(action_visits, base, n_actions, every)
    if untried > 0:
        u, rng = uniform(rng)
        return nth_untried(action_visits, base, n_actions, every, int(u * untried)), rng
    return ucb_best(node_visits[h], action_visits, action_value, base, n_actions, every, exploration), rng


@njit(cache=True)
def search(model: Model, root: RootBelief, budget: Budget) -> tuple[Tree, Histories]:
    """Grow a tree of `budget.queries` queries from the belief `root` (see the module docstring)."""
    rng = seeded(budget.seed)
    n_actions = model.actions.shape[0]
    n_cars = root.track_mean.shape[0]
    depth = budget.depth
    tree = new_tree(budget.queries + 1, n_actions)
    histories = new_histories(budget.queries + 1, n_actions, n_cars)
    add_root(tree, root.ego_s, root.ego_v)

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
            if widens(tree, ha, budget.obs_k, budget.obs_alpha):
                # widen: a new observation child from this state
                pose = ego_pose(model.path, s, model.ego_length) if d > 0 else start
                pose, v, reward, terminal, rng = simulate(model, cars, models, pose, v, 1, a, rng)
                child = add_node(tree, ha, d + 1, pose.s, v)
                keep_state(histories, child, ha, reward, terminal, cars, models)
                rng = observe(model, cars, histories.node_observation[child], rng)
                path_rewards[steps] = reward
                steps += 1
                if not terminal:
                    leaf_value, rng = rollout(model, cars, models, pose, v, depth - (d + 1), rng)
                break
            child, rng = pick_child(tree, histories, ha, rng)
            path_rewards[steps] = histories.node_reward[child]
            steps += 1
            if histories.node_terminal[child]:
                break
            s = tree.node_ego[child, EGO_S]
            v = tree.node_ego[child, EGO_V]
            for i in range(n_cars):  # element by element, as in keep_state
                models[i] = histories.node_models[child, i]
                for r in range(STATE_SIZE):
                    cars[i, r] = histories.node_cars[child, i, r]
            h = child
            d += 1

        back_up(tree, path_nodes, path_actions, path_rewards, steps, leaf_value, model.discount)
    return tree, histories


@dataclass(frozen=True)
class SearchTree:
    """What `search` built, cut to the nodes used. Action arrays are (nodes, n_actions); row 0 is the root."""

    q: np.ndarray  # Q(h, a)
    n: np.ndarray  # N(h, a)
    spread: np.ndarray  # the returns' sum of squared deviations from Q(h, a)
    children: np.ndarray  # observation children of (h, a)
    node_visits: np.ndarray  # N(h)
    node_depth: np.ndarray
    nodes: int
    max_depth: int

    @property
    def se(self) -> np.ndarray:
        """The standard error of each Q (inf below two visits), computed when asked: no decision
        reads it, and over every node it cost more than the rest of `run_search`'s cut."""
        return standard_errors(self.n, self.spread)

    @property
    def root_q(self) -> np.ndarray:
        return self.q[0]

    @property
    def root_n(self) -> np.ndarray:
        return self.n[0]

    def best_action(self) -> int:
        """argmax Q over the root's tried actions (ties: the first, i.e. the strongest brake)."""
        return best_tried(self.root_q, self.root_n > 0)

    def root_value(self) -> float:
        """The root's running value estimate: the visit-weighted mean of Q(root, a)."""
        total = self.root_n.sum()
        return float((self.root_q * self.root_n).sum() / total) if total else 0.0


def run_search(model: Model, root: RootBelief, budget: Budget) -> SearchTree:
    """The compiled `search`, its tree cut to the nodes it used."""
    tree, _ = search(model, root, budget)
    n_actions = model.actions.shape[0]
    nodes = int(tree.count[0])
    n = per_action(tree.action_visits, nodes, n_actions)
    depth = tree.node_depth[:nodes].copy()
    return SearchTree(q=per_action(tree.action_value, nodes, n_actions), n=n,
                      spread=per_action(tree.action_spread, nodes, n_actions),
                      children=per_action(tree.action_children, nodes, n_actions),
                      node_visits=tree.node_visits[:nodes].copy(), node_depth=depth, nodes=nodes,
                      max_depth=int(depth.max()))
