"""A learnt policy: a linear go/wait rule over a few features of `intersect.env`'s observation.
Where the weighted features sum above zero it accelerates (the largest action), else it waits
(brakes hardest while moving, holds at rest). examples/train_agent.py fits the weights on the
Gymnasium env; the same class runs in `intersect run`, its weights in its policy_config (so in
every recording):

    intersect run --config runs/agent/agent.toml --episodes 100 --seed 2026 --out runs/agent-eval
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from intersect.config import EpisodeConfig
from intersect.env import EGO_FEATURES, encode
from intersect.geometry import EgoPath
from intersect.limits import Range, positive
from intersect.policies import Decision
from intersect.policies.registry import policy_settings
from intersect.state import Belief, Observation

CARS = 6  # the env's default observation: 6 nearest cars, no belief
HORIZON = 10.0  # s: times to the ego's line beyond this count as this
FEATURES = ("bias", "speed", "progress", "gap_left", "gap_right", "gap")
CAR = 5  # features per car in the observation (present, dx, dy, vx, vy)


def features(obs: np.ndarray) -> np.ndarray:
    """Bias, speed, progress into the junction, and the time the nearest cars coming from the left
    and from the right need to reach the ego's line (x = its x), each capped at HORIZON, scaled to ~1."""
    s, speed = float(obs[0]), float(obs[1])
    cars = obs[len(EGO_FEATURES):].reshape(-1, CAR)
    gaps = {-1.0: HORIZON, 1.0: HORIZON}  # side: -1 left (west), +1 right (east)
    for present, dx, _dy, vx, _vy in cars:
        if present and dx * vx < 0 and abs(vx) > 0.1:
            side = float(np.sign(dx))
            gaps[side] = min(gaps[side], abs(dx) / abs(vx))
    left, right = gaps[-1.0], gaps[1.0]
    return np.array([1.0, speed / 10.0, s / 10.0, left / HORIZON, right / HORIZON, min(left, right) / HORIZON])


def choose(weights: np.ndarray, obs: np.ndarray, actions: tuple[float, ...]) -> int:
    """The index of the action to take: go (the largest) if weights . features > 0, else wait."""
    if float(weights @ features(obs)) > 0.0:
        return int(np.argmax(actions))
    moving = float(obs[1]) > 0.0
    return int(np.argmin(actions)) if moving else int(np.argmin(np.abs(np.asarray(actions))))


class LinearAgent:
    @dataclass(frozen=True)
    class Config:
        period: float = 0.25  # s: the env's decision period it was trained at
        weights: tuple[float, ...] = (0.0,) * len(FEATURES)  # one per feature; all 0: it never goes

    limits = {"period": positive(10.0, "s"), "weights": Range(-1e3, 1e3)}

    def __init__(self, config: EpisodeConfig) -> None:
        settings: LinearAgent.Config = policy_settings(config)
        self.period = settings.period
        self.actions = config.actions
        if len(settings.weights) != len(FEATURES):
            raise ValueError(f"policy_config.weights holds {len(settings.weights)} values: give one per feature "
                             f"({', '.join(FEATURES)})")
        self.weights = np.asarray(settings.weights, float)
        self.path: EgoPath | None = None

    def reset(self, path: EgoPath, rng: np.random.Generator) -> None:
        self.path = path

    def decide(self, belief: Belief, observation: Observation) -> Decision:
        assert self.path is not None, "reset() before decide()"
        index = choose(self.weights, encode(belief, observation, self.path, CARS), self.actions)
        return Decision(float(self.actions[index]), {"action_index": index})
