"""Policies that fail in a known way, for the labelled failures (tests/test_failure_labels.py,
scripts/failure_labels.py): run as `--policy tests.forced_policies:EnterAndStop` from the checkout.

Both wait at the stop line for a gap a yielding driver can stop in (every measured car at least
`gap` seconds from the ego's line of travel, the TTC rule's measure), then drive in and stop
`stop_at` metres past the stop line, inside the junction. EnterAndStop stays there; EnterAndWait goes
on once no measured car is within `clear` metres of the junction's centre (a car that stops for it
nearer than that waits for it as it waits for the car)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from intersect.config import EpisodeConfig
from intersect.geometry import EgoPath
from intersect.policies import Decision
from intersect.policies.registry import policy_settings
from intersect.policies.ttc import time_to_line
from intersect.state import Belief, Measurement, Observation


class EnterAndStop:
    @dataclass(frozen=True)
    class Config:
        period: float = 0.1  # s between decisions
        gap: float = 6.0  # s: the least time of every car to the ego's line of travel before it goes
        stop_at: float = 4.0  # m past the stop line where it stops
        resume: bool = False  # (EnterAndWait) it goes on once no car is within `clear` m of the junction
        clear: float = 30.0  # m

    def __init__(self, config: EpisodeConfig) -> None:
        self.settings: EnterAndStop.Config = policy_settings(config)
        self.period = self.settings.period
        self.brake, self.accel = min(config.actions), max(config.actions)
        self.path: EgoPath | None = None
        self.phase = "waiting"

    def reset(self, path: EgoPath, rng: np.random.Generator) -> None:
        self.path = path
        self.phase = "waiting"

    def decide(self, belief: Belief, observation: Observation) -> Decision:
        assert self.path is not None, "reset() before decide()"
        ego = observation.ego
        if self.phase == "waiting":
            gap = min((time_to_line(ego, m) for m in observation.measurements), default=math.inf)
            self.phase = "entering" if gap >= self.settings.gap else "waiting"
        elif self.phase == "entering" and ego.s >= self.path.s_entry + self.settings.stop_at:
            self.phase = "standing"
        elif self.phase == "standing":
            near = min((math.hypot(m.x, m.y) for m in observation.measurements), default=math.inf)
            self.phase = "going" if self.settings.resume and near > self.settings.clear else "standing"
        if self.phase in ("entering", "going"):
            return Decision(self.accel, {"phase": self.phase})
        return Decision(self.brake if ego.speed > 0.0 else 0.0, {"phase": self.phase})


class EnterAndWait(EnterAndStop):
    """EnterAndStop that goes on once no car is within `clear` m of the junction's centre."""

    @dataclass(frozen=True)
    class Config(EnterAndStop.Config):
        resume: bool = True


class BeliefGo:
    """Goes, for good, once the belief puts every tracked car at least `gap` seconds from the ego's line
    of travel (the TTC rule's measure on the belief's means): a policy that trusts the belief."""

    @dataclass(frozen=True)
    class Config:
        period: float = 0.1
        gap: float = 3.0

    def __init__(self, config: EpisodeConfig) -> None:
        self.settings: BeliefGo.Config = policy_settings(config)
        self.period = self.settings.period
        self.accel = max(config.actions)
        self.going = False

    def reset(self, path: EgoPath, rng: np.random.Generator) -> None:
        self.going = False

    def decide(self, belief: Belief, observation: Observation) -> Decision:
        if not self.going:
            seen = [Measurement(t.id, float(t.mean[0]), float(t.mean[3]), t.heading,
                                math.hypot(float(t.mean[1]), float(t.mean[4])), t.length, t.width)
                    for t in belief.tracks]
            self.going = min((time_to_line(belief.ego, m) for m in seen), default=math.inf) >= self.settings.gap
        return Decision(self.accel if self.going else 0.0, {"going": self.going})
