"""POMCP with progressive widening on the observation children (Section III, Table II), compiled.

The tree is a set of flat arrays preallocated for `queries + 1` observation ("history") nodes:
every query adds at most one observation node (the leaf it creates), so the bound is exact.

Observation node h (index into the node_* arrays; node 0 is the root, the current belief):
    node_visits[h]     N(h)
    node_depth[h]      steps from the root
    node_generated[h]  M(hao): how many times the transition generated this child's observation
    node_reward[h]     reward of the transition (parent state, action, this child's state)
    node_terminal[h]   the transition ended the episode (collision or crossing)
    node_ego_s/v[h], node_cars[h], node_models[h]   the successor state stored with the child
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

import numpy as np
from numba import njit

from intersect.planner.model import (
    P_DISCOUNT,
    P_SIGMA_P,
    P_SIGMA_V,
    STATE_SIZE,
    ModelArrays,
    observe,
    rollout,
    sample_initial_state,
    step_world,
    work_space,
)

NO_NODE = -1


@njit(cache=True)
def _select_action(h: int, n_actions: int, node_visits: np.ndarray, action_visits: np.ndarray,
                   action_value: np.ndarray, exploration: float) -> int:
    """UCB1 at node h with the node's own visit count; untried actions first, in random order."""
    base = h * n_actions
    untried = 0
    for a in range(n_actions):
        if action_visits[base + a] == 0:
            untried += 1
    if untried > 0:
        pick = int(np.random.random() * untried)
        for a in range(n_actions):
            if action_visits[base + a] == 0:
                if pick == 0:
                    return a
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
    return best_a


@njit(cache=True)
def search(queries: int, depth: int, exploration: float, pw_k: float, pw_alpha: float, seed: int,
           ego_s: float, ego_v: float, track_mean: np.ndarray, track_cov_factor: np.ndarray,
           track_mu: np.ndarray, path_s: np.ndarray, path_x: np.ndarray, path_y: np.ndarray,
           path_heading: np.ndarray, scalars: np.ndarray, actions: np.ndarray,
           action_cost: np.ndarray, rollout_actions: np.ndarray, transition: np.ndarray,
           noise_factor: np.ndarray, switching: np.ndarray, car_heading: np.ndarray,
           car_length: np.ndarray, car_width: np.ndarray):  # noqa: ANN201 (numba tuple)
    """Build a tree of `queries` queries from the belief; return its arrays (see module docstring).

    Returns (action_value, action_visits, action_children, node_visits, node_depth, node_count,
    max_depth), the action arrays indexed h * n_actions + a and cut to the nodes used.
    """
    np.random.seed(seed)
    n_actions = actions.shape[0]
    n_cars = track_mean.shape[0]
    max_nodes = queries + 1
    discount = scalars[P_DISCOUNT]
    sigma_p, sigma_v = scalars[P_SIGMA_P], scalars[P_SIGMA_V]

    node_visits = np.zeros(max_nodes, dtype=np.int64)
    node_depth = np.zeros(max_nodes, dtype=np.int64)
    node_generated = np.zeros(max_nodes, dtype=np.int64)
    node_reward = np.zeros(max_nodes)
    node_terminal = np.zeros(max_nodes, dtype=np.bool_)
    node_ego_s = np.zeros(max_nodes)
    node_ego_v = np.zeros(max_nodes)
    node_cars = np.zeros((max_nodes, n_cars, STATE_SIZE))
    node_models = np.zeros((max_nodes, n_cars), dtype=np.int64)
    node_observation = np.zeros((max_nodes, n_cars, 3))
    node_next_sibling = np.full(max_nodes, NO_NODE, dtype=np.int64)

    action_visits = np.zeros(max_nodes * n_actions, dtype=np.int64)
    action_value = np.zeros(max_nodes * n_actions)
    action_children = np.zeros(max_nodes * n_actions, dtype=np.int64)
    action_first_child = np.full(max_nodes * n_actions, NO_NODE, dtype=np.int64)
    action_generated = np.zeros(max_nodes * n_actions, dtype=np.int64)

    node_count = 1  # the root
    max_depth = 0

    cars = np.empty((n_cars, STATE_SIZE))
    models = np.empty(n_cars, dtype=np.int64)
    scratch = work_space(n_cars)
    corners = np.empty((2, 4, 2))
    path_nodes = np.empty(depth + 1, dtype=np.int64)
    path_actions = np.empty(depth + 1, dtype=np.int64)
    path_rewards = np.empty(depth + 1)

    for _ in range(queries):
        sample_initial_state(track_mean, track_cov_factor, track_mu, cars, models)
        s, v = ego_s, ego_v
        h = 0
        d = 0
        steps = 0
        leaf_value = 0.0
        while d < depth:
            a = _select_action(h, n_actions, node_visits, action_visits, action_value, exploration)
            ha = h * n_actions + a
            path_nodes[steps] = h
            path_actions[steps] = ha
            if action_children[ha] <= pw_k * action_visits[ha] ** pw_alpha:
                # widen: a new observation child from this state
                s, v, reward, terminal = step_world(
                    s, v, a, cars, models, path_s, path_x, path_y, path_heading, scalars, actions,
                    action_cost, transition, noise_factor, switching, car_heading, car_length,
                    car_width, scratch, corners)
                child = node_count
                node_count += 1
                node_depth[child] = d + 1
                node_generated[child] = 1
                node_reward[child] = reward
                node_terminal[child] = terminal
                node_ego_s[child] = s
                node_ego_v[child] = v
                node_cars[child] = cars
                node_models[child] = models
                observe(cars, sigma_p, sigma_v, node_observation[child])
                node_next_sibling[child] = action_first_child[ha]
                action_first_child[ha] = child
                action_children[ha] += 1
                action_generated[ha] += 1
                max_depth = max(max_depth, d + 1)
                path_rewards[steps] = reward
                steps += 1
                if not terminal:
                    leaf_value = rollout(s, v, cars, models, depth - (d + 1), path_s, path_x, path_y,
                                         path_heading, scalars, actions, action_cost, rollout_actions,
                                         transition, noise_factor, switching, car_heading,
                                         car_length, car_width, scratch, corners)
                break
            # revisit: an existing child, chosen in proportion to how often it was generated
            pick = np.random.random() * action_generated[ha]
            child = action_first_child[ha]
            while True:
                pick -= node_generated[child]
                if pick < 0.0 or node_next_sibling[child] == NO_NODE:
                    break
                child = node_next_sibling[child]
            path_rewards[steps] = node_reward[child]
            steps += 1
            if node_terminal[child]:
                break
            s = node_ego_s[child]
            v = node_ego_v[child]
            cars[:, :] = node_cars[child]
            models[:] = node_models[child]
            h = child
            d += 1

        value = leaf_value
        for i in range(steps - 1, -1, -1):
            value = path_rewards[i] + discount * value
            ha = path_actions[i]
            action_visits[ha] += 1
            action_value[ha] += (value - action_value[ha]) / action_visits[ha]
            node_visits[path_nodes[i]] += 1

    used = node_count * n_actions
    return (action_value[:used].copy(), action_visits[:used].copy(), action_children[:used].copy(),
            node_visits[:node_count].copy(), node_depth[:node_count].copy(), node_count, max_depth)


