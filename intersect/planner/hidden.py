"""The cars nobody has seen, as POMCPOW's particles hold them on an occluded junction.

At each decision the planner is told where each main-road lane is out of sight (the occluded
stretches of this measurement), which obstacles hide it, and the birth model (hidden cars per
metre at the traffic's density, their desired speeds). The scene gets a few slots per lane for
hidden cars (enough for the birth model's count but once in a thousand draws, at most
`occlusion.phantoms`); every root particle fills them afresh (traffic.sample_hidden), and inside
the search a slot's car is observed only when a line from the imagined ego's front reaches it
(traffic.observe): "nothing seen" weighs the particles whose car would have been in sight to 0. At
the next real decision the stretches are the sensor's again, so a stretch it saw empty holds no
hidden car: that is the belief's update.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from intersect.config import EpisodeConfig
from intersect.planner.traffic import COS, HIDDEN, LATERAL, LEADER, SAME_LANE_COS, SIN, Scene
from intersect.sight import birth_rate, with_phantoms
from intersect.state import Belief, Phantom, Visibility

LANES = ("eastbound", "westbound")  # lane index 0, 1 in the scene's stretches and slots
HEADINGS = {"eastbound": 0.0, "westbound": math.pi}
MISS = 1e-3  # a lane holds more hidden cars than its slots in at most this share of draws


@dataclass(frozen=True)
class HiddenCars:
    """What the planner knows of the cars it cannot see at one decision."""

    stretches: dict[str, tuple[tuple[float, float], ...]]  # per lane, (from, to) m from the centre
    occluders: np.ndarray  # (E, 2, 2) obstacle edges
    rate: float  # hidden cars per metre of occluded lane
    speed: float  # m/s: desired speeds' mean and spread
    speed_dev: float
    cap: int  # most hidden cars per lane

    @classmethod
    def of(cls, visibility: Visibility, config: EpisodeConfig) -> HiddenCars:
        world = config.world
        speed = world.speed_limit * world.idm.speed_factor
        occluders = visibility.occluders if visibility.occluders is not None else np.zeros((0, 2, 2))
        return cls(dict(visibility.stretches), np.asarray(occluders, float), birth_rate(config), speed,
                   world.idm.speed_dev * speed, config.occlusion.phantoms)

    def length(self, lane: str) -> float:
        return float(sum(b - a for a, b in self.stretches.get(lane, ())))

    def slots(self, lane: str) -> int:
        """The fewest slots that hold the lane's Poisson count but in at most MISS of draws."""
        mean = self.rate * self.length(lane)
        if mean <= 0.0 or self.cap <= 0:
            return 0
        k, term = 0, math.exp(-mean)
        cdf = term
        while cdf < 1.0 - MISS and k < self.cap:
            k += 1
            term *= mean / k
            cdf += term
        return max(min(k, self.cap), 1)


def slot_cars(hidden: HiddenCars, lane_width: float) -> tuple[Phantom, ...]:
    """A stand-in car per slot at its lane's nearest occluded point (each particle moves it)."""
    out = []
    for lane in LANES:
        stretches = hidden.stretches.get(lane, ())
        if not stretches:
            continue
        d = min(a for a, _ in stretches)
        x, y = (-d, -0.5 * lane_width) if lane == "eastbound" else (d, 0.5 * lane_width)
        out.extend(Phantom(lane, x, y, HEADINGS[lane], hidden.speed) for _ in range(hidden.slots(lane)))
    return tuple(out)


def occluded_belief(belief: Belief, hidden: HiddenCars, config: EpisodeConfig) -> Belief:
    """The belief with one track per hidden-car slot, after its own tracks."""
    world = config.world
    return with_phantoms(belief, slot_cars(hidden, world.lane_width), world.idm.length, world.idm.width)


def stretch_rows(hidden: HiddenCars) -> np.ndarray:
    """(R, 3): lane index, u from, u to of every occluded stretch (u = -distance on both lanes)."""
    rows = [(float(k), -b, -a) for k, lane in enumerate(LANES) for a, b in hidden.stretches.get(lane, ())]
    return np.array(rows, float).reshape(-1, 3)


def with_hidden(scene: Scene, hidden: HiddenCars, tracks: int, means: np.ndarray, half_lane: float) -> Scene:
    """The scene of an occluded belief (occluded_belief): its rows from `tracks` on are slots."""
    cars = scene.cars.copy()
    rows = stretch_rows(hidden)
    lane_of = {lane: float(k) for k, lane in enumerate(LANES)}
    headings = np.arctan2(cars[:, SIN], cars[:, COS])
    previous: dict[float, int] = {}
    for i in range(tracks, len(cars)):
        lane = lane_of["eastbound" if math.cos(headings[i]) > 0 else "westbound"]
        cars[i, HIDDEN] = lane
        if lane in previous:
            cars[i, LEADER] = previous[lane]
        else:
            nearest = rows[rows[:, 0] == lane, 2].max()
            cars[i, LEADER] = nearest_ahead(cars, headings, means, tracks, i, nearest, half_lane)
        previous[lane] = i
    for i in range(tracks):  # a track never follows a slot
        if cars[i, LEADER] >= tracks:
            cars[i, LEADER] = nearest_ahead(cars, headings, means, tracks, i, means[i, 0], half_lane)
    return scene._replace(cars=np.ascontiguousarray(cars), occluders=np.ascontiguousarray(
        hidden.occluders.reshape(-1, 4)), stretches=np.ascontiguousarray(rows), hidden_first=int(tracks),
        birth_rate=float(hidden.rate), birth_speed=float(hidden.speed), birth_speed_dev=float(hidden.speed_dev))


def nearest_ahead(cars: np.ndarray, headings: np.ndarray, means: np.ndarray, tracks: int, i: int,
                  u: float, half_lane: float) -> float:
    """The track nearest ahead of along-lane u in row i's lane, or -1."""
    best, leader = math.inf, -1.0
    for j in range(tracks):
        same_lane = (j != i and math.cos(headings[i] - headings[j]) >= SAME_LANE_COS
                     and abs(cars[j, LATERAL] - cars[i, LATERAL]) <= half_lane)
        if same_lane and u < means[j, 0] < best:
            best, leader = means[j, 0], float(j)
    return leader
