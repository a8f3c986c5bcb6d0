"""The POMCP planner: behaviour, progressive widening, convergence, determinism, the imagined cars."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from intersect.config import EpisodeConfig
from intersect.geometry import EgoPath
from intersect.kinematics import boxes_overlap
from intersect.planner import model as pm
from intersect.planner.synthetic import car_track, ego_at, six_track_belief, turn_path
from intersect.policies.pomcp import PomcpPolicy, plan, search_tree
from intersect.state import Belief, Observation

ACCELERATE = 3  # index of +2 m/s^2 in the default actions (-4, -2, 0, 2)


@pytest.fixture(scope="module")
def config() -> EpisodeConfig:
    return EpisodeConfig(policy="pomcp")


@pytest.fixture(scope="module")
def right() -> EgoPath:
    return turn_path("right")


def with_queries(config: EpisodeConfig, queries: int) -> EpisodeConfig:
    return replace(config, planner=replace(config.planner, queries=queries))


def crossing_car_belief(path: EgoPath, config: EpisodeConfig) -> Belief:
    """The ego rolls towards the stop line at 8 m/s; an eastbound car is ~1.5 s from its path."""
    ego = ego_at(path, -4.0, 8.0, config.world.ego_length, config.world.ego_width)
    return Belief(t=0.0, ego=ego, tracks=(car_track("c", -16.0, "east", 12.0, mu_cv=0.8),))


def nominal_collides(path: EgoPath, belief: Belief, accels: list[float], config: EpisodeConfig) -> bool:
    """Noise-free check: does this action sequence hit the track's mean (constant-velocity) motion?"""
    track = belief.tracks[0]
    s, v = belief.ego.s, belief.ego.speed
    dt = config.planner.period
    model = pm.model_of(belief, path, config)
    for k, a in enumerate(accels):
        s, v = pm.step_ego(s, v, a, dt, config.world.speed_limit)
        ex, ey, eh = pm.ego_box(model.path, s, model.ego_length)
        t = (k + 1) * dt
        cx, cy = track.mean[0] + track.mean[1] * t, track.mean[3] + track.mean[4] * t
        ego_box = (ex, ey, math.cos(eh), math.sin(eh), belief.ego.length, belief.ego.width)
        car_box = (cx, cy, math.cos(track.heading), math.sin(track.heading), track.length, track.width)
        if boxes_overlap(ego_box, car_box):
            return True
    return False


def test_car_about_to_cross_makes_the_planner_brake(config: EpisodeConfig, right: EgoPath) -> None:
    """Brakes in (almost) every seed at the paper's settings, and in each of the first six.

    Not every seed: with c = 20 against a -2000 penalty the root turns greedy after one sample per
    action (see docs/planner.md), so one unlucky first sample can decide.
    """
    belief = crossing_car_belief(right, config)
    # premise: accelerating even once is a collision on the nominal motion; braking hard now is not
    assert nominal_collides(right, belief, [2.0] + [-4.0] * 14, config)
    assert not nominal_collides(right, belief, [-4.0] * 15, config)
    decisions = [plan(belief, right, config, seed) for seed in range(12)]
    assert sum(d.accel < 0.0 for d in decisions) >= 10, [d.info for d in decisions]
    for decision in decisions[:6]:
        assert decision.accel < 0.0, decision.info  # moving towards the conflict: brake, not hold


def test_empty_road_makes_the_planner_go(config: EpisodeConfig, right: EgoPath) -> None:
    ego = ego_at(right, 0.0, 0.0, config.world.ego_length, config.world.ego_width)
    for seed in range(5):
        decision = plan(Belief(t=0.0, ego=ego, tracks=()), right, config, seed)
        assert decision.accel == max(config.actions), decision.info


def pw_children(k: float, alpha: float, visits: int) -> int:
    """Children after `visits` visits under the rule: widen while children <= k * N^alpha."""
    children = 0
    for n in range(visits):
        if children <= k * n**alpha:
            children += 1
    return children


def test_observation_children_follow_progressive_widening(config: EpisodeConfig, right: EgoPath) -> None:
    p = config.planner
    belief = six_track_belief(right, config)
    small = search_tree(belief, right, config, seed=3, queries=100)
    tree = search_tree(belief, right, config, seed=3)
    visited = tree.n > 0
    assert np.all(tree.children[visited] <= p.pw_k * tree.n[visited] ** p.pw_alpha + 1)
    expected = np.vectorize(lambda n: pw_children(p.pw_k, p.pw_alpha, int(n)))(tree.n)
    assert np.array_equal(tree.children, expected)
    # the widening grows with the visits
    assert tree.children[0].max() > small.children[0].max() >= 4
    assert tree.children[0].max() >= math.floor(p.pw_k * tree.n[0].max() ** p.pw_alpha)


