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

The tree is the shared core's (tree.Tree: N(h), depth, the ego's s and v, siblings; N(h, a),
Q(h, a) and its spread, children), preallocated for `queries + 1` observation nodes. What POMCPOW
adds beside it (`Particles`, grown by `add_particle`): per node its observation and its particles'
total weight, and `queries * depth` particles (each simulation adds at most one per step), the
cars' lane states with the reward and terminal flag of the transition that made them. The ego's
state is the same for every particle of a node (its dynamics are deterministic), so it is the
tree's per node. Its random draws are numba's generator (np.random), as traffic/'s are, seeded
once per search.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from intersect.planner.budget import NO_NODE, Budget
from intersect.planner.traffic import (
    CAR_SIZE,
    RootBelief,
    Scene,
    observation_weight,
    observe,
    progress_value,
    rollout,
    sample_state,
    step,
)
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
    standard_errors,
    ucb_best,
    untried_count,
    widens,
)


class Particles(NamedTuple):
    """POMCPOW's weighted particles beside the shared tree: node h's observation and first particle;
    particle p's state and transition."""

    count: np.ndarray  # [particles in use]
    node_observation: np.ndarray  # (nodes, cars, 2): the observation that made h
    node_first_particle: np.ndarray
    node_weight: np.ndarray  # sum of the particles' weights
    particle_cars: np.ndarray  # (particles, cars, CAR_SIZE)
    particle_reward: np.ndarray  # reward of the transition that made the particle
    particle_terminal: np.ndarray
    particle_weight: np.ndarray  # Z(o_node | particle)
    particle_next: np.ndarray


@njit(cache=True)
def new_particles(nodes: int, particles: int, n_cars: int) -> Particles:
    return Particles(
        count=np.zeros(1, dtype=np.int64),
        node_observation=np.zeros((nodes, n_cars, 2)),
        node_first_particle=np.full(nodes, NO_NODE, dtype=np.int64),
        node_weight=np.zeros(nodes),
        particle_cars=np.empty((particles, n_cars, CAR_SIZE)),
        particle_reward=np.zeros(particles),
        particle_terminal=np.zeros(particles, dtype=np.bool_),
        particle_weight=np.zeros(particles),
        particle_next=np.full(particles, NO_NODE, dtype=np.int64),
    )


@njit(cache=True, inline="always")
def add_particle(particles: Particles, h: int, cars: np.ndarray, reward: float, terminal: bool,
                 weight: float) -> int:
    p = particles.count[0]
    particles.count[0] += 1
    particles.particle_cars[p] = cars
    particles.particle_reward[p], particles.particle_terminal[p] = reward, terminal
    particles.particle_weight[p] = weight
    particles.particle_next[p] = particles.node_first_particle[h]
    particles.node_first_particle[h] = p
    particles.node_weight[h] += weight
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
def pick_particle(particles: Particles, h: int) -> int:
    """A particle of node h with probability weight / sum of weights (the newest if all are 0)."""
    p = particles.node_first_particle[h]
    total = particles.node_weight[h]
    if total <= 0.0:
        return p
    target = np.random.random() * total
    while True:
        target -= particles.particle_weight[p]
        if target < 0.0 or particles.particle_next[p] == NO_NODE:
            return p
        p = particles.particle_next[p]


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
def distinct_actions(accelerations: np.ndarray, ego_v: float, v_max: float, rest: int, cruise: int) -> int:
    """The bit mask (tree.py) of the actions that stand for themselves at speed ego_v (`canonical`)."""
    distinct = 0
    for a in range(accelerations.shape[0]):
        if canonical(a, accelerations[a], ego_v, v_max, rest, cruise) == a:
            distinct |= 1 << a
    return distinct


