"""Plain-data state of the world, the sensor and the belief.

Frames: x east, y north, metres, origin at the junction centre. Heading is in radians,
counter-clockwise from east (math convention), not SUMO's degrees-clockwise-from-north.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class CarState:
    """True state of another car, its centre point."""

    id: str
    x: float
    y: float
    heading: float
    speed: float
    accel: float
    length: float
    width: float
    kind: str | None = None  # the driver's true kind (config.KINDS) in a world with a mix of kinds, else None


@dataclass(frozen=True)
class EgoState:
    """The ego's exact state; `s` is the arc length of its front bumper along its path."""

    s: float
    x: float
    y: float
    heading: float
    speed: float
    accel: float
    length: float
    width: float


@dataclass(frozen=True)
class WorldState:
    """What is true at one SUMO step."""

    t: float  # s since the episode started
    step: int  # SUMO steps since the episode started
    ego: EgoState
    cars: tuple[CarState, ...]


@dataclass(frozen=True)
class Measurement:
    """One noisy measurement of one car: position and speed noisy, heading exact."""

    id: str
    x: float
    y: float
    heading: float
    speed: float
    length: float
    width: float


@dataclass(frozen=True)
class Observation:
    t: float
    step: int
    ego: EgoState  # exact
    measurements: tuple[Measurement, ...]


@dataclass(frozen=True)
class Track:
    """The belief about one car: IMM mean and covariance in [x, vx, ax, y, vy, ay] and model
    probabilities (mu_cv, mu_ca)."""

    id: str
    mean: np.ndarray  # (6,)
    cov: np.ndarray  # (6, 6)
    mu: np.ndarray  # (2,) [mu_cv, mu_ca]
    heading: float
    length: float
    width: float
    age: int = 0  # updates since the track started
    # Pr(kind) per config.KINDS, the belief over the driver's kind (intersect.policies.kinds); None where the
    # world has one kind only (every driver yields)
    kinds: np.ndarray | None = None


@dataclass(frozen=True)
class Belief:
    """The belief at a decision: the ego's exact state and one track per other car."""

    t: float
    ego: EgoState
    tracks: tuple[Track, ...] = field(default_factory=tuple)
