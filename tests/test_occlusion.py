"""Occluded junctions: line of sight whose answers geometry gives, obstacles drawn from the episode's
seed and put into SUMO, hidden-car births at the configured rate, tracks kept behind obstacles,
the /visibility topic and the obstacles round-tripping the .mcap and reaching the .rrd, the metrics
of creeping and committing, and the open junction left as it was."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from analysis.failures import classify
from analysis.metrics import commit_index, creep_distance, creep_time, episode_metrics
from intersect.belief import BeliefTracker
from intersect.config import ConfigError, EpisodeConfig, to_dict, with_overrides
from intersect.episode import EpisodeStepper, run_episode
from intersect.occlusion import Obstacle, box, draw_obstacles, edges, episode_obstacles, occlusion_model
from intersect.sight import (
    LineOfSight,
    birth_rate,
    blocked,
    ray_reach,
    seen_mask,
    visibility_polygon,
)
from intersect.state import CarState, EgoState, Measurement, Observation, WorldState
from recordings.format.history import read_history
from recordings.format.mcap_writer import McapRecorder
from recordings.format.memory import MemoryRecorder
from recordings.rerun.recorder import RerunRecorder
from recordings.rerun.rrd_reader import read_rrd

WALL = (Obstacle("wall", "building", box(4.0, -1.0, 5.0, 1.0)),)  # 1 m thick, from y = -1 to 1, x = 4..5
ORIGIN = np.zeros(2)


def car(cid: str, x: float, y: float, heading: float = 0.0, length: float = 4.0, width: float = 1.8) -> CarState:
    return CarState(cid, x, y, heading, 10.0, 0.0, length, width)


# --- line of sight: answers known by geometry ---------------------------------------------------

def test_a_point_straight_behind_a_wall_is_hidden_and_one_beside_it_is_seen() -> None:
    targets = np.array([[10.0, 0.0], [10.0, 3.0], [3.0, 0.0], [10.0, -2.5]])
    # behind; above the wall's top edge (the line at y = 3 x / 10 passes x = 4 at 1.2 > 1); in front; below
    assert blocked(ORIGIN, targets, edges(WALL)).tolist() == [True, False, False, False]


def test_the_shadow_of_a_wall_ends_where_the_line_through_its_corner_does() -> None:
    # from the origin past the corner (4, 1) the shadow's edge is the line y = x / 4: at x = 20 it is y = 5
    below, above = np.array([[20.0, 4.9]]), np.array([[20.0, 5.1]])
    assert blocked(ORIGIN, below, edges(WALL)).item()
    assert not blocked(ORIGIN, above, edges(WALL)).item()


def test_a_ray_stops_at_the_first_face_it_meets() -> None:
    reach = ray_reach(ORIGIN, np.array([0.0, math.pi / 2, math.pi]), edges(WALL), 50.0)
    assert reach[0] == pytest.approx(4.0)  # the wall's near face
    assert reach[1] == pytest.approx(50.0) and reach[2] == pytest.approx(50.0)  # nothing there: the range


def test_the_visibility_polygon_has_the_wall_cut_out_of_the_sensor_disc() -> None:
    polygon = visibility_polygon(ORIGIN, edges(WALL), 50.0, 360)
    r = np.hypot(polygon[:, 0], polygon[:, 1])
    angles = np.arctan2(polygon[:, 1], polygon[:, 0])
    behind = np.abs(angles) < math.atan2(1.0, 5.0) - 1e-3  # rays that reach the near face (x = 4)
    assert np.allclose(r[behind] * np.cos(angles[behind]), 4.0)
    assert np.allclose(r[np.abs(angles) > math.atan2(1.0, 4.0) + 1e-3], 50.0)


def test_a_car_partly_out_of_the_shadow_is_seen() -> None:
    hidden = car("hidden", 20.0, 0.0)
    peeking = car("peeking", 20.0, 4.5, width=2.0)  # its left corners at y = 5.5, above the shadow's 5.0
    assert seen_mask(ORIGIN, (hidden, peeking), edges(WALL)).tolist() == [False, True]


# --- cars that hide cars (world.occlusion = "urban_traffic") ----------------------------------------

def ego_at(y: float) -> EgoState:
    return EgoState(0.0, 1.6, y - 2.25, math.pi / 2, 0.0, 0.0, 4.5, 1.8)


def on_ray(cid: str, sensor: tuple[float, float], angle: float, distance: float) -> CarState:
    """A car `distance` m from the sensor along the ray at `angle`, heading along it."""
    return car(cid, sensor[0] + distance * math.cos(angle), sensor[1] + distance * math.sin(angle), angle)


SENSOR = (1.6, -7.0)  # ego_at(-7.0)'s front bumper
WEST_NORTH_WEST = math.radians(160.0)
NEAR, FAR = on_ray("near", SENSOR, WEST_NORTH_WEST, 15.0), on_ray("far", SENSOR, WEST_NORTH_WEST, 30.0)


def look(occlusion: str, cars: tuple[CarState, ...]):  # noqa: ANN201 (a Visibility)
    config = with_overrides(EpisodeConfig(), {"world.occlusion": occlusion})
    return LineOfSight(config, (), np.random.default_rng(1)).look(WorldState(0.0, 0, ego_at(-7.0), cars), cars)


def test_a_car_straight_behind_another_is_hidden_only_where_cars_occlude() -> None:
    # the near car's body (13-17 m out, 0.9 m either side of the ray) covers every ray to the far
    # car's centre and corners (28-32 m out, also 0.9 m either side): their angles are smaller
    assert seen_mask(np.array(SENSOR), (NEAR, FAR), np.empty((0, 2, 2)), (NEAR, FAR)).tolist() == [True, False]
    assert seen_mask(np.array(SENSOR), (NEAR, FAR), np.empty((0, 2, 2))).tolist() == [True, True]
    traffic, urban = look("urban_traffic", (NEAR, FAR)), look("urban", (NEAR, FAR))
    assert traffic.seen == ("near",) and traffic.hidden == ("far",)
    assert urban.seen == ("near", "far") and urban.hidden == ()
    beside = on_ray("beside", SENSOR, WEST_NORTH_WEST + math.radians(10.0), 30.0)  # out of the near car's shadow
    assert look("urban_traffic", (NEAR, beside)).hidden == ()


def test_the_visibility_polygon_and_the_lanes_sight_are_cut_by_a_cars_body() -> None:
    traffic, urban = look("urban_traffic", (NEAR,)), look("urban", (NEAR,))
    reach = EpisodeConfig().sensor.range
    sensor = np.array(SENSOR)
    r_traffic = np.hypot(*(traffic.polygon - sensor).T)
    angles = np.arctan2(*(traffic.polygon - sensor).T[::-1])
    through = np.abs(angles - WEST_NORTH_WEST) < 0.5 * math.atan2(0.9, 13.0)  # rays that meet its near face
    assert through.any() and np.all(r_traffic[through] < 13.1) and np.all(r_traffic[through] > 12.9)
    assert np.allclose(np.hypot(*(urban.polygon - sensor).T), reach)  # no obstacle, no cut: the disc
    # a car on the eastbound lane, 18-22 m west of the junction centre, hides the lane beyond its east end
    queued = car("queued", -20.0, -1.6)
    lane_traffic, lane_urban = look("urban_traffic", (queued,)), look("urban", (queued,))
    assert lane_traffic.visible_distance["eastbound"] == pytest.approx(18.0)  # the first sample behind: 18.5 m
    # the shadow ends where the line past its far corner (-22, -2.5) meets the lane, 26.7 m out: 9 samples
    assert lane_traffic.occluded_length["eastbound"] == 9.0 and lane_traffic.occluded_length["westbound"] == 0.0
    assert lane_urban.visible_distance["eastbound"] == reach and lane_urban.occluded_length["eastbound"] == 0.0
    assert lane_traffic.seen == ("queued",)  # its own body does not hide it
    assert traffic.occluders is not None and len(traffic.occluders) == 0  # the planner's: the static ones


# --- obstacles ------------------------------------------------------------------------------------

def test_obstacles_come_from_the_episodes_seed_and_the_presets_hold_their_shapes() -> None:
    urban = with_overrides(EpisodeConfig(), {"world.occlusion": "urban"})
    a, b = episode_obstacles(urban, 11), episode_obstacles(urban, 11)
    assert a == b and a != episode_obstacles(urban, 12)
    for seed in range(20):
        kinds = {o.id for o in episode_obstacles(urban, seed) if o.kind == "building"}
        assert {"building_sw", "building_se"} <= kinds  # a typical urban corner: both corners built
    icra = occlusion_model(with_overrides(EpisodeConfig(), {"world.occlusion": "icra2018"}))
    assert icra is not None
    widths = set()
    for seed in range(60):
        for ob in draw_obstacles(icra, 3.2, np.random.default_rng(seed)):
            xs = [c[0] for c in ob.corners]
            if ob.id == "building_se":
                widths.add(round(max(xs) - min(xs), 6))
                assert min(xs) - 3.2 == pytest.approx((20.0 - (max(xs) - min(xs))) / 2)  # centred in its corner
    assert widths == {5.0, 10.0, 15.0, 20.0}


def test_obstacles_are_polygons_in_sumo_and_in_the_header() -> None:
    config = with_overrides(EpisodeConfig(), {"world.occlusion": "urban", "world.warmup": 1.0})
    with EpisodeStepper(config, 3) as stepper:
        polygons = stepper.world.sumo.polygon
        assert sorted(polygons.getIDList()) == sorted(o.id for o in stepper.obstacles)
        for ob in stepper.obstacles:
            assert np.allclose(polygons.getShape(ob.id), ob.corners)
            assert polygons.getType(ob.id) == ob.kind


def test_the_open_junction_is_left_as_it_was() -> None:
    config = EpisodeConfig().validate()
    assert "occlusion" not in to_dict(config) and "occlusion" not in to_dict(config)["world"]
    assert occlusion_model(config) is None
    with EpisodeStepper(with_overrides(config, {"world.warmup": 1.0}), 3) as stepper:
        point = stepper.start()
        assert point is not None and point.observation.visibility is None
        assert stepper.world.sumo.polygon.getIDList() == () and stepper.obstacles == ()


def test_bad_occlusion_settings_are_refused_with_one_line() -> None:
    with pytest.raises(ConfigError, match="unknown occlusion 'suburb': use one of none, icra2018, urban, "
                                          "urban_traffic$"):
        with_overrides(EpisodeConfig(), {"world.occlusion": "suburb"})
    with pytest.raises(ConfigError, match="unknown occlusion 'custom'"):
        with_overrides(EpisodeConfig(), {"world.occlusion": "custom"})
    with pytest.raises(ConfigError, match=r"^config key 'occlusion.building_width' was removed: the obstacles are "
                                          r"drawn from a preset's distribution: world.occlusion=icra2018\|urban"):
        with_overrides(EpisodeConfig(), {"occlusion.building_width": [30.0, 20.0]})
    with pytest.raises(ConfigError, match=r"^config key 'occlusion.vehicles_occlude' was removed: .*"
                                          r"world.occlusion=urban_traffic$"):
        with_overrides(EpisodeConfig(), {"occlusion.vehicles_occlude": True})


@pytest.mark.parametrize(("value", "refusal"), [
    ((30.0, 20.0), r"=\[30.0, 20.0\] has its low end above its high end"),
    ((5.0,), r"=\[5.0\] is not an interval: give two numbers \[low, high\]"),
    ((5.0, 20.0, 30.0), r"=\[5.0, 20.0, 30.0\] is not an interval"),
    (5.0, r"=5.0 is not an interval"),
    ((-1.0, 5.0), r"=-1.0 is outside the allowed range \[0, 500\] m"),
    ((5.0, math.inf), r"=inf is not a finite number"),
    ((5.0, math.nan), r"=nan is not a finite number"),
])
def test_an_interval_field_takes_two_finite_numbers_in_range_low_first(value: object, refusal: str) -> None:
    """A [low, high] field (`setting(..., interval=True)`, as an external policy may declare one):
    both ends in the field's range, low <= high."""
    from dataclasses import dataclass

    from intersect.schema import at_least, field_problems, setting

    @dataclass(frozen=True)
    class Planted:
        span: tuple[float, float] = setting((5.0, 20.0), at_least(0.0, 500.0, "m"), interval=True)

    problems = list(field_problems(Planted(span=value)))  # type: ignore[arg-type]
    assert len(problems) == 1 and re.match(f"^span{refusal}", problems[0]), problems
    assert list(field_problems(Planted(span=(5.0, 30.0)))) == []


