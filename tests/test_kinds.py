"""Driver kinds: the world's mix in real SUMO, the belief over each driver's kind, and pomcpow over it."""

from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from analysis.failures import classify
from cli.main import app
from intersect.config import KINDS, EpisodeConfig, with_overrides
from intersect.episode import run_episode
from intersect.geometry import EgoPath
from intersect.network import routes_xml
from intersect.planner.kinds import KindTracker, bayes_step, kind_likelihoods
from intersect.planner.synthetic import car_track, ego_at, turn_path
from intersect.planner.traffic import BLIND, CAR_SIZE, KIND, V0, belief_lane_states, scene_of, step
from intersect.policies.pomcpow import plan, root_of
from intersect.state import Belief, Measurement, Observation, Track
from intersect.world import SumoWorld
from recordings.format.history import read_history
from recordings.format.mcap_writer import McapRecorder

runner = CliRunner()


def _mixed(**shares: float) -> EpisodeConfig:
    return with_overrides(EpisodeConfig(scenario="left"), {f"world.kinds.{k}": v for k, v in shares.items()}
                          | {"world.density": 0.5})


def _braking_for_a_standing_ego(config: EpisodeConfig, seed: int) -> tuple[dict[str, float], set[str | None]]:
    """The ego drives 3 m into the junction and stands there, its body across the near (eastbound)
    lane, for 20 s: per eastbound car approaching it (3-70 m before the junction's centre), the
    hardest acceleration it showed; and the kinds SUMO gave the drivers."""
    world = SumoWorld(config, seed)
    try:
        state = world.state()
        while state.ego.s < 3.0:
            state = world.step(2.0)
        while state.ego.speed > 0.0:
            state = world.step(-4.0)
        hardest: dict[str, float] = {}
        kinds: set[str | None] = set()
        for _ in range(400):
            state = world.step(0.0)
            for car in state.cars:
                kinds.add(car.kind)
                if car.y < 0.0 and math.cos(car.heading) > 0.9 and -70.0 < car.x < -3.0:
                    hardest[car.id] = min(hardest.get(car.id, math.inf), car.accel)
        return hardest, kinds
    finally:
        world.close()


def test_all_yielding_world_is_todays() -> None:
    """No mix: the one "idm" vType of before, no kinds in the truth."""
    config = EpisodeConfig()
    assert not config.world.kinds.mixed
    xml = routes_xml(config.world)
    assert 'id="idm"' in xml and "vTypeDistribution" not in xml


def test_mix_is_a_sumo_type_distribution() -> None:
    xml = routes_xml(_mixed(blind=0.5).world)
    assert 'vTypeDistribution id="drivers" vTypes="yielding blind" probabilities="0.5 0.5"' in xml
    assert 'id="blind"' in xml and 'jmIgnoreJunctionFoeProb="1.0"' in xml
    assert 'type="drivers"' in xml


def test_blind_driver_does_not_brake_for_the_ego_on_the_junction() -> None:
    """Real SUMO: every yielding driver brakes hard for an ego standing in its lane on the junction,
    no blind one does (they drive on through it); SUMO records each driver's true kind."""
    yielding, kinds_y = _braking_for_a_standing_ego(_mixed(distracted=0.0, blind=0.0), 7)
    blind, kinds_b = _braking_for_a_standing_ego(_mixed(blind=1.0), 7)
    assert kinds_y == {None} and kinds_b == {"blind"}
    assert len(yielding) >= 3 and len(blind) >= 3
    assert all(a < -2.0 for a in yielding.values()), yielding
    assert all(a > -0.5 for a in blind.values()), blind


def test_distracted_driver_yields_late() -> None:
    """A distracted driver brakes for the ego, but later (harder) than a yielding one does."""
    yielding, _ = _braking_for_a_standing_ego(_mixed(), 7)
    distracted, kinds = _braking_for_a_standing_ego(_mixed(distracted=1.0), 7)
    assert kinds == {"distracted"}
    assert all(a < -2.0 for a in distracted.values()), distracted
    assert min(distracted.values()) < min(yielding.values()) - 1.0


def _drivers(config: EpisodeConfig, seed: int) -> list[tuple[str, str | None]]:
    world = SumoWorld(config, seed)
    try:
        return sorted((c.id, c.kind) for c in world.state().cars)
    finally:
        world.close()


