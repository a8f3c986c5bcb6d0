"""Surrogate safety measures at the conflict area of the ego's path and each car's lane, in SUMO SSM's
terms for crossing conflicts (docs/metrics.md, "min TTC" and "min PET").

The main road is straight, so a car's lane is the strip of its width around the line through the car
along its heading. The conflict area of the ego and a car is where the ego's swept path (its
rectangle, front at every arc length s of its recorded path) overlaps that strip. The ego occupies it
while its front's arc length lies in [s_in, s_out]; a car occupies it while its own extent along the
lane overlaps [u_lo, u_hi].
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from intersect.geometry import EgoPath, corner_arrays
from intersect.measures import STOPPED_SPEED
from intersect.state import CarState
from recordings.format.columns import CarTracks, EgoTrack

HEADING_ROUND = 1  # decimals: cars of one lane share their heading ...
OFFSET_ROUND = 0  # ... and their lateral offset to the metre


@dataclass(frozen=True)
class ConflictArea:
    s_in: float  # ego front arc length where the ego starts to overlap the lane (m)
    s_out: float  # ... and where it stops
    u_lo: float  # the area's extent along the lane direction (m, lane coordinate)
    u_hi: float


def footprints(path: EgoPath, length: float, width: float) -> np.ndarray:
    """(n, 4, 2) corners of the ego's rectangle with its front at every path sample."""
    x, y, heading = path.body(path.s, length)
    return corner_arrays(x, y, heading, length, width)


def junction(path: EgoPath) -> np.ndarray:
    """Path samples with the ego's front inside the junction: the conflict area ends at its exit (after
    it, a car behind the merged ego is a following conflict, not a crossing one)."""
    return (path.s >= path.s_entry) & (path.s <= path.s_exit)


def perimeter(corners: np.ndarray, per_side: int = 8) -> np.ndarray:
    """(n, 4 * per_side, 2) points along each rectangle's sides (to clip it against a lane strip)."""
    frac = np.linspace(0.0, 1.0, per_side, endpoint=False)[None, None, :, None]
    start, end = corners[:, :, None, :], np.roll(corners, -1, axis=1)[:, :, None, :]
    return (start + frac * (end - start)).reshape(corners.shape[0], -1, 2)


def conflict_area(s_path: np.ndarray, corners: np.ndarray, heading: float, offset: float,
                  half_width: float) -> ConflictArea | None:
    """Where the ego's swept path (front at `s_path`, rectangles `corners`) meets the lane with
    direction `heading` at lateral `offset`."""
    ux, uy = math.cos(heading), math.sin(heading)
    lat = -uy * corners[..., 0] + ux * corners[..., 1]
    hit = (lat.min(axis=1) <= offset + half_width) & (lat.max(axis=1) >= offset - half_width)
    if not hit.any():
        return None
    edge = perimeter(corners[hit])
    inside = np.abs(-uy * edge[..., 0] + ux * edge[..., 1] - offset) <= half_width
    lon = (ux * edge[..., 0] + uy * edge[..., 1])[inside]
    if lon.size == 0:
        return None
    s_hit = s_path[hit]
    return ConflictArea(float(s_hit.min()), float(s_hit.max()), float(lon.min()), float(lon.max()))


def lane_keys(cars: CarTracks) -> tuple[np.ndarray, np.ndarray]:
    """Each row's lane: (rounded heading, rounded lateral offset of the car's centre)."""
    heading = np.round(cars.heading, HEADING_ROUND)
    offset = -np.sin(cars.heading) * cars.x + np.cos(cars.heading) * cars.y
    return heading, np.round(offset, OFFSET_ROUND)