def test_more_queries_do_not_make_the_chosen_action_worse(config: EpisodeConfig, right: EgoPath) -> None:
    """Over 10 seeds on a fixed problem, the chosen action's regret does not grow with queries.

    Regret is measured against reference Q values from large trees (20000 queries, 4 seeds). The
    visit-weighted root value is NOT monotone in queries (more queries explore more bad subtrees),
    so the test is on action optimality. The problem: the crossing car.
    """
    belief = crossing_car_belief(right, config)
    reference = np.mean([search_tree(belief, right, config, seed=1000 + i, queries=20000).root_q
                         for i in range(4)], axis=0)

    def regret(queries: int) -> float:
        trees = [search_tree(belief, right, config, seed=s, queries=queries) for s in range(10)]
        return float(np.mean([reference.max() - reference[t.best_action()] for t in trees]))

    assert regret(2000) <= regret(20)


def test_same_seed_same_tree(config: EpisodeConfig, right: EgoPath) -> None:
    belief = six_track_belief(right, config)
    a = search_tree(belief, right, config, seed=42, queries=500)
    b = search_tree(belief, right, config, seed=42, queries=500)
    c = search_tree(belief, right, config, seed=43, queries=500)
    assert np.array_equal(a.q, b.q) and np.array_equal(a.n, b.n)
    assert np.array_equal(a.children, b.children) and a.nodes == b.nodes
    assert not (np.array_equal(a.q, c.q) and np.array_equal(a.n, c.n))


def test_plan_reproduces_a_policy_decision(config: EpisodeConfig, right: EgoPath) -> None:
    fast = with_queries(config, 300)
    policy = PomcpPolicy(fast)
    policy.reset(right, np.random.default_rng(7))
    belief = six_track_belief(right, fast)
    observation = Observation(t=0.0, step=0, ego=belief.ego, measurements=())
    decisions = [policy.decide(belief, observation) for _ in range(2)]
    assert decisions[0].info["planner_seed"] != decisions[1].info["planner_seed"]
    for decision in decisions:
        again = plan(belief, right, fast, decision.info["planner_seed"])
        assert again.accel == decision.accel
        assert again.info["q"] == decision.info["q"] and again.info["n"] == decision.info["n"]
        assert set(decision.info) >= {"q", "n", "nodes", "max_depth", "plan_ms", "planner_seed",
                                      "action_index"}


def test_ego_kinematics_clamp_speed(config: EpisodeConfig) -> None:
    v_max = config.world.speed_limit
    assert pm.step_ego(0.0, 1.0, -4.0, 0.25, v_max) == pytest.approx((0.125, 0.0))  # stops at 0.25 s
    assert pm.step_ego(0.0, 0.0, -4.0, 0.25, v_max) == (0.0, 0.0)
    s, v = pm.step_ego(0.0, v_max - 0.25, 2.0, 0.25, v_max)
    assert v == v_max and s == pytest.approx((v_max - 0.25) * 0.125 + 0.5 * 2.0 * 0.125**2 + v_max * 0.125)
    assert pm.step_ego(1.0, 4.0, 2.0, 0.25, v_max) == pytest.approx((1.0 + 1.0 + 0.0625, 4.5))


def test_planner_noise_is_the_belief_noise_scaled_across_the_heading(config: EpisodeConfig) -> None:
    """The per-axis factors L give the belief's Q scaled across the heading: u (x) L z + lateral
    n (x) L z' (u the heading, n its normal) has covariance kron(u u^T + lateral^2 n n^T, L L^T),
    T Q T^T for T = R diag(1, lateral) R^T; step_cars draws lateral 0, and with lateral 1 it is Q."""
    from intersect.belief import transition_matrices

    _, q_cv, _, q_ca = transition_matrices(config.planner.period, config.belief)
    factors = pm.axis_noise_factors(np.stack([q_cv, q_ca]))
    assert not factors[pm.CV, 2].any() and np.all(np.diag(factors[pm.CA]) > 0)  # ranks 2 and 3
    for lateral in (0.0, 0.5, 1.0):
        for h in (0.0, 1.0, math.pi):
            rotation = np.array([[math.cos(h), -math.sin(h)], [math.sin(h), math.cos(h)]])
            t6 = np.kron(rotation @ np.diag([1.0, lateral]) @ rotation.T, np.eye(3))
            along, across = rotation[:, 0], rotation[:, 1]
            for m, q in ((pm.CV, q_cv), (pm.CA, q_ca)):
                drawn = np.kron(np.outer(along, along) + lateral**2 * np.outer(across, across),
                                factors[m] @ factors[m].T)
                np.testing.assert_allclose(drawn, t6 @ q @ t6.T, rtol=0.0, atol=1e-15)
                if lateral == 1.0:
                    np.testing.assert_allclose(drawn, q, rtol=0.0, atol=1e-15)
