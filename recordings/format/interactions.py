"""Other traffic braking or stopped because of the ego, derived from the true state of each step.

A car interacts with the ego when it brakes harder than BRAKING_THRESHOLD or is stopped (speed
below STOPPED_SPEED) while the nearest thing ahead of it in its lane is the ego: some corner of the
ego's rectangle lies within LOOKAHEAD metres ahead of the car's front and within half a lane of
the car's centre line, and no other car is nearer ahead in that corridor. Cars queued behind such a
car are not counted (their cause is their leader). The thresholds are the metrics' (analysis/).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from intersect.geometry import corners
from intersect.measures import BRAKING_THRESHOLD, STOPPED_SPEED
from intersect.state import CarState, EgoState, WorldState

LOOKAHEAD = 50.0  # m ahead of a car's front bumper in which the ego counts as its obstacle


@dataclass(frozen=True)
class Interaction:
    """One car braking or stopped with the ego as its nearest obstacle ahead, at one step."""

    id: str
    kind: str  # "braking" | "stopped"
    gap: float  # m, from the car's front bumper to the nearest ego corner ahead, along its heading
    speed: float  # m/s
    accel: float  # m/s^2


Corners = list[tuple[float, float]]


def _ahead(car: CarState, corners: Corners, half_lane: float) -> float | None:
    """Along-heading gap from the car's front to the nearest of `corners` in its lane, if any.
    Plain floats: with four corners numpy's call overhead would cost more than the arithmetic."""
    c, s = math.cos(car.heading), math.sin(car.heading)
    best: float | None = None
    for x, y in corners:
        dx, dy = x - car.x, y - car.y
        along = dx * c + dy * s - car.length / 2
        if -car.length / 2 < along < LOOKAHEAD and abs(-dx * s + dy * c) < half_lane:
            best = along if best is None else min(best, along)
    return None if best is None else max(best, 0.0)


def _corners(box: CarState | EgoState) -> Corners:
    return corners(box.x, box.y, box.heading, box.length, box.width)


def _kind(car: CarState) -> str | None:
    if car.speed < STOPPED_SPEED:
        return "stopped"
    if car.accel < -BRAKING_THRESHOLD:
        return "braking"
    return None


def interactions(truth: WorldState, lane_width: float) -> tuple[Interaction, ...]:
    """The cars of this step that brake or stand because the ego is in their way."""
    ego_corners = _corners(truth.ego)
    half_lane = lane_width / 2
    out = []
    ego = truth.ego
    for car in truth.cars:
        kind = _kind(car)
        if kind is None or math.hypot(car.x - ego.x, car.y - ego.y) > LOOKAHEAD + car.length + ego.length:
            continue
        gap = _ahead(car, ego_corners, half_lane)
        if gap is None:
            continue
        if not _blocked(car, truth.cars, gap, half_lane):
            out.append(Interaction(car.id, kind, gap, car.speed, car.accel))
    return tuple(out)


def _blocked(car: CarState, cars: tuple[CarState, ...], gap: float, half_lane: float) -> bool:
    """Whether another car is nearer than `gap` ahead of `car` in its lane."""
    reach = gap + car.length + 5.0
    for other in cars:
        if other.id == car.id or math.hypot(other.x - car.x, other.y - car.y) > reach + other.length:
            continue
        g = _ahead(car, _corners(other), half_lane)
        if g is not None and g < gap:
            return True
    return False


_last: tuple[WorldState | None, float, tuple[Interaction, ...]] = (None, 0.0, ())


def step_interactions(truth: WorldState, lane_width: float) -> tuple[Interaction, ...]:
    """`interactions`, computed once per step however many recorders ask."""
    global _last
    if _last[0] is not truth or _last[1] != lane_width:
        _last = (truth, lane_width, interactions(truth, lane_width))
    return _last[2]


@dataclass
class InteractionTracker:
    """Per-step interactions and the onsets (a car starting to brake or stop for the ego)."""

    lane_width: float
    _active: dict[str, str] | None = None

    def update(self, truth: WorldState) -> tuple[tuple[Interaction, ...], tuple[Interaction, ...]]:
        """(current interactions, those that began at this step)."""
        current = step_interactions(truth, self.lane_width)
        previous = self._active or {}
        onsets = tuple(i for i in current if previous.get(i.id) != i.kind)
        self._active = {i.id: i.kind for i in current}
        return current, onsets