def test_a_recording_with_the_obstacle_distributions_keys_reads_without_them() -> None:
    """Occluded recordings from before the presets held the distribution carry its keys (some as
    `_min`/`_max` pairs): a preset's recording reads without them (intersect.config.RETIRED); one of
    the retired "custom" distribution is refused in one line."""
    from intersect.config import ConfigError, from_recorded

    config = to_dict(with_overrides(EpisodeConfig(), {"world.occlusion": "urban"}), full=True)
    config["occlusion"].update({"building_prob": 0.75, "building_width": [5.0, 20.0], "far_side": False,
                                "building_width_min": 7.5, "parked_to": 44.0, "rays": 180,
                                "vehicles_occlude": False})
    read = from_recorded(config)
    assert read == with_overrides(EpisodeConfig(), {"world.occlusion": "urban"})
    config["world"]["occlusion"] = "custom"
    with pytest.raises(ConfigError, match=r'world.occlusion="custom" \(obstacles drawn from the occlusion '
                                          r"section's own distribution\), a variant since removed"):
        from_recorded(config)


# --- the belief over what cannot be seen ------------------------------------------------------------

def test_hidden_cars_are_born_at_the_traffics_density_over_the_occluded_stretch() -> None:
    config = with_overrides(EpisodeConfig(), {"world.occlusion": "urban", "world.density": 0.6,
                                              "occlusion.phantoms": 1000})
    # a long wall along the south kerb west of the minor road hides the eastbound lane from 6 m out
    wall = (Obstacle("kerb", "building", box(-100.0, -3.4, -6.0, -3.3)),)
    sight = LineOfSight(config, wall, np.random.default_rng(5))
    state = WorldState(0.0, 0, ego_at(-7.0), ())
    draws = [sight.look(state, ()) for _ in range(400)]
    occluded = draws[0].occluded_length["eastbound"]
    assert occluded > 50 and draws[0].occluded_length["westbound"] == 0.0
    counts = np.array([sum(p.lane == "eastbound" for p in d.phantoms) for d in draws])
    expected = birth_rate(config) * occluded
    assert abs(counts.mean() - expected) < 4 * math.sqrt(expected / len(draws))  # Poisson: mean = variance
    assert abs(counts.var() - expected) < 0.35 * expected
    points = [(p.x, p.y) for d in draws for p in d.phantoms]
    assert all(y == pytest.approx(-1.6) and x <= -draws[0].visible_distance["eastbound"] + 0.5 for x, y in points)


