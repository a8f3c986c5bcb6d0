"""POMCPOW (Sunberg and Kochenderfer, ICAPS 2018) over the reactive driver model, compiled.

Unlike POMCP with progressive widening (pomcp_search.py), an observation node holds a weighted particle
belief: every simulation that passes through action node (h, a) steps its own state, and the
successor joins the chosen child's particles weighted by the density of the child's observation
given it, Z(o | s'); descending further, the state is resampled from the child's particles by
weight. So a node's belief grows with its visits instead of collapsing to the one state that
first generated it.

One simulation (iterative; d counts steps from the root):
1. sample a state from the root belief (traffic.sample_state);
2. at node h: UCB1 over the node's distinct actions (braking at rest is holding at rest: such
   actions share one value, `canonical`), untried first in random order; step the model s -> s';
3. observation widening: while children(h, a) <= k N(h, a)^alpha, s' generates a new child with
   its observation (M = 1); otherwise a child is picked with probability M / sum M;
4. s' joins the child's particles with weight Z(o_child | s'), with the reward and terminal flag of
   its own transition;
5. a new child: the TTC rollout for the remaining depth (then the value beyond the horizon) and stop;
   an existing child: resample a particle by weight, take its reward, continue from it (stop if it
   was terminal); at the depth limit, the value beyond the horizon;
6. back up G = r + gamma G along the path: N(h), N(h, a), Q(h, a) as running means.

The tree is a struct of arrays (`Tree`, a namedtuple numba compiles as a struct), preallocated for
`queries + 1` observation nodes and `queries * depth` particles (each simulation adds at most one
node and one particle per step), grown by small mutators (`add_node`, `add_particle`). Particles are
the cars' lane states; the ego's state is the same for every particle of a node (its dynamics are
deterministic), so it is stored per node.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from intersect.planner.budget import NO_NODE, Budget
from intersect.planner.traffic import (
    CAR_SIZE,
    Scene,
    observation_weight,
    observe,
    progress_value,
    rollout,
    sample_state,
    step,
)

NODES, PARTICLES = 0, 1  # indices into Tree.count


class Tree(NamedTuple):
    """POMCPOW's tree. Observation node h; action node h * n_actions + a; particle p."""

    count: np.ndarray  # [nodes, particles] in use
    node_visits: np.ndarray  # N(h)
    node_depth: np.ndarray
    node_ego: np.ndarray  # (nodes, 2): the ego's s, v at h
    node_observation: np.ndarray  # (nodes, cars, 2): the observation that made h
    node_next_sibling: np.ndarray
    node_first_particle: np.ndarray
    node_weight: np.ndarray  # sum of the particles' weights
    action_visits: np.ndarray  # N(h, a)
    action_value: np.ndarray  # Q(h, a)
    action_spread: np.ndarray  # sum of squared deviations of the returns from Q(h, a) (Welford)
    action_children: np.ndarray
    action_first_child: np.ndarray
    particle_cars: np.ndarray  # (particles, cars, CAR_SIZE)
    particle_reward: np.ndarray  # reward of the transition that made the particle
    particle_terminal: np.ndarray
    particle_weight: np.ndarray  # Z(o_node | particle)
    particle_next: np.ndarray


@njit(cache=True)
def new_tree(queries: int, depth: int, n_actions: int, n_cars: int) -> Tree:
    nodes, particles = queries + 1, queries * depth + 1
    return Tree(
        count=np.zeros(2, dtype=np.int64),
        node_visits=np.zeros(nodes, dtype=np.int64),
        node_depth=np.zeros(nodes, dtype=np.int64),
        node_ego=np.zeros((nodes, 2)),
        node_observation=np.zeros((nodes, n_cars, 2)),
        node_next_sibling=np.full(nodes, NO_NODE, dtype=np.int64),
        node_first_particle=np.full(nodes, NO_NODE, dtype=np.int64),
        node_weight=np.zeros(nodes),
        action_visits=np.zeros(nodes * n_actions, dtype=np.int64),
        action_value=np.zeros(nodes * n_actions),
        action_spread=np.zeros(nodes * n_actions),
        action_children=np.zeros(nodes * n_actions, dtype=np.int64),
        action_first_child=np.full(nodes * n_actions, NO_NODE, dtype=np.int64),
        particle_cars=np.empty((particles, n_cars, CAR_SIZE)),
        particle_reward=np.zeros(particles),
        particle_terminal=np.zeros(particles, dtype=np.bool_),
        particle_weight=np.zeros(particles),
        particle_next=np.full(particles, NO_NODE, dtype=np.int64),
    )


@njit(cache=True, inline="always")
def add_node(tree: Tree, parent_action: int, ego_s: float, ego_v: float, depth: int) -> int:
    """A new observation child of action node `parent_action` (-1: the root)."""
    h = tree.count[NODES]
    tree.count[NODES] += 1
    tree.node_depth[h] = depth
    tree.node_ego[h, 0], tree.node_ego[h, 1] = ego_s, ego_v
    if parent_action >= 0:
        tree.node_next_sibling[h] = tree.action_first_child[parent_action]
        tree.action_first_child[parent_action] = h
        tree.action_children[parent_action] += 1
    return h