def _entry_exit(dist_in: np.ndarray, dist_out: np.ndarray, speed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Seconds until entering / leaving an area `dist_in`/`dist_out` metres ahead at constant speed."""
    moving = speed > STOPPED_SPEED  # a stopped car approaches nothing
    with np.errstate(divide="ignore", invalid="ignore"):
        t_in = np.where(dist_in <= 0, 0.0, np.where(moving, dist_in / speed, np.inf))
        t_out = np.where(dist_out < 0, -np.inf, np.where(moving, dist_out / speed, np.inf))
    return t_in, t_out


def crossing_ttc(ego_in: np.ndarray, ego_out: np.ndarray, car_in: np.ndarray, car_out: np.ndarray) -> np.ndarray:
    """SUMO SSM's TTC of a crossing conflict: when the constant-speed occupation intervals of the
    area overlap, the time until both are in it (the later entry); inf otherwise."""
    start = np.maximum(ego_in, car_in)
    closing = np.isfinite(ego_in) & np.isfinite(car_in) & ~(np.isinf(ego_out) & np.isinf(car_out))
    return np.where(closing & (start < np.minimum(ego_out, car_out)), start, np.inf)


def post_encroachment(t: np.ndarray, ego_inside: np.ndarray, car_inside: np.ndarray) -> float | None:
    """Time from the first user leaving the area to the second entering it (0 if they overlapped);
    None unless both occupied it."""
    if not ego_inside.any() or not car_inside.any():
        return None
    if (ego_inside & car_inside).any():
        return 0.0
    te, tc = t[ego_inside], t[car_inside]
    if te[0] < tc[0]:
        return float(tc[0] - te[te < tc[0]].max())
    return float(te[0] - tc[tc < te[0]].max())


_GEOMETRY: dict[int, tuple[EgoPath, dict[tuple[Any, ...], Any]]] = {}  # id(path) -> (path, its cache)


def _cached(path: EgoPath, key: tuple[Any, ...], compute: Callable[[], Any]) -> Any:
    """`compute()`, kept per path object: the footprints and conflict areas depend only on the path,
    the ego's size and the lane, so the episodes of a run (sharing one parsed path) compute them once.
    The path is held, so its id is not reused while cached."""
    entry = _GEOMETRY.get(id(path))
    if entry is None or entry[0] is not path:
        if len(_GEOMETRY) >= 8:
            _GEOMETRY.clear()
        entry = _GEOMETRY[id(path)] = (path, {})
    cache = entry[1]
    if key not in cache:
        cache[key] = compute()
    return cache[key]


def conflict_measures(ego: EgoTrack, cars: CarTracks, path: EgoPath, ego_length: float,
                      ego_width: float) -> dict[str, float | str | None]:
    """min_ttc (s) and min_pet (s) over every car and step, with the car each was against."""
    out: dict[str, float | str | None] = {"min_ttc": None, "min_ttc_car": None, "min_ttc_t": None,
                                          "min_pet": None, "min_pet_car": None}
    if cars.step.size == 0 or ego.step.size == 0:
        return out
    inside = _cached(path, ("junction",), lambda: junction(path))
    corners = _cached(path, ("corners", ego_length, ego_width),
                      lambda: footprints(path, ego_length, ego_width)[inside])
    s_path = _cached(path, ("s",), lambda: path.s[inside])
    heading, offset = lane_keys(cars)
    index = np.searchsorted(ego.step, cars.step)
    s_e, v_e = ego.s[index], ego.speed[index]
    ttc = np.full(cars.step.size, np.inf)
    inside_ego = np.zeros(cars.step.size, bool)
    inside_car = np.zeros(cars.step.size, bool)
    for h, o in set(zip(heading.tolist(), offset.tolist(), strict=True)):
        rows = (heading == h) & (offset == o)
        half_width = float(cars.width[rows].max()) / 2
        area = _cached(path, ("area", ego_length, ego_width, h, o, half_width),
                       lambda: conflict_area(s_path, corners, h, o, half_width))  # noqa: B023 - called at once
        if area is None:
            continue
        u = math.cos(h) * cars.x[rows] + math.sin(h) * cars.y[rows]
        half = cars.length[rows] / 2
        car_in, car_out = _entry_exit(area.u_lo - (u + half), area.u_hi - (u - half), cars.speed[rows])
        ego_in, ego_out = _entry_exit(area.s_in - s_e[rows], area.s_out - s_e[rows], v_e[rows])
        ttc[rows] = crossing_ttc(ego_in, ego_out, car_in, car_out)
        inside_ego[rows] = (s_e[rows] >= area.s_in) & (s_e[rows] <= area.s_out)
        inside_car[rows] = (u + half >= area.u_lo) & (u - half <= area.u_hi)
    if np.isfinite(ttc).any():
        k = int(np.argmin(ttc))
        out.update(min_ttc=float(ttc[k]), min_ttc_car=str(cars.id[k]), min_ttc_t=float(cars.t[k]))
    pets = {}
    for car_id in np.unique(cars.id):
        rows = cars.id == car_id
        pet = post_encroachment(cars.t[rows], inside_ego[rows], inside_car[rows])
        if pet is not None:
            pets[str(car_id)] = pet
    if pets:
        car_id = min(pets, key=pets.__getitem__)
        out.update(min_pet=pets[car_id], min_pet_car=car_id)
    return out


def car_conflict(path: EgoPath, ego_length: float, ego_width: float, car: CarState) -> ConflictArea | None:
    """The conflict area of the ego's path in the junction and `car`'s lane (None: they do not meet)."""
    inside = _cached(path, ("junction",), lambda: junction(path))
    corners = _cached(path, ("corners", ego_length, ego_width),
                      lambda: footprints(path, ego_length, ego_width)[inside])
    s_path = _cached(path, ("s",), lambda: path.s[inside])
    h = round(car.heading, HEADING_ROUND)
    o = round(-math.sin(car.heading) * car.x + math.cos(car.heading) * car.y, OFFSET_ROUND)
    return _cached(path, ("area", ego_length, ego_width, h, o, car.width / 2),
                   lambda: conflict_area(s_path, corners, h, o, car.width / 2))


def distance_to_conflict(area: ConflictArea, car: CarState) -> float:
    """How far `car`'s front is short of the conflict area along its lane (m; negative once inside)."""
    h = round(car.heading, HEADING_ROUND)
    u = math.cos(h) * car.x + math.sin(h) * car.y
    return area.u_lo - (u + car.length / 2)