def test_a_track_out_of_sight_is_predicted_until_it_could_be_anywhere() -> None:
    config = EpisodeConfig()
    tracker = BeliefTracker(config.belief, config.sensor, coast_sigma=3.0)
    ego = ego_at(-7.0)
    for k in range(8):
        m = Measurement("a", -60.0 + 1.39 * k, -1.6, 0.0, 13.9, 5.0, 1.8)
        tracker.update(Observation(0.1 * k, k, ego, (m,)), 0.1)
    kept, t = 0, 0.8
    while True:
        belief = tracker.update(Observation(t, 0, ego, ()), 0.1)
        if not belief.tracks:
            break
        track = belief.tracks[0]
        assert track.mean[0] > -60.0 + 1.39 * 7  # predicted on along the lane
        kept += 1
        t += 0.1
    assert kept > 5  # kept for a while, then dropped
    spread = math.sqrt(max(track.cov[0, 0], track.cov[3, 3]))
    assert spread <= 3.0
    assert not BeliefTracker(config.belief, config.sensor).update(Observation(0, 0, ego, ()), 0.1).tracks


# --- recording ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def occluded_episode(tmp_path_factory: pytest.TempPathFactory) -> tuple[MemoryRecorder, Path, Path]:
    root = tmp_path_factory.mktemp("occluded")
    config = with_overrides(EpisodeConfig(), {"world.occlusion": "urban", "policy": "creep", "scenario": "left",
                                              "world.timeout": 15.0, "world.density": 0.4})
    memory, mcap, rrd = MemoryRecorder(), root / "ep.mcap", root / "ep.rrd"
    run_episode(config, 21, [memory, McapRecorder(mcap), RerunRecorder(rrd)])
    return memory, mcap, rrd


