"""A learnt policy: a linear gap-acceptance rule over a few features of `intersect.env`'s
observation. At the stop line the ego holds (the action nearest 0 m/s^2) until the weighted features
sum above zero; then it goes (the largest action) and keeps going: once it has left the stop line it
never brakes, as the TTC policy's crossing phase does. examples/train_agent.py fits the weights on
the Gymnasium env; the same class runs in `intersect run`, its weights in its policy_config (so in
every recording):

    intersect run --config runs/agent/agent.toml --episodes 100 --seed 2026 --out runs/agent-eval

The features: a bias; `gap_left`, the time the first car approaching from the left (the near lane,
eastbound: the left turn crosses it, the right turn merges into it) needs to reach the ego's line
x = ego.x; and `gap`, the smaller of that and the same from the right (the far lane, westbound:
only the left turn enters it). Each time is capped at HORIZON and centred on HORIZON / 2 (-1: a car
at the line, 0: 3 s away, +1: none within 6 s), so that the sign of a weighted sum flips at a gap
of a few seconds, where the decision lies. "Go when no car is within T seconds on the lanes that
matter" is a weight vector: (1 - T / 3, 0, 1) for both lanes (the left turn), (1 - T / 3, 1, 0)
for the near lane only (the right turn); mixtures wait longer for one lane than for the other.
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
HORIZON = 6.0  # s: times to the ego's line beyond this count as this
FEATURES = ("bias", "gap_left", "gap")
CAR = 5  # features per car in the observation (present, dx, dy, vx, vy)


def times_to_line(obs: np.ndarray) -> tuple[float, float]:
    """Seconds until the first car approaching from the left (west) and from the right (east)
    reaches the ego's line x = ego.x (inf: none in sight)."""
    gaps = {-1.0: np.inf, 1.0: np.inf}  # side: -1 left, +1 right
    for present, dx, _dy, vx, _vy in obs[len(EGO_FEATURES):].reshape(-1, CAR):
        if present and dx * vx < 0 and abs(vx) > 0.1:
            side = float(np.sign(dx))
            gaps[side] = min(gaps[side], abs(dx) / abs(vx))
    return gaps[-1.0], gaps[1.0]


def centred(seconds: float) -> float:
    return (min(seconds, HORIZON) - HORIZON / 2) / (HORIZON / 2)


def features(obs: np.ndarray) -> np.ndarray:
    """FEATURES of one observation (see the module's docstring)."""
    left, right = times_to_line(obs)
    return np.array([1.0, centred(left), centred(min(left, right))])


def started(obs: np.ndarray) -> bool:
    """Whether the ego has left the stop line (its progress s and speed are 0 until it goes)."""
    return float(obs[0]) > 0.0 or float(obs[1]) > 0.0


def choose(weights: np.ndarray, obs: np.ndarray, actions: tuple[float, ...]) -> int:
    """The index of the action to take: go (the largest) once started or where weights . features > 0,
    else hold (the action nearest 0 m/s^2)."""
    if started(obs) or float(weights @ features(obs)) > 0.0:
        return int(np.argmax(actions))
    return int(np.argmin(np.abs(np.asarray(actions))))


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