@njit(cache=True, inline="always")
def add_particle(tree: Tree, h: int, cars: np.ndarray, reward: float, terminal: bool,
                 weight: float) -> int:
    p = tree.count[PARTICLES]
    tree.count[PARTICLES] += 1
    tree.particle_cars[p] = cars
    tree.particle_reward[p], tree.particle_terminal[p], tree.particle_weight[p] = reward, terminal, weight
    tree.particle_next[p] = tree.node_first_particle[h]
    tree.node_first_particle[h] = p
    tree.node_weight[h] += weight
    return p


@njit(cache=True, inline="always")
def pick_child(tree: Tree, ha: int) -> int:
    """An existing child of (h, a) with probability M / sum M; every M is 1 (continuous
    observations never repeat), so uniformly."""
    pick = int(np.random.random() * tree.action_children[ha])
    child = tree.action_first_child[ha]
    for _ in range(pick):
        child = tree.node_next_sibling[child]
    return child


@njit(cache=True, inline="always")
def pick_particle(tree: Tree, h: int) -> int:
    """A particle of node h with probability weight / sum of weights (the newest if all are 0)."""
    p = tree.node_first_particle[h]
    total = tree.node_weight[h]
    if total <= 0.0:
        return p
    target = np.random.random() * total
    while True:
        target -= tree.particle_weight[p]
        if target < 0.0 or tree.particle_next[p] == NO_NODE:
            return p
        p = tree.particle_next[p]


@njit(cache=True)
def canonical(action: int, accel: float, ego_v: float, v_max: float, rest: int, cruise: int) -> int:
    """The action whose value stands for `action` (of acceleration `accel`) at speed ego_v: at rest
    every braking action holds (rest), at the speed limit every accelerating one cruises (cruise)."""
    if ego_v <= 1e-9 and accel <= 0.0 and rest >= 0:
        return rest
    if ego_v >= v_max - 1e-9 and accel >= 0.0 and cruise >= 0:
        return cruise
    return action


@njit(cache=True, inline="always")
def select_action(tree: Tree, h: int, scene: Scene, exploration: float, rest: int, cruise: int) -> int:
    """UCB1 over the node's distinct actions, untried ones first in random order."""
    actions = scene.actions[:, 0]
    n_actions = actions.shape[0]
    base = h * n_actions
    ego_v, v_max = tree.node_ego[h, 1], scene.v_max
    untried = 0
    for a in range(n_actions):
        if canonical(a, actions[a], ego_v, v_max, rest, cruise) == a and tree.action_visits[base + a] == 0:
            untried += 1
    if untried > 0:
        pick = int(np.random.random() * untried)
        for a in range(n_actions):
            if canonical(a, actions[a], ego_v, v_max, rest, cruise) == a and tree.action_visits[base + a] == 0:
                if pick == 0:
                    return a
                pick -= 1
    log_n = math.log(max(tree.node_visits[h], 1))
    best_a, best = 0, -math.inf
    for a in range(n_actions):
        if canonical(a, actions[a], ego_v, v_max, rest, cruise) != a:
            continue
        score = tree.action_value[base + a] + exploration * math.sqrt(log_n / tree.action_visits[base + a])
        if score > best:
            best, best_a = score, a
    return best_a


