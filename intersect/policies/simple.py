"""Baselines without search: uniform random actions, and always-accelerate (to provoke collisions)."""

from __future__ import annotations

import numpy as np

from intersect.config import EpisodeConfig
from intersect.geometry import EgoPath
from intersect.policies.base import Decision
from intersect.state import Belief, Observation


class RandomPolicy:
    """Uniform over the action set at every decision (Tables IV and V, 'Random')."""

    def __init__(self, config: EpisodeConfig) -> None:
        self.actions = config.actions
        self.period = config.random.period
        self.rng = np.random.default_rng(0)

    def reset(self, path: EgoPath, rng: np.random.Generator) -> None:
        self.rng = rng

    def decide(self, belief: Belief, observation: Observation) -> Decision:
        index = int(self.rng.integers(len(self.actions)))
        return Decision(self.actions[index], {"action_index": index})


class GoPolicy:
    """Accelerates as hard as allowed, whatever the traffic: drives the ego into it on purpose."""

    def __init__(self, config: EpisodeConfig) -> None:
        self.accel = max(config.actions)
        self.period = config.ttc.period

    def reset(self, path: EgoPath, rng: np.random.Generator) -> None:
        pass

    def decide(self, belief: Belief, observation: Observation) -> Decision:
        return Decision(self.accel, {})
