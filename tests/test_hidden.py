"""POMCPOW's particles on an occluded junction: hidden cars drawn from the birth model over the
occluded stretches only, and "nothing seen" as evidence inside the search (intersect.planner.hidden)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from numba import njit

from analysis.metrics import episode_metrics
from analysis.replan import replan
from intersect.config import EpisodeConfig, with_overrides
from intersect.episode import run_episode
from intersect.occlusion import Obstacle, box
from intersect.planner.hidden import HiddenCars, occluded_belief, with_hidden
from intersect.planner.synthetic import ego_at, turn_path
from intersect.planner.traffic import (
    ABSENT,
    CAR_SIZE,
    HIDDEN,
    Scene,
    U,
    belief_lane_states,
    hidden_seen,
    observation_weight,
    observe,
    sample_state,
    scene_of,
)
from intersect.policies.pomcpow import plan
from intersect.sight import LineOfSight, birth_rate
from intersect.state import Belief, Visibility, WorldState
from recordings.format.history import read_history
from recordings.format.mcap_writer import McapRecorder
from recordings.format.memory import MemoryRecorder

CONFIG = with_overrides(EpisodeConfig(), {"world.occlusion": "urban", "world.density": 0.6, "policy": "pomcpow",
                                          "occlusion.phantoms": 8})
# a long wall along the south kerb west of the minor road: from the stop line the eastbound lane is
# out of sight from about 10 m out; from 2 m further on the sensor sees its near part
WALL = (Obstacle("kerb", "building", box(-100.0, -3.4, -6.0, -3.3)),)
PATH = turn_path("left")


@njit(cache=False)
def draw_particles(scene: Scene, means: np.ndarray, factors: np.ndarray, desired: np.ndarray, count: int,
                   seed: int) -> np.ndarray:
    np.random.seed(seed)
    out = np.empty((count, means.shape[0], CAR_SIZE))
    for k in range(count):
        sample_state(scene, means, factors, desired, out[k])
    return out


def look_from(s: float) -> tuple[Belief, Visibility]:
    ego = ego_at(PATH, s, 0.0, CONFIG.world.ego_length, CONFIG.world.ego_width)
    sight = LineOfSight(CONFIG, WALL, np.random.default_rng(1))
    return Belief(0.0, ego, ()), sight.look(WorldState(0.0, 0, ego, ()), ())


def particle_scene(belief: Belief, visibility: Visibility) -> tuple[Scene, np.ndarray, np.ndarray]:
    hidden = HiddenCars.of(visibility, CONFIG)
    imagined = occluded_belief(belief, hidden, CONFIG)
    means, factors = belief_lane_states(imagined)
    scene = with_hidden(scene_of(imagined, PATH, CONFIG), hidden, 0, means, CONFIG.world.lane_width / 2)
    return scene, means, factors


def hidden_cars(belief: Belief, visibility: Visibility, count: int = 4000) -> tuple[Scene, np.ndarray]:
    scene, means, factors = particle_scene(belief, visibility)
    desired = np.array([CONFIG.pomcpow.drivers.desired_speed, CONFIG.pomcpow.drivers.desired_speed_dev])
    return scene, draw_particles(scene, means, factors, desired, count, 7)


def test_each_particle_draws_its_hidden_cars_over_the_occluded_stretch_at_the_traffics_density() -> None:
    belief, visibility = look_from(0.0)
    occluded = visibility.occluded_length["eastbound"]
    assert occluded > 50 and visibility.occluded_length["westbound"] == 0.0
    scene, particles = hidden_cars(belief, visibility)
    slots = scene.cars[:, HIDDEN]
    assert set(slots) == {0.0}  # slots on the occluded lane only
    u = particles[:, :, U]
    filled = u > 0.5 * ABSENT
    counts = filled.sum(axis=1)
    expected = birth_rate(CONFIG) * occluded
    assert abs(counts.mean() - expected) < 4 * math.sqrt(expected / len(counts)) + 0.01  # truncated Poisson
    assert len(set(map(tuple, np.round(u, 3)))) > 0.5 * len(u)  # the particles differ
    assert (-u[filled] >= visibility.visible_distance["eastbound"] - 1e-9).all()
    assert (-u[filled] <= CONFIG.sensor.range + 1e-9).all()


def test_hidden_cars_vanish_from_the_stretch_the_sensor_has_seen_empty() -> None:
    before = hidden_cars(*look_from(0.0))[1]
    belief, visibility = look_from(3.0)  # the ego crept 3 m: the sensor now sees further along the lane
    seen_to = visibility.visible_distance["eastbound"]
    assert seen_to > look_from(0.0)[1].visible_distance["eastbound"] + 5.0
    u_before = before[:, :, U][before[:, :, U] > 0.5 * ABSENT]
    assert ((-u_before) < seen_to).any()  # before, particles held cars there
    _, after = hidden_cars(belief, visibility)
    u_after = after[:, :, U][after[:, :, U] > 0.5 * ABSENT]
    assert len(u_after) > 0 and ((-u_after) >= seen_to - 1e-9).all()
    _, clear = hidden_cars(*look_from(4.5))  # past the wall: the whole lane in sight, no hidden car
    assert clear.shape[1] == 0


def test_nothing_seen_in_the_search_weighs_out_the_particles_whose_car_would_be_in_sight() -> None:
    scene, particles = hidden_cars(*look_from(0.0), count=50)
    slot = int(np.flatnonzero(scene.cars[:, HIDDEN] == 0.0)[0])
    near, far, empty = (particles[0].copy() for _ in range(3))
    near[:, U], far[:, U], empty[:, U] = ABSENT, ABSENT, ABSENT
    near[slot, U], far[slot, U] = -16.0, -40.0
    looked_from = 3.0  # the imagined ego 3 m on: 16 m out is in sight, 40 m out still hidden
    assert hidden_seen(scene, near, slot, looked_from) and not hidden_seen(scene, far, slot, looked_from)
    assert not hidden_seen(scene, near, slot, 0.0)  # from the stop line neither is
    nothing = np.full((near.shape[0], 2), np.nan)
    assert observation_weight(scene, near, looked_from, nothing) == 0.0
    assert observation_weight(scene, far, looked_from, nothing) == 1.0
    assert observation_weight(scene, empty, looked_from, nothing) == 1.0
    saw = np.zeros_like(nothing)
    observe(scene, near, looked_from, saw)
    assert abs(saw[slot, 0] + 16.0) < 1.0  # the car seen, with the planning observation's noise
    assert observation_weight(scene, far, looked_from, saw) == 0.0  # it saw a car where far has none
    assert observation_weight(scene, near, looked_from, saw) > 0.0


def test_a_particles_decision_replans_to_the_same_action_and_q() -> None:
    belief, visibility = look_from(0.0)
    hidden = HiddenCars.of(visibility, CONFIG)
    first, again = plan(belief, PATH, CONFIG, 11, hidden), plan(belief, PATH, CONFIG, 11, hidden)
    assert first.info["hidden_slots"] > 0
    assert first.info["q"] == again.info["q"] and first.accel == again.accel


# drivers who do not yield to a car on the junction, and an episode of them in which TTC on the
# visible cars goes at once and is hit by a car it could not see (tests/test_occlusion.py)
BLIND_CORNER = {"world.occlusion": "urban", "scenario": "left", "world.density": 0.5,
                "world.idm.ignore_junction_foe_prob": 1.0}
BLIND_SEED = 3752344556970237218


@pytest.fixture(scope="module")
def particles_episode(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, Path, MemoryRecorder]:
    config = with_overrides(EpisodeConfig(), {**BLIND_CORNER, "policy": "pomcpow",
                                              "occlusion.planner_phantoms": "particles"})
    memory, mcap = MemoryRecorder(), tmp_path_factory.mktemp("particles") / "ep.mcap"
    result = run_episode(config, BLIND_SEED, [memory, McapRecorder(mcap)])
    return result.outcome, mcap, memory


def test_where_going_blind_collides_pomcpow_creeps_to_look_first(
        particles_episode: tuple[str, Path, MemoryRecorder]) -> None:
    outcome, mcap, memory = particles_episode
    assert outcome == "success"
    row = episode_metrics(read_history(mcap))
    start = next(r.observation.visibility for r in memory.records if r.observation is not None)
    assert row["creep_distance"] > 1.0 and row["creep_time"] > 0.0  # it crept forward before it went
    # ... and went seeing far more of both lanes than it could from the stop line, where TTC goes
    for lane in ("eastbound", "westbound"):
        assert row[f"visible_{lane}"] > start.visible_distance[lane] + 15.0


def test_a_recorded_occluded_pomcpow_decision_replans_to_the_same_action_and_q(
        particles_episode: tuple[str, Path, MemoryRecorder]) -> None:
    _, mcap, memory = particles_episode
    hiding = [r.decision for r in memory.records if r.decision is not None and r.decision.info.get("hidden_slots")]
    assert len(hiding) > 3
    at = [r.truth.t for r in memory.records if r.decision is not None and r.decision.info.get("hidden_slots")]
    for t in (at[0], at[len(at) // 2], at[-1]):
        result = replan(mcap, t, repeats=1)
        assert result.plans[0].action_index == result.recorded.action_index
        assert result.plans[0].q == result.recorded.q and result.plans[0].n == result.recorded.n


def test_a_lane_gets_slots_for_all_but_one_in_a_thousand_counts_and_none_beyond_the_cap() -> None:
    _, visibility = look_from(0.0)
    hidden = HiddenCars.of(visibility, CONFIG)
    mean = hidden.rate * hidden.length("eastbound")
    k = hidden.slots("eastbound")
    cdf = lambda n: sum(math.exp(-mean) * mean**i / math.factorial(i) for i in range(n + 1))  # noqa: E731
    assert cdf(k) >= 0.999 > cdf(k - 1) and hidden.slots("westbound") == 0
    assert dataclasses.replace(hidden, cap=2).slots("eastbound") == 2
    assert dataclasses.replace(hidden, cap=0).slots("eastbound") == 0


def test_a_recorded_occluded_pomcp_decision_replans_with_its_phantoms(tmp_path: Path) -> None:
    config = with_overrides(EpisodeConfig(), {"world.occlusion": "urban", "policy": "pomcp", "world.density": 0.6,
                                              "world.timeout": 4.0, "planner.queries": 300})
    memory, mcap = MemoryRecorder(), tmp_path / "ep.mcap"
    run_episode(config, 5, [memory, McapRecorder(mcap)])
    imagined = [r.truth.t for r in memory.records
                if r.decision is not None and r.observation is not None and r.observation.visibility.phantoms]
    assert imagined  # some decision planned over phantoms drawn from the birth model
    for t in imagined[:3]:
        result = replan(mcap, t, repeats=1)
        assert result.plans[0].action_index == result.recorded.action_index
        assert result.plans[0].q == result.recorded.q and result.plans[0].n == result.recorded.n
