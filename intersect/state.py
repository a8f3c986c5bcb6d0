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
class Phantom:
    """A hypothesis of a car nobody has seen: on `lane`, somewhere it is out of sight."""

    lane: str
    x: float
    y: float
    heading: float
    speed: float


@dataclass(frozen=True)
class Visibility:
    """What the sensor could see at one measurement, on an occluded junction.

    `polygon`: the region the sensor's rays reach, (K, 2); `seen`/`hidden`: ids of the cars in
    range that a line of sight reaches / does not; `visible_distance`: per main-road lane, the
    metres from the junction centre out along the lane (towards its oncoming traffic) that are in
    sight without a break; `occluded_length`: per lane, the metres in range that are out of sight;
    `phantoms`: hidden-car hypotheses drawn from the birth model over the occluded stretches;
    `stretches`: per lane the occluded stretches, (from, to) m from the junction centre;
    `occluders`: the static obstacles' edges (E, 2, 2) the sight was cut by (the episode's map,
    recorded once in its header, not per measurement)."""

    sensor: tuple[float, float]
    polygon: np.ndarray
    seen: tuple[str, ...]
    hidden: tuple[str, ...]
    visible_distance: dict[str, float]
    occluded_length: dict[str, float]
    occlusion_edge: dict[str, float | None]  # m from the centre to the nearest out-of-sight point
    phantoms: tuple[Phantom, ...] = ()
    stretches: dict[str, tuple[tuple[float, float], ...]] = field(default_factory=dict)
    occluders: np.ndarray | None = field(default=None, compare=False, repr=False)


@dataclass(frozen=True)
class Observation:
    t: float
    step: int
    ego: EgoState  # exact
    measurements: tuple[Measurement, ...]
    visibility: Visibility | None = None  # set only on an occluded junction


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
    # Pr(kind) per config.KINDS, the belief over the driver's kind (intersect.planner.kinds); None where the
    # world has one kind only (every driver yields)
    kinds: np.ndarray | None = None


@dataclass(frozen=True)
class Belief:
    """The belief at a decision: the ego's exact state and one track per other car."""

    t: float
    ego: EgoState
    tracks: tuple[Track, ...] = field(default_factory=tuple)