def test_visibility_and_obstacles_round_trip_the_mcap(occluded_episode: tuple[MemoryRecorder, Path, Path]) -> None:
    memory, mcap, _ = occluded_episode
    history = read_history(mcap)
    assert memory.header is not None and history.obstacles == memory.header.obstacles and history.obstacles
    assert history.occlusion_seeds == memory.header.occlusion_seeds
    looked = {r.truth.step: r.observation.visibility for r in memory.records if r.observation is not None}
    assert set(history.visibility) == set(looked) and looked
    for step, v in looked.items():
        got = history.visibility[step]
        assert v is not None
        assert got.seen == v.seen and got.hidden == v.hidden
        assert got.visible_distance == v.visible_distance and got.occlusion_edge == v.occlusion_edge
        assert np.allclose(got.polygon, v.polygon, atol=1e-3)
        assert [(p.lane, round(p.x, 4)) for p in got.phantoms] == [(p.lane, round(p.x, 4)) for p in v.phantoms]
        assert {m.id for m in history.observations[step].measurements} == set(v.seen)
    assert any(v.hidden for v in looked.values())  # the buildings hid someone
    assert history.steps()[0].observation is not None and history.steps()[0].observation.visibility is not None


def test_an_urban_traffic_episode_records_cars_hidden_by_cars_and_reads_back(tmp_path: Path) -> None:
    """A real SUMO episode on urban_traffic: the same obstacles as urban's for the same seed, its
    /visibility round-trips the .mcap, and some car out of sight is one the obstacles alone leave in sight."""
    config = with_overrides(EpisodeConfig(), {"world.occlusion": "urban_traffic", "policy": "creep",
                                              "scenario": "left", "world.timeout": 15.0, "world.density": 0.6})
    memory, mcap = MemoryRecorder(), tmp_path / "ep.mcap"
    run_episode(config, 21, [memory, McapRecorder(mcap)])
    history = read_history(mcap)
    assert memory.header is not None and history.occlusion_seeds is not None
    urban = with_overrides(config, {"world.occlusion": "urban"})
    assert history.obstacles == episode_obstacles(urban, history.occlusion_seeds[0]) and history.obstacles
    looked = {r.truth.step: (r.truth, r.observation.visibility) for r in memory.records if r.observation is not None}
    assert set(history.visibility) == set(looked) and looked
    behind_cars = 0
    for step, (truth, v) in looked.items():
        got = history.visibility[step]
        assert v is not None and got.seen == v.seen and got.hidden == v.hidden
        assert np.allclose(got.polygon, v.polygon, atol=1e-3) and got.visible_distance == v.visible_distance
        hidden = tuple(c for c in truth.cars if c.id in v.hidden)
        by_obstacles = seen_mask(np.asarray(v.sensor), hidden, edges(history.obstacles))
        behind_cars += int(by_obstacles.sum())  # out of sight only because a car stood in the way
    assert behind_cars > 0


