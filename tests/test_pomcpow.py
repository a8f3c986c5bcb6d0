"""POMCPOW over the reactive driver model: particle weighting, root stability, politeness, geometry."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from intersect import kinematics
from intersect.config import DriverModel, EpisodeConfig, with_overrides
from intersect.geometry import EgoPath
from intersect.measures import BRAKING_THRESHOLD
from intersect.planner import traffic
from intersect.planner.budget import Budget
from intersect.planner.pomcpow_search import NO_NODE, Particles, rest_and_cruise, search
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


def particles_of(particles: Particles, h: int) -> list[int]:
    out, p = [], particles.node_first_particle[h]
    while p != NO_NODE:
        out.append(p)
        p = particles.particle_next[p]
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
    root = traffic.RootBelief(means, factors, np.array([13.88, 1.39]), 0.0, 0.0)
    tree, particles = search(scene, root, Budget(2000, 20, 100.0, 2.0, 0.1, 5), rest, cruise)
    children = [h for h in range(1, int(tree.count[0])) if tree.node_depth[h] == 1]
    assert children
    moved = 0
    for h in children:
        ps = particles_of(particles, h)
        assert len(ps) >= 10  # a belief, not one state
        speed = particles.particle_cars[ps, 0, traffic.V]
        weight = particles.particle_weight[ps]
        observed = particles.node_observation[h, 0, 1]
        weighted = float((weight * speed).sum() / weight.sum())
        assert abs(weighted - observed) < 1.5
        moved += abs(weighted - observed) < abs(speed.mean() - observed)
    assert moved >= len(children) - 1


def test_particles_are_drawn_in_proportion_to_their_weights() -> None:
    from intersect.planner.pomcpow_search import add_particle, new_particles, pick_particle

    particles = new_particles(1, 4, 1)
    h = 0
    weights = [0.1, 0.0, 0.6, 0.3]
    for w in weights:
        add_particle(particles, h, np.zeros((1, traffic.CAR_SIZE)), 0.0, False, w)
    traffic.bare_rollouts  # noqa: B018 - the compiled module is loaded
    from numba import njit

    @njit
    def draws(particles: object, h: int, n: int) -> np.ndarray:
        np.random.seed(0)
        out = np.zeros(4)
        for _ in range(n):
            out[pick_particle(particles, h)] += 1
        return out

    counts = draws(particles, h, 20000) / 20000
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


def sumo_like(**fields: object) -> DriverModel:
    """The driver model with SUMO's structure (analysis.drivers.FIT_START), noise off unless given."""
    from analysis.drivers import FIT_START

    return replace(FIT_START, **{"accel_noise": 0.0, **fields})


def modelled(belief: Belief, path: EgoPath, config: EpisodeConfig, model: DriverModel) -> traffic.Scene:
    """The decision's scene with the whole driver model `model` (as `intersect fit-model` scores it)."""
    from analysis.drivers import with_drivers

    return with_drivers(traffic.scene_of(belief, path, config), model)


def imagined(belief: Belief, path: EgoPath, config: EpisodeConfig, ego_s: np.ndarray, ego_v: np.ndarray,
             samples: int = 1, seed: int = 0, model: DriverModel | None = None) -> np.ndarray:
    """(samples, steps, cars) along-lane positions, sampled from the belief as the planner does
    (with the whole driver model `model`, when given)."""
    scene = traffic.scene_of(belief, path, config) if model is None else modelled(belief, path, config, model)
    means, factors = traffic.belief_lane_states(belief)
    drivers = config.pomcpow.drivers if model is None else model
    desired = np.array([drivers.desired_speed, drivers.desired_speed_dev])
    return traffic.imagine_many(scene, means, factors * 0.0, desired, ego_s, ego_v, samples, seed)


def test_a_cruising_follower_keeps_its_gap_when_its_desired_speed_comes_from_equilibrium(
        config: EpisodeConfig) -> None:
    """A follower cruising at its leader's speed 20 m behind it: with its own speed as its desired
    speed IDM brakes it (the shipped model's error on queues); with IDM's equilibrium it cruises on.
    A standing car, free or behind a leader that has moved off, waits and then goes."""
    right = turn_path("right")
    belief = belief_with(right, config, car_track("lead", -80.0, "east", 11.0, accel_sigma=0.05),
                         car_track("follow", -105.0, "east", 11.0, accel_sigma=0.05))
    still = np.zeros(11)
    own = imagined(belief, right, config, still, still, model=sumo_like(cruise_desired="own"))[0, :, 1]
    equilibrium = imagined(belief, right, config, still, still, model=sumo_like())[0, :, 1]
    assert abs(equilibrium[-1] - (-105.0 + 11.0 * 2.5)) < 0.3
    assert own[-1] < equilibrium[-1] - 1.5
    # a free car standing still is waiting, not cruising at 0 m/s: it gets a driver's desired speed
    waiting = belief_with(right, config, car_track("wait", -60.0, "east", 0.0, accel_sigma=0.05))
    assert imagined(waiting, right, config, still, still, model=sumo_like(cruise_desired="own"))[0, -1, 0] < -60.0 + 1.5
    assert imagined(waiting, right, config, still, still, model=sumo_like())[0, -1, 0] > -60.0 + 5.0
    # so is a follower standing well behind a leader that has moved off (standing_desired "drawn");
    # with IDM's equilibrium (at a standstill: none) it stays
    queue = belief_with(right, config, car_track("lead", -20.0, "east", 11.0, accel_sigma=0.05),
                        car_track("wait", -60.0, "east", 0.0, accel_sigma=0.05))
    held = imagined(queue, right, config, still, still, model=sumo_like(standing_desired="equilibrium"))[0, -1, 1]
    assert held < -60.0 + 1.5
    assert imagined(queue, right, config, still, still, model=sumo_like())[0, -1, 1] > -60.0 + 5.0


