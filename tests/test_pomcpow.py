"""POMCPOW over the reactive driver model: particle weighting, root stability, politeness, geometry."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from intersect.config import EpisodeConfig, with_overrides
from intersect.geometry import EgoPath
from intersect.planner import traffic
from intersect.planner.budget import Budget
from intersect.planner.pomcpow_search import NO_NODE, rest_and_cruise, search
from intersect.planner.synthetic import car_track, ego_at, turn_path
from intersect.policies.pomcpow import plan, root_of
from intersect.state import Belief

STRONG_BRAKE, BRAKE, HOLD, ACCELERATE = range(4)  # the default actions (-4, -2, 0, 2)


@pytest.fixture(scope="module")
def config() -> EpisodeConfig:
    return EpisodeConfig(policy="pomcpow")


def belief_with(path: EgoPath, config: EpisodeConfig, *tracks: object, s: float = 0.0,
                speed: float = 0.0) -> Belief:
    ego = ego_at(path, s, speed, config.world.ego_length, config.world.ego_width)
    return Belief(t=0.0, ego=ego, tracks=tuple(tracks))  # type: ignore[arg-type]


def decisions(belief: Belief, path: EgoPath, config: EpisodeConfig, seeds: int = 20) -> list[int]:
    return [plan(belief, path, config, seed).info["action_index"] for seed in range(seeds)]


def test_clear_situations_give_the_same_action_under_twenty_seeds(config: EpisodeConfig) -> None:
    left = turn_path("left")
    empty = belief_with(left, config, car_track("far", 95.0, "west", 13.0))
    assert decisions(empty, left, config).count(ACCELERATE) >= 19
    # an eastbound car 1.7 s from the ego's path: standing is the only safe choice
    close = belief_with(left, config, car_track("near", -25.0, "east", 13.5, mu_cv=0.9))
    stay = decisions(close, left, config)
    assert max(stay.count(a) for a in (STRONG_BRAKE, BRAKE, HOLD)) >= 19
    assert ACCELERATE not in stay


def test_braking_at_rest_shares_the_value_of_holding(config: EpisodeConfig) -> None:
    right = turn_path("right")
    belief = belief_with(right, config, car_track("e", -30.0, "east", 13.0))
    root = root_of(belief, right, config, seed=3, queries=500)
    assert list(root.canonical) == [HOLD, HOLD, HOLD, ACCELERATE]
    assert root.q[STRONG_BRAKE] == root.q[BRAKE] == root.q[HOLD]
    assert root.n[STRONG_BRAKE] == root.n[BRAKE] == 0 and root.n[HOLD] + root.n[ACCELERATE] == 500
    moving = belief_with(right, config, car_track("e", -30.0, "east", 13.0), s=-6.0, speed=5.0)
    assert list(root_of(moving, right, config, seed=3, queries=500).canonical) == [0, 1, 2, 3]


def particles_of(tree: traffic.Scene, h: int) -> list[int]:  # type: ignore[valid-type]
    out, p = [], tree.node_first_particle[h]
    while p != NO_NODE:
        out.append(p)
        p = tree.particle_next[p]
    return out


def test_observation_nodes_hold_particles_weighted_towards_their_observation(config: EpisodeConfig) -> None:
    """One car whose speed the belief cannot tell (sd 4 m/s): every observation child of the root's
    actions holds many particles, and weighting them by Z(o | s') moves their mean speed from the
    prior's towards the child's observed speed (the posterior of a Gaussian prior, sd 4, and a
    Gaussian observation, sd 0.5, lies within 1.5 m/s of the observation here)."""
    right = turn_path("right")
    track = car_track("e", -70.0, "east", 12.0, speed_sigma=4.0)
    belief = belief_with(right, config, track)
    scene = traffic.scene_of(belief, right, config)
    means, factors = traffic.belief_lane_states(belief)
    rest, cruise = rest_and_cruise(scene.actions[:, 0], scene.actions[:, 1])
    tree = search(scene, Budget(2000, 20, 100.0, 2.0, 0.1, 5), means, factors,
                  np.array([13.88, 1.39]), np.array([0.0, 0.0]), rest, cruise)
    children = [h for h in range(1, int(tree.count[0])) if tree.node_depth[h] == 1]
    assert children
    moved = 0
    for h in children:
        ps = particles_of(tree, h)
        assert len(ps) >= 10  # a belief, not one state
        speed = tree.particle_cars[ps, 0, traffic.V]
        weight = tree.particle_weight[ps]
        observed = tree.node_observation[h, 0, 1]
        weighted = float((weight * speed).sum() / weight.sum())
        assert abs(weighted - observed) < 1.5
        moved += abs(weighted - observed) < abs(speed.mean() - observed)
    assert moved >= len(children) - 1


def test_particles_are_drawn_in_proportion_to_their_weights() -> None:
    from intersect.planner.pomcpow_search import add_node, add_particle, new_tree, pick_particle

    tree = new_tree(4, 2, 4, 1)
    h = add_node(tree, NO_NODE, 0.0, 0.0, 0)
    weights = [0.1, 0.0, 0.6, 0.3]
    for w in weights:
        add_particle(tree, h, np.zeros((1, traffic.CAR_SIZE)), 0.0, False, w)
    traffic.bare_rollouts  # noqa: B018 - the compiled module is loaded
    from numba import njit

    @njit
    def draws(tree: object, h: int, n: int) -> np.ndarray:
        np.random.seed(0)
        out = np.zeros(4)
        for _ in range(n):
            out[pick_particle(tree, h)] += 1
        return out

    counts = draws(tree, h, 20000) / 20000
    assert counts[1] == 0.0
    np.testing.assert_allclose(counts, weights, atol=0.015)


def yield_belief(path: EgoPath, config: EpisodeConfig) -> Belief:
    """Right turn: an eastbound car 45 m out at 13 m/s; going now makes it brake for the ego."""
    return belief_with(path, config, car_track("e", -45.0, "east", 13.0, mu_cv=0.9))


def test_politeness_moves_behaviour_the_expected_way(config: EpisodeConfig) -> None:
    """An eastbound car 45 m out at 13 m/s: a right turn now makes it brake behind the ego. Without
    politeness costs the planner goes now; priced, it mostly waits for the car to pass."""
    right = turn_path("right")
    belief = yield_belief(right, config)

    def goes(weight: float) -> int:
        cfg = with_overrides(config, {"pomcpow.politeness": weight, "pomcpow.waiting_cost": weight,
                                      "pomcpow.braking_cost": weight})
        return decisions(belief, right, cfg, 10).count(ACCELERATE)

    rude, polite = goes(0.0), goes(20.0)
    assert rude >= 9
    assert polite <= rude - 4


def test_drivers_yield_to_a_committed_ego_and_follow_it_after_the_merge(config: EpisodeConfig) -> None:
    right = turn_path("right")
    belief = yield_belief(right, config)
    scene = traffic.scene_of(belief, right, replace(config, pomcpow=replace(
        config.pomcpow, drivers=replace(config.pomcpow.drivers, accel_noise=0.0))))
    means, _ = traffic.belief_lane_states(belief)
    cars = np.zeros((1, traffic.CAR_SIZE))
    cars[0, :3] = means[0]
    cars[0, traffic.V0] = 13.0
    standing = traffic.imagine(scene, cars.copy(), np.zeros(9), np.zeros(9))
    assert np.allclose(np.diff(standing[:, 0]), 13.0 * scene.dt, atol=0.05)  # an ego at the stop line: no reaction
    s = np.array([2.0 * min(k * 0.25, 10.0) ** 2 / 2 for k in range(17)])  # the ego goes at +2 m/s^2
    v = np.array([2.0 * k * 0.25 for k in range(17)])
    going = traffic.imagine(scene, cars.copy(), s, v)
    assert going[-1, 0] < standing[-1, 0] + 13.0 * 8 * scene.dt - 5.0  # it brakes for the ego


def test_collisions_between_planner_steps_are_caught(config: EpisodeConfig) -> None:
    """A (blind) car at 50 m/s passes through the ego's front within one 0.25 s step: the substeps
    see it, a check only at the step's end would not."""
    left = turn_path("left")
    belief = belief_with(left, config, car_track("fast", -6.0, "east", 50.0), s=5.0)
    quiet = replace(config, pomcpow=replace(config.pomcpow, drivers=replace(config.pomcpow.drivers,
                                                                             accel_noise=0.0)))
    fine = traffic.scene_of(belief, left, quiet)
    fine = fine._replace(lanes=np.full_like(fine.lanes, np.inf))  # a driver blind to the ego
    coarse = fine._replace(substeps=1)
    means, _ = traffic.belief_lane_states(belief)
    for scene, expect in ((fine, True), (coarse, False)):
        cars = np.zeros((1, traffic.CAR_SIZE))
        cars[0, :3] = means[0]
        cars[0, traffic.V0] = 50.0
        *_, reward, terminal = traffic.step(scene, cars, 5.0, 0.0, HOLD)
        assert (reward < -1000) is expect and terminal is expect


def test_replanning_with_the_recorded_seed_reproduces_the_decision(config: EpisodeConfig) -> None:
    right = turn_path("right")
    belief = yield_belief(right, config)
    a, b = plan(belief, right, config, 11), plan(belief, right, config, 11)
    assert a.accel == b.accel and a.info["q"] == b.info["q"] and a.info["n"] == b.info["n"]