@dataclass(frozen=True)
class SearchTree:
    """What `search` built. Action arrays are (nodes, n_actions); row 0 is the root."""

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

    def best_action(self, allowed: np.ndarray | None = None) -> int:
        """argmax Q over the root's tried actions (ties: the first, i.e. the strongest brake),
        among the `allowed` ones when given (a boolean mask over the actions)."""
        tried = self.root_n > 0
        if allowed is not None and (tried & allowed).any():
            tried = tried & allowed
        q = np.where(tried, self.root_q, -np.inf)
        return int(np.argmax(q))

    def root_value(self) -> float:
        """The root's running value estimate: the visit-weighted mean of Q(root, a)."""
        total = self.root_n.sum()
        return float((self.root_q * self.root_n).sum() / total) if total else 0.0


def run_search(model: ModelArrays, queries: int, depth: int, exploration: float, pw_k: float,
               pw_alpha: float, seed: int) -> SearchTree:
    """Python entry to the compiled `search` for a `ModelArrays`."""
    m = model
    q, n, children, node_visits, node_depth, nodes, max_depth = search(
        queries, depth, exploration, pw_k, pw_alpha, seed, m.ego_s, m.ego_v, m.track_mean,
        m.track_cov_factor, m.track_mu, m.path_s, m.path_x, m.path_y, m.path_heading, m.scalars,
        m.actions, m.action_cost, m.rollout_actions, m.transition, m.noise_factor, m.switching,
        m.car_heading, m.car_length, m.car_width)
    n_actions = m.actions.shape[0]
    return SearchTree(q=q.reshape(-1, n_actions), n=n.reshape(-1, n_actions),
                      children=children.reshape(-1, n_actions), node_visits=node_visits,
                      node_depth=node_depth, nodes=int(nodes), max_depth=int(max_depth))