def test_kinds_are_drawn_by_share_from_the_seed() -> None:
    config = with_overrides(_mixed(blind=0.5), {"world.warmup": 200.0})
    drivers = _drivers(config, 11)
    assert _drivers(config, 11) == drivers  # same seed, same drivers
    counts = Counter(kind for _, kind in drivers)
    assert set(counts) == {"yielding", "blind"}
    assert abs(counts["blind"] / len(drivers) - 0.5) < 0.3


def test_shares_over_one_are_refused() -> None:
    with pytest.raises(Exception, match="add up to more than 1"):
        with_overrides(EpisodeConfig(), {"world.kinds.blind": 0.7, "world.kinds.distracted": 0.5})


# ----------------------------------------------------------------------------------------------
# The belief over kinds
# ----------------------------------------------------------------------------------------------

DT = 0.25


def _observed(path: EgoPath, config: EpisodeConfig, x: float, speed: float, t: float) -> tuple[Belief, Observation]:
    """An eastbound car at x (m) and speed, the ego standing 3 m into the junction across its lane."""
    track = car_track("e", x, "east", speed, accel=0.0)
    ego = ego_at(path, 3.0, 0.0, config.world.ego_length, config.world.ego_width)
    belief = Belief(t=t, ego=ego, tracks=(track,))
    measurement = Measurement("e", x, track.mean[3], 0.0, speed, 5.0, 1.8)
    return belief, Observation(t, 0, ego, (measurement,))


def _posterior_after(driver: str, config: EpisodeConfig, steps: int = 10) -> np.ndarray:
    """The kind posterior of a synthetic driver that approaches the ego from 45 m at 12 m/s: a
    yielding one brakes at 2.5 m/s^2 every step, a blind one keeps its speed, a distracted one
    brakes at every other step."""
    path = turn_path("left")
    tracker = KindTracker(config, path)
    x, v = -45.0, 12.0
    posterior = tracker.prior
    for k in range(steps):
        belief, observation = _observed(path, config, x, v, k * DT)
        posterior = tracker.update(belief, observation, DT).tracks[0].kinds
        braking = driver == "yielding" or (driver == "distracted" and k % 2 == 0)
        a = -2.5 if braking else 0.0
        x, v = x + v * DT + 0.5 * a * DT**2, v + a * DT
    return posterior


@pytest.mark.parametrize("driver", KINDS)
def test_posterior_moves_towards_the_drivers_kind(driver: str) -> None:
    config = with_overrides(EpisodeConfig(scenario="left"), {"world.kinds.blind": 0.3,
                                                            "world.kinds.distracted": 0.2})
    prior = np.array(config.world.kinds.shares())
    posterior = _posterior_after(driver, config)
    index = KINDS.index(driver)
    assert posterior.sum() == pytest.approx(1.0)
    assert posterior[index] > prior[index] + 0.2, (driver, posterior)
    assert int(np.argmax(posterior)) == index, (driver, posterior)


def test_posterior_stays_at_the_prior_while_the_ego_waits_at_the_stop_line() -> None:
    """Before the ego enters, every kind does the same: no evidence either way."""
    config = with_overrides(EpisodeConfig(scenario="left"), {"world.kinds.blind": 0.5})
    path = turn_path("left")
    tracker = KindTracker(config, path)
    ego = ego_at(path, 0.0, 0.0, config.world.ego_length, config.world.ego_width)
    x, v = -60.0, 12.0
    for k in range(8):
        track = car_track("e", x, "east", v)
        observation = Observation(k * DT, 0, ego, (Measurement("e", x, track.mean[3], 0.0, v, 5.0, 1.8),))
        kinds = tracker.update(Belief(k * DT, ego, (track,)), observation, DT).tracks[0].kinds
        x += v * DT
    assert kinds is not None
    assert np.allclose(kinds, config.world.kinds.shares(), atol=1e-6)


def test_likelihoods_and_bayes_step() -> None:
    like = kind_likelihoods(-3.0, np.array([-3.0, 0.0]), 1.0, 0.5)
    assert like[0] > like[2] > like[1]
    assert like[2] == pytest.approx(0.5 * like[0] + 0.5 * like[1])
    prior = np.array([0.5, 0.5, 0.0])
    step = bayes_step(prior, like, prior, 0.1)
    assert step.sum() == pytest.approx(1.0) and step[0] > 0.5 and step[1] >= 0.1 * 0.5


# ----------------------------------------------------------------------------------------------
# pomcpow over the kinds
# ----------------------------------------------------------------------------------------------

ACCELERATE = 3  # the default actions (-4, -2, 0, 2)