def test_the_equilibrium_desired_speed_holds_idm_at_zero() -> None:
    """traffic.equilibrium_desired against IDM itself (kinematics.idm_accel) on random followers."""
    config = EpisodeConfig(policy="pomcpow")
    d = DriverModel(cruise_desired="equilibrium")
    right = turn_path("right")
    rng = np.random.default_rng(4)
    solved = 0
    for _ in range(300):
        v, lead_v, gap = rng.uniform(2.0, 14.0), rng.uniform(0.0, 15.0), rng.uniform(3.0, 60.0)
        belief = belief_with(right, config, car_track("lead", -40.0, "east", lead_v),
                             car_track("follow", -40.0 - 5.0 - gap, "east", v))
        scene = modelled(belief, right, config, d)
        cars = np.zeros((2, traffic.CAR_SIZE))
        cars[:, traffic.U] = (-40.0, -45.0 - gap)
        cars[:, traffic.V] = (lead_v, v)
        v0 = traffic.equilibrium_desired(scene, cars, 1)
        if v0 == np.inf:
            assert kinematics.idm_accel(v, 1e6, gap, lead_v, d.accel, d.decel, d.tau, d.min_gap, d.delta) < 1e-9
            continue
        solved += 1
        assert v0 >= v
        assert abs(kinematics.idm_accel(v, v0, gap, lead_v, d.accel, d.decel, d.tau, d.min_gap, d.delta)) < 1e-9
    assert solved > 100


def idm_twin(v: np.ndarray, v0: np.ndarray, gap: np.ndarray, lead_v: np.ndarray, d: DriverModel) -> np.ndarray:
    """IDM in numpy (the compiled kinematics.idm_accel's twin)."""
    s_star = d.min_gap + np.maximum(0.0, v * d.tau + v * (v - lead_v) / (2.0 * np.sqrt(d.accel * d.decel)))
    return d.accel * (1.0 - (v / np.maximum(v0, 0.1)) ** d.delta - (s_star / np.maximum(gap, 0.1)) ** 2)


def test_the_junction_yield_rule_agrees_with_its_numpy_twin(config: EpisodeConfig) -> None:
    """traffic.junction_yield against the rule written out in numpy: at a crossing the gentler of
    the stop short of the conflict and following the ego as a leader still `to go` metres before
    it; where the ego merges, the following alone."""
    left = turn_path("left")
    d = sumo_like()
    belief = belief_with(left, config, car_track("e", -30.0, "east", 10.0), car_track("w", 30.0, "west", 10.0))
    scene = modelled(belief, left, config, d)
    crossing, merging = (scene.cars[i, traffic.CLEAR] < np.inf for i in range(2))
    assert crossing and not merging
    rng = np.random.default_rng(8)
    n = 400
    v, v0, ego_v = rng.uniform(0, 14, n), rng.uniform(8, 14, n), rng.uniform(0, 8, n)
    front, ego_s = rng.uniform(-40, 0, n), rng.uniform(0, 14, n)
    for i in range(2):
        remaining = front + rng.uniform(0.5, 40, n)
        got = np.array([traffic.junction_yield(scene, i, v[k], v0[k], front[k], remaining[k], ego_s[k], ego_v[k])
                        for k in range(n)])
        if i == 0:
            to_go = scene.cars[i, traffic.CLEAR] - ego_s - d.clear_offset
        else:
            to_go = scene.cars[i, traffic.ENTER] - ego_s + d.merge_offset
        behind = idm_twin(v, v0, remaining - np.maximum(to_go, 0.0) - front, ego_v, d)
        stop = idm_twin(v, v0, np.maximum(remaining - front - d.conflict_offset, 0.0), np.zeros(n), d)
        np.testing.assert_allclose(got, np.maximum(stop, behind) if i == 0 else behind, rtol=1e-9, atol=1e-9)