def test_the_rrd_draws_obstacles_the_visible_region_and_the_phantoms(
        occluded_episode: tuple[MemoryRecorder, Path, Path]) -> None:
    memory, _, rrd = occluded_episode
    recording = read_rrd(rrd)
    static = recording.entity("/world/obstacles/**", index=None)
    assert static.height > 0
    region = recording.entity("/world/visibility/region")
    measured = [r for r in memory.records if r.observation is not None]
    assert region.height == len(measured)
    phantoms = sum(len(r.observation.visibility.phantoms) for r in measured)  # type: ignore[union-attr]
    if phantoms:
        assert recording.entity("/world/visibility/phantoms").height > 0


def test_the_metrics_read_the_commit_and_the_sight_then(occluded_episode: tuple[MemoryRecorder, Path, Path]) -> None:
    _, mcap, _ = occluded_episode
    row = episode_metrics(read_history(mcap))
    assert row["creep_distance"] >= 0 and row["creep_time"] >= 0
    assert row["commit_t"] is not None
    assert row["visible_eastbound"] is not None and row["visible_westbound"] is not None


def test_commit_creep_time_and_distance_on_a_known_trajectory() -> None:
    dt = 0.5
    # creeps, stands, creeps on at a constant 1 m/s, then accelerates away (and stops past the exit)
    speed = np.array([0, 0, 1, 1.5, 0, 0, 1, 1, 3, 5, 7, 9, 9, 0], float)
    accel = np.append(np.diff(speed) / dt, 0.0)
    s = np.cumsum(speed) * dt - 1.0
    commit = commit_index(s, speed, accel, s_exit=17.0)
    assert commit == 6  # holding 1 m/s there; from there it accelerated out of the junction
    assert creep_time(speed, commit, dt) == pytest.approx(1.0)  # two creeping steps before it
    assert creep_distance(s, commit) == pytest.approx(s[6])
    rolling = np.array([0, 1, 2, 3, 4, 5, 6, 7, 8], float)  # accelerates from rest without a pause
    assert commit_index(np.cumsum(rolling) * dt, rolling, np.full(9, 2.0), s_exit=100.0) == 0