def _goes(kinds: np.ndarray | None, config: EpisodeConfig, seeds: int = 8) -> int:
    """Of `seeds` decisions at the stop line of the left turn, an eastbound car 50 m out at 13 m/s
    (3.8 s from the ego's path), how many accelerate."""
    path = turn_path("left")
    track = replace(car_track("e", -50.0, "east", 13.0, mu_cv=0.9), kinds=kinds)
    belief = Belief(0.0, ego_at(path, 0.0, 0.0), (track,))
    return sum(plan(belief, path, config, seed).info["action_index"] == ACCELERATE for seed in range(seeds))


def test_planner_waits_for_a_driver_its_belief_says_is_blind() -> None:
    """A driver that yields lets the ego turn in ahead of it; one the posterior says is blind would
    hit it: the planner with the kind belief waits, the ablation (every driver yields) goes."""
    config = with_overrides(EpisodeConfig(policy="pomcpow", scenario="left"), {"world.kinds.blind": 0.5})
    blind = np.array([0.0, 1.0, 0.0])
    assert _goes(np.array([1.0, 0.0, 0.0]), config) >= 7
    assert _goes(blind, config) <= 1
    assert _goes(blind, with_overrides(config, {"pomcpow.kind_belief": False})) >= 7


def _decisions(track: Track, config: EpisodeConfig, ego_s: float = 0.0, ego_v: float = 0.0,
               seeds: int = 8) -> list[dict]:
    """The decisions' info of `seeds` plans of the left turn, the ego's front at ego_s, one car."""
    path = turn_path("left")
    belief = Belief(0.0, ego_at(path, ego_s, ego_v), (track,))
    return [plan(belief, path, config, seed).info for seed in range(seeds)]


def _eastbound(kinds: np.ndarray | None) -> Track:
    """An eastbound (near-lane) car 50 m before the ego's path at 13 m/s, 3.8 s out."""
    return replace(car_track("e", -50.0, "east", 13.0, mu_cv=0.9), kinds=kinds)


def test_crossing_in_one_enters_only_where_the_whole_crossing_is_clear_of_drivers_who_may_not_yield() -> None:
    """At the stop line, a car 3.8 s out that the posterior says is 99% yielding: the search
    alone bets on its yielding and goes in most seeds; with crossing in one the ego waits, since
    a blind driver there would reach the near lane before the ego has crossed it."""
    config = with_overrides(EpisodeConfig(policy="pomcpow", scenario="left"), {"world.kinds.blind": 0.1})
    held = _decisions(_eastbound(np.array([0.99, 0.01, 0.0])), config)
    assert all(d["crossing_clear"] is False and d["action_index"] != ACCELERATE for d in held)
    path = turn_path("left")
    belief = Belief(0.0, ego_at(path, 0.0, 0.0), (_eastbound(np.array([0.99, 0.01, 0.0])),))
    accelerations = np.asarray(config.actions, float)
    alone = [root_of(belief, path, config, seed).best_action(accelerations, config.pomcpow.tie_margin,
                                                              config.pomcpow.tie_tolerance, True)
             for seed in range(8)]
    assert sum(best == ACCELERATE for best in alone) >= 3


def test_crossing_in_one_goes_on_once_in_the_near_lane_while_the_crossing_is_clear() -> None:
    """The ego crawling inside the near lane (front 1.2 m into it, 1.6 m/s), a driver as likely
    blind as not 50 m away: the model sees the crossing through, so the ego never stops there."""
    config = with_overrides(EpisodeConfig(policy="pomcpow", scenario="left"), {"world.kinds.blind": 0.5})
    inside = _decisions(_eastbound(np.array([0.5, 0.5, 0.0])), config, 5.0, 1.6)
    assert all(d["crossing_clear"] is True and d["action_index"] == ACCELERATE for d in inside)


