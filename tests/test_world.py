"""The SUMO world: geometry, exact ego control, and our own collision check, in real SUMO."""

from __future__ import annotations

import math

import numpy as np
import pytest

from intersect.config import EpisodeConfig, with_overrides
from intersect.episode import run_episode
from intersect.kinematics import boxes_overlap
from intersect.state import CarState, EgoState, WorldState
from intersect.world import SumoWorld, collisions


def box(x: float, y: float, heading: float, length: float, width: float) -> tuple[float, ...]:
    return (x, y, math.cos(heading), math.sin(heading), length, width)


def test_rectangles_overlap_respects_orientation() -> None:
    a = box(0, 0, 0.0, 4.0, 2.0)
    assert boxes_overlap(a, box(3.9, 0, 0.0, 4.0, 2.0))
    assert not boxes_overlap(a, box(4.1, 0, 0.0, 4.0, 2.0))
    # Rotated 90 degrees, the same centre offset along y now touches (length along y).
    assert boxes_overlap(a, box(0, 2.9, math.pi / 2, 4.0, 2.0))
    assert not boxes_overlap(a, box(0, 3.1, math.pi / 2, 4.0, 2.0))
    # Diagonal near miss that axis-aligned boxes would call a hit.
    assert not boxes_overlap(box(0, 0, math.pi / 4, 4.0, 1.0), box(2.2, -2.2, math.pi / 4, 4.0, 1.0))


def _state(ego_xy: tuple[float, float], car_xy: tuple[float, float], car_heading: float) -> WorldState:
    ego = EgoState(0.0, *ego_xy, math.pi / 2, 0.0, 0.0, 4.5, 1.8)
    car = CarState("c", *car_xy, car_heading, 10.0, 0.0, 5.0, 1.8)
    return WorldState(0.0, 0, ego, (car,))


def test_collision_check_sees_oriented_overlap() -> None:
    assert [c.id for c in collisions(_state((0, 0), (0, 3.0), 0.0))] == ["c"]  # car across the bonnet
    assert collisions(_state((0, 0), (0, 3.3), 0.0)) == []


@pytest.mark.parametrize("scenario", ["right", "left"])
def test_ego_applies_commanded_acceleration_exactly(scenario: str) -> None:
    world = SumoWorld(EpisodeConfig(scenario=scenario), sumo_seed=3)
    try:
        start = world.state()
        assert start.ego.speed == 0.0 and abs(start.ego.s) < 1e-9
        for _ in range(40):  # 2 s at +2 m/s^2
            state = world.step(2.0)
        assert state.ego.speed == pytest.approx(4.0, abs=1e-9)
        assert state.ego.s == pytest.approx(0.5 * 2.0 * 2.0**2, abs=1e-6)  # Eq. (1): ballistic update
        # The ego's rectangle from SUMO matches the path geometry the planner uses.
        x, y, heading = world.path.body(state.ego.s, state.ego.length)
        assert math.hypot(x - state.ego.x, y - state.ego.y) < 0.15  # SUMO's interpolation of its own lane
        assert abs(math.remainder(heading - state.ego.heading, 2 * math.pi)) < 0.02
        for _ in range(10):
            state = world.step(-4.0)
        assert state.ego.speed == pytest.approx(2.0, abs=1e-9)
        for _ in range(40):
            state = world.step(-4.0)
        assert state.ego.speed == 0.0  # kept in [0, max]
    finally:
        world.close()


def test_path_turns_the_right_way() -> None:
    for scenario, end_heading in (("right", 0.0), ("left", math.pi)):
        world = SumoWorld(EpisodeConfig(scenario=scenario), sumo_seed=1)
        try:
            path = world.path
            assert path.s_entry == 0.0 < path.s_exit < path.s_goal
            h = path.pose(path.s_goal)[2]
            assert abs(math.remainder(h - end_heading, 2 * math.pi)) < 0.05
        finally:
            world.close()


def test_density_sets_the_flow_of_traffic() -> None:
    """Density = probability per second that a vehicle enters, both directions together."""
    warmup = 300.0
    for density in (0.2, 0.6):
        config = with_overrides(EpisodeConfig(), {"world.density": density, "world.warmup": warmup})
        world = SumoWorld(config, sumo_seed=5)
        try:
            ids = [v for v in world.sumo.vehicle.getIDList() if v != "ego"]
        finally:
            world.close()
        # Each flow numbers its vehicles in order of entry: its newest id counts them.
        newest: dict[str, int] = {}
        for v in ids:
            flow, number = v.split(".")
            newest[flow] = max(newest.get(flow, 0), int(number) + 1)
        entered = sum(newest.values())
        expected = density * warmup
        assert abs(entered - expected) < 4 * math.sqrt(expected), (density, entered)
        assert {v.split(".")[0] for v in ids} == {"eastbound", "westbound"}


def test_forced_crash_is_detected_in_real_sumo() -> None:
    """Always accelerating into dense traffic, whose drivers do not yield to a car already in the
    junction, must end in a collision that our check sees (SUMO's would not: see world.py)."""
    config = with_overrides(EpisodeConfig(scenario="left", policy="go"),
                            {"world.density": 1.0, "world.idm.ignore_junction_foe_prob": 1.0})
    outcomes = [run_episode(config, seed) for seed in range(3)]
    crashes = [r for r in outcomes if r.outcome == "collision"]
    assert crashes, [r.outcome for r in outcomes]
    assert all(r.collision_with and r.collision_with != "ego" for r in crashes)
    event = crashes[0].events[0]
    assert event.kind == "collision" and event.relative_speed is not None and event.relative_speed > 0
    assert np.isfinite(event.x) and abs(event.x) < 20 and abs(event.y) < 20