@njit(cache=True)
def search(scene: Scene, budget: Budget, means: np.ndarray, factors: np.ndarray, desired: np.ndarray,
           ego: np.ndarray, rest: int, cruise: int) -> Tree:
    """Grow a tree of `budget.queries` simulations from the belief (means, factors: per car the
    Gaussian over [u, v, a]; desired: [mean, spread] of desired speeds; ego: [s, v])."""
    np.random.seed(budget.seed)
    n_actions, n_cars, depth = scene.actions.shape[0], means.shape[0], budget.depth
    tree = new_tree(budget.queries, depth, n_actions, n_cars)
    add_node(tree, NO_NODE, ego[0], ego[1], 0)
    cars = np.empty((n_cars, CAR_SIZE))
    path_nodes = np.empty(depth + 1, dtype=np.int64)
    path_actions = np.empty(depth + 1, dtype=np.int64)
    path_rewards = np.empty(depth + 1)
    for _ in range(budget.queries):
        sample_state(scene, means, factors, desired, cars)
        h, d, steps, leaf = 0, 0, 0, 0.0
        terminal = False
        while d < depth:
            s, v = tree.node_ego[h, 0], tree.node_ego[h, 1]
            a = select_action(tree, h, scene, budget.exploration, rest, cruise)
            ha = h * n_actions + a
            s_next, v_next, reward, ended = step(scene, cars, s, v, a)
            widen = tree.action_children[ha] <= budget.obs_k * tree.action_visits[ha] ** budget.obs_alpha
            if widen:
                child = add_node(tree, ha, s_next, v_next, d + 1)
                observe(scene, cars, s_next, tree.node_observation[child])
            else:
                child = pick_child(tree, ha)
            weight = observation_weight(scene, cars, s_next, tree.node_observation[child])
            add_particle(tree, child, cars, reward, ended, weight)
            path_nodes[steps], path_actions[steps] = h, ha
            if widen:
                path_rewards[steps] = reward
                steps += 1
                if not ended:
                    leaf = rollout(scene, cars, s_next, v_next, depth - (d + 1))
                terminal = True
                break
            p = pick_particle(tree, child)
            path_rewards[steps] = tree.particle_reward[p]
            steps += 1
            if tree.particle_terminal[p]:
                terminal = True
                break
            cars[:, :] = tree.particle_cars[p]
            h = child
            d += 1
        if not terminal:
            leaf = progress_value(scene, tree.node_ego[h, 0], tree.node_ego[h, 1])
        value = leaf
        for i in range(steps - 1, -1, -1):
            value = path_rewards[i] + scene.discount * value
            ha = path_actions[i]
            tree.action_visits[ha] += 1
            delta = value - tree.action_value[ha]
            tree.action_value[ha] += delta / tree.action_visits[ha]
            tree.action_spread[ha] += delta * (value - tree.action_value[ha])
            tree.node_visits[path_nodes[i]] += 1
    return tree


@dataclass(frozen=True)
class RootEstimate:
    """What the search says at the root: per configured action its Q, N and canonical action."""

    q: np.ndarray
    n: np.ndarray
    se: np.ndarray  # standard error of each Q (inf below two visits)
    canonical: np.ndarray  # the action whose value each action shares (itself if distinct)
    nodes: int
    particles: int
    max_depth: int

    def best_action(self, accelerations: np.ndarray, margin: float, tolerance: float, prefer_slower: bool,
                    allowed: np.ndarray | None = None) -> int:
        """argmax Q over the distinct tried actions (those `allowed`, when given: their canonical
        actions stand for them); but among the actions whose Q is within
        `tolerance` of it (values that differ by less than is worth acting on), or before the
        junction within `margin` standard errors of it (values the search cannot tell apart), the
        slowest when `prefer_slower` (before the junction: no creeping in on flat values), else the
        fastest (inside it: no stopping in other drivers' way)."""
        tried = (self.n > 0) & (self.canonical == np.arange(len(self.q)))
        if allowed is not None:
            tried &= np.isin(np.arange(len(self.q)), self.canonical[allowed])
        best = int(np.argmax(np.where(tried, self.q, -np.inf)))
        if margin <= 0.0 and tolerance <= 0.0:
            return best
        gap = self.q[best] - self.q
        # The standard errors widen ties only towards the slower actions: a noisy estimate never
        # licenses going faster than the best estimate says.
        noise = margin * np.sqrt(self.se**2 + self.se[best] ** 2) if prefer_slower else 0.0
        ties = tried & (gap <= np.maximum(noise, tolerance))
        ties[best] = True
        order = np.where(ties, accelerations, np.inf if prefer_slower else -np.inf)
        return int(np.argmin(order) if prefer_slower else np.argmax(order))


def rest_and_cruise(actions: np.ndarray, costs: np.ndarray) -> tuple[int, int]:
    """The cheapest non-positive action (standing for every braking action at rest) and the
    cheapest non-negative one (for every accelerating action at the speed limit); -1 if none."""
    def cheapest(mask: np.ndarray) -> int:
        return int(np.argmax(np.where(mask, costs, -np.inf))) if mask.any() else -1

    return cheapest(actions <= 0.0), cheapest(actions >= 0.0)


def root_estimate(tree: Tree, scene: Scene, ego_v: float, rest: int, cruise: int) -> RootEstimate:
    n_actions = len(scene.actions)
    mapping = np.array([canonical(a, float(scene.actions[a, 0]), ego_v, scene.v_max, rest, cruise)
                        for a in range(n_actions)])
    q = tree.action_value[:n_actions][mapping]
    visits = tree.action_visits[:n_actions][mapping]
    spread = tree.action_spread[:n_actions][mapping]
    with np.errstate(divide="ignore", invalid="ignore"):
        se = np.where(visits > 1, np.sqrt(spread / np.maximum(visits - 1, 1) / np.maximum(visits, 1)), np.inf)
    n = np.where(mapping == np.arange(n_actions), tree.action_visits[:n_actions], 0)
    nodes = int(tree.count[NODES])
    return RootEstimate(q=q.copy(), n=n.copy(), se=se, canonical=mapping, nodes=nodes,
                        particles=int(tree.count[PARTICLES]), max_depth=int(tree.node_depth[:nodes].max()))
