"""Driver kinds: the world's mix in real SUMO, the belief over each driver's kind, and pomcpow over it."""

from __future__ import annotations

import math
from collections import Counter

import pytest

from intersect.config import EpisodeConfig, with_overrides
from intersect.network import routes_xml
from intersect.world import SumoWorld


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