def test_drivers_yield_by_the_follow_rule_and_its_mixture(config: EpisodeConfig) -> None:
    """Left turn, an eastbound car 30 m out: it stops short of an ego standing in the junction,
    carries on (slowed) behind one that clears the lane, ignores it when it does not yield
    (yield_prob 0), and with a yield spread its stops spread."""
    left = turn_path("left")
    belief = belief_with(left, config, car_track("e", -30.0, "east", 10.0))
    standing_s, standing_v = np.full(41, 3.0), np.zeros(41)
    going_v = np.minimum(3.0 + 2.0 * 0.25 * np.arange(21), 13.88)
    going_s = 3.0 + np.concatenate([[0.0], np.cumsum(0.25 * 0.5 * (going_v[1:] + going_v[:-1]))])
    scene = modelled(belief, left, config, sumo_like())
    k, _ = traffic.grid_point(scene, 3.0)
    conflict = scene.lanes[traffic.REMAINING, 0, k]
    stops = imagined(belief, left, config, standing_s, standing_v, model=sumo_like())[0, :, 0]
    front = stops[-1] + 2.5
    assert front < conflict + 2.0 and np.ptp(stops[-3:]) < 0.02  # stood short of the ego's path
    goes = imagined(belief, left, config, going_s, going_v, model=sumo_like())[0, :, 0]
    assert goes[-1] + 2.5 > conflict + 5.0  # it went on behind the ego
    blind = imagined(belief, left, config, standing_s, standing_v, model=sumo_like(yield_prob=0.0))[0, :, 0]
    assert blind[-1] > -30.0 + 10.0 * 3.0 - 0.5
    spread = imagined(belief, left, config, standing_s, standing_v, samples=40, model=sumo_like(yield_spread=1.0))
    assert 0.3 < spread[:, -1, 0].std() < 3.0


def test_the_braking_priced_is_the_metrics(config: EpisodeConfig) -> None:
    """braking_cost counts imagined braking harder than the metrics' BRAKING_THRESHOLD: the eastbound
    car 45 m out brakes for an ego already on the junction, so with braking_cost 1 that step costs
    one period, and nothing while the ego stands at the stop line."""
    right = turn_path("right")
    belief = yield_belief(right, config)
    cfg = with_overrides(config, {"pomcpow.politeness": 0.0, "pomcpow.waiting_cost": 0.0,
                                  "pomcpow.braking_cost": 1.0, "pomcpow.drivers.accel_noise": 0.0})
    scene = traffic.scene_of(belief, right, cfg)
    means, _ = traffic.belief_lane_states(belief)

    def cost(ego_s: float, ego_v: float) -> float:
        cars = np.zeros((1, traffic.CAR_SIZE))
        cars[0, :3] = means[0]
        cars[0, traffic.V0] = 13.0
        with_ego = traffic.drive(scene, cars, ego_s, ego_v)
        assert (cars[0, traffic.A] < -BRAKING_THRESHOLD) == (with_ego > 0.0)
        return with_ego

    assert cost(scene.s_entry + 1.0, 2.0) == pytest.approx(config.planner.period)
    assert cost(scene.s_entry - 3.0, 0.0) == 0.0


def test_the_entry_gap_holds_the_ego_at_the_stop_line_while_a_car_is_nearer_in_time(config: EpisodeConfig) -> None:
    """pomcpow.entry_gap: at rest before the junction the ego does not accelerate while a car whose
    lane its path enters is nearer in time than the gap (the rollout rule's TTC on the belief's
    means, recorded as entry_time); a gap the car is beyond changes no decision."""
    left = turn_path("left")
    belief = belief_with(left, config, car_track("e", -60.0, "east", 13.5))
    free = decisions(belief, left, config, seeds=10)
    assert free.count(ACCELERATE) >= 9  # a 4.3 s gap: the defaults take it
    for gap, held in ((3.0, False), (6.0, True)):
        gated = with_overrides(config, {"pomcpow.entry_gap": gap})
        chosen = [plan(belief, left, gated, seed) for seed in range(10)]
        assert all(d.info["entry_held"] is held for d in chosen)
        assert chosen[0].info["entry_time"] == pytest.approx((60.0 - 1.8) / 13.5, abs=0.3)
        if held:
            assert ACCELERATE not in [d.info["action_index"] for d in chosen]
        else:
            assert [d.info["action_index"] for d in chosen] == free
    # a car across the ego's line holds it while it closes, not once it is leaving (the rollout rule
    # counts it either way: it is in front of the ego); the ego's front lies on x = 1.6
    for x, held in ((0.0, True), (3.0, False)):
        across = belief_with(left, config, car_track("e", x, "east", 13.5))
        assert plan(across, left, with_overrides(config, {"pomcpow.entry_gap": 6.0}), 0).info["entry_held"] is held
        scene = traffic.scene_of(across, left, config)
        cars = np.zeros((1, traffic.CAR_SIZE))
        cars[:, :3] = traffic.belief_lane_states(across)[0]
        assert traffic.time_to_path(scene, cars, 0.0, True) == 0.0
    # past the stop line the rule no longer applies
    inside = belief_with(left, config, car_track("e", -60.0, "east", 13.5), s=2.0, speed=3.0)
    gated = with_overrides(config, {"pomcpow.entry_gap": 6.0})
    assert [plan(inside, left, gated, seed).info["entry_held"] for seed in range(3)] == [False] * 3