@njit(cache=True, inline="always")
def select_action(tree: Tree, h: int, scene: Scene, exploration: float, rest: int, cruise: int) -> int:
    """UCB1 over the node's distinct actions (tree.ucb_best), untried ones first in random order."""
    n_actions = scene.actions.shape[0]
    base = h * n_actions
    distinct = distinct_actions(scene.actions[:, 0], tree.node_ego[h, EGO_V], scene.v_max, rest, cruise)
    untried = untried_count(tree.action_visits, base, n_actions, distinct)
    if untried > 0:
        return nth_untried(tree.action_visits, base, n_actions, distinct, int(np.random.random() * untried))
    return ucb_best(tree.node_visits[h], tree.action_visits, tree.action_value, base, n_actions, distinct,
                    exploration)


@njit(cache=True)
def search(scene: Scene, root: RootBelief, budget: Budget, rest: int, cruise: int) -> tuple[Tree, Particles]:
    """Grow a tree of `budget.queries` simulations from the belief `root` (see the module docstring)."""
    np.random.seed(budget.seed)
    n_actions, n_cars, depth = scene.actions.shape[0], root.means.shape[0], budget.depth
    tree = new_tree(budget.queries + 1, n_actions)
    particles = new_particles(budget.queries + 1, budget.queries * depth + 1, n_cars)
    add_root(tree, root.ego_s, root.ego_v)
    cars = np.empty((n_cars, CAR_SIZE))
    path_nodes = np.empty(depth + 1, dtype=np.int64)
    path_actions = np.empty(depth + 1, dtype=np.int64)
    path_rewards = np.empty(depth + 1)
    for _ in range(budget.queries):
        sample_state(scene, root.means, root.factors, root.desired, cars)
        h, d, steps, leaf = 0, 0, 0, 0.0
        terminal = False
        while d < depth:
            s, v = tree.node_ego[h, EGO_S], tree.node_ego[h, EGO_V]
            a = select_action(tree, h, scene, budget.exploration, rest, cruise)
            ha = h * n_actions + a
            s_next, v_next, reward, ended = step(scene, cars, s, v, a)
            widen = widens(tree, ha, budget.obs_k, budget.obs_alpha)
            if widen:
                child = add_node(tree, ha, d + 1, s_next, v_next)
                observe(scene, cars, s_next, particles.node_observation[child])
            else:
                child = pick_child(tree, ha)
            weight = observation_weight(scene, cars, s_next, particles.node_observation[child])
            add_particle(particles, child, cars, reward, ended, weight)
            path_nodes[steps], path_actions[steps] = h, ha
            if widen:
                path_rewards[steps] = reward
                steps += 1
                if not ended:
                    leaf = rollout(scene, cars, s_next, v_next, depth - (d + 1))
                terminal = True
                break
            p = pick_particle(particles, child)
            path_rewards[steps] = particles.particle_reward[p]
            steps += 1
            if particles.particle_terminal[p]:
                terminal = True
                break
            cars[:, :] = particles.particle_cars[p]
            h = child
            d += 1
        if not terminal:
            leaf = progress_value(scene, tree.node_ego[h, EGO_S], tree.node_ego[h, EGO_V])
        back_up(tree, path_nodes, path_actions, path_rewards, steps, leaf, scene.discount)
    return tree, particles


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
        best = best_tried(self.q, tried)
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


def root_estimate(tree: Tree, particles: Particles, scene: Scene, ego_v: float, rest: int,
                  cruise: int) -> RootEstimate:
    n_actions = len(scene.actions)
    mapping = np.array([canonical(a, float(scene.actions[a, 0]), ego_v, scene.v_max, rest, cruise)
                        for a in range(n_actions)])
    q = tree.action_value[:n_actions][mapping]
    visits = tree.action_visits[:n_actions][mapping]
    se = standard_errors(visits, tree.action_spread[:n_actions][mapping])
    n = np.where(mapping == np.arange(n_actions), tree.action_visits[:n_actions], 0)
    nodes = int(tree.count[0])
    return RootEstimate(q=q.copy(), n=n.copy(), se=se, canonical=mapping, nodes=nodes,
                        particles=int(particles.count[0]), max_depth=int(tree.node_depth[:nodes].max()))
