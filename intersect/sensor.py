"""The ego's sensor: other cars' position and speed with white Gaussian noise (Table I)."""

from __future__ import annotations

import math

import numpy as np

from intersect.config import SensorConfig
from intersect.sight import LineOfSight
from intersect.state import Measurement, Observation, WorldState


class Sensor:
    def __init__(self, config: SensorConfig, rng: np.random.Generator, sight: LineOfSight | None = None) -> None:
        self.config = config
        self.rng = rng
        self.sight = sight

    def measure(self, state: WorldState) -> Observation:
        """Noisy position and speed of every car within range of the junction (and, on an occluded
        junction, in the line of sight); heading and the ego's own state exact. Cars are measured
        in id order so the noise stream is reproducible."""
        cfg = self.config
        seen = sorted((c for c in state.cars if math.hypot(c.x, c.y) <= cfg.range), key=lambda c: c.id)
        visibility = None
        if self.sight is not None:
            visibility = self.sight.look(state, tuple(seen))
            in_sight = set(visibility.seen)
            seen = [c for c in seen if c.id in in_sight]
        noise = self.rng.standard_normal((len(seen), 3))
        measurements = tuple(
            Measurement(c.id, c.x + cfg.sigma_p * n[0], c.y + cfg.sigma_p * n[1], c.heading,
                        c.speed + cfg.sigma_v * n[2], c.length, c.width)
            for c, n in zip(seen, noise, strict=True))
        return Observation(state.t, state.step, state.ego, measurements, visibility)