# --- the scenario: going blind collides, creeping first does not --------------------------------------

BLIND_CORNER = {"world.occlusion": "urban", "scenario": "left", "world.density": 0.5,
                # drivers who do not yield to a car on the junction (they could not see it either)
                "world.idm.ignore_junction_foe_prob": 1.0}
BLIND_SEED = 3752344556970237218  # an episode of this traffic in which a hidden car arrives just as the ego goes


@pytest.mark.parametrize("policy", ["ttc", "creep"])
def test_going_blind_collides_with_a_hidden_car_and_creeping_first_does_not(policy: str, tmp_path: Path) -> None:
    config = with_overrides(EpisodeConfig(), {**BLIND_CORNER, "policy": policy})
    memory, mcap = MemoryRecorder(), tmp_path / "ep.mcap"
    result = run_episode(config, BLIND_SEED, [memory, McapRecorder(mcap)])
    row = episode_metrics(read_history(mcap))
    phases = [r.decision.info["phase"] for r in memory.records if r.decision is not None]
    if policy == "ttc":  # TTC on the visible cars goes at once, and a car it could not see hits it
        assert result.outcome == "collision" and row["collision_unseen"] is True
        failure = classify(read_history(mcap))
        assert failure is not None and failure.failure_class == "came_out_of_occlusion"
        assert row["creep_distance"] < 0.1 and row["creep_time"] == 0.0
        return
    assert result.outcome != "collision"
    first_crossing = phases.index("crossing")
    assert "creeping" in phases[:first_crossing]  # it crept to look before it went
    assert row["creep_distance"] > 2.0 and row["creep_time"] > 0.0
    assert min(row["visible_eastbound"], row["visible_westbound"]) >= config.world.speed_limit * config.ttc.threshold