def test_crossing_in_one_holds_at_the_line_for_a_far_lane_driver_who_would_hit_the_merged_ego() -> None:
    """A westbound (far-lane) car 60 m out at 13 m/s, as likely blind as not. Accelerating at its
    hardest the ego is through the junction before the car gets there (a blind driver in the model
    follows the merged ego and brakes), but leaves the junction 10 m ahead of a driver closing at
    7 m/s, short of that driver's stopping gap: one who does not see the ego until it is its leader
    runs into it past the exit (as SUMO's blind drivers do). The ego waits; a driver known to yield
    lets it go, and so does the same doubted driver 80 m out, who is far enough behind."""
    config = with_overrides(EpisodeConfig(policy="pomcpow", scenario="left"), {"world.kinds.blind": 0.5})
    doubted = replace(car_track("w", 60.0, "west", 13.0, mu_cv=0.9), kinds=np.array([0.5, 0.5, 0.0]))
    assert _through_the_junction_with_a_following_blind_driver(doubted, config)
    held = _decisions(doubted, config)
    assert all(d["crossing_clear"] is False and d["action_index"] != ACCELERATE for d in held)
    yielding = _decisions(replace(doubted, kinds=np.array([1.0, 0.0, 0.0])), config)
    assert sum(d["action_index"] == ACCELERATE for d in yielding) >= 7
    far = _decisions(replace(car_track("w", 80.0, "west", 13.0, mu_cv=0.9), kinds=doubted.kinds), config)
    assert all(d["crossing_clear"] is True and d["action_index"] == ACCELERATE for d in far)


def _through_the_junction_with_a_following_blind_driver(track: Track, config: EpisodeConfig) -> bool:
    """Does the ego, accelerating at its hardest from the stop line, reach the junction's exit
    untouched in the planner's model with the car's driver blind at its mean (no noise)?"""
    path = turn_path("left")
    belief = Belief(0.0, ego_at(path, 0.0, 0.0), (track,))
    scene = scene_of(belief, path, config)._replace(accel_noise=0.0)
    means, _ = belief_lane_states(belief)
    cars = np.zeros((1, CAR_SIZE))
    cars[0, :3] = means[0]
    cars[0, V0] = max(means[0, 1], config.pomcpow.drivers.desired_speed)
    cars[0, KIND] = BLIND
    s, v = 0.0, 0.0
    while True:
        s, v, reward, terminal = step(scene, cars, s, v, scene.rollout_accelerate)
        if terminal:
            return s >= scene.s_cross and reward > 0.5 * scene.collision


def test_crossing_in_one_does_nothing_where_every_driver_yields() -> None:
    """Without a kind posterior (an all-yielding world) the rule never applies: nothing recorded."""
    config = EpisodeConfig(policy="pomcpow", scenario="left")
    assert all("crossing_clear" not in d for d in _decisions(_eastbound(None), config, seeds=2))


# ----------------------------------------------------------------------------------------------
# Recorded, and named in the failures
# ----------------------------------------------------------------------------------------------


def test_kinds_are_recorded_and_named_beside_each_collision(tmp_path: Path) -> None:
    """Always going into dense traffic of blind drivers: the recording holds each car's true kind
    (/truth) and each track's kind posterior (/belief), and `failures` names the driver's kind."""
    config = with_overrides(EpisodeConfig(scenario="left", policy="go"),
                            {"world.density": 1.0, "world.kinds.blind": 1.0})
    found = []
    for seed in range(4):
        path = tmp_path / f"go-{seed}.mcap"
        run_episode(config, seed, [McapRecorder(path)], episode_id=f"go-{seed}")
        history = read_history(path)
        assert {c.kind for w in history.truth_by_step.values() for c in w.cars} <= {"blind"}
        tracks = [t for b in history.beliefs.values() for t in b.tracks]
        assert tracks and all(t.kinds is not None and t.kinds.sum() == pytest.approx(1.0) for t in tracks)
        failure = classify(history)
        if failure is not None and failure.kind == "collision":
            found.append(failure)
    assert found
    assert all(f.driver_kind == "blind" and f.to_dict()["driver_kind"] == "blind" for f in found)


def test_a_one_kind_world_records_no_kinds(tmp_path: Path) -> None:
    path = tmp_path / "ttc.mcap"
    run_episode(EpisodeConfig(scenario="right"), 3, [McapRecorder(path)], episode_id="ttc")
    history = read_history(path)
    assert all(c.kind is None for w in history.truth_by_step.values() for c in w.cars)
    assert all(t.kinds is None for b in history.beliefs.values() for t in b.tracks)


def test_bench_planner_times_pomcpow_over_a_kind_posterior_and_refuses_a_bad_one() -> None:
    result = runner.invoke(app, ["bench", "planner", "--policy", "pomcpow", "--queries", "50", "--repeats", "2",
                                 "--no-cold", "--blind", "0.5", "--format", "json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["blind"] == 0.5
    for args in (["--blind", "1.5"], ["--blind", "0.5", "--policy", "pomcp"]):
        refused = runner.invoke(app, ["bench", "planner", *args])
        assert refused.exit_code == 2 and refused.stderr.startswith("error: --blind")
