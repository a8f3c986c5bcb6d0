"""A policy from outside the toolkit, as a reader would write one: creep to a sight line, then go
when the gap allows.

    intersect run --policy examples.creep_policy:CreepPolicy --episodes 20 --out runs/creep
    intersect run --policy examples.creep_policy:CreepPolicy --set policy_config.gap=3.0 ...

The ego rolls forward at walking pace from the stop line to a sight line just short of the main
road (where it stops, clear of the nearest lane). At every decision it measures the gap: the time
each approaching car needs to reach the ego's line of travel (the TTC rule's measure, Section IV-C).
Once that gap exceeds `gap` seconds for `consecutive` decisions in a row, it goes for good and
follows the IDM along its path behind whatever car is ahead. It reads the noisy measurements, not
the belief. Its settings are its `Config`: `--set policy_config.<field>=...`, checked against
`limits`, and recorded with every episode (docs/policies.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from intersect.config import EpisodeConfig
from intersect.geometry import EgoPath
from intersect.limits import at_least, positive
from intersect.policies import Decision
from intersect.policies.registry import policy_settings
from intersect.policies.ttc import idm_accel, leader_on_path, time_to_line
from intersect.state import Belief, Observation


class CreepPolicy:
    @dataclass(frozen=True)
    class Config:
        period: float = 0.1  # s between decisions
        sight_line: float = 2.0  # m past the stop line where the ego stops to look (the main road begins ~3.8 m on)
        creep_speed: float = 1.5  # m/s while creeping
        gap: float = 4.0  # s: the smallest time to the ego's line of travel that counts as a gap
        consecutive: int = 2  # decisions in a row with a gap before going

    limits = {"period": positive(10.0, "s"), "sight_line": at_least(0.0, 3.0, "m"),
              "creep_speed": positive(5.0, "m/s"), "gap": positive(60.0, "s"), "consecutive": at_least(1, 100)}

    def __init__(self, config: EpisodeConfig) -> None:
        self.settings: CreepPolicy.Config = policy_settings(config)
        self.period = self.settings.period
        self.brake, self.accel = min(config.actions), max(config.actions)
        self.v0 = config.world.speed_limit
        self.path: EgoPath | None = None
        self.going = False
        self.gaps = 0

    def reset(self, path: EgoPath, rng: np.random.Generator) -> None:
        self.path = path
        self.going = False
        self.gaps = 0

    def decide(self, belief: Belief, observation: Observation) -> Decision:
        assert self.path is not None, "reset() before decide()"
        ego = observation.ego
        gap = min((time_to_line(ego, m) for m in observation.measurements), default=math.inf)
        self.gaps = self.gaps + 1 if gap > self.settings.gap else 0
        self.going = self.going or self.gaps >= self.settings.consecutive
        if self.going:
            leader_gap, leader_speed = leader_on_path(self.path, ego, observation.measurements)
            accel = idm_accel(ego.speed, leader_gap, leader_speed, self.v0)  # the TTC rule's IDM
        else:
            accel = self.creep(ego.s, ego.speed)
        info = {"phase": "go" if self.going else "creep", "gap": gap if math.isfinite(gap) else None}
        return Decision(float(np.clip(accel, self.brake, self.accel)), info)

    def creep(self, s: float, speed: float) -> float:
        """Towards the sight line at creep speed, slowing so as to stop on it (1 m/s^2)."""
        left = max(self.settings.sight_line - s, 0.0)
        target = min(self.settings.creep_speed, math.sqrt(2.0 * 1.0 * left))
        return (target - speed) / self.period
